"""Validation math (IV-V): string grid, Table I, direct targeting, on exact synthetic data."""

from __future__ import annotations

import math

import numpy as np
import pytest

from calib.needle import Line3, fit_line_pca
from calib.reconstruct import Volume
from calib.transforms import hrot_x, hrot_z, trans
from calib.validation import (
    TABLE_I,
    TABLE_I_ORIENTATIONS_DEG,
    segment_blobs,
    segment_lines,
    string_grid_cad,
    string_grid_validation,
    targeting_table,
)


def _grid_lines(T: np.ndarray) -> list[Line3]:
    l0, l1 = string_grid_cad()
    return [Line3(T[:3, :3] @ ln.point + T[:3, 3], T[:3, :3] @ ln.direction) for ln in (*l0, *l1)]


def test_string_grid_exact_lines_give_zero_error() -> None:
    T = trans((40.0, -3.0, 55.0)) @ hrot_z(0.3) @ hrot_x(-0.2)
    lines = _grid_lines(T)
    rng = np.random.default_rng(1)
    res = string_grid_validation([lines[i] for i in rng.permutation(6)])
    assert len(res.angle_pairs) == 15 and len(res.distance_pairs) == 36
    assert sorted(set(np.round(res.true_angles_deg, 9))) == [0.0, 90.0]
    assert int(np.sum(np.isclose(res.true_angles_deg, 0.0))) == 6
    np.testing.assert_allclose(res.angles_deg, res.true_angles_deg, atol=1e-6)
    np.testing.assert_allclose(res.distances_mm, res.true_distances_mm, atol=1e-9)
    # the true distances are 20 mm multiples along the grid and their diagonals
    allowed = [20.0, 40.0, 20 * math.sqrt(2), 20 * math.sqrt(5), 40 * math.sqrt(2)]
    assert all(min(abs(d - a) for a in allowed) < 1e-9 for d in res.true_distances_mm)
    assert abs(res.angle_stats.accuracy) < 1e-6 and abs(res.distance_stats.accuracy) < 1e-9


def test_string_grid_detects_a_scale_error() -> None:
    T = trans((0.0, 0.0, 50.0))
    S = np.diag([1.01, 1.0, 1.0])  # 1 % too long along x
    lines = [Line3(S @ (T[:3, :3] @ ln.point + T[:3, 3]), S @ ln.direction)
             for ln in _grid_lines(np.eye(4))]
    res = string_grid_validation(lines)
    assert res.distance_stats.accuracy > 0.05  # distances grow


def test_table_i_reproduces_paper_accuracy_and_precision() -> None:
    rows = np.array(TABLE_I)
    assert len(TABLE_I_ORIENTATIONS_DEG) == 12
    tab = targeting_table(rows[:, :3], np.zeros((12, 3)),
                          [f"{a:g}/{b:g}/{c:g}" for a, b, c in TABLE_I_ORIENTATIONS_DEG])
    np.testing.assert_allclose(tab.rows[:, 3], rows[:, 3], atol=1e-3)
    np.testing.assert_allclose(tab.accuracy, [0.149, 0.019, -1.453, 2.356], atol=1.5e-3)
    np.testing.assert_allclose(tab.precision, [1.528, 1.283, 0.789, 0.937], atol=1.5e-3)
    assert "| Accuracy |" in tab.markdown("Ry/Rx/Rz [deg]")


def _synthetic_volume() -> tuple[Volume, np.ndarray]:
    sp = 0.5
    n = (80, 80, 80)
    ijk = np.indices(n).reshape(3, -1).T * sp
    data = np.full(n, 100.0)
    rng = np.random.default_rng(2)
    centres = np.array([[8.0, 8.0, 8.0], [32.0, 8.0, 32.0], [8.0, 32.0, 32.0],
                        [32.0, 32.0, 8.0], [20.0, 20.0, 20.0], [8.0, 20.0, 8.0]])
    for i, c in enumerate(centres):
        r = 2.5 + 0.2 * i
        inside = np.linalg.norm(ijk - c, axis=1) <= r
        data.reshape(-1)[inside] = 160.0 if i % 2 else 40.0
    data += rng.normal(0.0, 10.0, n)
    vol = Volume(np.clip(data, 0, 255).astype(np.uint8), np.full(3, sp), np.array([5.0, -3.0, 1.0]))
    return vol, centres + vol.origin_mm


def test_blobs_and_direct_targeting_errors() -> None:
    vol, truth = _synthetic_volume()
    blobs = segment_blobs(vol, 6, min_volume_mm3=50.0)
    assert len(blobs) == 6
    found = np.array([b.centre_R_mm for b in blobs])
    from calib.validation import match_points

    idx, dist = match_points(found, truth)
    assert dist.max() < 0.3
    tips = truth[idx] + np.array([1.0, 0.0, 0.0])  # needle placed 1 mm off in x
    tab = targeting_table(tips, truth[idx])
    assert tab.accuracy[3] == pytest.approx(1.0) and tab.precision[3] == pytest.approx(0.0)


def test_segment_lines_from_volume() -> None:
    sp = 0.5
    n = (60, 60, 20)
    data = np.zeros(n, dtype=np.uint8)
    for j in (15, 30, 45):
        data[5:55, j, 5] = 200
        data[j, 5:55, 14] = 200
    vol = Volume(data, np.full(3, sp), np.zeros(3))
    lines = segment_lines(vol, 6, threshold=100)
    res = string_grid_validation(lines, spacing_mm=7.5, layer_gap_mm=4.5)
    np.testing.assert_allclose(res.angles_deg, res.true_angles_deg, atol=1e-6)
    np.testing.assert_allclose(res.distances_mm, res.true_distances_mm, atol=1e-6)
    assert fit_line_pca(np.array([[0, 0, 0], [1, 0, 0.0]])).length_mm == 1.0
