"""Frame grabbers: the common interface, the registry, and each backend (sim, opencv on a video
file written here, sequence replay), with drop accounting, timing, reconnect and clean close.

The autouse ``no_leaked_threads`` fixture (conftest.py) fails any test that leaves a grab
thread running."""

from __future__ import annotations

import itertools
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from drivers.grabber import (
    BACKENDS,
    Frame,
    FrameGrabber,
    GrabberClosedError,
    GrabberEndOfStream,
    GrabberError,
    GrabberInitError,
    GrabberOperationError,
    GrabberTimeoutError,
    open_grabber,
)
from drivers.sequence_io import SequenceWriter, write_sequence
from simulators.ultrasound import (
    PlaneRig,
    ProbeModel,
    UltrasoundSimulator,
    plane_tank_scene,
    probe_pose_for_plane,
)

H, W = 48, 64
RenderOut = tuple[NDArray[np.uint8], NDArray[np.float64] | None, float | None]


def gray_render(value: int = 100) -> Callable[[float], RenderOut]:
    def render(now: float) -> RenderOut:
        T = np.eye(4)
        T[0, 3] = now
        return np.full((H, W), value, np.uint8), T, 60.0
    return render


def drain(g: FrameGrabber, pause_s: float = 0.0,
          check: Callable[[Frame], bool] = lambda f: True) -> list[Frame]:
    """Grab until the end of the stream; each frame must pass ``check``."""
    frames: list[Frame] = []
    end: GrabberEndOfStream | None = None
    while end is None:
        try:
            frames.append(g.grab(2.0))
        except GrabberEndOfStream as exc:
            end = exc
            break
        assert check(frames[-1]), frames[-1]
        time.sleep(pause_s)
    assert "end of" in str(end) and g.source in str(end)
    return frames


# -- interface and registry ------------------------------------------------------------------


def test_registry_names_and_unknown_backend() -> None:
    assert set(BACKENDS) == {"opencv", "sim", "sequence"}
    with pytest.raises(GrabberInitError, match=r"unknown frame-grabber backend 'dshow'.*opencv"):
        open_grabber("dshow")


def test_backends_are_imported_only_when_chosen() -> None:
    code = ("import sys, numpy as np\n"
            "import drivers.grabber as g\n"
            "with g.open_grabber('sim', render=lambda t: (np.zeros((4, 4), np.uint8), None, None),"
            " fps=100) as s:\n"
            "    s.grab(1.0)\n"
            "loaded = [m for m in ('drivers.grabber.opencv', 'drivers.grabber.sequence',"
            " 'drivers.sequence_io', 'cv2') if m in sys.modules]\n"
            "assert not loaded, loaded\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60,
                   cwd=Path(__file__).resolve().parents[1])


def test_lifecycle_close_twice_and_context_manager() -> None:
    g = open_grabber("sim", render=gray_render(), fps=100.0)
    assert isinstance(g, FrameGrabber) and not g.started
    with pytest.raises(GrabberError, match="not started"):
        g.grab(0.1)
    with g:
        assert g.started
        f = g.grab(1.0)
        assert isinstance(f, Frame) and f.source == "sim"
    assert g.closed
    g.close()
    g.close()
    with pytest.raises(GrabberClosedError):
        g.grab(0.1)
    with pytest.raises(GrabberClosedError):
        g.start()
    never_started = open_grabber("sim", render=gray_render())
    never_started.close()
    never_started.close()


def test_frames_are_read_only_and_validated() -> None:
    with open_grabber("sim", render=gray_render(), fps=100.0) as g:
        f = g.grab(1.0)
    assert f.image.shape == (H, W) and f.image.dtype == np.uint8
    assert f.T_R_P is not None and f.T_R_P.shape == (4, 4) and f.depth_mm == 60.0
    with pytest.raises(ValueError, match="read-only"):
        f.image[0, 0] = 1
    with pytest.raises(ValueError, match="read-only"):
        f.T_R_P[0, 0] = 1.0
    assert abs(f.wall_time_s - (time.time() - (time.monotonic() - f.timestamp_s))) < 0.05


def test_colour_frames_become_grey() -> None:
    bgr = np.zeros((H, W, 3), np.uint8)
    bgr[..., 2] = 255  # pure red in BGR order

    with open_grabber("sim", render=lambda t: (bgr, None, None), fps=100.0) as g:
        f = g.grab(1.0)
    assert f.image.shape == (H, W)
    assert int(f.image[0, 0]) == 76  # 0.299 * 255, as OpenCV's BGR2GRAY
    assert f.T_R_P is None and f.depth_mm is None


