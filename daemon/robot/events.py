"""Events: every command, rejection, state change, fault and EMCY, in order, to the audit log
and to ``robot/event``. ``emit`` never blocks on I/O: a writer thread drains the queue, so the
stop path is not slowed by the disk or the network."""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

from daemon.audit import AuditLog
from protocol.messages import Event

log = logging.getLogger(__name__)


class EventSink:
    def __init__(self, audit: AuditLog, publish: Callable[[Event], None] | None = None) -> None:
        self._audit = audit
        self._publish = publish
        self._q: queue.Queue[Event | None] = queue.Queue()
        self._seq = 0
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="events", daemon=True)
        self._thread.start()

    def set_publisher(self, publish: Callable[[Event], None] | None) -> None:
        self._publish = publish

    def emit(self, kind: str, message: str, **details: Any) -> Event:
        with self._lock:
            self._seq += 1
            ev = Event(
                seq=self._seq,
                mono_time=time.monotonic(),
                wall_time=time.time(),
                kind=kind,
                message=message,
                details={k: _plain(v) for k, v in details.items()},
            )
            self._q.put(ev)
        level = logging.WARNING if kind in ("fault", "emcy", "rejection") else logging.INFO
        log.log(level, "%s: %s", kind, message)
        return ev

    def _run(self) -> None:
        while True:
            ev = self._q.get()
            if ev is None:
                return
            try:
                self._audit.write(ev.model_dump(mode="json"))
            except Exception:
                log.exception("audit write failed")
            publish = self._publish
            if publish is not None:
                try:
                    publish(ev)
                except Exception:
                    log.exception("event publish failed")

    def close(self) -> None:
        if self._thread.is_alive():
            self._q.put(None)
            self._thread.join(timeout=5.0)
        self._audit.close()


def _plain(v: Any) -> Any:
    if isinstance(v, str | int | float | bool) or v is None:
        return v
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    return repr(v)
