"""Gradient refinement of the planner's grid (kernels.refine): constructed narrow gaps, the stepping constraints,
finite gradients, and the partial-shaping direction against brute force."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxfall.kernels.angles import wrap_angle
from mjxfall.kernels.geometry import safe_fall_regions
from mjxfall.kernels.planner import (DIRECTION_SAFE, make_planner_config, plan_fall, refine_desired_direction,
                                     stance_tipping, step_prediction)
from mjxfall.kernels.push import Push, to_control_trigger
from mjxfall.kernels.robot_params import LEFT, RIGHT
from mjxfall.kernels.scoring import bisector_surrogate, score_directions
from mjxfall.kernels.strategies import Strategy, allowable_step, project_allowable, step_targets
from mjxfall.robot import asimo_like_params

ROBOT = asimo_like_params()
GRID = make_planner_config()
REFINED = make_planner_config(refine_steps=8)
N_OBJECTS = 8
BATCH = 32  # one compiled batch shape for every planner call here
GAP_DEG = 2.0  # the constructed safe gap, narrower than the grid's spacing in fall direction
#: The pushes of the constructed scenes: (direction deg, force N). The refinement's step sizes were chosen
#: on the first; the second is held out.
PUSHES = ((0.0, 350.0), (45.0, 450.0))

_trigger = jax.jit(jax.vmap(lambda push: to_control_trigger(push, ROBOT, GRID)))
_plan_grid = jax.jit(jax.vmap(lambda s, o, st: plan_fall(s, o, st, ROBOT, GRID)))
_plan_refined = jax.jit(jax.vmap(lambda s, o, st: plan_fall(s, o, st, ROBOT, REFINED)))


def _pushes(directions_deg, forces):
    n = len(directions_deg)
    return Push(direction=jnp.asarray(np.deg2rad(directions_deg), jnp.float32), force=jnp.asarray(forces, jnp.float32),
                duration=jnp.full(n, 0.1, jnp.float32), height=jnp.full(n, float(ROBOT.com_height), jnp.float32))


def _pad(tree, size=BATCH):
    return jax.tree.map(lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], size - a.shape[0], axis=0)]), tree)


def _take(tree, index):
    return jax.tree.map(lambda a: a[index], tree)


def _host(tree):
    return jax.tree.map(np.asarray, tree)


def gap_objects(com_xy, centre_deg, width_deg, radius=0.3):
    """Three objects that block every fall direction except ``width_deg`` about ``centre_deg`` (each hides 160 deg)."""
    grown = radius + float(ROBOT.robot_radius)
    dist = grown / np.sin(np.deg2rad(80.0))
    rows = np.zeros((N_OBJECTS, 3), np.float32)
    for i, c in enumerate((centre_deg - width_deg / 2 - 80.0, centre_deg + width_deg / 2 + 80.0, centre_deg + 180.0)):
        a = np.deg2rad(c)
        rows[i] = [com_xy[0] + dist * np.cos(a), com_xy[1] + dist * np.sin(a), radius]
    return rows


#: A dense grid of step targets of each foot: 5 radii x 31 angles.
DENSE_RADII = np.linspace(0.25, 0.53, 5)
DENSE_ANGLES = np.deg2rad(np.arange(10.0, 161.0, 5.0))
N_DENSE = 2 * len(DENSE_RADII) * len(DENSE_ANGLES)


@jax.jit
def _step_predictions(state, targets, swings, regions):
    """Each step's predicted fall direction, validity, and the gradient of its bisector surrogate by the target.

    Args: state: one RobotState. targets: (N_DENSE, 2) m. swings: (N_DENSE,) LEFT/RIGHT. regions: SafeRegions.
    """
    def one(target, swing):
        t = stance_tipping(state, swing, ROBOT, GRID)
        tip = (t.path_pos, t.path_vel, t.falls, t.time)

        def surrogate(x):
            p = step_prediction(state, swing, x, tip, ROBOT, GRID)
            return bisector_surrogate(p["direction"], regions), p

        (_, p), grad = jax.value_and_grad(surrogate, has_aux=True)(target)
        return p["direction"], p["valid"], grad

    return jax.vmap(one)(targets, swings)


def _dense_targets(state):
    rows, swings = [], []
    for swing in (LEFT, RIGHT):
        stance = 1 - swing
        side = 1.0 if swing == LEFT else -1.0
        rows.append(np.asarray(step_targets(state.sole_centers[stance], state.sole_yaws[stance],
                                            jnp.asarray(DENSE_RADII, jnp.float32),
                                            jnp.asarray(side * DENSE_ANGLES, jnp.float32))))
        swings.append(np.full(len(DENSE_RADII) * len(DENSE_ANGLES), swing))
    return np.concatenate(rows), np.concatenate(swings)


@pytest.fixture(scope="module")
def gaps():
    """Scenes whose only safe directions are a 2 deg gap that some off-grid step reaches and no grid candidate does.

    The gap centres are the fall directions of a dense grid of step targets
    that lie at least 3 deg from the direction of every valid grid
    candidate (No Action, lifts and the 36 grid steps).
    """
    trig = _host(_trigger(_pushes([p[0] for p in PUSHES], [p[1] for p in PUSHES])))
    free = _pad(jnp.zeros((len(PUSHES), N_OBJECTS, 3), jnp.float32))
    grid_dirs = _host(_plan_grid(_pad(jax.tree.map(jnp.asarray, trig.state)), free, _pad(jnp.asarray(trig.steady))))
    grid_dirs, grid_dirs_regions = grid_dirs.candidates, jax.tree.map(jnp.asarray, grid_dirs.regions)
    states, objects = [], []
    for k in range(len(PUSHES)):
        state = _take(trig.state, k)
        targets, swings = _dense_targets(state)
        dense, ok, _ = map(np.asarray, _step_predictions(jax.tree.map(jnp.asarray, state), jnp.asarray(targets),
                                                          jnp.asarray(swings), _take(grid_dirs_regions, k)))
        grid = np.degrees(grid_dirs.direction[k][grid_dirs.valid[k]])
        reach = np.degrees(dense[ok])
        apart = np.min(np.abs(wrap_angle(np.deg2rad(reach[:, None] - grid[None, :]))), axis=1) >= np.deg2rad(3.0)
        for centre in np.unique(np.round(reach[apart], 1))[:16]:
            states.append(k)
            objects.append(gap_objects(state.com_pos[:2], centre, GAP_DEG))
    assert len(objects) >= 8, "the construction found too few off-grid fall directions"
    n = len(objects)
    state = _pad(jax.tree.map(lambda a: jnp.asarray(a[np.asarray(states)]), trig.state))
    steady = _pad(jnp.asarray(trig.steady[np.asarray(states)]))
    objs = _pad(jnp.asarray(np.stack(objects)))
    grid = _host(_plan_grid(state, objs, steady))
    refined = _host(_plan_refined(state, objs, steady))
    return n, np.asarray(states), _host(state), grid, refined


def test_refinement_finds_safe_steps_in_gaps_the_grid_misses(gaps):
    n, which, _, grid, refined = gaps
    # The grid has no candidate whose predicted direction is safe in any of these scenes (a step's 30 deg error
    # cone is wider than the gaps: "safe" here is the direction's own, DIRECTION_SAFE)...
    assert np.all(grid.predicted_score[:n] > DIRECTION_SAFE)
    # ...and refinement steps into the gap in most of them, on the tuned push and on the held-out one.
    safe = refined.predicted_score[:n] <= DIRECTION_SAFE
    for k in range(len(PUSHES)):
        assert safe[which == k].mean() >= 0.75, (k, refined.predicted_score[:n][which == k])
    assert np.all(refined.refined[:n][safe])
    assert np.all(np.isin(refined.strategy[:n][safe], [Strategy.STEP_LEFT, Strategy.STEP_RIGHT]))
    # The construction: each scene has one safe region, the gap.
    regions_width = np.degrees(np.max(np.where(refined.regions.valid[:n], refined.regions.width[:n], 0), axis=1))
    assert np.allclose(regions_width, GAP_DEG, atol=0.01)


def _check_refined_steps(state, grid, refined, count):
    """Every refined step is allowable, complete and valid, and no plan scores worse than the grid's."""
    assert np.all(refined.predicted_score[:count] <= grid.predicted_score[:count] + 1e-6)
    rows = np.flatnonzero(refined.refined[:count])
    for i in rows:
        c = _take(refined.candidates, i)
        k = int(refined.chosen[i])
        swing = LEFT if int(c.strategy[k]) == Strategy.STEP_LEFT else RIGHT
        stance = 1 - swing
        assert bool(allowable_step(jnp.asarray(c.target[k]), state.sole_centers[i, stance], state.sole_yaws[i, stance],
                                   swing, ROBOT.leg_spread, ROBOT.min_foot_gap))
        assert bool(c.valid[k]) and bool(c.complete[k])
        assert c.switch_time[k] < c.time[k] or bool(c.caught[k])
        np.testing.assert_allclose(refined.step_target[i], c.target[k])
    return rows


