"""The assembly: the one module that puts the services, their simulators and their clients
together (``tests/test_import_layers.py`` keeps it the only one).

``trusbot up``, ``trusbot robotd --sim`` and ``trusbot guided --sim`` land here, and so do the
test rigs and the benches that run the simulated system in one process (:class:`SimStack`).
The simulated drives join the configured CAN channel (python-can ``virtual`` by default) before
the robot service starts, as real drives would already be powered on the bus; the simulated
probe renders what the probe sees at the drives' true positions (``sim/`` keys). A single
service on real hardware runs from ``daemon/launch.py``.

``trusbot up`` owns its children (daemon/supervise.py): the guidance service's process and the
workstation's die with it, a child's death is logged with its exit status and stops the robot,
and ``up`` then ends with exit code 3 (or restarts the child, ``[supervision] restart``). Its
readiness check is a pipe from the child, not a zenoh query (it works whatever the zenoh
security): the child sends its instance id once it is up and has grabbed a frame; a stale
service on the same endpoint makes the child fail to listen, and it is named and refused.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import secrets
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import TYPE_CHECKING, Any

from config.kinematics import kinematics_from_config
from config.models import RobotConfig
from daemon.endpoints import EndpointTakenError, describe_holder
from daemon.launch import run_guidance, run_robot, start_guidance_service
from daemon.robot.service import RobotService, run_until_signal
from daemon.security.check import InsecureConfigError
from daemon.supervise import (
    CHILD_DIED_EXIT,
    Death,
    Supervisor,
    become_child,
    exit_status,
    stop_child,
)
from protocol.zenoh_config import ZENOH_CONFIG_ENV

if TYPE_CHECKING:
    from daemon.guidance.service import GuidanceService
    from simulators.robot_world import SimRobotWorld

log = logging.getLogger(__name__)

GUIDANCE = "guidance service"


class ChildStartError(RuntimeError):
    """A child service did not come up (it exited, or another instance answers)."""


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
    stack: ExitStack, config: RobotConfig, sim: bool, world: object | None = None,
    instance: str | None = None,
) -> GuidanceService:
    """Enter a GuidanceService (with the simulated probe when ``sim``) on ``stack``."""
    from daemon.guidance.service import GuidanceService
    from drivers.grabber import open_grabber

    if not sim:
        return start_guidance_service(stack, config, instance)
    from simulators.fixed_probe_world import SimFixedProbeWorld
    from simulators.probe_world import SimProbeWorld

    probe = world if world is not None else prepare_sim_probe(config)
    if not isinstance(probe, SimProbeWorld | SimFixedProbeWorld):
        raise TypeError(f"--sim needs a simulated probe world, got {type(probe).__name__}")
    stack.callback(probe.close)
    grabber = open_grabber("sim", render=probe.render, fps=config.guidance.grabber.fps)
    svc = stack.enter_context(GuidanceService(config, grabber, instance))
    if svc.session is None:
        raise RuntimeError("the guidance service came up without a zenoh session")
    probe.follow(svc.session, svc.keys)
    svc.sim_world = probe
    return svc


def start_sim_robot(stack: ExitStack, config: RobotConfig
                    ) -> tuple[SimRobotWorld, RobotService]:
    """Enter the simulated drives, then the robot service on them, then the drives' truth
    publisher on the service's session, on ``stack``: the truth stops before the session
    closes, by the order of the stack."""
    from simulators.robot_world import SimRobotWorld

    world = stack.enter_context(SimRobotWorld(config))
    service = stack.enter_context(RobotService(config))
    if service.session is None:
        raise RuntimeError("the robot service came up without a zenoh session")
    stack.enter_context(world.publishing_truth(service.session, service.keys))
    return world, service


class SimStack:
    """The whole simulated system in this process: the simulated drives, the robot service,
    the simulated probe and the guidance service (``guidance=False``: the robot alone). What
    the test rigs and the benches run; ``trusbot up --sim`` runs the same parts with the
    guidance service in a process of its own.

    The probe world is built first (its one-off heavy work must not starve the drives'
    heartbeats); everything closes in reverse order, the truth publisher before the session
    it publishes on."""

    def __init__(self, config: RobotConfig, guidance: bool = True) -> None:
        self.config = config
        self._stack = ExitStack()
        try:
            probe = prepare_sim_probe(config) if guidance else None
            self.world, self.robot_service = start_sim_robot(self._stack, config)
            self.guidance: GuidanceService | None = (
                start_guidance(self._stack, config, sim=True, world=probe) if guidance else None
            )
        except BaseException:
            self._stack.close()
            raise

    @property
    def probe_world(self) -> Any:
        """The simulated probe (``SimProbeWorld`` or, for an arm, ``SimFixedProbeWorld``)."""
        return None if self.guidance is None else self.guidance.sim_world

    def close(self) -> None:
        self._stack.close()

    def __enter__(self) -> SimStack:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _guidance_process(config_json: str, sim: bool, verbose: bool, parent_pid: int,
                      instance: str, ready: Connection) -> None:
    """Entry point of the guidance service's own process (``trusbot up``): once the service
    is up and has grabbed its first frame, it sends its instance id on ``ready``."""
    become_child(parent_pid)
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s guidance %(name)s: %(message)s",
    )
    config = RobotConfig.model_validate_json(config_json)
    with ExitStack() as stack:
        try:
            svc = start_guidance(stack, config, sim,
                                 prepare_sim_probe(config) if sim else None, instance)
        except EndpointTakenError as exc:
            log.error("%s", exc)
            sys.exit(2)
        frames = getattr(svc, "frames", None)
        deadline = time.monotonic() + READY_TIMEOUT_S
        while frames is not None and frames.latest() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        if frames is None or frames.latest() is None:
            log.error("the %s grabbed no frame within %.0f s", GUIDANCE, READY_TIMEOUT_S)
            sys.exit(2)
        ready.send(instance)
        ready.close()
        run_until_signal(signal.SIGTERM)


READY_TIMEOUT_S = 60.0
"""How long ``up`` waits for its guidance service (imports, the simulator, a first frame)."""


def _start_guidance_child(config: RobotConfig, sim: bool, verbose: bool
                          ) -> tuple[BaseProcess, str, Connection]:
    instance = secrets.token_hex(8)
    ctx = multiprocessing.get_context("spawn")
    receive, send = ctx.Pipe(duplex=False)
    child = ctx.Process(
        target=_guidance_process, name="trusbot-guidance",
        args=(config.model_dump_json(), sim, verbose, os.getpid(), instance, send),
    )
    child.start()
    send.close()  # the child holds its end
    return child, instance, receive


def _wait_guidance(config: RobotConfig, instance: str, child: BaseProcess, ready: Connection,
                   timeout_s: float = READY_TIMEOUT_S + 30.0) -> None:
    """Until the child guidance service says it is up (over a pipe, not over zenoh: it works
    whatever the zenoh security, and no other process can answer for it). The child ending
    first (a taken endpoint: it names the holder) or the timeout is a ChildStartError."""
    endpoints = list(config.guidance.zenoh.listen)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if ready.poll(0.2):
                got = ready.recv()
                if got == instance:
                    return
                raise ChildStartError(f"the {GUIDANCE} answered as instance {got!r}, not the "
                                      f"one started ({instance})")
        except EOFError:  # the child closed its end without a word: it is ending
            child.join(timeout=5.0)
        if not child.is_alive():
            child.join(timeout=1.0)
            raise ChildStartError(
                f"the {GUIDANCE} (pid {child.pid}) ended during start-up: "
                f"{exit_status(child.exitcode)}; {', '.join(endpoints) or 'its endpoints'}: "
                f"{describe_holder(endpoints[0]) if endpoints else 'no endpoint'}")
    raise ChildStartError(f"the {GUIDANCE} (pid {child.pid}) did not come up within "
                          f"{timeout_s:.0f} s")


class _Up:
    """``trusbot up``'s children and what happens when one dies."""

    def __init__(self, stack: ExitStack, config: RobotConfig, service: RobotService | None):
        self.config = config
        self.service = service
        self.wake = threading.Event()
        self.signalled = False
        self.supervisor = Supervisor(self._died)
        stack.callback(self.supervisor.close)  # runs last: after the children are stopped

    def _died(self, death: Death) -> None:
        """On the supervisor's thread, at once: stop the robot, wake the main thread."""
        ctrl = self.service.controller if self.service is not None else None
        if ctrl is not None:
            ctrl.stop(f"{death.name} died ({death.status})")
        self.wake.set()

    def signal_received(self) -> None:
        self.signalled = True
        self.wake.set()


