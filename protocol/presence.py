"""The dead-man: who is still there. A client's :class:`Presence` holds its ``alive/<client
id>`` liveliness token and puts a liveness beat on the same key every :data:`BEAT_PERIOD_S`;
the services stop what a client commands when its token goes (crash, closed link: within the
zenoh lease) or when its beats stop for the dead-man timeout (a frozen process, a hung or cut
link: ``access.deadman_timeout_ms``, DESIGN.md safety 15, docs/security.md).

A token's disappearance is not by itself proof that its client is gone. Several sessions can
hold the same name: two processes of one identity, or the next CLI command of a user, whose
token can reach the service before the last command's token is seen to go (they come over
different links). :func:`watch_presence` therefore asks zenoh, away from its callback thread,
whether any session still holds the name, and reports the client gone only if none does or
the question fails (any doubt stops the robot).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable

import zenoh

log = logging.getLogger(__name__)

#: A client's beat period: 20 Hz, so a 200 ms dead-man timeout spans 4 beats.
BEAT_PERIOD_S = 0.05

GoneFn = Callable[[str, float], object]
"""``on_gone(client, gone_at)``: ``gone_at`` is the monotonic time the token was seen to go."""


def still_held(session: zenoh.Session, key: str, timeout_s: float = 0.5) -> bool:
    """Whether some session still holds the liveliness token ``key``. Raises what zenoh
    raises."""
    return any(r.ok is not None for r in session.liveliness().get(key, timeout=timeout_s))


def report_if_gone(
    session: zenoh.Session, key: str, who: str, gone_at: float, on_gone: GoneFn
) -> bool:
    """Call ``on_gone(who, gone_at)`` unless some session still holds ``key``; a failed
    question counts as gone. Returns whether it was called."""
    try:
        if still_held(session, key):
            log.info("%s: one session of %r went, another still holds the name", key, who)
            return False
    except Exception:  # the dead-man must act whatever failed
        log.exception("liveliness query for %s failed: treating %s as gone", key, who)
    on_gone(who, gone_at)
    return True


def watch_presence(
    session: zenoh.Session, prefix: str, on_gone: GoneFn, thread_name: str = "dead-man"
) -> zenoh.Subscriber:
    """Subscribe to ``<prefix>*`` liveliness tokens; when one goes, :func:`report_if_gone` in
    a thread of its own. Undeclare the returned subscriber to stop watching."""

    def on_sample(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            key = str(sample.key_expr)
            # no zenoh call from a zenoh callback: the query and the stop run in a thread
            threading.Thread(
                target=report_if_gone,
                args=(session, key, key[len(prefix):], time.monotonic(), on_gone),
                name=thread_name,
                daemon=True,
            ).start()

    return session.liveliness().declare_subscriber(prefix + "*", on_sample)


class Presence:
    """A client's presence: the liveliness token ``key`` and, from a thread of its own, a
    beat (an empty put) on the same key every ``period_s``, the first one at once. The beat
    thread only puts: it stalls only if the whole process does, which is what it reports.
    ``undeclare()`` (safe twice) stops both; the token's disappearance then tells the
    services at once, and the missing beats within their timeout."""

    def __init__(self, session: zenoh.Session, key: str, period_s: float = BEAT_PERIOD_S) -> None:
        self.key = key
        self.period_s = period_s
        self.beats = 0
        self._token = session.liveliness().declare_token(key)
        self._pub = session.declare_publisher(
            key, congestion_control=zenoh.CongestionControl.DROP, express=True
        )
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"beat {key}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                self._pub.put(b"")
                self.beats += 1
            except Exception:  # a closed session: the services see the silence
                log.exception("beat on %s failed", self.key)
                return
            next_t += self.period_s
            delay = next_t - time.monotonic()
            if delay < 0:  # late (the process stalled): beat on from now, no burst
                next_t = time.monotonic()
                delay = 0.0
            self._stop.wait(delay)

    def undeclare(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(timeout=2.0)
        for close in (self._pub.undeclare, self._token.undeclare):
            try:
                close()
            except Exception:  # the session may be closed already
                log.debug("undeclaring %s", self.key, exc_info=True)


class Listening:
    """The time a receiver was deaf: the stall rule that keeps a receiver from taking its own
    stall for the silence of what it listens to (a client's liveness beats, a drive's
    heartbeat).

    A receiver that stalls (its process starved of CPU, its interpreter held by one long call)
    hears nothing while it stalls, and what came meanwhile may still wait in its queue when it
    looks again: the silence it would measure is partly its own. The caller ticks this every
    ``tick_s``; a tick later than ``tick_s + stall_s`` after the previous one marks a stall,
    and the time from when that tick was due to when it came is deaf time. A source's silence
    is the time since it was last heard minus the deaf time in between
    (:meth:`silence`). So a silent source is still caught, at the latest, its timeout plus the
    receiver's deaf time after it was last heard, however often the receiver stalls (a
    receiver always late would otherwise never judge); a stall shorter than ``stall_s`` is
    not detected and counts as listening. Deaf time older than ``horizon_s`` is forgotten
    (a silence longer than that is judged on the wall clock: sooner, never later).
    :attr:`stalls` counts the stalls seen. ``tick`` and ``silence`` run on one thread."""

    def __init__(self, tick_s: float, stall_s: float = BEAT_PERIOD_S, horizon_s: float = 60.0):
        self.tick_s = tick_s
        self.stall_s = stall_s
        self.horizon_s = horizon_s
        self.stalls = 0
        self._tick: float | None = None
        self._deaf: deque[tuple[float, float]] = deque()

    def tick(self, now: float) -> None:
        if self._tick is not None and now - self._tick > self.tick_s + self.stall_s:
            self._deaf.append((self._tick + self.tick_s, now))
            self.stalls += 1
            while self._deaf[0][1] < now - self.horizon_s:
                self._deaf.popleft()
        self._tick = now

    def deaf(self, start: float, end: float) -> float:
        """The deaf time (s) within ``[start, end]``."""
        total = 0.0
        for a, b in reversed(self._deaf):  # in time order: stop at the first one before start
            if b <= start:
                break
            total += max(0.0, min(b, end) - max(a, start))
        return total

    def silence(self, last: float, now: float) -> float:
        """The silence (s) of a source last heard at ``last``: the time since, less the time
        the receiver was deaf."""
        return now - last - self.deaf(last, now)


class Beats:
    """Each client's last liveness beat and the dead-man's judgement of its silence (safety
    15), on the receiver's monotonic clock, less the receiver's own deaf time
    (:class:`Listening`): the caller ticks the judge every ``tick_s`` (or ticks the
    ``listening`` it shares). A frozen client is stopped within ``timeout_s`` of its last
    beat plus the time the receiver was stalled meanwhile.

    ``beat`` runs on zenoh's thread (one dict store); ``tick`` and ``silent_for`` on the
    caller's."""

    def __init__(
        self,
        timeout_s: float,
        tick_s: float,
        stall_s: float = BEAT_PERIOD_S,
        listening: Listening | None = None,
    ) -> None:
        self.timeout_s = timeout_s
        self.listening = Listening(tick_s, stall_s) if listening is None else listening
        self._last: dict[str, float] = {}

    @property
    def stalls(self) -> int:
        return self.listening.stalls

    def beat(self, client: str, at: float | None = None) -> None:
        self._last[client] = time.monotonic() if at is None else at

    def last(self, client: str) -> float | None:
        return self._last.get(client)

    def forget(self, client: str, gone_at: float) -> None:
        """``client``'s session went at ``gone_at``: forget its beats unless a later session of
        that name beat since."""
        if self._last.get(client, gone_at) <= gone_at:
            self._last.pop(client, None)

    def tick(self, now: float) -> None:
        self.listening.tick(now)

    def silent_for(self, client: str, since: float, now: float) -> float | None:
        """How long ``client`` has been silent (s), if that is over the timeout and it was
        beating at ``since`` (when what it commands started); None otherwise. A client that
        never beat, or whose last beat was already older than the timeout at ``since`` (a
        later session of that name without presence), is left to its liveliness token."""
        last = self._last.get(client)
        if last is None or last < since - self.timeout_s:
            return None
        if now - last <= self.timeout_s:  # the common case, judged without the deaf time
            return None
        return now - last if self.listening.silence(last, now) > self.timeout_s else None


def watch_beats(
    session: zenoh.Session, prefix: str, on_beat: Callable[[str], object]
) -> zenoh.Subscriber:
    """Subscribe to the beats under ``<prefix>*``; ``on_beat(client)`` runs on zenoh's thread
    and must only record the time."""
    n = len(prefix)

    def on_sample(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            on_beat(str(sample.key_expr)[n:])

    return session.declare_subscriber(prefix + "*", on_sample)


__all__ = [
    "BEAT_PERIOD_S",
    "Beats",
    "GoneFn",
    "Listening",
    "Presence",
    "report_if_gone",
    "still_held",
    "watch_beats",
    "watch_presence",
]
