"""The robot controller: control loop, safety supervisor and the commands of the robot service.

One loop thread runs at a fixed rate (``loop.rate_hz``). Each cycle it

1. checks every drive's heartbeat (silent for 3 periods → FAULT, safety 4; the loop's own
   stalls are not counted, ``protocol.presence.Listening``) and 402 state (a
   drive in FAULT, or one that left OPERATION ENABLED on its own → FAULT, safety 7),
2. advances the active trajectory (velocity/acceleration-limited, safety 2; held when the
   commanding client's watchdog expires, safety 6) and checks each step against the limits,
3. sends every drive's RPDO (controlword + target), then SYNC, and the master heartbeat at its
   period — so a hung loop stops the drives through their heartbeat consumers (safety 5).

Commands run on the command threads and take ``_lock`` only for short sections; ``stop`` sends
the quick-stop controlwords itself, without waiting for the loop (safety 11).

Robot modes (``RobotMode``): STARTING → DISABLED ⇄ ENABLED ⇄ MOVING/HOMING; any → STOPPED
(stop, latched) or FAULT (latched); both left only by ``clear_fault`` (to DISABLED).

A motion is accepted atomically (safety 16): every check runs first (goal, limits, planned
duration), then, with the lock held so the loop cannot take a step, the motion is installed,
the state right after is built and handed to the caller's ``accept`` (the service builds and
validates its reply there); if ``accept`` raises, the motion is removed again before the lock
is released, so no setpoint of it is ever sent and nothing is latched.
"""

from __future__ import annotations

import logging
import math
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from calib.kinematics import (
    JointLimitError,
    UnreachablePoseError,
)
from config.kinematics import robot_model_from_config
from config.models import RobotConfig
from daemon.robot.events import EventSink
from daemon.robot.trajectory import JointTrajectory
from drivers.axis import Axis
from drivers.can_bus import SupervisedNetwork, open_network
from drivers.cia402 import Controlword, Mode, State, TransitionRefusedError
from drivers.drive import DriveLimits, DriveSetup
from drivers.drive_api import (
    Drive,
    DriveContext,
    Feedback,
    JointDrive,
    LimitDifference,
    identity_differences,
)
from drivers.errors import DriverError, LimitMismatchError
from drivers.transports import open_drive
from protocol.errors import (
    BusyError,
    FaultError,
    InterlockError,
    InvalidArgumentError,
    NotPermittedError,
    OutOfLimitsError,
    WrongStateError,
)
from protocol.messages import (
    CommandReply,
    DriveState,
    FaultInfo,
    Interlocks,
    JointState,
    MotionProgress,
    RobotMode,
    RobotState,
)
from protocol.presence import Beats, Listening

log = logging.getLogger(__name__)

Accept = Callable[[RobotState, int, float], None]
"""``accept(state, move_id, duration_s)``: called with the lock held once a motion is installed
but before the loop can advance it; raising cancels the motion (nothing sent, nothing latched)."""

SYNC_COB_ID = 0x080
HEARTBEAT_LOSS_PERIODS = 3
DRIVE_V_MARGIN = 1.25  # drive-side 0x607F over the joint velocity limit
DRIVE_A_MARGIN = 2.0  # drive-side 0x6083 over the joint acceleration limit
STEP_TOLERANCE = 1.05  # a step may exceed v_max·dt by 5 % (float rounding of counts) before FAULT


@dataclass
class Motion:
    move_id: int
    kind: str  # "move" or "home"
    goal: np.ndarray
    trajectory: JointTrajectory | None
    start: float
    client: str
    watchdog_s: float
    deadline: float
    held: bool = False
    hold_time: float = 0.0
    t_traj: float = 0.0  # trajectory time: nominal periods sent so far


@dataclass
class DriveCheck:
    """One drive in the commissioning check: its identity differences (lines), its limit
    objects that differ from the configuration, or why it could not be read."""

    joint: str
    node_id: int
    identity: list[str] = field(default_factory=list)
    limits: list[LimitDifference] = field(default_factory=list)
    pdos: list[str] = field(default_factory=list)
    error: str | None = None

    def to_json(self) -> dict[str, Any]:
        return {"joint": self.joint, "node_id": self.node_id, "identity": list(self.identity),
                "limits": [{"object": d.obj, "name": d.name, "drive": d.got,
                            "configured": d.want, "looser": d.looser} for d in self.limits],
                "pdos": list(self.pdos), "error": self.error}


@dataclass
class LoopStats:
    periods: deque[float] = field(default_factory=lambda: deque(maxlen=5000))
    overruns: int = 0

    def jitter_ms(self, nominal_s: float) -> dict[str, float]:
        if len(self.periods) < 10:
            return {}
        dev = sorted(abs(p - nominal_s) * 1e3 for p in self.periods)
        return {
            "p50": statistics.median(dev),
            "p99": dev[min(len(dev) - 1, int(0.99 * len(dev)))],
            "max": dev[-1],
        }


class IdentityMismatchError(DriverError):
    """A drive is not the one its joint's configuration names (0x1000 / 0x1018)."""


class PdoMismatchError(DriverError):
    """A drive's PDO configuration, read back at enable, is not what the loop uses."""


def _joint(config: RobotConfig, name: str) -> Any:
    return next(j for j in config.joints if j.name == name)


def build_axes(config: RobotConfig, ctx: DriveContext, eds: Path | None = None) -> list[Axis]:
    """One :class:`Axis` per configured joint, its drive opened by its transport on ``ctx``
    (nothing is sent to the drive)."""
    axes = []
    for j in config.joints:
        drive = open_drive(
            j.transport,
            JointDrive(j.node_id, eds if eds is not None else j.eds, j.name, j.serial_port),
            ctx,
        )
        axes.append(
            Axis(
                name=j.name,
                unit=j.unit,
                counts_per_unit=j.counts_per_unit,
                lower=j.lower,
                upper=j.upper,
                max_velocity=j.max_velocity,
                max_accel=j.max_accel,
                display_factor=1.0 / j.to_internal,
                drive=drive,
            )
        )
    return axes


