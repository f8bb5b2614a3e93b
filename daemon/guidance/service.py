"""The guidance service (``trusbot guided``): frame grabber, calibrations, scans, targeting.

It owns the grabber and moves the robot only through the robot service's commands (its own
zenoh session, identity ``guidance``), as the paper's image-guidance computer talks to the robot
computer over TCP/IP. Frames are paired with the robot's measured state (``robot/state``).
"""

from __future__ import annotations

import base64
import logging
import secrets
import threading
import time
from contextlib import ExitStack
from typing import Any

import zenoh
from zenoh import ext as zext

from config.kinematics import kinematics_from_config
from config.models import RobotConfig
from daemon.endpoints import open_service_session
from daemon.guidance import door
from daemon.guidance.frames import FrameSource, png_bytes
from daemon.guidance.gates import require_activatable, require_targeting_chain
from daemon.guidance.handeye_job import start_handeye_job
from daemon.guidance.jobs import Job, JobRunner
from daemon.guidance.probe_job import ProbeCalibrationJob
from daemon.guidance.scan_job import GuidanceJobs, scans_dir, slice_calibration
from daemon.guidance.store import CalibrationStore
from daemon.guidance.validate_job import run_validation
from daemon.limits import request_limits
from daemon.rpc import Command, CommandServer
from drivers.grabber import FrameGrabber, open_grabber
from drivers.volume_io import read_volume, volume_reply
from protocol.client import RobotClient
from protocol.codec import MAX_REPLY_BYTES, encode, encoding_of
from protocol.errors import (
    BusyError,
    InternalError,
    InvalidArgumentError,
    NotFoundError,
    NotPermittedError,
    TrusbotError,
    WrongStateError,
)
from protocol.keys import Keys
from protocol.messages import (
    CalibrateHandEyeRequest,
    CalibrateNeedleRequest,
    CalibrateProbeRequest,
    CalibrationReply,
    CalibrationRequest,
    EmptyRequest,
    FrameReply,
    JobProgress,
    JobReply,
    JobRequest,
    JobsReply,
    JobState,
    RobotState,
    ScanRequest,
    SimSceneRequest,
    TargetRequest,
    ValidateRequest,
    VolumeReply,
    VolumeRequest,
)
from protocol.presence import BEAT_PERIOD_S, Beats, Presence, watch_beats, watch_presence

log = logging.getLogger(__name__)


