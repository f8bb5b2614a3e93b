"""End to end: ``trusbot up --sim`` (robot service, guidance process, simulated world and the
workstation it starts) driven through the page in headless Chromium (Debian's ``chromium``,
driven by Playwright's Python API: no browser download).

Every step is checked on the robot's own state over zenoh and on the simulator's ground truth
(``sim/robot/joints``), not only on the page. The screenshots in the README are taken here.
Without Chromium this test FAILS (CI must install it: ``apt-get install -y chromium``).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import tomli_w

from config.models import default_sim_config
from protocol.client import GuidanceClient, RobotClient
from protocol.keys import Keys
from protocol.messages import CalibrationReply, CalibrationRequest, RobotMode, RobotState
from protocol.zenoh_config import ZenohSettings, open_session
from tests.ports import free_port

CHROMIUM = os.environ.get("TRUSBOT_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync"]
ROOT = Path(__file__).resolve().parents[1]
README_IMG = ROOT / "docs" / "img"
"""Where the README's screenshots live: the test writes there with TRUSBOT_UPDATE_SCREENSHOTS=1
(to refresh them), otherwise into its tmp_path, so a test run leaves the tree clean."""

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]


def wait_until(cond: Callable[[], Any], timeout_s: float, what: str,
               poll_s: float = 0.05) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        v = cond()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(poll_s)


class Up:
    """``trusbot up --sim`` on free ports in a scratch folder; the workstation's URL is read
    from its log, as a user would."""

    def __init__(self, tmp: Path) -> None:
        robot_port, guidance_port, self.http_port = free_port(), free_port(), free_port()
        data = default_sim_config().model_dump(mode="json", exclude_none=True)
        data["zenoh"]["listen"] = [f"tcp/127.0.0.1:{robot_port}"]
        data["guidance"]["zenoh"]["listen"] = [f"tcp/127.0.0.1:{guidance_port}"]
        data["guidance"]["zenoh"]["connect"] = [f"tcp/127.0.0.1:{robot_port}"]
        data["guidance"]["storage_dir"] = str(tmp / "guidance")
        data["audit"]["path"] = str(tmp / "audit.jsonl")
        data["can"]["channel"] = f"e2e-{os.getpid()}"
        # this shared 2-core machine also runs the browser (and, here, other agents' work):
        # heartbeats longer than in production, so a starved process is not a lost drive
        data["drive"]["heartbeat_ms"] = 500
        data["drive"]["master_timeout_ms"] = 2000
        data["drive"]["following_error_timeout_ms"] = 1000  # a starved loop is not a fault here
        # and a starved workstation's beat thread is not a frozen commander (CI saw a job
        # cancelled by the 200 ms default while chromium rendered)
        data["access"]["deadman_timeout_ms"] = 1000
        for j in data["joints"]:
            j["following_error_window"] = 3 * j["following_error_window"]
        cfg = tmp / "robot.toml"
        cfg.write_text(tomli_w.dumps(data))
        self.endpoints = data["zenoh"]["listen"] + data["guidance"]["zenoh"]["listen"]
        env = {**os.environ, "TRUSBOT_WORKSTATION_PORT": str(self.http_port)}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "client.cli", "up", "--sim", "--config", str(cfg)],
            cwd=tmp, env={**env, "PYTHONPATH": str(ROOT)}, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, name="up-log", daemon=True)
        self._reader.start()
        try:
            m = wait_until(self._url, 120.0, "the workstation URL in the log of trusbot up",
                           poll_s=0.2)
        except AssertionError:
            self.close()
            raise AssertionError("trusbot up did not log the workstation URL:\n"
                                 + "".join(self.lines[-40:])) from None
        # 5 frames/s to each page is plenty to see the image live, and spares the CPU
        self.operator_url, self.observer_url = m[0] + "&fps=5", m[1] + "?fps=5"

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)

    def _url(self) -> tuple[str, str] | None:
        if self.proc.poll() is not None:
            raise AssertionError("trusbot up exited:\n" + "".join(self.lines[-40:]))
        for line in self.lines:
            m = re.search(r"workstation up: operator (\S+)\s+observer (\S+)", line)
            if m:
                return m.group(1), m.group(2)
        return None

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(2)  # Ctrl-C, as a user stops it
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self._reader.join(timeout=5)


class Truth:
    """The robot's state (its own service) and the simulated drives' true joints."""

    def __init__(self, session: Any, system: str = "sim") -> None:
        self.robot = RobotClient(session, system=system, client_id="e2e-check")
        self.guidance = GuidanceClient(session, system=system, client_id="e2e-check")
        self._lock = threading.Lock()
        self.samples: list[tuple[float, list[float]]] = []
        self._sub = session.declare_subscriber(Keys(system).sim("robot", "joints"), self._on)

    def _on(self, sample: Any) -> None:
        msg = json.loads(sample.payload.to_bytes())
        with self._lock:
            self.samples.append((time.monotonic(), [float(x) for x in msg["q_true"]]))
            del self.samples[:-500]

    def q(self) -> list[float]:
        with self._lock:
            assert self.samples, "no simulator ground truth received"
            return list(self.samples[-1][1])

    def since(self, t: float) -> list[list[float]]:
        with self._lock:
            return [q for (ts, q) in self.samples if ts >= t]

    def state(self) -> RobotState:
        return self.robot.state()

    def close(self) -> None:
        self._sub.undeclare()


def _dist(a: list[float], b: list[float]) -> float:
    """Joint-space distance with rotary joints in degrees and d in mm."""
    return max(abs(math.degrees(x - y)) if i < 3 else abs(x - y)
               for i, (x, y) in enumerate(zip(a, b, strict=True)))


def _require_chromium() -> None:
    if not Path(CHROMIUM).exists():
        pytest.fail(f"Chromium not found at {CHROMIUM}: install it (Debian: apt-get install -y "
                    "chromium) or point TRUSBOT_CHROMIUM at it; this test must not be skipped")


@contextlib.contextmanager
def running_up() -> Iterator[Up]:
    u = Up(Path(tempfile.mkdtemp(prefix="trusbot-e2e-")))
    try:
        yield u
    finally:
        u.close()


def _browser() -> Any:
    _require_chromium()
    from playwright.sync_api import sync_playwright

    return sync_playwright()


def test_workstation_in_a_browser(tmp_path: Path) -> None:
    _require_chromium()  # a failure, never a skip: CI must install chromium
    img = README_IMG if os.environ.get("TRUSBOT_UPDATE_SCREENSHOTS") == "1" else tmp_path
    img.mkdir(parents=True, exist_ok=True)
    with running_up() as up, open_session(ZenohSettings(connect=up.endpoints)) as session, \
            _browser() as pw:
        truth = Truth(session)
        profile = tempfile.mkdtemp(prefix="trusbot-chromium-")
        ctx = pw.chromium.launch_persistent_context(
            profile, executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True,
            viewport={"width": 1400, "height": 1050})
        try:
            _operator_flow(ctx, up, truth, img)
            _observer_flow(ctx, up, truth)
            _disconnect_flow(ctx, up, truth)
        except AssertionError as exc:  # with what the services said about it
            said = [ln for ln in up.lines
                    if re.search(r"WARNING|ERROR|dead-man|silent|vanished|cancel", ln)]
            raise AssertionError(f"{exc}\n--- trusbot up said:\n" + "".join(said[-30:])
                                 ) from exc
        finally:
            ctx.close()
            truth.close()


def _until(page: Any, cond: Callable[[], Any], timeout_s: float, what: str) -> Any:
    """wait_until, with the page's message log in the failure."""
    try:
        return wait_until(cond, timeout_s, what)
    except AssertionError as exc:
        log = page.inner_text("#log") if not page.is_closed() else "(page closed)"
        raise AssertionError(f"{exc}; page log:\n{log}") from None