def expected_limits(config: RobotConfig, ax: Axis) -> DriveLimits:
    """The drive-side limits the service writes at start-up and verifies at every enable
    (safety 3), in the drive's units."""
    j = _joint(config, ax.name)
    d = config.drive
    margin = j.drive_limit_margin * j.to_internal
    return DriveLimits(
        software_limit_min=ax.to_counts(ax.lower - margin),
        software_limit_max=ax.to_counts(ax.upper + margin),
        # drive-side backstops above the trajectory limits the master shapes motion with:
        # room for the CSP follower to catch up after a late SYNC
        max_profile_velocity=max(
            1, round(ax.max_velocity * ax.counts_per_unit * DRIVE_V_MARGIN)
        ),
        following_error_window=max(
            1, round(j.following_error_window * j.to_internal * ax.counts_per_unit)
        ),
        following_error_timeout_ms=d.following_error_timeout_ms,
        quick_stop_deceleration=max(1, round(ax.max_accel * 4 * ax.counts_per_unit)),
        quick_stop_option=d.quick_stop_option,
        fault_reaction_option=d.fault_reaction_option,
        abort_connection_option=d.abort_connection_option,
        consumer_heartbeat=(config.can.master_node_id << 16) | d.master_timeout_ms,
        producer_heartbeat_ms=d.heartbeat_ms,
    )


def identity_lines(config: RobotConfig, ax: Axis) -> list[str]:
    """One line per identity field of ``ax``'s drive that differs from its joint's
    ``identity`` setting (none without one). Raises what the SDO reads raise."""
    want = _joint(config, ax.name).identity
    if want is None:
        return []
    return [f"{label} is 0x{got or 0:08X} on the drive, 0x{expected:08X} in the configuration"
            for label, got, expected in identity_differences(ax.drive.read_identity(), want)]


def check_drives(config: RobotConfig, axes: list[Axis]) -> list[DriveCheck]:
    """The commissioning check (``trusbot robot check``): each drive's identity, the limit
    objects verified at enable and the PDO configuration the controller reads its process
    data by, against the configuration, by SDO reads only."""
    out = []
    for ax in axes:
        try:
            ident = identity_lines(config, ax)
            limits = ax.drive.read_limits().differences(expected_limits(config, ax))
            pdos = ax.drive.pdo_differences()
        except DriverError as exc:
            out.append(DriveCheck(ax.name, ax.drive.node_id, error=str(exc)))
            continue
        out.append(DriveCheck(ax.name, ax.drive.node_id, ident, limits, pdos))
    return out



def _state_of(fb: Feedback) -> State | None:
    """The drive's CiA 402 state, None for a statusword that matches none."""
    try:
        return fb.state
    except ValueError:
        return None

