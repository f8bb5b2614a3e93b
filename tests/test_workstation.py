"""Unit tests of the workstation bridge (workstation/): roles bound at connection, forged control
refused, STOP, the disconnect dead-man, readable errors, credit-based frame decimation, click to
target with confirmation, and the geometry of the guide overlay and the slices. The services
are a fake here; tests/test_workstation_e2e.py runs the real stack in a browser."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections.abc import Iterator
from typing import Any

import cv2
import numpy as np
import pytest
from starlette.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from protocol.errors import NotFoundError, WrongStateError
from protocol.messages import (
    CalibrationReply,
    Interlocks,
    JobProgress,
    JobReply,
    JobsReply,
    JobState,
    JobStatus,
    RobotMode,
    RobotState,
)
from protocol.results import JobResult, TargetResult
from workstation.geometry import VolumeView, calibration_summary, guide_overlay
from workstation.server import (
    FRAME_KIND,
    Hub,
    create_app,
    encode_frame,
    page,
    unpack_binary,
)

TOKEN = "secret-token"


def robot_state(mode: RobotMode = RobotMode.ENABLED, commander: str | None = None) -> RobotState:
    return RobotState(system="sim", seq=1, mono_time=1.0, wall_time=1.0, mode=mode, homed=True,
                      joints=[], interlocks=Interlocks(), faults=[], loop_rate_hz=100.0,
                      loop_overruns=0, commander=commander)


class FakeToken:
    def __init__(self, log: list[Any], who: str) -> None:
        self.log, self.who = log, who

    def undeclare(self) -> None:
        self.log.append(("undeclare", self.who))


class FakeRobot:
    def __init__(self, log: list[Any], who: str) -> None:
        self.log, self.who = log, who

    def __getattr__(self, name: str) -> Any:
        def method(*args: Any, **kwargs: Any) -> Any:
            self.log.append(("robot", self.who, name, args))
            if name == "wait_motion":
                return robot_state()
            if name == "home":
                from protocol.messages import CommandReply

                return CommandReply(command="home", message="", state=robot_state(), move_id=7,
                                    duration_s=1.0)
            return None

        return method


def _job(job_id: str, kind: str, state: JobState = JobState.RUNNING,
         result: JobResult | None = None) -> JobStatus:
    return JobStatus(progress=JobProgress(job_id=job_id, kind=kind, state=state, fraction=0.0,
                                          stage="s", message="", mono_time=0.0, wall_time=0.0),
                     result=result)


class FakeBridge:
    system = "sim"

    def __init__(self) -> None:
        self.log: list[Any] = []
        self.sink: Any = None
        self.jobs: dict[str, JobStatus] = {}
        self.errors: dict[str, Exception] = {}
        self.lock = threading.Lock()
        self.watching = False
        self.volumes: dict[str, Any] = {}

    def subscribe(self, sink: Any) -> None:
        self.sink = sink

    def frames(self, on: bool) -> None:
        self.watching = on

    def robot(self, client_id: str) -> Any:
        return FakeRobot(self.log, client_id)

    def presence(self, client_id: str) -> FakeToken:
        self.log.append(("presence", client_id))
        return FakeToken(self.log, client_id)

    def guidance(self, client_id: str, name: str, request: Any, reply_model: Any,
                 timeout_s: float | None = None) -> Any:
        with self.lock:
            self.log.append(("guidance", client_id, name, request))
        if name in self.errors:
            raise self.errors[name]
        if name == "calibration":
            return CalibrationReply(active={})
        if name == "jobs":
            if request.job_id is not None:
                return JobsReply(jobs=[self.jobs[request.job_id]])
            return JobsReply(jobs=list(self.jobs.values()))
        if name == "cancel":
            raise NotFoundError("no job is running")
        if name in ("scan", "calibrate_probe", "calibrate_needle", "target"):
            job_id = f"{name}-{len(self.jobs)}"
            done = name == "target" and not request.move
            st = _job(job_id, name, JobState.DONE if done else JobState.RUNNING,
                      TargetResult(insertion_depth_mm=150.0, needle_length_mm=200.0,
                                   q_deg_mm=[1.0, 2.0, 3.0, 4.0], q=[0.0] * 4,
                                   target_R_mm=[1.0, 2.0, 3.0], distance_mm=0.0, mode="line",
                                   needle_calibration_id="n", probe_calibration_id="p",
                                   moved=False) if done else None)
            self.jobs[job_id] = st
            return JobReply(job=st)
        if name == "sim_scene":
            return JobsReply(jobs=[])
        if name == "volume":
            if request.name not in self.volumes:
                raise NotFoundError(f"no scan {request.name!r}")
            return self.volumes[request.name]
        raise AssertionError(f"unexpected guidance command {name}")

    def commands(self) -> list[Any]:
        """Calls other than the hub's own read-only polling."""
        return [e for e in self.log if not (e[0] == "guidance" and e[2] in ("calibration", "jobs")
                                            and e[1].endswith("-hub"))]


