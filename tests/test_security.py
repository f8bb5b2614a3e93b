"""Access control over real zenoh sessions on loopback with the generated certificates,
passwords and ACLs (daemon.security): who reaches which command, what is refused at connect,
and the start-up check that refuses an unprotected non-loopback configuration.

What zenoh 1.10 does, as asserted here:
- a denied query is dropped silently: the caller's ``get`` ends at its timeout with no reply, and
  the queryable never sees it;
- a refused connection (wrong password, unknown user, certificate from another CA, no client
  certificate, plain TCP to a TLS port) does not make ``zenoh.open`` fail in peer mode: the
  session opens with no peer and keeps retrying; in client mode ``zenoh.open`` raises ZError.
"""

from __future__ import annotations

import json
import math
import stat
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import pytest
import zenoh
from zenoh import ext as zext

from daemon.audit import read_audit
from daemon.robot.service import RobotService
from daemon.security import (
    CommandKeys,
    InsecureConfigError,
    Role,
    SecurityInitError,
    SecurityLayout,
    caller_of,
    check_secure,
    init_security,
    posture,
)
from daemon.security.acl import ROBOT_COMMANDS_FOR_GUIDANCE
from daemon.security.pki import create_authority, issue_certificate
from protocol.client import RobotClient
from protocol.errors import NotPermittedError, NotRunningError
from protocol.keys import ROBOT_COMMANDS, Keys
from protocol.messages import RobotMode, RobotState
from protocol.zenoh_config import ZenohSettings, open_session, zenoh_config
from simulators.robot_world import SimRobotWorld
from tests.conftest import BusRecorder
from tests.ports import free_port
from tests.robot_rig import make_config, rpdo_frames, wait_for

KEYS = Keys("sim")
SETTLE_S = 0.4
DENY_TIMEOUT_S = 0.8
ALIVE_ALL = f"{KEYS.root}/alive/*"


def _layout(root: Path) -> SecurityLayout:
    return init_security(
        root,
        endpoints={
            "robot": f"tls/127.0.0.1:{free_port()}",
            "guidance": f"tls/127.0.0.1:{free_port()}",
        },
        operators=("ws1", "ws2"),
        observers=("viewer",),
    )


@pytest.fixture(scope="module")
def ident(tmp_path_factory: pytest.TempPathFactory) -> SecurityLayout:
    return _layout(tmp_path_factory.mktemp("sec-ident"))


def settings(layout: SecurityLayout, name: str, **override: Any) -> ZenohSettings:
    """ZenohSettings for ``name``: its generated file plus its endpoints (ZenohSettings'
    listen/connect replace the file's, so they are repeated here)."""
    raw = json.loads(_strip_comments(layout.config(name).read_text()))
    return ZenohSettings(
        config_file=layout.config(name),
        listen=override.get("listen", raw["listen"]["endpoints"]),
        connect=override.get("connect", raw["connect"]["endpoints"]),
    )


def _strip_comments(text: str) -> str:
    return "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("//"))


def _raw_config(layout: SecurityLayout, name: str) -> dict[str, Any]:
    data: dict[str, Any] = json.loads(_strip_comments(layout.config(name).read_text()))
    return data


def _custom_session(layout: SecurityLayout, name: str, **patch: Any) -> zenoh.Session:
    """A session from ``name``'s config with JSON5 paths patched (credentials, certificates)."""
    conf = zenoh_config(settings(layout, name))
    for path, value in patch.items():
        conf.insert_json5(path.replace("__", "/"), json.dumps(value))
    return zenoh.open(conf)


def _peers(session: zenoh.Session) -> int:
    return len(list(session.info.peers_zid()))


# ---------------------------------------------------------------------------------------------
# generated files


def test_generated_files_are_private_and_load(ident: SecurityLayout) -> None:
    for f in ident.identities.values():
        for p in (f.private_key, f.config, *([f.dictionary] if f.dictionary else [])):
            mode = stat.S_IMODE(p.stat().st_mode)
            assert mode == 0o600, f"{p} has mode {oct(mode)}"
        conf = zenoh.Config.from_file(str(f.config))
        assert json.loads(conf.get_json("access_control/default_permission")) == "deny"
        assert json.loads(conf.get_json("access_control/enabled")) is True
    assert stat.S_IMODE((ident.directory / "ca" / "ca.key").stat().st_mode) == 0o600
    robot_users = (ident.directory / "robot" / "users.txt").read_text().split()
    assert sorted(u.split(":")[0] for u in robot_users) == ["guidance", "viewer", "ws1", "ws2"]
    passwords = [f.password for f in ident.identities.values()]
    assert len(set(passwords)) == len(passwords) and all(len(p) >= 24 for p in passwords)


def test_init_refuses_a_non_empty_directory(ident: SecurityLayout) -> None:
    with pytest.raises(SecurityInitError, match="not empty"):
        init_security(ident.directory)
    with pytest.raises(SecurityInitError, match="unique"):
        init_security(ident.directory / "x", operators=("ws1",), observers=("ws1",))
    with pytest.raises(SecurityInitError, match="tls/"):
        init_security(ident.directory / "y", endpoints={"robot": "tcp/127.0.0.1:7447"})


def _rules_for(acl: dict[str, Any], subject: str, message: str, flow: str) -> set[str]:
    sid = f"subject:{subject}"
    ids = {r for p in acl["policies"] if sid in p["subjects"] for r in p["rules"]}
    keys: set[str] = set()
    for rule in acl["rules"]:
        if rule["id"] in ids and message in rule["messages"] and flow in rule["flows"]:
            keys.update(rule["key_exprs"])
    return keys