def _js(page: Any, expr: str) -> Any:
    return page.evaluate(expr)


def _progress(page: Any) -> tuple[float, str, str]:
    v = page.eval_on_selector("#job-progress",
                              "e => [e.value, e.dataset.state || '', e.dataset.job || '']")
    return float(v[0]), str(v[1]), str(v[2])


def _run_job(page: Any, button: str, timeout_s: float,
             during: Callable[[float], None] | None = None) -> list[float]:
    """Click a job button; follow the progress bar until that job ends: its values."""
    before = _progress(page)[2]
    page.click(f"button[data-cmd={button}]")
    job = wait_until(lambda: _progress(page)[2] not in ("", before) and _progress(page)[2],
                     20.0, f"{button} job on the progress bar")
    values: list[float] = []
    deadline = time.monotonic() + timeout_s
    while True:
        v, state, current = _progress(page)
        if current == job:
            values.append(v)
            if during is not None:
                during(v)
            if state and state != "running":
                assert state == "done", f"{button} ended {state}:\n{page.inner_text('#log')}"
                return values
        assert time.monotonic() < deadline, f"{button} did not finish in {timeout_s} s"
        time.sleep(0.1)


def _assert_advancing(values: list[float], what: str) -> None:
    distinct = sorted(set(values))
    assert len(distinct) >= 3 and distinct[-1] == 1.0, f"{what} progress {distinct}"
    assert all(b >= a - 1e-9 for a, b in itertools.pairwise(values)), \
        f"{what} progress went backwards: {values}"


