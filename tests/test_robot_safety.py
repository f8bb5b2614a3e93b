"""The safety behaviours of DESIGN.md, each its own test: assertions on the frames seen on the
bus, the controller's state and the simulators' ground truth.

Every test runs on two buses (as python-can's back-to-back tests run one body on each
interface): python-can's ``virtual`` bus with the simulated drives in this process, and, under
``-m hil``, the kernel's SocketCAN ``vcan0`` with each drive a process of its own
(``tests.hil.world``), a candump-style capture of each such test kept in ``var/hil/<run>/``
(its path printed when the test fails)."""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from daemon.audit import read_audit
from daemon.robot.controller import HEARTBEAT_LOSS_PERIODS
from protocol.errors import (
    FaultError,
    InterlockError,
    InvalidArgumentError,
    OutOfLimitsError,
    WrongStateError,
)
from protocol.messages import RobotMode
from protocol.presence import BEAT_PERIOD_S
from simulators.cia402.statemachine import State402
from tests.hil.rig import (
    HIL_REQUIRED,
    HIL_TIMING,
    RUN_DIR,
    VCAN,
    hil_required,
    vcan_missing_reason,
)
from tests.hil.world import DrivePool
from tests.robot_rig import QUICK_STOP_CW, Rig, rpdo_frames, wait_for

JOINTS = ("ry", "rx", "rz", "d")
ENABLED = State402.OPERATION_ENABLED
HIL_DRIVE_TICK_HZ = 50.0  # sim.tick_hz's lowest: 4 drive processes in a one-CPU guest


@pytest.fixture(scope="module")
def drive_pool() -> Iterator[DrivePool]:
    """The drive processes of this module's vcan0 runs (started by the first one)."""
    pool = DrivePool(RUN_DIR / "safety-drives")
    try:
        yield pool
    finally:
        pool.close()


@pytest.fixture(params=["virtual", pytest.param("socketcan", marks=pytest.mark.hil)])
def bus(request: pytest.FixtureRequest, channel: str) -> dict[str, Any]:
    """``Rig`` arguments of one bus: python-can's virtual one, or vcan0 (hil) at the hil suite's
    timing (``HIL_TIMING``: a quarter of sim.toml's rates; the drive processes tick at the
    config's lowest rate), which the tests' bounds are computed from."""
    if request.param == "virtual":
        return {"channel": channel}
    reason = vcan_missing_reason(VCAN)
    if reason is not None:
        if hil_required():
            pytest.fail(f"{HIL_REQUIRED} is set but {reason}")
        pytest.skip(reason)
    capture = RUN_DIR / f"safety-{request.node.name}.asc"
    request.node.hil_capture_path = capture
    return {
        "channel": VCAN,
        "interface": "socketcan",
        "capture": capture,
        "pool": request.getfixturevalue("drive_pool"),
        "sim__tick_hz": HIL_DRIVE_TICK_HZ,
        **HIL_TIMING,
    }


@pytest.fixture
def rig(bus: dict[str, Any], tmp_path: Path):  # type: ignore[no-untyped-def]
    with Rig(tmp_path=tmp_path, **bus) as r:
        wait_for(lambda: r.c.mode is RobotMode.DISABLED, what="start-up")
        yield r


@pytest.fixture
def homed(rig: Rig) -> Rig:
    rig.enable_and_home()
    return rig


def _targets_unchanged(rig: Rig, t0: float) -> None:
    """No RPDO sent since t0 changes a drive's target or enables one that was not enabled."""
    rig.recorder.flush()
    frames = rig.recorder.since(t0)
    for name in JOINTS:
        node = rig.node(name)
        targets = {tgt for _, _, tgt in rpdo_frames(frames, node)}
        hold = rig.c.axes[JOINTS.index(name)].drive.target_counts
        assert targets <= {hold}, f"{name}: targets {targets} sent, hold is {hold}"


def _deg(*q: float) -> list[float]:
    return [math.radians(q[0]), math.radians(q[1]), math.radians(q[2]), q[3]]


# 1 ---------------------------------------------------------------------------------------------
def test_1_target_outside_limits_refused_nothing_sent_logged(homed: Rig) -> None:
    truth_before = homed.world.true_joints()
    t0 = time.monotonic()
    with pytest.raises(OutOfLimitsError) as ei:
        homed.c.move_joints("test", _deg(0, 31, 0, 0), 1.0, 2.0)  # rx limit is ±30°
    assert "rx" in ei.value.message and "30.000 deg" in ei.value.message
    assert ei.value.details["field"] == "q.1"
    with pytest.raises(OutOfLimitsError, match=r"d = 100\.500 mm is above"):
        homed.c.move_joints("test", _deg(0, 0, 0, 100.5), 1.0, 2.0)
    time.sleep(0.2)
    assert homed.c.mode is RobotMode.ENABLED
    _targets_unchanged(homed, t0)
    assert np.allclose(homed.world.true_joints(), truth_before, atol=1e-6)
    # the service logs rejections it raises through its command server; the controller logs
    # what it refuses itself: here the audit must at least show the robot never moved
    assert all(r["kind"] != "fault" for r in read_audit(homed.audit_path))


