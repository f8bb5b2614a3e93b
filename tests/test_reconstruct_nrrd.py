"""NRRD write/read round trip (drivers.volume_io)."""

from __future__ import annotations

from pathlib import Path

import nrrd  # type: ignore[import-untyped]
import numpy as np
import pytest

from calib.reconstruct import Volume
from calib.transforms import hrot_x, hrot_z, trans
from drivers.volume_io import read_volume, write_volume


def _vol(directions: np.ndarray) -> Volume:
    rng = np.random.default_rng(7)
    data = rng.integers(0, 256, (7, 5, 3), dtype=np.uint8)
    return Volume(data, np.array([0.5, 0.25, 1.5]), np.array([-12.25, 3.5, 40.125]), directions,
                  None, {"calibration_id": "cal-0007", "method": "nearest"})


def test_round_trip_exact(tmp_path: Path) -> None:
    v = _vol(np.eye(3))
    p = write_volume(tmp_path / "scan.nrrd", v)
    r = read_volume(p)
    np.testing.assert_array_equal(r.data, v.data)
    assert r.data.dtype == np.uint8
    np.testing.assert_array_equal(r.spacing_mm, v.spacing_mm)
    np.testing.assert_array_equal(r.origin_mm, v.origin_mm)
    np.testing.assert_array_equal(r.directions, v.directions)
    assert r.metadata["calibration_id"] == "cal-0007" and r.metadata["frame"] == "R"
    _, hdr = nrrd.read(str(p))
    assert hdr["space"] == "left-posterior-superior"
    assert list(hdr["sizes"]) == [7, 5, 3]


def test_round_trip_rotated_with_lps_map(tmp_path: Path) -> None:
    D = (hrot_z(0.4) @ hrot_x(-0.2))[:3, :3]
    v = _vol(D)
    T_LPS_R = trans((10.0, -5.0, 2.0)) @ hrot_z(np.pi)
    r = read_volume(write_volume(tmp_path / "rot.nrrd", v, T_LPS_R=T_LPS_R))
    np.testing.assert_array_equal(r.data, v.data)
    np.testing.assert_allclose(r.spacing_mm, v.spacing_mm, rtol=1e-14)
    np.testing.assert_allclose(r.origin_mm, v.origin_mm, atol=1e-12)
    np.testing.assert_allclose(r.directions, v.directions, atol=1e-14)
    # a voxel maps to the same R point
    np.testing.assert_allclose(r.voxel_to_R([3, 2, 1]), v.voxel_to_R([3, 2, 1]), atol=1e-12)


def test_no_clobber(tmp_path: Path) -> None:
    v = _vol(np.eye(3))
    write_volume(tmp_path / "a.nrrd", v)
    with pytest.raises(FileExistsError):
        write_volume(tmp_path / "a.nrrd", v)
    write_volume(tmp_path / "a.nrrd", v, overwrite=True)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a.nrrd"]
