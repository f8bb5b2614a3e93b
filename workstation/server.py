"""The workstation's web server: a Starlette app whose WebSocket connections bridge a browser to
the robot and guidance services (``trusbot workstation``).

Roles are decided by the server when a connection opens, never by a message: ``/ws?token=T``
with the operator token gives an operator connection (its own client id and dead-man token
``alive/<id>``); ``/ws/observer`` gives a read-only one, whose control messages are refused.

Per connection, two writers share the socket: JSON messages (replies, progress, events, and the
robot state as a latest-value slot) and binary frames. Frames are credit-based: the browser
acknowledges each frame it has drawn and the server sends the LATEST frame only when the browser
has credit, so a slow screen gets fewer frames, never a backlog, and the zenoh side never waits
(its callbacks only store the newest sample and wake the event loop).

Binary messages: 1 byte kind (1 = live frame JPEG, 2 = volume slice PNG), 4 bytes big-endian
header length, the JSON header, the image bytes.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import logging
import math
import os
import secrets
import struct
import threading
import time
from collections import deque
from collections.abc import AsyncIterator, Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, TypeVar

import cv2
import numpy as np
from pydantic import BaseModel, ValidationError
from starlette.applications import Starlette
from starlette.requests import Request as HttpRequest
from starlette.responses import HTMLResponse, PlainTextResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from protocol.client import RobotClient
from protocol.errors import (
    InvalidArgumentError,
    NotFoundError,
    TrusbotError,
    WrongStateError,
)
from protocol.messages import (
    CalibrateNeedleRequest,
    CalibrateProbeRequest,
    CalibrationReply,
    CalibrationRequest,
    JobReply,
    JobRequest,
    JobsReply,
    JobState,
    JobStatus,
    Request,
    RobotMode,
    RobotState,
    ScanRequest,
    SimSceneRequest,
    TargetRequest,
    VolumeReply,
    VolumeRequest,
)
from protocol.results import CalibrationStored, ScanResult, TargetResult
from workstation.commands import BROWSER_COMMANDS, check_args
from workstation.geometry import AXES, VolumeView, calibration_summary

log = logging.getLogger(__name__)

STATIC = Path(__file__).parent / "static"
FRAME_KIND = 1
SLICE_KIND = 2
_CONTROLS_START = "<!--controls-->"
_CONTROLS_END = "<!--/controls-->"

M = TypeVar("M", bound=BaseModel)


class BridgeLike(Protocol):
    """What the hub needs of :class:`workstation.bridge.Bridge` (tests pass a fake)."""

    system: str

    def subscribe(self, sink: Any) -> None: ...

    def frames(self, on: bool) -> None: ...

    def robot(self, client_id: str) -> RobotClient: ...

    def guidance(self, client_id: str, name: str, request: Request, reply_model: type[M],
                 timeout_s: float | None = None) -> M: ...

    def presence(self, client_id: str) -> Any: ...


# ---------------------------------------------------------------------------- wire helpers
def pack_binary(kind: int, header: dict[str, Any], body: bytes) -> bytes:
    h = json.dumps(header, separators=(",", ":")).encode()
    return struct.pack(">BI", kind, len(h)) + h + body


def unpack_binary(msg: bytes) -> tuple[int, dict[str, Any], bytes]:
    kind, n = struct.unpack(">BI", msg[:5])
    return int(kind), json.loads(msg[5:5 + n]), msg[5 + n:]


def encode_frame(payload: bytes, attachment: bytes, t_rx: float, quality: int = 80) -> bytes:
    """A ``guidance/frame`` sample (raw uint8 image + FrameInfo JSON) as a binary frame message
    with a JPEG body; the header keeps the grabber's monotonic timestamp (``t_grab``)."""
    info = json.loads(attachment)
    w, h = int(info["width"]), int(info["height"])
    img = np.frombuffer(payload, dtype=np.uint8)
    if img.size != w * h:
        raise ValueError(f"frame payload of {img.size} bytes is not {w}x{h}")
    ok, jpg = cv2.imencode(".jpg", img.reshape(h, w), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    header = {
        "seq": info["seq"], "t_grab": info["timestamp_s"], "wall": info["wall_time_s"],
        "w": w, "h": h, "depth_mm": info.get("depth_mm"), "dropped": info.get("dropped"),
        "moving": info.get("robot_moving"), "t_rx": t_rx, "t_enc": time.monotonic(),
    }
    return pack_binary(FRAME_KIND, header, jpg.tobytes())


def png(img: np.ndarray[Any, Any]) -> bytes:
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise ValueError("PNG encoding failed")
    return bytes(buf.tobytes())


def readable(exc: BaseException) -> tuple[str, str]:
    """(code, message) a person can read: protocol errors as they are, validation errors with
    the field named, anything else as an internal error without a traceback."""
    if isinstance(exc, TrusbotError):
        return exc.code.value, exc.message
    if isinstance(exc, ValidationError):
        parts = []
        for e in exc.errors(include_url=False)[:3]:
            loc = ".".join(str(x) for x in e["loc"]) or "arguments"
            parts.append(f"{loc}: {e['msg']}")
        return "invalid_argument", "; ".join(parts)
    if isinstance(exc, ValueError | KeyError | TypeError):
        return "invalid_argument", str(exc)
    return "internal", f"{type(exc).__name__}: {exc}"


def _job_summary(st: JobStatus) -> dict[str, Any]:
    p = st.progress
    r = st.result
    keep = {"calibration_id", "path", "name", "outcome", "frames", "shape", "spacing_mm",
            "insertion_depth_mm", "needle_length_mm", "q_deg_mm", "moved", "distance_mm",
            "target_R_mm", "mode", "probe_calibration_id"}
    out: dict[str, Any] = {
        "job_id": p.job_id, "kind": p.kind, "state": p.state.value, "fraction": p.fraction,
        "stage": p.stage, "message": p.message,
        "result": {} if r is None else r.model_dump(mode="json", include=keep),
    }
    if isinstance(r, CalibrationStored):
        rms = r.calibration.get("residual_rms_mm")
        if rms is not None:
            out["result"]["residual_rms_mm"] = rms
    if st.error is not None:
        out["error"] = {"code": st.error.code.value, "message": st.error.message}
    return out


# ---------------------------------------------------------------------------- the hub
@dataclass
class _RawFrame:
    payload: bytes
    attachment: bytes
    t_rx: float
    seq: int


class Hub:
    """Shared state of all connections and the sink of the bridge's subscriptions."""

    def __init__(self, bridge: BridgeLike, operator_token: str, *, sim_phantoms: bool = False,
                 client_prefix: str | None = None, jpeg_quality: int = 80,
                 max_fps: float = 30.0, poll_s: float = 2.0,
                 shared_id: str | None = None) -> None:
        self.bridge = bridge
        self.operator_token = operator_token
        self.sim_phantoms = sim_phantoms
        self.client_prefix = client_prefix or f"ws{os.getpid()}"
        self.jpeg_quality = jpeg_quality
        self.max_fps = max_fps
        self.poll_s = poll_s
        self.loop: asyncio.AbstractEventLoop | None = None
        self.conns: set[Connection] = set()
        self.state_json: str | None = None
        self.state_msg: str | None = None
        self._frame_lock = threading.Lock()
        self._frame: _RawFrame | None = None
        self._encoded: tuple[int, bytes] | None = None
        self._encoding: tuple[int, asyncio.Future[bytes]] | None = None
        self.frames_in = 0
        self.frames_encoded = 0
        self.calibration: dict[str, Any] = {"probe": None, "needle": None, "guide": []}
        self._active_ids: dict[str, str] | None = None
        self.volume: VolumeView | None = None
        self.volume_info: dict[str, Any] | None = None
        self.jobs: dict[str, dict[str, Any]] = {}
        self._ended: set[str] = set()
        self._ids = itertools.count(1)
        self.pool = ThreadPoolExecutor(6, thread_name_prefix="ws-cmd")
        self.stop_pool = ThreadPoolExecutor(2, thread_name_prefix="ws-stop")
        self.encode_pool = ThreadPoolExecutor(1, thread_name_prefix="ws-encode")
        self._tasks: list[asyncio.Task[None]] = []
        self._background: set[asyncio.Future[Any]] = set()
        self.shared_id = shared_id
        self._shared_token: Any = None
        self._watching = False
        self.hub_id = f"{self.client_prefix}-hub"

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        self.loop = asyncio.get_running_loop()
        self.bridge.subscribe(self)
        if self.shared_id is not None:
            self._shared_token = self.bridge.presence(self.shared_id)
        self._tasks.append(asyncio.create_task(self._poller()))

    async def close(self) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        if self._shared_token is not None:
            with contextlib.suppress(Exception):
                self._shared_token.undeclare()
        self.loop = None
        for pool in (self.pool, self.stop_pool, self.encode_pool):
            pool.shutdown(wait=True, cancel_futures=True)

    def new_client_id(self) -> str:
        """Each operator connection's own id (its dead-man token ``alive/<id>``), or, under
        access control, the session's user name: the only caller name its ACL allows."""
        if self.shared_id is not None:
            return self.shared_id
        return f"{self.client_prefix}-{next(self._ids)}"

    async def watch_frames(self) -> None:
        """Frames flow while at least one browser is connected."""
        want = bool(self.conns)
        if want != self._watching:
            self._watching = want
            await self.run(self.bridge.frames, want)

    def spawn(self, coro: Any) -> None:
        """Run a coroutine in the background, keeping a reference until it ends."""
        task = asyncio.ensure_future(coro)
        self._background.add(task)
        task.add_done_callback(self._background.discard)

    async def run(self, fn: Callable[..., Any], *args: Any, stop: bool = False) -> Any:
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self.stop_pool if stop else self.pool, fn, *args)

    # ------------------------------------------------------------------ sink (zenoh threads)
    def _post(self, fn: Callable[..., None], *args: Any) -> None:
        loop = self.loop
        if loop is None or loop.is_closed():
            return
        with contextlib.suppress(RuntimeError):  # the loop closing under us
            loop.call_soon_threadsafe(fn, *args)

    def on_state(self, payload: bytes) -> None:
        self._post(self._state, payload.decode())

    def on_event(self, payload: bytes) -> None:
        self._post(self.broadcast_raw, '{"t":"event","event":' + payload.decode() + "}")

    def on_progress(self, payload: bytes) -> None:
        self._post(self._progress, payload.decode())

    def on_frame(self, payload: bytes, attachment: bytes, t_rx: float) -> None:
        try:
            seq = int(json.loads(attachment)["seq"])
        except (ValueError, KeyError, TypeError):
            return
        with self._frame_lock:
            self._frame = _RawFrame(payload, attachment, t_rx, seq)
            self.frames_in += 1
        self._post(self._frame_arrived)

    # ------------------------------------------------------------------ loop side
    def _state(self, raw: str) -> None:
        self.state_json = raw
        self.state_msg = '{"t":"state","state":' + raw + "}"
        for c in self.conns:
            c.state_dirty = True
            c.wake.set()

    def _frame_arrived(self) -> None:
        for c in self.conns:
            c.frame_event.set()

    def broadcast(self, msg: dict[str, Any]) -> None:
        self.broadcast_raw(json.dumps(msg))

    def broadcast_raw(self, text: str) -> None:
        for c in self.conns:
            c.queue_text(text)

    def _progress(self, raw: str) -> None:
        try:
            p = json.loads(raw)
            job_id = str(p["job_id"])
        except (ValueError, KeyError, TypeError):
            return
        self.jobs[job_id] = p
        self.broadcast_raw('{"t":"progress","progress":' + raw + "}")
        if p.get("state") != JobState.RUNNING.value and job_id not in self._ended:
            self._ended.add(job_id)
            self.spawn(self._job_ended(job_id))

    async def _job_ended(self, job_id: str) -> None:
        try:
            r = await self.run(self.bridge.guidance, self.hub_id, "jobs",
                               JobRequest(client=self.hub_id, job_id=job_id), JobsReply)
        except Exception as exc:  # noqa: BLE001 - service gone, etc.: say so, keep serving
            code, message = readable(exc)
            self.broadcast({"t": "error", "code": code, "message": f"job {job_id}: {message}"})
            return
        if not r.jobs:
            return
        st = r.jobs[0]
        summary = _job_summary(st)
        self.jobs[job_id] = st.progress.model_dump(mode="json")
        self.broadcast({"t": "job_end", "job": summary})
        for c in list(self.conns):
            c.job_ended(job_id, st)
        if st.progress.kind in ("calibrate_probe", "calibrate_needle", "calibrate_handeye"):
            await self.refresh_calibration(force=True)
        if isinstance(st.result, ScanResult):
            await self.load_volume(st.result.path, st.result.name)

    async def _poller(self) -> None:
        """Every ``poll_s``: the calibration ids (someone may have calibrated or switched), and
        a jobs list while one runs (a lost final progress sample must not hide its end)."""
        first = True
        while True:
            try:
                await self.refresh_calibration()
                if first or any(p.get("state") == "running" for p in self.jobs.values()):
                    await self._poll_jobs(first)
                first = False
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # noqa: BLE001 - keep polling; the services may come up later
                log.debug("poll failed: %s", exc)
            await asyncio.sleep(self.poll_s)

    async def _poll_jobs(self, first: bool) -> None:
        r = await self.run(self.bridge.guidance, self.hub_id, "jobs",
                           JobRequest(client=self.hub_id), JobsReply)
        for st in r.jobs:
            p = st.progress
            known = self.jobs.get(p.job_id)
            self.jobs[p.job_id] = p.model_dump(mode="json")
            if p.state is JobState.RUNNING:
                if known is None:
                    self.broadcast({"t": "progress", "progress": self.jobs[p.job_id]})
            elif first:
                self._ended.add(p.job_id)
            elif p.job_id not in self._ended:
                self._ended.add(p.job_id)
                await self._job_ended(p.job_id)
        if first and self.volume is None:
            scans = [s.result for s in r.jobs if isinstance(s.result, ScanResult)]
            if scans:
                await self.load_volume(scans[-1].path, scans[-1].name)

    async def refresh_calibration(self, force: bool = False) -> None:
        def work() -> dict[str, Any] | None:
            lst = self.bridge.guidance(self.hub_id, "calibration",
                                       CalibrationRequest(client=self.hub_id, action="list"),
                                       CalibrationReply)
            if not force and lst.active == self._active_ids:
                return None
            docs: dict[str, dict[str, Any] | None] = {}
            for kind in ("probe", "needle"):
                if kind not in lst.active:
                    docs[kind] = None
                    continue
                try:
                    docs[kind] = self.bridge.guidance(
                        self.hub_id, "calibration",
                        CalibrationRequest(client=self.hub_id, action="show", kind=kind),
                        CalibrationReply).calibration
                except NotFoundError:
                    docs[kind] = None
            self._active_ids = dict(lst.active)
            return calibration_summary(docs["probe"], docs["needle"])

        summary = await self.run(work)
        if summary is not None:
            self.calibration = summary
            self.broadcast({"t": "calibration", **summary})

    async def load_volume(self, path: str, name: str) -> None:
        """Show the scan at ``path``: read from this machine's disk when the guidance service
        runs here, else fetched from it (the ``volume`` command)."""
        stem = name or Path(path).stem

        def work() -> VolumeView:
            from drivers.volume_io import read_volume, volume_from_reply

            try:
                vol = read_volume(path)
            except OSError:  # not on this machine: ask the guidance computer
                reply = self.bridge.guidance(
                    self.hub_id, "volume", VolumeRequest(client=self.hub_id, name=stem),
                    VolumeReply, timeout_s=30.0)
                vol = volume_from_reply(reply)
            return VolumeView(stem, np.asarray(vol.data),
                              tuple(map(float, vol.spacing_mm)),  # type: ignore[arg-type]
                              tuple(map(float, vol.origin_mm)),  # type: ignore[arg-type]
                              np.asarray(vol.directions, dtype=np.float64))

        try:
            view = await self.run(work)
        except (OSError, ValueError, TrusbotError) as exc:
            self.broadcast({"t": "error", "code": "not_found",
                            "message": f"the scan {stem} cannot be shown: {exc}"})
            return
        self.volume = view
        self.volume_info = {"name": view.name, "shape": list(view.shape),
                            "spacing_mm": list(view.spacing_mm), "path": path}
        for c in list(self.conns):
            c.slice_index = view.centre()
            await c.send_volume()

    # ------------------------------------------------------------------ frames
    def latest_frame(self) -> _RawFrame | None:
        with self._frame_lock:
            return self._frame

    async def encoded_frame(self) -> tuple[int, bytes] | None:
        """The newest frame as a binary message, encoded once for every connection."""
        raw = self.latest_frame()
        if raw is None:
            return None
        if self._encoded is not None and self._encoded[0] == raw.seq:
            return self._encoded
        if self._encoding is not None and self._encoding[0] == raw.seq:
            msg = await asyncio.shield(self._encoding[1])  # one page leaving cancels only itself
            return raw.seq, msg
        loop = asyncio.get_running_loop()
        fut = loop.run_in_executor(self.encode_pool, encode_frame, raw.payload, raw.attachment,
                                   raw.t_rx, self.jpeg_quality)
        self._encoding = (raw.seq, asyncio.ensure_future(fut))
        try:
            msg = await asyncio.shield(self._encoding[1])
        except ValueError as exc:
            log.warning("frame %d not encoded: %s", raw.seq, exc)
            return None
        finally:
            if self._encoding is not None and self._encoding[0] == raw.seq:
                self._encoding = None
        self.frames_encoded += 1
        self._encoded = (raw.seq, msg)
        return self._encoded

    # ------------------------------------------------------------------ dead-man
    async def disconnected(self, conn: Connection) -> None:
        if conn.role == "operator":
            await self.connection_gone(conn)
        await self.watch_frames()

    async def connection_gone(self, conn: Connection) -> None:
        """An operator's browser went away: if the robot is moving for it, or a job it
        started is running, stop the robot and cancel the job; then drop its alive token (the
        services' own dead-man does the same within the zenoh lease)."""
        state = self.state_json
        own_jobs = [j for j in conn.jobs if self.jobs.get(j, {}).get("state") == "running"]

        def work() -> None:
            try:
                st = RobotState.model_validate_json(state) if state else None
                moving = st is not None and st.mode in (RobotMode.MOVING, RobotMode.HOMING)
                mine = st is not None and st.commander == conn.client_id
                if (moving and mine) or own_jobs or conn.busy:
                    log.warning("operator connection %s closed during %s: stopping the robot",
                                conn.client_id, "a job" if own_jobs else "a motion")
                    robot = self.bridge.robot(conn.client_id)
                    with contextlib.suppress(TrusbotError):
                        robot.stop()
                    for job_id in own_jobs:
                        with contextlib.suppress(TrusbotError):
                            self.bridge.guidance(conn.client_id, "cancel",
                                                 JobRequest(client=conn.client_id,
                                                            job_id=job_id), JobReply)
            finally:
                if conn.token is not None:
                    with contextlib.suppress(Exception):
                        conn.token.undeclare()

        await self.run(work, stop=True)