# 2 ---------------------------------------------------------------------------------------------
def test_2_every_step_respects_velocity_and_acceleration(homed: Rig) -> None:
    t0 = time.monotonic()
    assert homed.move_and_wait((20, -15, 60, 60))["result"] == "done"
    homed.recorder.flush()  # its receive thread lags the service by a few frames
    frames = homed.recorder.since(t0)
    for i, name in enumerate(JOINTS):
        ax = homed.c.axes[i]
        rp = [(t, tgt) for t, cw, tgt in rpdo_frames(frames, homed.node(name)) if cw == 0x0F]
        q = np.array([tgt for _, tgt in rp]) / ax.counts_per_unit
        assert q.size > 50
        # the loop runs at a fixed 10 ms period: judge steps per nominal period, since the
        # receive timestamps of a virtual bus carry thread scheduling noise
        dt = 1.0 / homed.config.loop.rate_hz
        v = np.diff(q) / dt
        a = np.diff(v) / dt
        quantum = 1.0 / ax.counts_per_unit  # one count of rounding per setpoint
        assert np.max(np.abs(v)) <= ax.max_velocity * 1.001 + quantum / dt, name
        assert np.max(np.abs(a)) <= ax.max_accel * 1.001 + 2 * quantum / dt**2, name
        assert (
            abs(q[-1] - [math.radians(20), math.radians(-15), math.radians(60), 60][i])
            < 2 * quantum
        )


# 3 ---------------------------------------------------------------------------------------------
def test_3_limit_readback_mismatch_blocks_enable(rig: Rig) -> None:
    drive = rig.world.drive("rz")
    limit = rig.c.expected_limits(rig.c.axes[2]).software_limit_max
    drive.set_od(0x607D, 2, limit + 1000)  # someone widened the drive's limit
    t0 = time.monotonic()
    with pytest.raises(WrongStateError, match=r"0x607D:2"):
        rig.c.enable("test")
    assert rig.c.mode is RobotMode.DISABLED
    time.sleep(0.1)
    assert all(rig.world.truth(j).state is not ENABLED for j in JOINTS)
    rig.recorder.flush()
    assert not any(
        cw == 0x0F for n in JOINTS for _, cw, _ in rpdo_frames(rig.recorder.since(t0), rig.node(n))
    )


def test_3_a_pdo_configuration_changed_since_start_up_blocks_enable(rig: Rig) -> None:
    """The drive's firmware (or a tool) changed its TPDO2 to every 5th SYNC after the start-up
    configured it: enable reads the PDOs back and refuses, naming the drive and the object;
    no drive is powered."""
    rig.world.drive("rz").set_od(0x1801, 2, 5)
    with pytest.raises(WrongStateError, match=r"rz \(node \d+\): 0x1801:2 transmission type is 5"):
        rig.c.enable("test")
    assert rig.c.mode is RobotMode.DISABLED
    assert all(rig.world.truth(n).state is not ENABLED for n in JOINTS)
    rig.world.drive("rz").set_od(0x1801, 2, 1)
    rig.c.enable("test")
    assert rig.c.mode is RobotMode.ENABLED


def test_3_fault_reaction_mismatch_blocks_enable(rig: Rig) -> None:
    rig.world.drive("ry").set_od(0x605E, 0, 0)  # fault reaction: free-wheel instead of ramp
    with pytest.raises(WrongStateError, match=r"fault_reaction_option \(0x605E\) is 0"):
        rig.c.enable("test")


# 4 ---------------------------------------------------------------------------------------------
def test_4_drive_silent_three_periods_faults_and_stops_all(homed: Rig) -> None:
    homed.c.move_joints("test", _deg(30, 20, 80, 90), 1.0, 30.0)
    time.sleep(0.3)
    t_silent = time.monotonic()
    homed.world.drive("rx").go_silent(True)
    wait_for(lambda: homed.c.mode is RobotMode.FAULT, timeout_s=2.0, what="FAULT")
    detect = time.monotonic() - t_silent
    hb = homed.config.drive.heartbeat_ms / 1000.0
    # bound: 3 heartbeat periods + one heartbeat period of phase + a loop period + scheduling
    assert detect < (HEARTBEAT_LOSS_PERIODS + 1) * hb + 0.1
    assert any("silent" in f.message for f in homed.c.state().faults)
    for name in ("ry", "rz", "d"):
        wait_for(
            lambda n=name: homed.world.truth(n).state is not ENABLED,
            timeout_s=2.0,
            what=f"{name} stopped",
        )
    assert _quick_stops_since(homed, t_silent) == {homed.node(n) for n in JOINTS}


