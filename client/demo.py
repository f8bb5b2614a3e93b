"""The scripted demo of ``trusbot up --sim --demo``: what a newcomer sees first.

It drives the services through the public client only, exactly as a workstation would:
enable, home, a few joint moves with progress, the needle interlock refusing motion, the
probe calibration job (checked against the simulator's ground truth), then stop and clear.
"""

from __future__ import annotations

import math
import time

from rich.console import Console

from daemon.config import RobotConfig
from protocol.client import RobotClient
from protocol.errors import InterlockError, TrusbotError
from protocol.messages import RobotMode
from protocol.zenoh_config import ZenohSettings, open_session

console = Console()

DEMO_POSES_DEG_MM: tuple[tuple[float, float, float, float], ...] = (
    (10.0, 5.0, 30.0, 20.0),
    (-10.0, -5.0, -30.0, 40.0),
    (0.0, 0.0, 0.0, 0.0),
)


def _q(p: tuple[float, float, float, float]) -> list[float]:
    return [math.radians(p[0]), math.radians(p[1]), math.radians(p[2]), p[3]]


def _calibrate_probe(session: object, config: RobotConfig) -> bool:
    from client.cli import print_probe_calibration
    from protocol.client import call
    from protocol.keys import Keys
    from protocol.messages import CalibrateProbeRequest, JobReply, JobRequest, JobsReply, JobState

    keys = Keys(config.system.name)
    r = call(session, keys.guidance_cmd("calibrate_probe"),  # type: ignore[arg-type]
             CalibrateProbeRequest(client="demo", n_poses=16), JobReply, 10.0)
    job_id = r.job.progress.job_id
    while True:
        st = call(session, keys.guidance_cmd("jobs"), JobRequest(job_id=job_id),  # type: ignore[arg-type]
                  JobsReply, 5.0).jobs[0]
        p = st.progress
        console.print(f"\r{p.fraction * 100:5.1f} %  {p.stage}: {p.message}" + " " * 20, end="")
        if p.state is not JobState.RUNNING:
            console.print()
            break
        time.sleep(0.5)
    if st.progress.state is not JobState.DONE or st.result is None:
        console.print(f"[red]calibration {st.progress.state.value}: {st.error}[/red]")
        return False
    print_probe_calibration(st.result["calibration"], st.result["calibration_id"])
    return True


def run_demo(config: RobotConfig) -> int:
    from client.cli import print_state

    settings = ZenohSettings(
        mode="peer", connect=list(config.zenoh.listen) + list(config.guidance.zenoh.listen)
    )
    with open_session(settings) as session:
        c = RobotClient(session, system=config.system.name, client_id="demo")
        try:
            deadline = time.monotonic() + 10.0
            while c.state().mode is RobotMode.STARTING:
                if time.monotonic() > deadline:
                    console.print("[red]robot service did not finish start-up[/red]")
                    return 1
                time.sleep(0.1)
            console.rule("enable and home")
            c.enable()
            r = c.home()
            assert r.move_id is not None
            c.wait_motion(r.move_id, timeout_s=60.0)
            for pose in DEMO_POSES_DEG_MM:
                console.rule(f"move to ry {pose[0]}°, rx {pose[1]}°, rz {pose[2]}°, d {pose[3]} mm")
                r = c.move_joints(_q(pose))
                assert r.move_id is not None
                st = c.wait_motion(r.move_id, timeout_s=60.0)
                if (st.last_motion or {}).get("result") != "done":
                    console.print(f"[red]move ended {st.last_motion}[/red]")
                    return 1
                err = max(
                    abs(j.position - g) * (180 / math.pi if j.unit == "rad" else 1.0)
                    for j, g in zip(st.joints, _q(pose), strict=True)
                )
                console.print(
                    f"reached in {r.duration_s:.2f} s, worst joint error {err:.3f} (deg/mm)"
                )
            console.rule("probe calibration (plane rig in the water tank)")
            if not _calibrate_probe(session, config):
                return 1
            console.rule("needle-inserted interlock")
            c.set_interlock(True)
            try:
                c.move_joints(_q(DEMO_POSES_DEG_MM[0]))
                console.print("[red]move was accepted with the needle inserted[/red]")
                return 1
            except InterlockError as exc:
                console.print(f"refused as it must be: {exc.message}")
            c.set_interlock(False)
            console.rule("stop and clear")
            c.stop()
            c.clear_fault()
            print_state(c.state())
        except TrusbotError as exc:
            console.print(f"[red]demo failed: {exc}[/red]")
            return 1
    console.print("[green]demo finished[/green]")
    return 0
