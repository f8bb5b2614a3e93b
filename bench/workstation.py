"""Workstation figures against ``trusbot up --sim`` (frames at 30 fps); prints ONE JSON object.

* ``replay_30fps``: simulator frames recorded here, replayed at exactly 30 fps by a publisher
  in this process to a second workstation: latency, frames/s received and server CPU at 30 fps
  whatever rate the simulator manages on this machine.
* ``frame_latency_ms``: from the grabber's frame time (``FrameInfo.timestamp_s``, the monotonic
  clock every process here shares) to the binary WebSocket message arriving at a client that
  draws nothing and acknowledges at once, p50/p99, with the frames per second it got. Baseline
  in the same run: the same frames to a plain zenoh subscriber in this process (the path without
  the workstation); ``added_ms`` = workstation − baseline, p50. The split shows where the time
  goes (zenoh to the server, JPEG encoding, the WebSocket hop).
* ``stop_ms``: from STOP to the robot being STOPPED (the robot service's own
  ``moving -> stopped`` event, received here), p50/p99/max, mid-motion: the STOP button
  clicked on the operator page in headless Chromium (when ``/usr/bin/chromium`` exists; the
  DevTools round trip that carries the click, measured alone just before, as its baseline); the
  message that button sends, from a WebSocket client; and, baseline, ``RobotClient.stop()``
  straight over zenoh (these two interleaved).
* ``server_cpu_percent``: the workstation process's CPU (user+system, % of one core) while
  streaming 30 fps to one browser-like client, beside the same process idle (no client, so no
  frame subscription) over the same duration.

Run: ``uv run python bench/workstation.py [--seconds 15] [--stops 15]``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

import tomli_w
import websockets

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from config.models import default_sim_config
from protocol.client import RobotClient
from protocol.keys import Keys
from protocol.messages import RobotMode
from protocol.zenoh_config import ZenohSettings, open_session
from tests.ports import free_port
from workstation.server import FRAME_KIND, unpack_binary

ROOT = Path(__file__).resolve().parents[1]


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, math.ceil(q * len(s)) - 1))]


def summary(xs: list[float]) -> dict[str, float]:
    return {"p50": round(statistics.median(xs), 2), "p99": round(pct(xs, 0.99), 2),
            "max": round(max(xs), 2), "n": len(xs)}


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def wait_http(url: str, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with urllib.request.urlopen(url, timeout=1.0):
                return
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def start(tmp: Path) -> tuple[subprocess.Popen[bytes], subprocess.Popen[bytes], list[str], int]:
    robot_port, guidance_port, http_port = free_port(), free_port(), free_port()
    data = default_sim_config().model_dump(mode="json", exclude_none=True)
    data["zenoh"]["listen"] = [f"tcp/127.0.0.1:{robot_port}"]
    data["guidance"]["zenoh"]["listen"] = [f"tcp/127.0.0.1:{guidance_port}"]
    data["guidance"]["zenoh"]["connect"] = [f"tcp/127.0.0.1:{robot_port}"]
    data["guidance"]["storage_dir"] = str(tmp / "guidance")
    data["guidance"]["frame_publish_hz"] = 30
    data["guidance"]["grabber"]["fps"] = 30
    data["audit"]["path"] = str(tmp / "audit.jsonl")
    data["can"]["channel"] = f"bench-ws-{os.getpid()}"
    cfg = tmp / "robot.toml"
    cfg.write_text(tomli_w.dumps(data))
    endpoints = data["zenoh"]["listen"] + data["guidance"]["zenoh"]["listen"]
    env = {**os.environ, "TRUSBOT_WORKSTATION_PORT": "off", "PYTHONPATH": str(ROOT)}
    up = subprocess.Popen([sys.executable, "-m", "client.cli", "up", "--sim", "--config",
                           str(cfg)], cwd=tmp, env=env, stdout=subprocess.DEVNULL,
                          stderr=subprocess.DEVNULL)
    args = [a for e in endpoints for a in ("-e", e)]
    ws = subprocess.Popen([sys.executable, "-m", "client.cli", "workstation", *args, "--port",
                           str(http_port), "--token", "bench"], cwd=tmp, env=env,
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_http(f"http://127.0.0.1:{http_port}/healthz")
    return up, ws, endpoints, http_port


async def stream(url: str, seconds: float) -> tuple[list[float], list[dict[str, Any]], float]:
    lat: list[float] = []
    heads: list[dict[str, Any]] = []
    async with websockets.connect(url, max_size=None) as ws:
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            try:
                m = await asyncio.wait_for(ws.recv(), timeout=2.0)
            except TimeoutError:
                continue
            if isinstance(m, bytes):
                now = time.monotonic()
                kind, h, _ = unpack_binary(m)
                if kind == FRAME_KIND:
                    lat.append((now - h["t_grab"]) * 1e3)
                    heads.append({**h, "t_ws": now})
                    await ws.send(json.dumps({"t": "ack", "seq": h["seq"]}))
        return lat, heads, time.monotonic() - t0


def baseline_frames(session: Any, seconds: float,
                    keep: list[tuple[bytes, dict[str, Any]]] | None = None) -> list[float]:
    lat: list[float] = []

    def on(sample: Any) -> None:
        now = time.monotonic()
        info = json.loads(sample.attachment.to_bytes())
        lat.append((now - info["timestamp_s"]) * 1e3)
        if keep is not None and len(keep) < 30 and len(lat) % 3 == 0:
            keep.append((sample.payload.to_bytes(), info))

    sub = session.declare_subscriber(Keys("sim").frame, on)
    time.sleep(seconds)
    sub.undeclare()
    return lat


class StoppedEvents:
    def __init__(self, session: Any) -> None:
        self.times: list[float] = []
        self.sub = session.declare_subscriber(Keys("sim").robot_event, self._on)

    def _on(self, sample: Any) -> None:
        ev = json.loads(sample.payload.to_bytes())
        if ev.get("kind") == "state" and ev.get("details", {}).get("new") == "stopped":
            self.times.append(time.monotonic())

    def wait_after(self, t: float, timeout_s: float = 5.0) -> float:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            after = [x for x in self.times if x >= t]
            if after:
                return after[0]
            time.sleep(0.001)
        raise TimeoutError("robot did not stop")


def stop_trials(session: Any, url: str, n: int) -> tuple[list[float], list[float]]:
    robot = RobotClient(session, client_id="bench")
    token = robot.declare_presence()
    events = StoppedEvents(session)
    via_ws: list[float] = []
    direct: list[float] = []

    async def ws_session() -> None:
        async with websockets.connect(url, max_size=None) as ws:
            async def drain() -> None:
                async for _ in ws:
                    pass

            reader = asyncio.create_task(drain())
            loop = asyncio.get_running_loop()
            for i in range(2 * n):
                await loop.run_in_executor(None, prepare, robot, i)
                t0 = time.monotonic()
                if i % 2 == 0:
                    await ws.send(json.dumps({"t": "cmd", "id": i, "name": "stop"}))
                    t1 = await loop.run_in_executor(None, events.wait_after, t0)
                    via_ws.append((t1 - t0) * 1e3)
                else:
                    await loop.run_in_executor(None, robot.stop)
                    t1 = await loop.run_in_executor(None, events.wait_after, t0)
                    direct.append((t1 - t0) * 1e3)
            reader.cancel()

    try:
        asyncio.run(ws_session())
    finally:
        events.sub.undeclare()
        token.undeclare()
    return via_ws, direct


CHROMIUM = os.environ.get("TRUSBOT_CHROMIUM", "/usr/bin/chromium")


def browser_stops(session: Any, http_url: str,
                  n: int) -> tuple[list[float], list[float]] | None:
    """STOP clicked on the operator page in headless Chromium (the button's own handler, run
    through the DevTools protocol): to the robot's ``moving -> stopped`` event."""
    if not Path(CHROMIUM).exists():
        return None
    from playwright.sync_api import sync_playwright

    robot = RobotClient(session, client_id="bench")
    token = robot.declare_presence()
    events = StoppedEvents(session)
    out: list[float] = []
    rtt: list[float] = []
    args = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync"]
    try:
        with sync_playwright() as pw:
            ctx = pw.chromium.launch_persistent_context(
                tempfile.mkdtemp(prefix="trusbot-bench-chromium-"), executable_path=CHROMIUM,
                args=args, headless=True)
            try:
                page = ctx.new_page()
                page.goto(f"{http_url}/?token=bench")
                page.wait_for_function("window.trusbot && window.trusbot.ws && "
                                       "window.trusbot.ws.readyState === 1 && "
                                       "window.trusbot.frames > 0", timeout=30000)
                for i in range(n):
                    prepare(robot, i)
                    t0 = time.monotonic()
                    page.evaluate("0")
                    rtt.append((time.monotonic() - t0) * 1e3)
                    t0 = time.monotonic()
                    page.evaluate("document.getElementById('stop').click()")
                    try:
                        out.append((events.wait_after(t0) - t0) * 1e3)
                    except TimeoutError:
                        raise TimeoutError("STOP click did not stop the robot; page log:\n"
                                           + page.inner_text("#log")) from None
            finally:
                ctx.close()
    finally:
        events.sub.undeclare()
        token.undeclare()
    return out, rtt