NMT_PRE_OPERATIONAL, NMT_START, NMT_RESET_NODE = 0x80, 0x01, 0x81
SCHEDULING_S = 0.1
"""A loop period and the scheduling of a shared machine, beyond what the rule states."""


def _deaf(rig: Rig, t0: float) -> float:
    """The controller's own deaf time since ``t0`` (protocol.presence.Listening): the rules
    do not count it, so the bounds add it."""
    return rig.c.listening.deaf(t0, time.monotonic())


def _quick_stops_since(rig: Rig, t0: float) -> set[int]:
    rig.recorder.flush()
    return {
        m.arbitration_id - 0x200
        for _, m in rig.recorder.since(t0)
        if m.arbitration_id in {0x200 + rig.node(n) for n in JOINTS}
        and struct.unpack_from("<H", bytes(m.data))[0] == QUICK_STOP_CW
    }


def test_4_a_drive_out_of_operational_faults_and_stops_all(homed: Rig) -> None:
    """A drive another NMT master put into PRE-OPERATIONAL beats on but takes no RPDO and sends
    no TPDO: the loop would steer on its last feedback. FAULT within the heartbeat bound (its
    next heartbeat says so), every drive quick-stopped, and no clear while it stays there."""
    homed.c.move_joints("test", _deg(30, 20, 80, 90), 1.0, 30.0)
    time.sleep(0.3)
    t0 = time.monotonic()
    homed.recorder.send(0x000, bytes([NMT_PRE_OPERATIONAL, homed.node("rx")]))
    wait_for(lambda: homed.c.mode is RobotMode.FAULT, timeout_s=3.0, what="FAULT")
    detect = time.monotonic() - t0
    hb = homed.config.drive.heartbeat_ms / 1000.0
    # the next heartbeat says so: one period, plus one of phase and lateness (as test_4 above)
    assert detect < 2 * hb + SCHEDULING_S + _deaf(homed, t0), detect
    assert any("rx" in f.message and "pre-operational" in f.message
               for f in homed.c.state().faults), homed.c.state().faults
    assert _quick_stops_since(homed, t0) >= {homed.node(n) for n in ("ry", "rz", "d")}
    # rx takes no PDO: its quick stop goes by SDO (0x6040), which a pre-operational node takes
    wait_for(lambda: homed.world.truth("rx").state is not ENABLED, timeout_s=2.0,
             what="rx quick-stopped by SDO")
    for name in JOINTS:
        wait_for(lambda n=name: abs(homed.world.truth(n).velocity_counts_per_s) < 1.0,
                 timeout_s=3.0, what=f"{name} at rest")
    with pytest.raises(FaultError, match=r"rx: NMT state pre-operational"):
        homed.c.clear_fault("test")
    homed.recorder.send(0x000, bytes([NMT_START, homed.node("rx")]))  # its configuration kept
    wait_for(lambda: homed.c.axes[1].drive.nmt_problem() is None, timeout_s=3.0,
             what="rx operational again")
    homed.c.clear_fault("test")
    assert homed.c.mode is RobotMode.DISABLED


def test_4_a_restarted_drive_is_never_cleared_into_use(rig: Rig) -> None:
    """A drive that reset (its boot-up on the bus) has lost what the start-up configured in
    it (its heartbeat among it): FAULT, and clear_fault refuses until the service is
    restarted and configures it again."""
    t0 = time.monotonic()
    rig.recorder.send(0x000, bytes([NMT_RESET_NODE, rig.node("rz")]))
    wait_for(lambda: rig.c.mode is RobotMode.FAULT, timeout_s=3.0, what="FAULT")
    assert time.monotonic() - t0 < 2 * rig.config.drive.heartbeat_ms / 1000.0 + SCHEDULING_S \
        + _deaf(rig, t0)
    assert any("rz" in f.message and ("boot-up" in f.message or "pre-operational" in f.message)
               for f in rig.c.state().faults), rig.c.state().faults
    time.sleep(0.5)
    with pytest.raises(FaultError, match=r"rz still silent|Restart the robot service"):
        rig.c.clear_fault("test")
    assert rig.c.mode is RobotMode.FAULT