class RobotController:
    """Owns the CAN network, the drives, the loop and the robot's safety state."""

    def __init__(
        self,
        config: RobotConfig,
        events: EventSink,
        eds: Path | None = None,
        network: SupervisedNetwork | None = None,
    ) -> None:
        self.config = config
        self.events = events
        self._lock = threading.RLock()
        self._mode = RobotMode.STARTING
        self._faults: list[FaultInfo] = []
        self._interlocks = Interlocks()
        self._motion: Motion | None = None
        self._last_motion: dict[str, Any] | None = None
        self._move_seq = 0
        self._seq = 0
        self._commander: str | None = None
        self._commander_seen = 0.0  # monotonic time of the commander's last command
        self._stop_evt = threading.Event()
        self._closed = False
        self._generation = 0  # bumped on every mode change: invalidates the state cache
        self._reply_cache: tuple[tuple[int, int], bytes] | None = None
        self.stats = LoopStats()
        self._period = 1.0 / config.loop.rate_hz
        # the motion dead-man (safety 15): each client's last liveness beat (written from
        # zenoh's thread without the lock: one dict store), judged on the loop's ticks
        self._deadman_s = config.access.deadman_timeout_ms / 1000.0
        # the loop's own stalls, which neither the beats nor the drives' heartbeats are
        # judged over: what arrived meanwhile may still wait in a receive queue
        self.listening = Listening(tick_s=self._period)
        self.beats = Beats(self._deadman_s, tick_s=self._period, listening=self.listening)
        self._hb_period = config.drive.master_heartbeat_ms / 1000.0
        self._last_step: tuple[np.ndarray, float] | None = None
        self.on_state: Callable[[RobotState], None] | None = None
        self.network = network or open_network(
            config.can.interface, config.can.channel, config.can.bitrate, self._library_error
        )
        ctx = DriveContext(
            network=self.network,
            on_emcy=self._on_emcy,
            on_error=self._library_error,
            poll_period_s=self._period,
            request_timeout_s=config.can.sdo_timeout_s,
        )
        self.axes: list[Axis] = build_axes(config, ctx, eds)
        self.kinematics = robot_model_from_config(config)  # [kinematics] model: trus4 | arm6
        self._setpoint = np.zeros(len(self.axes))
        self._loop_thread = threading.Thread(target=self._loop, name="control-loop", daemon=True)

    # ================================================================= life cycle
    def start(self) -> None:
        """Start the loop, then bring the drives up disabled and read every state (safety 12)."""
        self._loop_thread.start()
        self.events.emit("state", "robot service starting", mode=self._mode.value)
        try:
            self._bring_up()
        except (DriverError, TransitionRefusedError, ValueError) as exc:
            self._fault("start-up", None, f"drive bring-up failed: {exc}")
            return
        with self._lock:
            if self._mode is RobotMode.STARTING:
                self._set_mode(RobotMode.DISABLED, "all drives read and disabled")

    def identity_mismatches(self) -> list[str]:
        """One line per identity field of a drive that differs from its joint's
        ``identity`` setting: the joint, node, object and both values (nothing for joints
        without one). Raises what the SDO reads raise."""
        return [f"joint {ax.name} (node {ax.drive.node_id}): {line}"
                for ax in self.axes for line in identity_lines(self.config, ax)]

    def _bring_up(self) -> None:
        wrong = self.identity_mismatches()  # before anything is written to any drive
        if wrong:
            raise DriverError("drive identity differs: " + "; ".join(wrong))
        for ax in self.axes:
            snap = ax.drive.read_snapshot()
            self.events.emit(
                "state",
                f"{ax.name}: drive found in {snap.state.value}",
                node_id=ax.drive.node_id,
                statusword=snap.statusword,
            )
            if self.config.drive.configure_on_start:
                ax.drive.write_configuration(self._setup_for(ax))  # reads the PDOs back
            else:  # set by the site's own tool: the process data must still be what is read
                wrong = ax.drive.pdo_differences()
                if wrong:
                    raise DriverError(f"{ax.name}: PDO configuration differs: "
                                      + "; ".join(wrong))
        if self.config.drive.configure_on_start:
            for ax in self.axes:  # all started first: their confirmations come in together
                ax.drive.wait_configured(timeout_s=2.0)
        deadline = time.monotonic() + 2.0
        while any(ax.drive.feedback is None for ax in self.axes):
            if time.monotonic() > deadline:
                missing = [ax.name for ax in self.axes if ax.drive.feedback is None]
                raise DriverError(f"no process data from {', '.join(missing)}")
            time.sleep(0.005)
        for ax in self.axes:
            if ax.drive.state() not in (State.SWITCH_ON_DISABLED, State.FAULT):
                ax.drive.transition_to(State.SWITCH_ON_DISABLED, timeout_s=1.0)
            fb = ax.drive.feedback
            if fb is None:
                raise DriverError(f"{ax.name}: no process data")
            ax.drive.target_counts = fb.position_counts
            if ax.drive.state() is State.FAULT:
                self._fault(ax.name, None, f"{ax.name}: drive is in FAULT at start-up")

    def expected_limits(self, ax: Axis) -> DriveLimits:
        return expected_limits(self.config, ax)

    def _setup_for(self, ax: Axis) -> DriveSetup:
        j = self._joint_cfg(ax.name)
        return DriveSetup(
            limits=self.expected_limits(ax),
            profile_acceleration=max(
                1, round(ax.max_accel * ax.counts_per_unit * DRIVE_A_MARGIN)
            ),
            homing_method=j.homing_method,
            home_offset=ax.to_counts(j.home_position * j.to_internal),
            homing_speed=max(1, round(0.25 * ax.max_velocity * ax.counts_per_unit)),
        )

    def _joint_cfg(self, name: str) -> Any:
        return _joint(self.config, name)

    def close(self) -> None:
        """Stop the loop (the drives then quick-stop through their heartbeat consumer) and close."""
        if self._closed:
            return
        self._closed = True
        with self._lock:
            for ax in self.axes:
                try:
                    ax.drive.command(int(Controlword.DISABLE_VOLTAGE))
                except Exception:
                    log.exception("disable on close failed")
        self._stop_evt.set()
        if self._loop_thread.is_alive():
            self._loop_thread.join(timeout=2.0)
        for ax in self.axes:
            ax.drive.detach()
        self.network.disconnect()
        self.events.emit("state", "robot service stopped")

    # ================================================================= loop
    def _loop(self) -> None:
        next_t = time.monotonic()
        last_t = next_t
        next_hb = next_t
        master_hb = bytes([0x05])
        hb_cob = 0x700 + self.config.can.master_node_id
        while not self._stop_evt.is_set():
            now = time.monotonic()
            self.stats.periods.append(now - last_t)
            last_t = now
            try:
                self._cycle(now)
            except Exception as exc:
                log.exception("control cycle failed")
                with self._lock:
                    latched = self._has_fault("control loop", "loop")
                if not latched:  # once, not every cycle while it keeps failing
                    self._fault("control loop", None, f"control cycle failed: {exc}", tag="loop")
            # SYNC and the master heartbeat go on after a failed cycle (the fault above has
            # quick-stopped every drive): without SYNC no drive sends process data, and the
            # master would never again see the state it must clear from
            try:
                self.network.send_message(SYNC_COB_ID, b"")
                if now >= next_hb:
                    self.network.send_message(hb_cob, master_hb)
                    next_hb = now + self._hb_period
            except Exception as exc:
                log.exception("SYNC or master heartbeat not sent")
                with self._lock:
                    latched = self._has_fault("control loop", "bus")
                if not latched:
                    self._fault("control loop", None, f"SYNC not sent: {exc}", tag="bus")
            next_t += self._period
            delay = next_t - time.monotonic()
            if delay < 0:
                self.stats.overruns += 1
                next_t = time.monotonic()
            else:
                self._stop_evt.wait(delay)

    def _cycle(self, now: float) -> None:
        self.listening.tick(now)
        with self._lock:
            mode = self._mode
            if mode is not RobotMode.STARTING:
                self._supervise(now)
                mode = self._mode
            if mode in (RobotMode.MOVING, RobotMode.HOMING):
                self._deadman(now)
                mode = self._mode
            if mode is RobotMode.MOVING:
                self._advance(now)
            powered = self._mode in (RobotMode.ENABLED, RobotMode.MOVING, RobotMode.HOMING)
            for ax in self.axes:
                if powered:
                    ax.drive.send_rpdo()
                elif self._mode in (RobotMode.STOPPED, RobotMode.FAULT):
                    fb = ax.drive.feedback
                    if fb is not None and _state_of(fb) in (State.OPERATION_ENABLED, None):
                        ax.drive.quick_stop()  # a drive that missed the stop gets it again
            self._seq += 1
            cb = self.on_state
            state = self._state_locked(now) if cb is not None else None
        if cb is not None and state is not None:
            cb(state)

    def _supervise(self, now: float) -> None:
        limit = HEARTBEAT_LOSS_PERIODS * self.config.drive.heartbeat_ms / 1000.0
        for ax in self.axes:
            age = ax.drive.heartbeat_age(now)
            # silence over the loop's own stalls is not the drive's (Listening): a heartbeat
            # that came while the service was starved may still wait in the bus's queue
            if age is None or (age > limit and self.listening.silence(now - age, now) > limit):
                if self._mode is not RobotMode.FAULT or not self._has_fault(ax.name, "silent"):
                    self._fault(
                        ax.name,
                        None,
                        f"{ax.name} (node {ax.drive.node_id}) silent for "
                        f"{'ever' if age is None else f'{age * 1e3:.0f} ms'} "
                        f"(> {HEARTBEAT_LOSS_PERIODS} heartbeat periods)",
                        tag="silent",
                    )
                continue
            problem = ax.drive.nmt_problem()  # beating, but out of OPERATIONAL: no PDOs
            if problem is not None:
                if not self._has_fault(ax.name, "nmt"):
                    self._fault(ax.name, None, f"{ax.name} (node {ax.drive.node_id}): {problem}",
                                tag="nmt")
                    # it ignores the quick stop the loop sends by PDO: tell it by SDO, off the
                    # loop's thread (a round trip, or a timeout if it answers nothing either)
                    threading.Thread(target=self._quick_stop_by_sdo, args=(ax,),
                                     name=f"sdo-quick-stop-{ax.name}", daemon=True).start()
                continue
            fb = ax.drive.feedback
            if fb is None:
                continue
            # process data that stopped while the heartbeats go on (a PDO disabled by another
            # tool, a SYNC the drive no longer answers): the loop would steer on old feedback.
            # Older than the last heartbeat by the bound: a link that stops both (a serial
            # line, whose polls are its heartbeat) is the silence above, not this.
            fb_age = now - fb.mono_time
            if (age is not None and fb_age - age > limit
                    and self.listening.silence(fb.mono_time, now) > limit):
                if not self._has_fault(ax.name, "stale"):
                    self._fault(ax.name, None,
                                f"{ax.name} (node {ax.drive.node_id}): no process data for "
                                f"{fb_age * 1e3:.0f} ms (> {HEARTBEAT_LOSS_PERIODS} heartbeat "
                                "periods) while its heartbeats go on", tag="stale")
                continue
            st = _state_of(fb)
            if st is None:  # an impossible statusword, latched by the driver (safety 14)
                if not self._has_fault(ax.name, "statusword"):
                    self._fault(ax.name, None, f"{ax.name} (node {ax.drive.node_id}): "
                                f"statusword 0x{fb.statusword:04X} matches no CiA 402 state",
                                tag="statusword")
                continue
            if st in (State.FAULT, State.FAULT_REACTION_ACTIVE):
                if not self._has_fault(ax.name, "drive-fault"):
                    self._fault(
                        ax.name,
                        ax.drive.last_emcy,
                        f"{ax.name}: drive reports {st.value}",
                        tag="drive-fault",
                    )
            elif (
                self._mode in (RobotMode.ENABLED, RobotMode.MOVING, RobotMode.HOMING)
                and st is not State.OPERATION_ENABLED
                and fb.mono_time > self._powered_since
            ):
                self._fault(
                    ax.name,
                    None,
                    f"{ax.name}: drive left operation enabled ({st.value})",
                    tag="drive-state",
                )

    def _quick_stop_by_sdo(self, ax: Axis) -> None:
        try:
            ax.drive.quick_stop_by_sdo()
        except DriverError as exc:
            self.events.emit("fault", f"{ax.name}: quick stop by SDO failed: {exc}",
                             source=ax.name)
            return
        self.events.emit("state", f"{ax.name}: quick stop sent by SDO (it takes no PDO)",
                         source=ax.name)

    def _has_fault(self, source: str, tag: str) -> bool:
        return any(f.source == source and f.message.startswith(tag) for f in self._fault_tags)

    def _advance(self, now: float) -> None:
        """One setpoint step. Trajectory time advances by the nominal period per cycle, not by
        wall time: the drives interpolate between SYNCs assuming that period, so a late cycle
        slows the motion down instead of sending a step that breaks the limits (safety 2)."""
        m = self._motion
        if m is None or m.trajectory is None:
            return
        m.t_traj += self._period
        t = m.t_traj
        if not m.held and now > m.deadline:
            m.trajectory = m.trajectory.stopping(t - self._period)
            m.t_traj = t = self._period
            m.held = True
            m.hold_time = now
            self.events.emit(
                "rejection",
                f"no command from {m.client} within its {m.watchdog_s:g} s watchdog: motion held",
                move_id=m.move_id,
                client=m.client,
            )
        q, _qd = m.trajectory.sample(t)
        self._check_step(q)
        for i, ax in enumerate(self.axes):
            ax.drive.target_counts = ax.to_counts(float(q[i]))
        self._setpoint = q
        if t >= m.trajectory.duration_s:
            actual = np.array([ax.position() or 0.0 for ax in self.axes])
            goal = m.trajectory.q_goal
            tol = np.array(
                [
                    self.config.loop.position_tolerance * self._joint_cfg(ax.name).to_internal
                    for ax in self.axes
                ]
            )
            if np.all(np.abs(actual - goal) <= tol):
                self._finish_motion("held" if m.held else "done")
            elif t > m.trajectory.duration_s + self.config.loop.settle_timeout_s:
                err = np.abs(actual - goal)
                worst = int(np.argmax(err / tol))
                self._fault(
                    self.axes[worst].name,
                    None,
                    f"{self.axes[worst].name} did not settle at its target: error "
                    f"{self.axes[worst].display(float(err[worst]))}",
                )

    def _check_step(self, q: np.ndarray) -> None:
        """Safety 2 guard: a setpoint step faster than the joint's velocity limit is never sent."""
        prev = self._last_step
        self._last_step = (q.copy(), 0.0)
        if prev is None:
            return
        dq = np.abs(q - prev[0])
        dt = self._period
        for i, ax in enumerate(self.axes):
            if dq[i] > ax.max_velocity * dt * STEP_TOLERANCE + 1.0 / ax.counts_per_unit:
                raise RuntimeError(
                    f"setpoint step of {ax.display(float(dq[i]))} in {dt * 1e3:.1f} ms on "
                    f"{ax.name} exceeds its velocity limit"
                )

    def _finish_motion(self, result: str, message: str = "") -> None:
        m = self._motion
        if m is None:
            return
        self._generation += 1
        self._last_motion = {
            "move_id": m.move_id,
            "kind": m.kind,
            "result": result,
            "message": message,
        }
        self._motion = None
        self._last_step = None
        if self._mode in (RobotMode.MOVING, RobotMode.HOMING):
            self._set_mode(RobotMode.ENABLED, f"{m.kind} {m.move_id} {result}")
        self.events.emit(
            "state", f"{m.kind} {m.move_id} {result}", move_id=m.move_id, result=result
        )

    # ================================================================= faults and stop
    @property
    def _fault_tags(self) -> list[FaultInfo]:
        return self._faults

    def _fault(self, source: str, code: int | None, message: str, tag: str = "") -> None:
        """Latch FAULT: quick-stop every drive at once, cancel motion, log (safety 4, 7, 14)."""
        with self._lock:
            for ax in self.axes:
                try:
                    ax.drive.quick_stop()
                except Exception:
                    log.exception("quick stop of %s failed", ax.name)
            text = f"{tag}: {message}" if tag else message
            self._generation += 1
            self._faults.append(
                FaultInfo(source=source, code=code, message=text, wall_time=time.time())
            )
            if self._motion is not None:
                self._finish_motion("fault", message)
            for ax in self.axes:
                ax.homed = False  # any doubt about the position reference: home again
            if self._mode is not RobotMode.FAULT:
                self._set_mode(RobotMode.FAULT, message)
        self.events.emit("fault", message, source=source, code=code)

    def report_error(self, where: str, exc: BaseException) -> None:
        """Something of the service's own (the state publisher) found the robot's state in
        doubt: FAULT, as for an exception in a library callback (safety 14)."""
        self._library_error(where, exc)

    def _library_error(self, where: str, exc: BaseException) -> None:
        self._fault(
            where, None, f"exception in {where}: {type(exc).__name__}: {exc}", tag="library"
        )

    def _on_emcy(self, drive: Drive, code: int, register: int) -> None:
        self.events.emit(
            "emcy",
            f"{drive.name}: EMCY 0x{code:04X}",
            node_id=drive.node_id,
            code=code,
            register=register,
        )
        if code & 0xFF00 == 0:
            return  # error reset / no error
        self._fault(
            drive.name,
            code,
            f"{drive.name}: EMCY 0x{code:04X} (register 0x{register:02X})",
            tag="emcy",
        )

    def stop(self, client: str) -> RobotState:
        """Quick-stop every drive now and latch STOPPED until clear_fault (safety 11)."""
        with self._lock:
            for ax in self.axes:
                ax.drive.quick_stop()
            if self._motion is not None:
                self._finish_motion("stopped", f"stop by {client}")
            if self._mode is not RobotMode.FAULT:
                self._set_mode(RobotMode.STOPPED, f"stop by {client}")
            state = self._state_locked(time.monotonic())
        self.events.emit("command", f"stop by {client}", client=client)
        return state

    def _set_mode(self, mode: RobotMode, why: str) -> None:
        old = self._mode
        self._mode = mode
        self._generation += 1
        if mode in (RobotMode.ENABLED,) and old not in (RobotMode.MOVING, RobotMode.HOMING):
            self._powered_since = time.monotonic()
        if old is not mode:
            self.events.emit(
                "state", f"{old.value} -> {mode.value}: {why}", old=old.value, new=mode.value
            )

    def _install(self, m: Motion, mode: RobotMode, in_charge: str, why: str,
                 accept: Accept | None) -> RobotState:
        """Install motion ``m`` (lock held) and return the state right after; ``accept`` sees
        that state first and may refuse it by raising, which leaves everything as it was (the
        loop cannot run in between: it takes the same lock)."""
        saved = (self._motion, self._mode, self._move_seq, self._last_step, self._commander,
                 self._commander_seen)
        old = self._mode
        self._motion = m
        self._mode = mode
        self._move_seq = m.move_id
        self._generation += 1
        if m.trajectory is not None:
            self._last_step = (self._setpoint.copy(), m.start)
        self._take_charge(in_charge)
        state = self._state_locked(m.start)
        try:
            if accept is not None:
                duration = m.trajectory.duration_s if m.trajectory is not None else 0.0
                accept(state, m.move_id, duration)
        except BaseException:
            (self._motion, self._mode, self._move_seq, self._last_step, self._commander,
             self._commander_seen) = saved
            self._generation += 1
            raise
        self.events.emit("state", f"{old.value} -> {mode.value}: {why}", old=old.value,
                         new=mode.value)
        return state

    def abandon(self, move_id: int, why: str) -> bool:
        """Stop motion ``move_id`` if it is still the current one (its reply could not be
        sent: the caller does not know it started). Returns whether it was stopped."""
        with self._lock:
            m = self._motion
        if m is None or m.move_id != move_id:
            return False
        self.stop(f"{m.client} ({why})")
        return True

    _powered_since: float = 0.0

    # ================================================================= commands
    def client_beat(self, client: str) -> None:
        """A liveness beat of ``client`` arrived (``protocol.presence.Presence``). From its
        first beat on, its motions run only while its beats keep coming (safety 15)."""
        self.beats.beat(client)

    def _deadman(self, now: float) -> None:
        """Lock held, a motion running: stop it when its client was beating when the motion
        started and has now been silent for the dead-man timeout (``Beats.silent_for``: a
        client that never beat, or had stopped before the motion started, is left to its
        watchdog and its liveliness token; a stalled loop does not count its own stall)."""
        m = self._motion
        if m is None:
            return
        silent = self.beats.silent_for(m.client, m.start, now)
        if silent is None:
            return
        silent_ms = silent * 1e3
        self.events.emit(
            "rejection",
            f"commander {m.client} silent for {silent_ms:.0f} ms (dead-man timeout "
            f"{self._deadman_s * 1e3:.0f} ms) during {m.kind} {m.move_id}: stopping",
            client=m.client,
            move_id=m.move_id,
            silent_ms=round(silent_ms, 1),
        )
        self.stop(f"dead-man ({m.client} silent)")

    def client_gone(self, client: str, gone_at: float | None = None) -> bool:
        """The dead-man: the liveliness token of ``client`` disappeared (crash, cable pulled)
        at monotonic time ``gone_at`` (default: now). If it commands the current motion, every
        drive quick-stops and STOPPED latches; if it was the commander, no one is any more.
        Returns whether a motion was stopped.

        What ``client`` commanded after ``gone_at`` came from a later session of that name
        (the next CLI command of the same user; its own token covers it): a late-handled
        disappearance neither stops that motion nor releases that command."""
        now = time.monotonic()
        gone = now if gone_at is None else min(gone_at, now)
        self.beats.forget(client, gone)  # unless a later session of the name beats on
        with self._lock:
            m = self._motion
            released = self._commander == client and self._commander_seen <= gone
            if released:
                self._commander = None
                self._generation += 1
        if released:
            self.events.emit("command", f"commander {client} gone: no one commands the robot",
                             client=client)
        if m is None or m.client != client or m.start > gone:
            return False
        self.events.emit("rejection", f"commander {client} vanished during {m.kind} "
                         f"{m.move_id}: stopping", client=client, move_id=m.move_id)
        self.stop(f"dead-man ({client} gone)")
        return True

    # ------------------------------------------------------------- who commands
    def _authorize(self, client: str, action: str) -> None:
        """Only the commander (or a delegate acting for it) may change what the robot does;
        anyone may ``stop``. Call with the lock held."""
        c = self._commander
        if client == c:
            self._commander_seen = time.monotonic()
            return
        if c is None or client in self.config.access.delegates:
            return
        raise NotPermittedError(
            f"cannot {action}: the robot is commanded by {c!r}; "
            "take_control first (it is logged)",
            {"commander": c, "client": client},
        )

    def _authorize_motion(self, client: str, for_client: str | None, action: str) -> str:
        """:meth:`_authorize` for a motion; returns who is in charge of it. A delegate moving
        the robot for ``for_client`` (a job's starter) acts with that client's rights: the
        starter must command the robot, or becomes its commander while no one does, so that
        no one else can slip a move in between the job's moves. Call with the lock held."""
        if for_client is None or for_client == client:
            self._authorize(client, action)
            return client
        if client not in self.config.access.delegates:
            raise NotPermittedError(
                f"{client!r} is not a delegate and cannot {action} for {for_client!r}",
                {"field": "for_client", "client": client},
            )
        self._authorize(for_client, action)
        return for_client

    def _take_charge(self, client: str) -> None:
        """``client`` commands from now on (delegates act for the commander instead)."""
        if client in self.config.access.delegates:
            return
        if self._commander != client:
            self._commander = client
            self._generation += 1
        self._commander_seen = time.monotonic()

    def take_control(self, client: str, reason: str) -> RobotState:
        """The explicit, logged takeover: ``client`` becomes the commander. A motion someone
        else started is quick-stopped first (STOPPED, latched until clear_fault): the robot
        never goes on with a motion for a commander that is no longer in charge."""
        if client in self.config.access.delegates:
            raise NotPermittedError(
                f"{client!r} acts for the commander and cannot take control",
                {"client": client},
            )
        with self._lock:
            previous = self._commander
            m = self._motion
        if m is not None and m.client != client:
            self.stop(f"takeover by {client}")
        with self._lock:
            self._commander = client
            self._commander_seen = time.monotonic()
            self._generation += 1
            state = self._state_locked(time.monotonic())
        self.events.emit(
            "takeover",
            f"{client} took control from {previous or 'no one'}: {reason}",
            client=client,
            previous=previous,
            reason=reason,
            stopped_move=m.move_id if m is not None and m.client != client else None,
        )
        return state

    def touch(self, client: str) -> None:
        """Any request from the commanding client renews its motion watchdog (safety 6)."""
        with self._lock:
            m = self._motion
            if m is not None and m.client == client and not m.held:
                m.deadline = time.monotonic() + m.watchdog_s

    def _require(self, *modes: RobotMode, action: str) -> None:
        if self._mode in modes:
            return
        if self._mode in (RobotMode.MOVING, RobotMode.HOMING):
            raise BusyError(
                f"cannot {action}: robot is {self._mode.value}; stop or wait",
                {"mode": self._mode.value},
            )
        if self._mode is RobotMode.FAULT:
            raise FaultError(
                f"cannot {action}: robot is in FAULT ({self._fault_summary()}); clear_fault first",
                {"mode": self._mode.value},
            )
        raise WrongStateError(
            f"cannot {action} while {self._mode.value} (needs {', '.join(m.value for m in modes)})",
            {"mode": self._mode.value},
        )

    def _fault_summary(self) -> str:
        return "; ".join(f.message for f in self._faults[-3:]) or "no detail"

    def _reject(self, client: str, command: str, err: Exception) -> None:
        self.events.emit(
            "rejection", f"{command} from {client} refused: {err}", client=client, command=command
        )

    def enable(self, client: str) -> RobotState:
        with self._lock:
            self._authorize(client, "enable")
            self._require(RobotMode.DISABLED, action="enable")
            self._set_mode(RobotMode.STARTING, f"enabling for {client}")
        self.events.emit("command", f"enable by {client}", client=client)
        try:
            wrong = self.identity_mismatches()  # a cleared start-up fault does not skip it
            if wrong:
                raise IdentityMismatchError("drive identity differs: " + "; ".join(wrong))
            for ax in self.axes:
                ax.drive.verify_limits(self.expected_limits(ax))  # safety 3
            pdos = [f"{ax.name} (node {ax.drive.node_id}): {line}" for ax in self.axes
                    for line in ax.drive.pdo_differences()]
            if pdos:  # what the loop reads and writes is what was configured, or nothing moves
                raise PdoMismatchError("PDO configuration read back differs: " + "; ".join(pdos))
            for ax in self.axes:
                ax.drive.set_mode(Mode.CYCLIC_SYNC_POSITION)
                fb = ax.drive.feedback
                if fb is None:
                    raise DriverError(f"{ax.name}: no process data")
                ax.drive.target_counts = fb.position_counts  # hold where it is
            timeout = self.config.drive.enable_timeout_s
            for ax in self.axes:
                ax.drive.transition_to(State.OPERATION_ENABLED, timeout_s=timeout)
        except (DriverError, ValueError) as exc:  # ValueError: also an impossible statusword
            for ax in self.axes:
                ax.drive.command(int(Controlword.DISABLE_VOLTAGE))
            with self._lock:
                if self._mode is RobotMode.STARTING:
                    self._set_mode(RobotMode.DISABLED, f"enable failed: {exc}")
            if isinstance(exc, IdentityMismatchError | PdoMismatchError):
                raise WrongStateError(f"enable blocked: {exc}") from None
            if isinstance(exc, LimitMismatchError):
                raise WrongStateError(
                    f"enable blocked: drive limits differ: {exc}", {"node_id": exc.node_id}
                ) from None
            raise FaultError(
                f"enable failed: {exc}", {"node_id": getattr(exc, "node_id", None)}
            ) from None
        with self._lock:
            self._setpoint = np.array([ax.position() or 0.0 for ax in self.axes])
            if self._mode is RobotMode.STARTING:
                self._set_mode(RobotMode.ENABLED, f"enabled by {client}")
                self._take_charge(client)
            return self._state_locked(time.monotonic())

    def disable(self, client: str) -> RobotState:
        with self._lock:
            self._authorize(client, "disable")
            self._require(RobotMode.ENABLED, RobotMode.DISABLED, action="disable")
            for ax in self.axes:
                ax.drive.command(int(Controlword.DISABLE_VOLTAGE))
            self._set_mode(RobotMode.DISABLED, f"disabled by {client}")
            state = self._state_locked(time.monotonic())
        self.events.emit("command", f"disable by {client}", client=client)
        return state

    def clear_fault(self, client: str) -> RobotState:
        """Leave FAULT or STOPPED explicitly (never automatic): reset drive faults, to DISABLED."""
        with self._lock:
            self._authorize(client, "clear_fault")
            self._require(RobotMode.FAULT, RobotMode.STOPPED, action="clear_fault")
        self.events.emit("command", f"clear_fault by {client}", client=client)
        try:
            wrong = self.identity_mismatches()  # a wrong drive is never cleared into use
        except DriverError as exc:
            raise FaultError(f"cannot clear: drive identity unreadable: {exc}") from None
        if wrong:
            raise FaultError("cannot clear: drive identity differs: " + "; ".join(wrong),
                             {"mismatches": wrong})
        limit = HEARTBEAT_LOSS_PERIODS * self.config.drive.heartbeat_ms / 1000.0
        silent = [
            ax.name for ax in self.axes if (age := ax.drive.heartbeat_age()) is None or age > limit
        ]
        if silent:
            raise FaultError(f"cannot clear: {', '.join(silent)} still silent", {"joints": silent})
        out_of_op = [f"{ax.name}: {p}" for ax in self.axes if (p := ax.drive.nmt_problem())]
        if out_of_op:  # restarted or reset: its start-up configuration may be gone
            raise FaultError(
                "cannot clear: " + "; ".join(out_of_op) + ". Restart the robot service: its "
                "start-up configures the drives again (limits, PDOs) and checks them",
                {"joints": [p.split(":", 1)[0] for p in out_of_op]})
        try:
            for ax in self.axes:
                ax.drive.clear_latched()  # a latched impossible statusword: read afresh below
            for ax in self.axes:
                st = ax.drive.state()
                if st in (State.FAULT, State.FAULT_REACTION_ACTIVE):
                    ax.drive.fault_reset()
                ax.drive.transition_to(State.SWITCH_ON_DISABLED, timeout_s=1.0)
        except (DriverError, ValueError) as exc:  # ValueError: also an impossible statusword
            raise FaultError(f"cannot clear: {exc}") from None
        with self._lock:
            self._faults.clear()
            self._commander = None
            self._set_mode(RobotMode.DISABLED, f"cleared by {client}")
            return self._state_locked(time.monotonic())

    def set_interlock(self, client: str, needle_inserted: bool) -> RobotState:
        with self._lock:
            if not needle_inserted:  # anyone may set it (it only refuses motion); clearing not
                self._authorize(client, "clear the needle-inserted interlock")
            was = self._interlocks.needle_inserted
            self._interlocks = Interlocks(needle_inserted=needle_inserted)
            self._generation += 1
        if was != needle_inserted:
            self.events.emit(
                "command",
                f"needle-inserted interlock {'on' if needle_inserted else 'off'} by {client}",
                client=client,
                needle_inserted=needle_inserted,
            )
        with self._lock:
            if needle_inserted and self._mode in (RobotMode.MOVING, RobotMode.HOMING):
                moving = True
            else:
                moving = False
        if moving:
            return self.stop(f"{client} (needle inserted during motion)")
        with self._lock:
            return self._state_locked(time.monotonic())

    def _check_goal(self, client: str, command: str, q: list[float]) -> np.ndarray:
        n = len(self.axes)
        if len(q) != n:
            raise InvalidArgumentError(
                f"field 'q' needs {n} values ({', '.join(a.name for a in self.axes)}), "
                f"got {len(q)}",
                {"field": "q", "expected": n, "got": len(q)},
            )
        goal = np.asarray(q, dtype=np.float64)
        if not np.all(np.isfinite(goal)):
            raise InvalidArgumentError("field 'q' has a non-finite value", {"field": "q"})
        for i, ax in enumerate(self.axes):
            msg = ax.check_limits(float(goal[i]))
            if msg is not None:
                raise OutOfLimitsError(
                    msg,
                    {
                        "field": f"q.{i}",
                        "joint": ax.name,
                        "value": float(goal[i]),
                        "lower": ax.lower,
                        "upper": ax.upper,
                    },
                )
        return goal

    def move_joints(
        self,
        client: str,
        q: list[float],
        speed_scale: float,
        watchdog_s: float,
        for_client: str | None = None,
        accept: Accept | None = None,
    ) -> tuple[RobotState, int, float]:
        """Start an absolute move; returns (state right after, move id, planned duration).
        Everything is checked before the motion exists (module docstring: ``accept``)."""
        if not (math.isfinite(speed_scale) and 0.0 < speed_scale <= 1.0):
            raise InvalidArgumentError(f"field 'speed_scale': {speed_scale!r} is not in (0, 1]",
                                       {"field": "speed_scale"})
        if not (math.isfinite(watchdog_s) and watchdog_s > 0.0):
            raise InvalidArgumentError(f"field 'watchdog_s': {watchdog_s!r} is not a positive "
                                       "duration", {"field": "watchdog_s"})
        goal = self._check_goal(client, "move_joints", q)  # safety 1
        with self._lock:
            in_charge = self._authorize_motion(client, for_client, "move")
            self._require(RobotMode.ENABLED, action="move")
            if not all(ax.homed for ax in self.axes):  # safety 9
                unhomed = [ax.name for ax in self.axes if not ax.homed]
                raise WrongStateError(
                    f"absolute moves are refused until homed ({', '.join(unhomed)} not homed)",
                    {"joints": unhomed},
                )
            start = self._setpoint.copy()
            if self._interlocks.needle_inserted and np.any(np.abs(goal - start) > 1e-9):
                raise InterlockError(  # safety 10: every joint moves the guide (rigid on the probe)
                    "needle-inserted interlock is set: "
                    "motion that moves the needle guide is refused",
                    {"interlock": "needle_inserted"},
                )
            v = np.array([ax.max_velocity for ax in self.axes]) * speed_scale
            a = np.array([ax.max_accel for ax in self.axes]) * speed_scale
            try:
                traj = JointTrajectory(start, goal, v, a)
            except ValueError as exc:  # limits scaled below what a float holds
                raise OutOfLimitsError(f"field 'speed_scale': {exc}",
                                       {"field": "speed_scale"}) from None
            self._check_duration(traj.duration_s, speed_scale)
            now = time.monotonic()
            move_id = self._move_seq + 1
            m = Motion(move_id, "move", goal, traj, now, client, watchdog_s, now + watchdog_s)
            state = self._install(m, RobotMode.MOVING, in_charge,
                                  f"move {move_id} by {client}", accept)
        self.events.emit(
            "command",
            f"move_joints {move_id} by {client}",
            client=client,
            goal=goal.tolist(),
            duration_s=traj.duration_s,
        )
        return state, move_id, traj.duration_s

    def _check_duration(self, duration_s: float, speed_scale: float) -> None:
        """A move planned longer than ``loop.max_move_s`` is refused, naming the speed scale
        that would fit (the duration scales as 1/speed_scale at most)."""
        limit = self.config.loop.max_move_s
        if math.isfinite(duration_s) and duration_s <= limit:
            return
        shown = f"{duration_s:.3g} s" if math.isfinite(duration_s) else "forever"
        # the duration scales as 1/speed_scale but for the ramps (v/a, unchanged): 2 % spare
        need = 1.02 * speed_scale * duration_s / limit if math.isfinite(duration_s) else None
        hint = (f"; speed_scale >= {math.ceil(need * 1000) / 1000:g} fits"
                if need is not None and need <= 1.0 else "")
        raise OutOfLimitsError(
            f"field 'speed_scale': at {speed_scale:g} the move would take {shown}, longer than "
            f"the {limit:g} s limit (loop.max_move_s){hint}",
            {"field": "speed_scale", "value": speed_scale, "limit_s": limit,
             "duration_s": duration_s if math.isfinite(duration_s) else None},
        )

    def move_pose(
        self,
        client: str,
        T_R_P: list[list[float]],
        speed_scale: float,
        watchdog_s: float,
        for_client: str | None = None,
        accept: Accept | None = None,
    ) -> tuple[RobotState, int, float]:
        lower = tuple(ax.lower for ax in self.axes)
        upper = tuple(ax.upper for ax in self.axes)
        try:
            q = self.kinematics.ik(np.asarray(T_R_P), self._setpoint, lower, upper)
        except UnreachablePoseError as exc:
            raise OutOfLimitsError(f"pose unreachable: {exc}", {"field": "T_R_P"}) from None
        except JointLimitError as exc:
            raise OutOfLimitsError(
                f"pose needs {exc}", {"field": "T_R_P", "joint": exc.joint}
            ) from None
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            raise InvalidArgumentError(f"field 'T_R_P': {exc}", {"field": "T_R_P"}) from None
        return self.move_joints(
            client, [float(x) for x in q], speed_scale, watchdog_s, for_client, accept
        )

    def home(
        self, client: str, watchdog_s: float, for_client: str | None = None,
        accept: Accept | None = None,
    ) -> tuple[RobotState, int, float]:
        if not (math.isfinite(watchdog_s) and watchdog_s > 0.0):
            raise InvalidArgumentError(f"field 'watchdog_s': {watchdog_s!r} is not a positive "
                                       "duration", {"field": "watchdog_s"})
        moving_methods = [
            ax.name for ax in self.axes if self._joint_cfg(ax.name).homing_method in (17, 18)
        ]
        with self._lock:
            in_charge = self._authorize_motion(client, for_client, "home")
            self._require(RobotMode.ENABLED, action="home")
            if self._interlocks.needle_inserted and moving_methods:
                raise InterlockError(
                    f"needle-inserted interlock is set: homing {', '.join(moving_methods)} "
                    "moves the guide",
                    {"interlock": "needle_inserted"},
                )
            now = time.monotonic()
            m = Motion(
                self._move_seq + 1,
                "home",
                np.zeros(len(self.axes)),
                None,
                now,
                client,
                watchdog_s,
                now + watchdog_s,
            )
            state = self._install(m, RobotMode.HOMING, in_charge,
                                  f"home {m.move_id} by {client}", accept)
        self.events.emit("command", f"home {m.move_id} by {client}", client=client)
        threading.Thread(target=self._homing, args=(m,), name="homing", daemon=True).start()
        return state, m.move_id, 0.0

    def _homing(self, m: Motion) -> None:
        try:
            for ax in self.axes:
                ax.drive.set_mode(Mode.HOMING)
            for ax in self.axes:
                ax.homed = False
                ax.drive.start_homing()
            deadline = m.start + m.watchdog_s
            pending = list(self.axes)
            while pending:
                with self._lock:
                    if self._motion is not m:
                        return  # stopped or faulted meanwhile
                for ax in list(pending):
                    attained, error = ax.drive.homing_status()
                    if error:
                        raise DriverError(f"{ax.name}: homing error reported by the drive")
                    if attained:
                        pending.remove(ax)
                if time.monotonic() > deadline:
                    raise DriverError(
                        f"homing not finished within {m.watchdog_s:g} s: "
                        f"{', '.join(a.name for a in pending)}"
                    )
                time.sleep(0.005)
            for ax in self.axes:
                fb = ax.drive.feedback
                if fb is None:
                    raise DriverError(f"{ax.name}: no process data after homing")
                with self._lock:
                    ax.drive.command(int(Controlword.ENABLE_OPERATION), fb.position_counts)
                ax.drive.set_mode(Mode.CYCLIC_SYNC_POSITION)
            with self._lock:
                if self._motion is not m:
                    return
                for ax in self.axes:
                    ax.homed = True
                self._setpoint = np.array([ax.position() or 0.0 for ax in self.axes])
                self._powered_since = time.monotonic()
                self._finish_motion("done")
        except (DriverError, TransitionRefusedError) as exc:
            with self._lock:
                if self._motion is not m:
                    return
            self._fault("homing", None, f"homing failed: {exc}")

    # ================================================================= state
    def state_reply_json(self, client: str | None = None) -> bytes:
        """The ``state`` command's encoded CommandReply. Encoded once per loop cycle and mode
        change: process data only changes at SYNC, so a snapshot of this cycle is current, and
        many readers cost one encoding."""
        if client is not None:
            self.touch(client)
        with self._lock:
            key = (self._seq, self._generation)
            cached = self._reply_cache
            if cached is not None and cached[0] == key:
                return cached[1]
            st = self._state_locked(time.monotonic())
            data = (
                CommandReply.model_construct(
                    command="state", message="ok", state=st, move_id=None, duration_s=None
                )
                .model_dump_json()
                .encode()
            )
            self._reply_cache = (key, data)
            return data

    def state(self, client: str | None = None) -> RobotState:
        if client is not None:
            self.touch(client)
        with self._lock:
            return self._state_locked(time.monotonic())

    @property
    def mode(self) -> RobotMode:
        return self._mode

    def _state_locked(self, now: float) -> RobotState:
        joints = []
        positions = []
        for i, ax in enumerate(self.axes):
            fb = ax.drive.feedback
            age = ax.drive.heartbeat_age(now)
            if fb is not None:
                try:
                    st = fb.state.value
                except ValueError:
                    st = "invalid"
                pos = ax.from_counts(fb.position_counts)
                vel = fb.velocity_counts_s / ax.counts_per_unit
            else:
                st, pos, vel = "unknown", math.nan, 0.0
            positions.append(pos)
            limit = HEARTBEAT_LOSS_PERIODS * self.config.drive.heartbeat_ms / 1000.0
            joints.append(
                JointState.model_construct(
                    name=ax.name,
                    unit=ax.unit,
                    position=pos if math.isfinite(pos) else 0.0,
                    velocity=vel,
                    setpoint=float(self._setpoint[i]),
                    lower_limit=ax.lower,
                    upper_limit=ax.upper,
                    homed=ax.homed,
                    drive=DriveState.model_construct(
                        node_id=ax.drive.node_id,
                        cia402_state=st,
                        statusword=fb.statusword if fb else 0,
                        mode_display=fb.mode_display if fb else 0,
                        following_error_counts=fb.following_error_counts if fb else 0,
                        heartbeat_age_s=age,
                        online=age is not None and age <= limit,
                        emcy_code=ax.drive.last_emcy,
                    ),
                )
            )
        motion = None
        m = self._motion
        if m is not None:
            dur = m.trajectory.duration_s if m.trajectory is not None else 0.0
            el = m.t_traj if m.trajectory is not None else now - m.start
            motion = MotionProgress.model_construct(
                move_id=m.move_id,
                kind=m.kind,
                goal=[float(x) for x in m.goal],
                fraction=min(1.0, el / dur) if dur > 0 else (0.0 if m.kind == "home" else 1.0),
                elapsed_s=el,
                duration_s=dur,
            )
        T = None
        if len(positions) == self.kinematics.n_joints and all(math.isfinite(p) for p in positions):
            T = self.kinematics.fk(np.array(positions)).tolist()
        # Built from the service's own values: constructed without re-validation (hot path).
        return RobotState.model_construct(
            system=self.config.system.name,
            seq=self._seq,
            mono_time=now,
            wall_time=time.time(),
            mode=self._mode,
            homed=all(ax.homed for ax in self.axes),
            joints=joints,
            interlocks=self._interlocks,
            faults=list(self._faults),
            motion=motion,
            last_motion=self._last_motion,
            commander=self._commander,
            T_R_P=T,
            loop_rate_hz=self.config.loop.rate_hz,
            loop_overruns=self.stats.overruns,
        )