@pytest.mark.parametrize(("out", "message"), [
    ((np.zeros((H, W), np.float32), None, None), "dtype float32"),
    ((np.zeros((H, W, 2), np.uint8), None, None), "shape"),
    ((np.zeros((H, W), np.uint8), np.eye(3), None), "T_R_P has shape"),
    ((np.zeros((H, W), np.uint8), np.full((4, 4), np.nan), None), "non-finite"),
    ((np.zeros((H, W), np.uint8), None, -5.0), "depth_mm"),
])
def test_bad_render_output_is_refused(out: RenderOut, message: str) -> None:
    with open_grabber("sim", render=lambda t: out, fps=100.0, name="sim:probe") as g, \
            pytest.raises(GrabberOperationError, match=message) as info:
        g.grab(1.0)
    assert "sim:probe" in str(info.value)


def test_render_exception_is_wrapped() -> None:
    def boom(now: float) -> RenderOut:
        raise RuntimeError("scene exploded")
    with open_grabber("sim", render=boom, fps=100.0) as g, \
            pytest.raises(GrabberOperationError, match="scene exploded"):
        g.grab(1.0)


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="fps"):
        open_grabber("sim", render=gray_render(), fps=0)
    with open_grabber("sim", render=gray_render(), fps=100.0) as g, \
            pytest.raises(ValueError, match="timeout_s"):
        g.grab(-1.0)


# -- sim ---------------------------------------------------------------------------------------


def test_sim_frame_rate_fast_consumer() -> None:
    fps = 50.0
    with open_grabber("sim", render=gray_render(), fps=fps) as g:
        t_start = time.monotonic()
        frames = [g.grab(1.0) for _ in range(10)]
        elapsed = time.monotonic() - t_start
        stats = g.stats
    assert [f.sequence for f in frames] == list(range(10))
    assert [f.dropped for f in frames] == [0] * 10
    dts = np.diff([f.timestamp_s for f in frames])
    assert np.allclose(dts, 1.0 / fps, atol=1e-9)  # scheduled, not jittered
    assert 9 / fps - 0.01 <= elapsed < 9 / fps + 1.0
    assert all(f.T_R_P is not None and f.T_R_P[0, 3] == f.timestamp_s for f in frames)
    assert (stats.frames, stats.dropped, stats.reconnects) == (10, 0, 0)


def test_sim_slow_consumer_drops_and_counts() -> None:
    fps = 100.0
    with open_grabber("sim", render=gray_render(), fps=fps) as g:
        frames = []
        for _ in range(6):
            frames.append(g.grab(1.0))
            time.sleep(0.035)
        stats = g.stats
    index = [round((f.timestamp_s - frames[0].timestamp_s) * fps) for f in frames]
    first = frames[0].dropped  # frames due before the first grab
    assert [f.dropped - first for f in frames] == [i - k for k, i in enumerate(index)]
    assert all(b - a >= 3 for a, b in itertools.pairwise(index))  # 35 ms at 100 Hz
    assert stats.frames == 6 and stats.dropped == frames[-1].dropped >= 10


def test_sim_timeout_and_close_from_another_thread() -> None:
    with open_grabber("sim", render=gray_render(), fps=1.0) as g:
        g.grab(1.0)  # frame 0 is due at start
        t0 = time.monotonic()
        with pytest.raises(GrabberTimeoutError, match=r"no frame within 0\.05 s"):
            g.grab(0.05)
        assert time.monotonic() - t0 < 0.5
        threading.Timer(0.1, g.close).start()
        t0 = time.monotonic()
        with pytest.raises(GrabberClosedError):
            g.grab(5.0)
        assert time.monotonic() - t0 < 1.0
    time.sleep(0.05)  # let the Timer thread finish


# -- opencv ------------------------------------------------------------------------------------

N_VIDEO = 20
VIDEO_FPS = 25.0


def value(i: int) -> int:
    return 5 + 12 * i


def write_video(path: Path, n: int = N_VIDEO) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), VIDEO_FPS, (W, H),
                             isColor=False)
    assert writer.isOpened()
    for i in range(n):
        writer.write(np.full((H, W), value(i), np.uint8))
    writer.release()
    return path


@pytest.fixture
def video(tmp_path: Path) -> Path:
    return write_video(tmp_path / "clip.avi")


def frame_index(f: Frame) -> int:
    return round((float(f.image.mean()) - 5) / 12)


def test_opencv_video_file_reads_every_frame_then_ends(video: Path) -> None:
    with open_grabber("opencv", device=str(video)) as g:
        assert g.mode == "sequential"  # type: ignore[attr-defined]
        frames = [g.grab(2.0) for _ in range(N_VIDEO)]
        with pytest.raises(GrabberEndOfStream, match=f"after {N_VIDEO} frames"):
            g.grab(1.0)
        stats = g.stats
    assert [frame_index(f) for f in frames] == list(range(N_VIDEO))
    assert all(f.image.shape == (H, W) and f.image.dtype == np.uint8 for f in frames)
    assert [f.sequence for f in frames] == list(range(N_VIDEO)) and frames[-1].dropped == 0
    media = [f.device_time_s for f in frames]
    assert media == pytest.approx([i / VIDEO_FPS for i in range(N_VIDEO)], abs=1e-3)
    ts = [f.timestamp_s for f in frames]
    assert all(a < b for a, b in itertools.pairwise(ts))
    assert frames[0].source == f"opencv:{video}"
    assert (stats.frames, stats.dropped, stats.reconnects) == (N_VIDEO, 0, 0)


