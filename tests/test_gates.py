"""The quality gates' pure parts (calib.gates) and the validation verdict, on simulated frames
run offline through the jobs' own steps (tests/gate_cases.py): good cases pass, wrong scenes
and corrupted inputs are refused for the reason that applies; the checks, the chain rule and
the PASS/FAIL tolerances on known numbers (the issue's 17.7 mm and 27 mm)."""

from __future__ import annotations

import math

import pytest

from calib.gates import (
    Check,
    GateReport,
    HandEyeBounds,
    NeedleGuideBounds,
    ProbeBounds,
    StoredCalibration,
    stylet_length_tolerance_mm,
    targeting_chain_problems,
)
from config.models import default_sim_config
from daemon.guidance.gates import handeye_bounds, needle_bounds, probe_bounds
from daemon.guidance.validate_job import verdict
from tests.gate_cases import handeye_case, needle_case, probe_case


def test_a_check_names_quantity_value_and_bound_and_nan_fails() -> None:
    c = Check("stylet_length_mm", "stylet length ℓ", 55.34, 22.5, 27.5, "mm", "the 25 mm stylet")
    assert not c.ok
    assert c.line() == ("stylet length ℓ = 55.34 mm, OUTSIDE [22.5, 27.5] mm (the 25 mm "
                        "stylet)")
    assert Check("r", "residual", 0.1, None, 0.3, "mm").ok
    assert not Check("r", "residual", math.nan, None, 0.3, "mm").ok
    assert Check("n", "poses", 8.0, 8.0).ok and not Check("n", "poses", 7.0, 8.0).ok
    rep = GateReport.of("x", [c, Check("r", "residual", 0.1, None, 0.3, "mm")])
    assert not rep.passed and [f.name for f in rep.failures] == ["stylet_length_mm"]
    d = rep.to_dict()
    assert d["passed"] is False and d["failures"] == [c.line()]
    assert GateReport.passed_in(d) is False and GateReport.passed_in(None) is None


def test_the_length_window_follows_the_voxel_size() -> None:
    b = NeedleGuideBounds()
    assert stylet_length_tolerance_mm(b, 0.5) == pytest.approx(2.5)
    assert stylet_length_tolerance_mm(b, 1.0) == pytest.approx(4.5)


def test_configured_bounds_are_the_documented_defaults() -> None:
    """The config's defaults (config/models.py, sim.toml) and calib's dataclass defaults are one
    set of numbers: the README's table can quote either."""
    cfg = default_sim_config()
    assert needle_bounds(cfg) == NeedleGuideBounds()
    assert probe_bounds(cfg) == ProbeBounds()
    assert handeye_bounds(cfg) == HandEyeBounds()


def _s(kind: str, id_: str, t: float, ok: bool | None = True, made: str | None = None
       ) -> StoredCalibration:
    return StoredCalibration(kind, id_, t, ok, made)


def test_targeting_chain() -> None:
    a, b = _s("probe", "A", 1.0), _s("probe", "B", 3.0)
    n = _s("needle", "N", 2.0, made="A")
    assert targeting_chain_problems(n, a, [a]) == []
    p = targeting_chain_problems(n, b, [a, b])
    assert len(p) == 2 and "made with probe calibration A" in p[0] and "B is newer" in p[1]
    assert "B is newer" in targeting_chain_problems(n, a, [a, b])[0]  # A made active again
    assert "out of bounds" in targeting_chain_problems(_s("needle", "N", 2.0, False, "A"), a,
                                                       [a])[0]
    assert "no quality-gate record" in targeting_chain_problems(
        _s("needle", "N", 2.0, None, "A"), a, [a])[0]
    bad_a = _s("probe", "A", 1.0, False)
    assert "probe calibration A is out of bounds" in targeting_chain_problems(n, bad_a,
                                                                              [bad_a])[0]
    assert targeting_chain_problems(n, None, []) == [
        "there is no active probe calibration: `trusbot calibrate probe`"]


@pytest.mark.parametrize("seed", [1, 2])
def test_needle_good_scan_passes(seed: int) -> None:
    o = needle_case("good", seed)
    assert not o.refused, o.reasons
    assert o.errors["angle_deg"] < 1.5 and o.errors["q_mm"] < 1.0


