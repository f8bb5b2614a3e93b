"""Serve commands as zenoh queryables, one key and one worker thread per command.

A command ``<base>`` (e.g. ``.../robot/cmd/move_joints``) is served on ``<base>/*``: the caller
queries ``<base>/<its name>`` (protocol/keys.py). The worker reads that name with
:func:`caller_of` and it replaces the request's own ``client`` field, so handlers, the audit log,
watchdogs and the dead-man all see the name in the key, the one the ACL has authenticated
under access control (docs/security.md). A request whose ``client`` field names someone else is
refused, so a confused client notices.

The zenoh callback only puts the query in a queue (never call zenoh from a zenoh callback); the
worker decodes the request, runs the handler and replies on the query's own key (an ACL allows
a reply only there). A slow command therefore never delays another one: ``stop`` has its own
lane and is answered while ``home`` is still running. A query whose key is not exactly one
plain name below the command (a wildcard selector such as ``robot/cmd/*/*``) gets an error
reply and runs nothing.

Requests are decoded with the service's :class:`~protocol.limits.RequestLimits` (``limits``),
so each model's configuration-dependent bounds are checked before the handler runs (DESIGN.md
safety 16). A handler that starts something (a motion) may give an ``undo``: if its reply,
already built and encoded, cannot be sent, ``undo(reply)`` cancels what it started.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeAlias

import zenoh
from pydantic import BaseModel

from protocol.codec import decode, encode, encoding_of
from protocol.errors import (
    BusyError,
    InternalError,
    InvalidArgumentError,
    NotFoundError,
    TrusbotError,
)
from protocol.keys import caller_of, is_wildcard
from protocol.limits import RequestLimits
from protocol.messages import ErrorReply

log = logging.getLogger(__name__)

QUEUE_DEPTH = 32
_Queries: TypeAlias = "queue.Queue[zenoh.Query | None]"
"""A worker's queries; ``None`` tells it to end (its thread blocks on the queue, no polling:
twelve workers waking ten times a second cost a tenth of the hil guest's CPU)."""
_CACHE = 256


@dataclass(frozen=True)
class Encoded:
    """A reply already encoded by the handler (e.g. a cached state snapshot)."""

    data: bytes
    encoding: str


@dataclass(frozen=True)
class Command:
    """One command: its base key (served on ``key/*``), request model and handler
    ``fn(request) -> reply model``; ``request.client`` is the caller's name from the key."""

    key: str
    request_model: type[BaseModel]
    fn: Callable[[Any], BaseModel | Encoded]
    undo: Callable[[BaseModel | Encoded], None] | None = None
    """Cancels what ``fn`` started when its reply could not be sent."""
    queue_depth: int = QUEUE_DEPTH
    """Queries waiting beyond this get ``busy`` at once."""
    polled: bool = False
    """A cheap read-only command that many clients poll (``state``): its queries wait in a
    zenoh ring channel of ``queue_depth`` (FIFO; the oldest is dropped, unanswered, beyond
    that) read by the worker, instead of passing through a Python callback on zenoh's
    thread: a third of the service's CPU per query and no GIL taken on zenoh's threads."""