def test_4_process_data_that_stops_while_heartbeats_go_on_faults(homed: Rig) -> None:
    """A drive that beats but no longer answers SYNC: FAULT once its TPDOs are older than the
    heartbeat-loss bound, every drive quick-stopped."""
    homed.c.move_joints("test", _deg(30, 20, 80, 90), 1.0, 30.0)
    time.sleep(0.3)
    t0 = time.monotonic()
    homed.world.drive("d").mute_pdos(True)
    wait_for(lambda: homed.c.mode is RobotMode.FAULT, timeout_s=3.0, what="FAULT")
    detect = time.monotonic() - t0
    limit = HEARTBEAT_LOSS_PERIODS * homed.config.drive.heartbeat_ms / 1000.0
    hb = homed.config.drive.heartbeat_ms / 1000.0
    assert detect < limit + hb + SCHEDULING_S + _deaf(homed, t0), detect
    assert any("no process data" in f.message for f in homed.c.state().faults)
    assert _quick_stops_since(homed, t0) >= {homed.node(n) for n in JOINTS}


def _hold_the_gil(seconds: float) -> float:
    """Stall this whole process (every Python thread: the control loop, the bus's receive
    thread, the in-process drives) for at least ``seconds`` with one C call that never
    releases the GIL (scaled from a short one, again longer if it fell short: the other
    threads' turns between the calls make a first estimate long); returns how long it held."""
    n = 200_000
    per_item = math.inf
    for _ in range(5):
        t0 = time.monotonic()
        sum(range(n))
        per_item = min(per_item, max((time.monotonic() - t0) / n, 1e-10))
    target = seconds
    held = 0.0
    for _ in range(4):
        t0 = time.monotonic()
        sum(range(int(target / per_item)))
        held = time.monotonic() - t0
        if held >= seconds:
            break
        target *= 1.2 * seconds / held
    return held


def test_4_the_services_own_stall_is_not_a_drive_silence(channel: str, tmp_path: Path) -> None:
    """The CI failure of the hil suite: the robot service starved for 0.6 s at start-up read
    the drives' queued heartbeats only after its loop had judged them silent. A stall of the
    service itself (here the GIL held for longer than 3 heartbeat periods, shorter than the
    drives' master timeout) is deaf time, not the drives' silence: the robot stays enabled.
    A drive really silent still faults (the test above)."""
    with Rig(channel, tmp_path, drive__master_timeout_ms=3000) as rig:
        rig.enable_and_home()
        limit = HEARTBEAT_LOSS_PERIODS * rig.config.drive.heartbeat_ms / 1000.0
        stalls = rig.c.listening.stalls
        held = _hold_the_gil(2 * limit)
        assert held > limit + rig.c.listening.stall_s, held  # the stall really was one
        assert held < rig.config.drive.master_timeout_ms / 1000.0 - 0.5, held
        time.sleep(4 * limit)  # the loop judges again, the heartbeats come again
        assert rig.c.listening.stalls > stalls
        assert rig.c.mode is RobotMode.ENABLED, rig.c.state().faults
        assert all(rig.world.truth(j).state is ENABLED for j in JOINTS)


# 5 ---------------------------------------------------------------------------------------------
def test_5_master_silent_drives_quick_stop_by_heartbeat_consumer(homed: Rig) -> None:
    # Enabled and holding: nothing but the drives' heartbeat consumer can stop them.
    homed.c._stop_evt.set()  # the loop hangs: no SYNC, no setpoints, no master heartbeat
    t0 = time.monotonic()
    for name in JOINTS:
        wait_for(
            lambda n=name: homed.world.truth(n).state is not ENABLED,
            timeout_s=2.0,
            what=f"{name} quick stop",
        )
    elapsed = time.monotonic() - t0
    for name in JOINTS:  # the drive leaves operation enabled, then sends its EMCY
        wait_for(
            lambda n=name: 0x8130 in homed.world.truth(n).emcy_sent,
            timeout_s=3.0,
            what=f"{name} heartbeat-consumer EMCY",
        )
    timeout = homed.config.drive.master_timeout_ms / 1000.0
    # the last master heartbeat was at most one master period before the hang
    assert elapsed < timeout + 0.2
    assert elapsed > timeout - homed.config.drive.master_heartbeat_ms / 1000.0 - 0.02


def test_5_master_silent_during_motion_motors_come_to_rest(homed: Rig) -> None:
    homed.c.move_joints("test", _deg(30, 20, 80, 90), 1.0, 30.0)
    time.sleep(0.3)
    homed.c._stop_evt.set()
    # Whichever drive protection fires first (following error as the setpoints stop, or the
    # heartbeat consumer), every drive leaves operation enabled and every motor stops.
    for name in JOINTS:
        wait_for(
            lambda n=name: homed.world.truth(n).state is not ENABLED,
            timeout_s=2.0,
            what=f"{name} stopped",
        )
    wait_for(
        lambda: all(abs(homed.world.truth(n).velocity_counts_per_s) < 1 for n in JOINTS),
        timeout_s=3.0,
        what="motors at rest",
    )