Extra = Callable[[ExitStack, RobotConfig, Supervisor, dict[str, BaseProcess]], object]
"""What ``up`` starts once both services are up (the workstation, from the command line's
layer): ``extra(stack, config, supervisor, children)``; a process it starts goes into
``children`` (stopped on the way out) and is watched by ``supervisor``."""

Session = Callable[[RobotConfig], int]
"""A session run against the services once they are up (the demo); ``up`` then ends with its
exit code."""


def run_services(config: RobotConfig, sim: bool, demo: Session | None = None,
                 robot: bool = True, guidance: bool = True, verbose: bool = False,
                 extras: Sequence[Extra] = ()) -> int:
    """Run until a signal (or, with ``demo``, until the demo ends). Returns an exit code:
    :data:`~daemon.supervise.CHILD_DIED_EXIT` when a child process died. ``extras`` (the
    workstation) and ``demo`` come from the caller: the services never import their clients.

    With both services the guidance service runs in a process of its own, as the paper runs
    image guidance on its own computer: its image processing can never stall the control loop
    or the simulated drives (which share the in-process virtual CAN bus with the robot
    service, so they stay with it).

    ``$TRUSBOT_ZENOH_CONFIG`` names one identity's file; a service started alone takes it,
    but with both services (one identity each) it is refused unless both name their own
    files (``[zenoh] config_file``, ``[guidance.zenoh] config_file``).
    """
    env_file = os.environ.get(ZENOH_CONFIG_ENV, "").strip()
    if env_file and robot and guidance and (
        config.zenoh.config_file is None or config.guidance.zenoh.config_file is None
    ):
        raise InsecureConfigError(
            f"{ZENOH_CONFIG_ENV}={env_file} names one identity's zenoh config, but `trusbot up` "
            "runs the robot and the guidance services, one identity each: set [zenoh] "
            "config_file and [guidance.zenoh] config_file in the robot config instead (the "
            f"robot/ and guidance/ files of `trusbot security init`), or unset {ZENOH_CONFIG_ENV}"
        )
    if not sim and not (robot and guidance):
        return run_robot(config) if robot else run_guidance(config) if guidance else 0
    with ExitStack() as stack:
        service: RobotService | None = None
        if robot:
            if sim:
                _world, service = start_sim_robot(stack, config)
            else:
                service = stack.enter_context(RobotService(config))
        if not (guidance and robot):
            if guidance:
                start_guidance(stack, config, sim, prepare_sim_probe(config) if sim else None)
            log.info("running; Ctrl-C to stop")
            run_until_signal()
            return 0
        up = _Up(stack, config, service)
        children: dict[str, BaseProcess] = {}

        def stop_children() -> None:
            for name, child in reversed(list(children.items())):
                up.supervisor.release(name)
                stop_child(child)

        stack.callback(stop_children)

        def start_guidance_child() -> None:
            child, instance, ready = _start_guidance_child(config, sim, verbose)
            children[GUIDANCE] = child
            try:
                _wait_guidance(config, instance, child, ready)
            finally:
                ready.close()
            up.supervisor.watch(GUIDANCE, child)
            log.info("%s up in process %s (instance %s)", GUIDANCE, child.pid, instance)

        start_guidance_child()
        for extra in extras:
            extra(stack, config, up.supervisor, children)
        if demo is not None:
            code = demo(config)
            return CHILD_DIED_EXIT if up.supervisor.deaths else code
        log.info("running; Ctrl-C to stop")
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda _s, _f: up.signal_received())
        sys.setswitchinterval(0.001)
        restarts = 0
        while True:
            up.wake.wait()
            up.wake.clear()
            if up.signalled:
                return 0
            deaths = list(up.supervisor.deaths)
            up.supervisor.deaths.clear()
            for death in deaths:
                if (death.name != GUIDANCE or not config.supervision.restart
                        or restarts >= config.supervision.max_restarts):
                    log.error("%s died (%s): the robot is stopped; ending `up`", death.name,
                              death.status)
                    return CHILD_DIED_EXIT
                restarts += 1
                log.warning("%s died (%s): the robot is stopped (clear_fault to go on); "
                            "restarting it (%d of %d)", death.name, death.status, restarts,
                            config.supervision.max_restarts)
                start_guidance_child()


def run_robot_service(config: RobotConfig, sim: bool) -> int:
    """``trusbot robotd``: the robot service alone (with ``sim``, on the simulated drives)."""
    return run_services(config, sim, robot=True, guidance=False)
