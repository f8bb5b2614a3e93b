"""Offline hand-eye files and CLI (daemon.handeye_files, client.handeye_cli) on synthetic data
from a known truth through calib.handeye.model.predict: exact and noisy recovery, held-out
validation, bad files naming the field, overwrite refusal, predict/reach round trip."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from calib.arm6 import Arm6
from calib.handeye import PARAM_NAMES, HandEyeParams, plan_poses, predict
from calib.transforms import homogeneous, invert_pose, rot_x, rot_y, rot_z, trans
from client.handeye_cli import calib_handeye_command, handeye_app
from daemon.handeye_files import (
    HandEyeObservations,
    linear_initial_guess,
    render_schema,
    solve_observations,
)
from protocol.errors import InvalidArgumentError

ARM = Arm6(tip_offset_mm=300.0)
Q_HOME = np.array([0.0, -1.6, 1.6, -1.6, -1.6, 0.0])
# The rig of tests/test_calib_handeye.py: horizontal image plane 120 mm above the base, r_z ≈ 175°.
_SX, _SY, _OU, _OV = 0.12 * 59.0 / 54.0, 0.12, 361.37, 44.62
_T_W_I = homogeneous(rot_z(math.radians(175)) @ rot_x(math.pi) @ rot_x(math.radians(2))
                     @ rot_y(math.radians(-3)), (420.0, -60.0, 120.0))
TRUTH = HandEyeParams.from_pose(trans((_OU * _SX, _OV * _SY, 0.0)) @ invert_pose(_T_W_I),
                                1.0 / _SX, 1.0 / _SY)
_HW = 27.5 / _SX
REGION = (_OU - 0.8 * _HW, _OV + 9.0 / _SY, _OU + 0.8 * _HW, _OV + 51.0 / _SY)

runner = CliRunner()


@pytest.fixture(scope="module")
def poses() -> np.ndarray:
    return plan_poses(TRUTH, ARM, 25, REGION, q0=Q_HOME).T_0_6


def _guess(p: HandEyeParams, d_mm: float = 20.0, d_deg: float = 10.0) -> dict[str, Any]:
    return {"position_mm": [x + d_mm for x in p.d_PO0_mm],
            "euler_xyz_deg": [math.degrees(x) + d_deg for x in p.r_xyz_rad],
            "kx_px_per_mm": p.kx_px_per_mm * 1.05, "ky_px_per_mm": p.ky_px_per_mm * 0.95}


def _obs(T: np.ndarray, s: np.ndarray, n_val: int = 5, **extra: Any) -> dict[str, Any]:
    n = T.shape[0]
    meas = [{"T_0_6": T[i].tolist(), "centroid_px": s[i].tolist(),
             **({"validation": True} if i >= n - n_val else {})} for i in range(n)]
    return {"format": "trusbot.handeye-observations.v1", "measurements": meas,
            "instrument": {"tip_offset_mm": 300.0}, **extra}


def _write(path: Path, doc: Any) -> Path:
    path.write_text(json.dumps(doc))
    return path


def _vec(cal: dict[str, Any]) -> np.ndarray:
    return np.array([cal["parameters"][n]["value"] for n in PARAM_NAMES])


def test_exact_data_recovers_truth_via_cli(poses: np.ndarray, tmp_path: Path) -> None:
    """20 fit + 5 validation (paper IV-B), noise-free, initial guess off by 20 mm / 10° / 5 %."""
    s = predict(TRUTH, poses)
    obs = _write(tmp_path / "obs.json", _obs(poses, s, initial_guess=_guess(TRUTH)))
    out = tmp_path / "cal.json"
    res = runner.invoke(handeye_app, ["calib", str(obs), "--out", str(out)])
    assert res.exit_code == 0, res.output
    cal = json.loads(out.read_text())
    assert cal["format"] == "trusbot.handeye-calibration.v1"
    assert np.max(np.abs(_vec(cal) - TRUTH.vector())) < 1e-6
    assert cal["converged"] and cal["stop_reason"] in ("e_max", "dp_max")
    assert cal["iterations"] >= 1
    assert [cal["parameters"][n]["unit"] for n in PARAM_NAMES] == \
        ["mm", "mm", "mm", "rad", "rad", "rad", "px/mm", "px/mm"]
    assert cal["residual_rms_px"] < 1e-6
    assert cal["fit"]["n"] == 20 and cal["fit"]["measurement_indices"] == list(range(20))
    val = cal["validation"]
    assert val["n"] == 5 and val["measurement_indices"] == list(range(20, 25))
    assert val["max_norm_px"] < 1e-6 and val["max_norm_mm"] < 1e-6
    assert cal["provenance"]["initial_guess_source"] == "given"
    assert cal["provenance"]["n_validation"] == 5
    assert len(cal["covariance"]["matrix"]) == 8
    assert "wrote" in res.output


def test_linear_initial_guess_is_exact_without_guess(poses: np.ndarray) -> None:
    s = predict(TRUTH, poses)
    p0 = linear_initial_guess(poses[:20], s[:20])
    assert np.max(np.abs(p0.vector() - TRUTH.vector())) < 1e-6
    cal = solve_observations(HandEyeObservations.model_validate(_obs(poses, s)))
    assert cal["provenance"]["initial_guess_source"] == "linear"
    assert np.max(np.abs(_vec(cal) - TRUTH.vector())) < 1e-8


def test_noisy_data_within_covariance(poses: np.ndarray) -> None:
    """σ = 0.5 px centroid noise, known σ given: each error within 4 σ_i of its std, the
    Mahalanobis d² below χ²(8)'s 99.99 % quantile (31.8), and its mean over 20 runs near 8."""
    s0 = predict(TRUTH, poses)
    rng = np.random.default_rng(7)
    d2 = []
    for _ in range(20):
        s = s0 + rng.normal(0.0, 0.5, s0.shape)
        cal = solve_observations(HandEyeObservations.model_validate(
            _obs(poses, s, sigma_px=0.5, initial_guess=_guess(TRUTH))))
        e = _vec(cal) - TRUTH.vector()
        std = np.array([cal["parameters"][n]["std"] for n in PARAM_NAMES])
        assert np.all(np.abs(e) < 4.0 * std), dict(zip(PARAM_NAMES, e / std, strict=True))
        C = np.array(cal["covariance"]["matrix"])
        d2.append(float(e @ np.linalg.solve(C, e)))
        assert cal["sigma_source"] == "given"
        v = cal["validation"]
        assert v["n"] == 5 and 0.05 < v["rms_px"] < 2.0  # noise-sized on held-out poses
        assert v["max_abs_mm"][0] == pytest.approx(v["max_abs_px"][0] / _vec(cal)[6])
    assert max(d2) < 31.8
    assert 4.0 < float(np.mean(d2)) < 12.0


