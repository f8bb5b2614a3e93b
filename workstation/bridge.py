"""The workstation's zenoh side: one session, a client of both services.

Subscriptions (robot state with its history, robot events, job progress; live frames while a
browser is connected) hand
their samples to a :class:`Sink` from zenoh's callback threads; the sink must only store and
schedule (the web server's sink uses ``loop.call_soon_threadsafe``), never call zenoh there.
Commands are blocking calls meant for worker threads: the robot's through
:class:`protocol.client.RobotClient`, the guidance service's through
:class:`protocol.client.GuidanceClient`, each with the connection's own client id.
"""

from __future__ import annotations

import logging
import threading
import time
from contextlib import ExitStack
from typing import Any, Protocol, TypeVar

import zenoh
from pydantic import BaseModel
from zenoh import ext as zext

from protocol.client import GuidanceClient, RobotClient
from protocol.keys import Keys
from protocol.messages import Request
from protocol.zenoh_config import ZenohSettings, open_session

log = logging.getLogger(__name__)

R = TypeVar("R", bound=BaseModel)


class Sink(Protocol):
    """Receives samples on zenoh's threads: store, schedule, return."""

    def on_state(self, payload: bytes) -> None: ...

    def on_event(self, payload: bytes) -> None: ...

    def on_progress(self, payload: bytes) -> None: ...

    def on_frame(self, payload: bytes, attachment: bytes, t_rx: float) -> None: ...


class Bridge:
    """Use as ``with Bridge(settings, system) as b: b.subscribe(sink)``."""

    def __init__(self, settings: ZenohSettings, system: str = "sim",
                 timeout_s: float = 5.0) -> None:
        self.settings = settings
        self.keys = Keys(system)
        self.system = system
        self.timeout_s = timeout_s
        self._stack = ExitStack()
        self.session: zenoh.Session | None = None
        self._sink: Sink | None = None
        self._frame_sub: Any = None
        self._frames_lock = threading.Lock()

    def __enter__(self) -> Bridge:
        try:
            self.session = self._stack.enter_context(open_session(self.settings))
        except BaseException:
            self._stack.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.frames(False)
        self._stack.close()
        self.session = None

    def subscribe(self, sink: Sink) -> None:
        s = self._session()
        st = zext.declare_advanced_subscriber(
            s, self.keys.robot_state, lambda sample: sink.on_state(sample.payload.to_bytes()),
            history=zext.HistoryConfig(detect_late_publishers=True, max_samples=1),
        )
        self._stack.callback(st.undeclare)
        ev = s.declare_subscriber(self.keys.robot_event,
                                  lambda sample: sink.on_event(sample.payload.to_bytes()))
        self._stack.callback(ev.undeclare)
        one = self.keys.job_progress("x")
        pattern = one[: -len("x/progress")] + "*/progress"
        pr = s.declare_subscriber(pattern,
                                  lambda sample: sink.on_progress(sample.payload.to_bytes()))
        self._stack.callback(pr.undeclare)
        self._sink = sink

    def frames(self, on: bool) -> None:
        """Subscribe to the live frames only while a browser watches: an idle workstation
        costs the guidance service nothing (each subscriber is a copy of every frame)."""
        with self._frames_lock:
            self._frames(on)

    def _frames(self, on: bool) -> None:
        if on and self._frame_sub is None and self._sink is not None:
            sink = self._sink

            def on_frame(sample: zenoh.Sample) -> None:
                t_rx = time.monotonic()
                att = sample.attachment
                if att is None:
                    return
                sink.on_frame(sample.payload.to_bytes(), att.to_bytes(), t_rx)

            self._frame_sub = self._session().declare_subscriber(self.keys.frame, on_frame)
        elif not on and self._frame_sub is not None:
            self._frame_sub.undeclare()
            self._frame_sub = None

    def _session(self) -> zenoh.Session:
        if self.session is None:
            raise RuntimeError("bridge is not open")
        return self.session

    # ------------------------------------------------------------------ commands (blocking)
    def robot(self, client_id: str) -> RobotClient:
        return RobotClient(self._session(), system=self.system, client_id=client_id,
                           timeout_s=self.timeout_s)

    def guidance(self, client_id: str, name: str, request: Request, reply_model: type[R],
                 timeout_s: float | None = None) -> R:
        client = GuidanceClient(self._session(), system=self.system, client_id=client_id,
                                timeout_s=max(self.timeout_s, 10.0))
        return client.call(name, request, reply_model, timeout_s)

    def presence(self, client_id: str) -> Any:
        """The dead-man token ``alive/<client_id>``: undeclare it and the services stop this
        client's motion and cancel its job."""
        return self.robot(client_id).declare_presence()
