"""The robot service (``trusbot robotd``): the controller behind zenoh.

``RobotService(config)`` is a context manager: it opens the zenoh session (``with``, as zenoh
wants), the controller and its CAN network, declares one queryable per command of
``protocol.keys.ROBOT_COMMANDS``, publishes ``robot/state`` with a cache for late joiners and
``robot/event``, and holds the ``alive/robot`` liveliness token. ``main(config)`` runs it until
SIGINT/SIGTERM.
"""

from __future__ import annotations

import gc
import logging
import signal
import sys
import threading
from contextlib import ExitStack
from dataclasses import dataclass
from types import FrameType

import zenoh
from zenoh import ext as zext

from config.models import RobotConfig
from daemon.audit import AuditLog
from daemon.endpoints import open_service_session
from daemon.limits import request_limits
from daemon.robot.controller import RobotController
from daemon.robot.events import EventSink
from daemon.rpc import Command, CommandServer, Encoded
from protocol.codec import encode, encoding_of
from protocol.errors import TrusbotError
from protocol.keys import Keys
from protocol.messages import (
    CommandReply,
    EmptyRequest,
    Event,
    HomeRequest,
    MoveAccepted,
    MoveJointsRequest,
    MovePoseRequest,
    RobotState,
    SetInterlockRequest,
    TakeControlRequest,
)
from protocol.presence import watch_beats, watch_presence

log = logging.getLogger(__name__)

STATE_QUEUE_DEPTH = 256
"""``state`` queries waiting at most (daemon/rpc.py, ``polled``): every client waits for its
reply before its next query, so this many concurrent pollers are all served."""


@dataclass(frozen=True)
class Started(Encoded):
    """The encoded reply of a command that started motion ``move_id``."""

    move_id: int = 0


class _Reply:
    """Builds, encodes and validates a motion's reply inside the controller's ``accept``
    (before the motion can take a step): a reply that would not be valid (an infinite
    duration...) refuses the motion instead of following it."""

    def __init__(self, command: str, message: str) -> None:
        self.command = command
        self.message = message
        self.started: Started | None = None

    def accept(self, state: RobotState, move_id: int, duration_s: float) -> None:
        reply = MoveAccepted(command=self.command, message=self.message, state=state,
                             move_id=move_id, duration_s=duration_s)
        data = encode(reply)
        MoveAccepted.model_validate_json(data)  # the state inside was built unvalidated
        self.started = Started(data, encoding_of(MoveAccepted), move_id)

    def reply(self) -> Started:
        if self.started is None:
            raise RuntimeError(f"{self.command}: the motion was started without its reply")
        return self.started



