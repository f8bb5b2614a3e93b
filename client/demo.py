"""The scripted demo of ``trusbot up --sim --demo``: what a newcomer sees first.

It drives the services through the public client only, exactly as a workstation would:
enable, home, a few joint moves with progress, the needle interlock refusing motion, the
probe calibration, the needle-guide calibration, a rotary 3-D scan of the gelatin phantom,
targeting its most conspicuous inclusion, then stop and clear: calibrate -> scan -> target.

On a fixed-probe system (``[kinematics] model = "arm6"``, e.g. ``--config
config/sim_arm6.toml``) it runs the second paper instead: enable, home, a joint move, the
hand-eye self-calibration (20 fit + 5 validation poses), the interlock, stop and clear.
"""

from __future__ import annotations

import math
import time
from typing import Any, TypeVar

from client.printers import print_probe_calibration, print_state
from client.printing import console
from config.models import RobotConfig
from protocol.base import Message
from protocol.client import RobotClient, call
from protocol.errors import InterlockError, InternalError, TrusbotError
from protocol.keys import Keys
from protocol.messages import (
    CalibrateHandEyeRequest,
    CalibrateNeedleRequest,
    CalibrateProbeRequest,
    JobReply,
    JobRequest,
    JobsReply,
    JobState,
    RobotMode,
    ScanRequest,
    SimSceneRequest,
    TargetRequest,
)
from protocol.results import (
    HandEyeCalibrationResult,
    NeedleCalibrationResult,
    ProbeCalibrationResult,
    ScanResult,
    TargetResult,
)
from protocol.zenoh_config import ZenohSettings, open_session

DEMO_ID = "demo"
"""The demo's name in command keys, audit and dead-man."""

DEMO_POSES_DEG_MM: tuple[tuple[float, float, float, float], ...] = (
    (10.0, 5.0, 30.0, 20.0),
    (-10.0, -5.0, -30.0, 40.0),
    (0.0, 0.0, 0.0, 0.0),
)


def _q(p: tuple[float, float, float, float]) -> list[float]:
    return [math.radians(p[0]), math.radians(p[1]), math.radians(p[2]), p[3]]


ResultT = TypeVar("ResultT", bound=Message)


def _job(session: Any, keys: Keys, name: str, request: Any, kind: type[ResultT]) -> ResultT:
    """Start a guidance job and show its progress (one line per stage change) until it ends."""
    r = call(session, keys.guidance_cmd(name, DEMO_ID), request, JobReply, 10.0)
    job_id = r.job.progress.job_id
    last = ""
    while True:
        st = call(session, keys.guidance_cmd("jobs", DEMO_ID), JobRequest(job_id=job_id), JobsReply,
                  5.0).jobs[0]
        p = st.progress
        line = f"{p.fraction * 100:5.1f} %  {p.stage}: {p.message}"
        if p.stage != last.split(":")[0].split("%")[-1].strip() or p.state is not JobState.RUNNING:
            console.print(line)
            last = line
        if p.state is not JobState.RUNNING:
            break
        time.sleep(0.5)
    if p.state is not JobState.DONE:
        raise InternalError(f"{name} {p.state.value}: {st.error.message if st.error else ''}")
    if not isinstance(st.result, kind):
        raise InternalError(f"{name} ended without a {kind.__name__}")
    return st.result


def _calibrate_probe(session: Any, keys: Keys) -> None:
    res = _job(session, keys, "calibrate_probe", CalibrateProbeRequest(client=DEMO_ID, n_poses=16),
               ProbeCalibrationResult)
    print_probe_calibration(res.calibration, res.calibration_id)


def _scene(session: Any, keys: Keys, scene: str) -> None:
    console.print(f"(lab technician: the {scene} phantom goes in front of the probe)")
    call(session, keys.guidance_cmd("sim_scene", DEMO_ID),
         SimSceneRequest(client=DEMO_ID, scene=scene),  # type: ignore[arg-type]
         JobsReply, 5.0)


