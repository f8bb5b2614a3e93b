"""What a FIXED probe sees of the instrument rod a 6-DoF arm holds (Vitrani & Morel, II-A).

The second paper's system: the probe is fixed in the robot's base frame R (= F_0 = the world W
here) at a TRUE pose ``T_R_I_true`` of its image frame I (origin at the isocenter O); the arm
(:class:`calib.arm6.Arm6`) carries a 3 mm rod along ``k_6`` whose tip is ``tip_offset_mm`` from
``O_6``.  The simulated drives publish their true joints on ``sim/robot/joints``; this world
follows them, puts the rod at ``T_0_6(q_true)`` and renders the probe's frame with the
ultrasound simulator (speckle, thick beam, PSF): the rod is a blob where its axis crosses the
image plane.  The scanner has its own settings: ``depth_mm`` (scales about O, the field of
view) and ``gain_db`` (a brighter, larger blob whose centre does not move).

Ground truth, for tests and reports only (the guidance service never reads it):
:attr:`T_R_I_true`, :meth:`truth_params` (the 8 parameters of eq. 4 at a depth setting, with
``P`` the image-plane point at pixel (0, 0) and ``k = 1/s``), :meth:`render_truth`.

The true pose differs from the user's nominal (the config's ``[guidance.handeye]``) by
:data:`DEFAULT_MOUNTING_ERROR`, as a probe clamped in a tank differs from its ruler
measurement: a calibration that merely returned the nominal would fail the tests.
"""

from __future__ import annotations

import json
import math
import threading
import time
from types import MappingProxyType

import numpy as np
import zenoh
from numpy.typing import NDArray

from calib.arm6 import Arm6
from calib.handeye import HandEyeParams
from calib.transforms import invert_pose, rot_x, rot_y, rot_z, trans
from config.kinematics import arm6_from_config
from config.models import RobotConfig
from protocol.errors import InvalidArgumentError
from protocol.keys import Keys
from simulators.ultrasound import (
    PIXEL_ASPECT,
    DepthSetting,
    ProbeModel,
    RenderTruth,
    UltrasoundSimulator,
    rod_scene,
)

__all__ = [
    "DEFAULT_MOUNTING_ERROR",
    "TRUE_DISPLAY_ROWS",
    "SimFixedProbeWorld",
    "fixed_probe_model",
    "fixed_probe_world_from_config",
    "nominal_T_R_I",
]

FloatArray = NDArray[np.float64]

DEFAULT_MOUNTING_ERROR: tuple[tuple[float, float, float], tuple[float, float, float]] = (
    (3.0, -4.0, 2.5), (1.5, -2.0, 2.5))
"""True mounting minus nominal: translation of I in I (mm), then XYZ Euler angles (deg)."""


TRUE_DISPLAY_ROWS = 485.0
"""The fixed-probe scanner maps its depth range onto 485 display rows, where the nominal scales
(``[guidance.probe_cad]``: depth / 500 mm per px) assume 500: its true k_x, k_y are 3 % larger
than the nominal ones, so the calibration must find them."""


def fixed_probe_model(display_rows: float = TRUE_DISPLAY_ROWS) -> ProbeModel:
    """The TRUS probe model of :mod:`simulators.ultrasound` with ``display_rows`` rows of depth
    (depth settings 40, 60, 80, 100 mm; s_y = D / rows, s_x = s_y · 59/54)."""
    depths = {d: DepthSetting(d, d / display_rows * PIXEL_ASPECT, d / display_rows)
              for d in (40.0, 60.0, 80.0, 100.0)}
    return ProbeModel(depths=MappingProxyType(depths))


def nominal_T_R_I(position_mm: tuple[float, float, float],
                  euler_xyz_deg: tuple[float, float, float]) -> FloatArray:
    """``T_R_I`` from the isocenter in R and ``R_R_I = Rx·Ry·Rz`` of the angles (deg)."""
    rx, ry, rz = (math.radians(a) for a in euler_xyz_deg)
    T = np.eye(4)
    T[:3, :3] = rot_x(rx) @ rot_y(ry) @ rot_z(rz)
    T[:3, 3] = position_mm
    return T


def _perturb(T: FloatArray, error: tuple[tuple[float, float, float],
                                          tuple[float, float, float]]) -> FloatArray:
    d, a = error
    rx, ry, rz = (math.radians(x) for x in a)
    D = trans(d)
    D[:3, :3] = rot_x(rx) @ rot_y(ry) @ rot_z(rz)
    return T @ D


