"""Start the services (and with ``--sim`` the simulated world) in this process.

``trusbot up --sim`` and ``trusbot robotd --sim`` land here. The simulated drives join the
configured CAN channel (python-can ``virtual`` by default) before the robot service starts, as
real drives would already be powered on the bus.
"""

from __future__ import annotations

import logging
from contextlib import ExitStack

from daemon.config import RobotConfig
from daemon.robot.service import RobotService, run_until_signal

log = logging.getLogger(__name__)


def run_robot(config: RobotConfig, sim: bool, demo: bool) -> int:
    """Run until a signal (or, with ``demo``, until the demo ends). Returns an exit code."""
    with ExitStack() as stack:
        world = None
        if sim:
            from simulators.robot_world import SimRobotWorld

            world = stack.enter_context(SimRobotWorld(config))
        service = stack.enter_context(RobotService(config))
        if world is not None and service.session is not None:
            world.publish_truth(service.session, service.keys)
        if demo:
            from client.demo import run_demo

            return run_demo(config)
        log.info("running; Ctrl-C to stop")
        run_until_signal()
    return 0