class CommandServer:
    """Declares one queryable per command; ``close()`` undeclares them and joins the workers."""

    def __init__(
        self,
        session: zenoh.Session,
        commands: list[Command],
        on_error: Callable[[str, TrusbotError], None] | None = None,
        limits: RequestLimits | None = None,
    ) -> None:
        self._session = session
        self._on_error = on_error
        self._limits = limits
        self._stop = threading.Event()
        self._queryables: list[zenoh.Queryable[Any]] = []
        self._threads: list[threading.Thread] = []
        self._busy_q: _Queries = queue.Queue()
        self._queues: list[_Queries] = [self._busy_q]
        self._decoded: dict[tuple[str, bytes | None, str], BaseModel] = {}
        self.arrivals: dict[str, float] = {}
        """Wall time at which the last query for each key arrived (for latency measurements)."""
        for cmd in commands:
            name = f"cmd-{cmd.key.rsplit('/', 1)[-1]}"
            if cmd.polled:
                qa = session.declare_queryable(
                    cmd.key + "/*", zenoh.handlers.RingChannel(cmd.queue_depth), complete=True)
                self._queryables.append(qa)
                t = threading.Thread(target=self._serve_channel, args=(cmd, qa.handler),
                                     name=name, daemon=True)
                t.start()
                self._threads.append(t)
                continue
            q: _Queries = queue.Queue(maxsize=cmd.queue_depth)
            self._queues.append(q)
            self._queryables.append(
                session.declare_queryable(cmd.key + "/*", self._enqueue(q), complete=True)
            )
            t = threading.Thread(
                target=self._serve,
                args=(cmd, q),
                name=name,
                daemon=True,
            )
            t.start()
            self._threads.append(t)
        t = threading.Thread(target=self._reject_busy, name="cmd-busy", daemon=True)
        t.start()
        self._threads.append(t)

    def add_catch_all(self, pattern: str, known: set[str]) -> None:
        """Answer queries on ``pattern`` (e.g. ``.../robot/cmd/**``) that name no known command
        with NOT_FOUND; ``<known base>/<user>`` is left to that command's own queryable."""
        prefix = pattern.removesuffix("/**") + "/"

        def serve(query: zenoh.Query) -> None:
            key = str(query.key_expr)
            if any(caller_of(key, base) is not None for base in known):
                return
            if key in known:
                err: TrusbotError = InvalidArgumentError(
                    f"{key!r} names no caller: command keys are <command>/<your name> "
                    "(protocol/keys.py)",
                    {"field": "key_expr", "selector": key},
                )
            elif is_wildcard(key):
                err = InvalidArgumentError(
                    f"selector {key!r} is a wildcard; commands answer only their exact key",
                    {"field": "key_expr", "selector": key},
                )
            else:
                names = ", ".join(sorted(k.rsplit("/", 1)[-1] for k in known))
                # the command is the chunk after .../cmd/ (the last one is the caller's name)
                command = key[len(prefix):].split("/", 1)[0] if key.startswith(prefix) else key
                err = NotFoundError(
                    f"unknown command {command!r}; commands are: {names}",
                    {"field": "key_expr", "selector": key, "command": command},
                )
            if self._on_error is not None:
                self._on_error(key, err)
            self._reply_error(query, err)

        q: _Queries = queue.Queue(maxsize=QUEUE_DEPTH)
        self._queues.append(q)
        enqueue = self._enqueue(q)
        names = {k[len(prefix):] for k in known if k.startswith(prefix)}

        def unknown_only(query: zenoh.Query) -> None:
            # This queryable also receives every known command's query (a session hands a
            # query to each of its matching queryables): let those go here, on zenoh's thread,
            # for the price of a split, instead of queueing them for a worker. (Under 20 state
            # pollers this thread's share of the GIL was the size of the state worker's.)
            key = str(query.key_expr)
            name, _, _user = key[len(prefix):].partition("/") if key.startswith(prefix) else (
                "", "", "")
            if name in names and caller_of(key, prefix + name) is not None:
                return
            enqueue(query)

        self._queryables.append(self._session.declare_queryable(pattern, unknown_only))
        t = threading.Thread(target=self._drain, args=(q, serve), name="cmd-unknown", daemon=True)
        t.start()
        self._threads.append(t)

    def _drain(self, q: _Queries, serve: Callable[[zenoh.Query], None]) -> None:
        while (query := q.get()) is not None:
            with query:
                serve(query)

    def _enqueue(self, q: _Queries) -> Callable[[zenoh.Query], None]:
        def put(query: zenoh.Query) -> None:
            self.arrivals[str(query.key_expr)] = time.time()
            try:
                q.put_nowait(query)
            except queue.Full:
                self._busy_q.put(query)

        return put

    @staticmethod
    def _reply_error(query: zenoh.Query, err: TrusbotError) -> None:
        body = ErrorReply(code=err.code, message=err.message, details=_jsonable(err.details))
        query.reply_err(encode(body), encoding=encoding_of(ErrorReply))

    def _reject_busy(self) -> None:
        while (query := self._busy_q.get()) is not None:
            with query:
                self._reply_error(query, BusyError("command queue full, try again"))

    def _serve(self, cmd: Command, q: _Queries) -> None:
        while (query := q.get()) is not None:
            with query:
                self._answer(cmd, query)

    def _request(self, cmd: Command, payload: bytes | None, user: str) -> BaseModel:
        """The decoded request as sent by ``user``. A ``polled`` command's pollers send the
        same few bytes again and again: their requests (frozen models) are kept, up to
        ``_CACHE`` of them, so a poll is not parsed anew."""
        if not cmd.polled:
            return _as_caller(decode(payload, cmd.request_model, limits=self._limits), user)
        key = (cmd.key, payload, user)
        hit = self._decoded.get(key)
        if hit is None:
            hit = _as_caller(decode(payload, cmd.request_model, limits=self._limits), user)
            if len(self._decoded) >= _CACHE:
                self._decoded.clear()
            self._decoded[key] = hit
        return hit

    def _serve_channel(self, cmd: Command, handler: Any) -> None:
        """The worker of a ``polled`` command: until its queryable is undeclared."""
        while True:
            try:
                query = handler.recv()
            except zenoh.ZError:  # the channel closed: undeclared
                return
            with query:
                self._answer(cmd, query)

    def _answer(self, cmd: Command, query: zenoh.Query) -> None:
        selector = str(query.key_expr)
        try:
            user = caller_of(selector, cmd.key)
            if user is None:
                raise InvalidArgumentError(
                    f"selector {selector!r} is not {cmd.key!r}/<caller name>; "
                    "commands answer only their exact key, wildcards are refused",
                    {"field": "key_expr", "selector": selector},
                )
            payload = query.payload.to_bytes() if query.payload is not None else None
            request = self._request(cmd, payload, user)
            reply = cmd.fn(request)
        except TrusbotError as err:
            if self._on_error is not None:
                self._on_error(selector, err)
            self._reply_error(query, err)
            return
        except Exception as exc:
            log.exception("command %s failed", cmd.key)
            internal = InternalError(f"{type(exc).__name__}: {exc}")
            if self._on_error is not None:
                self._on_error(selector, internal)
            self._reply_error(query, internal)
            return
        try:
            if isinstance(reply, Encoded):  # on the query's own key, already parsed
                query.reply(query.key_expr, reply.data, encoding=reply.encoding)
            else:
                query.reply(query.key_expr, encode(reply), encoding=encoding_of(reply))
        except Exception:
            log.exception("reply to %s could not be sent", selector)
            if cmd.undo is not None:
                cmd.undo(reply)

    def close(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        for qa in self._queryables:
            qa.undeclare()
        for q in self._queues:
            try:
                q.put(None, timeout=2.0)  # after what is queued: those are still answered
            except queue.Full:
                log.warning("a command worker did not drain its queue in 2 s")
        for t in self._threads:
            t.join(timeout=2.0)

    def __enter__(self) -> CommandServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _as_caller(request: BaseModel, user: str) -> BaseModel:
    """The request as sent by ``user`` (the key's name). A ``client`` field left at its default
    takes that name; one that names someone else is refused."""
    claimed = getattr(request, "client", None)
    if claimed is None:
        return request
    if claimed not in (user, "anonymous"):
        raise InvalidArgumentError(
            f"field 'client': {claimed!r} differs from the caller {user!r} named in the key",
            {"field": "client", "client": claimed, "caller": user},
        )
    return request if claimed == user else request.model_copy(update={"client": user})


def _jsonable(details: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in details.items():
        out[k] = v if isinstance(v, str | int | float | bool | list | dict | None) else repr(v)
    return out