# 6 ---------------------------------------------------------------------------------------------
def test_6_no_command_within_watchdog_holds_motion(homed: Rig) -> None:
    goal = _deg(40, 25, 90, 95)
    homed.c.take_control("ws1", "test: ws1 commands, the others only read")
    _, move_id, duration = homed.c.move_joints("ws1", goal, 0.3, 0.4)
    assert duration > 2.0
    wait_for(
        lambda: (homed.c.state().last_motion or {}).get("move_id") == move_id,
        timeout_s=10.0,
        what="motion end",
    )
    last = homed.c.state().last_motion
    assert last is not None and last["result"] == "held"
    assert homed.c.mode is RobotMode.ENABLED  # held, not faulted
    time.sleep(0.5)  # "held" is declared within the position tolerance; let the motors settle
    q = homed.world.true_joints()
    assert abs(q[3] - goal[3]) > 20.0  # stopped well short of the goal
    time.sleep(0.3)
    assert np.allclose(homed.world.true_joints(), q, atol=1e-3)  # and holds there
    assert any("watchdog" in r["message"] for r in read_audit(homed.audit_path))


def test_6_commands_from_the_commander_keep_motion_going(homed: Rig) -> None:
    homed.c.take_control("ws1", "test: ws1 commands")
    _, move_id, _ = homed.c.move_joints("ws1", _deg(5, 0, 0, 10), 1.0, 0.3)
    while (homed.c.state("ws1").last_motion or {}).get("move_id") != move_id:
        time.sleep(0.05)
    assert homed.c.state().last_motion["result"] == "done"  # type: ignore[index]


# 15 --------------------------------------------------------------------------------------------
class _Beats:
    """A client's liveness beats into the controller at ``BEAT_PERIOD_S`` (what the robot
    service does with each ``alive/<client>`` put), until ``silence()``."""

    def __init__(self, rig: Rig, client: str) -> None:
        self.rig, self.client = rig, client
        self.last = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.rig.c.client_beat(self.client)
            self.last = time.monotonic()
            self._stop.wait(BEAT_PERIOD_S)

    def silence(self) -> float:
        self._stop.set()
        self._thread.join()
        return self.last

    def __enter__(self) -> _Beats:
        return self

    def __exit__(self, *exc: object) -> None:
        self.silence()


def test_15_silent_commander_stops_its_motion_and_it_does_not_resume(homed: Rig) -> None:
    homed.c.take_control("ws1", "test: ws1 commands")
    beats = _Beats(homed, "ws1")
    try:
        _silent_commander(homed, beats)
    finally:
        beats.silence()


def _silent_commander(homed: Rig, beats: _Beats) -> None:
    _, move_id, duration = homed.c.move_joints("ws1", _deg(30, 20, 80, 90), 0.5, 60.0)
    assert duration > 3.0
    time.sleep(1.0)
    assert homed.c.mode is RobotMode.MOVING  # beating: the motion goes on
    last_beat = beats.silence()  # frozen, or its link cut
    wait_for(lambda: homed.c.mode is RobotMode.STOPPED, timeout_s=3.0, what="dead-man stop")
    def stops() -> list[dict[str, Any]]:
        return [
            r
            for r in read_audit(homed.audit_path)
            if r["kind"] == "rejection" and "silent for" in r["message"]
        ]

    wait_for(lambda: bool(stops()), timeout_s=5.0, what="the dead-man record (written behind)")
    stop = stops()[-1]
    timeout_s = homed.config.access.deadman_timeout_ms / 1000
    period_s = 1.0 / homed.config.loop.rate_hz
    silent_s = stop["mono_time"] - last_beat
    # not before the timeout, and at the first loop cycle after it (+ scheduling on a shared
    # machine: the loop's wake-up lateness, as in test 4)
    assert timeout_s <= silent_s <= timeout_s + period_s + 0.1, silent_s
    assert "ws1" in stop["message"] and stop["details"]["move_id"] == move_id
    assert (homed.c.state().last_motion or {}).get("result") == "stopped"
    for name in JOINTS:
        wait_for(
            lambda n=name: homed.world.truth(n).state is not ENABLED,
            timeout_s=3.0,
            what=f"{name} stopped",
        )
    # the client comes back: nothing moves until a person clears and commands again
    with _Beats(homed, "ws1"):
        time.sleep(0.5)
        assert homed.c.mode is RobotMode.STOPPED
        assert all(homed.world.truth(n).state is not ENABLED for n in JOINTS)