def prepare(robot: RobotClient, i: int) -> None:
    """Robot enabled and moving (a long joint move), ready to be stopped."""
    q = robot.make_ready(clear=True).joints
    goal = [0.0, 0.0, math.radians(60.0 if q[2].position < 0 else -60.0), 0.0]
    robot.move_joints(goal, speed_scale=0.3, watchdog_s=5.0)
    deadline = time.monotonic() + 5.0
    while robot.state().mode is not RobotMode.MOVING:
        if time.monotonic() > deadline:
            raise TimeoutError("the move did not start")
        time.sleep(0.01)
    time.sleep(0.2 + 0.01 * (i % 7))


def replay(frames: list[tuple[bytes, dict[str, Any]]], seconds: float,
           fps: float = 30.0) -> dict[str, Any]:
    """The recorded simulator frames replayed at exactly ``fps`` by a publisher in this
    process (system ``bench``), to a second workstation process: its latency and CPU at 30 fps
    whatever the simulator manages on this machine."""
    port, http_port = free_port(), free_port()
    with open_session(ZenohSettings(listen=[f"tcp/127.0.0.1:{port}"])) as session:
        pub = session.declare_publisher(Keys("bench").frame)
        stop = threading.Event()

        def run() -> None:
            k = 0
            t0 = time.monotonic()
            while not stop.is_set():
                payload, info = frames[k % len(frames)]
                now = time.monotonic()
                pub.put(payload, attachment=json.dumps(
                    {**info, "seq": k, "timestamp_s": now}).encode())
                k += 1
                time.sleep(max(0.0, t0 + k / fps - time.monotonic()))

        thread = threading.Thread(target=run, name="replay", daemon=True)
        thread.start()
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        wsp = subprocess.Popen([sys.executable, "-m", "client.cli", "workstation", "-e",
                                f"tcp/127.0.0.1:{port}", "--system", "bench", "--port",
                                str(http_port), "--token", "bench"], env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            wait_http(f"http://127.0.0.1:{http_port}/healthz")
            time.sleep(1.0)
            c0, t0 = cpu_seconds(wsp.pid), time.monotonic()
            time.sleep(seconds / 2)
            idle = (cpu_seconds(wsp.pid) - c0) / (time.monotonic() - t0) * 100
            c0, t0 = cpu_seconds(wsp.pid), time.monotonic()
            lat, heads, dur = asyncio.run(stream(f"ws://127.0.0.1:{http_port}/ws?token=bench",
                                                 seconds))
            busy = (cpu_seconds(wsp.pid) - c0) / (time.monotonic() - t0) * 100
        finally:
            stop.set()
            thread.join(timeout=2.0)
            wsp.send_signal(2)
            try:
                wsp.wait(timeout=30)
            except subprocess.TimeoutExpired:
                wsp.kill()
            pub.undeclare()
    return {
        "frame_latency_ms": summary(lat),
        "split": {
            "publish_to_server": summary([(h["t_rx"] - h["t_grab"]) * 1e3 for h in heads]),
            "server_encode": summary([(h["t_enc"] - h["t_rx"]) * 1e3 for h in heads]),
            "encoded_to_client": summary([(h["t_ws"] - h["t_enc"]) * 1e3 for h in heads]),
        },
        "client_fps": round(len(lat) / dur, 1),
        "server_cpu_percent": {"streaming_30fps": round(busy, 1), "idle": round(idle, 1)},
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--stops", type=int, default=15)
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="trusbot-bench-ws-"))
    up, wsp, endpoints, port = start(tmp)
    try:
        url = f"ws://127.0.0.1:{port}/ws?token=bench"
        with open_session(ZenohSettings(connect=endpoints)) as session:
            robot = RobotClient(session, client_id="bench")
            deadline = time.monotonic() + 60.0
            while robot.state().mode is RobotMode.STARTING and time.monotonic() < deadline:
                time.sleep(0.2)
            time.sleep(2.0)
            # idle CPU of the workstation process: no browser, no frame subscription
            c0, t0 = cpu_seconds(wsp.pid), time.monotonic()
            time.sleep(a.seconds)
            idle = (cpu_seconds(wsp.pid) - c0) / (time.monotonic() - t0) * 100
            recorded: list[tuple[bytes, dict[str, Any]]] = []
            base = baseline_frames(session, a.seconds, recorded)
            c0, t0 = cpu_seconds(wsp.pid), time.monotonic()
            lat, heads, dur = asyncio.run(stream(url, a.seconds))
            busy = (cpu_seconds(wsp.pid) - c0) / (time.monotonic() - t0) * 100
            via_ws, direct = stop_trials(session, url, a.stops)
            clicks = browser_stops(session, f"http://127.0.0.1:{port}", a.stops)
    finally:
        for p in (wsp, up):
            p.send_signal(2)
        for p in (wsp, up):
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
    at30 = replay(recorded, a.seconds)
    split = {
        "grab_to_server": summary([(h["t_rx"] - h["t_grab"]) * 1e3 for h in heads]),
        "server_encode": summary([(h["t_enc"] - h["t_rx"]) * 1e3 for h in heads]),
        "encoded_to_client": summary([(h["t_ws"] - h["t_enc"]) * 1e3 for h in heads]),
    }
    out: dict[str, Any] = {
        "replay_30fps": at30,
        "frame_latency_ms": {
            "workstation": summary(lat),
            "baseline_zenoh_subscriber": summary(base),
            "added_ms_p50": round(statistics.median(lat) - statistics.median(base), 2),
            "split": split,
            "client_fps": round(len(lat) / dur, 1),
            "baseline_fps": round(len(base) / a.seconds, 1),
            "frames_configured_hz": 30,
        },
        "stop_ms": {"browser_click": summary(clicks[0]) if clicks else "no chromium",
                    "devtools_roundtrip_baseline": summary(clicks[1]) if clicks else None,
                    "workstation_ws": summary(via_ws), "baseline_robot_client": summary(direct)},
        "server_cpu_percent": {"streaming_sim": round(busy, 1), "idle": round(idle, 1)},
        "cpus": os.cpu_count(),
        "load_avg_1min": round(os.getloadavg()[0], 2),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    threading.excepthook = lambda args: None  # zenoh threads at interpreter exit
    main()
