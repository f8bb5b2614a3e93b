"""The fixed-probe system (config/sim_arm6.toml) in one test process: six simulated drives, the
robot service running the 6-DoF arm model, the guidance service with the simulated FIXED probe
(simulators/fixed_probe_world.py), and a client session connected to both services.

As in tests/stack_rig.py, both services and both simulators share one process here, so the
drives' heartbeats are longer than in production (``trusbot up`` runs guidance apart)."""

from __future__ import annotations

import tomllib
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import zenoh

from client.stack import SimStack
from config.models import RobotConfig, parse_config
from daemon.guidance.service import GuidanceService
from protocol.client import RobotClient
from protocol.messages import RobotMode
from protocol.zenoh_config import ZenohSettings, open_session
from simulators.fixed_probe_world import SimFixedProbeWorld
from tests.ports import free_port
from tests.robot_rig import wait_for

ARM6_TOML = Path(__file__).resolve().parents[1] / "config" / "sim_arm6.toml"


def arm6_config(channel: str, tmp_path: Path, **guidance: Any) -> RobotConfig:
    """config/sim_arm6.toml on a private CAN channel, free ports and storage under tmp_path."""
    base = parse_config(tomllib.loads(ARM6_TOML.read_text()), str(ARM6_TOML))
    data = base.model_dump(mode="python")
    robot_port, guidance_port = free_port(), free_port()
    data["can"]["channel"] = channel
    data["audit"]["path"] = tmp_path / "audit.jsonl"
    data["zenoh"]["listen"] = [f"tcp/127.0.0.1:{robot_port}"]
    # six drives, two services, the renderer and the job in one process on a shared 2-core
    # machine: whole-process stalls of 0.3-1.3 s were seen while other heavy jobs (VMs) ran.
    # These are calibration tests; heartbeat loss is tests/test_robot_safety.py's, at the
    # production periods (trusbot up --sim --config config/sim_arm6.toml: 200 ms).
    data["drive"]["heartbeat_ms"] = 1000
    data["drive"]["master_timeout_ms"] = 4000
    data["access"]["deadman_timeout_ms"] = 4000  # the beat threads stall with the rest
    data["guidance"]["zenoh"]["listen"] = [f"tcp/127.0.0.1:{guidance_port}"]
    data["guidance"]["zenoh"]["connect"] = [f"tcp/127.0.0.1:{robot_port}"]
    data["guidance"]["storage_dir"] = tmp_path / "guidance"
    data["guidance"].update(guidance)
    return RobotConfig.model_validate(data)


class Arm6Rig:
    def __init__(self, channel: str, tmp_path: Path, **guidance: Any) -> None:
        self.config = arm6_config(channel, tmp_path, **guidance)
        self.stack = ExitStack()
        try:
            sim = self.stack.enter_context(SimStack(self.config))
            self.world, self.robot_service = sim.world, sim.robot_service
            if sim.guidance is None or not isinstance(sim.probe_world, SimFixedProbeWorld):
                raise RuntimeError("an arm6 configuration needs the fixed probe's guidance")
            self.guidance: GuidanceService = sim.guidance
            self.probe_world: SimFixedProbeWorld = sim.probe_world
            endpoints = self.config.zenoh.listen + self.config.guidance.zenoh.listen
            self.session: zenoh.Session = self.stack.enter_context(
                open_session(ZenohSettings(connect=endpoints))
            )
            self.robot = RobotClient(self.session, client_id="ws1")
            wait_for(lambda: self.robot.state().mode is RobotMode.DISABLED, what="start-up")
        except BaseException:
            self.stack.close()
            raise

    @property
    def endpoints(self) -> list[str]:
        return list(self.config.zenoh.listen + self.config.guidance.zenoh.listen)

    def enable_home(self) -> None:
        self.robot.enable()
        r = self.robot.home()
        self.robot.wait_motion(r.move_id, timeout_s=20)

    def close(self) -> None:
        self.stack.close()

    def __enter__(self) -> Arm6Rig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
