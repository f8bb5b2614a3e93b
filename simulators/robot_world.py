"""The simulated TRUS robot: one simulated CiA 402 drive per joint of the robot config on the
configured CAN channel (all on one :class:`SimBus`), ticked by one runner, with the true joint
positions published under the ``sim/`` keys (only simulators read them; the guidance simulator
renders from them)."""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from typing import Any

import zenoh

from config.models import RobotConfig
from protocol.keys import Keys
from simulators.cia402.drive import DriveTruth, SimBus, SimDrive, SimDriveRunner

log = logging.getLogger(__name__)


class SimRobotWorld:
    """Context manager: drives up and ticking on enter, closed on exit."""

    def __init__(self, config: RobotConfig, truth_hz: float = 50.0) -> None:
        self.config = config
        self._truth_hz = truth_hz
        self._stack = ExitStack()
        self.drives: dict[str, SimDrive] = {}
        self.runner: SimDriveRunner | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def __enter__(self) -> SimRobotWorld:
        cfg = self.config
        try:
            bus = SimBus(interface=cfg.can.interface, channel=cfg.can.channel)
            self._stack.callback(bus.close)
            for i, j in enumerate(cfg.joints):
                drive = SimDrive(
                    j.node_id,
                    bus=bus,
                    seed=cfg.sim.seed * 1000 + i,
                    encoder_noise_counts=cfg.sim.encoder_noise_counts,
                    # the robot stands at its home position when switched on: homing by
                    # method 35/37 ("here is home") then makes measured = true positions
                    position_counts=j.home_position * j.to_internal * j.counts_per_unit,
                )
                self._stack.callback(drive.close)
                self.drives[j.name] = drive
            self.runner = SimDriveRunner(self.drives.values(), rate_hz=cfg.sim.tick_hz)
            self.runner.start()
            self._stack.callback(self.runner.stop)
        except BaseException:
            self._stack.close()
            raise
        return self

    def drive(self, joint: str) -> SimDrive:
        return self.drives[joint]

    def truth(self, joint: str) -> DriveTruth:
        return self.drives[joint].truth()

    def true_joints(self) -> list[float]:
        """True joint positions (rad or mm, the config's joint order) from the motors' true
        continuous positions."""
        out = []
        for j in self.config.joints:
            out.append(self.drives[j.name].truth().position_counts / j.counts_per_unit)
        return out

    def truth_message(self) -> dict[str, Any]:
        return {
            "mono_time": time.monotonic(),
            "joints": [j.name for j in self.config.joints],
            "q_true": self.true_joints(),
            "states": [self.drives[j.name].truth().state.name for j in self.config.joints],
        }

    @contextmanager
    def publishing_truth(self, session: zenoh.Session, keys: Keys) -> Iterator[None]:
        """Publish ``sim/robot/joints`` at ``truth_hz`` while the context lasts: entered after
        the session, it stops before the session closes."""
        self._publish_truth(session, keys)
        try:
            yield
        finally:
            self.stop_truth()

    def _publish_truth(self, session: zenoh.Session, keys: Keys) -> None:
        pub = session.declare_publisher(keys.sim("robot", "joints"))

        def run() -> None:
            period = 1.0 / self._truth_hz
            while not self._stop.wait(period):
                try:
                    pub.put(json.dumps(self.truth_message()).encode())
                except Exception:
                    log.exception("truth publish failed")
            pub.undeclare()

        self._thread = threading.Thread(target=run, name="sim-truth", daemon=True)
        self._thread.start()

    def stop_truth(self) -> None:
        """Stop publishing truth (the end of :meth:`publishing_truth`; the world's close)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def close(self) -> None:
        self.stop_truth()
        self._stack.close()

    def __exit__(self, *exc: object) -> None:
        self.close()