def test_opencv_video_file_loops(video: Path) -> None:
    with open_grabber("opencv", device=video.as_posix(), on_eof="loop") as g:
        frames = [g.grab(2.0) for _ in range(N_VIDEO + 5)]
    assert [frame_index(f) for f in frames] == list(range(N_VIDEO)) + list(range(5))
    assert frames[N_VIDEO].device_time_s == pytest.approx(0.0, abs=1e-3)
    assert frames[-1].dropped == 0 and frames[-1].sequence == N_VIDEO + 4


def test_opencv_reconnects_with_backoff_after_the_device_disappears(video: Path) -> None:
    gone = video.with_name("away.avi")
    with open_grabber("opencv", device=str(video), on_eof="reconnect",
                      backoff_initial_s=0.02, backoff_max_s=0.1) as g:
        first = [g.grab(2.0) for _ in range(N_VIDEO)]
        video.rename(gone)  # the device vanishes
        with pytest.raises(GrabberTimeoutError):
            g.grab(0.3)
        assert g.stats.reconnects == 0
        gone.rename(video)  # and comes back
        again = [g.grab(2.0) for _ in range(3)]
        stats = g.stats
    assert [frame_index(f) for f in first + again] == [*range(N_VIDEO), 0, 1, 2]
    assert again[0].sequence == N_VIDEO and again[-1].dropped == 0
    assert stats.reconnects == 1 and stats.frames == N_VIDEO + 3


def test_opencv_gives_up_after_max_reconnect_attempts(video: Path) -> None:
    with open_grabber("opencv", device=str(video), on_eof="reconnect", backoff_initial_s=0.01,
                      backoff_max_s=0.01, max_reconnect_attempts=3) as g:
        for _ in range(N_VIDEO):
            g.grab(2.0)
        video.unlink()
        with pytest.raises(GrabberInitError, match=r"is gone; 3 reconnect attempts") as info:
            g.grab(2.0)
    assert str(video) in str(info.value)


def test_opencv_latest_mode_keeps_the_newest_and_counts_overwritten(video: Path) -> None:
    with open_grabber("opencv", device=str(video), mode="latest") as g:
        time.sleep(0.3)  # the grab thread decodes the whole clip meanwhile
        frames = drain(g)
        stats = g.stats
    assert frames and frame_index(frames[-1]) == N_VIDEO - 1
    assert stats.frames + stats.dropped == N_VIDEO  # every frame delivered or overwritten
    assert stats.dropped > 0 and frames[-1].dropped == stats.dropped
    assert not [t for t in threading.enumerate() if t.name.startswith("grabber-opencv:")]


def test_opencv_missing_device_is_named(tmp_path: Path) -> None:
    missing = tmp_path / "no" / "video9"
    g = open_grabber("opencv", device=str(missing))
    with pytest.raises(GrabberInitError, match="no such file or device") as info:
        g.start()
    assert str(missing) in str(info.value) and g.closed
    g.close()
    with pytest.raises(GrabberInitError, match="cannot open device 57"):
        open_grabber("opencv", device="57", api="v4l2").start()


# -- sequence replay ---------------------------------------------------------------------------

N_SEQ = 8
DT = 0.04


def seq_file(tmp_path: Path, dt: float = DT) -> Path:
    rng = np.random.default_rng(7)
    images = np.stack([np.full((H, W), value(i), np.uint8) for i in range(N_SEQ)])
    ts = 1000.0 + dt * np.arange(N_SEQ)
    poses = np.tile(np.eye(4), (N_SEQ, 1, 1))
    poses[:, :3, 3] = rng.normal(size=(N_SEQ, 3))
    statuses = ["OK"] * N_SEQ
    statuses[2] = "INVALID"
    image_statuses = ["OK"] * N_SEQ
    image_statuses[5] = "INVALID"
    return write_sequence(tmp_path / "replay.igs.mha", images, ts,
                          {"ProbeToReferenceTransform": poses},
                          transform_statuses={"ProbeToReferenceTransform": statuses},
                          image_statuses=image_statuses,
                          frame_fields=[{"DepthMm": "80"}] * N_SEQ)