class GuidanceService:
    """Use as ``with GuidanceService(cfg, grabber) as svc:``; ``grabber`` None opens the
    configured backend (``sim`` needs one injected: the simulated probe world's renderer).
    ``instance``: this instance's id, given in ``jobs`` replies (default: a random one)."""

    def __init__(self, config: RobotConfig, grabber: FrameGrabber | None = None,
                 instance: str | None = None) -> None:
        self.config = config
        self.instance = instance or secrets.token_hex(8)
        self.keys = Keys(config.system.name)
        self._grabber = grabber
        self._stack = ExitStack()
        self._state_lock = threading.Lock()
        self._robot_state: RobotState | None = None
        self._robot_state_t = 0.0
        self.session: zenoh.Session | None = None
        self.frames: FrameSource | None = None
        self.robot: RobotClient | None = None
        self.sim_world: Any = None
        """With --sim: the simulated probe world (ground truth for tests; never read here)."""

    def __enter__(self) -> GuidanceService:
        try:
            self._open()
        except BaseException:
            self._stack.close()
            raise
        return self

    def _open(self) -> None:
        g = self.config.guidance
        self.session = self._stack.enter_context(open_service_session(g.zenoh, "guidance service"))
        session = self.session
        self.robot = RobotClient(session, self.config.system.name, client_id="guidance")
        sub = zext.declare_advanced_subscriber(
            session,
            self.keys.robot_state,
            self._on_robot_state,
            history=zext.HistoryConfig(detect_late_publishers=True, max_samples=1),
        )
        self._stack.callback(sub.undeclare)
        grabber = self._grabber or self._open_grabber()
        pub = session.declare_publisher(
            self.keys.frame, congestion_control=zenoh.CongestionControl.DROP, express=True
        )
        self._stack.callback(pub.undeclare)
        self.frames = FrameSource(grabber, self.robot_state, pub, g.frame_publish_hz)
        self.frames.start()
        self._stack.callback(self.frames.close)
        self.store = CalibrationStore(g.storage_dir)
        self.kinematics = kinematics_from_config(self.config)
        self.jobs = JobRunner(
            self._publish_job, self._stop_robot, self._authorize_job,
            beats=Beats(self.config.access.deadman_timeout_ms / 1000.0, tick_s=BEAT_PERIOD_S / 2),
        )  # fmt: skip
        self._stack.callback(self.jobs.join)
        self.limits = request_limits(self.config)
        server = CommandServer(session, self._commands(), on_error=self._rejected,
                               limits=self.limits)
        self._stack.callback(server.close)
        prefix = self.keys.guidance_cmd_base("x").rsplit("/", 1)[0]
        server.add_catch_all(prefix + "/**", {c.key for c in self._commands()})
        # Our own presence (token and beats): the robot service stops the motions this service
        # commands for a job when it freezes or its link is cut (safety 15).
        presence = Presence(session, self.keys.alive("guidance"))
        self._stack.callback(presence.undeclare)
        # The dead-man for jobs: a job runs only while its starter's alive/<client> token (if
        # it declared one) exists and, if it beats, while its beats keep coming; the cancel
        # (and its robot stop) runs on its own thread.
        alive_sub = watch_presence(
            session, self.keys.alive_prefix, self.jobs.starter_gone, "job-dead-man"
        )
        self._stack.callback(alive_sub.undeclare)
        beat_sub = watch_beats(session, self.keys.alive_prefix, self.jobs.starter_beat)
        self._stack.callback(beat_sub.undeclare)
        self._beat_watch_stop = threading.Event()
        watcher = threading.Thread(target=self._watch_beats, name="job-beat-watch", daemon=True)
        watcher.start()
        self._stack.callback(lambda: watcher.join(timeout=2.0))
        self._stack.callback(self._beat_watch_stop.set)
        log.info(
            "guidance service up: instance %s, grabber %s, zenoh listen %s connect %s",
            self.instance,
            grabber.source,
            g.zenoh.listen,
            g.zenoh.connect,
        )

    def _watch_beats(self) -> None:
        while not self._beat_watch_stop.wait(BEAT_PERIOD_S / 2):
            try:
                self.jobs.check_beats()
            except Exception:  # the watcher must outlive any one failure
                log.exception("job dead-man check failed")

    def _open_grabber(self) -> FrameGrabber:
        gs = self.config.guidance.grabber
        if gs.backend == "sim":
            raise ValueError("grabber backend 'sim' needs the simulated world (run with --sim)")
        if gs.backend == "opencv":
            return open_grabber("opencv", device=gs.device, fps=gs.fps)
        return open_grabber("sequence", path=gs.device)

    def _on_robot_state(self, sample: zenoh.Sample) -> None:
        try:
            st = RobotState.model_validate_json(sample.payload.to_bytes())
        except ValueError:
            log.warning("unreadable robot state sample")
            return
        with self._state_lock:
            self._robot_state = st
            self._robot_state_t = time.monotonic()

    def robot_state(self) -> tuple[RobotState | None, float]:
        """The latest robot state and the monotonic time it was received."""
        with self._state_lock:
            return self._robot_state, self._robot_state_t

    def _publish_job(self, job: Job) -> None:
        if self.session is not None:
            self.session.put(
                self.keys.job_progress(job.id),
                encode(job.progress()),
                encoding=encoding_of(JobProgress),
            )

    def robot_client(self) -> RobotClient:
        """The robot service's client (an InternalError before the service has started)."""
        if self.robot is None:
            raise InternalError("the guidance service is not started (no robot client)")
        return self.robot

    def frame_source(self) -> FrameSource:
        if self.frames is None:
            raise InternalError("the guidance service is not started (no frame source)")
        return self.frames

    def _authorize_job(self, client: str, kind: str) -> None:
        """A job moves the robot as this service (a delegate of the robot's commander), so only
        the robot's commander, or anyone while no one commands it, may start one."""
        commander = self.robot_client().state().commander
        if commander is not None and commander != client:
            raise NotPermittedError(
                f"cannot start {kind}: the robot is commanded by {commander!r}; "
                "take_control first (it is logged)",
                {"commander": commander, "client": client},
            )

    def _authorize_cancel(self, client: str, job: Job) -> None:
        """A job is its starter's: another client cancels it only with the robot's command
        (the commander, or anyone while no one commands; take_control is logged); ``stop``
        stays open to anyone. An allowed cancel of another's job is logged."""
        commander = self.robot_client().state().commander
        if commander is not None and commander != client:
            raise NotPermittedError(
                f"cannot cancel job {job.id} ({job.kind}): {job.client!r} started it and "
                f"{commander!r} commands the robot; take_control first (it is logged), or "
                "stop the robot (anyone may)",
                {"job_id": job.id, "starter": job.client, "commander": commander,
                 "client": client},
            )  # fmt: skip
        log.warning("job %s (%s) of %s cancelled by %s (commander: %s)", job.id, job.kind,
                    job.client, client, commander or "no one")

    def _stop_robot(self, why: str) -> None:
        log.warning("stopping the robot: %s", why)
        self.robot_client().stop()

    def set_depth(self, depth_mm: float) -> bool:
        """Change the scanner's depth setting; False where this scanner cannot be driven."""
        if self.sim_world is not None:
            self.sim_world.depth_mm = float(depth_mm)
            return True
        return float(depth_mm) == self.current_depth()

    def current_depth(self) -> float:
        if self.sim_world is not None:
            return float(self.sim_world.depth_mm)
        return self.config.guidance.grabber.depth_mm

    def _trus_only(self, job: str) -> None:
        """The probe, needle, scan, target and validation jobs move a TRUS probe on its robot:
        refuse them at once, with nothing moved, on another robot model."""
        model = self.config.kinematics.model
        if model != "trus4":
            raise WrongStateError(
                f"{job} needs the TRUS robot: [kinematics] model = 'trus4' (this one is "
                f"{model!r}; a fixed-probe system has calibrate_handeye)",
                {"model": model, "job": job},
            )

    def _door(self, job: str, client: str, ready: bool = True) -> list[float]:
        """At the door of every job (daemon/guidance/door.py): no job running, ``client`` may
        start one, the robot enabled and homed (``ready``); returns its joints."""
        door.require_idle(self.jobs)
        st = door.require_ready(self.robot_client(), job, client, ready)
        return [j.position for j in st.joints]

    def _rejected(self, key: str, err: TrusbotError) -> None:
        log.warning("rejected %s: %s", key, err)

    def _commands(self) -> list[Command]:
        k = self.keys.guidance_cmd_base

        def frame(_r: EmptyRequest) -> FrameReply:
            f = self.frame_source().latest()
            if f is None:
                raise NotFoundError("no frame grabbed yet")
            return FrameReply(info=f.info, png_base64=base64.b64encode(png_bytes(f.image)).decode())

        def calibrate_probe(r: CalibrateProbeRequest) -> JobReply:
            self._trus_only("calibrate_probe")
            q0 = self._door("calibrate_probe", r.client)
            door.check_probe_depths(r.depth_mm, r.second_depth_mm, self.current_depth(),
                                    door.depth_settings(self.config, self.sim_world),
                                    drivable=self.sim_world is not None)
            job = ProbeCalibrationJob(
                self.config,
                self.robot_client().acting_for(r.client),
                self.frame_source(),
                self.kinematics,
                self.set_depth,
                self.current_depth,
                lambda result, prov, active: self.store.save("probe", result, prov,
                                                             activate=active),
            )
            lo, hi = door.box_corners(job._limits())  # the workspace within the joints' limits
            door.check_moves(self.config, [(lo, hi), (q0, lo), (q0, hi)], r.speed_scale,
                             "a move across the calibration workspace")
            started = self.jobs.start("calibrate_probe", lambda ctx: job.run(ctx, r), r.client)
            return JobReply(job=started.status())

        def calibrate_handeye(r: CalibrateHandEyeRequest) -> JobReply:
            if self.config.kinematics.model == "arm6":  # else refused below, naming the model
                self._door("calibrate_handeye", r.client)
                door.check_scanner(r.depth_mm, r.gain_db,
                                   door.depth_settings(self.config, self.sim_world),
                                   self.config, drivable=self.sim_world is not None)
            return JobReply(job=start_handeye_job(self, r).status())

        def volume(r: VolumeRequest) -> VolumeReply:
            path = scans_dir(self.config) / f"{r.name}.nrrd"
            if not path.is_file():
                raise NotFoundError(f"no scan {r.name!r}", {"field": "name", "name": r.name})
            try:
                return volume_reply(read_volume(path), r.name, MAX_REPLY_BYTES)
            except ValueError as exc:
                raise InvalidArgumentError(str(exc), {"field": "name", "name": r.name}) from None

        def jobs(r: JobRequest) -> JobsReply:
            if r.job_id is not None:
                return JobsReply(jobs=[self.jobs.get(r.job_id).status()], instance=self.instance)
            return JobsReply(jobs=[j.status() for j in self.jobs.list()], instance=self.instance)

        def cancel(r: JobRequest) -> JobReply:
            job = self.jobs.find(r.job_id)
            if job.state is JobState.RUNNING and r.client != job.client:
                self._authorize_cancel(r.client, job)
            return JobReply(job=self.jobs.cancel(job.id, by=r.client).status())

        def calibration(r: CalibrationRequest) -> CalibrationReply:
            if r.action == "list":
                return CalibrationReply(
                    calibrations=self.store.list(r.kind), active=self.store.active_ids()
                )
            if r.kind is None:
                raise InvalidArgumentError(
                    f"field 'kind' is required for {r.action}", {"field": "kind"}
                )
            if r.action == "use":
                if r.id is None:
                    raise InvalidArgumentError("field 'id' is required for use", {"field": "id"})
                require_activatable(self.store, r.kind, r.id, r.accept_out_of_bounds)
                self.store.use(r.kind, r.id)
            return CalibrationReply(
                calibration=self.store.load(r.kind, r.id), active=self.store.active_ids()
            )

        def scan_jobs(job: str, client: str) -> GuidanceJobs:
            self._trus_only(job)
            return GuidanceJobs(self.config, self.robot_client().acting_for(client),
                                self.frame_source(),
                                self.kinematics, self.store, self.current_depth)

        def scan(r: ScanRequest) -> JobReply:
            gj = scan_jobs("scan", r.client)
            plan = gj.plan_scan(r, self._door("scan", r.client))  # poses, grid, name: all now
            door.check_moves(self.config, door.scan_moves(plan.q0, plan.steps), r.speed_scale,
                             "a move of the scan")
            job = self.jobs.start("scan", lambda ctx: gj.scan(ctx, r, plan=plan), r.client)
            return JobReply(job=job.status())

        def calibrate_needle(r: CalibrateNeedleRequest) -> JobReply:
            gj = scan_jobs("calibrate_needle", r.client)
            door.check_needle(gj, r, self._door("calibrate_needle", r.client), self.limits)
            started = self.jobs.start(
                "calibrate_needle", lambda ctx: gj.calibrate_needle(ctx, r), r.client)
            return JobReply(job=started.status())

        def target(r: TargetRequest) -> JobReply:
            gj = scan_jobs("target", r.client)
            q0 = self._door("target", r.client, ready=r.move)
            door.check_target(gj, r, q0)  # the point, the guide and a solution, or refused
            require_targeting_chain(self.store, "target")
            job = self.jobs.start("target", lambda ctx: gj.target(ctx, r), r.client)
            return JobReply(job=job.status())

        def validate(r: ValidateRequest) -> JobReply:
            if self.sim_world is None:
                raise NotFoundError("validate runs the paper's experiments on the simulated "
                                    "world: start the services with --sim")
            gj = scan_jobs("validate", r.client)
            q0 = self._door("validate", r.client)
            slice_calibration(self.store, self.current_depth())
            gj.active_guide()
            require_targeting_chain(self.store, "validate")
            door.check_validation(gj, r, q0, self.limits)  # the experiments' poses
            world = self.sim_world
            started = self.jobs.start(
                "validate", lambda ctx: run_validation(ctx, gj, self.store, world, r), r.client)
            return JobReply(job=started.status())

        def sim_scene(r: SimSceneRequest) -> JobsReply:
            if self.sim_world is None:
                raise NotFoundError("sim_scene exists only on the simulator (--sim)")
            if self.jobs.running() is not None:
                raise BusyError("a job is running; the phantom cannot be swapped now")
            self.sim_world.set_scene(r.scene)
            return JobsReply(jobs=[])

        return [
            Command(k("frame"), EmptyRequest, frame),
            Command(k("volume"), VolumeRequest, volume),
            Command(k("scan"), ScanRequest, scan),
            Command(k("calibrate_needle"), CalibrateNeedleRequest, calibrate_needle),
            Command(k("target"), TargetRequest, target),
            Command(k("sim_scene"), SimSceneRequest, sim_scene),
            Command(k("validate"), ValidateRequest, validate),
            Command(k("calibrate_probe"), CalibrateProbeRequest, calibrate_probe),
            Command(k("calibrate_handeye"), CalibrateHandEyeRequest, calibrate_handeye),
            Command(k("jobs"), JobRequest, jobs),
            Command(k("cancel"), JobRequest, cancel),
            Command(k("calibration"), CalibrationRequest, calibration),
        ]

    def __exit__(self, *exc: object) -> None:
        self._stack.close()


__all__ = ["GuidanceService"]
