"""Hostile input (hypothesis) against the real robot service with simulated drives, the serial
frame decoder and the CAN side of a running controller.

Every command key gets arbitrary JSON, wrong types, huge numbers, NaN/Infinity, huge payloads and
random bytes: each query gets exactly one error reply (``state`` may answer normally), nothing
moves (no RPDO target other than the hold position), the robot stays ENABLED, no thread leaks
(conftest) and the service keeps answering. Payloads that happen to be valid requests are skipped:
they are commands, not hostile input.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest
from hypothesis import HealthCheck, Phase, assume, given, settings
from hypothesis import strategies as st

from drivers.serial.codec import Frame, FrameDecoder, encode_frame
from protocol.client import call
from protocol.codec import decode
from protocol.errors import TrusbotError
from protocol.keys import GUIDANCE_COMMANDS, ROBOT_COMMANDS, Keys
from protocol.messages import (
    REQUEST_MODELS,
    CommandReply,
    EmptyRequest,
    ErrorReply,
    FrameReply,
    JobRequest,
    JobsReply,
    RobotMode,
)
from tests.robot_rig import Rig, rpdo_frames, wait_for
from tests.service_rig import ServiceRig, no_new_targets
from tests.stack_rig import StackRig

KEYS = Keys("sim")
ME = "ws1"  # the rig's client, which commands the robot: only validation stands in the way
MODELS = REQUEST_MODELS  # the robot service's request model of each command
FIELDS = ("client", "q", "T_R_P", "speed_scale", "watchdog_s", "needle_inserted", "reason",
          "for_client", "turbo")
# the guidance requests' fields (a payload built from them gets past the JSON layer)
GUIDANCE_FIELDS = ("client", "kind", "start", "stop", "step", "spacing_mm", "target_R_mm",
                   "job_id", "action", "id", "n_poses", "scene", "volume", "mode", "sweep_deg")
HYPO = settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    database=None,
)

json_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=False, allow_infinity=False),
    st.text(max_size=40),
)
json_values = st.recursive(
    json_scalars,
    lambda inner: (
        st.lists(inner, max_size=6) | st.dictionaries(st.text(max_size=8), inner, max_size=5)
    ),
    max_leaves=20,
)
# numbers json.dumps cannot write but a hostile peer can: NaN, Infinity, 1e999, -0
bad_numbers = st.sampled_from(["NaN", "Infinity", "-Infinity", "1e999", "-1e999", "-0", "1e-999"])
field_values = st.one_of(
    json_values,
    st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=6),
    st.lists(st.lists(st.floats(allow_nan=True), max_size=5), max_size=5),
)


@st.composite
def request_like(draw: st.DrawFn, fields: tuple[str, ...] = FIELDS) -> bytes:
    """A JSON object with the requests' field names and hostile values."""
    keys = draw(st.lists(st.sampled_from(fields), min_size=1, max_size=4, unique=True))
    parts = []
    for k in keys:
        if draw(st.booleans()):
            value = draw(bad_numbers)
            if k in ("q", "T_R_P", "target_R_mm") and draw(st.booleans()):
                value = f"[{value}, 0, 0, 0]"
        else:
            value = json.dumps(draw(field_values), allow_nan=True)
        parts.append(f"{json.dumps(k)}: {value}")
    return ("{" + ", ".join(parts) + "}").encode()


hostile_payloads = st.one_of(
    st.binary(max_size=300),
    json_values.map(lambda v: json.dumps(v).encode()),
    request_like(),
    st.text(max_size=200).map(lambda s: s.encode("utf-8", "surrogatepass")),
)
guidance_payloads = st.one_of(
    st.binary(max_size=300),
    json_values.map(lambda v: json.dumps(v).encode()),
    request_like(GUIDANCE_FIELDS),
)


def _valid(name: str, payload: bytes) -> bool:
    try:
        decode(payload, MODELS[name])
    except TrusbotError:
        return False
    return True


def _assert_held(rig: ServiceRig, t0: float) -> None:
    no_new_targets(rig, t0)
    ctrl = rig.service.controller
    assert ctrl is not None and ctrl.mode is RobotMode.ENABLED, ctrl.mode