@pytest.fixture
def bridge() -> FakeBridge:
    return FakeBridge()


@pytest.fixture
def client(bridge: FakeBridge) -> Iterator[TestClient]:
    hub = Hub(bridge, TOKEN, client_prefix="t", poll_s=0.1, max_fps=0.0)  # type: ignore[arg-type]
    with TestClient(create_app(hub)) as c:
        c.hub = hub  # type: ignore[attr-defined]
        yield c


def recv_json(ws: Any, pred: Any = lambda m: True, n: int = 200) -> dict[str, Any]:
    for _ in range(n):
        msg = ws.receive()
        if msg.get("text") is not None:
            m = json.loads(msg["text"])
            if pred(m):
                return m
    raise AssertionError("expected message not received")


def wait(cond: Any, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


# ---------------------------------------------------------------------------- pages and roles
def test_operator_page_needs_the_token(client: TestClient) -> None:
    assert client.get("/").status_code == 403
    assert client.get("/?token=wrong").status_code == 403
    r = client.get(f"/?token={TOKEN}")
    assert r.status_code == 200
    assert 'id="stop"' in r.text and 'data-role="operator"' in r.text


def test_observer_page_has_no_controls(client: TestClient) -> None:
    r = client.get("/observer")
    assert r.status_code == 200
    assert "<button" not in r.text and "<input" not in r.text
    assert 'class="control' not in r.text and 'data-role="observer"' in r.text
    assert "Live image" in r.text and "job-progress" in r.text


def test_page_strips_every_controls_block() -> None:
    html = page("observer")
    assert "<!--controls-->" not in html and "STOP" not in html.split("<main>")[0]


def test_operator_socket_without_token_is_refused(client: TestClient) -> None:
    with pytest.raises(WebSocketDisconnect) as exc, client.websocket_connect("/ws?token=no") as ws:
        ws.receive()
    assert exc.value.code == 4403


def test_cross_origin_sockets_are_refused(client: TestClient) -> None:
    for path in (f"/ws?token={TOKEN}", "/ws/observer"):
        with pytest.raises(WebSocketDisconnect) as exc, client.websocket_connect(
                path, headers={"origin": "http://evil.example"}) as ws:
            ws.receive()
        assert exc.value.code == 4403
    with client.websocket_connect("/ws/observer", headers={"origin": "http://testserver"}) as ws:
        assert recv_json(ws, lambda m: m["t"] == "hello")["role"] == "observer"


def test_observer_forged_control_messages_are_refused(client: TestClient,
                                                      bridge: FakeBridge) -> None:
    with client.websocket_connect("/ws/observer") as ws:
        hello = recv_json(ws, lambda m: m["t"] == "hello")
        assert hello["role"] == "observer"
        for name in ("stop", "enable", "home", "scan", "target_go", "interlock"):
            ws.send_json({"t": "cmd", "id": 1, "name": name, "args": {}, "role": "operator",
                          "token": TOKEN})
            err = recv_json(ws, lambda m: m["t"] == "error")
            assert err["code"] == "not_permitted" and "read-only" in err["message"]
    assert bridge.commands() == []  # no presence token, no robot call, no guidance command


def test_each_operator_connection_has_its_own_id_and_dead_man_token(
        client: TestClient, bridge: FakeBridge) -> None:
    with client.websocket_connect(f"/ws?token={TOKEN}") as a, \
            client.websocket_connect(f"/ws?token={TOKEN}") as b:
        ida = recv_json(a, lambda m: m["t"] == "hello")["client_id"]
        idb = recv_json(b, lambda m: m["t"] == "hello")["client_id"]
        assert ida != idb
        assert ("presence", ida) in bridge.log and ("presence", idb) in bridge.log
    wait(lambda: ("undeclare", ida) in bridge.log and ("undeclare", idb) in bridge.log)


# ---------------------------------------------------------------------------- commands
def test_stop_stops_the_robot_then_cancels(client: TestClient, bridge: FakeBridge) -> None:
    with client.websocket_connect(f"/ws?token={TOKEN}") as ws:
        me = recv_json(ws, lambda m: m["t"] == "hello")["client_id"]
        ws.send_json({"t": "cmd", "id": 5, "name": "stop"})
        r = recv_json(ws, lambda m: m["t"] in ("reply", "error"))
        assert r == {"t": "reply", "id": 5, "command": "stop", "ok": True,
                     "message": "robot stopped"}
    calls = bridge.commands()
    stop = calls.index(("robot", me, "stop", ()))
    cancel = next(i for i, e in enumerate(calls) if e[0] == "guidance" and e[2] == "cancel")
    assert stop < cancel


def test_service_errors_are_readable(client: TestClient, bridge: FakeBridge) -> None:
    bridge.errors["scan"] = WrongStateError("scan needs the robot enabled and homed")
    with client.websocket_connect(f"/ws?token={TOKEN}") as ws:
        ws.send_json({"t": "cmd", "id": 1, "name": "scan", "args": {"start": -10, "stop": 10}})
        r = recv_json(ws, lambda m: m["t"] in ("reply", "error"))
        assert r["code"] == "wrong_state"
        assert r["message"] == "scan needs the robot enabled and homed"
        ws.send_json({"t": "cmd", "id": 2, "name": "scan", "args": {"step": -1}})
        r = recv_json(ws, lambda m: m["t"] in ("reply", "error"))
        assert r["code"] == "invalid_argument" and "step" in r["message"]
        assert "Traceback" not in r["message"]
        ws.send_json({"t": "cmd", "id": 3, "name": "format_disk"})
        r = recv_json(ws, lambda m: m["t"] == "error")
        assert "unknown command" in r["message"]
        ws.send_text("not json")
        assert recv_json(ws, lambda m: m["t"] == "error")["code"] == "invalid_argument"


def test_interlock_and_home(client: TestClient, bridge: FakeBridge) -> None:
    with client.websocket_connect(f"/ws?token={TOKEN}") as ws:
        me = recv_json(ws, lambda m: m["t"] == "hello")["client_id"]
        ws.send_json({"t": "cmd", "id": 1, "name": "interlock", "args": {"needle_inserted": True}})
        assert recv_json(ws, lambda m: m["t"] == "reply")["message"].endswith("ON")
        ws.send_json({"t": "cmd", "id": 2, "name": "interlock", "args": {"needle_inserted": 1}})
        assert recv_json(ws, lambda m: m["t"] == "error")["code"] == "invalid_argument"
        ws.send_json({"t": "cmd", "id": 3, "name": "home"})
        assert recv_json(ws, lambda m: m["t"] == "reply")["message"] == "robot homed"
    assert ("robot", me, "set_interlock", (True,)) in bridge.log
    assert any(e[:3] == ("robot", me, "wait_motion") for e in bridge.log)  # renews the watchdog


def test_jobs_run_with_the_connection_id_and_the_sim_phantom(bridge: FakeBridge) -> None:
    hub = Hub(bridge, TOKEN, client_prefix="t", poll_s=0.1, sim_phantoms=True)  # type: ignore[arg-type]
    with TestClient(create_app(hub)) as client, \
            client.websocket_connect(f"/ws?token={TOKEN}") as ws:
        me = recv_json(ws, lambda m: m["t"] == "hello")["client_id"]
        ws.send_json({"t": "cmd", "id": 1, "name": "scan",
                      "args": {"start": -20, "stop": 20, "step": 5, "spacing_mm": 1}})
        assert "scan started" in recv_json(ws, lambda m: m["t"] == "reply")["message"]
    g = [e for e in bridge.log if e[0] == "guidance" and e[1] == me]
    assert [e[2] for e in g][:2] == ["sim_scene", "scan"]  # then the dead-man's cancel
    assert g[0][3].scene == "gelatin"
    req = g[1][3]
    assert (req.client, req.start, req.stop, req.step, req.spacing_mm) == (me, -20, 20, 5, 1)


# ---------------------------------------------------------------------------- dead-man
def test_disconnect_during_its_motion_stops_the_robot(client: TestClient,
                                                      bridge: FakeBridge) -> None:
    with client.websocket_connect(f"/ws?token={TOKEN}") as ws:
        me = recv_json(ws, lambda m: m["t"] == "hello")["client_id"]
        bridge.sink.on_state(robot_state(RobotMode.MOVING, commander=me).model_dump_json().encode())
        recv_json(ws, lambda m: m["t"] == "state" and m["state"]["mode"] == "moving")
    wait(lambda: ("undeclare", me) in bridge.log)
    assert ("robot", me, "stop", ()) in bridge.log
    assert bridge.log.index(("robot", me, "stop", ())) < bridge.log.index(("undeclare", me))


def test_disconnect_during_its_job_cancels_it(client: TestClient, bridge: FakeBridge) -> None:
    with client.websocket_connect(f"/ws?token={TOKEN}") as ws:
        me = recv_json(ws, lambda m: m["t"] == "hello")["client_id"]
        ws.send_json({"t": "cmd", "id": 1, "name": "calibrate_probe", "args": {"n_poses": 8}})
        recv_json(ws, lambda m: m["t"] == "reply")
    wait(lambda: ("undeclare", me) in bridge.log)
    assert ("robot", me, "stop", ()) in bridge.log
    cancels = [e for e in bridge.log if e[0] == "guidance" and e[2] == "cancel"]
    assert cancels and cancels[0][3].job_id.startswith("calibrate_probe")


def test_disconnect_while_idle_or_during_anothers_motion_does_not_stop(
        client: TestClient, bridge: FakeBridge) -> None:
    with client.websocket_connect(f"/ws?token={TOKEN}") as ws:
        me = recv_json(ws, lambda m: m["t"] == "hello")["client_id"]
        bridge.sink.on_state(robot_state(RobotMode.MOVING, commander="cli-1")
                             .model_dump_json().encode())
        recv_json(ws, lambda m: m["t"] == "state")
    wait(lambda: ("undeclare", me) in bridge.log)
    assert not any(e[0] == "robot" and e[2] == "stop" for e in bridge.log)


# ---------------------------------------------------------------------------- frames
def _frame(seq: int, w: int = 64, h: int = 48) -> tuple[bytes, bytes]:
    img = (np.arange(w * h, dtype=np.uint32) * 7 % 251).astype(np.uint8)
    info = {"seq": seq, "timestamp_s": 100.0 + seq, "wall_time_s": 0.0, "width": w, "height": h,
            "dropped": 0, "depth_mm": 60.0, "source": "t"}
    return img.tobytes(), json.dumps(info).encode()


def test_encode_frame_is_a_jpeg_with_the_grabber_timestamp() -> None:
    payload, att = _frame(3)
    kind, header, body = unpack_binary(encode_frame(payload, att, t_rx=5.0))
    assert kind == FRAME_KIND
    assert (header["seq"], header["t_grab"], header["t_rx"], header["w"], header["h"]) == \
        (3, 103.0, 5.0, 64, 48)
    img = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_GRAYSCALE)
    assert img.shape == (48, 64)
    with pytest.raises(ValueError, match="not 64x48"):
        encode_frame(payload[:-1], att, 0.0)


