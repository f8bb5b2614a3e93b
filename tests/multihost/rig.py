"""Three hosts on one machine (scripts/multihost): the robot service, the guidance service and
the workstation's client, each in its network namespace, over mutual TLS + ACL as
``trusbot security init`` writes them. This process is the monitor host (the bridge's
namespace): it starts each host's process with ``ip netns exec``, cuts a host's link at the
bridge, and watches the robot's published state and events as the ``viewer`` observer.

Used by tests/multihost and bench/multihost.py; outside ``scripts/multihost``
(``$TRUSBOT_MULTIHOST`` unset) :func:`available` is False and the tests skip."""

from __future__ import annotations

import contextlib
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import zenoh
from zenoh import ext as zext

from daemon.security import SecurityLayout, init_security
from protocol.keys import Keys
from protocol.messages import Event, RobotMode, RobotState
from protocol.zenoh_config import ZenohSettings, open_session
from tests.robot_rig import wait_for
from tests.up_rig import ROOT, write_config

ENV = "TRUSBOT_MULTIHOST"
HOSTS = ("robot", "guidance", "ws")
KEYS = Keys("sim")


def available() -> bool:
    return bool(os.environ.get(ENV))


def subnet() -> str:
    return os.environ.get("TRUSBOT_MULTIHOST_SUBNET", "10.77.0")


def address(host: str) -> str:
    return f"{subnet()}.{HOSTS.index(host) + 1}"


