"""What the simulated TRUS probe sees: the ultrasound simulator at the robot's TRUE pose.

The simulated drives publish their true joint positions on ``sim/robot/joints``; this world
subscribes to them (only simulators read ``sim/`` keys), computes the true probe pose
``T_W_P = T_W_R · T_R_P(q_true)`` with the world's own true kinematics, and renders the active
phantom. The robot base sits in the tank so that at q = 0 the phantom is in view: for the plane
rig the plane is imaged ``plane_depth_mm`` deep at normal incidence.

Ground truth (the probe model's ``T_P_I``, scales, isocenter, ``T_W_R``, phantom poses) is
exposed for tests and reports; the guidance service never reads it.
"""

from __future__ import annotations

import json
import threading
import time
from typing import Literal

import numpy as np
import zenoh
from numpy.typing import NDArray

from calib.kinematics import TrusKinematics
from protocol.keys import Keys
from simulators.ultrasound import (
    ProbeModel,
    Scene,
    UltrasoundSimulator,
    gelatin_scene,
    plane_tank_scene,
    probe_pose_for_plane,
    string_grid_scene,
    stylet_scene,
)

SceneName = Literal["plane", "grid", "gelatin", "stylet"]
SCENES: tuple[str, ...] = ("plane", "grid", "gelatin", "stylet")


def make_scene(name: str, water_speed_m_s: float = 1540.0) -> Scene:
    """A scene by name; the plane rig's tank is water of ``water_speed_m_s``.  (The string
    grid is simulated at 1540 m/s: the validation does not correct its water tank yet.)"""
    if name == "plane":
        scene = plane_tank_scene()
        scene.speed_of_sound_m_s = float(water_speed_m_s)
        return scene
    if name == "grid":
        return string_grid_scene()
    if name == "gelatin":
        return gelatin_scene()
    if name == "stylet":
        return stylet_scene()
    raise ValueError(f"scene {name!r} is not one of {', '.join(SCENES)}")


