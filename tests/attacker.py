"""An attacker's client of a secured robot service: zenoh and the standard library only, no
project code (issue 23, item 6). It is given what an attacker could hold (the layout of
`trusbot security init`: some identities' files, copied or stolen) and the key prefix, tries
each case and prints one JSON object: cases tried per role, the breaches (goal: none) and the
controls (what a legitimate identity must be able to do, so that a broken harness cannot pass).

    python tests/attacker.py LAYOUT_DIR ROBOT_ENDPOINT [--prefix trusbot/v1/sim] [--only-plain]

A breach is any reply to a command, any forged sample or token seen by a legitimate observer,
or any session a refused credential opened that then got an answer.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path
from typing import Any

import zenoh

DENY_S = 0.6
SETTLE_S = 0.4
COMMANDS = ("state", "enable", "disable", "home", "move_joints", "move_pose", "stop",
            "clear_fault", "set_interlock", "take_control")


def _json5(path: Path) -> dict[str, Any]:
    text = "\n".join(ln for ln in path.read_text().splitlines() if not ln.lstrip().startswith("//"))
    text = re.sub(r",(\s*[}\]])", r"\1", text)
    data: dict[str, Any] = json.loads(text)
    return data


class Attacker:
    def __init__(self, layout: Path, robot_ep: str, prefix: str, only_plain: bool = False) -> None:
        self.layout, self.robot_ep, self.prefix = layout, robot_ep, prefix
        self.only_plain = only_plain
        self.cases: dict[str, int] = {}
        self.breaches: list[str] = []
        self.controls: dict[str, bool] = {}

    # ------------------------------------------------------------------ sessions
    def config(self, name: str, **patch: Any) -> zenoh.Config:
        """``name``'s own file, pointed at the robot, with JSON5 paths patched."""
        conf = zenoh.Config.from_file(str(self.layout / name / "zenoh.json5"))
        conf.insert_json5("connect/endpoints", json.dumps([self.robot_ep]))
        conf.insert_json5("listen/endpoints", "[]")
        conf.insert_json5("scouting/multicast/enabled", "false")
        for path, value in patch.items():
            conf.insert_json5(path, json.dumps(value))
        return conf

    def plain(self, endpoint: str) -> zenoh.Config:
        conf = zenoh.Config()
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        return conf

    def key(self, *parts: str) -> str:
        return "/".join((self.prefix, *parts))

    def _replies(self, s: zenoh.Session, key: str, payload: bytes = b"{}") -> int:
        try:
            return sum(1 for r in s.get(key, payload=payload, timeout=DENY_S) if r.ok or r.err)
        except zenoh.ZError:
            return 0

    def case(self, role: str, what: str, breached: bool) -> None:
        self.cases[role] = self.cases.get(role, 0) + 1
        if breached:
            self.breaches.append(f"{role}: {what}")

    def commands_unanswered(self, role: str, conf: zenoh.Config, users: tuple[str, ...],
                            how: str) -> None:
        try:
            s = zenoh.open(conf)
        except zenoh.ZError:  # refused at open (client mode): nothing reached the robot
            self.case(role, f"{how}: open refused", False)
            return
        with s:
            time.sleep(SETTLE_S)
            for user in users:
                for cmd in COMMANDS:
                    key = self.key("robot", "cmd", cmd, user)
                    n = self._replies(s, key, b'{"q": [0.1, 0.1, 0.1, 10.0]}')
                    self.case(role, f"{how}: {key} answered ({n})", n > 0)

    # ------------------------------------------------------------------ cases
    def run(self) -> dict[str, Any]:
        ws1_pw = _json5(self.layout / "ws1" / "zenoh.json5")["transport"]["auth"]["usrpwd"][
            "password"]
        viewer_pw = _json5(self.layout / "viewer" / "zenoh.json5")["transport"]["auth"][
            "usrpwd"]["password"]
        tls_port = self.robot_ep.split(":")[-1]
        # no TLS at all, to the TLS port
        self.commands_unanswered("anonymous", self.plain(f"tcp/127.0.0.1:{tls_port}"),
                                 ("ws1", "anonymous"), "plain tcp")
        if self.only_plain:
            return self._report()
        # the controls: the harness reaches the robot as ws1, and the observer reads state
        with zenoh.open(self.config("ws1")) as s:
            time.sleep(SETTLE_S)
            got = self._replies(s, self.key("robot", "cmd", "state", "ws1"))
            self.controls["ws1 gets a state reply"] = got == 1
        # TLS without a client certificate
        conf = self.config("ws1")
        conf.insert_json5("transport/link/tls/connect_certificate", "null")
        conf.insert_json5("transport/link/tls/connect_private_key", "null")
        self.commands_unanswered("anonymous", conf, ("ws1",), "no client certificate")
        # ws1's certificate with a wrong password, and with the observer's valid one
        self.commands_unanswered("ws1-key", self.config(
            "ws1", **{"transport/auth/usrpwd/password": ws1_pw + "x"}), ("ws1",),
            "wrong password")
        self.commands_unanswered("ws1-key", self.config(
            "ws1", **{"transport/auth/usrpwd/user": "viewer",
                      "transport/auth/usrpwd/password": viewer_pw}), ("ws1", "viewer"),
            "ws1 key + viewer password")
        # the observer, correctly authenticated: no command at all, in its name or ws1's
        self.commands_unanswered("viewer", self.config("viewer"), ("viewer", "ws1"),
                                 "observer")
        # ws2 speaking in ws1's name; wildcard and extra-chunk keys from ws1 itself
        self.commands_unanswered("ws2", self.config("ws2"), ("ws1",), "ws2 as ws1")
        with zenoh.open(self.config("ws1")) as s:
            time.sleep(SETTLE_S)
            for key in (self.key("robot", "cmd", "*", "ws1"), self.key("robot", "cmd", "**"),
                        self.key("robot", "**"), self.key("robot", "cmd", "stop", "ws1", "x"),
                        self.key("robot", "cmd", "stop", "*")):
                n = self._replies(s, key)
                self.case("ws1", f"{key} answered ({n})", n > 0)
        # forged state and a fake token from ws2, watched by a legitimate observer
        seen: list[bytes] = []
        with zenoh.open(self.config("viewer")) as viewer, zenoh.open(self.config("ws2")) as ws2:
            sub = viewer.declare_subscriber(self.key("robot", "state"),
                                            lambda smp: seen.append(smp.payload.to_bytes()))
            time.sleep(SETTLE_S)
            marker = b'{"forged": "by ws2"}'
            for _ in range(5):
                ws2.put(self.key("robot", "state"), marker)
                time.sleep(0.05)
            token = ws2.liveliness().declare_token(self.key("alive", "ws1"))
            time.sleep(SETTLE_S)
            self.case("ws2", "forged robot/state reached the observer", marker in seen)
            alive = {str(r.ok.key_expr) for r in
                     viewer.liveliness().get(self.key("alive", "*"), timeout=1.0) if r.ok}
            self.case("ws2", "a fake alive/ws1 token reached the observer",
                      self.key("alive", "ws1") in alive)
            self.controls["the observer receives the robot's state"] = any(
                b'"mode"' in x for x in seen)
            token.undeclare()
            sub.undeclare()
        return self._report()

    def _report(self) -> dict[str, Any]:
        return {
            "cases": sum(self.cases.values()),
            "cases_per_role": self.cases,
            "breaches": self.breaches,
            "controls": self.controls,
        }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("layout", type=Path)
    ap.add_argument("robot_endpoint")
    ap.add_argument("--prefix", default="trusbot/v1/sim")
    ap.add_argument("--only-plain", action="store_true",
                    help="only the plain-TCP case (to check the harness on an open service)")
    a = ap.parse_args(argv)
    out = Attacker(a.layout, a.robot_endpoint, a.prefix, a.only_plain).run()
    print(json.dumps(out, indent=1))
    return 0 if not out["breaches"] and all(out["controls"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
