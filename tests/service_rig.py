"""The robot service alone on a private virtual CAN channel with its simulated drives, a frame
recorder and a client session (``ws1``) over real zenoh on loopback; the ``svc`` and ``ready``
fixtures (tests/conftest.py) hand it out started, and enabled and homed."""

from __future__ import annotations

import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import zenoh

from daemon.robot.service import RobotService
from protocol.client import RobotClient
from protocol.messages import RobotMode
from protocol.zenoh_config import ZenohSettings, open_session
from simulators.robot_world import SimRobotWorld
from tests.conftest import BusRecorder
from tests.ports import free_port
from tests.robot_rig import make_config, rpdo_frames, wait_for


class ServiceRig:
    def __init__(self, channel: str, tmp_path: Path, **overrides: Any) -> None:
        self.port = free_port()
        self.config = make_config(channel, tmp_path, port=self.port, **overrides)
        self.stack = ExitStack()
        try:
            self.recorder = BusRecorder(channel)
            self.stack.callback(self.recorder.close)
            self.world = self.stack.enter_context(SimRobotWorld(self.config))
            self.service = self.stack.enter_context(RobotService(self.config))
            settings = ZenohSettings(connect=[f"tcp/127.0.0.1:{self.port}"])
            self.session: zenoh.Session = self.stack.enter_context(open_session(settings))
        except BaseException:
            self.stack.close()
            raise
        self.client = RobotClient(self.session, client_id="ws1", timeout_s=5.0)

    def raw(self, key: str, payload: bytes) -> list[zenoh.Reply]:
        return list(self.session.get(key, payload=payload, timeout=3.0))

    def close(self) -> None:
        self.stack.close()

    def wait_started(self) -> None:
        wait_for(lambda: self.client.state().mode is RobotMode.DISABLED, what="start-up")

    def enable_home(self) -> None:
        """``ws1`` enables and homes the robot (and so commands it)."""
        self.client.enable()
        r = self.client.home()
        self.client.wait_motion(r.move_id, timeout_s=10.0)


def no_new_targets(rig: ServiceRig, t0: float) -> None:
    """No RPDO sent since ``t0`` gave a drive a target other than the one it holds."""
    rig.recorder.flush()
    ctrl = rig.service.controller
    assert ctrl is not None
    frames = rig.recorder.since(t0)
    for ax in ctrl.axes:
        sent = {tgt for _, _, tgt in rpdo_frames(frames, ax.drive.node_id)}
        assert sent <= {ax.drive.target_counts}, f"{ax.name} got new targets {sent}"


def no_motion_since(rig: ServiceRig, t0: float) -> None:
    """After a moment for a wrong motion to show: no new targets and the robot still
    ENABLED (not moving)."""
    time.sleep(0.15)
    no_new_targets(rig, t0)
    ctrl = rig.service.controller
    assert ctrl is not None and ctrl.mode is RobotMode.ENABLED