def test_robot_acl_lists_exact_command_keys_per_user(ident: SecurityLayout) -> None:
    acl = _raw_config(ident, "robot")["access_control"]
    ck = CommandKeys("sim")
    for user in ("ws1", "ws2", "guidance"):
        q = _rules_for(acl, user, "query", "ingress")
        # besides commands, only the state publisher's cache (verbatim @adv chunk) is queryable
        assert {k for k in q if "/cmd/" not in k} == {f"{KEYS.robot_state}/@adv/**"}
        q = {k for k in q if "/cmd/" in k}
        names = ROBOT_COMMANDS_FOR_GUIDANCE if user == "guidance" else ROBOT_COMMANDS
        assert q == {ck.robot_cmd(n, user) for n in names}
        assert not any(c in k for k in q for c in "*$?#")
    assert {k for k in _rules_for(acl, "viewer", "query", "ingress") if "/cmd/" in k} == set()
    assert _rules_for(acl, "viewer", "declare_subscriber", "ingress") >= {
        KEYS.robot_state,
        KEYS.robot_event,
    }
    subjects = {s["id"]: s for s in acl["subjects"]}
    assert subjects["subject:ws1"] == {
        "id": "subject:ws1",
        "cert_common_names": ["ws1"],
        "usernames": ["ws1"],
    }
    g = _raw_config(ident, "guidance")["access_control"]
    assert _rules_for(g, "viewer", "query", "ingress") == set()
    assert "trusbot/v1/sim/guidance/cmd/scan/ws1" in _rules_for(g, "ws1", "query", "ingress")
    assert {k for k in _rules_for(g, "robot", "query", "egress") if "/cmd/" in k} == {
        ck.robot_cmd(n, "guidance") for n in ROBOT_COMMANDS if n != "take_control"
    }


def test_caller_of_reads_only_one_plain_chunk() -> None:
    base = "trusbot/v1/sim/robot/cmd/stop"
    assert caller_of(f"{base}/ws1", base) == "ws1"
    for bad in (base, f"{base}/*", f"{base}/ws1/x", f"{base}/**", "other/ws1", f"{base}/@ws1"):
        assert caller_of(bad, base) is None, bad


# ---------------------------------------------------------------------------------------------
# identity-in-key: small queryables on the real key names, the robot and guidance configs


class Probe:
    """Queryables on ``<cmd>/*`` for every command, recording the keys they receive."""

    def __init__(self, session: zenoh.Session, keys: list[str]) -> None:
        self.seen: list[str] = []
        self._lock = threading.Lock()
        self._qs = [session.declare_queryable(k, self._on) for k in keys]

    def _on(self, query: zenoh.Query) -> None:
        with self._lock:
            self.seen.append(str(query.key_expr))
        query.reply(query.key_expr, b'{"ok": true}')

    def close(self) -> None:
        for q in self._qs:
            q.undeclare()


@pytest.fixture
def services(ident: SecurityLayout) -> Iterator[tuple[Probe, Probe, ExitStack]]:
    ck = CommandKeys("sim")
    with ExitStack() as stack:
        robot = stack.enter_context(open_session(settings(ident, "robot")))
        rprobe = Probe(robot, [ck.robot_queryable(n) for n in ROBOT_COMMANDS])
        stack.callback(rprobe.close)
        guidance = stack.enter_context(open_session(settings(ident, "guidance")))
        from daemon.security.acl import GUIDANCE_COMMANDS

        gprobe = Probe(guidance, [ck.guidance_queryable(n) for n in GUIDANCE_COMMANDS])
        stack.callback(gprobe.close)
        stack.enter_context(guidance.liveliness().declare_token(KEYS.alive("guidance")))
        yield rprobe, gprobe, stack


def _get(session: zenoh.Session, key: str, timeout_s: float = DENY_TIMEOUT_S) -> list[zenoh.Reply]:
    return list(session.get(key, payload=b"{}", timeout=timeout_s))


def test_operator_reaches_its_own_command_keys_only(
    ident: SecurityLayout, services: tuple[Probe, Probe, ExitStack]
) -> None:
    rprobe, gprobe, _ = services
    ck = CommandKeys("sim")
    with open_session(settings(ident, "ws1")) as ws1:
        time.sleep(SETTLE_S)
        for name in ROBOT_COMMANDS:
            replies = _get(ws1, ck.robot_cmd(name, "ws1"), timeout_s=3.0)
            assert len(replies) == 1 and replies[0].ok is not None, name
        replies = _get(ws1, ck.guidance_cmd("scan", "ws1"), timeout_s=3.0)
        assert len(replies) == 1 and replies[0].ok is not None
        before_r, before_g = len(rprobe.seen), len(gprobe.seen)
        # another user's chunk, wildcards over users, commands or everything: silently denied
        for key in (
            ck.robot_cmd("move_joints", "ws2"),
            ck.robot_cmd("move_joints", "guidance"),
            "trusbot/v1/sim/robot/cmd/move_joints/*",
            "trusbot/v1/sim/robot/cmd/*/ws1",
            "trusbot/v1/sim/robot/cmd/**",
            "trusbot/v1/sim/robot/**",
            "trusbot/v1/*/robot/cmd/move_joints/ws1",
            "trusbot/v1/sim/robot/cmd/move_$*/ws1",
            "**",
            "trusbot/v1/sim/guidance/cmd/scan/*",
        ):
            assert _get(ws1, key) == [], key
        assert rprobe.seen[before_r:] == [] and gprobe.seen[before_g:] == []
    assert set(rprobe.seen) == {ck.robot_cmd(n, "ws1") for n in ROBOT_COMMANDS}


