"""The requests' configuration-dependent bounds (``protocol.limits.RequestLimits``) derived
from the robot's configuration, for both services' doors."""

from __future__ import annotations

from config.models import RobotConfig
from protocol.limits import JointBounds, RequestLimits


def request_limits(config: RobotConfig) -> RequestLimits:
    """Joint limits (rad, mm), loop period and longest move of ``config``; a TRUS robot's
    scans step rz (rotary) and d (linear)."""
    names = [j.name for j in config.joints]
    scan_joints = (
        {"rotary": names.index("rz"), "linear": names.index("d")}
        if config.kinematics.model == "trus4" else {}
    )
    return RequestLimits(
        joints=tuple(
            JointBounds(name=j.name, unit="rad" if j.unit == "rad" else "mm", lower=j.lower,
                        upper=j.upper)
            for j in config.joints
        ),
        loop_period_s=1.0 / config.loop.rate_hz,
        max_move_duration_s=config.loop.max_move_s,
        scan_joints=scan_joints,
    )