class SimFixedProbeWorld:
    """Renders the fixed probe's view of the arm's rod; ``render(now)`` feeds a SimGrabber."""

    def __init__(
        self,
        arm: Arm6,
        T_R_I_nominal: FloatArray,
        *,
        seed: int = 1,
        depth_mm: float = 80.0,
        gain_db: float = 0.0,
        rod_diameter_mm: float = 3.0,
        rod_length_mm: float = 300.0,
        mounting_error: tuple[tuple[float, float, float], tuple[float, float, float]] = (
            DEFAULT_MOUNTING_ERROR),
        probe: ProbeModel | None = None,
        q_start: FloatArray | None = None,
    ) -> None:
        self.arm = arm
        self.probe = probe or ProbeModel()
        self.depth_mm = float(depth_mm)
        self.gain_db = float(gain_db)
        self.rod_diameter_mm = float(rod_diameter_mm)
        self.rod_length_mm = float(rod_length_mm)
        self.T_R_I_true: FloatArray = _perturb(np.asarray(T_R_I_nominal, dtype=np.float64),
                                               mounting_error)
        self.T_W_R: FloatArray = np.eye(4)  # the arm's base is the world frame
        self.T_W_P: FloatArray = self.T_R_I_true @ invert_pose(self.probe.T_P_I)
        self._lock = threading.Lock()
        self._fresh = threading.Condition()
        self._following = False
        self._q_true: FloatArray = (np.zeros(6) if q_start is None
                                    else np.asarray(q_start, dtype=np.float64).copy())
        self._q_time: float | None = None
        self.sim = UltrasoundSimulator(rod_scene(), self.probe, seed=seed)
        self.scene_name = "rod"
        self._sub: zenoh.Subscriber[None] | None = None

    # -- ground truth -------------------------------------------------------------------------
    def truth_params(self, depth_mm: float | None = None) -> HandEyeParams:
        """The 8 parameters of eq. 4 at ``depth_mm`` (default the current setting):
        ``T_P_0 = Tr(O_u s_x, O_v s_y, 0) · T_I_R`` and ``k = 1 / s``."""
        sx, sy = self.probe.scales(self.depth_mm if depth_mm is None else depth_mm)
        Ou, Ov = self.probe.isocenter_px
        return HandEyeParams.from_pose(trans((Ou * sx, Ov * sy, 0.0))
                                       @ invert_pose(self.T_R_I_true), 1.0 / sx, 1.0 / sy)

    def true_joints(self) -> FloatArray:
        with self._lock:
            return self._q_true.copy()

    def _scene_at(self, q: FloatArray) -> None:
        T = self.arm.fk(q)
        k = T[:3, 2]
        tip = T[:3, 3] + self.arm.tip_offset_mm * k
        self.sim.scene = rod_scene((float(tip[0]), float(tip[1]), float(tip[2])),
                                   (float(k[0]), float(k[1]), float(k[2])),
                                   self.rod_length_mm, self.rod_diameter_mm)

    def render_truth(self) -> RenderTruth:
        """The true blob (where the rod's axis crosses the plane, in px) at the current pose."""
        q = self.true_joints()
        with self._lock:
            self._scene_at(q)
            return self.sim.truth(self.T_W_P, self.depth_mm, self.gain_db)

    # -- the fixed-probe world has one phantom ------------------------------------------------
    def set_scene(self, name: str) -> None:
        if name != "rod":
            raise InvalidArgumentError(
                f"the fixed-probe world shows the instrument rod only, not {name!r}",
                {"field": "scene"})

    # -- following the simulated drives -------------------------------------------------------
    def follow(self, session: zenoh.Session, keys: Keys) -> None:
        """Track the true joints published by the simulated drives."""
        self._following = True

        def on_truth(sample: zenoh.Sample) -> None:
            msg = json.loads(sample.payload.to_bytes())
            with self._fresh:
                with self._lock:
                    self._q_true = np.asarray(msg["q_true"], dtype=np.float64)
                self._q_time = float(msg["mono_time"])
                self._fresh.notify_all()

        self._sub = session.declare_subscriber(keys.sim("robot", "joints"), on_truth)

    def set_true_joints(self, q: FloatArray) -> None:
        with self._fresh:
            with self._lock:
                self._q_true = np.asarray(q, dtype=np.float64).copy()
            self._q_time = time.monotonic()
            self._fresh.notify_all()

    def _wait_fresh_truth(self, t: float, timeout_s: float = 0.25) -> None:
        if not self._following:
            return
        deadline = time.monotonic() + timeout_s
        with self._fresh:
            while self._q_time is None or self._q_time < t:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return
                self._fresh.wait(remaining)

    def render(self, now: float) -> tuple[NDArray[np.uint8], None, float]:
        """SimGrabber callback: (image, no pose — the guidance service pairs frames with the
        robot's measured state —, depth setting)."""
        self._wait_fresh_truth(time.monotonic())
        q = self.true_joints()
        with self._lock:
            self._scene_at(q)
            depth = self.depth_mm
            image, _truth = self.sim.render(self.T_W_P, depth_mm=depth, gain_db=self.gain_db)
        return image, None, depth

    def close(self) -> None:
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None


def fixed_probe_world_from_config(config: RobotConfig) -> SimFixedProbeWorld:
    """The fixed-probe world of an ``arm6`` configuration: the configured arm and rod, the
    probe at the nominal ``[guidance.handeye]`` pose plus :data:`DEFAULT_MOUNTING_ERROR`, the
    scanner (:func:`fixed_probe_model`) at ``[guidance.grabber]`` depth and gain, the arm at its
    home joints."""
    h = config.guidance.handeye
    return SimFixedProbeWorld(
        arm6_from_config(config),
        nominal_T_R_I(h.nominal_position_mm, h.nominal_euler_xyz_deg),
        seed=config.sim.seed,
        depth_mm=config.guidance.grabber.depth_mm,
        gain_db=config.guidance.grabber.gain_db,
        rod_diameter_mm=config.kinematics.instrument_diameter_mm,
        q_start=np.array([j.home_position * j.to_internal for j in config.joints]),
        probe=fixed_probe_model(),
    )