class SimProbeWorld:
    """Renders the probe's view at the true robot pose; ``render(now)`` feeds a SimGrabber."""

    def __init__(
        self,
        kinematics: TrusKinematics,
        scene: str = "plane",
        seed: int = 1,
        depth_mm: float = 60.0,
        gain_db: float = 0.0,
        plane_depth_mm: float = 35.0,
        probe: ProbeModel | None = None,
        water_speed_m_s: float = 1540.0,
    ) -> None:
        self.kinematics = kinematics
        self.water_speed_m_s = float(water_speed_m_s)
        self.probe = probe or ProbeModel()
        self.depth_mm = depth_mm
        self.gain_db = gain_db
        self._lock = threading.Lock()
        self._fresh = threading.Condition()
        self._following = False
        self._q_true: NDArray[np.float64] = np.zeros(4)
        self._q_time: float | None = None
        self.sim = UltrasoundSimulator(make_scene("plane"), self.probe, seed=seed)
        plane = self.sim.scene.phantoms[0]
        # T_W_R: at q = 0 the plane is imaged plane_depth_mm deep at normal incidence.
        T_W_P0 = probe_pose_for_plane(self.probe, plane, plane_depth_mm, 0.0)  # type: ignore[arg-type]
        self.T_W_R: NDArray[np.float64] = T_W_P0 @ np.linalg.inv(kinematics.fk(np.zeros(4)))
        self.scene_name = "plane"
        # The TRUE needle guide in P: a needle inserted through it runs about 14° off the probe
        # axis, in the image plane; q is the tip of the fully inserted 200 mm calibration needle.
        g = np.array([0.25, 0.0, 1.0])
        self.true_guide_g_P: NDArray[np.float64] = g / np.linalg.norm(g)
        self.true_guide_q_P: NDArray[np.float64] = np.array([35.0, 0.3, 45.0])
        self.set_scene(scene)
        self._sub: zenoh.Subscriber[None] | None = None

    def set_scene(self, name: str) -> None:
        """Swap the phantom in the tank, placed as a lab technician would at the probe's
        current true pose: the plane rig stays in the tank; the gelatin block in front of the
        probe (centre 30 mm deep, mid-array); the stylet segment implanted through the TRUE
        needle guide (its distal end at the guide's q, 25 mm along g)."""
        if name == "plane":
            scene = make_scene("plane", self.water_speed_m_s)
            self.phantom_pose_W = None
        else:
            T_W_P = self.true_T_W_P() if hasattr(self, "_q_true") else np.eye(4)
            if name == "gelatin":
                T_W_B = T_W_P.copy()
                T_W_B[:3, 3] = (T_W_P @ np.array([40.6, 0.0, 31.4, 1.0]))[:3]
                scene = gelatin_scene(T_W_B)
                self.phantom_pose_W = T_W_B
            elif name == "stylet":
                g_W = T_W_P[:3, :3] @ self.true_guide_g_P
                tip_W = (T_W_P @ np.append(self.true_guide_q_P, 1.0))[:3]
                p0 = tip_W - 25.0 * g_W
                scene = stylet_scene((float(p0[0]), float(p0[1]), float(p0[2])),
                                     (float(g_W[0]), float(g_W[1]), float(g_W[2])))
                self.phantom_pose_W = None
            else:
                scene = make_scene(name)
                self.phantom_pose_W = None
        with self._lock:
            self.sim.scene = scene
            self.scene_name = name

    phantom_pose_W: NDArray[np.float64] | None = None

    def true_inclusions_R(self) -> list[NDArray[np.float64]]:
        """Centres of the gelatin's inclusions in R (ground truth for targeting tests)."""
        from simulators.ultrasound import Sphere

        T_R_W = np.linalg.inv(self.T_W_R)
        return [(T_R_W @ np.append(np.asarray(p.centre_W), 1.0))[:3]
                for p in self.sim.scene.phantoms if isinstance(p, Sphere)]

    def follow(self, session: zenoh.Session, keys: Keys) -> None:
        """Track the true joints published by the simulated drives."""

        self._following = True

        def on_truth(sample: zenoh.Sample) -> None:
            msg = json.loads(sample.payload.to_bytes())
            with self._fresh:
                self._q_true = np.asarray(msg["q_true"], dtype=np.float64)
                self._q_time = float(msg["mono_time"])  # the drives' time (one host clock)
                self._fresh.notify_all()

        self._sub = session.declare_subscriber(keys.sim("robot", "joints"), on_truth)

    def set_true_joints(self, q: NDArray[np.float64]) -> None:
        with self._fresh:
            self._q_true = np.asarray(q, dtype=np.float64)
            self._q_time = time.monotonic()
            self._fresh.notify_all()

    def _wait_fresh_truth(self, t: float, timeout_s: float = 0.25) -> None:
        """Wait until the true joints are known at or after ``t``: a frame must show the probe
        where it IS, even when the truth stream lags on a loaded machine."""
        if not self._following:
            return
        deadline = time.monotonic() + timeout_s
        with self._fresh:
            while self._q_time is None or self._q_time < t:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return
                self._fresh.wait(remaining)

    def true_T_W_P(self) -> NDArray[np.float64]:
        with self._lock:
            q = self._q_true.copy()
        return self.T_W_R @ self.kinematics.fk(q)

    def render(self, now: float) -> tuple[NDArray[np.uint8], None, float]:
        """SimGrabber callback: (image, no pose — the guidance service pairs frames with the
        robot's measured state —, depth setting)."""
        self._wait_fresh_truth(time.monotonic())
        T_W_P = self.true_T_W_P()
        with self._lock:
            image, _truth = self.sim.render(T_W_P, depth_mm=self.depth_mm, gain_db=self.gain_db)
        return image, None, self.depth_mm

    def close(self) -> None:
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None