def _operator_flow(ctx: Any, up: Up, truth: Truth, img: Path) -> None:
    page = ctx.new_page()
    page_errors: list[str] = []
    page.on("pageerror", lambda e: page_errors.append(str(e)))
    page.goto(up.operator_url)
    # the page loads and the live image changes
    _until(page, lambda: _js(page, "window.trusbot.frames") >= 2, 30.0, "live frames")
    seq0 = _js(page, "window.trusbot.lastSeq")
    _until(page, lambda: _js(page, "window.trusbot.lastSeq") > seq0, 10.0, "a newer frame")
    assert page.locator("#stop").is_visible()

    # enable and home: on the robot's own state
    _until(page, lambda: truth.state().mode is RobotMode.DISABLED, 30.0, "robot ready")
    page.click("button[data-cmd=enable]")
    _until(page, lambda: truth.state().mode is RobotMode.ENABLED, 20.0, "robot enabled")
    page.click("button[data-cmd=home]")
    _until(page, lambda: (lambda s: s.homed and s.mode is RobotMode.ENABLED)(truth.state()),
               60.0, "robot homed")
    _until(page, lambda: "homed" in page.inner_text("#log"), 10.0, "homed on the page")

    # a short probe calibration, the needle guide, a short scan: progress bars advance
    page.fill("#n-poses", "8")
    _assert_advancing(_run_job(page, "calibrate_probe", 240.0), "probe calibration")
    active = truth.guidance.call("calibration", CalibrationRequest(action="list"),
                                 CalibrationReply).active
    assert "probe" in active
    _until(page, lambda: active["probe"] in page.inner_text("#cal-probe"), 10.0,
               "the active probe calibration on the page")
    page.fill("#needle-sweep", "10")
    page.fill("#needle-step", "2")
    _run_job(page, "calibrate_needle", 240.0)
    _until(page, lambda: _js(page, "window.trusbot.calibration && "
                                 "window.trusbot.calibration.guide.length > 0"),
               10.0, "the needle guide overlay")

    page.fill("#scan-from", "-20")
    page.fill("#scan-to", "20")
    page.fill("#scan-step", "4")
    shot = {"done": False}

    def screenshot_mid_scan(v: float) -> None:
        if not shot["done"] and 0.3 < v < 0.9:
            page.screenshot(path=str(img / "workstation-scan.png"), full_page=True)
            shot["done"] = True

    _assert_advancing(_run_job(page, "scan", 240.0, screenshot_mid_scan), "scan")
    assert shot["done"], "no screenshot during the scan"
    _until(page, lambda: page.eval_on_selector("#slice-k", "e => e.dataset.ready === '1'"),
               20.0, "the volume's slices")

    # click a target on a slice: a plan with its insertion depth, nothing moves yet
    q_before = truth.q()
    slice_k = page.locator("#slice-k")
    slice_k.scroll_into_view_if_needed()
    box = slice_k.bounding_box()
    assert box is not None
    slice_k.click(position={"x": box["width"] * 0.5, "y": box["height"] * 0.5})
    _until(page, lambda: page.is_visible("#plan"), 30.0, "the target plan")
    text = page.inner_text("#plan-text")
    assert "mm mark" in text and "Move?" in text
    plan = _js(page, "window.trusbot.plan")
    assert plan["insertion_depth_mm"] > 0
    page.wait_for_timeout(500)
    page.screenshot(path=str(img / "workstation-target.png"), full_page=True)
    for name in ("workstation-scan.png", "workstation-target.png"):
        assert (img / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert _dist(truth.q(), q_before) < 0.05, "the robot moved before the confirmation"
    assert truth.state().mode is RobotMode.ENABLED

    # confirm (slowly), see the robot move, press STOP mid-motion, see it stop
    page.fill("#speed", "0.1")
    page.click("#confirm-move")
    _until(page, lambda: truth.state().mode is RobotMode.MOVING, 20.0, "the target motion")
    _until(page, lambda: _dist(truth.q(), q_before) > 0.3, 20.0, "the robot moving (truth)")
    st = truth.state()
    assert st.motion is not None and st.motion.fraction < 0.7, "too late to test STOP"
    t_click = time.monotonic()
    page.click("#stop")
    _until(page, lambda: truth.state().mode is RobotMode.STOPPED, 5.0, "the robot stopped")
    stopped_s = time.monotonic() - t_click
    time.sleep(0.5)
    q_stop = truth.q()
    time.sleep(0.5)
    tail = truth.since(time.monotonic() - 0.4)
    assert tail and all(_dist(q, q_stop) < 0.02 for q in tail), "the motors still move"
    goal = [math.radians(plan["q_deg_mm"][i]) if i < 3 else plan["q_deg_mm"][3]
            for i in range(4)]
    assert _dist(q_stop, goal) > 0.2, "the robot reached the target: STOP came too late"
    assert stopped_s < 2.0
    _until(page, lambda: "cancelled" in page.inner_text("#log")
               or "robot stopped" in page.inner_text("#log"), 10.0, "STOP on the page")
    assert not page_errors, page_errors
    page.close()


def _observer_flow(ctx: Any, up: Up, truth: Truth) -> None:
    """Read-only: same image and state, no controls, forged control messages refused."""
    page = ctx.new_page()
    page.goto(up.observer_url)
    _until(page, lambda: _js(page, "window.trusbot.frames") >= 2, 30.0, "frames on the observer")
    _until(page, lambda: _js(page, "window.trusbot.state && window.trusbot.state.mode")
               == "stopped", 10.0, "robot state on the observer")
    assert page.locator("button").count() == 0
    assert page.locator("input").count() == 0
    assert page.locator(".control").count() == 0
    assert truth.state().mode is RobotMode.STOPPED
    for name in ("clear_fault", "home", "enable"):
        page.evaluate("n => window.trusbot.ws.send(JSON.stringify("
                      "{t: 'cmd', id: 77, name: n, args: {}, role: 'operator'}))", name)
    errors = _until(page, lambda: (lambda e: e if len(e) >= 3 else None)(
        _js(page, "window.trusbot.errors")), 10.0, "the refusals")
    assert all(e["code"] == "not_permitted" for e in errors)
    time.sleep(1.0)
    assert truth.state().mode is RobotMode.STOPPED  # clear_fault was not executed
    page.close()


def _disconnect_flow(ctx: Any, up: Up, truth: Truth) -> None:
    """The needle interlock toggle; then the controlling browser goes away during a job: the
    robot stops."""
    page = ctx.new_page()
    page.goto(up.operator_url)
    _until(page, lambda: _js(page, "window.trusbot.state"), 20.0, "state")
    page.click("button[data-cmd=clear_fault]")
    _until(page, lambda: truth.state().mode is RobotMode.DISABLED, 10.0, "stop cleared")
    page.click("button[data-cmd=enable]")
    _until(page, lambda: truth.state().mode is RobotMode.ENABLED, 20.0, "robot enabled")
    # the needle-inserted interlock: set from the page, motion refused with a readable reason
    page.check("#interlock")
    _until(page, lambda: truth.state().interlocks.needle_inserted, 10.0, "interlock set")
    _until(page, lambda: "YES" in page.inner_text("#interlock-state"), 10.0, "interlock shown")
    page.fill("#scan-from", "-10")
    page.fill("#scan-to", "10")
    page.fill("#scan-step", "5")
    page.click("button[data-cmd=scan]")  # its first move is refused: the job fails, says why
    _until(page, lambda: "needle-inserted interlock is set" in page.inner_text("#log"), 20.0,
           "the interlock's refusal on the page")
    _until(page, lambda: _progress(page)[1] == "failed", 20.0, "the scan failed")
    assert truth.state().mode is RobotMode.STOPPED  # a failed job stops the robot
    page.click("button[data-cmd=clear_fault]")
    _until(page, lambda: truth.state().mode is RobotMode.DISABLED, 10.0, "stop cleared")
    page.click("button[data-cmd=enable]")
    _until(page, lambda: truth.state().mode is RobotMode.ENABLED, 20.0, "robot enabled")
    page.uncheck("#interlock")
    _until(page, lambda: not truth.state().interlocks.needle_inserted, 10.0, "interlock off")
    page.fill("#scan-from", "-30")
    page.fill("#scan-to", "30")
    page.fill("#scan-step", "1")
    page.click("button[data-cmd=scan]")
    _until(page, lambda: _progress(page)[1] == "running" and _progress(page)[0] > 0.02, 30.0,
               "the scan running")
    page.close()  # the browser tab goes away mid-job
    _until(page, lambda: truth.state().mode is RobotMode.STOPPED, 10.0,
               "the dead-man stopping the robot")