def _check_reply(rig: ServiceRig, name: str, payload: bytes) -> None:
    replies = rig.raw(KEYS.robot_cmd(name, ME), payload)
    assert len(replies) == 1, (name, payload[:80], len(replies))
    reply = replies[0]
    if reply.err is not None:
        err = decode(reply.err.payload.to_bytes(), ErrorReply)
        assert err.message, (name, payload[:80])
    else:
        assert name == "state", f"{name} accepted hostile payload {payload[:80]!r}"
        assert reply.ok is not None
        decode(reply.ok.payload.to_bytes(), CommandReply)


HUGE: list[bytes] = [
    b"a" * (1 << 20),
    b"[" * 100_000 + b"]" * 100_000,  # deep nesting
    json.dumps({"q": [1e308] * 200_000}).encode(),
    b'{"client": "' + b"x" * (1 << 20) + b'"}',
    b'{"q": [0, 0, 0, 0], "watchdog_s": ' + b"9" * 5000 + b"}",
    b"\x00" * (1 << 21),
]


@pytest.fixture(scope="class")
def ready(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServiceRig]:
    """One robot service for the door tests of :class:`TestRobotServiceDoor`, enabled and
    homed by ws1 (its start-up and homing were 3 s of each of 24 tests; class-scoped, so it
    stops before the module's other tests run). Each test checks that nothing moved since it
    began and that the robot is still ENABLED, so a payload that moved it fails its own test.

    500 ms heartbeats (loss after 1.5 s): hypothesis draws payloads in this process, holding
    the GIL for up to 0.4 s at a time on a busy 2-core machine (CI failed on a 421 ms gap at
    100 ms periods). These tests are about the door; heartbeat loss is
    tests/test_robot_safety.py's, at 100 ms."""
    rig = ServiceRig(f"hostile{os.getpid()}", tmp_path_factory.mktemp("hostile"),
                     drive__heartbeat_ms=500, drive__master_timeout_ms=2000)
    try:
        rig.wait_started()
        rig.enable_home()
        yield rig
    finally:
        rig.close()


class TestRobotServiceDoor:
    """Every robot command key, on one service shared by these tests."""

    @pytest.mark.parametrize("name", ROBOT_COMMANDS)
    def test_hostile_payloads_get_errors_and_move_nothing(
        self, ready: ServiceRig, name: str
    ) -> None:
        t0 = time.monotonic()
        tried = 0

        @HYPO
        @given(payload=hostile_payloads)
        def run(payload: bytes) -> None:
            nonlocal tried
            assume(name == "state" or not _valid(name, payload))
            tried += 1
            _check_reply(ready, name, payload)
            ctrl = ready.service.controller
            assert ctrl is not None
            assert ctrl.mode is RobotMode.ENABLED, [f.message for f in ctrl.state().faults]

        run()
        assert tried >= 10
        time.sleep(0.15)
        _assert_held(ready, t0)
        assert ready.client.state().mode is RobotMode.ENABLED  # still answering

    @pytest.mark.parametrize("name", ["move_joints", "move_pose", "home", "stop", "state"])
    def test_huge_payloads_refused(self, ready: ServiceRig, name: str) -> None:
        t0 = time.monotonic()
        for payload in HUGE:
            key = KEYS.robot_cmd(name, ME)
            replies = list(ready.session.get(key, payload=payload, timeout=10.0))
            assert len(replies) == 1 and replies[0].err is not None, (name, len(payload))
        _assert_held(ready, t0)
        assert ready.client.state().mode is RobotMode.ENABLED


@pytest.fixture
def stack(channel: str, tmp_path: Path) -> Iterator[StackRig]:
    """The whole stack (guidance service included), enabled and homed by ws1."""
    with StackRig(channel, tmp_path) as rig:
        rig.enable_home()
        yield rig


def _guidance_commands(rig: StackRig) -> dict[str, type[Any]]:
    """Every command the guidance service serves, with its request model (from the service
    itself, so a command added later is covered too)."""
    return {c.key.rsplit("/", 1)[-1]: c.request_model for c in rig.guidance._commands()}