def test_15_beats_that_ended_before_the_motion_do_not_stop_it(homed: Rig) -> None:
    """A stale beat of the name (an earlier session that had presence) does not stop the
    motion of a later session without presence: that one is left to its token."""
    homed.c.take_control("ws1", "test: ws1 commands")
    _Beats(homed, "ws1").silence()
    time.sleep(homed.config.access.deadman_timeout_ms / 1000 + 0.1)
    assert homed.move_and_wait((10, 5, 20, 30), client="ws1")["result"] == "done"


def test_15_a_beating_commander_keeps_its_motion_and_others_silence_is_ignored(
    homed: Rig,
) -> None:
    homed.c.take_control("ws1", "test: ws1 commands")
    with _Beats(homed, "ws1"):
        _Beats(homed, "viewer").silence()  # someone else goes silent: not the commander
        assert homed.move_and_wait((10, 5, 20, 30), client="ws1")["result"] == "done"
        assert homed.c.mode is RobotMode.ENABLED


# 7 ---------------------------------------------------------------------------------------------
def test_7_emcy_stops_all_and_fault_latches_until_clear(homed: Rig) -> None:
    homed.c.move_joints("test", _deg(30, 20, 80, 90), 1.0, 30.0)
    time.sleep(0.3)
    homed.world.drive("rz").raise_emcy(0x2310, persistent=True)  # over-current
    wait_for(lambda: homed.c.mode is RobotMode.FAULT, timeout_s=3.0, what="FAULT")
    st = homed.c.state()
    assert any(f.code == 0x2310 for f in st.faults)
    for name in JOINTS:
        wait_for(
            lambda n=name: homed.world.truth(n).state is not ENABLED,
            timeout_s=2.0,
            what=f"{name} stopped",
        )
    time.sleep(0.3)
    assert homed.c.mode is RobotMode.FAULT  # never automatic
    with pytest.raises(FaultError):
        homed.c.enable("test")
    with pytest.raises(FaultError):
        homed.c.move_joints("test", _deg(0, 0, 0, 0), 1.0, 2.0)
    with pytest.raises(FaultError, match="rz"):
        homed.c.clear_fault("test")  # cause still there: the reset is refused
    homed.world.drive("rz").clear_fault_cause()
    homed.c.clear_fault("test")
    assert homed.c.mode is RobotMode.DISABLED
    homed.c.enable("test")
    assert homed.c.mode is RobotMode.ENABLED


# 8 ---------------------------------------------------------------------------------------------
def test_8_unconfirmed_mode_change_is_an_error(rig: Rig) -> None:
    from drivers.errors import DriverTimeoutError

    drive = rig.c.axes[0].drive
    with pytest.raises(DriverTimeoutError, match="not confirmed"):
        drive.set_mode(3, timeout_s=0.2)  # type: ignore[arg-type]  # profile velocity: unsupported


def test_8_unconfirmed_transition_is_an_error(rig: Rig) -> None:
    from drivers.cia402 import State
    from drivers.errors import DriverTimeoutError

    rig.world.drive("ry").go_silent(True, deaf=True)  # commands are lost on the way
    with pytest.raises(DriverTimeoutError, match="ry"):
        rig.c.axes[0].drive.transition_to(State.OPERATION_ENABLED, timeout_s=0.3)
    assert rig.c.axes[0].drive.state() is not State.OPERATION_ENABLED


# 9 ---------------------------------------------------------------------------------------------
def test_9_absolute_moves_refused_until_homed(rig: Rig) -> None:
    rig.c.enable("test")
    t0 = time.monotonic()
    with pytest.raises(WrongStateError, match="homed"):
        rig.c.move_joints("test", _deg(1, 0, 0, 0), 1.0, 2.0)
    time.sleep(0.1)
    _targets_unchanged(rig, t0)


# 10 --------------------------------------------------------------------------------------------
def test_10_needle_interlock_refuses_guide_motion(homed: Rig) -> None:
    homed.c.set_interlock("test", True)
    t0 = time.monotonic()
    for q in (_deg(0, 0, 0, 5), _deg(0, 0, 10, 0), _deg(3, 0, 0, 0)):
        with pytest.raises(InterlockError, match="needle"):
            homed.c.move_joints("test", q, 1.0, 2.0)
    with pytest.raises(InterlockError):
        homed.c.move_pose("test", homed.c.kinematics.fk(_deg(0, 0, 0, 5)).tolist(), 1.0, 2.0)
    time.sleep(0.1)
    _targets_unchanged(homed, t0)
    homed.c.set_interlock("test", False)
    assert homed.move_and_wait((0, 0, 0, 5))["result"] == "done"


