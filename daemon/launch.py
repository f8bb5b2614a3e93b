"""Start the services (and with ``--sim`` the simulated world) in this process.

``trusbot up --sim``, ``trusbot robotd --sim`` and ``trusbot guided --sim`` land here. The
simulated drives join the configured CAN channel (python-can ``virtual`` by default) before the
robot service starts, as real drives would already be powered on the bus; the simulated probe
renders what the probe sees at the drives' true positions (``sim/`` keys).
"""

from __future__ import annotations

import logging
import multiprocessing
import multiprocessing.process
from contextlib import ExitStack

from daemon.config import RobotConfig
from daemon.kinematics import kinematics_from_config
from daemon.robot.service import RobotService, run_until_signal

log = logging.getLogger(__name__)


def prepare_sim_probe(config: RobotConfig) -> object:
    """Build the simulated probe world (imports, speckle banks) BEFORE the robot service and
    the simulated drives start: heavy one-off work in the same process must not starve their
    heartbeats (a 150 ms stall is a drive loss). An ``arm6`` system gets the fixed probe that
    watches the arm's instrument rod (simulators/fixed_probe_world.py)."""
    from calib.sound_speed import water_speed_of_sound
    from simulators.probe_world import SimProbeWorld

    if config.kinematics.model == "arm6":
        from simulators.fixed_probe_world import fixed_probe_world_from_config

        fixed = fixed_probe_world_from_config(config)
        fixed.render(0.0)  # warm the caches
        return fixed
    world = SimProbeWorld(
        kinematics_from_config(config),
        scene=config.guidance.sim_scene,
        seed=config.sim.seed,
        depth_mm=config.guidance.grabber.depth_mm,
        water_speed_m_s=water_speed_of_sound(config.sim.water_temperature_c),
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
    from simulators.fixed_probe_world import SimFixedProbeWorld
    from simulators.probe_world import SimProbeWorld

    probe = world if world is not None else prepare_sim_probe(config)
    assert isinstance(probe, SimProbeWorld | SimFixedProbeWorld)
    stack.callback(probe.close)
    grabber = open_grabber("sim", render=probe.render, fps=config.guidance.grabber.fps)
    svc = stack.enter_context(GuidanceService(config, grabber))
    assert svc.session is not None
    probe.follow(svc.session, svc.keys)
    svc.sim_world = probe
    return svc


def _guidance_process(config_json: str, sim: bool, verbose: bool) -> None:
    """Entry point of the guidance service's own process (``trusbot up``)."""
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s guidance %(name)s: %(message)s",
    )
    config = RobotConfig.model_validate_json(config_json)
    run_services(config, sim=sim, demo=False, robot=False, guidance=True)


def _wait_guidance(config: RobotConfig, timeout_s: float = 60.0) -> None:
    """Until the guidance service answers (it imports, builds the simulator, grabs a frame)."""
    import time

    from protocol.client import call
    from protocol.errors import NotFoundError, NotRunningError
    from protocol.keys import Keys
    from protocol.messages import EmptyRequest, FrameReply
    from protocol.zenoh_config import ZenohSettings, open_session

    settings = ZenohSettings(connect=list(config.guidance.zenoh.listen))
    deadline = time.monotonic() + timeout_s
    with open_session(settings) as s:
        while True:
            try:
                call(s, Keys(config.system.name).guidance_cmd("frame", "launch"), EmptyRequest(),
                     FrameReply, 2.0)
                return
            except (NotRunningError, NotFoundError):
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)


def _stop_child(child: multiprocessing.process.BaseProcess) -> None:
    if child.is_alive():
        child.terminate()  # SIGTERM: the child closes its sessions and its grabber
        child.join(timeout=10.0)
    if child.is_alive():
        child.kill()
        child.join(timeout=5.0)


def run_services(config: RobotConfig, sim: bool, demo: bool, robot: bool = True,
                 guidance: bool = True, verbose: bool = False) -> int:
    """Run until a signal (or, with ``demo``, until the demo ends). Returns an exit code.

    With both services the guidance service runs in a process of its own, as the paper runs
    image guidance on its own computer: its image processing can never stall the control loop
    or the simulated drives (which share the in-process virtual CAN bus with the robot
    service, so they stay with it).
    """
    with ExitStack() as stack:
        world = None
        if robot:
            if sim:
                from simulators.robot_world import SimRobotWorld

                world = stack.enter_context(SimRobotWorld(config))
            service = stack.enter_context(RobotService(config))
            if world is not None and service.session is not None:
                world.publish_truth(service.session, service.keys)
                stack.callback(world.stop_truth)  # before the service's session closes
        if guidance and robot:
            child = multiprocessing.get_context("spawn").Process(
                target=_guidance_process, name="trusbot-guidance",
                args=(config.model_dump_json(), sim, verbose),
            )
            child.start()
            stack.callback(_stop_child, child)
            _wait_guidance(config)
            log.info("guidance service up in process %s", child.pid)
        elif guidance:
            start_guidance(stack, config, sim, prepare_sim_probe(config) if sim else None)
        if sim and robot and guidance and not demo:  # the browser workstation, own process
            from workstation.launch import start_workstation

            start_workstation(stack, config)
        if demo:
            from client.demo import run_demo

            return run_demo(config)
        log.info("running; Ctrl-C to stop")
        run_until_signal()
    return 0


def run_robot(config: RobotConfig, sim: bool, demo: bool) -> int:
    return run_services(config, sim, demo, robot=True, guidance=False)
