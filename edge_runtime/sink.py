"""Output: JSON lines, appended whole, flushed, fsync'd at an interval; a compact live line.

Each record is one ``os.write`` of one complete line to a file opened with O_APPEND, so a
reader (or a power cut) sees whole lines only; ``fsync`` runs when ``fsync_interval_s`` has
passed since the last one (0: after every line), so a power cut loses at most that interval.
Without a path the lines go to stdout. The records' schema is ``estimate.schema.json``.
"""

from __future__ import annotations

import json
import os
import sys
import time
from importlib import resources
from pathlib import Path
from typing import TextIO

__all__ = ["JsonLinesSink", "live_line", "load_output_schema"]


def load_output_schema() -> dict:
    """The JSON Schema of the output lines (``edge_runtime/estimate.schema.json``)."""
    return json.loads((resources.files("edge_runtime") / "estimate.schema.json").read_text())


class JsonLinesSink:
    """Writes records as JSON lines to ``path`` (appended) or to ``stream`` (default stdout)."""

    def __init__(self, path: str | Path | None = None, *, fsync_interval_s: float = 1.0,
                 stream: TextIO | None = None) -> None:
        if fsync_interval_s < 0:
            raise ValueError(f"fsync_interval_s={fsync_interval_s} must be >= 0")
        self.path = None if path is None else Path(path)
        self.fsync_interval_s = fsync_interval_s
        self._stream = stream if stream is not None else sys.stdout
        self._fd: int | None = None
        if self.path is not None:
            try:
                self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            except OSError as err:
                raise OSError(f"cannot open output file {self.path}: {err.strerror}") from err
        self._last_sync = time.monotonic()
        self._dirty = False
        self.lines = 0

    def write(self, record: dict) -> None:
        """Append one record as one line."""
        line = json.dumps(record, separators=(",", ":"), allow_nan=False) + "\n"
        if self._fd is None:
            self._stream.write(line)
            self._stream.flush()
        else:
            data = memoryview(line.encode())
            while data:
                data = data[os.write(self._fd, data):]
            self._dirty = True
            self.sync_if_due()
        self.lines += 1

    def sync_if_due(self) -> None:
        """fsync unsynced lines once ``fsync_interval_s`` has passed since the last fsync.

        The runner also calls it while no frames arrive, so the last lines before a quiet spell
        are on disk within the interval too.
        """
        if self._fd is None or not self._dirty:
            return
        now = time.monotonic()
        if now - self._last_sync >= self.fsync_interval_s:
            os.fsync(self._fd)
            self._last_sync = now
            self._dirty = False

    def close(self) -> None:
        """fsync and close the file (safe to call twice)."""
        if self._fd is not None:
            fd, self._fd = self._fd, None
            os.fsync(fd)
            os.close(fd)

    def __enter__(self) -> JsonLinesSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def live_line(record: dict) -> str:
    """A compact human line: node/seq, speed, the first parameter with its interval, P(exceed), alarm, flags."""
    params = record["parameters"]
    name, p = next(iter(params.items()))
    flags = ",".join(record["flags"]) or "-"
    return (
        f"node {record['node']} seq {record['seq']:>6} {record['speed_rad_s']:7.1f} rad/s  "
        f"{name} {p['mean']:.4g} [{p['lo95']:.4g}, {p['hi95']:.4g}] {p['unit']}  "
        f"P(>{record['threshold']:.3g}) {record['p_exceed']:.3f}  {record['alarm'].upper():5s}  "
        f"{record['latency_ms']['total']:.2f} ms  {flags}"
    )