def test_frames_are_decimated_to_what_the_browser_acknowledges(client: TestClient,
                                                               bridge: FakeBridge) -> None:
    hub: Hub = client.hub  # type: ignore[attr-defined]
    with client.websocket_connect(f"/ws?token={TOKEN}") as ws:
        recv_json(ws, lambda m: m["t"] == "hello")
        (conn,) = hub.conns
        seqs = []
        for seq in range(1, 21):  # 20 frames, no acknowledgement
            bridge.sink.on_frame(*_frame(seq), t_rx=time.monotonic())
            time.sleep(0.01)
        time.sleep(0.3)
        assert conn.frames_sent == 2  # the initial credit only: no backlog
        while len(seqs) < 2:
            msg = ws.receive()
            if msg.get("bytes"):
                seqs.append(unpack_binary(msg["bytes"])[1]["seq"])
        assert seqs == [1, 2]

        def next_frame() -> int:
            while True:
                msg = ws.receive()
                if msg.get("bytes"):
                    return int(unpack_binary(msg["bytes"])[1]["seq"])

        ws.send_json({"t": "ack", "seq": 1})
        assert next_frame() == 20  # the latest, not the next in line: 3..19 never sent
        ws.send_json({"t": "ack", "seq": 2})
        bridge.sink.on_frame(*_frame(21), t_rx=time.monotonic())
        assert next_frame() == 21
        assert hub.frames_encoded == 4  # of 21 received: only what was sent is encoded
        assert bridge.watching
    wait(lambda: not bridge.watching)  # no browser, no frame subscription