def test_guidance_commands_the_robot_under_its_own_name(
    ident: SecurityLayout, services: tuple[Probe, Probe, ExitStack]
) -> None:
    rprobe, _, _ = services
    ck = CommandKeys("sim")
    # the fixture's guidance session is the guidance service: connected to the robot with its
    # own certificate and password
    with open_session(settings(ident, "ws2")) as ws2:
        time.sleep(SETTLE_S)
        assert _get(ws2, ck.robot_cmd("stop", "guidance")) == []  # not ws2's chunk
    conf = zenoh_config(settings(ident, "guidance"))
    conf.insert_json5("listen/endpoints", "[]")  # a second guidance session: connect only
    guidance_probe_session = zenoh.open(conf)
    with guidance_probe_session as g:
        time.sleep(SETTLE_S)
        replies = _get(g, ck.robot_cmd("move_joints", "guidance"), timeout_s=3.0)
        assert len(replies) == 1 and replies[0].ok is not None
        assert _get(g, ck.robot_cmd("move_joints", "ws1")) == []
    assert ck.robot_cmd("move_joints", "guidance") in rprobe.seen
    assert ck.robot_cmd("move_joints", "ws1") not in rprobe.seen


def test_observer_gets_no_reply_from_any_command(
    ident: SecurityLayout, services: tuple[Probe, Probe, ExitStack]
) -> None:
    rprobe, gprobe, _ = services
    ck = CommandKeys("sim")
    from daemon.security.acl import GUIDANCE_COMMANDS

    with open_session(settings(ident, "viewer")) as viewer:
        time.sleep(SETTLE_S)
        assert _peers(viewer) == 2  # connected to both services
        for name in ROBOT_COMMANDS:
            for user in ("viewer", "ws1"):
                assert _get(viewer, ck.robot_cmd(name, user), timeout_s=0.3) == []
        for name in GUIDANCE_COMMANDS:
            assert _get(viewer, ck.guidance_cmd(name, "viewer"), timeout_s=0.3) == []
        alive = [
            str(r.ok.key_expr)
            for r in viewer.liveliness().get(ALIVE_ALL, timeout=2.0)
            if r.ok is not None
        ]
        assert KEYS.alive("guidance") in alive
    assert rprobe.seen == [] and gprobe.seen == []


def test_mixed_credentials_match_no_subject(
    ident: SecurityLayout, services: tuple[Probe, Probe, ExitStack]
) -> None:
    """ws1's certificate with viewer's (valid) password: connects, but no ACL subject matches
    both names, so default deny applies to everything."""
    rprobe, _, _ = services
    ck = CommandKeys("sim")
    viewer_pw = ident.identities["viewer"].password
    with _custom_session(
        ident,
        "ws1",
        transport__auth__usrpwd__user="viewer",
        transport__auth__usrpwd__password=viewer_pw,
    ) as s:
        time.sleep(SETTLE_S)
        assert _get(s, ck.robot_cmd("stop", "ws1")) == []
        assert _get(s, ck.robot_cmd("stop", "viewer")) == []
    assert rprobe.seen == []


IDENTITIES = ("robot", "guidance", "ws1", "ws2", "viewer")
CROSSED = [(cert, pw) for cert in IDENTITIES for pw in IDENTITIES if cert != pw]


