"""``trusbot up`` owns its child processes (the guidance service, the workstation).

* **Parent-death signal**: each child's entry point calls :func:`become_child` first: the
  kernel sends it SIGKILL when ``up`` dies (``prctl(PR_SET_PDEATHSIG)``), and it exits at once
  if ``up`` is already gone (the window between its start and that call). A SIGKILLed ``up``
  therefore leaves no process behind: its robot service went with it (the drives quick-stop on
  the master's missing heartbeat, safety 5), and so do its children.
* **Priority**: the robot service raises ``up``'s priority for its control loop; a child
  (image rendering, reconstruction, web serving) goes back to an ordinary one, so that the
  loop never waits for it.
* **Process group**: each child leads a process group of its own, so a terminal's Ctrl-C reaches
  ``up`` alone, which then ends its children in order (SIGTERM to the group, SIGKILL after a
  grace period); anything a child started goes with it.
* **Supervision**: :class:`Supervisor` waits on every child's sentinel on a thread of its own.
  A child that ends while ``up`` runs is logged at once with its exit status (code or signal)
  and ``on_death`` runs (``up`` stops the robot there); ``up`` then ends with
  :data:`CHILD_DIED_EXIT` — or restarts the child when configured (``[supervision]``), the
  robot staying STOPPED until an operator clears it.

Linux only for the parent-death signal (elsewhere the call is a no-op and says so).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import multiprocessing.connection
import multiprocessing.process
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

log = logging.getLogger(__name__)

PR_SET_PDEATHSIG = 1
CHILD_DIED_EXIT = 3
"""``trusbot up``'s exit code when one of its children died."""


def become_child(parent_pid: int) -> None:
    """First thing in a child of ``up``: die with the parent, lead a process group of its own,
    run at an ordinary priority, leave Ctrl-C to the parent (it ends the children with
    SIGTERM)."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) != 0:
            err = ctypes.get_errno()
            log.warning("prctl(PR_SET_PDEATHSIG) failed: %s", os.strerror(err))
    else:  # pragma: no cover - Linux is where trusbot runs
        log.warning("no parent-death signal on %s: an orphan may outlive `up`", sys.platform)
    if os.getppid() != parent_pid:  # up died before the signal was armed
        os._exit(1)
    with contextlib.suppress(OSError):
        os.setpgid(0, 0)
    with contextlib.suppress(OSError):  # back to an ordinary process's priority
        if os.getpriority(os.PRIO_PROCESS, 0) < 0:
            os.setpriority(os.PRIO_PROCESS, 0, 0)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def exit_status(code: int | None) -> str:
    """``exit code 1`` or ``killed by SIGKILL`` from a multiprocessing exit code."""
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def stop_child(child: multiprocessing.process.BaseProcess, grace_s: float = 10.0) -> None:
    """End ``child`` and its process group: SIGTERM (it closes its sessions), SIGKILL after
    ``grace_s``."""
    pid = child.pid
    if pid is None:
        return
    if child.is_alive():
        _signal_group(pid, signal.SIGTERM)
        child.join(timeout=grace_s)
    if child.is_alive():
        _signal_group(pid, signal.SIGKILL)
        child.join(timeout=5.0)
    with contextlib.suppress(OSError):  # what it left in its group
        os.killpg(pid, signal.SIGKILL)


def _signal_group(pid: int, sig: signal.Signals) -> None:
    try:
        os.killpg(pid, sig)  # the child leads its group (become_child)
    except OSError:
        with contextlib.suppress(OSError):
            os.kill(pid, sig)


@dataclass
class _Watched:
    name: str
    process: multiprocessing.process.BaseProcess


@dataclass
class Death:
    """A child that ended while it was supervised."""

    name: str
    pid: int | None
    exitcode: int | None
    mono_time: float = field(default_factory=time.monotonic)

    @property
    def status(self) -> str:
        return exit_status(self.exitcode)


class Supervisor:
    """Watches children on a thread; ``on_death(death)`` runs on that thread as soon as one
    ends (log, stop the robot), then ``died`` is set and :attr:`deaths` holds it. A child
    removed with :meth:`release` (being stopped on purpose) is not reported."""

    def __init__(self, on_death: Callable[[Death], None]) -> None:
        self._on_death = on_death
        self._lock = threading.Lock()
        self._watched: dict[str, _Watched] = {}
        self._changed_r, self._changed_w = os.pipe()
        self._stop = False
        self.deaths: list[Death] = []
        self.died = threading.Event()
        self._thread = threading.Thread(target=self._run, name="supervisor", daemon=True)
        self._thread.start()

    def watch(self, name: str, process: multiprocessing.process.BaseProcess) -> None:
        with self._lock:
            self._watched[name] = _Watched(name, process)
        os.write(self._changed_w, b"w")

    def release(self, name: str) -> None:
        """Stop watching ``name`` (``up`` is about to end it)."""
        with self._lock:
            self._watched.pop(name, None)
        os.write(self._changed_w, b"r")

    def _run(self) -> None:
        while True:
            with self._lock:
                if self._stop:
                    return
                by_sentinel = {w.process.sentinel: w for w in self._watched.values()}
            ready = multiprocessing.connection.wait([self._changed_r, *by_sentinel])
            for obj in ready:
                if obj == self._changed_r:
                    os.read(self._changed_r, 64)
                    continue
                w = by_sentinel.get(obj) if isinstance(obj, int) else None
                if w is None:
                    continue
                with self._lock:
                    if self._watched.get(w.name) is not w:
                        continue  # released meanwhile: ended on purpose
                    del self._watched[w.name]
                w.process.join(timeout=1.0)
                death = Death(w.name, w.process.pid, w.process.exitcode)
                log.error("%s (pid %s) died: %s", w.name, death.pid, death.status)
                try:
                    self._on_death(death)
                except Exception:
                    log.exception("handling the death of %s failed", w.name)
                self.deaths.append(death)
                self.died.set()

    def close(self) -> None:
        with self._lock:
            self._stop = True
            self._watched.clear()
        os.write(self._changed_w, b"x")
        self._thread.join(timeout=2.0)
        os.close(self._changed_r)
        os.close(self._changed_w)
