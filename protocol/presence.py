"""The services' side of the dead-man: who is still there (``alive/<client id>`` liveliness
tokens, DESIGN.md and docs/security.md).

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
from collections.abc import Callable

import zenoh

log = logging.getLogger(__name__)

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


__all__ = ["GoneFn", "report_if_gone", "still_held", "watch_presence"]