@pytest.mark.slow  # 20 crossed identities, about a second each
def test_no_certificate_has_rights_with_another_identitys_password(
    ident: SecurityLayout,
) -> None:
    """Issue 23, item 1: a session is an identity only when its certificate AND its password
    are that identity's. Every certificate with every other identity's (valid) user and
    password connects (TLS and the password each pass on their own) and then has no right
    at either service: no command of either name reaches a queryable, and nothing it
    publishes or declares (a forged robot/state, beats, a liveliness token) reaches them.
    (The defect this guards: guidance took the robot's certificate with the observer's
    password as the robot, and paired its forged joints with frames.)"""
    ck = CommandKeys("sim")
    from daemon.security.acl import GUIDANCE_COMMANDS

    heard: list[str] = []
    with ExitStack() as stack:
        robot = stack.enter_context(open_session(settings(ident, "robot")))
        guidance = stack.enter_context(open_session(settings(ident, "guidance")))
        rprobe = Probe(robot, [ck.robot_queryable(n) for n in ROBOT_COMMANDS])
        gprobe = Probe(guidance, [ck.guidance_queryable(n) for n in GUIDANCE_COMMANDS])
        stack.callback(rprobe.close)
        stack.callback(gprobe.close)
        # the keys the real services subscribe to (their ACLs declare no other subscriber)
        for svc, key in ((robot, f"{KEYS.root}/alive/*"), (guidance, f"{KEYS.root}/alive/*"),
                         (guidance, KEYS.robot_state), (guidance, KEYS.robot_event)):
            sub = svc.declare_subscriber(key, lambda s: heard.append(str(s.key_expr)))
            stack.callback(sub.undeclare)
        endpoints = [ident.endpoints["robot"], ident.endpoints["guidance"]]
        for cert, pw in CROSSED:
            with _custom_session(
                ident, cert, listen__endpoints=[], connect__endpoints=endpoints,
                transport__auth__usrpwd__user=pw,
                transport__auth__usrpwd__password=ident.identities[pw].password,
            ) as s:  # fmt: skip
                time.sleep(SETTLE_S)
                token = s.liveliness().declare_token(KEYS.alive(pw))
                for name in (cert, pw):
                    s.put(KEYS.alive(name), b"")
                s.put(KEYS.robot_state, b'{"joints": [0.4242, 0.4242, 0.4242, 0.4242]}')
                s.put(KEYS.robot_event, b"{}")
                pending = [s.get(ck.robot_cmd(n, who), payload=b"{}", timeout=DENY_TIMEOUT_S)
                           for n in ROBOT_COMMANDS for who in (cert, pw)]
                pending += [s.get(ck.guidance_cmd(n, who), payload=b"{}",
                                  timeout=DENY_TIMEOUT_S)
                            for n in GUIDANCE_COMMANDS for who in (cert, pw)]
                replies = [r for handler in pending for r in handler]
                assert replies == [], (cert, pw, len(replies))
                alive = [str(r.ok.key_expr) for svc in (robot, guidance)
                         for r in svc.liveliness().get(ALIVE_ALL, timeout=1.0)
                         if r.ok is not None]
                assert KEYS.alive(pw) not in alive, (cert, pw, alive)
                token.undeclare()
            assert rprobe.seen == [] and gprobe.seen == [], (cert, pw)
            assert heard == [], (cert, pw, heard)
        # the control: the same calls with a matching certificate and password do get through
        with open_session(settings(ident, "ws1")) as ws1:
            time.sleep(SETTLE_S)
            replies = _get(ws1, ck.robot_cmd("state", "ws1"), timeout_s=3.0)
            assert len(replies) == 1 and replies[0].ok is not None

            def beat_heard() -> bool:
                ws1.put(KEYS.alive("ws1"), b"")  # a beat, as a presence sends them
                return KEYS.alive("ws1") in heard

            wait_for(beat_heard, timeout_s=3.0, what="ws1's beat")
        assert rprobe.seen == [ck.robot_cmd("state", "ws1")]

        def state_heard() -> bool:  # and the robot's own state reaches guidance
            robot.put(KEYS.robot_state, b"{}")
            return KEYS.robot_state in heard

        wait_for(state_heard, timeout_s=3.0, what="the robot's state at guidance")


# ---------------------------------------------------------------------------------------------
# refused at connect


@pytest.fixture
def robot_only(ident: SecurityLayout) -> Iterator[Probe]:
    ck = CommandKeys("sim")
    with open_session(settings(ident, "robot")) as robot:
        probe = Probe(robot, [ck.robot_queryable("state")])
        try:
            yield probe
        finally:
            probe.close()


def _robot_ep(layout: SecurityLayout) -> str:
    return layout.endpoints["robot"]


def _refused(layout: SecurityLayout, mode_client: bool, **patch: Any) -> None:
    """Peer mode: the session opens with no peer and the query goes nowhere. Client mode:
    zenoh.open raises."""
    ck = CommandKeys("sim")
    base = {"connect__endpoints": [_robot_ep(layout)], **patch}
    if mode_client:
        with pytest.raises(zenoh.ZError):
            _custom_session(layout, "ws1", mode="client", **base).close()
        return
    with _custom_session(layout, "ws1", **base) as s:
        time.sleep(SETTLE_S)
        assert _peers(s) == 0
        assert _get(s, ck.robot_cmd("state", "ws1")) == []


REFUSALS: dict[str, dict[str, Any]] = {
    "wrong password": {"transport__auth__usrpwd__password": "not-the-password"},
    "unknown user": {
        "transport__auth__usrpwd__user": "mallory",
        "transport__auth__usrpwd__password": "whatever",
    },
    "no credentials": {
        "transport__auth__usrpwd__user": None,
        "transport__auth__usrpwd__password": None,
    },
}


@pytest.mark.parametrize("mode_client", [False, True], ids=["peer", "client"])
@pytest.mark.parametrize("case", sorted(REFUSALS))
def test_bad_credentials_refused_at_connect(
    ident: SecurityLayout, robot_only: Probe, case: str, mode_client: bool
) -> None:
    _refused(ident, mode_client, **REFUSALS[case])
    assert robot_only.seen == []


@pytest.mark.parametrize("mode_client", [False, True], ids=["peer", "client"])
def test_certificate_from_another_ca_refused(
    ident: SecurityLayout, robot_only: Probe, tmp_path: Path, mode_client: bool
) -> None:
    other = create_authority(tmp_path / "ca")
    forged = issue_certificate(other, "ws1", tmp_path / "ws1")  # same CN, wrong issuer
    _refused(
        ident,
        mode_client,
        transport__link__tls__connect_certificate=str(forged.certificate),
        transport__link__tls__connect_private_key=str(forged.private_key),
    )
    # and a client that trusts only the other CA refuses the robot's certificate
    _refused(
        ident, mode_client, transport__link__tls__root_ca_certificate=str(other.paths.certificate)
    )
    assert robot_only.seen == []


def test_no_client_certificate_refused(ident: SecurityLayout, robot_only: Probe) -> None:
    _refused(
        ident,
        False,
        transport__link__tls__connect_certificate=None,
        transport__link__tls__connect_private_key=None,
    )