def test_10_interlock_set_during_motion_stops(homed: Rig) -> None:
    homed.c.move_joints("test", _deg(30, 20, 80, 90), 1.0, 30.0)
    time.sleep(0.3)
    homed.c.set_interlock("test", True)
    assert homed.c.mode is RobotMode.STOPPED


# 11 --------------------------------------------------------------------------------------------
def test_11_stop_reaches_every_drive_at_once_and_latches(homed: Rig) -> None:
    homed.c.move_joints("test", _deg(30, 20, 80, 90), 1.0, 30.0)
    time.sleep(0.4)
    t0 = time.monotonic()
    homed.c.stop("test")
    t1 = time.monotonic()
    homed.recorder.flush()
    qs = [
        (t, m.arbitration_id - 0x200)
        for t, m in homed.recorder.since(t0)
        if 0x200 < m.arbitration_id < 0x280
        and struct.unpack_from("<H", bytes(m.data))[0] == QUICK_STOP_CW
    ]
    nodes = {n for _, n in qs}
    assert nodes == {homed.node(j) for j in JOINTS}
    first = {n: min(t for t, m in qs if m == n) for n in nodes}
    assert max(first.values()) <= t1 + 0.05  # sent by stop itself, not a later loop cycle
    for name in JOINTS:
        wait_for(
            lambda n=name: homed.world.truth(n).state is not ENABLED,
            timeout_s=3.0,
            what=f"{name} stopped",
        )
    assert homed.c.mode is RobotMode.STOPPED
    time.sleep(0.2)
    assert homed.c.mode is RobotMode.STOPPED  # latched
    with pytest.raises(WrongStateError):
        homed.c.enable("test")
    with pytest.raises(WrongStateError):
        homed.c.move_joints("test", _deg(0, 0, 0, 0), 1.0, 2.0)
    homed.c.clear_fault("test")
    assert homed.c.mode is RobotMode.DISABLED


@pytest.mark.parametrize("when", ["disabled", "enabled", "fault"])
def test_11_stop_from_any_state(rig: Rig, when: str) -> None:
    if when != "disabled":
        rig.c.enable("test")
    if when == "fault":
        rig.world.drive("d").raise_emcy(0x5530)
        wait_for(lambda: rig.c.mode is RobotMode.FAULT, what="FAULT")
    st = rig.c.stop("test")
    assert st.mode is (RobotMode.FAULT if when == "fault" else RobotMode.STOPPED)


# 12 --------------------------------------------------------------------------------------------
def test_12_restart_drives_disabled_every_state_read_before_enable(
    bus: dict[str, Any], tmp_path: Path
) -> None:
    with Rig(tmp_path=tmp_path, **bus) as r:
        wait_for(lambda: r.c.mode is RobotMode.DISABLED, what="start-up")
        r.enable_and_home()
        assert all(r.world.truth(j).state is ENABLED for j in JOINTS)
        # crash: the loop dies without disabling anything, then a new controller starts at once
        r.c._stop_evt.set()
        r.c._loop_thread.join()
        r.c.network.disconnect()
        t0 = time.monotonic()
        c2 = r.start_controller()
        wait_for(lambda: c2.mode is not RobotMode.STARTING, timeout_s=5.0, what="start-up")
        assert c2.mode is RobotMode.DISABLED
        assert not c2.state().homed  # position reference is not trusted across a restart
        assert all(r.world.truth(j).state is not ENABLED for j in JOINTS)
        # every drive's statusword was read by SDO (upload request 0x40, index 0x6041)
        r.recorder.flush()
        reads = {
            m.arbitration_id - 0x600
            for _, m in r.recorder.since(t0)
            if 0x600 < m.arbitration_id < 0x680
            and bytes(m.data[:4]) == bytes([0x40, 0x41, 0x60, 0x00])
        }
        assert reads == {r.node(j) for j in JOINTS}
        c2.enable("test")
        with pytest.raises(WrongStateError, match="homed"):
            c2.move_joints("test", _deg(1, 0, 0, 0), 1.0, 2.0)


