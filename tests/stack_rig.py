"""The whole simulated system in one test process: simulated drives, robot service, guidance
service with the simulated probe, and a client session connected to both services."""

from __future__ import annotations

import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import zenoh

from client.stack import SimStack
from config.models import RobotConfig
from daemon.guidance.service import GuidanceService
from protocol.client import RobotClient, call
from protocol.keys import Keys
from protocol.messages import (
    JobReply,
    JobRequest,
    JobsReply,
    JobState,
    JobStatus,
    RobotMode,
    SimSceneRequest,
)
from protocol.zenoh_config import ZenohSettings, open_session
from tests.ports import free_port
from tests.robot_rig import make_config, wait_for

TRUTH_GATES = {"what": "test", "passed": True, "failures": [], "checks": [],
               "note": "the simulator's truth, stored by a test"}
"""The gate record of a calibration a test stores by hand from the simulator's truth."""


def stack_config(channel: str, tmp_path: Path, **overrides: Any) -> RobotConfig:
    """Both services and both simulators share ONE test process here, so reconstruction,
    rendering and detection (numpy/scipy holding the GIL) stall the drives' heartbeats: on a
    2-core machine under the whole suite, 0.8-1.6 s without a heartbeat were seen (CI failed
    on it at 250 ms periods). These are guidance tests: the heartbeats are 1 s here, as in
    tests/arm6_rig.py; heartbeat loss is tests/test_robot_safety.py's, at 100 ms
    (``trusbot up`` runs guidance in its own process)."""
    robot_port, guidance_port = free_port(), free_port()
    overrides.setdefault("drive__heartbeat_ms", 1000)
    overrides.setdefault("drive__master_timeout_ms", 4000)
    # the same stalls would starve the beat threads of the in-process clients (the guidance
    # delegate's, a test's presence): the motion dead-man is tests/test_robot_safety.py's and
    # tests/test_robot_service.py's, at the default 200 ms
    overrides.setdefault("access__deadman_timeout_ms", 4000)
    cfg = make_config(channel, tmp_path, port=robot_port, **overrides)
    data = cfg.model_dump(mode="python")
    data["guidance"]["zenoh"]["listen"] = [f"tcp/127.0.0.1:{guidance_port}"]
    data["guidance"]["zenoh"]["connect"] = [f"tcp/127.0.0.1:{robot_port}"]
    data["guidance"]["storage_dir"] = tmp_path / "guidance"
    return RobotConfig.model_validate(data)


class StackRig:
    def __init__(self, channel: str, tmp_path: Path, **overrides: Any) -> None:
        self.config = stack_config(channel, tmp_path, **overrides)
        self.stack = ExitStack()
        try:
            sim = self.stack.enter_context(SimStack(self.config))
            self.world, self.robot_service = sim.world, sim.robot_service
            if sim.guidance is None:
                raise RuntimeError("the simulated stack came up without its guidance service")
            self.guidance: GuidanceService = sim.guidance
            endpoints = self.config.zenoh.listen + self.config.guidance.zenoh.listen
            self.session: zenoh.Session = self.stack.enter_context(
                open_session(ZenohSettings(connect=endpoints))
            )
            self.robot = RobotClient(self.session, client_id="ws1")
            self.keys = Keys(self.config.system.name)
            wait_for(lambda: self.robot.state().mode is RobotMode.DISABLED, what="start-up")
        except BaseException:
            self.stack.close()
            raise

    @property
    def probe_world(self) -> Any:
        return self.guidance.sim_world

    def store_true_probe_calibration(self) -> str:
        """The simulator's true probe calibration (60 and 80 mm depths) stored as the active
        one: tests of what comes after the probe calibration measure that alone."""
        return self.store_truth_probe()

    def store_true_needle_calibration(self) -> str:
        """The simulated world's true needle guide, made with the active probe calibration."""
        probe_id = self.guidance.store.active_ids().get("probe")
        return self.store_truth_needle(str(probe_id))

    def enable_home(self) -> None:
        self.robot.enable()
        r = self.robot.home()
        self.robot.wait_motion(r.move_id, timeout_s=20)

    # -- known-good calibrations (the simulator's truth) and jobs, for the guidance tests ----
    def store_truth_probe(self, depths: tuple[float, ...] = (60.0, 80.0)) -> str:
        """Store the simulated probe's TRUE calibration as the active one, with a passed gate
        record (it stands for a checked calibration), so a test measures what comes after."""
        pm = self.probe_world.probe
        result = {"T_P_I": pm.T_P_I.tolist(), "isocenter_px": list(pm.isocenter_px),
                  "scales_mm_per_px": {f"{d:g}": list(pm.scales(d)) for d in depths},
                  "residual_rms_mm": 0.0}
        return str(self.guidance.store.save("probe", result, {
            "source": "simulator truth (test)", "gates": TRUTH_GATES}))

    def store_truth_needle(self, probe_id: str) -> str:
        """Store the simulated world's TRUE needle guide as the active calibration, made with
        ``probe_id``, with a passed gate record."""
        w = self.probe_world
        result = {"g_P": list(map(float, w.true_guide_g_P)),
                  "q_P_mm": list(map(float, w.true_guide_q_P)), "needle_length_mm": 200.0,
                  "probe_calibration_id": probe_id}
        return str(self.guidance.store.save("needle", result, {
            "source": "simulator truth (test)", "gates": TRUTH_GATES}))

    def start_job(self, name: str, req: Any, client: str = "ws1") -> str:
        r = call(self.session, self.keys.guidance_cmd(name, client), req, JobReply, 5.0)
        return str(r.job.progress.job_id)

    def wait_job(self, job_id: str, timeout_s: float = 180.0) -> JobStatus:
        deadline = time.monotonic() + timeout_s
        while True:
            st = call(self.session, self.keys.guidance_cmd("jobs", "ws1"),
                      JobRequest(job_id=job_id), JobsReply, 5.0).jobs[0]
            if st.progress.state is not JobState.RUNNING:
                return st
            assert time.monotonic() < deadline, f"job {job_id} still at {st.progress.stage}"
            time.sleep(0.3)

    def run_job(self, name: str, req: Any, timeout_s: float = 180.0) -> JobStatus:
        return self.wait_job(self.start_job(name, req), timeout_s)

    def scene(self, name: str) -> None:
        call(self.session, self.keys.guidance_cmd("sim_scene", "ws1"),
             SimSceneRequest(scene=name), JobsReply, 5.0)  # type: ignore[arg-type]

    def recover(self) -> None:
        """After a failed job (which stops the robot): clear the latch and enable again."""
        if self.robot.state().mode is not RobotMode.ENABLED:
            self.robot.clear_fault()
            self.robot.enable()

    def close(self) -> None:
        self.stack.close()

    def __enter__(self) -> StackRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