def test_sequence_replays_in_real_time_in_order(tmp_path: Path) -> None:
    path = seq_file(tmp_path)
    with open_grabber("sequence", path=path) as g:
        frames = drain(g, check=lambda f: time.monotonic() >= f.timestamp_s)  # not early
    played = [frame_index(f) for f in frames]
    assert played == [0, 1, 2, 3, 4, 6, 7]  # frame 5's image is INVALID
    assert [f.device_time_s for f in frames] == [1000.0 + DT * i for i in played]
    ts = np.array([f.timestamp_s for f in frames])
    rel = ts - ts[0]
    assert np.allclose(rel, np.array(played) * DT, atol=1e-9)  # scheduled times
    assert frames[-1].dropped == 0
    assert frames[2].T_R_P is None and frames[3].T_R_P is not None  # pose INVALID in frame 2
    assert frames[0].depth_mm == 80.0


def test_sequence_speed_and_slow_consumer(tmp_path: Path) -> None:
    path = seq_file(tmp_path, dt=0.05)
    with open_grabber("sequence", path=path, speed=2.0) as g:
        a, b = g.grab(1.0), g.grab(1.0)
    assert b.timestamp_s - a.timestamp_s == pytest.approx(0.025, abs=1e-9)
    with open_grabber("sequence", path=path) as g:
        frames = drain(g, pause_s=0.12)
    played = [frame_index(f) for f in frames]
    assert played == sorted(played) and played[-1] == 7
    assert frames[-1].dropped == 7 - len(frames) and frames[-1].dropped >= 2


def test_sequence_as_fast_as_possible_with_loop(tmp_path: Path) -> None:
    path = seq_file(tmp_path)
    with open_grabber("sequence", path=path, realtime=False, loop=True) as g:
        t0 = time.monotonic()
        frames = [g.grab(1.0) for _ in range(16)]
        elapsed = time.monotonic() - t0
    assert elapsed < 0.5
    assert [frame_index(f) for f in frames] == [0, 1, 2, 3, 4, 6, 7] * 2 + [0, 1]
    assert [f.sequence for f in frames] == list(range(16)) and frames[-1].dropped == 0


def test_sequence_real_time_loop(tmp_path: Path) -> None:
    path = seq_file(tmp_path, dt=0.01)
    with open_grabber("sequence", path=path, loop=True) as g:
        frames = [g.grab(1.0) for _ in range(9)]
    assert [frame_index(f) for f in frames][:9] == [0, 1, 2, 3, 4, 6, 7, 0, 1]
    lap = frames[7].timestamp_s - frames[0].timestamp_s
    assert lap == pytest.approx(8 * 0.01, abs=1e-9)  # span 0.07 s + one frame interval


def test_sequence_bad_files_are_init_errors(tmp_path: Path) -> None:
    with pytest.raises(GrabberInitError, match="no such file"):
        open_grabber("sequence", path=tmp_path / "nothing.mha").start()
    bad = tmp_path / "bad.mha"
    bad.write_text("ObjectType = Image\nNDims = 3\nElementType = MET_UCHAR\n"
                   "ElementDataFile = LOCAL\n")
    with pytest.raises(GrabberInitError, match="DimSize: missing"):
        open_grabber("sequence", path=bad).start()
    path = seq_file(tmp_path)
    with pytest.raises(GrabberInitError, match="no transform 'StylusToTrackerTransform'"):
        open_grabber("sequence", path=path, pose_transform="StylusToTrackerTransform").start()


def test_ultrasound_simulator_through_sim_record_and_replay(tmp_path: Path) -> None:
    """The lead's plumbing in miniature: the ultrasound simulator behind ``sim``, recorded to
    a PLUS file, replayed by ``sequence`` with the same pixels, poses and depth."""
    sim = UltrasoundSimulator(plane_tank_scene(), ProbeModel(), seed=1)
    rig = sim.scene.phantoms[0]
    assert isinstance(rig, PlaneRig)
    T_W_P = probe_pose_for_plane(sim.probe, rig, 30.0, np.deg2rad(5))

    def render(now: float) -> RenderOut:
        image, _truth = sim.render(T_W_P, depth_mm=60.0, gain_db=0.0)
        return image, T_W_P, 60.0  # W stands in for R here

    path = tmp_path / "us.igs.mha"
    with open_grabber("sim", render=render, fps=20.0) as g, \
            SequenceWriter(path, compress=True) as w:
        live = [g.grab(2.0) for _ in range(3)]
        for f in live:
            w.add(f)
    assert live[0].image.shape == (576, 720)
    with open_grabber("sequence", path=path, realtime=False) as g:
        replay = drain(g)
    assert len(replay) == 3
    for a, b in zip(live, replay, strict=True):
        assert np.array_equal(a.image, b.image)
        assert a.T_R_P is not None and b.T_R_P is not None
        assert np.array_equal(a.T_R_P, b.T_R_P)
        assert b.device_time_s == a.timestamp_s and b.depth_mm == 60.0