@pytest.mark.slow  # the whole stack
def test_hostile_payloads_to_every_guidance_command(stack: StackRig) -> None:
    """Each guidance command gets hostile payloads: every one gets exactly one error reply (or,
    for the read-only ``frame``/``jobs``/``calibration``, possibly a normal one), no job starts,
    the robot does not move, and the service keeps answering."""
    read_only = {"frame", "jobs", "calibration"}
    commands = _guidance_commands(stack)
    assert set(GUIDANCE_COMMANDS) - {"calibrate_handeye"} <= set(commands)
    before = stack.robot.state()
    tried: dict[str, int] = dict.fromkeys(commands, 0)

    def sweep(name: str, model: type[Any]) -> None:
        key = KEYS.guidance_cmd(name, ME)

        @HYPO
        @given(payload=guidance_payloads)
        def run(payload: bytes) -> None:
            if name not in read_only:
                try:
                    decode(payload, model)
                except TrusbotError:
                    pass
                else:
                    assume(False)  # a valid request is a command, not hostile input
            tried[name] += 1
            replies = list(stack.session.get(key, payload=payload, timeout=10.0))
            assert len(replies) == 1, (name, payload[:80], len(replies))
            if replies[0].err is not None:
                err = decode(replies[0].err.payload.to_bytes(), ErrorReply)
                assert err.message, (name, payload[:80])
            else:
                assert name in read_only, f"{name} accepted hostile payload {payload[:80]!r}"

        run()

    for name, model in sorted(commands.items()):
        sweep(name, model)
    assert all(n >= 10 for n in tried.values()), tried
    jobs = call(stack.session, KEYS.guidance_cmd("jobs", ME), JobRequest(), JobsReply, 5.0).jobs
    assert jobs == []
    after = stack.robot.state()
    assert after.mode is RobotMode.ENABLED and after.last_motion == before.last_motion
    assert after.commander == "ws1"
    frame = call(stack.session, KEYS.guidance_cmd("frame", ME), EmptyRequest(), FrameReply, 5.0)
    assert frame.info.width > 0  # still answering


# ---------------------------------------------------------------------------------------------
# serial frame decoder


@settings(max_examples=300, deadline=None, database=None)
@given(data=st.binary(max_size=2000), cuts=st.lists(st.integers(0, 2000), max_size=20))
def test_serial_decoder_never_raises_and_is_chunking_invariant(
    data: bytes, cuts: list[int]
) -> None:
    whole = FrameDecoder()
    frames_whole = whole.feed(data)
    split = FrameDecoder()
    frames_split: list[Frame] = []
    last = 0
    for c in sorted(c for c in cuts if c <= len(data)):
        frames_split += split.feed(data[last:c])
        last = c
    frames_split += split.feed(data[last:])
    assert frames_whole == frames_split
    assert whole.stats == split.stats
    for f in frames_whole:  # whatever passed the CRC re-encodes to a frame that decodes alike
        assert FrameDecoder().feed(encode_frame(f.opcode, f.data)) == [f]
    whole.flush()


@settings(max_examples=200, deadline=None, database=None)
@given(
    garbage=st.binary(max_size=200),
    opcode=st.integers(0, 255),
    words=st.binary(max_size=40).filter(lambda b: len(b) % 2 == 0),
)
def test_serial_decoder_resyncs_after_garbage(garbage: bytes, opcode: int, words: bytes) -> None:
    dec = FrameDecoder()
    dec.feed(garbage)
    dec.flush()  # the transport's inter-frame timeout
    frame = encode_frame(opcode, words)
    assert dec.feed(frame) == [Frame(opcode, words)]


# ---------------------------------------------------------------------------------------------
# CAN frames on the virtual bus to a running controller


@pytest.fixture
def homed(channel: str, tmp_path: Path) -> Iterator[Rig]:
    rig = Rig(channel, tmp_path)
    try:
        rig.enable_and_home()
        yield rig
    finally:
        rig.close()


def _drive_ids(rig: Rig) -> set[int]:
    ids: set[int] = {0x000, 0x080, 0x100}  # NMT, SYNC, TIME: the master's own
    for node in (j.node_id for j in rig.config.joints):
        for base in (
            0x080,
            0x180,
            0x200,
            0x280,
            0x300,
            0x380,
            0x400,
            0x480,
            0x500,
            0x580,
            0x600,
            0x700,
        ):
            ids.add(base + node)
    master = rig.config.can.master_node_id
    ids.update({0x700 + master, 0x580 + master, 0x600 + master, 0x080 + master})
    return ids