# ---------------------------------------------------------------------------- a connection
class Connection:
    def __init__(self, hub: Hub, ws: WebSocket, role: str, client_id: str) -> None:
        self.hub = hub
        self.ws = ws
        self.role = role
        self.client_id = client_id
        self.token: Any = None
        self._send_lock = asyncio.Lock()
        self._queue: deque[str] = deque(maxlen=1000)
        self.wake = asyncio.Event()
        self.state_dirty = hub.state_msg is not None
        self.frame_event = asyncio.Event()
        self.credit_event = asyncio.Event()
        self.credits = 2
        self.frames_sent = 0
        self.max_fps = hub.max_fps
        """The page may ask for fewer frames (``?fps=N`` on its URL), never for more."""
        with contextlib.suppress(TypeError, ValueError):
            asked = float(ws.query_params.get("fps", "nan"))
            if math.isfinite(asked) and asked > 0:
                self.max_fps = min(asked, hub.max_fps) if hub.max_fps > 0 else asked
        self.slice_index: list[int] | None = hub.volume.centre() if hub.volume else None
        self.plans: dict[str, dict[str, Any]] = {}
        self.jobs: list[str] = []
        self.busy = 0
        self._waiters: dict[str, asyncio.Future[JobStatus]] = {}
        self.closed = False

    # ------------------------------------------------------------------ sending
    def queue_text(self, text: str) -> None:
        self._queue.append(text)
        self.wake.set()

    def queue(self, msg: dict[str, Any]) -> None:
        self.queue_text(json.dumps(msg))

    async def _send_text(self, text: str) -> None:
        async with self._send_lock:
            await self.ws.send_text(text)

    async def _send_bytes(self, data: bytes) -> None:
        async with self._send_lock:
            await self.ws.send_bytes(data)

    async def json_writer(self) -> None:
        while True:
            await self.wake.wait()
            self.wake.clear()
            while self._queue:
                await self._send_text(self._queue.popleft())
            if self.state_dirty and self.hub.state_msg is not None:
                self.state_dirty = False
                await self._send_text(self.hub.state_msg)

    async def frame_writer(self) -> None:
        last_seq = -1
        last_start = 0.0
        # a cap, measured between send starts with 10 % slack: frames that arrive at the cap's
        # rate are all sent, however long the encoding takes
        fps = self.max_fps
        period = 0.9 / fps if fps > 0 else 0.0
        self.frame_event.set()
        while True:
            await self.frame_event.wait()
            self.frame_event.clear()
            while self.credits <= 0:
                self.credit_event.clear()
                try:
                    await asyncio.wait_for(self.credit_event.wait(), timeout=2.0)
                except TimeoutError:
                    self.credits = 1  # an acknowledgement lost: never stall for good
            wait = last_start + period - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)
            start = time.monotonic()
            enc = await self.hub.encoded_frame()
            if enc is None or enc[0] == last_seq:
                continue
            last_seq = enc[0]
            last_start = start
            self.credits -= 1
            await self._send_bytes(enc[1])
            self.frames_sent += 1

    async def send_volume(self) -> None:
        vol = self.hub.volume
        if vol is None:
            return
        if self.slice_index is None:
            self.slice_index = vol.centre()
        index = vol.clamp(self.slice_index)
        self.slice_index = index

        def work() -> list[bytes]:
            out = []
            for axis in AXES:
                img = vol.slice(axis, index)
                out.append(pack_binary(SLICE_KIND, {
                    "axis": axis, "index": index, "w": int(img.shape[1]),
                    "h": int(img.shape[0]), "volume": vol.name,
                    "spacing_mm": list(vol.spacing_mm),
                }, png(img)))
            return out

        msgs = await self.hub.run(work)
        # the header first, on the socket itself: the page needs the shape to draw the slices
        await self._send_text(json.dumps({"t": "volume", **(self.hub.volume_info or {}),
                                          "index": index, "point_R_mm": vol.voxel_to_R(index)}))
        for m in msgs:
            await self._send_bytes(m)

    # ------------------------------------------------------------------ receiving
    async def handle(self, text: str) -> None:
        try:
            m = json.loads(text)
            if not isinstance(m, dict):
                raise ValueError("a message must be a JSON object")
        except ValueError as exc:
            self.queue({"t": "error", "code": "invalid_argument", "message": str(exc)})
            return
        t = m.get("t")
        if t == "ack":
            self.credits = min(self.credits + 1, 3)
            self.credit_event.set()
            return
        if t == "slice":  # view navigation: read-only, for every role
            try:
                idx = [int(x) for x in m.get("index", [])]
                if len(idx) != 3:
                    raise ValueError("index must be 3 integers")
            except (TypeError, ValueError) as exc:
                self.queue({"t": "error", "code": "invalid_argument", "message": str(exc)})
                return
            self.slice_index = idx
            await self.send_volume()
            return
        if t != "cmd":
            self.queue({"t": "error", "code": "invalid_argument",
                        "message": f"unknown message type {t!r}"})
            return
        cid = m.get("id")
        name = str(m.get("name", ""))
        if self.role != "operator":
            log.warning("refused control message %r from observer connection %s", name,
                        self.client_id)
            self.queue({"t": "error", "id": cid, "command": name, "code": "not_permitted",
                        "message": "this is a read-only observer page: control messages are "
                                   "refused"})
            return
        args = m.get("args") or {}
        if not isinstance(args, dict):
            self.queue({"t": "error", "id": cid, "command": name, "code": "invalid_argument",
                        "message": "args must be an object"})
            return
        if name in BROWSER_COMMANDS:  # arguments checked before anything is called
            try:
                args = check_args(name, args)
            except InvalidArgumentError as exc:
                self.queue({"t": "error", "id": cid, "command": name,
                            "code": exc.code.value, "message": exc.message})
                return
        if name == "stop":
            self.hub.spawn(self._run(cid, name, _cmd_stop, args, stop=True))
        elif name in COMMANDS:
            self.hub.spawn(self._run(cid, name, COMMANDS[name], args))
        else:
            self.queue({"t": "error", "id": cid, "command": name, "code": "invalid_argument",
                        "message": f"unknown command {name!r}"})

    async def _run(self, cid: Any, name: str, fn: Callable[[Connection, dict[str, Any]], Any],
                   args: dict[str, Any], stop: bool = False) -> None:
        self.busy += name in ("home",)
        try:
            out = await self.hub.run(fn, self, args, stop=stop)
            if asyncio.iscoroutine(out):
                out = await out
            msg = out if isinstance(out, dict) else {"message": str(out)}
            self.queue({"t": "reply", "id": cid, "command": name, "ok": True, **msg})
        except Exception as exc:
            code, message = readable(exc)
            if code == "internal":
                log.exception("command %s failed", name)
            self.queue({"t": "error", "id": cid, "command": name, "code": code,
                        "message": message})
        finally:
            self.busy -= name in ("home",)

    # ------------------------------------------------------------------ commands (threads)
    def robot(self) -> RobotClient:
        return self.hub.bridge.robot(self.client_id)

    def guidance(self, name: str, request: Request, reply_model: type[M]) -> M:
        return self.hub.bridge.guidance(self.client_id, name, request, reply_model, 10.0)

    def notify(self, message: str) -> None:
        loop = self.hub.loop
        if loop is not None:
            loop.call_soon_threadsafe(self.queue, {"t": "info", "message": message})

    def _scene(self, scene: str) -> None:
        if not self.hub.sim_phantoms:
            return
        try:
            self.guidance("sim_scene", SimSceneRequest(client=self.client_id, scene=scene),  # type: ignore[arg-type]
                          JobsReply)
            self.notify(f"simulator: the {scene} phantom is placed in front of the probe")
        except NotFoundError:
            pass

    def _start_job(self, name: str, request: Request) -> str:
        r = self.guidance(name, request, JobReply)
        job_id = r.job.progress.job_id
        loop = self.hub.loop
        if loop is not None:
            loop.call_soon_threadsafe(self._own_job, job_id, r.job.progress.model_dump(mode="json"))
        return job_id

    def _own_job(self, job_id: str, progress: dict[str, Any]) -> None:
        self.jobs.append(job_id)
        self.hub.jobs.setdefault(job_id, progress)

    def job_ended(self, job_id: str, st: JobStatus) -> None:
        fut = self._waiters.pop(job_id, None)
        if fut is not None and not fut.done():
            fut.set_result(st)

    def wait_job(self, job_id: str, timeout_s: float = 60.0) -> JobStatus:
        """Block a worker thread until job ``job_id`` ends (polling ``jobs``)."""
        deadline = time.monotonic() + timeout_s
        while True:
            st = self.guidance("jobs", JobRequest(client=self.client_id, job_id=job_id),
                               JobsReply).jobs[0]
            if st.progress.state is not JobState.RUNNING:
                return st
            if time.monotonic() > deadline:
                raise WrongStateError(f"job {job_id} did not finish in {timeout_s:g} s")
            time.sleep(0.2)