def test_bad_files_name_the_field(poses: np.ndarray, tmp_path: Path) -> None:
    s = predict(TRUTH, poses)
    good = _obs(poses, s)
    cases: list[tuple[dict[str, Any], str]] = []
    d = json.loads(json.dumps(good))
    d["measurements"][3]["centroid_px"] = [1.0]
    cases.append((d, "measurements.3.centroid_px"))
    d = json.loads(json.dumps(good))
    d["measurements"][2]["T_0_6"][0][0] = 2.0  # not a rotation
    cases.append((d, "measurements.2.T_0_6"))
    d = json.loads(json.dumps(good))
    d["measurements"][1]["extra"] = 1
    cases.append((d, "measurements.1.extra"))
    d = json.loads(json.dumps(good))
    d["initial_guess"] = {"position_mm": [0, 0, 0], "euler_xyz_deg": [0, 0, 0],
                          "kx_px_per_mm": -1.0, "ky_px_per_mm": 8.0}
    cases.append((d, "initial_guess.kx_px_per_mm"))
    d = json.loads(json.dumps(good))
    d["format"] = "trusbot.probe-observations.v1"
    cases.append((d, "format"))
    d = json.loads(json.dumps(good))
    d["arm"] = "KUKA"
    cases.append((d, "arm"))
    for i, (doc, field) in enumerate(cases):
        obs = _write(tmp_path / f"bad{i}.json", doc)
        res = runner.invoke(handeye_app, ["calib", str(obs), "--out", str(tmp_path / "c.json")])
        assert res.exit_code == 2, (field, res.output)
        assert f"{obs}: {field}: " in res.output, res.output
        assert not (tmp_path / "c.json").exists()
    # NaN is refused (JSON's NaN literal, as Python writes it)
    txt = json.dumps(good).replace(str(good["measurements"][0]["centroid_px"][0]), "NaN", 1)
    obs = tmp_path / "nan.json"
    obs.write_text(txt)
    res = runner.invoke(handeye_app, ["calib", str(obs), "--out", str(tmp_path / "c.json")])
    assert res.exit_code == 2 and f"{obs}: measurements.0.centroid_px.0: " in res.output
    obs = tmp_path / "broken.json"
    obs.write_text("{not json")
    res = runner.invoke(handeye_app, ["calib", str(obs), "--out", str(tmp_path / "c.json")])
    assert res.exit_code == 2 and f"{obs}: " in res.output


