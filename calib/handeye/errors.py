"""Exceptions of the fixed-probe hand-eye calibration (one root, :class:`HandEyeError`)."""

from __future__ import annotations

import math

__all__ = ["HandEyeError", "ParallelLineError", "UnobservableError"]


class HandEyeError(ValueError):
    """Root of ``calib.handeye`` errors (bad inputs, degenerate geometry, bad pose sets)."""


class ParallelLineError(HandEyeError):
    """The instrument line D is parallel to the image plane Π (eq. 2: ``ᴾk_6ᵀ ᴾk_P ≈ 0``).

    index: which pose (0-based) of the batch; sin_angle: ``|ᴾk_6ᵀ ᴾk_P|``, the sine of the angle
    between the line and the plane; tol: the threshold it fell below.
    """

    def __init__(self, index: int, sin_angle: float, tol: float) -> None:
        self.index, self.sin_angle, self.tol = index, sin_angle, tol
        ang = math.degrees(math.asin(min(1.0, abs(sin_angle))))
        super().__init__(
            f"pose {index}: the instrument line is parallel to the image plane "
            f"(|k6·kP| = {sin_angle:.3g} < {tol:g}, i.e. {ang:.4g} deg from the plane); "
            f"eq. 2 has no intersection point M"
        )


class UnobservableError(HandEyeError):
    """The pose set leaves parameter ``parameter`` (a name of eq. 4) unobservable.

    rel_singular_value: the smallest singular value of the column-scaled Jacobian ``J_p``
    divided by the largest; direction: the (unit, column-scaled) null-space direction, one
    weight per parameter of eq. 4.
    """

    def __init__(self, parameter: str, rel_singular_value: float, tol: float,
                 direction: tuple[float, ...], detail: str = "") -> None:
        self.parameter = parameter
        self.rel_singular_value = rel_singular_value
        self.tol = tol
        self.direction = direction
        super().__init__(
            f"parameter {parameter!r} is not observable from this pose set: J_p is rank "
            f"deficient (smallest/largest singular value {rel_singular_value:.3g} < {tol:g}); "
            f"null direction (scaled) {[round(x, 3) for x in direction]}"
            + (f"; {detail}" if detail else "")
        )

