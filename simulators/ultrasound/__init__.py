"""Ultrasound image formation for a linear (sagittal) TRUS array, with phantoms and truth.

Quick use::

    sim = UltrasoundSimulator(plane_tank_scene(), ProbeModel(), seed=1)
    T_W_P = probe_pose_for_plane(sim.probe, sim.scene.phantoms[0], 30.0, np.deg2rad(5))
    image, truth = sim.render(T_W_P, depth_mm=60.0, gain_db=0.0)
"""

from simulators.ultrasound.phantoms import (
    BeamModel,
    PlaneRig,
    ScatterBox,
    Scene,
    Sphere,
    TrueBlob,
    TrueLine,
    TrueSegment,
    Tube,
    gelatin_scene,
    plane_tank_scene,
    rod_scene,
    string_grid,
    string_grid_scene,
    stylet_scene,
)
from simulators.ultrasound.poses import (
    image_pose_for_plane,
    image_pose_for_point,
    probe_pose_for_plane,
)
from simulators.ultrasound.probe import (
    FRAME_HEIGHT_PX,
    FRAME_WIDTH_PX,
    PIXEL_ASPECT,
    DepthSetting,
    ProbeModel,
    make_pose,
    rotation_xyz,
)
from simulators.ultrasound.simulator import RenderTruth, UltrasoundSimulator

__all__ = [
    "FRAME_HEIGHT_PX",
    "FRAME_WIDTH_PX",
    "PIXEL_ASPECT",
    "BeamModel",
    "DepthSetting",
    "PlaneRig",
    "ProbeModel",
    "RenderTruth",
    "ScatterBox",
    "Scene",
    "Sphere",
    "TrueBlob",
    "TrueLine",
    "TrueSegment",
    "Tube",
    "UltrasoundSimulator",
    "gelatin_scene",
    "image_pose_for_plane",
    "image_pose_for_point",
    "make_pose",
    "plane_tank_scene",
    "probe_pose_for_plane",
    "rod_scene",
    "rotation_xyz",
    "string_grid",
    "string_grid_scene",
    "stylet_scene",
]
