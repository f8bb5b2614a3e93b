"""protocol/presence.py on real zenoh sessions over loopback: a name is gone only when no
session holds its token, and a question that fails counts as gone (any doubt stops)."""

from __future__ import annotations

import time

from protocol.presence import report_if_gone, still_held, watch_presence
from protocol.zenoh_config import ZenohSettings, open_session
from tests.ports import free_port
from tests.robot_rig import wait_for

KEY = "trusbot/test/alive/ws1"


def test_gone_only_when_no_session_holds_the_name() -> None:
    port = free_port()
    gone: list[tuple[str, float]] = []
    with (
        open_session(ZenohSettings(listen=[f"tcp/127.0.0.1:{port}"])) as service,
        open_session(ZenohSettings(connect=[f"tcp/127.0.0.1:{port}"])) as a,
        open_session(ZenohSettings(connect=[f"tcp/127.0.0.1:{port}"])) as b,
    ):
        sub = watch_presence(service, "trusbot/test/alive/", lambda w, t: gone.append((w, t)))
        ta = a.liveliness().declare_token(KEY)
        tb = b.liveliness().declare_token(KEY)
        wait_for(lambda: still_held(service, KEY), timeout_s=3.0, what="token seen")
        t0 = time.monotonic()
        # what a late DELETE of a's token would find: b still holds the name
        assert report_if_gone(service, KEY, "ws1", t0, lambda w, t: gone.append((w, t))) is False
        ta.undeclare()
        time.sleep(0.5)
        assert gone == []
        tb.undeclare()
        wait_for(lambda: bool(gone), timeout_s=3.0, what="ws1 reported gone")
        assert gone[0][0] == "ws1" and gone[0][1] >= t0
        assert not still_held(service, KEY)
        sub.undeclare()


def test_a_failed_question_counts_as_gone() -> None:
    gone: list[str] = []
    with open_session(ZenohSettings(listen=[f"tcp/127.0.0.1:{free_port()}"])) as s:
        pass  # closed: every question on it fails
    assert report_if_gone(s, KEY, "ws1", time.monotonic(), lambda w, _t: gone.append(w))
    assert gone == ["ws1"]