def _needle_scan_target(session: Any, keys: Keys) -> None:
    from calib.validation import segment_blobs
    from drivers.volume_io import read_volume

    console.rule("needle-guide calibration (implanted stylet segment)")
    _scene(session, keys, "stylet")
    needle = _job(session, keys, "calibrate_needle", CalibrateNeedleRequest(client=DEMO_ID),
                  NeedleCalibrationResult)
    cal = needle.calibration
    console.print(f"guide direction g_P = {[round(x, 4) for x in cal['g_P']]}, point q_P = "
                  f"{[round(x, 2) for x in cal['q_P_mm']]} mm, stylet "
                  f"{cal['stylet_length_mm']:.1f} mm, stored {needle.calibration_id}")
    console.rule("rotary 3-D scan of the gelatin phantom (-50..50°, 2.5° steps)")
    _scene(session, keys, "gelatin")
    scan = _job(session, keys, "scan", ScanRequest(client=DEMO_ID, start=-50, stop=50, step=2.5,
                                                   spacing_mm=1.0), ScanResult)
    console.print(f"volume {scan.shape} voxels at {scan.spacing_mm[0]} mm -> {scan.path}"
                  f" (probe calibration {scan.probe_calibration_id})")
    vol = read_volume(scan.path)
    blobs = sorted(segment_blobs(vol, 6), key=lambda b: -abs(b.contrast))
    if not blobs:
        raise InternalError("no inclusion segmented in the scan")
    target = [float(x) for x in blobs[0].centre_R_mm]
    console.rule(f"target the most conspicuous inclusion at {[round(x, 1) for x in target]} mm")
    aim = _job(session, keys, "target",
               TargetRequest(client=DEMO_ID, target_R_mm=target, mode="tip"), TargetResult)
    q = aim.q_deg_mm
    console.print(f"aimed: ry {q[0]:.2f}°, rx {q[1]:.2f}°, rz {q[2]:.2f}°, d {q[3]:.2f} mm; "
                  f"insert the {aim.needle_length_mm:.0f} mm needle to the "
                  f"{aim.insertion_depth_mm:.1f} mm mark")


def _handeye(session: Any, keys: Keys, c: RobotClient) -> list[float]:
    """The arm's part: one joint move, then the hand-eye job; returns a pose (5° from where the
    arm ends) for the interlock to refuse."""
    from client.handeye_cli import print_handeye_calibration
    from daemon.handeye_files import HandEyeCalibration

    st = c.state()
    q = [j.setpoint for j in st.joints]
    q[0] += math.radians(10.0)
    console.rule("move: joint q1 by 10°")
    r = c.move_joints(q)
    end = c.wait_motion(r.move_id, timeout_s=60.0)
    if (end.last_motion or {}).get("result") != "done":
        raise InternalError(f"move ended {end.last_motion}")
    console.rule("hand-eye self-calibration: the rod through the fixed probe's image plane")
    res = _job(session, keys, "calibrate_handeye", CalibrateHandEyeRequest(client=DEMO_ID),
               HandEyeCalibrationResult)
    console.print(f"hand-eye calibration {res.calibration_id} (active)")
    print_handeye_calibration(HandEyeCalibration.model_validate(res.calibration))
    q = [j.setpoint for j in c.state().joints]
    q[0] += math.radians(5.0)  # anywhere but where it is
    return q


def _trus(session: Any, keys: Keys, c: RobotClient) -> None:
    """The TRUS robot's part: moves, probe and needle calibration, scan, target."""
    for pose in DEMO_POSES_DEG_MM:
        console.rule(f"move to ry {pose[0]}°, rx {pose[1]}°, rz {pose[2]}°, d {pose[3]} mm")
        r = c.move_joints(_q(pose))
        st = c.wait_motion(r.move_id, timeout_s=60.0)
        if (st.last_motion or {}).get("result") != "done":
            raise InternalError(f"move ended {st.last_motion}")
        err = max(
            abs(j.position - g) * (180 / math.pi if j.unit == "rad" else 1.0)
            for j, g in zip(st.joints, _q(pose), strict=True)
        )
        console.print(f"reached in {r.duration_s:.2f} s, worst joint error {err:.3f} (deg/mm)")
    console.rule("probe calibration (plane rig in the water tank)")
    _calibrate_probe(session, keys)
    _needle_scan_target(session, keys)


def run_demo(config: RobotConfig) -> int:
    settings = ZenohSettings(
        mode="peer", connect=list(config.zenoh.listen) + list(config.guidance.zenoh.listen)
    )
    with open_session(settings) as session:
        c = RobotClient(session, system=config.system.name, client_id="demo")
        presence = c.declare_presence()  # the dead-man: motions and jobs stop if we vanish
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
            c.wait_motion(r.move_id, timeout_s=60.0)
            keys = Keys(config.system.name)
            if config.kinematics.model == "arm6":
                blocked = _handeye(session, keys, c)
            else:
                _trus(session, keys, c)
                blocked = _q(DEMO_POSES_DEG_MM[0])
            console.rule("needle-inserted interlock")
            c.set_interlock(True)
            try:
                c.move_joints(blocked)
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
        finally:
            presence.undeclare()  # its beats end before the session does
    console.print("[green]demo finished[/green]")
    return 0