@pytest.mark.parametrize("mode", ["peer", "client"])
def test_plain_tcp_refused(ident: SecurityLayout, robot_only: Probe, mode: str) -> None:
    ep = _robot_ep(ident).replace("tls/", "tcp/")
    conf = zenoh_config(ZenohSettings(mode=mode, connect=[ep]))  # type: ignore[arg-type]
    if mode == "client":
        with pytest.raises(zenoh.ZError):
            zenoh.open(conf).close()
        return
    with zenoh.open(conf) as s:
        time.sleep(SETTLE_S)
        assert _peers(s) == 0
        c = RobotClient(s, timeout_s=0.5)
        with pytest.raises(NotRunningError, match="not permitted"):
            c.state()
    assert robot_only.seen == []


# ---------------------------------------------------------------------------------------------
# the real robot service behind the generated ACL


class SecureRig:
    def __init__(self, layout: SecurityLayout, channel: str, tmp_path: Path,
                 **overrides: Any) -> None:
        data = make_config(channel, tmp_path, **overrides).model_dump(mode="python")
        data["zenoh"] = settings(layout, "robot").model_dump(mode="python")
        self.config = type(make_config(channel, tmp_path)).model_validate(data)
        self.layout = layout
        self.stack = ExitStack()
        try:
            self.recorder = BusRecorder(channel)
            self.stack.callback(self.recorder.close)
            self.world = self.stack.enter_context(SimRobotWorld(self.config))
            self.service = self.stack.enter_context(RobotService(self.config))
        except BaseException:
            self.stack.close()
            raise

    def session(self, name: str) -> zenoh.Session:
        return self.stack.enter_context(open_session(settings(self.layout, name)))

    def close(self) -> None:
        self.stack.close()


@pytest.fixture
def secure(ident: SecurityLayout, channel: str, tmp_path: Path) -> Iterator[SecureRig]:
    rig = SecureRig(ident, channel, tmp_path)
    try:
        yield rig
    finally:
        rig.close()


def _state_subscriber(session: zenoh.Session, states: list[RobotState]) -> Any:
    """robot/state as a workstation reads it: an advanced subscriber with the late-joiner
    history, each sample appended to ``states``."""
    return zext.declare_advanced_subscriber(
        session,
        KEYS.robot_state,
        lambda s: states.append(RobotState.model_validate_json(s.payload.to_bytes())),
        history=zext.HistoryConfig(detect_late_publishers=True, max_samples=1),
    )


@pytest.mark.slow
def test_real_service_operator_moves_observer_reads(secure: SecureRig) -> None:
    ws1 = secure.session("ws1")
    op = RobotClient(ws1, client_id="ws1", timeout_s=5.0)
    wait_for(lambda: op.state().mode is RobotMode.DISABLED, what="start-up over TLS + ACL")
    viewer = secure.session("viewer")
    states: list[RobotState] = []
    sub = _state_subscriber(viewer, states)
    try:
        op.enable()
        r = op.home()
        op.wait_motion(r.move_id, timeout_s=10.0)
        goal = [math.radians(5), 0.0, math.radians(10), 5.0]
        r = op.move_joints(goal)
        st = op.wait_motion(r.move_id, timeout_s=20.0)
        assert st.last_motion is not None and st.last_motion["result"] == "done"
        assert abs(secure.world.true_joints()[3] - 5.0) < 0.1
        wait_for(lambda: len(states) > 3, what="observer receives robot/state")
        # the observer: every command goes unanswered and moves nothing
        ctrl = secure.service.controller
        assert ctrl is not None
        t0 = time.monotonic()
        for name in ROBOT_COMMANDS:
            payload = b'{"q": [0.1, 0.1, 0.1, 10.0], "client": "ws1"}'
            for user in ("viewer", "ws1"):  # its own name, and the operator's
                key = KEYS.robot_cmd(name, user)
                assert _get(viewer, key, timeout_s=0.3) == [], key
                assert list(viewer.get(key, payload=payload, timeout=0.3)) == [], key
        obs = RobotClient(viewer, client_id="viewer", timeout_s=0.5)
        with pytest.raises(NotRunningError, match="not permitted"):
            obs.stop()
        time.sleep(0.15)  # time for a wrong motion to show
        secure.recorder.flush()
        for ax in ctrl.axes:
            sent = {t for _, _, t in rpdo_frames(secure.recorder.since(t0), ax.drive.node_id)}
            assert sent <= {ax.drive.target_counts}
        assert ctrl.mode is RobotMode.ENABLED
        # error replies pass the ACL too (reply_err on the caller's own key)
        replies = list(ws1.get(KEYS.robot_cmd("move_joints", "ws1"), payload=b"\xff", timeout=3.0))
        assert len(replies) == 1 and replies[0].err is not None
        # an operator cannot speak in another's name: ws1 on ws2's chunk gets nothing
        assert _get(ws1, KEYS.robot_cmd("stop", "ws2"), timeout_s=0.3) == []
        # a second operator: authenticated, but the robot is ws1's until an explicit takeover
        ws2 = RobotClient(secure.session("ws2"), client_id="ws2", timeout_s=5.0)
        with pytest.raises(NotPermittedError, match="commanded by 'ws1'"):
            ws2.move_joints(goal)
        assert ws2.take_control("test: ws2 relieves ws1").state.commander == "ws2"
        time.sleep(0.6)  # audit flush
        audit = read_audit(secure.config.audit.path)
        who = {r["details"].get("client") for r in audit if r["kind"] in ("command", "takeover")}
        assert who == {"ws1", "ws2"}  # the names the ACL verified, nothing else
        alive = [
            str(x.ok.key_expr)
            for x in viewer.liveliness().get(ALIVE_ALL, timeout=2.0)
            if x.ok is not None
        ]
        assert alive == [KEYS.alive("robot")]
        # the dead-man's beats pass the ACL on the client's own alive/<name> only
        presence = op.declare_presence()
        wait_for(lambda: ctrl.beats.last("ws1") is not None, what="ws1's beats through the ACL")
        viewer.put(KEYS.alive("ws2"), b"")  # the observer beating in another's name
        ws1.put(KEYS.alive("ws2"), b"")  # and an operator
        time.sleep(0.3)
        assert ctrl.beats.last("ws2") is None
        presence.undeclare()
        assert op.stop().state.mode is RobotMode.STOPPED
    finally:
        sub.undeclare()