def _f(args: dict[str, Any], key: str, default: float | None) -> float | None:
    v = args.get(key, default)
    if v is None:
        return None
    x = float(v)
    if not math.isfinite(x):
        raise InvalidArgumentError(f"{key} must be a finite number", {"field": key})
    return x


def _cmd_stop(c: Connection, _a: dict[str, Any]) -> str:
    """STOP: the robot first (one query), then the running job, whoever started it."""
    c.robot().stop()
    try:
        r = c.guidance("cancel", JobRequest(client=c.client_id), JobReply)
        return f"robot stopped; job {r.job.progress.job_id} cancelled"
    except NotFoundError:
        return "robot stopped"


def _cmd_enable(c: Connection, _a: dict[str, Any]) -> str:
    c.robot().enable()
    return "robot enabled"


def _cmd_disable(c: Connection, _a: dict[str, Any]) -> str:
    c.robot().disable()
    return "robot disabled"


def _cmd_clear_fault(c: Connection, _a: dict[str, Any]) -> str:
    c.robot().clear_fault()
    return "fault cleared"


def _cmd_home(c: Connection, _a: dict[str, Any]) -> str:
    robot = c.robot()
    r = robot.home()
    c.notify(f"homing ({r.duration_s:.1f} s planned)")
    st = robot.wait_motion(r.move_id, timeout_s=120.0)  # polling renews the watchdog
    result = (st.last_motion or {}).get("result", "done")
    if result != "done":
        raise WrongStateError(f"homing ended: {result}")
    return "robot homed"


