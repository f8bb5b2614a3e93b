"""Run one service on real hardware in this process: ``trusbot robotd`` and ``trusbot guided``
without ``--sim``.

The simulated system and ``trusbot up`` (the robot service with the guidance service in a
process of its own, the workstation, the demo) are assembled in ``client/stack.py``, the one
module that puts services, simulators and clients together; the services never import their
simulators or their clients.
"""

from __future__ import annotations

import logging
from contextlib import ExitStack

from config.models import RobotConfig
from daemon.guidance.service import GuidanceService
from daemon.robot.service import RobotService, run_until_signal

log = logging.getLogger(__name__)


def run_robot(config: RobotConfig) -> int:
    """The robot service on the configured drives until SIGINT or SIGTERM."""
    with RobotService(config):
        log.info("robot service running; Ctrl-C to stop")
        run_until_signal()
    return 0


def start_guidance_service(stack: ExitStack, config: RobotConfig,
                           instance: str | None = None) -> GuidanceService:
    """Enter the guidance service on its configured frame grabber on ``stack``."""
    return stack.enter_context(GuidanceService(config, None, instance))


def run_guidance(config: RobotConfig) -> int:
    """The guidance service on the configured frame grabber until SIGINT or SIGTERM."""
    with ExitStack() as stack:
        start_guidance_service(stack, config)
        log.info("guidance service running; Ctrl-C to stop")
        run_until_signal()
    return 0