def test_degenerate_set_names_the_parameter(poses: np.ndarray, tmp_path: Path) -> None:
    """All instruments perpendicular to Π: ᴾz_O0 unobservable, refused naming it."""
    R = TRUTH.T_P_0[:3, :3].T
    Ts = []
    for du, dv in [(-10, -10), (10, -10), (-10, 10), (10, 10), (0, 0), (5, -3)]:
        M = np.array([_OU * _SX + du, _OV * _SY + 30.0 + dv, 0.0])
        Ts.append(invert_pose(TRUTH.T_P_0) @ homogeneous(TRUTH.R_P_0 @ R, M - (0, 0, 100.0)))
    T = np.stack(Ts)
    doc = HandEyeObservations.model_validate(
        _obs(T, predict(TRUTH, T), n_val=0, initial_guess=_guess(TRUTH, 0.0, 0.0)))
    with pytest.raises(InvalidArgumentError, match="'z_O0'") as ei:
        solve_observations(doc)
    assert ei.value.details["parameter"] == "z_O0"
    # Without a guess the linear estimate is refused first, naming the field to fill.
    doc = HandEyeObservations.model_validate(_obs(T, predict(TRUTH, T), n_val=0))
    with pytest.raises(InvalidArgumentError, match="initial_guess") as ei:
        solve_observations(doc)
    assert ei.value.details["field"] == "initial_guess"
    obs = _write(tmp_path / "deg.json", _obs(T, predict(TRUTH, T), n_val=0,
                                             initial_guess=_guess(TRUTH, 0.0, 0.0)))
    res = runner.invoke(handeye_app, ["calib", str(obs), "--out", str(tmp_path / "c.json")])
    assert res.exit_code == 1 and "z_O0" in res.output
    # Too few fit measurements: a file error naming the list.
    obs = _write(tmp_path / "few.json", _obs(poses[:6], predict(TRUTH, poses[:6]), n_val=3))
    res = runner.invoke(handeye_app, ["calib", str(obs), "--out", str(tmp_path / "c.json")])
    assert res.exit_code == 2, res.output
    assert f"{obs}: (document): need at least 4 measurements" in res.output


def test_overwrite_refused(poses: np.ndarray, tmp_path: Path) -> None:
    obs = _write(tmp_path / "obs.json", _obs(poses, predict(TRUTH, poses)))
    out = tmp_path / "cal.json"
    out.write_text("keep")
    res = runner.invoke(handeye_app, ["calib", str(obs), "--out", str(out)])
    assert res.exit_code == 2 and "never overwritten" in res.output
    assert out.read_text() == "keep"


def _calibrate(poses: np.ndarray, tmp_path: Path) -> Path:
    out = tmp_path / "cal.json"
    if not out.exists():
        obs = _write(tmp_path / "obs.json", _obs(poses, predict(TRUTH, poses)))
        res = runner.invoke(handeye_app, ["calib", str(obs), "--out", str(out)])
        assert res.exit_code == 0, res.output
    return out


def test_predict_matches_model(poses: np.ndarray, tmp_path: Path) -> None:
    cal = _calibrate(poses, tmp_path)
    for i, doc in enumerate([poses[3].tolist(), {"T_0_6": poses[3].tolist()}]):
        pose = _write(tmp_path / f"pose{i}.json", doc)
        res = runner.invoke(handeye_app, ["predict", str(cal), "--pose", str(pose), "--json"])
        assert res.exit_code == 0, res.output
        out = json.loads(res.output)
        assert [out["u_px"], out["v_px"]] == pytest.approx(predict(TRUTH, poses[3]), abs=1e-6)
    res = runner.invoke(handeye_app, ["predict", str(cal), "--pose", str(pose)])
    assert res.exit_code == 0 and "px" in res.output


