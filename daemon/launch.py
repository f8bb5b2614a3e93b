"""Start the services (and with ``--sim`` the simulated world) in this process.

``trusbot up --sim``, ``trusbot robotd --sim`` and ``trusbot guided --sim`` land here. The
simulated drives join the configured CAN channel (python-can ``virtual`` by default) before the
robot service starts, as real drives would already be powered on the bus; the simulated probe
renders what the probe sees at the drives' true positions (``sim/`` keys).
"""

from __future__ import annotations

import logging
from contextlib import ExitStack

from daemon.config import RobotConfig
from daemon.kinematics import kinematics_from_config
from daemon.robot.service import RobotService, run_until_signal

log = logging.getLogger(__name__)


def prepare_sim_probe(config: RobotConfig) -> object:
    """Build the simulated probe world (imports, speckle banks) BEFORE the robot service and
    the simulated drives start: heavy one-off work in the same process must not starve their
    heartbeats (a 150 ms stall is a drive loss)."""
    from simulators.probe_world import SimProbeWorld

    world = SimProbeWorld(
        kinematics_from_config(config),
        scene=config.guidance.sim_scene,
        seed=config.sim.seed,
        depth_mm=config.guidance.grabber.depth_mm,
    )
    world.render(0.0)  # warm the caches
    return world


def start_guidance(
    stack: ExitStack, config: RobotConfig, sim: bool, world: object | None = None
) -> object:
    """Enter a GuidanceService (with the simulated probe when ``sim``) on ``stack``."""
    from daemon.guidance.service import GuidanceService
    from drivers.grabber import open_grabber

    if not sim:
        return stack.enter_context(GuidanceService(config, None))
    from simulators.probe_world import SimProbeWorld

    probe = world if world is not None else prepare_sim_probe(config)
    assert isinstance(probe, SimProbeWorld)
    stack.callback(probe.close)
    grabber = open_grabber("sim", render=probe.render, fps=config.guidance.grabber.fps)
    svc = stack.enter_context(GuidanceService(config, grabber))
    assert svc.session is not None
    probe.follow(svc.session, svc.keys)
    svc.sim_world = probe
    return svc


def run_services(
    config: RobotConfig, sim: bool, demo: bool, robot: bool = True, guidance: bool = True
) -> int:
    """Run until a signal (or, with ``demo``, until the demo ends). Returns an exit code."""
    with ExitStack() as stack:
        probe = prepare_sim_probe(config) if (sim and guidance) else None
        if robot:
            world = None
            if sim:
                from simulators.robot_world import SimRobotWorld

                world = stack.enter_context(SimRobotWorld(config))
            service = stack.enter_context(RobotService(config))
            if world is not None and service.session is not None:
                world.publish_truth(service.session, service.keys)
        if guidance:
            start_guidance(stack, config, sim, probe)
        if demo:
            from client.demo import run_demo

            return run_demo(config)
        log.info("running; Ctrl-C to stop")
        run_until_signal()
    return 0


def run_robot(config: RobotConfig, sim: bool, demo: bool) -> int:
    return run_services(config, sim, demo, robot=True, guidance=False)