class RobotService:
    """Robot control behind zenoh. Use as ``with RobotService(cfg) as svc:``."""

    def __init__(self, config: RobotConfig) -> None:
        self.config = config
        self.keys = Keys(config.system.name)
        self._stack = ExitStack()
        self._stop = threading.Event()
        self.controller: RobotController | None = None
        self.session: zenoh.Session | None = None

    def __enter__(self) -> RobotService:
        try:
            self._open()
        except BaseException:
            self._stack.close()
            raise
        return self

    def _open(self) -> None:
        cfg = self.config
        _raise_priority()
        self.session = self._stack.enter_context(open_service_session(cfg.zenoh, "robot service"))
        session = self.session
        event_pub = session.declare_publisher(self.keys.robot_event, encoding=encoding_of(Event))
        self._stack.callback(event_pub.undeclare)
        events = EventSink(AuditLog(cfg.audit.path), lambda ev: event_pub.put(encode(ev)))
        self._stack.callback(events.close)
        ctrl = RobotController(cfg, events)
        self.controller = ctrl
        self._stack.callback(ctrl.close)
        # The commands are declared before the controller starts: the loop supervises the
        # drives from its start, and the heavy part of start-up (building every command's
        # request model, a full collection) must not compete with the bus's receive thread
        # then (it once starved it of the drives' heartbeats for 0.9 s in the hil guest).
        # Until the drives are read the robot is STARTING, and commands are refused; the state
        # is published from when the drives are read.
        commands = self._commands(ctrl)
        server = CommandServer(session, commands, on_error=self._rejected,
                               limits=request_limits(cfg))
        self.server = server
        server.add_catch_all(
            self.keys.robot_cmd_base("x").rsplit("/", 1)[0] + "/**", {c.key for c in commands}
        )
        self._stack.callback(server.close)
        self._state_pub = zext.declare_advanced_publisher(
            session,
            self.keys.robot_state,
            encoding=encoding_of(RobotState),
            cache=zext.CacheConfig(max_samples=1),
            publisher_detection=True,
        )
        self._stack.callback(self._state_pub.undeclare)
        # The dead-man: clients that declare alive/<client id> keep their motions alive only
        # while some session holds that token (protocol/presence.py).
        alive_sub = watch_presence(session, self.keys.alive_prefix, ctrl.client_gone)
        self._stack.callback(alive_sub.undeclare)
        # ... and only while their beats keep coming (a frozen client, a cut link: safety 15)
        beat_sub = watch_beats(session, self.keys.alive_prefix, ctrl.client_beat)
        self._stack.callback(beat_sub.undeclare)
        token = session.liveliness().declare_token(self.keys.alive("robot"))
        self._stack.callback(token.undeclare)
        # Long-lived objects out of the collector's way: a full collection over them pauses
        # every thread, the control loop included (the usual gc.freeze of real-time Python).
        gc.collect()
        gc.freeze()
        ctrl.start()
        t = threading.Thread(target=self._publish_state, name="state-pub", daemon=True)
        t.start()
        self._stack.callback(lambda: t.join(timeout=2.0))
        self._stack.callback(self._stop.set)
        log.info(
            "robot service up: system %s, %d joints, zenoh listen %s connect %s",
            cfg.system.name,
            len(cfg.joints),
            cfg.zenoh.listen,
            cfg.zenoh.connect,
        )

    def _rejected(self, key: str, err: TrusbotError) -> None:
        if self.controller is not None:
            # the caller is the key's last chunk (.../cmd/<name>/<caller>), when it has one
            parts = key.split("/")
            caller = parts[-1] if len(parts) >= 2 and parts[-3:-2] == ["cmd"] else None
            self.controller.events.emit(
                "rejection", f"{key}: {err}", key=key, code=err.code.value, client=caller
            )

    def _publish_state(self) -> None:
        period = 1.0 / self.config.loop.state_publish_hz
        while not self._stop.wait(period):
            ctrl = self.controller
            if ctrl is None:
                continue
            try:
                data = encode(ctrl.state())
            except Exception:
                log.exception("state encoding failed")
                continue
            try:
                RobotState.model_validate_json(data)  # robot/state always keeps its contract
            except ValueError as exc:
                log.error("robot state breaks its model, not published: %s", exc)
                ctrl.report_error("state publisher", exc)
                continue
            try:
                self._state_pub.put(data)
            except Exception:
                log.exception("state publish failed")

    def _commands(self, ctrl: RobotController) -> list[Command]:
        k = self.keys.robot_cmd_base

        def reply(
            name: str,
            st: RobotState,
            msg: str = "ok",
            move_id: int | None = None,
            duration_s: float | None = None,
        ) -> CommandReply:
            return CommandReply(
                command=name, message=msg, state=st, move_id=move_id, duration_s=duration_s
            )

        def state(r: EmptyRequest) -> Encoded:  # `touched` below has renewed the watchdog
            return Encoded(ctrl.state_reply_json(), encoding_of(CommandReply))

        def enable(r: EmptyRequest) -> CommandReply:
            return reply("enable", ctrl.enable(r.client), "enabled")

        def disable(r: EmptyRequest) -> CommandReply:
            return reply("disable", ctrl.disable(r.client), "disabled")

        def stop(r: EmptyRequest) -> CommandReply:
            return reply("stop", ctrl.stop(r.client), "stopped (latched until clear_fault)")

        def clear_fault(r: EmptyRequest) -> CommandReply:
            return reply("clear_fault", ctrl.clear_fault(r.client), "cleared")

        def home(r: HomeRequest) -> Started:
            out = _Reply("home", "homing started")
            ctrl.home(r.client, r.watchdog_s, r.for_client, accept=out.accept)
            return out.reply()

        def move_joints(r: MoveJointsRequest) -> Started:
            out = _Reply("move_joints", "moving")
            ctrl.move_joints(r.client, list(r.q), r.speed_scale, r.watchdog_s, r.for_client,
                             accept=out.accept)
            return out.reply()

        def move_pose(r: MovePoseRequest) -> Started:
            out = _Reply("move_pose", "moving")
            ctrl.move_pose(r.client, [list(x) for x in r.T_R_P], r.speed_scale, r.watchdog_s,
                           r.for_client, accept=out.accept)
            return out.reply()

        def abandon(started: object) -> None:  # its reply could not be sent
            if isinstance(started, Started):
                ctrl.abandon(started.move_id, "its reply could not be sent")

        def set_interlock(r: SetInterlockRequest) -> CommandReply:
            return reply("set_interlock", ctrl.set_interlock(r.client, r.needle_inserted))

        def take_control(r: TakeControlRequest) -> CommandReply:
            return reply("take_control", ctrl.take_control(r.client, r.reason),
                         f"{r.client} commands the robot")

        def touched(fn):  # type: ignore[no-untyped-def]
            def run(r):  # type: ignore[no-untyped-def]
                ctrl.touch(r.client)  # any request of the commander renews its watchdog
                return fn(r)

            return run

        commands = [
            Command(k("state"), EmptyRequest, state, queue_depth=STATE_QUEUE_DEPTH, polled=True),
            Command(k("enable"), EmptyRequest, enable),
            Command(k("disable"), EmptyRequest, disable),
            Command(k("stop"), EmptyRequest, stop),
            Command(k("clear_fault"), EmptyRequest, clear_fault),
            Command(k("home"), HomeRequest, home, abandon),
            Command(k("move_joints"), MoveJointsRequest, move_joints, abandon),
            Command(k("move_pose"), MovePoseRequest, move_pose, abandon),
            Command(k("set_interlock"), SetInterlockRequest, set_interlock),
            Command(k("take_control"), TakeControlRequest, take_control),
        ]
        return [Command(c.key, c.request_model, touched(c.fn), c.undo, c.queue_depth, c.polled)
                for c in commands]

    def wait(self) -> None:
        self._stop.wait()

    def shutdown(self) -> None:
        self._stop.set()

    def __exit__(self, *exc: object) -> None:
        self._stack.close()


def _raise_priority(niceness: int = -10) -> None:
    """Best effort: run the control loop ahead of ordinary processes (needs root/CAP_SYS_NICE;
    a real installation would use a real-time scheduling class). A loop starved of CPU sends
    no setpoints, and the drives then fault on following error or master-heartbeat loss."""
    import os

    try:
        current = os.getpriority(os.PRIO_PROCESS, 0)
        if current > niceness:
            os.setpriority(os.PRIO_PROCESS, 0, niceness)
            log.info("process priority raised to nice %d", niceness)
    except (PermissionError, OSError) as exc:
        log.info("could not raise the process priority (%s); running at normal priority", exc)


def run_until_signal(*signals: signal.Signals) -> None:
    """Block until one of ``signals`` (default SIGINT and SIGTERM) arrives."""
    done = threading.Event()

    def handler(signum: int, frame: FrameType | None) -> None:
        done.set()

    for sig in signals or (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)
    sys.setswitchinterval(0.001)
    done.wait()
