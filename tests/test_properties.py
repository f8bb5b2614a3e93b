"""Property tests from the request schemas (safety 16): requests generated from each request
model of both services (tests/schema_strategies.py: values the schema allows, and extreme
floats, huge integers, long strings, unknown fields) and from the workstation's browser
commands, sent as raw JSON. Each ends in exactly one of: a clear error and no motion, no job,
nothing latched; or acceptance and then a clean completion or a clean refusal
(tests/robustness_rig.py says exactly what that means). Every ``robot/state`` sample seen
meanwhile parses. A bounded number here; bench/robustness.py runs many more."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from starlette.testclient import TestClient

from config.kinematics import robot_model_from_config
from protocol.keys import GUIDANCE_COMMANDS, ROBOT_COMMANDS
from tests.robustness_rig import (
    GuidanceProbe,
    Outcome,
    RobotProbe,
    StateWatch,
    guidance_overrides,
    robot_strategies,
)
from tests.schema_strategies import request_payloads
from tests.service_rig import ServiceRig
from tests.stack_rig import StackRig
from tests.test_workstation import TOKEN, FakeBridge, recv_json
from workstation.commands import BROWSER_COMMANDS, BrowserArgs
from workstation.server import COMMANDS, Hub, create_app

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

ROBOT_EXAMPLES = 8
GUIDANCE_EXAMPLES = 5
BROWSER_EXAMPLES = 25


def _settings(n: int) -> Any:
    return settings(max_examples=n, deadline=None, database=None, derandomize=False,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow, HealthCheck.data_too_large])


def _sweep(name: str, strategy: st.SearchStrategy[bytes], probe: Any, n: int,
           outcomes: list[Outcome]) -> None:
    @_settings(n)
    @given(payload=strategy)
    def run(payload: bytes) -> None:
        out = probe.probe(name, payload)
        outcomes.append(out)
        try:
            assert not out.problems, (name, payload[:300], out.problems)
        finally:
            probe.restore()

    run()


def test_16_every_robot_command_from_its_schema(ready: ServiceRig) -> None:
    ctrl = ready.service.controller
    assert ctrl is not None
    probe = RobotProbe(ready.session, ready.client, ready.recorder, ctrl,
                       ready.config.loop.max_move_s)
    strategies = robot_strategies(ready.config)
    assert set(strategies) == set(ROBOT_COMMANDS)
    watch = StateWatch(ready.session)
    outcomes: list[Outcome] = []
    goal = [0.5 * (j.lower + j.upper) + 0.1 * (j.upper - j.lower) for j in ready.config.joints]
    valid = {  # the acceptance path, whatever the draws: each must be accepted and end clean
        "move_joints": {"q": goal, "speed_scale": 0.5},
        "move_pose": {"T_R_P": robot_model_from_config(ready.config).fk(goal).tolist()},
        "home": {},
    }
    try:
        for name, body in valid.items():
            out = probe.probe(name, json.dumps(body).encode())
            assert out.accepted and not out.problems, (name, out)
            probe.restore()
        for name in ROBOT_COMMANDS:
            _sweep(name, strategies[name], probe, ROBOT_EXAMPLES, outcomes)
    finally:
        watch.close()
    assert watch.samples > 0 and not watch.bad, watch.bad[:3]
    by = {n: [o for o in outcomes if o.command == n] for n in ROBOT_COMMANDS}
    assert all(len(v) >= ROBOT_EXAMPLES // 2 for v in by.values()), {k: len(v) for k, v in
                                                                     by.items()}
    assert any(not o.accepted for o in by["move_joints"]), "no move was refused"


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[StackRig]:
    with StackRig(f"prop{os.getpid()}", tmp_path_factory.mktemp("properties")) as rig:
        rig.enable_home()
        rig.store_true_probe_calibration()
        rig.store_true_needle_calibration()
        yield rig


def test_16_every_guidance_command_from_its_schema(stack: StackRig) -> None:
    commands = {c.key.rsplit("/", 1)[-1]: c.request_model for c in stack.guidance._commands()}
    assert set(GUIDANCE_COMMANDS) - {"calibrate_handeye"} <= set(commands)
    overrides = guidance_overrides(stack.config)
    probe = GuidanceProbe(stack)
    watch = StateWatch(stack.session)
    outcomes: list[Outcome] = []
    try:
        out = probe.probe("scan", json.dumps({"start": -4, "stop": 4, "step": 2,
                                              "spacing_mm": 1.0}).encode())
        assert out.accepted and not out.problems, out  # the acceptance path, whatever the draws
        probe.restore()
        for name, model in sorted(commands.items()):
            _sweep(name, request_payloads(model, overrides), probe, GUIDANCE_EXAMPLES,
                   outcomes)
    finally:
        watch.close()
    assert not watch.bad, watch.bad[:3]
    assert not any(o.job_failed_at_door_reason for o in outcomes)


# ---------------------------------------------------------------------------------------------
# the workstation's browser commands (the services are a fake: this is the browser's door)


NON_FINITE = (float("inf"), float("-inf"), float("nan"))
"""What a script on the socket can send (a browser's JSON.stringify writes null instead)."""


def _spoil(args: Any, value: float, fields: list[str]) -> Any:
    """``args`` with one of the command's fields (or a new one) set to ``value``."""
    out = dict(args) if isinstance(args, dict) else {}
    out[fields[len(out) % len(fields)] if fields else "x"] = value
    return out


def test_browser_commands_all_have_argument_models() -> None:
    assert set(BROWSER_COMMANDS) == set(COMMANDS) | {"stop"}
    assert all(issubclass(m, BrowserArgs) for m in BROWSER_COMMANDS.values())


@pytest.fixture
def ws_client() -> Iterator[tuple[TestClient, FakeBridge]]:
    bridge = FakeBridge()
    hub = Hub(bridge, TOKEN, client_prefix="t", poll_s=0.1, max_fps=0.0)  # type: ignore[arg-type]
    with TestClient(create_app(hub)) as c:
        yield c, bridge


def test_16_every_browser_command_from_its_schema(
        ws_client: tuple[TestClient, FakeBridge]) -> None:
    """Each message gets exactly one reply or error for its id; never ``internal``; an error
    about the arguments names the field and calls no service."""
    client, bridge = ws_client
    seen: dict[str, int] = {}
    with client.websocket_connect(f"/ws?token={TOKEN}") as ws:
        recv_json(ws, lambda m: m["t"] == "hello")
        msg_id = 0

        def sweep(name: str, model: type[BrowserArgs]) -> None:
            dicts = request_payloads(model).map(json.loads)
            strategy = st.one_of(st.just({}), st.just(None), dicts,
                                 st.tuples(dicts, st.sampled_from(NON_FINITE)).map(
                                     lambda dv: _spoil(dv[0], dv[1], list(model.model_fields))))

            @_settings(BROWSER_EXAMPLES)
            @given(args=strategy)
            def run(args: Any) -> None:
                nonlocal msg_id
                msg_id += 1
                before = len(bridge.commands())
                ws.send_text(json.dumps({"t": "cmd", "id": msg_id, "name": name,
                                         "args": args}))  # NaN/Infinity as Python writes them
                r = recv_json(ws, lambda m, i=msg_id: m.get("id") == i
                              and m["t"] in ("reply", "error"))
                seen[name] = seen.get(name, 0) + 1
                if r["t"] == "error":
                    assert r["code"] != "internal", (name, args, r)
                    assert r["message"], (name, args, r)
                    if r["code"] == "invalid_argument" and isinstance(args, dict) and args:
                        named = [*model.model_fields, *map(str, args), "args"]
                        assert any(f and f in r["message"] for f in named), (name, args, r)
                    if r["code"] == "invalid_argument" and name != "stop":
                        calls = [c for c in bridge.commands()[before:]
                                 if c[0] in ("robot", "guidance")
                                 and c[2] not in ("jobs", "calibration", "cancel")]
                        assert not calls, (name, args, calls)

            run()

        for name, model in sorted(BROWSER_COMMANDS.items()):
            sweep(name, model)
    assert set(seen) == set(BROWSER_COMMANDS)