# ---------------------------------------------------------------------------------------------
# check_secure


def _conf(**values: Any) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    for path, value in values.items():
        conf.insert_json5(path.replace("__", "/"), json.dumps(value))
    return conf


def test_check_secure_refuses_plain_non_loopback() -> None:
    for ep in ("tcp/0.0.0.0:7447", "tcp/[::]:7447", "tcp/192.168.1.20:7447", "tcp/robot.lan:7447"):
        conf = _conf(listen__endpoints=[ep])
        with pytest.raises(InsecureConfigError, match="--insecure") as ei:
            check_secure(conf)
        for missing in ("not TLS", "root_ca_certificate", "usrpwd", "access_control"):
            assert missing in str(ei.value), (ep, missing)
        p = check_secure(conf, insecure=True)
        assert not p.secure and ep in p.exposed


def test_check_secure_zenoh_defaults_are_exposed() -> None:
    """An empty zenoh.Config listens on tcp/[::]:0 in peer mode and scouts by multicast."""
    with pytest.raises(InsecureConfigError, match="multicast"):
        check_secure(zenoh.Config())


def test_check_secure_accepts_loopback_and_generated(tmp_path: Path) -> None:
    for ep in (
        "tcp/127.0.0.1:7447",
        "tcp/[::1]:7447",
        "tcp/localhost:7447",
        "unixsock-stream//tmp/x.sock",
    ):
        assert check_secure(_conf(listen__endpoints=[ep])).secure, ep
    layout = init_security(
        tmp_path / "lan", endpoints={"robot": "tls/10.0.0.5:7447", "guidance": "tls/10.0.0.6:7448"}
    )
    for name in layout.identities:
        raw = _raw_config(layout, name)
        s = ZenohSettings(
            config_file=layout.config(name),
            listen=raw["listen"]["endpoints"],
            connect=raw["connect"]["endpoints"],
        )
        p = check_secure(zenoh_config(s))
        assert p.secure and p.exposed, (name, p)


def test_check_secure_names_each_missing_piece(ident: SecurityLayout) -> None:
    raw = _raw_config(ident, "robot")
    lan = ["tls/10.0.0.5:7447"]
    cases: dict[str, dict[str, Any]] = {
        "access_control is not enabled": {"access_control__enabled": False},
        "default_permission": {"access_control__default_permission": "allow"},
        "enable_mtls": {"transport__link__tls__enable_mtls": False},
        "dictionary_file": {"transport__auth__usrpwd__dictionary_file": None},
        "usrpwd user/password": {"transport__auth__usrpwd__password": None},
        "verify_name_on_connect": {"transport__link__tls__verify_name_on_connect": False},
        "not TLS": {"listen__endpoints": [*lan, "tcp/10.0.0.5:7449"]},
    }
    for expect, patch in cases.items():
        conf = zenoh.Config.from_json5(json.dumps({**raw, "listen": {"endpoints": lan}}))
        for path, value in patch.items():
            conf.insert_json5(path.replace("__", "/"), json.dumps(value))
        with pytest.raises(InsecureConfigError, match=expect):
            check_secure(conf)
    assert posture(zenoh.Config.from_json5(json.dumps(raw))).secure


def test_roles_cover_every_identity(ident: SecurityLayout) -> None:
    assert [f.identity.name for f in ident.of_role(Role.OPERATOR)] == ["ws1", "ws2"]
    assert [f.identity.name for f in ident.of_role(Role.OBSERVER)] == ["viewer"]


def test_service_enforces_even_if_the_client_drops_its_own_acl(
    ident: SecurityLayout, services: tuple[Probe, Probe, ExitStack]
) -> None:
    """The client's ACL is self-restraint only: a hostile workstation or observer that disables
    it is still held to its rights by the services' ACL."""
    rprobe, gprobe, _ = services
    ck = CommandKeys("sim")
    with _custom_session(ident, "ws1", access_control__enabled=False) as ws1:
        time.sleep(SETTLE_S)
        assert len(_get(ws1, ck.robot_cmd("stop", "ws1"), timeout_s=3.0)) == 1
        for key in (
            ck.robot_cmd("stop", "ws2"),
            "trusbot/v1/sim/robot/cmd/stop/*",
            "trusbot/v1/sim/robot/cmd/**",
            "trusbot/v1/sim/guidance/cmd/*/ws1",
        ):
            assert _get(ws1, key) == [], key
    with _custom_session(ident, "viewer", access_control__enabled=False) as viewer:
        time.sleep(SETTLE_S)
        for key in (
            ck.robot_cmd("stop", "viewer"),
            ck.robot_cmd("stop", "ws1"),
            ck.guidance_cmd("scan", "viewer"),
            "trusbot/v1/sim/robot/cmd/**",
        ):
            assert _get(viewer, key) == [], key
    assert rprobe.seen == [ck.robot_cmd("stop", "ws1")] and gprobe.seen == []