def _cmd_take_control(c: Connection, _a: dict[str, Any]) -> str:
    """The explicit, logged takeover from another commander (a CLI, another workstation)."""
    c.robot().take_control(f"operator at workstation connection {c.client_id}")
    return "this workstation now commands the robot"


def _cmd_interlock(c: Connection, a: dict[str, Any]) -> str:
    on = a.get("needle_inserted")
    if not isinstance(on, bool):
        raise InvalidArgumentError("needle_inserted must be true or false",
                                   {"field": "needle_inserted"})
    c.robot().set_interlock(on)
    return f"needle-inserted interlock {'ON' if on else 'off'}"


def _cmd_calibrate_probe(c: Connection, a: dict[str, Any]) -> str:
    req = CalibrateProbeRequest(client=c.client_id, n_poses=int(a.get("n_poses", 24)),
                                speed_scale=_f(a, "speed_scale", 1.0) or 1.0)
    c._scene("plane")
    return f"probe calibration started: job {c._start_job('calibrate_probe', req)}"


def _cmd_calibrate_needle(c: Connection, a: dict[str, Any]) -> str:
    req = CalibrateNeedleRequest(client=c.client_id, sweep_deg=_f(a, "sweep_deg", 15.0) or 15.0,
                                 step_deg=_f(a, "step_deg", 1.0) or 1.0)
    c._scene("stylet")
    return f"needle-guide calibration started: job {c._start_job('calibrate_needle', req)}"


