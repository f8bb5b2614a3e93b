"""Tests of daemon.robot.trajectory: shared-time-scaling straight-line joint moves."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from daemon.robot.trajectory import JointTrajectory, max_step_ok

SETTINGS = settings(max_examples=60, derandomize=True, deadline=None)

# Limits are met exactly by construction (q̇_i = Δq_i·ṡ with ṡ ≤ v_i/|Δq_i|), so only float64
# rounding can exceed them: ~1e-15 relative, plus a few ulps of the operands that max_step_ok
# always allows. A relative margin of 1e-9 is far above that and far below any real overshoot.
TOL = 1e-9

FloatArray = NDArray[np.float64]
Setpoint = tuple[FloatArray, FloatArray]  # (q, qd)

# realistic TRUS joints (ry, rx, rz rad; d mm) and limits (rad/s, rad/s², mm/s, mm/s²)
q_values = st.tuples(
    st.floats(-1.05, 1.05), st.floats(-1.05, 1.05), st.floats(-3.14, 3.14), st.floats(-50, 150)
).map(lambda q: np.array(q))
v_limits = st.tuples(
    st.floats(0.1, 2.0), st.floats(0.1, 2.0), st.floats(0.1, 3.0), st.floats(5.0, 100.0)
).map(lambda v: np.array(v))
a_limits = st.tuples(
    st.floats(0.1, 10.0), st.floats(0.1, 10.0), st.floats(0.1, 10.0), st.floats(5.0, 500.0)
).map(lambda a: np.array(a))


def samples(traj: JointTrajectory, dt: float, t0: float = 0.0) -> list[Setpoint]:
    """(q, qd) at t0, t0 + dt, ... until one step past the end (index-based, no drift)."""
    n = math.ceil(traj.duration_s / dt) + 2
    return [traj.sample(t0 + k * dt) for k in range(n)]


def assert_steps_ok(seq: list[Setpoint], dt: float, v: FloatArray, a: FloatArray) -> None:
    for k in range(1, len(seq)):
        (qp, vp), (qn, vn) = seq[k - 1], seq[k]
        assert max_step_ok(qp, qn, vp, vn, dt, v, a, TOL), (k, qp, qn, vp, vn)


@pytest.mark.slow
@pytest.mark.parametrize("rate_hz", [100.0, 250.0])
@SETTINGS
@given(q_values, q_values, v_limits, a_limits)
def test_sampled_steps_respect_limits_and_end_at_goal(
    rate_hz: float, q0: FloatArray, q1: FloatArray, v: FloatArray, a: FloatArray
) -> None:
    traj = JointTrajectory(q0, q1, v, a)
    dt = 1.0 / rate_hz
    seq = samples(traj, dt)
    np.testing.assert_array_equal(seq[0][0], q0)
    np.testing.assert_array_equal(seq[0][1], 0.0)
    assert_steps_ok(seq, dt, v, a)
    for t in (traj.duration_s, traj.duration_s + 1e-9, traj.duration_s + 10.0):
        q, qd = traj.sample(t)
        np.testing.assert_array_equal(q, q1)  # exactly the goal, not just close
        np.testing.assert_array_equal(qd, 0.0)
    np.testing.assert_array_equal(traj.q_goal, q1)


@SETTINGS
@given(q_values, q_values, v_limits, a_limits)
def test_all_joints_move_together_on_the_segment(
    q0: FloatArray, q1: FloatArray, v: FloatArray, a: FloatArray
) -> None:
    assume(np.any(q1 != q0))
    traj = JointTrajectory(q0, q1, v, a)
    delta = q1 - q0
    moving = delta != 0.0
    T = traj.duration_s
    assert T > 0.0
    i = int(np.argmax(np.abs(delta)))  # the joint that moves most gives s precisely
    scale = 1e-12 * max(1.0, float(np.max(np.abs(q0))), float(np.max(np.abs(q1))))
    for frac in np.linspace(0.01, 0.99, 25):
        q, qd = traj.sample(frac * T)
        # one shared path parameter: every joint is at the same s with the same ṡ
        s = (q[i] - q0[i]) / delta[i]
        sd = qd[i] / delta[i]
        assert 0.0 < s < 1.0
        assert sd > 0.0  # nobody has stopped early or not started yet
        np.testing.assert_allclose(q, q0 + s * delta, rtol=0, atol=scale)
        np.testing.assert_allclose(qd, sd * delta, rtol=1e-12, atol=1e-300)
        np.testing.assert_array_equal(qd[~moving], 0.0)
    # time-optimal under the limits: at mid-time (cruise, or the peak of a triangle) some
    # joint is at its v_max, unless the profile is triangular (then a_max limits)
    peak = float(np.max(np.abs(traj.sample(T / 2)[1]) / v))
    with np.errstate(divide="ignore", over="ignore"):
        A = float(np.min(a[moving] / np.abs(delta[moving])))
    triangular = math.isclose(T, 2.0 * math.sqrt(1.0 / A), rel_tol=1e-9)
    assert triangular or peak == pytest.approx(1.0, rel=1e-9)
    assert peak <= 1.0 + TOL


def test_duration_hand_computed() -> None:
    # one joint moves 10 mm, v 5 mm/s, a 10 mm/s²: accel 0.5 s (1.25 mm), cruise 7.5 mm (1.5 s)
    traj = JointTrajectory([0, 0, 0, 0], [0, 0, 0, 10], [1, 1, 1, 5], [1, 1, 1, 10])
    assert traj.duration_s == pytest.approx(2.5)
    q, qd = traj.sample(0.5)
    assert q[3] == pytest.approx(1.25)
    assert qd[3] == pytest.approx(5.0)
    # triangular: 1 mm at a = 10 mm/s² never reaches 5 mm/s: T = 2·sqrt(1/10)
    tri = JointTrajectory([0, 0, 0, 0], [0, 0, 0, 1], [1, 1, 1, 5], [1, 1, 1, 10])
    assert tri.duration_s == pytest.approx(2.0 * math.sqrt(0.1))
    # two joints: the slower one (by its own limits) sets the shared time scaling
    two = JointTrajectory([0, 0, 0, 0], [1.0, 0, 0, 10], [0.1, 1, 1, 100], [100, 1, 1, 1000])
    assert two.duration_s == pytest.approx(1.0 / 0.1 + 0.1 / 100, rel=1e-9)


@pytest.mark.parametrize("rate_hz", [100.0, 250.0])
@SETTINGS
@given(q_values, q_values, v_limits, a_limits, st.floats(0.0, 1.0))
def test_stopping_respects_limits_and_stops_on_path(
    rate_hz: float, q0: FloatArray, q1: FloatArray, v: FloatArray, a: FloatArray, frac: float
) -> None:
    assume(np.any(q1 != q0))
    traj = JointTrajectory(q0, q1, v, a)
    dt = 1.0 / rate_hz
    k_stop = int(frac * traj.duration_s / dt)
    t_stop = k_stop * dt
    stop = traj.stopping(t_stop)
    # the setpoint stream: the last nominal setpoints up to t_stop, then the stopping profile
    seq = [traj.sample(k * dt) for k in range(max(0, k_stop - 3), k_stop + 1)]
    q_at, qd_at = seq[-1]
    np.testing.assert_allclose(stop.sample(0.0)[0], q_at, atol=1e-12)
    np.testing.assert_allclose(stop.sample(0.0)[1], qd_at, atol=1e-12)
    seq += samples(stop, dt, t0=dt)
    assert_steps_ok(seq, dt, v, a)

    # comes to rest and holds there
    q_end = stop.q_goal
    for t in (stop.duration_s, stop.duration_s + 5.0):
        q, qd = stop.sample(t)
        np.testing.assert_array_equal(q, q_end)
        np.testing.assert_array_equal(qd, 0.0)
    # on the segment, not before the state it stopped from, not past the goal
    delta = q1 - q0
    i = int(np.argmax(np.abs(delta)))
    scale = 1e-12 * max(1.0, float(np.max(np.abs(q0))), float(np.max(np.abs(q1))))
    s_end = (q_end[i] - q0[i]) / delta[i]
    s_at = (q_at[i] - q0[i]) / delta[i]
    np.testing.assert_allclose(q_end, q0 + s_end * delta, rtol=0, atol=scale)
    assert s_at - 1e-12 <= s_end <= 1.0 + 1e-12
    # at the largest allowed deceleration: the limiting joint brakes at exactly its a_max
    if stop.duration_s > 0.0:
        decel = np.abs(qd_at) / stop.duration_s
        assert float(np.max(decel / a)) == pytest.approx(1.0, rel=1e-9)
        # and it is the quickest stop: braking at a_max from the nominal speed
        np.testing.assert_array_less(decel, a * (1 + TOL))


def test_stopping_in_braking_phase_ends_exactly_at_goal() -> None:
    traj = JointTrajectory([0, 0, 0, 0], [0.5, -0.2, 1.0, 40], [1, 1, 1, 20], [2, 2, 2, 50])
    stop = traj.stopping(traj.duration_s - 0.05)
    np.testing.assert_array_equal(stop.q_goal, traj.q_goal)
    assert stop.duration_s == pytest.approx(0.05, rel=1e-9)
    # a stop of a stop is the same stop; stopping when done holds at the goal
    again = stop.stopping(0.01)
    np.testing.assert_array_equal(again.q_goal, stop.q_goal)
    done = traj.stopping(traj.duration_s + 1.0)
    assert done.duration_s == 0.0
    np.testing.assert_array_equal(done.sample(0.0)[0], traj.q_goal)


def test_stopping_at_start_holds_at_start() -> None:
    q0 = np.array([0.1, 0.2, 0.3, 4.0])
    stop = JointTrajectory(q0, [1, 1, 1, 10], [1, 1, 1, 10], [1, 1, 1, 10]).stopping(0.0)
    assert stop.duration_s == 0.0
    np.testing.assert_array_equal(stop.sample(3.0)[0], q0)


def test_zero_length_move() -> None:
    q = np.array([0.1, -0.2, 0.3, 12.0])
    traj = JointTrajectory(q, q, [1, 1, 1, 1], [1, 1, 1, 1])
    assert traj.duration_s == 0.0
    for t in (0.0, 1.0):
        qs, qd = traj.sample(t)
        np.testing.assert_array_equal(qs, q)
        np.testing.assert_array_equal(qd, 0.0)
    stop = traj.stopping(0.0)
    assert stop.duration_s == 0.0
    np.testing.assert_array_equal(stop.q_goal, q)


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"v_max": [1, 1, 0, 1]}, r"v_max\[2\]"),
        ({"v_max": [1, -1, 1, 1]}, r"v_max\[1\]"),
        ({"a_max": [1, 1, 1, float("inf")]}, r"a_max\[3\]"),
        ({"a_max": [float("nan"), 1, 1, 1]}, r"a_max\[0\]"),
        ({"a_max": [1, 1, 1]}, "a_max"),
        ({"q_goal": [0, 0, float("nan"), 0]}, r"q_goal\[2\]"),
        ({"q_goal": [0, 0, 0]}, "q_goal"),
    ],
)
def test_bad_arguments_name_the_joint(kwargs: dict[str, object], fragment: str) -> None:
    args: dict[str, object] = {
        "q_start": [0, 0, 0, 0],
        "q_goal": [1, 1, 1, 1],
        "v_max": [1, 1, 1, 1],
        "a_max": [1, 1, 1, 1],
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=fragment):
        JointTrajectory(**args)  # type: ignore[arg-type]


def test_bad_times_raise() -> None:
    traj = JointTrajectory([0, 0, 0, 0], [1, 1, 1, 1], [1, 1, 1, 1], [1, 1, 1, 1])
    for t in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="time"):
            traj.sample(t)
        with pytest.raises(ValueError, match="time"):
            traj.stopping(t)


def test_max_step_ok_detects_violations() -> None:
    v = np.array([1.0])
    a = np.array([10.0])
    z = np.zeros(1)
    dt = 0.01
    assert max_step_ok(z, z + 0.0005, z, z + 0.1, dt, v, a)  # a = a_max exactly
    assert not max_step_ok(z, z, z, z + 1.5, dt, v, a)  # velocity over v_max
    assert not max_step_ok(z, z + 0.02, z + 1, z + 1, dt, v, a)  # mean velocity over v_max
    assert not max_step_ok(z, z + 0.001, z, z + 0.2, dt, v, a)  # acceleration over a_max
    assert max_step_ok(z, z + 0.005, z + 0.5, z + 0.5, dt, v, a)  # cruise
    assert not max_step_ok(z, z + 0.008, z + 0.5, z + 0.5, dt, v, a)  # position jump
    assert not max_step_ok(z, z + np.nan, z, z, dt, v, a)
