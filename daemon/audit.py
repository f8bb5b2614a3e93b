"""Append-only JSONL audit log with monotonic and wall timestamps (DESIGN.md safety 13).

Lines are only ever appended (``O_APPEND``); each is flushed when written and the file is
fsynced at least every ``fsync_period_s`` and at close, so a crash loses at most that window.
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path
from typing import Any


class AuditLog:
    def __init__(self, path: Path, fsync_period_s: float = 0.5) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o640)
        self._lock = threading.Lock()
        self._fsync_period_s = fsync_period_s
        self._last_sync = time.monotonic()
        self._closed = False

    def write(self, record: dict[str, Any]) -> None:
        line = (json.dumps(record, separators=(",", ":"), default=repr) + "\n").encode()
        with self._lock:
            if self._closed:
                raise ValueError(f"audit log {self.path} is closed")
            os.write(self._fd, line)
            now = time.monotonic()
            if now - self._last_sync >= self._fsync_period_s:
                os.fsync(self._fd)
                self._last_sync = now

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            os.fsync(self._fd)
            os.close(self._fd)


def read_audit(path: Path) -> list[dict[str, Any]]:
    """All records of an audit log, oldest first."""
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
