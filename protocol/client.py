"""Typed synchronous clients of the robot and guidance services.

Every method sends one query to ``robot/cmd/<name>/<client id>`` (``guidance/cmd/...``) and
returns the reply model, or raises the
:mod:`protocol.errors` exception of the reply's error code. No reply at all within the timeout
becomes :class:`NotRunningError`: the service is not running, or access control denied the query
silently (zenoh's ACL gives the caller no reply).

The client id is the caller's name in the key. Under access control it must be the session's
zenoh user name (:func:`protocol.zenoh_config.session_user`), the only chunk the ACL allows it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import TypeVar

import zenoh
from pydantic import BaseModel

from protocol.codec import MAX_REPLY_BYTES, decode, encode, encoding_of
from protocol.errors import ErrorCode, InternalError, NotRunningError, TrusbotError, error_for
from protocol.keys import Keys
from protocol.messages import (
    CommandReply,
    EmptyRequest,
    ErrorReply,
    HomeRequest,
    MoveAccepted,
    MoveJointsRequest,
    MovePoseRequest,
    Request,
    RobotMode,
    RobotState,
    SetInterlockRequest,
    TakeControlRequest,
)
from protocol.presence import Presence

R = TypeVar("R", bound=BaseModel)


def call(
    session: zenoh.Session,
    key: str,
    request: BaseModel,
    reply_model: type[R],
    timeout_s: float,
) -> R:
    """One request/reply over zenoh with the protocol's error mapping."""
    replies = session.get(
        key, payload=encode(request), encoding=encoding_of(request), timeout=timeout_s
    )
    for reply in replies:
        if reply.ok is not None:
            return decode(reply.ok.payload.to_bytes(), reply_model, MAX_REPLY_BYTES)
        if reply.err is not None:
            try:
                body = decode(reply.err.payload.to_bytes(), ErrorReply, MAX_REPLY_BYTES)
            except TrusbotError:
                raise InternalError(
                    f"unreadable error reply from {key}: {reply.err.payload.to_bytes()[:200]!r}"
                ) from None
            raise error_for(body.code, body.message, body.details)
    raise NotRunningError(
        f"no reply from {key} within {timeout_s:g} s: the service is not running "
        "or this identity is not permitted to send that command",
        {"key": key, "timeout_s": timeout_s},
    )