def _cmd_scan(c: Connection, a: dict[str, Any]) -> str:
    kind = str(a.get("kind", "rotary"))
    req = ScanRequest(client=c.client_id, kind=kind,  # type: ignore[arg-type]
                      start=_f(a, "start", -60.0), stop=_f(a, "stop", 60.0),  # type: ignore[arg-type]
                      step=_f(a, "step", 1.0), spacing_mm=_f(a, "spacing_mm", 0.5))  # type: ignore[arg-type]
    c._scene("gelatin")
    return f"scan started: job {c._start_job('scan', req)}"


def _cmd_cancel(c: Connection, _a: dict[str, Any]) -> str:
    r = c.guidance("cancel", JobRequest(client=c.client_id), JobReply)
    return f"job {r.job.progress.job_id} cancelled, robot stopped"


def _cmd_scene(c: Connection, a: dict[str, Any]) -> str:
    scene = str(a.get("scene", ""))
    c.guidance("sim_scene", SimSceneRequest(client=c.client_id, scene=scene),  # type: ignore[arg-type]
               JobsReply)
    return f"simulator phantom: {scene}"


def _cmd_target_plan(c: Connection, a: dict[str, Any]) -> dict[str, Any]:
    """A click on a slice: the voxel under it, solved without moving (planned insertion
    depth); the robot moves only on ``target_go`` with the returned plan id."""
    vol = c.hub.volume
    if vol is None:
        raise WrongStateError("no reconstructed volume yet: run a scan first")
    axis = a.get("axis")
    if axis not in AXES:
        raise InvalidArgumentError("axis must be i, j or k", {"field": "axis"})
    index = c.slice_index or vol.centre()
    voxel = vol.click_to_voxel(axis, float(a["u"]), float(a["v"]), index)
    req = TargetRequest(client=c.client_id, volume=vol.name, voxel=[float(x) for x in voxel],
                        move=False)
    job_id = c._start_job("target", req)
    st = c.wait_job(job_id)
    if st.error is not None:
        raise _error(st.error.code.value, st.error.message)
    res = st.result
    if not isinstance(res, TargetResult):
        raise _error("internal", f"the target job {job_id} ended without a targeting result")
    plan_id = secrets.token_hex(4)
    plan = {"plan_id": plan_id, "volume": vol.name, "voxel": voxel,
            "target_R_mm": res.target_R_mm, "insertion_depth_mm": res.insertion_depth_mm,
            "needle_length_mm": res.needle_length_mm, "q_deg_mm": res.q_deg_mm,
            "distance_mm": res.distance_mm, "mode": res.mode}
    c.plans[plan_id] = plan
    c.slice_index = voxel
    loop = c.hub.loop
    if loop is not None:
        asyncio.run_coroutine_threadsafe(c.send_volume(), loop)
    return {"message": f"target planned: insert to the {plan['insertion_depth_mm']:.1f} mm mark",
            "plan": plan}


