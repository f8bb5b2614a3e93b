"""Statistics that compare a simulated B-mode frame with a real one.

The simulator is only worth its results if its frames look, to a detector, like a scanner's.
These measure what the detectors depend on, each in physical units so that frames of different
probes, depths and pixel sizes compare:

- ``speckle_grain_mm``: full width at half maximum of the speckle's autocorrelation along u
  (lateral) and v (axial), in mm, on a homogeneous region after removing its slow trend
  (a Gaussian high-pass) so that tissue structure does not widen it;
- ``speckle_contrast``: standard deviation over mean of the gray levels of such a region (for
  log-compressed, fully developed speckle it is set by the dynamic range: 5.57 dB of Rayleigh
  speckle over the gray levels per dB, divided by the mean level);
- ``echo_size_mm``: widths (mm) above half height of a compact echo (a wire's cross-section:
  the system's point spread function, as the scanner shows it, saturation included) across
  and along the beam;
- ``background_level``: median and 95th percentile of a water background (the noise floor as
  the scanner leaves it after its reject level).

The reference figures for trusbot's default simulator come from PLUS Toolkit's recordings
(tests/data/plus) and are checked by tests/test_sim_realism.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class SpeckleGrain:
    """Speckle autocorrelation FWHM (mm) across (lateral, u) and along (axial, v) the beam."""

    lateral_mm: float
    axial_mm: float


def _fwhm_1d(profile: NDArray[np.float64]) -> float:
    """Full width at half maximum (samples) of a symmetric autocorrelation from lag 0."""
    below = np.flatnonzero(profile < 0.5)
    if below.size == 0:
        return float(2 * profile.size)
    k = int(below[0])
    a, b = float(profile[k - 1]), float(profile[k])
    return 2.0 * (k - 1 + (a - 0.5) / (a - b))


def speckle_grain_mm(region: NDArray[np.uint8], spacing_mm: tuple[float, float],
                     detrend_mm: float = 4.0) -> SpeckleGrain:
    """Autocorrelation FWHM of a speckle region (H, W), spacing (s_u, s_v) mm/px."""
    r = region.astype(np.float64)
    sig = (detrend_mm / spacing_mm[0], detrend_mm / spacing_mm[1])
    r = r - cv2.GaussianBlur(r, (0, 0), sigmaX=sig[0], sigmaY=sig[1])
    r -= r.mean()
    f = np.fft.fft2(r, s=(2 * r.shape[0], 2 * r.shape[1]))
    ac = np.fft.ifft2(np.abs(f) ** 2).real
    ac /= ac[0, 0]
    return SpeckleGrain(_fwhm_1d(ac[0, :r.shape[1]]) * spacing_mm[0],
                        _fwhm_1d(ac[:r.shape[0], 0]) * spacing_mm[1])


def speckle_contrast(region: NDArray[np.uint8]) -> float:
    """Standard deviation over mean of a region's gray levels."""
    r = region.astype(np.float64)
    return float(r.std() / max(r.mean(), 1e-9))


def echo_size_mm(image: NDArray[np.uint8], centre_px: tuple[float, float],
                 spacing_mm: tuple[float, float], background: float,
                 reach_px: int = 30) -> tuple[float, float]:
    """(lateral, axial) widths in mm above half height of the echo around ``centre_px``: the
    run of pixels above halfway from ``background`` to the peak through the peak, along the
    peak's row and column."""
    h, w = image.shape
    u, v = round(centre_px[0]), round(centre_px[1])
    u0, u1 = max(u - reach_px, 0), min(u + reach_px + 1, w)
    v0, v1 = max(v - reach_px, 0), min(v + reach_px + 1, h)
    patch = image[v0:v1, u0:u1].astype(np.float64)
    pv, pu = np.unravel_index(int(np.argmax(patch)), patch.shape)
    half = 0.5 * (float(patch[pv, pu]) + background)

    def run(line: NDArray[np.float64], k: int) -> int:
        lo = hi = k
        while lo > 0 and line[lo - 1] > half:
            lo -= 1
        while hi < line.size - 1 and line[hi + 1] > half:
            hi += 1
        return hi - lo + 1

    return run(patch[pv], int(pu)) * spacing_mm[0], run(patch[:, pu], int(pv)) * spacing_mm[1]


def median_along(image: NDArray[np.uint8], a: tuple[float, float],
                 b: tuple[float, float]) -> float:
    """Median gray level at 64 points from ``a`` to ``b`` (px, clipped to the frame): whether
    a found line lies on a bright echo."""
    t = np.linspace(0.0, 1.0, 64)
    u = np.clip(np.rint(a[0] + t * (b[0] - a[0])), 0, image.shape[1] - 1).astype(int)
    v = np.clip(np.rint(a[1] + t * (b[1] - a[1])), 0, image.shape[0] - 1).astype(int)
    return float(np.median(image[v, u]))


def background_level(region: NDArray[np.uint8]) -> tuple[float, float]:
    """(median, 95th percentile) gray level of a background region."""
    return float(np.median(region)), float(np.percentile(region, 95.0))