def _held(rig: Rig, t0: float) -> None:
    rig.recorder.flush()
    frames = rig.recorder.since(t0)
    for ax in rig.c.axes:
        targets = {tgt for _, _, tgt in rpdo_frames(frames, ax.drive.node_id)}
        assert targets <= {ax.drive.target_counts}, f"{ax.name}: targets {targets}"


def test_random_can_frames_on_foreign_ids_change_nothing(homed: Rig) -> None:
    owned = _drive_ids(homed)
    t0 = time.monotonic()

    @settings(
        max_examples=150,
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.function_scoped_fixture],
    )
    @given(
        cob=st.integers(0, 0x7FF).filter(lambda c: c not in owned),
        data=st.binary(max_size=8),
        extended=st.booleans(),
        ext_id=st.integers(0, 0x1FFFFFFF),
        remote=st.booleans(),
    )
    def run(cob: int, data: bytes, extended: bool, ext_id: int, remote: bool) -> None:
        msg = can.Message(
            arbitration_id=ext_id if extended else cob,
            is_extended_id=extended,
            is_remote_frame=remote,
            data=b"" if remote else data,
            dlc=len(data),
        )
        homed.recorder.bus.send(msg)

    run()
    time.sleep(0.2)
    _held(homed, t0)
    assert homed.c.mode is RobotMode.ENABLED
    assert homed.c.state().homed


def _recover(rig: Rig) -> bool:
    """clear_fault and enable again; False if the robot cannot be cleared within 3 s.

    After a garbage TPDO the clear used to fail for ever: the latched impossible statusword
    made every control cycle raise before its SYNC, so the drives sent no process data that
    could replace it (fixed: the loop faults once and goes on sending SYNC). A clear may still
    be refused while a drive's quick stop ramps down; it must work within the 3 s.
    """
    deadline = time.monotonic() + 3.0
    while True:
        try:
            rig.c.clear_fault("test")
            wait_for(lambda: rig.c.mode is RobotMode.DISABLED, what="DISABLED after clear_fault")
            rig.c.enable("test")
            wait_for(lambda: rig.c.mode is RobotMode.ENABLED, what="ENABLED again")
            return True
        except (TrusbotError, ValueError, AssertionError):
            if time.monotonic() > deadline:
                return False
            time.sleep(0.05)


MALFORMED_BASES = {"emcy": (0x080, 8), "heartbeat": (0x700, 1), "tpdo1": (0x180, None)}


@pytest.mark.parametrize("kind", sorted(MALFORMED_BASES))
def test_malformed_frames_on_drive_ids_fault_never_move(homed: Rig, kind: str) -> None:
    base, good_len = MALFORMED_BASES[kind]
    nodes = [j.node_id for j in homed.config.joints]
    t0 = time.monotonic()
    tpdo_len = len(
        bytes(
            next(
                m.data for _, m in homed.recorder.since(0.0) if m.arbitration_id == 0x180 + nodes[0]
            )
        )
    )
    expected = good_len if good_len is not None else tpdo_len
    unrecovered: list[str] = []

    @settings(
        max_examples=6,
        deadline=None,
        database=None,
        phases=(Phase.generate,),
        suppress_health_check=[HealthCheck.function_scoped_fixture],
    )
    @given(
        node=st.sampled_from(nodes),
        data=st.binary(max_size=8).filter(lambda d: len(d) != expected),
    )
    def run(node: int, data: bytes) -> None:
        t1 = time.monotonic()
        homed.recorder.send(base + node, data)
        wait_for(
            lambda: homed.c.mode is RobotMode.FAULT,
            timeout_s=1.0,
            what=f"FAULT after malformed {kind} {data.hex()} from node {node}",
        )
        _held(homed, t1)
        if not _recover(homed):
            unrecovered.append(kind)

    run()
    _held(homed, t0)
    assert not unrecovered, f"{len(unrecovered)} faults after malformed {kind} not clearable"
    assert homed.c.mode is RobotMode.ENABLED