def test_client_mode_with_good_credentials_connects(
    ident: SecurityLayout, robot_only: Probe
) -> None:
    """Control for the client-mode refusals: the same session with the right credentials opens."""
    ck = CommandKeys("sim")
    with _custom_session(ident, "ws1", mode="client", connect__endpoints=[_robot_ep(ident)]) as s:
        assert len(_get(s, ck.robot_cmd("state", "ws1"), timeout_s=3.0)) == 1
    assert robot_only.seen == [ck.robot_cmd("state", "ws1")]


def test_a_config_files_endpoints_stand_unless_the_settings_give_their_own(
    ident: SecurityLayout,
) -> None:
    raw = _raw_config(ident, "robot")
    conf = zenoh_config(ZenohSettings(config_file=ident.config("robot")))
    assert json.loads(conf.get_json("listen/endpoints")) == raw["listen"]["endpoints"]
    conf = zenoh_config(ZenohSettings(config_file=ident.config("robot"),
                                      listen=["tls/127.0.0.1:1"]))
    assert json.loads(conf.get_json("listen/endpoints")) == ["tls/127.0.0.1:1"]
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 2000


# ---------------------------------------------------------------------------------------------
# one way to load the configuration: $TRUSBOT_ZENOH_CONFIG everywhere (issue 23, item 2)