def _error(code: str, message: str) -> TrusbotError:
    from protocol.errors import ErrorCode, error_for

    return error_for(ErrorCode(code), message)


def _cmd_target_go(c: Connection, a: dict[str, Any]) -> str:
    plan = c.plans.pop(str(a.get("plan_id", "")), None)
    if plan is None:
        raise NotFoundError("no such target plan on this page: click a target first",
                            {"field": "plan_id"})
    req = TargetRequest(client=c.client_id, volume=plan["volume"],
                        voxel=[float(x) for x in plan["voxel"]], move=True,
                        mode=plan["mode"], speed_scale=_f(a, "speed_scale", 1.0) or 1.0)
    return f"moving to the target: job {c._start_job('target', req)}"


def _cmd_target_discard(c: Connection, a: dict[str, Any]) -> str:
    c.plans.pop(str(a.get("plan_id", "")), None)
    return "target discarded"


COMMANDS: dict[str, Callable[[Connection, dict[str, Any]], Any]] = {
    "enable": _cmd_enable,
    "disable": _cmd_disable,
    "home": _cmd_home,
    "clear_fault": _cmd_clear_fault,
    "take_control": _cmd_take_control,
    "interlock": _cmd_interlock,
    "calibrate_probe": _cmd_calibrate_probe,
    "calibrate_needle": _cmd_calibrate_needle,
    "scan": _cmd_scan,
    "cancel": _cmd_cancel,
    "scene": _cmd_scene,
    "target_plan": _cmd_target_plan,
    "target_go": _cmd_target_go,
    "target_discard": _cmd_target_discard,
}
"""Operator commands (besides ``stop``, which has its own threads so it never waits)."""


