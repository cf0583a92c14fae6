"""Triggers (DESIGN 3.4) and strategy geometry (DESIGN 3.5) against NumPy references and closed forms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxfall.kernels.robot_params import LEFT, RIGHT
from mjxfall.kernels.strategies import allowable_step, damped_pinv, step_targets, step_time, swing_leg_jacobian
from mjxfall.kernels.support import support_polygon
from mjxfall.kernels.triggers import (
    collinearity_residual,
    control_trigger,
    directional_margin,
    fall_trigger,
    first_control_trigger,
)
from mjxfall.robot import asimo_like_params

ROBOT = asimo_like_params()
RNG = np.random.default_rng(5)


def test_collinearity_residual_matches_an_svd_line_fit():
    points = RNG.normal(size=(64, 7, 2)).astype(np.float32)
    got = np.asarray(jax.jit(collinearity_residual)(jnp.asarray(points)))
    for p, r in zip(points.astype(np.float64), got):
        centred = p - p.mean(axis=0)
        normal = np.linalg.svd(centred)[2][-1]
        assert r == pytest.approx(np.max(np.abs(centred @ normal)), rel=1e-4, abs=1e-6)


def test_points_on_a_line_are_collinear_and_a_bend_is_not():
    t = np.linspace(0, 1, 6)
    line = np.stack([0.3 + 0.8 * t, -0.2 + 0.5 * t], axis=1)
    assert float(collinearity_residual(jnp.asarray(line))) < 1e-6
    bent = line.copy()
    bent[-1, 1] += 0.05
    assert float(collinearity_residual(jnp.asarray(bent))) > 0.01
    triggered, steady = control_trigger(jnp.asarray(line), 0.01, 0.005, 0.2)
    assert bool(triggered) and bool(steady)
    triggered, steady = control_trigger(jnp.asarray(bent), 0.01, 0.005, 0.2)
    assert not bool(triggered) and not bool(steady)
    triggered, steady = control_trigger(jnp.asarray(bent), 0.25, 0.005, 0.2)  # past the time limit
    assert bool(triggered) and not bool(steady)


def test_first_control_trigger_finds_the_first_straight_window():
    # A quarter circle for 10 samples, then a straight line: the first window of K = 5 collinear
    # samples ends 4 samples into the straight part (the arc's last point starts the line).
    arc = np.stack([np.cos(np.linspace(0, np.pi / 2, 10)), np.sin(np.linspace(0, np.pi / 2, 10))], 1)
    straight = arc[-1] + np.stack([-np.linspace(0.1, 1.0, 10), np.zeros(10)], 1)
    points = jnp.asarray(np.concatenate([arc, straight]), jnp.float32)
    times = jnp.arange(20, dtype=jnp.float32) * 0.01
    index, steady = first_control_trigger(points, times, 1e-4, 10.0, 5)
    assert int(index) == 13 and bool(steady)
    index, steady = first_control_trigger(points, times, 1e-4, 0.045, 5)  # the time limit comes first
    assert int(index) == 5 and not bool(steady)


def test_fall_trigger_on_capture_point_and_inclination():
    polygon, mask = support_polygon(ROBOT.foot_positions, ROBOT.foot_yaws, ROBOT.sole_half_extents, jnp.ones(2, bool))
    front = float(ROBOT.sole_half_extents[0, 0])
    inside = jnp.array([front - 0.01, 0.0])
    just_out = jnp.array([front + 0.01, 0.0])
    assert not bool(fall_trigger(inside, polygon, mask, 0.0, 0.0, 0.3))
    assert bool(fall_trigger(just_out, polygon, mask, 0.0, 0.0, 0.3))
    assert not bool(fall_trigger(just_out, polygon, mask, 0.02, 0.0, 0.3))  # within the margin
    assert bool(fall_trigger(inside, polygon, mask, 0.0, 0.31, 0.3))  # tilted past the limit


def test_step_targets_form_the_polar_grid():
    radii = jnp.array([0.2, 0.4])
    angles = jnp.deg2rad(jnp.array([0.0, 90.0, 135.0]))
    got = np.asarray(step_targets(jnp.array([0.1, -0.09]), jnp.float32(np.pi / 2), radii, angles))
    want = [
        [0.1 + r * np.cos(a + np.pi / 2), -0.09 + r * np.sin(a + np.pi / 2)] for r in (0.2, 0.4) for a in np.deg2rad([0, 90, 135])
    ]
    np.testing.assert_allclose(got, want, atol=1e-6)


def test_damped_pinv_and_step_time_match_numpy():
    J = np.asarray(ROBOT.foot_jacobian, np.float64)
    lam = 1e-2
    want = J.T @ np.linalg.inv(J @ J.T + lam**2 * np.eye(3))
    np.testing.assert_allclose(np.asarray(damped_pinv(jnp.asarray(J, jnp.float32), lam)), want, rtol=1e-4, atol=1e-6)
    vmax = np.asarray(ROBOT.leg_velocity_limits, np.float64)
    for dp in RNG.uniform(-0.4, 0.4, size=(8, 2)):
        dtheta = np.linalg.pinv(J) @ np.array([dp[0], dp[1], 0.0])
        expected = float(ROBOT.lift_time + ROBOT.landing_time) + 15.0 / 8.0 * np.max(np.abs(dtheta) / vmax)
        got = float(step_time(jnp.asarray(dp, jnp.float32), ROBOT.foot_jacobian, ROBOT.leg_velocity_limits,
                              ROBOT.lift_time, ROBOT.landing_time, damping=1e-4))
        assert got == pytest.approx(expected, rel=1e-3)
    # Longer steps take longer; a zero step takes just the lift and the landing.
    t0 = float(step_time(jnp.zeros(2), ROBOT.foot_jacobian, ROBOT.leg_velocity_limits, ROBOT.lift_time, ROBOT.landing_time))
    assert t0 == pytest.approx(float(ROBOT.lift_time + ROBOT.landing_time), abs=1e-6)



def test_step_time_of_the_swing_leg_alone():
    """A step timed for the swing leg alone: the joint motion is that leg's own block of J_RL solved
    alone (the stance leg's joints do not move), and it takes longer than the both-leg J_RL# time."""
    J = np.asarray(ROBOT.foot_jacobian, np.float64)
    n = J.shape[1] // 2
    vmax = np.asarray(ROBOT.leg_velocity_limits, np.float64)
    for swing, cols in ((LEFT, slice(0, n)), (RIGHT, slice(n, 2 * n))):
        masked = np.asarray(swing_leg_jacobian(ROBOT.foot_jacobian, swing), np.float64)
        np.testing.assert_array_equal(masked[:, cols], J[:, cols])
        assert not np.any(np.delete(masked, np.arange(2 * n)[cols], axis=1))
        for dp in RNG.uniform(-0.4, 0.4, size=(6, 2)):
            dtheta = np.linalg.pinv(J[:, cols]) @ np.array([dp[0], dp[1], 0.0])
            expected = float(ROBOT.lift_time + ROBOT.landing_time) + 15.0 / 8.0 * np.max(np.abs(dtheta) / vmax[cols])
            got = float(step_time(jnp.asarray(dp, jnp.float32), jnp.asarray(masked, jnp.float32),
                                  ROBOT.leg_velocity_limits, ROBOT.lift_time, ROBOT.landing_time, damping=1e-4))
            both = float(step_time(jnp.asarray(dp, jnp.float32), ROBOT.foot_jacobian, ROBOT.leg_velocity_limits,
                                   ROBOT.lift_time, ROBOT.landing_time, damping=1e-4))
            assert got == pytest.approx(expected, rel=1e-3)
            assert got > both

def test_allowable_step_reach_and_side():
    stance_left = ROBOT.foot_positions[LEFT]
    gap, spread = ROBOT.min_foot_gap, ROBOT.leg_spread
    # Right foot swinging around the left stance foot: must stay to the right by the gap, within reach.
    ok = stance_left + jnp.array([0.1, -0.3])
    crossing = stance_left + jnp.array([0.1, 0.05])
    too_far = stance_left + jnp.array([0.5, -0.4])
    assert bool(allowable_step(ok, stance_left, 0.0, RIGHT, spread, gap))
    assert not bool(allowable_step(crossing, stance_left, 0.0, RIGHT, spread, gap))
    assert not bool(allowable_step(too_far, stance_left, 0.0, RIGHT, spread, gap))
    # Mirror: the left foot around the right stance foot.
    stance_right = ROBOT.foot_positions[RIGHT]
    assert bool(allowable_step(stance_right + jnp.array([0.1, 0.3]), stance_right, 0.0, LEFT, spread, gap))
    assert not bool(allowable_step(stance_right + jnp.array([0.1, -0.3]), stance_right, 0.0, LEFT, spread, gap))
    # The side is measured in the stance sole's frame: turned by 90 degrees, "right" is +x.
    assert bool(allowable_step(jnp.array([0.3, 0.0]), jnp.zeros(2), np.pi / 2, RIGHT, spread, gap))


def test_time_limit_fires_on_the_sample_that_reaches_it_in_float32():
    """10 x 0.02 s is 0.19999999 s in float32: the 0.2 s limit still fires at sample 10, not 11."""
    wiggle = np.stack([np.arange(20) * 0.01, 0.02 * (np.arange(20) % 2)], 1)  # never collinear
    times = jnp.arange(20, dtype=jnp.float32) * jnp.float32(0.02)
    index, steady = first_control_trigger(jnp.asarray(wiggle, jnp.float32), times, 1e-4, jnp.float32(0.2), 5)
    assert int(index) == 10 and not bool(steady)


def test_directional_margin_grows_with_a_sideways_exit():
    """margin + lateral |u . y|: the full lateral margin off the side edges, none off the toes, partial at a corner."""
    polygon, mask = support_polygon(ROBOT.foot_positions, ROBOT.foot_yaws, ROBOT.sole_half_extents, jnp.ones(2, bool))
    front = float(ROBOT.sole_half_extents[0, 0])
    side = float(np.max(np.asarray(polygon)[np.asarray(mask), 1]))
    def margin(cp, heading=0.0):
        return float(directional_margin(jnp.asarray(cp, jnp.float32), polygon, mask, 0.01, 0.05, jnp.full(2, heading)))

    assert margin([front + 0.03, 0.0]) == pytest.approx(0.01, abs=1e-6)
    assert margin([0.0, side + 0.03]) == pytest.approx(0.06, abs=1e-6)
    assert margin([0.0, -side - 0.03]) == pytest.approx(0.06, abs=1e-6)
    corner = np.asarray(polygon)[np.argmax(np.asarray(polygon) @ np.array([1.0, 1.0]))]
    assert margin(corner + 0.03) == pytest.approx(0.01 + 0.05 * np.sqrt(0.5), abs=1e-4)
    # The lateral axis turns with the robot: heading 90 deg makes x sideways.
    assert margin([front + 0.03, 0.0], heading=np.pi / 2) == pytest.approx(0.06, abs=1e-6)
    # The trigger with it: a capture point 3 cm out of the side does not fire; 3 cm out of the toes does.
    cp_side, cp_front = jnp.array([0.0, side + 0.03]), jnp.array([front + 0.03, 0.0])
    assert not bool(fall_trigger(cp_side, polygon, mask, margin(cp_side), 0.0, 0.3))
    assert bool(fall_trigger(cp_front, polygon, mask, margin(cp_front), 0.0, 0.3))