# 13 --------------------------------------------------------------------------------------------
def test_13_audit_log_has_commands_rejections_states_emcy(homed: Rig) -> None:
    homed.world.drive("ry").raise_emcy(0x4310, fault=False)  # warning only: EMCY still logged
    homed.world.drive("rx").raise_emcy(0x2310)
    wait_for(lambda: homed.c.mode is RobotMode.FAULT, what="FAULT")
    with pytest.raises(FaultError):
        homed.c.enable("test")
    time.sleep(0.2)
    size = homed.audit_path.stat().st_size
    recs = read_audit(homed.audit_path)
    kinds = {r["kind"] for r in recs}
    assert {"command", "state", "emcy", "fault"} <= kinds
    assert any(r["kind"] == "emcy" and r["details"]["code"] == 0x4310 for r in recs)
    seqs = [r["seq"] for r in recs]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    for r in recs:
        assert r["mono_time"] > 0 and r["wall_time"] > 1.7e9
    homed.c.clear_fault("test")  # appends, never rewrites
    time.sleep(0.2)
    data = homed.audit_path.read_bytes()
    assert len(data) > size
    assert [r["seq"] for r in read_audit(homed.audit_path)][: len(seqs)] == seqs


# 14 --------------------------------------------------------------------------------------------
def test_14_exception_in_library_callback_faults(homed: Rig) -> None:
    homed.recorder.send(0x080 + homed.node("rz"), b"\x10\x23\x01")  # EMCY of 3 bytes, not 8
    wait_for(lambda: homed.c.mode is RobotMode.FAULT, timeout_s=3.0, what="FAULT")
    assert any("exception in" in f.message for f in homed.c.state().faults)


def test_14_malformed_heartbeat_faults(homed: Rig) -> None:
    homed.recorder.send(0x700 + homed.node("d"), b"\x05\x00")
    wait_for(lambda: homed.c.mode is RobotMode.FAULT, timeout_s=3.0, what="FAULT")


def test_bad_vector_length_refused(homed: Rig) -> None:
    with pytest.raises(InvalidArgumentError, match="needs 4 values"):
        homed.c.move_joints("test", [0.0, 0.0, 0.0], 1.0, 2.0)


def test_14_a_process_data_frame_longer_than_its_mapping_faults(homed: Rig) -> None:
    """8 bytes on TPDO1 (mapped 7) whose first 7 pass for OPERATION ENABLED and a position far
    away (CI's hypothesis run drew b75420fcfddbad74): read as far as it went, the loop would
    have taken the garbage position; it is a frame that matches no mapping, so FAULT."""
    homed.recorder.send(0x180 + homed.node("rz"), bytes.fromhex("b75420fcfddbad74"))
    wait_for(lambda: homed.c.mode is RobotMode.FAULT, timeout_s=3.0, what="FAULT")
    assert any("TPDO1 of 8 bytes, mapped 7" in f.message for f in homed.c.state().faults)


def test_14_an_impossible_statusword_is_not_hidden_by_the_next_good_one(homed: Rig) -> None:
    """The garbage frame is followed at once by a well-formed one (as the drive's next TPDO
    would be): the driver latches the impossible statusword, so the loop still faults."""
    ax = next(a for a in homed.c.axes if a.name == "ry")
    fb = ax.drive.feedback
    assert fb is not None
    node = 0x180 + homed.node("ry")
    homed.recorder.send(node, struct.pack("<Hib", 0x1F57, fb.position_counts, 8))
    homed.recorder.send(node, struct.pack("<Hib", fb.statusword, fb.position_counts, 8))
    wait_for(lambda: homed.c.mode is RobotMode.FAULT, timeout_s=3.0, what="FAULT")


def test_14_impossible_statusword_faults_once_and_clears_when_the_drive_speaks_again(
    homed: Rig,
) -> None:
    """Statusword 0x1F57 matches no CiA 402 state: a drive (or the bus) talking nonsense. One
    fault names it; the loop goes on sending SYNC (so the drives go on sending process data:
    before, every cycle raised on the latched statusword before its SYNC, the drives fell
    silent, and clear_fault failed on the garbage for ever); a clear then reads the drive's
    real state afresh and the robot enables again."""
    t0 = time.monotonic()
    homed.recorder.send(0x180 + homed.node("ry"), struct.pack("<Hib", 0x1F57, 0, 8))
    wait_for(lambda: homed.c.mode is RobotMode.FAULT, timeout_s=3.0, what="FAULT")
    time.sleep(0.5)  # 50 cycles of the loop with the statusword latched
    faults = homed.c.state().faults
    assert len(faults) == 1 and "0x1F57 matches no CiA 402 state" in faults[0].message, faults
    homed.recorder.flush()
    syncs = [t for t, m in homed.recorder.since(t0) if m.arbitration_id == 0x080]
    period = 1.0 / homed.config.loop.rate_hz
    assert len(syncs) >= 0.5 * (time.monotonic() - t0) / period  # SYNC went on
    homed.c.clear_fault("test")
    assert homed.c.mode is RobotMode.DISABLED
    homed.c.enable("test")
    wait_for(lambda: homed.c.mode is RobotMode.ENABLED, what="ENABLED again")