def test_reach_then_predict_round_trip(poses: np.ndarray, tmp_path: Path) -> None:
    """reach (joints in degrees) → FK → POSE.json → predict returns the target within 1e-6 px;
    the tip lies tip_beyond past Π along the instrument."""
    cal = _calibrate(poses, tmp_path)
    start = [f"{math.degrees(x)!r}" for x in Q_HOME]
    for (u, v), beyond in [((300.0, 200.0), 0.0), ((420.5, 380.25), 15.0)]:
        res = runner.invoke(handeye_app, ["reach", str(cal), "--u", str(u), "--v", str(v),
                                          "--tip-beyond", str(beyond), "--axis", "0.2", "-0.1",
                                          "1", "--start", *start, "--json"])
        assert res.exit_code == 0, res.output
        r = json.loads(res.output)
        assert len(r["q_deg"]) == 6
        T = ARM.fk(np.radians(r["q_deg"]))
        assert r["tip_in_P_mm"][2] == pytest.approx(beyond * 1.0 / math.sqrt(1.05), abs=1e-5)
        pose = _write(tmp_path / "p.json", T.tolist())
        res = runner.invoke(handeye_app, ["predict", str(cal), "--pose", str(pose), "--json"])
        assert res.exit_code == 0, res.output
        out = json.loads(res.output)
        assert abs(out["u_px"] - u) < 1e-6 and abs(out["v_px"] - v) < 1e-6, out
    # default start (zero joints, then seeded random starts), human output
    res = runner.invoke(handeye_app, ["reach", str(cal), "--u", "300", "--v", "200", "--json"])
    assert res.exit_code == 0, res.output
    T = ARM.fk(np.radians(json.loads(res.output)["q_deg"]))
    assert predict(TRUTH, T) == pytest.approx((300.0, 200.0), abs=1e-6)
    res = runner.invoke(handeye_app, ["reach", str(cal), "--u", "300", "--v", "200"])
    assert res.exit_code == 0 and "deg" in res.output and "error" in res.output
    res = runner.invoke(handeye_app, ["reach", str(cal), "--u", "30000", "--v", "200"])
    assert res.exit_code == 1 and "unreachable" in res.output


def test_parallel_refused(poses: np.ndarray, tmp_path: Path) -> None:
    cal = _calibrate(poses, tmp_path)
    T_P_6 = homogeneous(rot_y(math.pi / 2), (10.0, 20.0, -5.0))  # k_6 = x_P: in a plane ∥ Π
    pose = _write(tmp_path / "par.json", (invert_pose(TRUTH.T_P_0) @ T_P_6).tolist())
    res = runner.invoke(handeye_app, ["predict", str(cal), "--pose", str(pose)])
    assert res.exit_code == 1
    assert "parallel to the image plane" in res.output
    res = runner.invoke(handeye_app, ["reach", str(cal), "--u", "300", "--v", "200",
                                      "--axis", "1", "0", "0"])
    assert res.exit_code == 1 and "parallel to the image plane" in res.output
    # a parallel measurement in OBS.json is refused naming it
    T = poses.copy()
    T[21] = invert_pose(TRUTH.T_P_0) @ T_P_6
    s = predict(TRUTH, poses)
    with pytest.raises(InvalidArgumentError, match=r"measurements\.21\.T_0_6") as ei:
        solve_observations(HandEyeObservations.model_validate(_obs(T, s)))
    assert ei.value.details["measurement"] == 21
    T = poses.copy()
    T[2] = invert_pose(TRUTH.T_P_0) @ T_P_6  # parallel at the initial guess (same rotation)
    with pytest.raises(InvalidArgumentError, match=r"measurements\.2\.T_0_6"):
        solve_observations(HandEyeObservations.model_validate(
            _obs(T, s, initial_guess=_guess(TRUTH, 20.0, 0.0))))


def test_bad_pose_and_cal_files(poses: np.ndarray, tmp_path: Path) -> None:
    cal = _calibrate(poses, tmp_path)
    pose = _write(tmp_path / "bad.json", {"T_0_6": [[1, 0, 0], [0, 1, 0]]})
    res = runner.invoke(handeye_app, ["predict", str(cal), "--pose", str(pose)])
    assert res.exit_code == 2 and f"{pose}: T_0_6" in res.output
    doc = json.loads(cal.read_text())
    del doc["parameters"]["kx"]
    bad_cal = _write(tmp_path / "badcal.json", doc)
    res = runner.invoke(handeye_app, ["predict", str(bad_cal), "--pose", str(pose)])
    assert res.exit_code == 2 and f"{bad_cal}: " in res.output and "kx" in res.output


def test_calib_handeye_command_mountable(poses: np.ndarray, tmp_path: Path) -> None:
    """As the lead mounts it: ``calib_app.command("handeye")(calib_handeye_command)``."""
    import typer

    app = typer.Typer()
    calib_app = typer.Typer()
    app.add_typer(calib_app, name="calib")
    calib_app.command("handeye")(calib_handeye_command)
    app.add_typer(handeye_app, name="handeye")
    obs = _write(tmp_path / "obs.json", _obs(poses, predict(TRUTH, poses)))
    res = runner.invoke(app, ["calib", "handeye", str(obs), "--out", str(tmp_path / "c.json")])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["handeye", "--help"])
    assert res.exit_code == 0 and "reach" in res.output


def test_schema_in_docs_is_current() -> None:
    path = Path(__file__).resolve().parents[1] / "docs" / "handeye-observations.schema.json"
    assert path.read_text() == render_schema(), "run python -m daemon.handeye_files"
