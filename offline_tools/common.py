"""Helpers more than one stage uses: the results journal, progress bars, logging, JSON output.

The results journal is an append-only JSON-lines file, so long experiments resume after an
interruption: each finished training is one line, flushed and fsynced before the next starts; a torn
last line (the process killed mid-write) is skipped when read back. `tune` and `experiment1` use it.

Commands print their result as one JSON line on stdout (`emit_json`) and everything else on stderr
(`log`, `progress`), so scripts can read stdout's last line.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

__all__ = ["read_records", "append_record", "progress", "log", "emit_json"]


def progress(total: int, desc: str, unit: str, mininterval: float = 0.5):
    """A tqdm bar on stderr (stdout stays clean for JSON), returned with its update callable."""
    from tqdm import tqdm

    bar = tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True, mininterval=mininterval)
    return bar, bar.update


def log(msg: str) -> None:
    """One line on stderr, flushed (stdout carries only the JSON result)."""
    print(msg, file=sys.stderr, flush=True)


def emit_json(obj: dict, indent: int | None = None) -> None:
    """The command's result as JSON on stdout (one line unless `indent`)."""
    print(json.dumps(obj, indent=indent), flush=True)


def read_records(path: str | Path) -> list[dict]:
    """Records in a results file (none if it does not exist); unreadable lines are ignored."""
    path = Path(path)
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict):
            out.append(rec)
    return out


def append_record(path: str | Path, record: dict) -> None:
    """Append one record and make it durable before returning."""
    with Path(path).open("a") as f:
        f.write(json.dumps(record) + "\n")
        f.flush()
        os.fsync(f.fileno())
