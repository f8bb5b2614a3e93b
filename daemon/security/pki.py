"""A private certificate authority and one certificate per identity, for zenoh's mutual TLS.

Keys are ECDSA P-256 (rustls, which zenoh uses, accepts them), written as PKCS#8 PEM with file
mode 0600. Each leaf certificate names its identity in the subject common name (zenoh's ACL
matches ``cert_common_names`` against it) and carries ``localhost``, ``127.0.0.1`` and any host
of the configured endpoints as subject alternative names, so ``verify_name_on_connect`` holds.
It is valid for both server and client authentication: a zenoh peer is both.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

CA_VALIDITY_DAYS = 3650
LEAF_VALIDITY_DAYS = 825


@dataclass(frozen=True)
class CertPaths:
    """Where a certificate and its private key were written."""

    certificate: Path
    private_key: Path


@dataclass(frozen=True)
class Authority:
    """A CA: its key and self-signed certificate, kept in memory to sign leaves."""

    key: ec.EllipticCurvePrivateKey
    certificate: x509.Certificate
    paths: CertPaths


def write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to a new file readable by its owner only (mode 0600), atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.write(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)
    os.chmod(tmp, 0o600)
    os.replace(tmp, path)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _name(common_name: str, organization: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, organization),
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
        ]
    )


def create_authority(directory: Path, name: str = "trusbot private CA") -> Authority:
    """Create a CA key (``ca.key``, 0600) and self-signed certificate (``ca.pem``)."""
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.UTC)
    subject = _name(name, "trusbot")
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=CA_VALIDITY_DAYS))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    paths = CertPaths(directory / "ca.pem", directory / "ca.key")
    directory.mkdir(parents=True, exist_ok=True)
    paths.certificate.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    write_private(paths.private_key, _key_pem(key))
    return Authority(key, cert, paths)


def _san(hosts: Iterable[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    seen: set[str] = set()
    for host in ("localhost", "127.0.0.1", *hosts):
        if host in seen:
            continue
        seen.add(host)
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    return x509.SubjectAlternativeName(names)


def issue_certificate(
    ca: Authority, common_name: str, directory: Path, hosts: Iterable[str] = (),
    server: bool = True,
) -> CertPaths:
    """Issue ``cert.pem`` and ``key.pem`` (0600) for ``common_name`` into ``directory``.

    A ``server`` certificate (a service that listens) names ``hosts`` (and localhost) in its
    subject alternative names and may authenticate a server and a client; a client-only one
    (a workstation, an observer) names no host and may authenticate a client only, so its
    holder cannot pose as a service to a client that verifies the name it connects to."""
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.UTC)
    builder = (
        x509.CertificateBuilder()
        .subject_name(_name(common_name, "trusbot"))
        .issuer_name(ca.certificate.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=LEAF_VALIDITY_DAYS))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=True,
                key_cert_sign=False,
                crl_sign=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                if server else [ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
    )
    if server:
        builder = builder.add_extension(_san(hosts), critical=False)
    cert = (
        builder.add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca.key.public_key()), critical=False
        )
        .sign(ca.key, hashes.SHA256())
    )
    paths = CertPaths(directory / "cert.pem", directory / "key.pem")
    directory.mkdir(parents=True, exist_ok=True)
    paths.certificate.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    write_private(paths.private_key, _key_pem(key))
    return paths
