"""``trusbot security init DIR``: a private CA, one certificate, password and zenoh config per
identity, and the ACL of each role.

Layout written under ``DIR`` (private files mode 0600, directories 0700)::

    ca/ca.pem  ca/ca.key                       the private CA (keep ca.key offline)
    <name>/cert.pem  <name>/key.pem            one per identity, CN = <name>
    <name>/users.txt                           services only: who may connect (user:password)
    <name>/zenoh.json5                         the identity's zenoh config (TLS, usrpwd, ACL)
    security.json                              manifest: system, key scheme, endpoints, roles

Pass ``<name>/zenoh.json5`` as ``config_file`` of the identity's ``ZenohSettings``.
"""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from daemon.security.acl import CommandKeys, Identity, Role, client_acl, service_acl
from daemon.security.check import endpoint_host
from daemon.security.pki import create_authority, issue_certificate, write_private
from protocol.keys import check_chunk
from protocol.zenoh_config import LEASE_MS

DEFAULT_ENDPOINTS: Mapping[str, str] = {
    "robot": "tls/127.0.0.1:7447",
    "guidance": "tls/127.0.0.1:7448",
}


class SecurityInitError(ValueError):
    """Bad arguments to :func:`init_security` (the message names the argument)."""


@dataclass(frozen=True)
class IdentityFiles:
    identity: Identity
    directory: Path
    config: Path
    certificate: Path
    private_key: Path
    password: str
    dictionary: Path | None


@dataclass(frozen=True)
class SecurityLayout:
    """What :func:`init_security` wrote."""

    directory: Path
    system: str
    endpoints: Mapping[str, str]
    ca_certificate: Path
    identities: Mapping[str, IdentityFiles]

    def config(self, name: str) -> Path:
        return self.identities[name].config

    def of_role(self, role: Role) -> list[IdentityFiles]:
        return [f for f in self.identities.values() if f.identity.role is role]


def _check_endpoints(endpoints: Mapping[str, str]) -> dict[str, str]:
    out = dict(DEFAULT_ENDPOINTS)
    for name, ep in endpoints.items():
        if name not in DEFAULT_ENDPOINTS:
            raise SecurityInitError(f"endpoints: unknown service {name!r} (robot, guidance)")
        if not ep.startswith("tls/"):
            raise SecurityInitError(f"endpoints.{name}: {ep!r} must be a tls/HOST:PORT locator")
        out[name] = ep
    return out


def _zenoh_config(
    ident: Identity,
    files: dict[str, Path],
    ca: Path,
    password: str,
    listen: list[str],
    connect: list[str],
    acl: dict[str, Any],
    lease_ms: int,
) -> dict[str, Any]:
    tls: dict[str, Any] = {
        "root_ca_certificate": str(ca),
        "enable_mtls": True,
        "verify_name_on_connect": True,
        "close_link_on_expiration": True,
        "connect_private_key": str(files["key"]),
        "connect_certificate": str(files["cert"]),
    }
    if listen:
        tls["listen_private_key"] = str(files["key"])
        tls["listen_certificate"] = str(files["cert"])
    usrpwd: dict[str, Any] = {"user": ident.name, "password": password}
    if "users" in files:
        usrpwd["dictionary_file"] = str(files["users"])
    return {
        "mode": "peer",
        "listen": {"endpoints": listen},
        "connect": {"endpoints": connect},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {"protocols": ["tls"], "tls": tls, "tx": {"lease": lease_ms}},
            "auth": {"usrpwd": usrpwd},
        },
        "access_control": acl,
    }


