"""Append-only JSON-lines results file, so long experiments resume after an interruption.

Each finished training is one line, flushed and fsynced before the next starts; a torn last line
(the process killed mid-write) is skipped when read back. `tune` and `experiment1` use it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

__all__ = ["read_records", "append_record"]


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