def test_refined_targets_satisfy_the_stepping_constraints(gaps):
    n, _, state, grid, refined = gaps
    assert len(_check_refined_steps(state, grid, refined, n)) >= n // 2


def test_random_scenes_refined_plans_are_valid_and_never_worse():
    rng = np.random.default_rng(20)
    trig = _trigger(_pushes(rng.uniform(0, 360, BATCH), rng.uniform(250, 500, BATCH)))
    objects = np.zeros((BATCH, N_OBJECTS, 3), np.float32)
    for b in range(BATCH):
        for i in range(rng.integers(2, 6)):
            a, d = rng.uniform(0, 2 * np.pi), rng.uniform(0.8, 1.8)
            objects[b, i] = [d * np.cos(a), d * np.sin(a), rng.uniform(0.1, 0.4)]
    grid = _host(_plan_grid(trig.state, jnp.asarray(objects), trig.steady))
    refined = _host(_plan_refined(trig.state, jnp.asarray(objects), trig.steady))
    _check_refined_steps(_host(trig.state), grid, refined, BATCH)
    assert np.all(np.isfinite(refined.candidates.direction)) and not np.any(np.isnan(refined.candidates.score))


def test_the_refinement_surrogate_has_finite_gradients_at_every_grid_step(gaps):
    n, _, state, grid, _ = gaps
    s = _take(jax.tree.map(jnp.asarray, state), 0)
    c = _take(grid.candidates, 0)
    steps = np.arange(3, len(c.strategy))
    targets = np.resize(c.target[steps], (N_DENSE, 2))  # the grid's steps, repeated to the compiled shape
    swings = np.where(np.resize(c.strategy[steps], N_DENSE) == Strategy.STEP_LEFT, LEFT, RIGHT)
    regions = _take(jax.tree.map(jnp.asarray, grid.regions), 0)
    _, _, g = _step_predictions(s, jnp.asarray(targets), jnp.asarray(swings), regions)
    g = np.asarray(g)[: len(steps)]
    assert np.all(np.isfinite(g))
    assert np.mean(np.linalg.norm(g, axis=1) > 0) >= 0.5