def test_a_service_takes_the_env_file_with_its_endpoints(
    ident: SecurityLayout, channel: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``TRUSBOT_ZENOH_CONFIG=robot/zenoh.json5 trusbot robotd`` with the robot config's plain
    default listen: the service listens where the file says, over TLS; nobody gets an answer
    on the plain endpoint of the robot config, and the operator's file reaches it."""
    from daemon.robot.service import RobotService

    plain = f"tcp/127.0.0.1:{free_port()}"
    data = make_config(channel, tmp_path).model_dump(mode="python")
    data["zenoh"] = {"listen": [plain]}  # what a default robot.toml says
    cfg = type(make_config(channel, tmp_path)).model_validate(data)
    monkeypatch.setenv("TRUSBOT_ZENOH_CONFIG", str(ident.config("robot")))
    with SimRobotWorld(cfg), RobotService(cfg):
        with open_session(ZenohSettings(connect=[plain], lease_ms=None)) as anyone:
            assert _get(anyone, KEYS.robot_cmd("state", "ws1")) == []
        with open_session(settings(ident, "ws1")) as ws1:
            got = _get(ws1, KEYS.robot_cmd("state", "ws1"), timeout_s=5.0)
            assert len(got) == 1 and got[0].ok is not None


def test_a_secure_file_with_a_plain_endpoint_is_refused(ident: SecurityLayout) -> None:
    """Even on loopback: a secure file (an identity's) beside a plain tcp/ listen would serve
    this host unprotected while its users believe it is protected."""
    s = ZenohSettings(config_file=ident.config("robot"), listen=["tcp/127.0.0.1:7447"])
    with pytest.raises(InsecureConfigError, match=r"tcp/127\.0\.0\.1:7447.*plain tcp in a secure"):
        check_secure(zenoh_config(s), what="robot service")
    assert posture(zenoh_config(ZenohSettings(listen=["tcp/127.0.0.1:7447"]))).problems == []


def test_the_cli_connects_where_the_identity_file_says(
    ident: SecurityLayout, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The README's ``TRUSBOT_ZENOH_CONFIG=ws2/zenoh.json5 trusbot robot take-control``: the
    CLI's loopback defaults no longer replace the file's endpoints; --connect still does."""
    from client.cli import DEFAULT_CONNECT, _settings

    monkeypatch.setenv("TRUSBOT_ZENOH_CONFIG", str(ident.config("ws2")))
    raw = _raw_config(ident, "ws2")
    conf = zenoh_config(_settings(None))
    assert json.loads(conf.get_json("connect/endpoints")) == raw["connect"]["endpoints"]
    assert json.loads(conf.get_json("connect/endpoints")) != DEFAULT_CONNECT
    conf = zenoh_config(_settings(["tls/127.0.0.1:1"]))
    assert json.loads(conf.get_json("connect/endpoints")) == ["tls/127.0.0.1:1"]
    monkeypatch.delenv("TRUSBOT_ZENOH_CONFIG")
    assert json.loads(zenoh_config(_settings(None)).get_json("connect/endpoints")) == (
        DEFAULT_CONNECT
    )


def test_up_refuses_one_identity_for_two_services(
    ident: SecurityLayout, monkeypatch: pytest.MonkeyPatch
) -> None:
    from client.stack import run_services
    from config.models import default_sim_config

    monkeypatch.setenv("TRUSBOT_ZENOH_CONFIG", str(ident.config("robot")))
    with pytest.raises(InsecureConfigError, match=r"\[guidance.zenoh\] config_file"):
        run_services(default_sim_config(), sim=True)


@pytest.mark.slow  # waits for a 5 s publishing period
def test_a_late_observer_gets_the_cached_state_under_the_acl(
    ident: SecurityLayout, channel: str, tmp_path: Path
) -> None:
    """robot/state's late-joiner cache through the generated ACL: with the state published
    every 5 s, an observer that joins 5.5 s after the start gets the last state from the
    cache at once (within 3 s: the connect and the history query), not from the next live
    sample (10 s after the start)."""
    rig = SecureRig(ident, channel, tmp_path, loop__state_publish_hz=0.2)
    try:
        op = RobotClient(rig.session("ws1"), client_id="ws1", timeout_s=5.0)
        wait_for(lambda: op.state().mode is RobotMode.DISABLED, what="start-up over TLS + ACL")
        time.sleep(5.5)  # one live sample is in the cache now
        states: list[RobotState] = []
        viewer = rig.session("viewer")
        sub = _state_subscriber(viewer, states)
        try:
            wait_for(lambda: bool(states), timeout_s=3.0, what="the cached robot/state")
            assert states[0].mode is RobotMode.DISABLED
        finally:
            sub.undeclare()
    finally:
        rig.close()


# ---------------------------------------------------------------------------------------------
# per-role certificates and the CA key kept out of the deployed folder (issue 23, item 3)


def test_only_the_services_have_server_certificates_naming_their_own_host(
    tmp_path: Path,
) -> None:
    from cryptography import x509
    from cryptography.x509.oid import ExtendedKeyUsageOID

    layout = init_security(tmp_path / "sec", endpoints={
        "robot": "tls/10.0.0.5:7447", "guidance": "tls/guidance.lab:7448"},
        operators=("ws1",), observers=("viewer",))

    def cert(name: str) -> x509.Certificate:
        return x509.load_pem_x509_certificate((layout.directory / name / "cert.pem").read_bytes())

    def sans(name: str) -> set[str]:
        try:
            ext = cert(name).extensions.get_extension_for_class(x509.SubjectAlternativeName)
        except x509.ExtensionNotFound:
            return set()
        return {str(v) for v in ext.value.get_values_for_type(x509.IPAddress)} | set(
            ext.value.get_values_for_type(x509.DNSName))

    def eku(name: str) -> set[Any]:
        return set(cert(name).extensions.get_extension_for_class(x509.ExtendedKeyUsage).value)

    assert sans("robot") == {"10.0.0.5", "127.0.0.1", "localhost"}
    assert sans("guidance") == {"guidance.lab", "127.0.0.1", "localhost"}
    assert sans("ws1") == set() and sans("viewer") == set()
    assert eku("ws1") == eku("viewer") == {ExtendedKeyUsageOID.CLIENT_AUTH}
    assert ExtendedKeyUsageOID.SERVER_AUTH in eku("robot")


def test_a_workstation_certificate_cannot_pose_as_the_robot(ident: SecurityLayout) -> None:
    """A stolen ws2 key serving the robot's endpoint: ws1, which verifies the name it connects
    to, gets no answer from it; the control (the robot's own certificate) answers."""
    ck = CommandKeys("sim")
    key = ck.robot_cmd("state", "ws1")
    for who, expect in (("ws2", 0), ("robot", 1)):
        d = ident.directory / who
        conf = zenoh_config(settings(ident, "robot"))
        conf.insert_json5("transport/link/tls/listen_certificate", json.dumps(str(d / "cert.pem")))
        conf.insert_json5("transport/link/tls/listen_private_key", json.dumps(str(d / "key.pem")))
        conf.insert_json5("access_control/enabled", "false")
        with zenoh.open(conf) as fake:
            q = fake.declare_queryable(key, lambda query: query.reply(key, b"{}"))
            with open_session(settings(ident, "ws1")) as ws1:
                time.sleep(SETTLE_S)
                got = [r for r in ws1.get(key, timeout=1.0) if r.ok is not None]
            q.undeclare()
        assert len(got) == expect, (who, got)


def test_the_ca_key_can_stay_out_of_the_deployed_folder(
    tmp_path: Path, channel: str
) -> None:
    from daemon.robot.service import RobotService

    deployed, offline = tmp_path / "deploy", tmp_path / "offline-ca"
    layout = init_security(deployed, endpoints={"robot": f"tls/127.0.0.1:{free_port()}",
                                                "guidance": f"tls/127.0.0.1:{free_port()}"},
                           operators=("ws1",), observers=(), ca_dir=offline)
    assert not list(deployed.rglob("ca.key"))
    assert (offline / "ca.key").stat().st_mode & 0o077 == 0
    assert (deployed / "ca" / "ca.pem").read_bytes() == (offline / "ca.pem").read_bytes()
    with pytest.raises(SecurityInitError, match="outside"):
        init_security(tmp_path / "x", ca_dir=tmp_path / "x" / "ca")
    data = make_config(channel, tmp_path).model_dump(mode="python")
    data["zenoh"] = {"config_file": layout.config("robot")}
    cfg = type(make_config(channel, tmp_path)).model_validate(data)
    with SimRobotWorld(cfg), RobotService(cfg), open_session(
        ZenohSettings(config_file=layout.config("ws1"))
    ) as ws1:
        op = RobotClient(ws1, client_id="ws1", timeout_s=5.0)
        wait_for(lambda: op.state().mode is RobotMode.DISABLED, what="the service on it")
