"""Plan files (client.plan): validation naming the step and field, and run_plan on the whole
simulated stack — a short plan end to end, and a plan failing in the middle (robot stopped,
step named, later steps not run)."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from client.plan import (
    CalibrateHandEyeStep,
    MoveStep,
    PlanError,
    PlanStepError,
    ScanStep,
    load_plan,
    parse_plan,
    run_plan,
)
from protocol.client import RobotClient
from protocol.errors import OutOfLimitsError
from protocol.messages import RobotMode
from tests.stack_rig import StackRig

pytestmark = pytest.mark.slow  # end to end on the whole simulated stack: `pytest -m slow`

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "scan-and-target.toml"
ARM_EXAMPLE = EXAMPLE.with_name("arm-handeye.toml")


def _problems(data: dict[str, object]) -> list[str]:
    with pytest.raises(PlanError) as ei:
        parse_plan(data, "test.toml")
    assert str(ei.value).startswith("test.toml: ")
    return [str(p) for p in ei.value.problems]


def test_plan_errors_name_the_step_and_the_field() -> None:
    msgs = _problems(
        {
            "steps": [
                {"do": "move", "joints_deg_mm": [0, 0, 0, 0]},
                {"do": "scan", "kind": "rotary", "step": 0},
                {"do": "wait"},
                {"do": "jump"},
                {"seconds": 1},
                {"do": "target", "point_R_mm": [1, 2, 3], "volume": "v", "voxel": [1, 2, 3]},
                {"do": "move", "joints_deg_mm": []},
                {"do": "scan", "kind": "spiral"},
                {"do": "calibrate_probe", "n_poses": 3},
                {"do": "wait", "seconds": 1, "speed": 2},
            ],
            "colour": "red",
        }
    )
    assert msgs == [
        "step 2 (scan), field 'step': Input should be greater than or equal to 0.001",
        "step 3 (wait), field 'seconds': Field required",
        "step 4 (jump), field 'do': 'do' must be one of move, scan, calibrate_probe, "
        "calibrate_needle, target, calibrate_handeye, wait, scene, interlock",
        "step 5, field 'do': missing 'do' (one of move, scan, calibrate_probe, calibrate_needle, "
        "target, calibrate_handeye, wait, scene, interlock)",
        "step 6 (target): give exactly one of 'point_R_mm' or 'volume' (with 'voxel')",
        "step 7 (move), field 'joints_deg_mm': List should have at least 1 item after "
        "validation, not 0",
        "step 8 (scan), field 'kind': Input should be 'rotary' or 'linear'",
        "step 9 (calibrate_probe), field 'n_poses': Input should be greater than or equal to 8",
        "step 10 (wait), field 'speed': Extra inputs are not permitted",
        "plan, field 'colour': Extra inputs are not permitted",
    ]


def test_plan_cross_step_checks_and_strictness() -> None:
    # a target on a scan the plan makes only later; a scan name used twice
    assert _problems(
        {
            "steps": [
                {"do": "target", "volume": "s1", "voxel": [1, 2, 3]},
                {"do": "scan", "name": "s1"},
            ]
        }
    ) == ["step 1 (target), field 'volume': scan 's1' is made later, by step 2"]
    assert _problems({"steps": [{"do": "scan", "name": "s1"}, {"do": "scan", "name": "s1"}]}) == [
        "step 2 (scan), field 'name': scan 's1' is already made by step 1; scans are never "
        "overwritten"
    ]
    # the commanding client is the plan's; numbers are numbers, not strings; NaN refused
    assert _problems({"steps": [{"do": "calibrate_needle", "client": "x"}]}) == [
        "step 1 (calibrate_needle): 'client' is set once for the whole plan (top-level key "
        "'client')"
    ]
    assert _problems({"steps": [{"do": "wait", "seconds": "2"}]}) == [
        "step 1 (wait), field 'seconds': Input should be a valid number"
    ]
    assert _problems({"steps": [{"do": "move", "joints_deg_mm": [0, 0, math.nan, 0]}]}) == [
        "step 1 (move), field 'joints_deg_mm.2': Input should be a finite number"
    ]
    assert _problems({"steps": []}) == [
        "plan, field 'steps': List should have at least 1 item after validation, not 0"
    ]


def test_toml_syntax_error_and_the_shipped_example(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[[steps]]\ndo = "wait"\nseconds = \n')
    with pytest.raises(PlanError, match=r"bad.toml: plan: TOML: .*line 3"):
        load_plan(bad)
    plan = load_plan(EXAMPLE)
    assert [s.do for s in plan.steps][:3] == ["move", "scene", "calibrate_probe"]
    scan = next(s for s in plan.steps if isinstance(s, ScanStep))
    assert (scan.kind, scan.start, scan.stop, scan.step) == ("rotary", -60.0, 60.0, 2.0)
    move = plan.steps[0]
    assert isinstance(move, MoveStep) and move.joints_deg_mm == [0.0, 0.0, 0.0, 0.0]


def test_the_shipped_arm_example_is_a_six_joint_hand_eye_plan() -> None:
    plan = load_plan(ARM_EXAMPLE)
    move = plan.steps[0]
    assert isinstance(move, MoveStep) and len(move.joints_deg_mm) == 6
    he = [s for s in plan.steps if isinstance(s, CalibrateHandEyeStep)]
    assert [(s.depth_mm, s.gain_db) for s in he] == [(80.0, 0.0), (80.0, 20.0), (40.0, 0.0)]


def test_calibrate_handeye_step_takes_the_request_fields() -> None:
    plan = parse_plan({"steps": [{"do": "calibrate_handeye", "n_fit": 12, "gain_db": 20.0}]})
    st = plan.steps[0]
    assert isinstance(st, CalibrateHandEyeStep) and (st.n_fit, st.gain_db) == (12, 20.0)
    with pytest.raises(PlanError, match=r"step 1 \(calibrate_handeye\), field 'n_fit'"):
        parse_plan({"steps": [{"do": "calibrate_handeye", "n_fit": 2}]})


@pytest.fixture
def rig(channel: str, tmp_path: Path) -> Iterator[StackRig]:
    with StackRig(channel, tmp_path) as r:
        r.enable_home()
        # the rig's ws1 enabled the robot; the plans below run as "plan" (their default client)
        RobotClient(r.session, client_id="plan").take_control("test: the plan takes over")
        yield r


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_run_plan_move_wait_probe_calibration_and_scan(rig: StackRig) -> None:
    plan = parse_plan(
        {
            "name": "short",
            "steps": [
                {"do": "move", "joints_deg_mm": [0.0, 0.0, 10.0, 2.0], "speed_scale": 0.8},
                {"do": "wait", "seconds": 0.2},
                {"do": "calibrate_probe", "n_poses": 10},
                {"do": "move", "joints_deg_mm": [0.0, 0.0, 0.0, 0.0]},
                {
                    "do": "scan",
                    "kind": "rotary",
                    "start": -6.0,
                    "stop": 6.0,
                    "step": 3.0,
                    "spacing_mm": 2.0,
                    "name": "plan-scan",
                },
            ],
        }
    )
    seen: list[tuple[int, str]] = []
    results = run_plan(
        rig.session, plan, "sim", on_progress=lambda i, do, _m: seen.append((i, do)), poll_s=0.2
    )
    assert [(r.step, r.do) for r in results] == [
        (1, "move"),
        (2, "wait"),
        (3, "calibrate_probe"),
        (4, "move"),
        (5, "scan"),
    ]
    q = results[0].result["q_reached"]
    assert abs(math.degrees(q[2]) - 10.0) < 0.1 and abs(q[3] - 2.0) < 0.05
    assert results[1].duration_s >= 0.2
    cal_id = results[2].result["calibration_id"]
    scan = results[4].result
    assert scan["probe_calibration_id"] == cal_id  # the scan used the plan's calibration
    assert scan["frames"] == 5 and scan["outcome"] == "complete"
    assert Path(scan["path"]).name == "plan-scan.nrrd" and Path(scan["path"]).exists()
    assert (1, "move") in seen and (5, "scan") in seen
    assert rig.robot.state().mode is RobotMode.ENABLED


def test_run_plan_error_in_the_middle_stops_the_robot(rig: StackRig) -> None:
    plan = parse_plan(
        {
            "steps": [
                {"do": "move", "joints_deg_mm": [0.0, 0.0, 5.0, 0.0]},
                {"do": "move", "joints_deg_mm": [80.0, 0.0, 0.0, 0.0]},  # ry is limited to ±45°
                {"do": "wait", "seconds": 30.0},
            ]
        }
    )
    with pytest.raises(PlanStepError) as ei:
        run_plan(rig.session, plan, "sim", poll_s=0.2)
    err = ei.value
    assert (err.step, err.do) == (2, "move")
    assert str(err).startswith("step 2 (move) failed: out_of_limits")
    assert isinstance(err.error, OutOfLimitsError)
    assert [r.step for r in err.results] == [1]  # step 3 never ran
    st = rig.robot.state()
    assert st.mode is RobotMode.STOPPED  # stopped and latched until clear_fault
    assert abs(math.degrees(st.joints[2].position) - 5.0) < 0.1


def test_run_plan_that_does_not_fit_the_robot_moves_nothing(rig: StackRig) -> None:
    """A six-value move (an arm's plan) on the 4-joint TRUS robot is refused before step 1."""
    plan = parse_plan(
        {
            "name": "arm-plan",
            "steps": [
                {"do": "move", "joints_deg_mm": [0.0, 0.0, 5.0, 0.0]},
                {"do": "move", "joints_deg_mm": [0.0, 10.0, 0.0, 0.0, 0.0, 0.0]},
            ],
        }
    )
    q0 = rig.world.true_joints()
    with pytest.raises(PlanError) as ei:
        run_plan(rig.session, plan, "sim", poll_s=0.2)
    assert str(ei.value) == (
        "plan 'arm-plan': step 2 (move), field 'joints_deg_mm': 6 values; robot 'sim' has "
        "4 joints (ry, rx, rz, d)"
    )
    time.sleep(0.2)
    assert rig.world.true_joints() == q0
    assert rig.robot.state().mode is RobotMode.ENABLED


def test_run_plan_failed_job_is_named_and_stops(rig: StackRig) -> None:
    # no probe calibration yet: the scan is refused by the guidance service
    plan = parse_plan(
        {
            "steps": [
                {"do": "wait", "seconds": 0.0},
                {"do": "scan", "start": -2.0, "stop": 2.0, "step": 2.0},
            ]
        }
    )
    with pytest.raises(PlanStepError, match=r"^step 2 \(scan\) failed: not_found: no active probe"):
        run_plan(rig.session, plan, "sim")
    assert rig.robot.state().mode is RobotMode.STOPPED