def test_project_allowable_is_the_nearest_allowable_point():
    rng = np.random.default_rng(3)
    stance, yaw = np.array([0.02, -0.09]), 0.1
    spread, gap = float(ROBOT.leg_spread), float(ROBOT.min_foot_gap)
    # Brute force: a dense polar sampling of the allowable region of a left swing foot.
    r, a = np.meshgrid(np.linspace(0, spread, 400), np.linspace(-np.pi, np.pi, 1441))
    local = np.stack([r * np.cos(a), r * np.sin(a)], -1).reshape(-1, 2)
    local = local[local[:, 1] >= gap]
    c, s = np.cos(yaw), np.sin(yaw)
    world = stance + local @ np.array([[c, s], [-s, c]])
    targets = stance + rng.uniform(-1.0, 1.0, size=(200, 2))
    project = jax.jit(jax.vmap(lambda t: project_allowable(t, jnp.asarray(stance), yaw, LEFT, spread, gap)))
    got = np.asarray(project(jnp.asarray(targets, jnp.float32)))
    allowed = jax.vmap(lambda t: allowable_step(t, jnp.asarray(stance), yaw, LEFT, spread, gap))(jnp.asarray(got))
    assert np.all(np.asarray(allowed))
    brute = np.min(np.linalg.norm(targets[:, None] - world[None], axis=-1), axis=1)
    mine = np.linalg.norm(targets - got, axis=1)
    assert np.all(mine <= brute + 2e-3)  # the sampling is 1.5 mm apart in radius, 0.25 deg in angle
    inside = np.asarray(jax.vmap(lambda t: allowable_step(t, jnp.asarray(stance), yaw, LEFT, spread, gap))(
        jnp.asarray(targets, jnp.float32)))
    np.testing.assert_allclose(got[inside], targets[inside], atol=2e-4)


@pytest.mark.parametrize("weight", [0.0, 0.5, 3.0])
def test_refined_shaping_direction_matches_brute_force(weight):
    """The refined partial-shaping direction minimises score + weight (turn / pi)^2 over its region (brute force)."""
    config = make_planner_config(refine_shaping_steps=12, shaping_turn_weight=weight)
    objects = jnp.asarray([[1.0, 0.1, 0.3], [0.2, 1.0, 0.35], [-0.9, -0.6, 0.3], [0.0, 0.0, 0.0]], jnp.float32)
    regions = safe_fall_regions(objects, ROBOT.robot_radius, ROBOT.height, GRID.reach_factor)
    refine = jax.jit(jax.vmap(lambda p: refine_desired_direction(p, regions, config)))
    predicted = jnp.deg2rad(jnp.asarray([0.0, 20.0, 70.0, 200.0, 300.0], jnp.float32))
    got = np.asarray(refine(predicted))
    start, width, valid = (np.asarray(x) for x in (regions.start, regions.width, regions.valid))
    for p, u in zip(np.asarray(predicted), got):
        offset = np.mod(u - start, 2 * np.pi)
        assert np.any(valid & (offset <= width + 1e-4)), "outside every safe region"
        j = int(np.flatnonzero(valid & (offset <= width + 1e-4))[0])
        samples = start[j] + np.linspace(1e-3, width[j] - 1e-3, 2001)
        turn = np.asarray(wrap_angle(samples - p)) / np.pi
        objective = np.asarray(score_directions(jnp.asarray(samples, jnp.float32), regions, GRID.w1)) + weight * turn**2
        turn_u = float(wrap_angle(u - p) / np.pi)
        mine = float(score_directions(jnp.float32(u), regions, GRID.w1)) + weight * turn_u**2
        assert mine <= objective.min() + 0.02 * (1 + weight)
        if weight == 0.0:  # the score alone: the bisector, the grid's choice
            assert abs(float(wrap_angle(u - (start[j] + width[j] / 2)))) < np.deg2rad(1.0)
