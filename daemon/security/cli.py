"""``trusbot security ...``: a typer sub-app; mount it with
``app.add_typer(security_app, name="security")`` in client/cli.py. Also runs as
``python -m daemon.security init DIR``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from daemon.security.init import SecurityInitError, init_security

security_app = typer.Typer(help="Certificates, passwords and access control.", no_args_is_help=True)


@security_app.callback()
def _group() -> None:
    """Certificates, passwords and access control."""


@security_app.command("init")
def init_cmd(
    directory: Annotated[Path, typer.Argument(help="Empty directory to write into.")],
    system: Annotated[str, typer.Option(help="System name in the key expressions.")] = "sim",
    robot: Annotated[str, typer.Option(help="Robot service listen endpoint.")] = (
        "tls/127.0.0.1:7447"
    ),
    guidance: Annotated[str, typer.Option(help="Guidance service listen endpoint.")] = (
        "tls/127.0.0.1:7448"
    ),
    operator: Annotated[
        list[str] | None, typer.Option(help="Workstation identity (repeatable).")
    ] = None,
    observer: Annotated[
        list[str] | None, typer.Option(help="Observer identity (repeatable).")
    ] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace the keys in a non-empty DIR.")] = False,
    ca_out: Annotated[Path | None, typer.Option(
        "--ca-out", help="Write the CA (its private key) here, outside DIR: DIR then holds only "
                         "ca/ca.pem, and the signing key never travels with the identities.")
    ] = None,
) -> None:
    """Write a private CA, per-identity certificates, passwords and zenoh configs into DIR."""
    try:
        layout = init_security(
            directory,
            system=system,
            endpoints={"robot": robot, "guidance": guidance},
            operators=tuple(operator or ["ws1"]),
            observers=tuple(observer if observer is not None else ["viewer"]),
            overwrite=overwrite,
            ca_dir=ca_out,
        )
    except SecurityInitError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    for name, f in layout.identities.items():
        typer.echo(f"{name:12s} {f.identity.role.value:9s} {f.config}")
    key = (ca_out / "ca.key") if ca_out is not None else layout.directory / "ca" / "ca.key"
    typer.echo(f"CA certificate {layout.ca_certificate}; CA key {key}: keep it offline, on no "
               "robot, guidance or workstation machine")


def main() -> None:
    security_app()