def init_security(
    directory: Path | str,
    system: str = "sim",
    endpoints: Mapping[str, str] | None = None,
    operators: Sequence[str] = ("ws1",),
    observers: Sequence[str] = ("viewer",),
    lease_ms: int = LEASE_MS,
    overwrite: bool = False,
    ca_dir: Path | str | None = None,
) -> SecurityLayout:
    """Write the CA, certificates, passwords and zenoh configs of every identity.

    Identities: ``robot`` and ``guidance`` (the services), each name of ``operators`` (role
    operator) and of ``observers`` (role observer). ``endpoints`` maps ``robot``/``guidance`` to
    their ``tls/HOST:PORT`` listen locator (defaults 127.0.0.1:7447/7448); each service's own
    host goes into its certificate's subject alternative names, and the workstations' and
    observers' certificates are client-only (no host, client authentication only): no
    identity can pose as a service whose host name a client verifies. ``ca_dir`` (default
    ``directory/ca``) receives the CA's key and certificate; the deployed ``directory`` then
    holds only ``ca/ca.pem``, so the key that signs identities need never travel with them.
    Refuses a non-empty ``directory`` unless ``overwrite`` (a second run would silently
    replace keys other hosts already hold).
    """
    root = Path(directory).resolve()
    check_chunk(system, "system")
    eps = _check_endpoints(endpoints or {})
    names = ["robot", "guidance", *operators, *observers]
    for n in names:
        check_chunk(n, "identity name")
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise SecurityInitError(f"identity names must be unique (operators, observers): {dupes}")
    if not operators:
        raise SecurityInitError("operators: at least one workstation identity is needed")
    if root.exists() and any(root.iterdir()) and not overwrite:
        raise SecurityInitError(f"{root} is not empty; pass overwrite to replace its keys")
    root.mkdir(parents=True, exist_ok=True)
    os.chmod(root, 0o700)

    idents = [
        Identity("robot", Role.ROBOT),
        Identity("guidance", Role.GUIDANCE),
        *(Identity(n, Role.OPERATOR) for n in operators),
        *(Identity(n, Role.OBSERVER) for n in observers),
    ]
    ck = CommandKeys(system)
    if ca_dir is not None:
        ca_root = Path(ca_dir).resolve()
        if ca_root == root or root in ca_root.parents:
            raise SecurityInitError(f"ca_dir {ca_root} must be outside {root} (it holds the "
                                    "CA's key, which must not be deployed)")
        if ca_root.exists() and any(ca_root.iterdir()) and not overwrite:
            raise SecurityInitError(f"{ca_root} is not empty; pass overwrite to replace its keys")
        ca = create_authority(ca_root)
        os.chmod(ca_root, 0o700)
        (root / "ca").mkdir(exist_ok=True)
        deployed_ca = root / "ca" / "ca.pem"
        deployed_ca.write_bytes(ca.paths.certificate.read_bytes())
    else:
        ca = create_authority(root / "ca")
        deployed_ca = ca.paths.certificate
    passwords = {i.name: secrets.token_urlsafe(24) for i in idents}
    services = [i for i in idents if i.role in (Role.ROBOT, Role.GUIDANCE)]
    clients = [i for i in idents if i.role in (Role.OPERATOR, Role.OBSERVER)]
    peers_of = {
        "robot": [i for i in idents if i.name != "robot"],
        "guidance": clients,
    }
    out: dict[str, IdentityFiles] = {}
    for ident in idents:
        d = root / ident.name
        d.mkdir(exist_ok=True)
        os.chmod(d, 0o700)
        if ident.role in (Role.ROBOT, Role.GUIDANCE):
            own = [endpoint_host(eps[ident.role.value])[1]]
            cp = issue_certificate(ca, ident.name, d, own, server=True)
        else:
            cp = issue_certificate(ca, ident.name, d, server=False)
        files: dict[str, Path] = {"cert": cp.certificate, "key": cp.private_key}
        if ident.role is Role.ROBOT:
            listen, connect = [eps["robot"]], []
            acl = service_acl(ident, peers_of["robot"], ck)
        elif ident.role is Role.GUIDANCE:
            listen, connect = [eps["guidance"]], [eps["robot"]]
            acl = service_acl(ident, peers_of["guidance"], ck)
        else:
            listen, connect = [], [eps["robot"], eps["guidance"]]
            acl = client_acl(ident, services, ck)
        if ident.name in peers_of:
            users = d / "users.txt"
            lines = "".join(f"{p.name}:{passwords[p.name]}\n" for p in peers_of[ident.name])
            write_private(users, lines.encode())
            files["users"] = users
        conf = _zenoh_config(
            ident,
            files,
            deployed_ca,
            passwords[ident.name],
            listen,
            connect,
            acl,
            lease_ms,
        )
        header = (
            f"// zenoh config of {ident.name!r} (role {ident.role.value}), system {system!r},\n"
            "// command keys .../cmd/<name>/<user>; written by `trusbot security init`.\n"
            "// Contains a password: keep it mode 0600 and on this identity's machine only.\n"
        )
        config = d / "zenoh.json5"
        write_private(config, (header + json.dumps(conf, indent=2) + "\n").encode())
        out[ident.name] = IdentityFiles(
            ident,
            d,
            config,
            cp.certificate,
            cp.private_key,
            passwords[ident.name],
            files.get("users"),
        )
    manifest = {
        "system": system,
        "key_scheme": "identity",
        "endpoints": eps,
        "ca_certificate": str(deployed_ca),
        "identities": [
            {"name": f.identity.name, "role": f.identity.role.value, "config": str(f.config)}
            for f in out.values()
        ],
    }
    (root / "security.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return SecurityLayout(root, system, eps, deployed_ca, out)
