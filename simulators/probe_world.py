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


def make_scene(name: str) -> Scene:
    if name == "plane":
        return plane_tank_scene()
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
    ) -> None:
        self.kinematics = kinematics
        self.probe = probe or ProbeModel()
        self.depth_mm = depth_mm
        self.gain_db = gain_db
        self._lock = threading.Lock()
        self._q_true: NDArray[np.float64] = np.zeros(4)
        self._q_time: float | None = None
        self.sim = UltrasoundSimulator(make_scene("plane"), self.probe, seed=seed)
        plane = self.sim.scene.phantoms[0]
        # T_W_R: at q = 0 the plane is imaged plane_depth_mm deep at normal incidence.
        T_W_P0 = probe_pose_for_plane(self.probe, plane, plane_depth_mm, 0.0)  # type: ignore[arg-type]
        self.T_W_R: NDArray[np.float64] = T_W_P0 @ np.linalg.inv(kinematics.fk(np.zeros(4)))
        self.scene_name = "plane"
        self.set_scene(scene)
        self._sub: zenoh.Subscriber[None] | None = None

    def set_scene(self, name: str) -> None:
        """Swap the phantom in the tank (as a lab technician would)."""
        scene = make_scene(name)
        with self._lock:
            self.sim.scene = scene
            self.scene_name = name

    def follow(self, session: zenoh.Session, keys: Keys) -> None:
        """Track the true joints published by the simulated drives."""

        def on_truth(sample: zenoh.Sample) -> None:
            msg = json.loads(sample.payload.to_bytes())
            with self._lock:
                self._q_true = np.asarray(msg["q_true"], dtype=np.float64)
                self._q_time = time.monotonic()

        self._sub = session.declare_subscriber(keys.sim("robot", "joints"), on_truth)

    def set_true_joints(self, q: NDArray[np.float64]) -> None:
        with self._lock:
            self._q_true = np.asarray(q, dtype=np.float64)
            self._q_time = time.monotonic()

    def true_T_W_P(self) -> NDArray[np.float64]:
        with self._lock:
            q = self._q_true.copy()
        return self.T_W_R @ self.kinematics.fk(q)

    def render(self, now: float) -> tuple[NDArray[np.uint8], None, float]:
        """SimGrabber callback: (image, no pose — the guidance service pairs frames with the
        robot's measured state —, depth setting)."""
        T_W_P = self.true_T_W_P()
        with self._lock:
            image, _truth = self.sim.render(T_W_P, depth_mm=self.depth_mm, gain_db=self.gain_db)
        return image, None, self.depth_mm

    def close(self) -> None:
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None
