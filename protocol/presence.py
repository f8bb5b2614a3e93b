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
import math
import threading
import time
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


class Beats:
    """Each client's last liveness beat and the dead-man's judgement of its silence (safety
    15), on the receiver's monotonic clock.

    A receiver that stalls (its process starved of CPU, its interpreter held by one long call)
    hears no beats while it stalls, and the beats that came meanwhile may still wait in its
    queue when it looks again: the silence it would measure is its own. So silence is counted
    only over the time the receiver was listening: the caller ticks the judge every
    ``tick_s``; a tick later than ``tick_s + stall_s`` after the previous one marks a stall,
    and the silence of every client then counts from the end of the stall. A frozen client is
    still stopped within ``timeout_s`` of the receiver's listening again; a stall shorter than
    ``stall_s`` is not detected and delays at most by its length.

    ``beat`` runs on zenoh's thread (one dict store); ``tick`` and ``silent_for`` on the
    caller's."""

    def __init__(self, timeout_s: float, tick_s: float, stall_s: float = BEAT_PERIOD_S) -> None:
        self.timeout_s = timeout_s
        self.tick_s = tick_s
        self.stall_s = stall_s
        self.stalls = 0
        self._last: dict[str, float] = {}
        self._tick: float | None = None
        self._listening_since = -math.inf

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
        if self._tick is not None and now - self._tick > self.tick_s + self.stall_s:
            self._listening_since = now
            self.stalls += 1
        self._tick = now

    def silent_for(self, client: str, since: float, now: float) -> float | None:
        """How long ``client`` has been silent (s), if that is over the timeout and it was
        beating at ``since`` (when what it commands started); None otherwise. A client that
        never beat, or whose last beat was already older than the timeout at ``since`` (a
        later session of that name without presence), is left to its liveliness token."""
        last = self._last.get(client)
        if last is None or last < since - self.timeout_s:
            return None
        heard = max(last, self._listening_since)
        return now - last if now - heard > self.timeout_s else None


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
    "Presence",
    "report_if_gone",
    "still_held",
    "watch_beats",
    "watch_presence",
]
