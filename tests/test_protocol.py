"""The wire contract: codec errors name the field; keys refuse wildcards and bad chunks."""

from __future__ import annotations

import pytest

from protocol.codec import MAX_PAYLOAD_BYTES, decode, encode, encoding_of
from protocol.errors import ErrorCode, InvalidArgumentError, OutOfLimitsError, error_for
from protocol.keys import ROBOT_COMMANDS, Keys, caller_of, is_wildcard
from protocol.messages import (
    REQUEST_MODELS,
    EmptyRequest,
    MoveJointsRequest,
    SetInterlockRequest,
)


@pytest.mark.parametrize(
    ("payload", "field"),
    [
        (b'{"q": [NaN, 0, 0, 0]}', "q.0"),
        (b'{"q": [Infinity, 0, 0, 0]}', "q.0"),
        (b'{"q": [1e400, 0, 0, 0]}', "q.0"),
        (b'{"q": ["1", 0, 0, 0]}', "q.0"),
        (b'{"q": [0, 0, 0, 0], "extra": 1}', "extra"),
        (b'{"q": [0, 0, 0, 0], "speed_scale": 2}', "speed_scale"),
        (b'{"q": [0, 0, 0, 0], "client": "a/b"}', "client"),
        (b"{}", "q"),
    ],
)
def test_bad_move_requests_name_the_field(payload: bytes, field: str) -> None:
    with pytest.raises(InvalidArgumentError) as ei:
        decode(payload, MoveJointsRequest)
    assert field in ei.value.details["fields"]
    assert f"'{field}'" in ei.value.message


@pytest.mark.parametrize("payload", [b"{", b"\xff\xfe", b"[1, 2]", b"null", b'"x"'])
def test_malformed_json_is_invalid_argument(payload: bytes) -> None:
    with pytest.raises(InvalidArgumentError):
        decode(payload, EmptyRequest)


def test_huge_payload_refused_before_parsing() -> None:
    with pytest.raises(InvalidArgumentError, match="exceeds the limit"):
        decode(b" " * (MAX_PAYLOAD_BYTES + 1), EmptyRequest)


def test_bool_is_not_coerced_from_string() -> None:
    with pytest.raises(InvalidArgumentError, match="needle_inserted"):
        decode(b'{"needle_inserted": "yes"}', SetInterlockRequest)


def test_round_trip_and_encoding() -> None:
    req = MoveJointsRequest(client="ws1", q=[0.1, -0.2, 0.3, 12.5], speed_scale=0.5)
    assert decode(encode(req), MoveJointsRequest) == req
    assert encoding_of(req) == "application/json;trusbot.v1.MoveJointsRequest"
    assert decode(None, EmptyRequest) == EmptyRequest()


def test_keys() -> None:
    k = Keys("lab1")
    assert k.robot_cmd("stop", "ws1") == "trusbot/v1/lab1/robot/cmd/stop/ws1"
    assert k.robot_cmd_base("stop") == "trusbot/v1/lab1/robot/cmd/stop"
    assert k.guidance_cmd("scan", "ws1") == "trusbot/v1/lab1/guidance/cmd/scan/ws1"
    assert k.robot_state == "trusbot/v1/lab1/robot/state"
    assert k.job_progress("j7") == "trusbot/v1/lab1/guidance/job/j7/progress"
    assert k.sim("drive", "3") == "trusbot/v1/lab1/sim/drive/3"
    for bad in ("*", "**", "a/b", "", "$*"):
        with pytest.raises(ValueError, match="not a valid key chunk"):
            k.robot_cmd(bad, "ws1")
        with pytest.raises(ValueError, match="not a valid key chunk"):
            k.robot_cmd("stop", bad)
    with pytest.raises(ValueError, match="system"):
        Keys("a*")
    assert is_wildcard("trusbot/v1/sim/robot/cmd/*")
    assert not is_wildcard(k.robot_cmd("stop", "ws1"))


def test_caller_of_reads_one_plain_chunk() -> None:
    base = Keys("lab1").robot_cmd_base("stop")
    assert caller_of(f"{base}/ws1", base) == "ws1"
    for bad in (base, f"{base}/", f"{base}/*", f"{base}/**", f"{base}/a/b", f"{base}x/ws1",
                f"{base}/$*"):
        assert caller_of(bad, base) is None, bad


def test_error_for_maps_codes_to_classes() -> None:
    err = error_for(ErrorCode.OUT_OF_LIMITS, "too far", {"joint": "rx"})
    assert isinstance(err, OutOfLimitsError)
    assert err.code is ErrorCode.OUT_OF_LIMITS
    assert err.details == {"joint": "rx"}
    assert str(err) == "out_of_limits: too far"


def test_every_robot_command_has_its_request_model() -> None:
    assert set(REQUEST_MODELS) == set(ROBOT_COMMANDS)


def test_an_accepted_motion_always_names_its_move() -> None:
    """home/move replies are ``MoveAccepted``: a reply without a move id or with an infinite
    duration is a protocol error at the client, never a None to assert on."""
    from protocol.messages import CommandReply, Interlocks, MoveAccepted, RobotMode, RobotState

    state = RobotState(system="sim", seq=1, mono_time=1.0, wall_time=1.0,
                       mode=RobotMode.MOVING, homed=True, joints=[], interlocks=Interlocks(),
                       faults=[], loop_rate_hz=100.0, loop_overruns=0)
    ok = MoveAccepted(command="home", message="", state=state, move_id=3, duration_s=1.5)
    assert decode(encode(ok), MoveAccepted).move_id == 3
    assert encoding_of(ok).endswith("trusbot.v1.MoveAccepted")
    no_id = encode(CommandReply(command="home", message="", state=state, duration_s=1.5))
    with pytest.raises(InvalidArgumentError, match="move_id"):
        decode(no_id, MoveAccepted)
    inf = encode(ok).replace(b'"duration_s":1.5', b'"duration_s":1e400')
    with pytest.raises(InvalidArgumentError, match="duration_s"):
        decode(inf, MoveAccepted)
