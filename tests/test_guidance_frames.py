"""The guidance service's frames: what the simulated probe sees at the robot's true pose,
paired with the robot's measured state, streamed without stalling commands."""

from __future__ import annotations

import base64
import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
import zenoh

from calib.lines import detect_line
from daemon.guidance.frames import frame_from_sample
from protocol.client import call
from protocol.keys import Keys
from protocol.messages import EmptyRequest, FrameInfo, FrameReply
from tests.robot_rig import wait_for
from tests.stack_rig import StackRig

pytestmark = pytest.mark.slow  # end to end on the whole simulated stack: `pytest -m slow`

KEYS = Keys("sim")


@pytest.fixture
def rig(channel: str, tmp_path: Path) -> Iterator[StackRig]:
    with StackRig(channel, tmp_path) as r:
        yield r


def _paired(rig: StackRig) -> bool:
    f = rig.guidance.frames.latest() if rig.guidance.frames is not None else None
    return f is not None and f.info.T_R_P is not None


def _frame(rig: StackRig) -> FrameReply:
    wait_for(lambda: _paired(rig), what="a frame paired with a robot state")
    return call(rig.session, KEYS.guidance_cmd("frame", "ws1"), EmptyRequest(), FrameReply, 5.0)


def _true_line_v(rig: StackRig) -> float:
    """Where the simulator's truth puts the plane line, at the image's centre column."""
    world = rig.probe_world
    truth = world.sim.truth(world.true_T_W_P(), world.depth_mm, world.gain_db)
    line = truth.line
    assert line is not None
    (u0, v0), (du, dv) = line.point_px, line.direction_px
    return float(v0 + (359.5 - u0) * dv / du)


def test_frame_shows_the_plane_where_the_truth_says(rig: StackRig) -> None:
    reply = _frame(rig)
    image = cv2.imdecode(
        np.frombuffer(base64.b64decode(reply.png_base64), np.uint8), cv2.IMREAD_GRAYSCALE
    )
    assert image.shape == (576, 720)
    det = detect_line(image)
    assert det is not None
    # 0.5 px: the detector's error at default noise is ~0.05 px RMS (bench/detect.py)
    assert abs(det.v_at(359.5) - _true_line_v(rig)) < 0.5
    assert reply.info.T_R_P is not None and reply.info.depth_mm == 60.0


def test_frames_follow_the_robot_and_carry_its_measured_pose(rig: StackRig) -> None:
    rig.enable_home()
    v_before = _true_line_v(rig)
    # ry tilts the image plane against the plane rig (at ry = 0, rx turns about its normal)
    r = rig.robot.move_joints([math.radians(8), 0.0, 0.0, 10.0])
    st = rig.robot.wait_motion(r.move_id)
    time.sleep(0.3)
    v_after = _true_line_v(rig)
    assert abs(v_after - v_before) > 5.0  # the view really changed
    reply = _frame(rig)
    image = cv2.imdecode(
        np.frombuffer(base64.b64decode(reply.png_base64), np.uint8), cv2.IMREAD_GRAYSCALE
    )
    det = detect_line(image)
    assert det is not None and abs(det.v_at(359.5) - v_after) < 0.5
    assert reply.info.joints is not None
    now = rig.robot.state()  # settled: the frame's pose is the measured one, not a command
    assert st.last_motion is not None and st.last_motion["result"] == "done"
    assert np.allclose(reply.info.joints, [j.position for j in now.joints], atol=1e-3)
    assert reply.info.robot_moving is False


def test_slow_viewer_never_stalls_commands(rig: StackRig) -> None:
    got: list[FrameInfo] = []
    stop = threading.Event()
    sub = rig.session.declare_subscriber(KEYS.frame, zenoh.handlers.RingChannel(1))

    def slow_viewer() -> None:
        while not stop.is_set():
            s = sub.try_recv()
            if s is not None:
                _img, info = frame_from_sample(s)
                got.append(info)
            time.sleep(0.5)  # a viewer far slower than the frame rate

    t = threading.Thread(target=slow_viewer)
    t.start()
    try:
        times = []
        t_end = time.monotonic() + 2.5  # five of the viewer's half-second naps
        while time.monotonic() < t_end:
            t0 = time.perf_counter()
            rig.robot.state()
            _frame(rig)
            times.append(time.perf_counter() - t0)
            time.sleep(0.02)
        assert max(times) < 1.0  # answered throughout, not queued behind the viewer
    finally:
        stop.set()
        t.join()
        sub.undeclare()
    assert got and got[-1].width == 720
    assert got[-1].seq > got[0].seq


def test_record_live_frames_as_plus_sequence(rig: StackRig, tmp_path: Path) -> None:
    from client.cli import record_frames
    from drivers.sequence_io import read_sequence

    wait_for(lambda: _paired(rig), what="paired frames")
    out = tmp_path / "live.igs.mha"
    n = record_frames(rig.session, "sim", out, 5, timeout_s=10.0)
    assert n == 5
    seq = read_sequence(out)
    assert seq.images.shape == (5, 576, 720)
    assert np.all(np.diff(seq.timestamps_s) > 0)
    T = seq.transforms["ProbeToReferenceTransform"]
    assert T.shape == (5, 4, 4)
    st = rig.robot.state()
    assert st.T_R_P is not None
    assert np.allclose(T[-1], np.asarray(st.T_R_P), atol=1e-6)  # robot at rest at home