def test_a_page_may_ask_for_fewer_frames_never_more(bridge: FakeBridge) -> None:
    hub = Hub(bridge, TOKEN, client_prefix="t", poll_s=0.1, max_fps=30.0)  # type: ignore[arg-type]
    with TestClient(create_app(hub)) as client:
        for asked, got in (("5", 5.0), ("100", 30.0), ("junk", 30.0), ("-1", 30.0)):
            with client.websocket_connect(f"/ws/observer?fps={asked}") as ws:
                recv_json(ws, lambda m: m["t"] == "hello")
                (conn,) = hub.conns
                assert conn.max_fps == got
            wait(lambda: not hub.conns)


# ---------------------------------------------------------------------------- targeting
def _volume_hub(bridge: FakeBridge) -> Hub:
    hub = Hub(bridge, TOKEN, client_prefix="t", poll_s=0.1)  # type: ignore[arg-type]
    data = np.zeros((10, 12, 8), dtype=np.uint8)
    hub.volume = VolumeView("scan-1", data, (1.0, 1.0, 1.0), (0.0, 0.0, 0.0), np.eye(3))
    hub.volume_info = {"name": "scan-1", "shape": [10, 12, 8], "spacing_mm": [1.0, 1.0, 1.0]}
    return hub


def test_click_plans_then_confirm_moves(bridge: FakeBridge) -> None:
    hub = _volume_hub(bridge)
    with TestClient(create_app(hub)) as client, \
            client.websocket_connect(f"/ws?token={TOKEN}") as ws:
        vol = recv_json(ws, lambda m: m["t"] == "volume")
        assert vol["index"] == [5, 6, 4]
        ws.send_json({"t": "cmd", "id": 1, "name": "target_plan",
                      "args": {"axis": "k", "u": 2.2, "v": 3.6}})
        r = recv_json(ws, lambda m: m["t"] in ("reply", "error"))
        plan = r["plan"]
        assert plan["voxel"] == [2, 4, 4] and plan["insertion_depth_mm"] == 150.0
        targets = [e[3] for e in bridge.log if e[0] == "guidance" and e[2] == "target"]
        assert len(targets) == 1 and targets[0].move is False  # nothing moves on a click
        ws.send_json({"t": "cmd", "id": 2, "name": "target_go",
                      "args": {"plan_id": plan["plan_id"], "speed_scale": 0.5}})
        assert "moving" in recv_json(ws, lambda m: m["t"] in ("reply", "error"))["message"]
        ws.send_json({"t": "cmd", "id": 3, "name": "target_go",
                      "args": {"plan_id": plan["plan_id"]}})
        assert recv_json(ws, lambda m: m["t"] in ("reply", "error"))["code"] == "not_found"
    targets = [e[3] for e in bridge.log if e[0] == "guidance" and e[2] == "target"]
    assert len(targets) == 2
    go = targets[1]
    assert (go.move, go.volume, go.voxel, go.speed_scale) == (True, "scan-1", [2.0, 4.0, 4.0], 0.5)