class Hosts:
    """The three hosts' processes, their security layout and configuration in ``folder``."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.prefix = os.environ[ENV]
        folder.mkdir(parents=True, exist_ok=True)
        self.layout: SecurityLayout = init_security(
            folder / "sec",
            endpoints={"robot": f"tls/{address('robot')}:7447",
                       "guidance": f"tls/{address('guidance')}:7448"},
            operators=("ws1",), observers=("viewer",),
        )
        self.config, _, _ = write_config(folder, secure=folder / "sec")
        self.procs: dict[str, subprocess.Popen[str]] = {}
        self._session: zenoh.Session | None = None
        self._subs: list[Any] = []
        self.events: list[Event] = []
        self._state: tuple[float, RobotState] | None = None
        self._lock = threading.Lock()

    def state(self, max_age_s: float = 1.0) -> RobotState:
        """The robot's latest published state (``robot/state``: an observer reads no command
        key, docs/security.md), no older than ``max_age_s`` by this host's receive time."""
        deadline = time.monotonic() + 5.0
        while True:
            with self._lock:
                got = self._state
            if got is not None and time.monotonic() - got[0] <= max_age_s:
                return got[1]
            if time.monotonic() > deadline:
                raise AssertionError(f"no robot state within {max_age_s:g} s here")
            time.sleep(0.02)

    def latest(self) -> tuple[float, RobotState] | None:
        """(receive time, state) of the latest published state received here."""
        with self._lock:
            return self._state

    def wait_mode(self, mode: RobotMode, timeout_s: float = 2.0) -> RobotState:
        """The first published state in ``mode`` within ``timeout_s`` (states come at the
        publisher's rate; one read just after an event may be the one before it)."""
        wait_for(lambda: self.state().mode is mode, timeout_s, f"the robot {mode.value}")
        return self.state()

    def _watch(self) -> None:
        """A fresh session of the monitor's, once the robot service listens: its state (with
        the late-joiner cache) and its events."""
        self._unwatch()
        self._session = open_session(ZenohSettings(config_file=self.layout.config("viewer")))
        self._subs = [
            zext.declare_advanced_subscriber(
                self._session, KEYS.robot_state, self._on_state,
                history=zext.HistoryConfig(detect_late_publishers=True, max_samples=1)),
            self._session.declare_subscriber(KEYS.robot_event, self._on_event),
        ]

    def _unwatch(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._subs = []
        if self._session is not None:
            self._session.close()
            self._session = None

    # ------------------------------------------------------------------ processes
    def netns(self, host: str) -> str:
        return f"{self.prefix}-{host}"

    def start(self, name: str, host: str, argv: list[str], **kw: Any) -> subprocess.Popen[str]:
        """``argv`` in ``host``'s namespace (PYTHONPATH: this checkout), output in
        ``folder/<name>.log`` unless ``stdout`` is given."""
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        out = kw.pop("stdout", None)
        log = (self.folder / f"{name}.log").open("a")
        proc = subprocess.Popen(["ip", "netns", "exec", self.netns(host), *argv],
                                cwd=kw.pop("cwd", self.folder), env=env, text=True,
                                stdout=out if out is not None else log, stderr=log, **kw)
        self.procs[name] = proc
        return proc

    def trusbot(self) -> str:
        return str(Path(sys.executable).parent / "trusbot")

    def start_robot(self) -> None:
        """``trusbot robotd --sim`` on the robot host, until its state answers here (over
        the bridge) with the drives disabled."""
        mark = len(self.log_text("robotd"))
        self.start("robotd", "robot", [self.trusbot(), "robotd", "--sim", "-c", str(self.config)])
        wait_for(lambda: "robot service up" in self.log_text("robotd")[mark:] or self._ended(),
              90.0, "the robot service's start-up")
        self._watch()
        wait_for(self._robot_up, 30.0, "the robot service's state, across the bridge")

    def _ended(self) -> bool:
        proc = self.procs["robotd"]
        if proc.poll() is not None:
            raise AssertionError(f"robotd ended ({proc.returncode}):\n{self.log('robotd')}")
        return False

    def _robot_up(self) -> bool:
        self._ended()
        with self._lock:
            got = self._state
        return got is not None and got[1].mode is not RobotMode.STARTING

    def start_guidance(self) -> None:
        """``trusbot guided --sim`` on the guidance host, until it logs that it is up."""
        mark = len(self.log_text("guided"))
        self.start("guided", "guidance",
                   [self.trusbot(), "guided", "--sim", "-c", str(self.config)])
        proc = self.procs["guided"]

        def up() -> bool:
            if proc.poll() is not None:
                raise AssertionError(f"guided ended ({proc.returncode}):\n{self.log('guided')}")
            return "guidance service up" in self.log_text("guided")[mark:]

        wait_for(up, 120.0, "the guidance service's start-up")

    def seed_probe_calibration(self) -> str:
        """The simulated probe's TRUE calibration stored as the active one in the guidance
        host's store before it starts (tests/stack_rig.py's ``store_truth_probe``): a scan
        needs one, and a calibration job is not what these tests measure."""
        from client.stack import prepare_sim_probe
        from config.models import load_config
        from daemon.guidance.store import CalibrationStore
        from tests.stack_rig import TRUTH_GATES

        config = load_config(self.config)
        world: Any = prepare_sim_probe(config)
        try:
            pm = world.probe
            depths = sorted({60.0, 80.0, float(config.guidance.grabber.depth_mm)})
            result = {"T_P_I": pm.T_P_I.tolist(), "isocenter_px": list(pm.isocenter_px),
                      "scales_mm_per_px": {f"{d:g}": list(pm.scales(d)) for d in depths},
                      "residual_rms_mm": 0.0}
        finally:
            world.close()
        store = CalibrationStore(self.folder / config.guidance.storage_dir)
        return store.save("probe", result, {"source": "simulator truth (multihost test)",
                                            "gates": TRUTH_GATES})

    def read_line(self, proc: subprocess.Popen[str], timeout_s: float) -> str:
        """The next line ``proc`` prints (its stdout a pipe), or an AssertionError."""
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
        if not ready:
            raise AssertionError(f"no line within {timeout_s:g} s:\n{self.log('ws')}")
        return proc.stdout.readline().strip()

    def start_ws(self, action: str, *args: str) -> subprocess.Popen[str]:
        """The workstation host's client (tests/multihost/ws_client.py); ``move`` returns
        once it printed READY (its move runs)."""
        proc = self.start("ws", "ws", [sys.executable, "-m", "tests.multihost.ws_client",
                                       str(self.layout.config("ws1")), action, *args],
                          stdout=subprocess.PIPE, cwd=ROOT)
        if action == "move":
            assert proc.stdout is not None
            line = proc.stdout.readline().strip()
            if line != "READY":
                proc.kill()
                raise AssertionError(f"the workstation did not start its move ({line!r}):\n"
                                     f"{self.log('ws')}")
        return proc

    def log_text(self, name: str) -> str:
        p = self.folder / f"{name}.log"
        return p.read_text() if p.exists() else ""

    def log(self, name: str) -> str:
        return self.log_text(name)[-4000:]

    def kill(self, name: str, sig: signal.Signals = signal.SIGKILL) -> None:
        """``sig`` to the process (not ``ip netns exec``, which execs it: the same pid)."""
        proc = self.procs[name]
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, sig)

    def end(self, name: str) -> None:
        proc = self.procs.pop(name, None)
        if proc is None:
            return
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(proc.pid, signal.SIGCONT)
            proc.terminate()
            try:
                proc.wait(timeout=15.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5.0)

    # ------------------------------------------------------------------ links
    def link(self, host: str, up: bool) -> None:
        """Plug or pull ``host``'s cable at the bridge."""
        subprocess.run(["ip", "link", "set", f"v-{host}", "up" if up else "down"], check=True)

    # ------------------------------------------------------------------ the robot, watched
    def _on_state(self, sample: zenoh.Sample) -> None:
        st = RobotState.model_validate_json(sample.payload.to_bytes())
        with self._lock:
            self._state = (time.monotonic(), st)

    def _on_event(self, sample: zenoh.Sample) -> None:
        ev = Event.model_validate_json(sample.payload.to_bytes())
        with self._lock:
            self.events.append(ev)

    def stopped_since(self, wall_t0: float) -> Event | None:
        """The robot's first ``-> stopped`` event at or after ``wall_t0`` (its wall clock:
        the same machine's)."""
        with self._lock:
            for ev in self.events:
                if ev.kind == "state" and ev.details.get("new") == "stopped" \
                        and ev.wall_time >= wall_t0 - 0.001:
                    return ev
        return None

    def wait_stopped(self, wall_t0: float, timeout_s: float = 5.0) -> Event:
        wait_for(lambda: self.stopped_since(wall_t0) is not None, timeout_s, "the robot's stop")
        ev = self.stopped_since(wall_t0)
        assert ev is not None
        return ev

    def audit(self) -> str:
        path = self.folder / "var" / "audit" / "robot.jsonl"  # [audit] path, from the folder
        return path.read_text() if path.exists() else ""

    def close(self) -> None:
        for name in list(self.procs)[::-1]:
            self.end(name)
        for host in HOSTS:
            with contextlib.suppress(subprocess.CalledProcessError):
                self.link(host, True)
        self._unwatch()
