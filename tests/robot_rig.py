"""A simulated TRUS robot on a CAN channel with the robot controller on top, for tests.

``Rig`` owns the simulated drives (the real other side of the bus), the controller and a
recorder of every frame on the channel, so tests can assert on the wire and on ground truth.
On python-can's ``virtual`` bus the drives run in this process (:class:`SimRobotWorld`); on
SocketCAN (``Rig(VCAN, ..., interface="socketcan")``, the hil runs) each drive is a process of
its own (:class:`tests.hil.world.ProcessWorld`) and the bus is the kernel's, with a
candump-style capture of it beside the test's files.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import can

from config.models import RobotConfig, default_sim_config
from daemon.audit import AuditLog
from daemon.robot.controller import RobotController
from daemon.robot.events import EventSink
from protocol.messages import RobotMode
from simulators.robot_world import SimRobotWorld
from tests.conftest import BusRecorder
from tests.hil.rig import Candump
from tests.hil.world import DrivePool, ProcessWorld

QUICK_STOP_CW = 0x0002


def make_config(
    channel: str, tmp_path: Path, port: int | None = None, **overrides: Any
) -> RobotConfig:
    data = default_sim_config().model_dump(mode="python")
    data["can"]["channel"] = channel
    data["audit"]["path"] = tmp_path / "audit.jsonl"
    if port is not None:
        data["zenoh"]["listen"] = [f"tcp/127.0.0.1:{port}"]
    for dotted, value in overrides.items():
        node = data
        *path, leaf = dotted.split("__")
        for p in path:
            node = node[int(p)] if p.isdigit() else node[p]
        node[leaf] = value
    return RobotConfig.model_validate(data)


def wait_for(cond: Callable[[], bool], timeout_s: float = 5.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.005)


def rpdo_frames(
    frames: list[tuple[float, can.Message]], node_id: int
) -> list[tuple[float, int, int]]:
    """(time, controlword, target counts) of each RPDO1 sent to ``node_id``."""
    out = []
    for t, m in frames:
        if m.arbitration_id == 0x200 + node_id and len(m.data) == 6:
            cw, target = struct.unpack("<Hi", bytes(m.data))
            out.append((t, cw, target))
    return out


class Rig:
    def __init__(
        self,
        channel: str,
        tmp_path: Path,
        start: bool = True,
        *,
        interface: str = "virtual",
        capture: Path | None = None,
        pool: DrivePool | None = None,
        **overrides: Any,
    ) -> None:
        self.config = make_config(channel, tmp_path, can__interface=interface, **overrides)
        self._stack = ExitStack()
        self.world: SimRobotWorld | ProcessWorld
        try:
            if interface == "virtual":
                self.recorder = self._stack.enter_context(_Closing(BusRecorder(channel)))
                self.world = self._stack.enter_context(SimRobotWorld(self.config))
            else:
                if capture is not None:
                    capture.parent.mkdir(parents=True, exist_ok=True)
                    self._stack.enter_context(_Closing(Candump(capture, channel)))
                self.recorder = self._stack.enter_context(
                    _Closing(BusRecorder(channel, interface=interface))
                )
                self.world = self._stack.enter_context(
                    ProcessWorld(self.config, tmp_path / "drives", pool)
                )
        except BaseException:
            self._stack.close()
            raise
        self.audit_path = self.config.audit.path
        self.ctrl: RobotController | None = None
        if start:
            self.start_controller()

    def start_controller(self) -> RobotController:
        events = EventSink(AuditLog(self.config.audit.path))
        ctrl = RobotController(self.config, events)
        self._stack.callback(events.close)
        self._stack.callback(ctrl.close)
        ctrl.start()
        self.ctrl = ctrl
        return ctrl

    @property
    def c(self) -> RobotController:
        assert self.ctrl is not None
        return self.ctrl

    def node(self, joint: str) -> int:
        return next(j.node_id for j in self.config.joints if j.name == joint)

    def enable_and_home(self) -> None:
        wait_for(lambda: self.c.mode is RobotMode.DISABLED, what="DISABLED after start-up")
        self.c.enable("test")
        self.c.home("test", watchdog_s=30.0)
        wait_for(
            lambda: self.c.mode is RobotMode.ENABLED and self.c.state().homed,
            timeout_s=10.0,
            what="homing done",
        )

    def move_and_wait(
        self,
        q_deg_mm: tuple[float, float, float, float],
        timeout_s: float = 20.0,
        client: str = "test",
    ) -> dict[str, Any]:
        q = [
            math.radians(q_deg_mm[0]),
            math.radians(q_deg_mm[1]),
            math.radians(q_deg_mm[2]),
            q_deg_mm[3],
        ]
        _, move_id, _ = self.c.move_joints(client, q, 1.0, 30.0)
        wait_for(
            lambda: (self.c.state().last_motion or {}).get("move_id") == move_id,
            timeout_s=timeout_s,
            what=f"move {move_id} end",
        )
        last = self.c.state().last_motion
        assert last is not None
        return last

    def close(self) -> None:
        self._stack.close()

    def __enter__(self) -> Rig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Closing:
    def __init__(self, obj: Any) -> None:
        self.obj = obj

    def __enter__(self) -> Any:
        return self.obj

    def __exit__(self, *exc: object) -> None:
        self.obj.close()