# ---------------------------------------------------------------------------- the app
def page(role: str) -> str:
    html = (STATIC / "index.html").read_text()
    if role != "operator":
        out = []
        rest = html
        while _CONTROLS_START in rest:
            before, _, after = rest.partition(_CONTROLS_START)
            out.append(before)
            _, _, rest = after.partition(_CONTROLS_END)
        out.append(rest)
        html = "".join(out)
    return html.replace("__ROLE__", role)


def create_app(hub: Hub, *, own_hub: bool = True,
               on_ready: Callable[[], None] | None = None) -> Starlette:
    @contextlib.asynccontextmanager
    async def lifespan(_app: Starlette) -> AsyncIterator[None]:
        await hub.start()
        if on_ready is not None:
            on_ready()
        try:
            yield
        finally:
            if own_hub:
                await hub.close()

    def operator_ok(token: str | None) -> bool:
        return token is not None and secrets.compare_digest(token, hub.operator_token)

    async def index(request: HttpRequest) -> Response:
        if not operator_ok(request.query_params.get("token")):
            return HTMLResponse(
                "<!doctype html><title>trusbot workstation</title><p>The operator page needs "
                "the operator link printed when the workstation started. The read-only view "
                "is at <a href='/observer'>/observer</a>.</p>", status_code=403)
        return HTMLResponse(page("operator"), headers={"Cache-Control": "no-store"})

    async def observer(_request: HttpRequest) -> Response:
        return HTMLResponse(page("observer"), headers={"Cache-Control": "no-store"})

    async def health(_request: HttpRequest) -> Response:
        return PlainTextResponse("ok")

    def same_origin(ws: WebSocket) -> bool:
        """A page of another site in the same browser must not open our sockets (browsers
        send Origin on WebSocket handshakes; clients that are not browsers send none)."""
        origin = ws.headers.get("origin")
        if origin is None:
            return True
        return origin.split("://", 1)[-1].rstrip("/") == ws.headers.get("host", "")

    async def ws_operator(ws: WebSocket) -> None:
        if not same_origin(ws):
            await ws.close(code=4403, reason="cross-origin socket refused")
            return
        if not operator_ok(ws.query_params.get("token")):
            await ws.close(code=4403, reason="operator token required")
            return
        await serve(ws, "operator")

    async def ws_observer(ws: WebSocket) -> None:
        if not same_origin(ws):
            await ws.close(code=4403, reason="cross-origin socket refused")
            return
        await serve(ws, "observer")

    async def serve(ws: WebSocket, role: str) -> None:
        await ws.accept()
        conn = Connection(hub, ws, role, hub.new_client_id())
        if role == "operator" and hub.shared_id is None:
            conn.token = await hub.run(hub.bridge.presence, conn.client_id)
        hub.conns.add(conn)
        await hub.watch_frames()
        log.info("%s connection %s opened", role, conn.client_id)
        conn.queue({"t": "hello", "role": role, "client_id": conn.client_id,
                    "system": hub.bridge.system})
        conn.queue({"t": "calibration", **hub.calibration})
        for p in hub.jobs.values():
            if p.get("state") == "running":
                conn.queue({"t": "progress", "progress": p})
        tasks = [asyncio.create_task(conn.json_writer()),
                 asyncio.create_task(conn.frame_writer())]
        try:
            if hub.volume is not None:
                await conn.send_volume()
            while True:
                msg = await ws.receive()
                if msg["type"] == "websocket.disconnect":
                    break
                if msg.get("text") is not None:
                    await conn.handle(msg["text"])
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            conn.closed = True
            hub.conns.discard(conn)
            for t in tasks:
                t.cancel()
            log.info("%s connection %s closed", role, conn.client_id)
            # in a task of its own: the dead-man must run even if this handler is cancelled
            hub.spawn(hub.disconnected(conn))

    return Starlette(
        routes=[
            Route("/", index),
            Route("/observer", observer),
            Route("/healthz", health),
            Route("/favicon.ico", lambda _r: Response(status_code=204)),
            WebSocketRoute("/ws", ws_operator),
            WebSocketRoute("/ws/observer", ws_observer),
            Mount("/static", StaticFiles(directory=STATIC), name="static"),
        ],
        lifespan=lifespan,
    )