def test_a_scan_not_on_this_machine_is_fetched_from_the_guidance_service(
    bridge: FakeBridge,
) -> None:
    """The workstation on another computer than the guidance service: the scan's path is not
    readable here, so its voxels come over the ``volume`` command; an unknown scan is a
    readable error on the page, not a crash."""
    from calib.reconstruct import Volume
    from drivers.volume_io import volume_reply

    data = np.arange(6 * 5 * 4, dtype=np.uint8).reshape(6, 5, 4)
    vol = Volume(data, np.array([0.5, 0.5, 1.0]), np.array([1.0, 2.0, 3.0]), np.eye(3))
    bridge.volumes["scan-2"] = volume_reply(vol, "scan-2", 1 << 20)
    hub = Hub(bridge, TOKEN, client_prefix="t", poll_s=0.1)  # type: ignore[arg-type]

    async def load(path: str, name: str) -> None:
        await hub.load_volume(path, name)

    asyncio.run(load("/nowhere/scans/scan-2.nrrd", "scan-2"))
    assert hub.volume is not None and hub.volume.name == "scan-2"
    assert np.array_equal(hub.volume.data, data) and hub.volume.spacing_mm == (0.5, 0.5, 1.0)
    assert hub.volume_info is not None and hub.volume_info["shape"] == [6, 5, 4]
    asked = [e[3].name for e in bridge.log if e[0] == "guidance" and e[2] == "volume"]
    assert asked == ["scan-2"]
    asyncio.run(load("/nowhere/scans/gone.nrrd", ""))  # the stem names the scan
    assert hub.volume.name == "scan-2"  # the last good one stays shown