@pytest.mark.parametrize(("case", "reasons"), [
    ("plane", ("a bright line 55 mm long",)),  # the issue's scene
    ("gelatin", ("short bright echo", "no bright straight echo")),
    ("bent_guide", ("angle of ᴾg from the CAD guide direction",)),
    # a 17 mm segment: too short in 3-D, or already in the start frame (speckle shortens it)
    ("short_stylet", ("stylet length ℓ", "only a short bright echo")),
    ("probe_calibration_offset", ("distance of ᴾq from the CAD guide line",)),
])
def test_needle_wrong_scene_or_corrupted_is_refused(case: str, reasons: tuple[str, ...]) -> None:
    o = needle_case(case, 3)
    assert o.refused and any(x in r for r in o.reasons for x in reasons), o.reasons


@pytest.mark.slow
def test_probe_good_passes_and_a_slipped_rig_is_refused() -> None:
    good = probe_case("good", 1)
    assert not good.refused, good.reasons
    assert good.errors["offset_mm"] < 0.5 and good.errors["rotation_deg"] < 0.3
    bad = probe_case("rig_slipped", 1)
    assert bad.refused and any("RMS point-to-plane residual" in r for r in bad.reasons)
    scale = probe_case("scale_misread", 2)
    assert scale.refused and any("s_x at depth 60 mm vs nominal = 10" in r
                                 for r in scale.reasons), scale.reasons


def test_handeye_good_passes_and_a_knocked_probe_is_refused() -> None:
    good = handeye_case("good", 1)
    assert not good.refused, good.reasons
    assert good.errors["position_mm"] < 1.0
    bad = handeye_case("probe_bumped", 1)
    assert bad.refused and any("fit RMS error" in r for r in bad.reasons), bad.reasons
    depth = handeye_case("depth_mismatch", 1)
    assert depth.refused and any("kx vs nominal" in r for r in depth.reasons), depth.reasons


def _table(norm_mean: float, norm_std: float, n: int = 6) -> dict[str, object]:
    return {"accuracy": [0.0, 0.0, 0.0, norm_mean], "precision": [0.0, 0.0, 0.0, norm_std],
            "rows": [[0.0, 0.0, 0.0, norm_mean]] * n}


def test_validation_verdict_pass_and_the_issues_fail() -> None:
    tol = default_sim_config().guidance.validation
    grid = {"ok": True, "angle_stats_deg": {"accuracy": -0.05, "precision": 0.3},
            "distance_stats_mm": {"accuracy": 0.04, "precision": 0.25}}
    good = {"string_grid": grid, "reversed": {"ok": True, "table": _table(0.6, 0.05, 12)},
            "direct": {"ok": True, "table": _table(1.2, 0.4), "n_segmented": 6, "n_targeted": 6,
                       "n_inclusions_true": 6, "targets": []}}
    v = verdict(good, list(good), tol)
    assert v["overall"] == "PASS", v
    # the issue's run: reversed 17.7 mm, direct 27 mm with three inclusions unreachable
    bad = dict(good, reversed={"ok": True, "table": _table(17.7, 1.0, 12)},
               direct={"ok": False, "table": _table(27.0, 3.0, 3), "n_segmented": 6,
                       "n_targeted": 3, "n_inclusions_true": 6,
                       "targets": [{"error": "target unreachable: 12 mm"}]})
    v = verdict(bad, list(bad), tol)
    assert v["overall"] == "FAIL"
    assert v["experiments"]["string_grid"]["verdict"] == "PASS"
    rv = v["experiments"]["reversed"]
    assert rv["verdict"] == "FAIL" and any("= 17.7 mm, OUTSIDE ≤ 3 mm" in f
                                           for f in rv["failures"]), rv
    dv = v["experiments"]["direct"]["failures"]
    assert any("not targeted (unreachable) = 3" in f for f in dv), dv
    assert any("target unreachable" in f for f in dv), dv
    # an experiment that did not complete, or was not run, fails
    v = verdict({"string_grid": {"ok": False, "error": "six strings not found"}},
                ["string_grid", "direct"], tol)
    assert v["experiments"]["string_grid"]["failures"] == ["incomplete: six strings not found"]
    assert v["experiments"]["direct"]["verdict"] == "FAIL" and v["overall"] == "FAIL"