def new_token() -> str:
    return secrets.token_urlsafe(16)


def serve_forever(settings: Any, system: str = "sim", host: str = "127.0.0.1",
                  port: int = 8447, token: str | None = None, sim_phantoms: bool = False,
                  max_fps: float = 30.0,
                  on_ready: Callable[[str, str], None] | None = None) -> None:
    """Run the workstation until SIGINT/SIGTERM (``trusbot workstation``)."""
    import uvicorn

    from protocol.zenoh_config import session_user
    from workstation.bridge import Bridge

    token = token or new_token()
    with Bridge(settings, system) as bridge:
        hub = Hub(bridge, token, sim_phantoms=sim_phantoms, max_fps=max_fps,
                  shared_id=session_user(settings))
        base = f"http://{host}:{port}"
        operator_url, observer_url = f"{base}/?token={token}", f"{base}/observer"

        def ready() -> None:
            log.info("workstation: operator %s  observer %s", operator_url, observer_url)
            if on_ready is not None:
                on_ready(operator_url, observer_url)

        app = create_app(hub, on_ready=ready)
        config = uvicorn.Config(app, host=host, port=port, log_level="warning",
                                ws="websockets-sansio", lifespan="on",
                                timeout_graceful_shutdown=2)
        uvicorn.Server(config).run()
