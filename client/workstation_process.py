"""``trusbot up --sim`` starts the workstation in a process of its own (its JPEG encoding and
web serving stay away from the robot service's control loop) and logs its URL.

``TRUSBOT_WORKSTATION_PORT`` picks the port (default 8447; ``off`` or ``0``: do not start it).
The workstation never holds the services hostage: if it cannot start (port taken), ``up``
logs why and carries on without it.
"""

from __future__ import annotations

import logging
import multiprocessing
import multiprocessing.process
import os
import secrets
import time
import urllib.error
import urllib.request
from contextlib import ExitStack

from config.models import RobotConfig
from daemon.supervise import Supervisor, become_child, stop_child
from protocol.zenoh_config import ZenohSettings, client_settings

log = logging.getLogger(__name__)

PORT_ENV = "TRUSBOT_WORKSTATION_PORT"
DEFAULT_PORT = 8447


def _workstation_process(settings_json: str, system: str, host: str, port: int,
                         token: str, parent_pid: int) -> None:
    become_child(parent_pid)  # dies with `up` (daemon/supervise.py, client/stack.py)
    logging.basicConfig(level=logging.WARNING,
                        format="%(asctime)s %(levelname)s workstation %(name)s: %(message)s")
    from workstation.server import serve_forever

    serve_forever(ZenohSettings.model_validate_json(settings_json), system=system, host=host,
                  port=port, token=token, sim_phantoms=True)


def _stop(child: multiprocessing.process.BaseProcess) -> None:
    stop_child(child)  # SIGTERM: uvicorn shuts down, the zenoh session closes


NAME = "workstation"


def start_workstation(stack: ExitStack, config: RobotConfig, host: str = "127.0.0.1",
                      timeout_s: float = 30.0, supervisor: Supervisor | None = None,
                      children: dict[str, multiprocessing.process.BaseProcess] | None = None,
                      ) -> str | None:
    """Start the workstation for the services of ``config``; returns the operator URL (None
    when disabled or it did not come up). With ``supervisor`` its process is watched once up
    and goes into ``children`` (which ``up`` stops on the way out) instead of ``stack``."""
    raw = os.environ.get(PORT_ENV, str(DEFAULT_PORT)).strip().lower()
    if raw in ("off", "0", "no", ""):
        return None
    try:
        port = int(raw)
    except ValueError:
        log.warning("%s=%r is not a port number: workstation not started", PORT_ENV, raw)
        return None
    settings = client_settings(config)
    token = secrets.token_urlsafe(16)
    child = multiprocessing.get_context("spawn").Process(
        target=_workstation_process, name="trusbot-workstation",
        args=(settings.model_dump_json(), config.system.name, host, port, token, os.getpid()),
    )
    child.start()
    if children is not None:
        children[NAME] = child
    else:
        stack.callback(_stop, child)
    base = f"http://{host}:{port}"
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with urllib.request.urlopen(f"{base}/healthz", timeout=1.0) as r:
                if r.status == 200:
                    break
        except (urllib.error.URLError, OSError):
            pass
        if not child.is_alive() or time.monotonic() > deadline:
            log.warning("the workstation did not start on %s (port in use? set %s): the "
                        "services run without it", base, PORT_ENV)
            _stop(child)
            return None
        time.sleep(0.2)
    if supervisor is not None:
        supervisor.watch(NAME, child)
    url = f"{base}/?token={token}"
    log.info("workstation up: operator %s  observer %s/observer", url, base)
    return url