def test_observer_may_navigate_slices_but_not_target(bridge: FakeBridge) -> None:
    hub = _volume_hub(bridge)
    with TestClient(create_app(hub)) as client, \
            client.websocket_connect("/ws/observer") as ws:
        recv_json(ws, lambda m: m["t"] == "volume")
        ws.send_json({"t": "slice", "index": [1, 2, 3]})
        assert recv_json(ws, lambda m: m["t"] == "volume")["index"] == [1, 2, 3]
        ws.send_json({"t": "cmd", "id": 1, "name": "target_plan",
                      "args": {"axis": "k", "u": 1, "v": 1}})
        assert recv_json(ws, lambda m: m["t"] == "error")["code"] == "not_permitted"
    assert bridge.commands() == []


# ---------------------------------------------------------------------------- geometry
def test_slice_clicks_round_trip() -> None:
    rng = np.random.default_rng(0)
    data = rng.integers(0, 255, (7, 9, 5), dtype=np.uint8)
    vol = VolumeView("v", data, (1.0, 1.0, 1.0), (0.0, 0.0, 0.0), np.eye(3))
    for ijk in ([0, 0, 0], [6, 8, 4], [3, 2, 1]):
        for axis in ("i", "j", "k"):
            img = vol.slice(axis, ijk)  # type: ignore[arg-type]
            u, v = vol.slice_pixel(axis, ijk)  # type: ignore[arg-type]
            assert vol.click_to_voxel(axis, u, v, ijk) == ijk  # type: ignore[arg-type]
            assert img[v, u] == data[tuple(ijk)]
    assert vol.slice("k", [0, 0, 2]).shape == (9, 7)
    with pytest.raises(ValueError, match="outside"):
        vol.click_to_voxel("k", 50, 0, [0, 0, 0])


def test_guide_overlay_projects_the_line_into_pixels() -> None:
    # I = P rotated: x_I = x_P, y_I = z_P (depth), so a guide along z_P runs down the image
    T = np.eye(4)
    T[:3, :3] = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # columns x_I, y_I, z_I in P
    probe = {"T_P_I": T.tolist(), "isocenter_px": [100.0, 10.0],
             "scales_mm_per_px": {"60": [0.5, 0.25]}}
    needle = {"g_P": [0.0, 0.0, 2.0], "q_P_mm": [5.0, 1.0, 40.0], "needle_length_mm": 200.0}
    ov = guide_overlay(probe, needle, 60.0)
    assert ov is not None
    pts = np.asarray(ov["points"])
    s0 = np.argmin(np.abs(pts[:, 2]))  # the fully inserted point q
    assert pts[s0, 0] == pytest.approx(100.0 + 5.0 / 0.5)
    assert pts[s0, 1] == pytest.approx(10.0 + 40.0 / 0.25)
    assert np.allclose(pts[:, 3], -1.0)  # 1 mm out of plane, everywhere
    assert pts[0, 2] == -200.0 and np.all(np.diff(pts[:, 1]) > 0)
    assert guide_overlay(probe, needle, 80.0) is None
    summary = calibration_summary({"id": "p", "result": {**probe, "residual_rms_mm": 0.1}},
                                  {"id": "n", "result": needle})
    assert summary["probe"]["id"] == "p" and summary["needle"]["q_std_mm"] == [0.0, 0.0, 0.0]
    assert len(summary["guide"]) == 1


# ---------------------------------------------------------------------------- CLI and launch
def test_workstation_command_is_on_the_cli() -> None:
    from typer.testing import CliRunner

    from client.cli import app

    r = CliRunner().invoke(app, ["workstation", "--help"])
    assert r.exit_code == 0
    assert "--port" in r.output and "--token" in r.output


@pytest.mark.parametrize("value", ["off", "0", "not-a-port"])
def test_up_can_leave_the_workstation_out(monkeypatch: pytest.MonkeyPatch, value: str) -> None:
    from contextlib import ExitStack

    from client.workstation_process import PORT_ENV, start_workstation
    from config.models import default_sim_config

    monkeypatch.setenv(PORT_ENV, value)
    with ExitStack() as stack:
        assert start_workstation(stack, default_sim_config()) is None
