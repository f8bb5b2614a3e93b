"""Hardware-in-loop: the robot controller / service on SocketCAN ``vcan0`` (real kernel CAN
frames) with one simulated-drive process per joint. Run with ``pytest -m hil tests/hil`` where
vcan0 exists, or ``scripts/hil-vm`` on a kernel without CAN.

Assertions are on the frames seen on the bus (kernel timestamps) and on the resulting states.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import can
import pytest
import tomli_w

from config.models import RobotConfig
from daemon.audit import AuditLog
from daemon.robot.controller import HEARTBEAT_LOSS_PERIODS, RobotController
from daemon.robot.events import EventSink
from drivers.cia402 import State
from protocol.client import RobotClient
from protocol.errors import FaultError, NotRunningError
from protocol.messages import RobotMode
from protocol.zenoh_config import ZenohSettings, open_session
from tests.hil.rig import (
    DRIVE_TICK_HZ,
    EMCY_HEARTBEAT,
    HIL_TIMING,
    MASTER_ID,
    NODES,
    VCAN,
    Allowance,
    Capture,
    DriveProcesses,
    ServiceProcess,
    emcy_code,
    last_before,
    rpdo1,
    tpdo1,
    tpdo1_state,
    wait_for,
)
from tests.ports import free_port
from tests.robot_rig import make_config

pytestmark = [pytest.mark.hil, pytest.mark.timeout(900)]


QUICK_STOP_CW = 0x0002
STOPPED_STATES = (State.QUICK_STOP_ACTIVE, State.SWITCH_ON_DISABLED)
GOAL_DEG_MM = (5.0, -3.0, 10.0, 12.0)
def q_of(deg_mm: tuple[float, float, float, float]) -> list[float]:
    return [math.radians(deg_mm[0]), math.radians(deg_mm[1]), math.radians(deg_mm[2]), deg_mm[3]]


def heartbeat_gaps(capture: Capture) -> str:
    """The longest gap between two heartbeats of each drive on the wire (kernel times)."""
    parts = []
    for n in NODES:
        t = [m.timestamp for m in capture.select(0x700 + n)]
        gap = max((b - a for a, b in itertools.pairwise(t)), default=math.nan)
        parts.append(f"node {n} {gap * 1e3:.0f} ms over {len(t)} heartbeats")
    return "longest heartbeat gaps on the wire: " + ", ".join(parts)


def hil_config(tmp_path: Path, **overrides: Any) -> RobotConfig:
    return make_config(VCAN, tmp_path, can__interface="socketcan", **HIL_TIMING, **overrides)


@contextmanager
def controller(tmp_path: Path) -> Iterator[RobotController]:
    cfg = hil_config(tmp_path)
    events = EventSink(AuditLog(cfg.audit.path))
    ctrl = RobotController(cfg, events)
    try:
        ctrl.start()
        wait_for(lambda: ctrl.mode is RobotMode.DISABLED, timeout_s=60.0, what="DISABLED")
        yield ctrl
    finally:
        ctrl.close()
        events.close()


def enable_and_home(ctrl: RobotController) -> None:
    ctrl.enable("hil")
    ctrl.home("hil", watchdog_s=30.0)
    wait_for(
        lambda: ctrl.mode is RobotMode.ENABLED and ctrl.state().homed,
        timeout_s=60.0,
        what="homing done",
    )


def move(ctrl: RobotController, deg_mm: tuple[float, float, float, float]) -> dict[str, Any]:
    _, move_id, duration = ctrl.move_joints("hil", q_of(deg_mm), 1.0, 60.0)
    wait_for(
        lambda: (ctrl.state().last_motion or {}).get("move_id") == move_id,
        timeout_s=duration + 15.0,
        what=f"move {move_id} end",
    )
    last = ctrl.state().last_motion
    assert last is not None
    return last


def assert_at_goal_on_the_wire(
    capture: Capture, ctrl: RobotController, deg_mm: tuple[float, float, float, float]
) -> None:
    """The last TPDO1 of every node shows its position within the move tolerance of the goal."""
    tol = ctrl.config.loop.position_tolerance
    for ax, j, q in zip(ctrl.axes, ctrl.config.joints, q_of(deg_mm), strict=True):
        frames = capture.select(0x180 + j.node_id)
        assert frames, f"no TPDO1 from node {j.node_id}"
        _, pos, _ = tpdo1(frames[-1])
        err = abs(pos / ax.counts_per_unit - q) / j.to_internal
        assert err <= tol, f"{j.name}: {err:.4f} deg/mm from the goal (tolerance {tol})"


def test_enable_home_move_stop(drives: DriveProcesses, capture: Capture, tmp_path: Path) -> None:
    with controller(tmp_path) as ctrl:
        enable_and_home(ctrl)
        for n in NODES:  # every drive reports OPERATION ENABLED in its own TPDO1
            assert tpdo1_state(capture.select(0x180 + n)[-1]) is State.OPERATION_ENABLED
        last = move(ctrl, GOAL_DEG_MM)
        assert last["result"] == "done", last
        time.sleep(0.1)
        assert_at_goal_on_the_wire(capture, ctrl, GOAL_DEG_MM)

        ctrl.move_joints("hil", q_of((0.0, 0.0, 0.0, 0.0)), 1.0, 60.0)
        time.sleep(0.4)
        t_stop = time.time()
        ctrl.stop("hil")
        capture.wait_for(
            lambda: all(
                any(rpdo1(m)[0] == QUICK_STOP_CW for m in capture.select(0x200 + n, t_stop))
                for n in NODES
            ),
            2.0,
            "a quick-stop controlword to every drive",
        )
        capture.wait_for(
            lambda: all(
                any(tpdo1_state(m) in STOPPED_STATES for m in capture.select(0x180 + n, t_stop))
                for n in NODES
            ),
            3.0,
            "every drive's statusword showing the quick stop",
        )
        time.sleep(0.5)
        assert ctrl.mode is RobotMode.STOPPED  # latched
        # no drive moves any more: the last two TPDO1 positions of each node agree
        for n in NODES:
            frames = capture.select(0x180 + n)
            assert tpdo1(frames[-1])[1] == tpdo1(frames[-2])[1], f"node {n} still moving"


def test_drive_process_killed_faults_within_bound(
    allowance: Allowance, drives: DriveProcesses, capture: Capture, tmp_path: Path
) -> None:
    with controller(tmp_path) as ctrl:
        enable_and_home(ctrl)
        ctrl.move_joints("hil", q_of(GOAL_DEG_MM), 1.0, 60.0)
        time.sleep(0.3)
        t_kill = drives.kill(2)
        wait_for(lambda: ctrl.mode is RobotMode.FAULT, timeout_s=3.0, what="FAULT")
        faults = [f for f in ctrl.state().faults if f.source == "rx" and "silent" in f.message]
        assert faults, ctrl.state().faults
        last_hb = last_before(capture.select(0x702), t_kill)
        assert last_hb is not None
        detect_s = faults[0].wall_time - last_hb.timestamp
        cfg = ctrl.config
        limit_s = HEARTBEAT_LOSS_PERIODS * cfg.drive.heartbeat_ms / 1e3
        # The rule (protocol.presence.Listening), on the controller's clock: silent for the
        # limit from when its receive thread took the last heartbeat, not counting the time
        # its own loop was stalled (deaf), judged on the first tick after, which comes within
        # a period plus the stall threshold (a later one is a stall). On the wire's clock add
        # the receive thread's lag for that last heartbeat, measured, and one scheduling
        # allowance for the fault's timestamp.
        to_mono = time.monotonic() - time.time()
        rx = next(ax for ax in ctrl.axes if ax.name == "rx")
        now = time.monotonic()
        age = rx.drive.heartbeat_age(now)
        assert age is not None
        heard_mono = now - age
        lag_s = heard_mono - (last_hb.timestamp + to_mono)
        deaf_s = ctrl.listening.deaf(heard_mono, faults[0].wall_time + to_mono)
        tick_s = 1.0 / cfg.loop.rate_hz + ctrl.listening.stall_s
        bound_s = lag_s + limit_s + deaf_s + tick_s + allowance.s
        print(f"drive loss detected {detect_s * 1e3:.1f} ms after its last heartbeat on the "
              f"wire (bound {bound_s * 1e3:.0f} ms: receive lag {lag_s * 1e3:.0f} + limit "
              f"{limit_s * 1e3:.0f} + the loop's stalls {deaf_s * 1e3:.0f} + a late tick "
              f"{tick_s * 1e3:.0f} + {allowance})")  # fmt: skip
        assert detect_s <= bound_s
        # never before 3 heartbeat periods (a slow drive is not a dead one)
        assert detect_s >= HEARTBEAT_LOSS_PERIODS * cfg.drive.heartbeat_ms / 1e3 - 0.005
        t_fault = faults[0].wall_time
        capture.wait_for(
            lambda: all(
                any(rpdo1(m)[0] == QUICK_STOP_CW for m in capture.select(0x200 + n, t_fault - 0.01))
                for n in NODES
                if n != 2
            ),
            2.0,
            "quick stop of the other drives",
        )


def test_service_killed_drives_quick_stop_by_their_heartbeat_consumer(
    allowance: Allowance, drives: DriveProcesses, capture: Capture, tmp_path: Path
) -> None:
    port = free_port()
    cfg = hil_config(tmp_path, zenoh__listen=[f"tcp/127.0.0.1:{port}"])
    cfg_path = tmp_path / "robot.toml"
    cfg_path.write_text(tomli_w.dumps(cfg.model_dump(mode="json", exclude_none=True)))
    service = ServiceProcess(cfg_path, tmp_path / "robotd.log")
    sync_task: can.broadcastmanager.CyclicSendTaskABC | None = None
    try:
        with open_session(ZenohSettings(connect=[f"tcp/127.0.0.1:{port}"])) as session:
            robot = RobotClient(session, system=cfg.system.name, client_id="hil", timeout_s=30.0)

            def up() -> bool:
                try:
                    return robot.state().mode is RobotMode.DISABLED
                except NotRunningError:
                    return False

            wait_for(up, timeout_s=240.0, what="robot service DISABLED")
            try:
                robot.enable()
            except FaultError as exc:  # say whether the wire was silent or the service deaf
                raise AssertionError(f"{exc}; {heartbeat_gaps(capture)}") from exc
            homing = robot.home().move_id
            assert homing is not None
            robot.wait_motion(homing, timeout_s=30.0)
            robot.move_joints(q_of(GOAL_DEG_MM), watchdog_s=60.0)
            time.sleep(0.4)
            t_kill = service.kill()
        # The master's SYNC died with it: an observer sends SYNC so the drives' TPDO1 show
        # their statusword (SYNC is not the heartbeat their consumer watches, 0x77F).
        sync_task = capture.bus.send_periodic(
            can.Message(arbitration_id=0x080, data=b"", is_extended_id=False),
            1.0 / cfg.loop.rate_hz,  # at the master's rate: no extra load when the drives react
        )
        capture.wait_for(
            lambda: all(
                any(emcy_code(m) == EMCY_HEARTBEAT for m in capture.select(0x080 + n, t_kill))
                for n in NODES
            ),
            3.0,
            "EMCY 0x8130 (heartbeat lost) from every drive",
        )
        capture.wait_for(
            lambda: all(
                any(tpdo1_state(m) in STOPPED_STATES for m in capture.select(0x180 + n, t_kill))
                for n in NODES
            ),
            3.0,
            "every drive's statusword showing the quick stop",
        )
        last_hb = last_before(capture.select(0x700 + MASTER_ID), t_kill)
        assert last_hb is not None
        timeout_s = cfg.drive.master_timeout_ms / 1e3
        tick_s = 1.0 / DRIVE_TICK_HZ
        for n in NODES:
            emcy = next(
                m for m in capture.select(0x080 + n, t_kill) if emcy_code(m) == EMCY_HEARTBEAT
            )
            react_s = emcy.timestamp - last_hb.timestamp
            bound_s = timeout_s + tick_s  # the consumer's timeout, checked every drive tick
            # The reaction takes three wake-ups of the drive process, each late by the guest's
            # scheduling delay: the receipt of the last master heartbeat (it restarts the
            # consumer's timer), the tick that finds the timeout passed, and the EMCY's send.
            # That delay is the allowance measured at the start or, when larger (the guest
            # stalls when the host is busy: UML is one process), this drive's own latency in
            # the same window, its TPDO1 answer to each observer SYNC on the wire. (At one
            # delay, an idle run failed by 3 ms: 1047.0 ms against 1040 + 3.8.)
            late_s = sync_answer_latency(capture, n, last_hb.timestamp, emcy.timestamp)
            slack_s = 3 * max(allowance.s, late_s)
            print(f"node {n}: EMCY 0x8130 {react_s * 1e3:.1f} ms after the last master heartbeat "
                  f"(bound {bound_s * 1e3:.0f} ms + {slack_s * 1e3:.0f} ms: {allowance}; this "
                  f"drive's worst SYNC answer in the window {late_s * 1e3:.1f} ms)")  # fmt: skip
            assert timeout_s - 0.005 <= react_s <= bound_s + slack_s
        time.sleep(1.0)
        for n in NODES:  # standing still
            frames = capture.select(0x180 + n)
            assert tpdo1(frames[-1])[1] == tpdo1(frames[-2])[1], f"node {n} still moving"
    finally:
        if sync_task is not None:
            sync_task.stop()
        service.close()


def sync_answer_latency(capture: Capture, node: int, after: float, before: float) -> float:
    """The longest wait, on the wire, between a SYNC in [after, before] and ``node``'s next
    TPDO1 (a drive answers SYNC from its receive thread: how late that process ran then)."""
    tpdos = [m.timestamp for m in capture.select(0x180 + node, after)]
    worst = 0.0
    for s in (m.timestamp for m in capture.select(0x080, after, before)):
        nxt = next((t for t in tpdos if t >= s), None)
        if nxt is not None:
            worst = max(worst, nxt - s)
    return worst


# Unrelated traffic: 16 ids outside the CiA 301 predefined connection set (0x7F0-0x7FF), each
# sent by the kernel (python-can's BCM tasks) every 32 ms, 500 frames/s in all (twice the
# robot's own traffic at the hil rates). In a VM under software emulation one 2 kHz kernel timer
# delivered only ~230 frames/s and starved the guest.
FLOOD_IDS = range(0x7F0, 0x800)
FLOOD_HZ = 500.0


def test_flooded_bus_still_moves_correctly(
    drives: DriveProcesses, capture: Capture, tmp_path: Path
) -> None:
    period_s = len(FLOOD_IDS) / FLOOD_HZ
    floods = [
        capture.bus.send_periodic(
            can.Message(arbitration_id=i, data=bytes(range(8)), is_extended_id=False), period_s
        )
        for i in FLOOD_IDS
    ]
    try:
        with controller(tmp_path) as ctrl:
            enable_and_home(ctrl)
            t0 = time.time()
            last = move(ctrl, GOAL_DEG_MM)
            t1 = time.time()
            assert last["result"] == "done", last
            assert ctrl.mode is RobotMode.ENABLED and not ctrl.state().faults
            time.sleep(0.1)
            assert_at_goal_on_the_wire(capture, ctrl, GOAL_DEG_MM)
            # the flood really ran during the move (kernel timestamps of the captured frames)
            time.sleep(0.5)  # candump's stdio buffer reaches its file
            n_flood = sum(len(capture.wire_times(i, t0, t1)) for i in FLOOD_IDS)
            assert n_flood >= 0.8 * FLOOD_HZ * (t1 - t0), f"{n_flood} flood frames"
            # every setpoint step on the wire respected the joint velocity limit (safety 2)
            dt = 1.0 / ctrl.config.loop.rate_hz
            for ax, j in zip(ctrl.axes, ctrl.config.joints, strict=True):
                targets = [rpdo1(m)[1] for m in capture.select(0x200 + j.node_id, t0, t1)]
                steps = [abs(b - a) for a, b in itertools.pairwise(targets)]
                limit = ax.max_velocity * ax.counts_per_unit * dt * 1.05 + 1
                assert max(steps) <= limit, f"{j.name}: step {max(steps)} counts > {limit:.0f}"
    finally:
        for task in floods:
            task.stop()