class RobotClient:
    """Client of the robot service on an open zenoh session."""

    def __init__(
        self,
        session: zenoh.Session,
        system: str = "sim",
        client_id: str = "cli",
        timeout_s: float = 5.0,
        for_client: str | None = None,
    ) -> None:
        self.session = session
        self.keys = Keys(system)
        self.client_id = client_id
        self.timeout_s = timeout_s
        self.for_client = for_client
        """A delegate's moves and homing are for this client (``acting_for``)."""

    def acting_for(self, client: str) -> RobotClient:
        """This client (a delegate: the guidance service) moving the robot for ``client``."""
        return RobotClient(self.session, self.keys.system, self.client_id, self.timeout_s, client)

    def declare_presence(self) -> Presence:
        """Declare ``alive/<client_id>`` and beat on it (:class:`protocol.presence.Presence`):
        from then on the robot service stops any motion this client commands as soon as the
        token disappears (process crash, closed link) or its beats stop for the dead-man
        timeout (a frozen process, a hung or cut link). Keep the returned object;
        ``undeclare()`` it when done."""
        return Presence(self.session, self.keys.alive(self.client_id))

    def _cmd(self, name: str, request: Request, timeout_s: float | None = None) -> CommandReply:
        return call(
            self.session,
            self.keys.robot_cmd(name, self.client_id),
            request,
            CommandReply,
            timeout_s or self.timeout_s,
        )

    def _motion(self, name: str, request: Request) -> MoveAccepted:
        return call(
            self.session,
            self.keys.robot_cmd(name, self.client_id),
            request,
            MoveAccepted,
            self.timeout_s,
        )

    def _empty(self) -> EmptyRequest:
        return EmptyRequest(client=self.client_id)

    def state(self) -> RobotState:
        return self._cmd("state", self._empty()).state

    def enable(self) -> CommandReply:
        return self._cmd("enable", self._empty(), timeout_s=max(self.timeout_s, 10.0))

    def disable(self) -> CommandReply:
        return self._cmd("disable", self._empty())

    def home(self, watchdog_s: float = 30.0) -> MoveAccepted:
        return self._motion("home", HomeRequest(client=self.client_id, watchdog_s=watchdog_s,
                                             for_client=self.for_client))

    def move_joints(
        self, q: Sequence[float], speed_scale: float = 1.0, watchdog_s: float = 2.0
    ) -> MoveAccepted:
        """Start an absolute joint move; q = (ry, rx, rz, d) in rad, rad, rad, mm."""
        req = MoveJointsRequest(
            client=self.client_id,
            q=[float(x) for x in q],
            speed_scale=speed_scale,
            watchdog_s=watchdog_s,
            for_client=self.for_client,
        )
        return self._motion("move_joints", req)

    def move_pose(
        self, T_R_P: Sequence[Sequence[float]], speed_scale: float = 1.0, watchdog_s: float = 2.0
    ) -> MoveAccepted:
        req = MovePoseRequest(
            client=self.client_id,
            T_R_P=[[float(x) for x in row] for row in T_R_P],
            speed_scale=speed_scale,
            watchdog_s=watchdog_s,
            for_client=self.for_client,
        )
        return self._motion("move_pose", req)

    def stop(self) -> CommandReply:
        return self._cmd("stop", self._empty())

    def clear_fault(self) -> CommandReply:
        return self._cmd("clear_fault", self._empty())

    def set_interlock(self, needle_inserted: bool) -> CommandReply:
        req = SetInterlockRequest(client=self.client_id, needle_inserted=needle_inserted)
        return self._cmd("set_interlock", req)

    def take_control(self, reason: str) -> CommandReply:
        """Become the robot's commander in place of another client (logged with ``reason``);
        a motion the previous commander started is stopped first (STOPPED, latched)."""
        return self._cmd("take_control", TakeControlRequest(client=self.client_id, reason=reason))

    def make_ready(
        self,
        *,
        clear: bool = False,
        say: Callable[[str], None] | None = None,
        follow: Callable[[int], object] | None = None,
        home_timeout_s: float = 60.0,
    ) -> RobotState:
        """Bring the robot to ENABLED and homed, the way every client starts a session's work,
        each step said through ``say``: a STOPPED or FAULT robot is cleared first only with
        ``clear`` (a stop is latched so that a person decides to go on: without ``clear`` it
        raises :class:`WrongStateError` naming the state), a DISABLED one is enabled, one not
        homed is homed and the homing waited for (``follow(move_id)``, by default
        :meth:`wait_motion`). Returns the state then."""
        tell = say or (lambda message: None)
        st = self.state()
        if st.mode in (RobotMode.STOPPED, RobotMode.FAULT):
            if not clear:
                raise error_for(
                    ErrorCode.WRONG_STATE,
                    f"the robot is {st.mode.value}: clear it first (trusbot robot clear-fault)",
                )
            tell(f"the robot is {st.mode.value}: clearing it")
            st = self.clear_fault().state
        if st.mode is RobotMode.DISABLED:
            tell("the robot is disabled: enabling it")
            st = self.enable().state
        if not all(j.homed for j in st.joints):
            tell("the robot is not homed: homing it")
            move_id = self.home().move_id
            if follow is not None:
                follow(move_id)
            else:
                self.wait_motion(move_id, timeout_s=home_timeout_s)
            st = self.state()
        return st

    def wait_motion(
        self,
        move_id: int,
        timeout_s: float = 60.0,
        poll_s: float = 0.1,
        on_progress: Callable[[RobotState], None] | None = None,
    ) -> RobotState:
        """Poll ``state`` (which also renews the motion watchdog) until move ``move_id`` ends.

        Returns the final state when the robot is back to ENABLED with that move finished;
        raises FaultError/WrongStateError if it ended in FAULT or STOPPED instead.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            st = self.state()
            if on_progress is not None:
                on_progress(st)
            if st.motion is None or st.motion.move_id != move_id:
                if st.mode in (RobotMode.FAULT, RobotMode.STOPPED):
                    faults = "; ".join(f.message for f in st.faults) or st.mode.value
                    code = ErrorCode.FAULT if st.mode is RobotMode.FAULT else ErrorCode.WRONG_STATE
                    raise error_for(code, f"motion {move_id} ended in {st.mode.value}: {faults}")
                return st
            if time.monotonic() > deadline:
                raise error_for(
                    ErrorCode.TIMEOUT, f"motion {move_id} not finished in {timeout_s} s"
                )
            time.sleep(poll_s if math.isfinite(poll_s) else 0.1)


class GuidanceClient:
    """Client of the guidance service: ``call(name, request, reply_model)`` on
    ``guidance/cmd/<name>/<client_id>``, the request's ``client`` set to ``client_id``."""

    def __init__(
        self,
        session: zenoh.Session,
        system: str = "sim",
        client_id: str = "cli",
        timeout_s: float = 10.0,
    ) -> None:
        self.session = session
        self.keys = Keys(system)
        self.client_id = client_id
        self.timeout_s = timeout_s

    def call(
        self, name: str, request: Request, reply_model: type[R], timeout_s: float | None = None
    ) -> R:
        if request.client != self.client_id:
            request = request.model_copy(update={"client": self.client_id})
        return call(
            self.session,
            self.keys.guidance_cmd(name, self.client_id),
            request,
            reply_model,
            timeout_s or self.timeout_s,
        )
