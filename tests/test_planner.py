"""The planner (DESIGN 3.4-3.6): decision procedure on constructed scenes, symmetry, geometry of lifts and steps."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxfall.kernels.angles import wrap_angle
from mjxfall.kernels.geometry import safe_fall_regions
from mjxfall.kernels.pendulum import predict_fall
from mjxfall.kernels.planner import CONE_SAFE, DIRECTION_SAFE, default_planner_config, plan_fall, state_at
from mjxfall.kernels.push import Push, plan_push, to_control_trigger
from mjxfall.kernels.robot_params import LEFT, RIGHT
from mjxfall.kernels.scoring import score_directions, worst_score_within
from mjxfall.kernels.strategies import Strategy
from mjxfall.kernels.support import nearest_boundary_point, support_polygon, capture_point
from mjxfall.robot import asimo_like_params
from tests.reference import chosen_candidate

ROBOT = asimo_like_params()
CONFIG = default_planner_config()
N_OBJECTS = 8
BATCH = 512

_trigger = jax.jit(lambda push: to_control_trigger(push, ROBOT, CONFIG))
_plan = jax.jit(lambda state, objects, steady: plan_fall(state, objects, steady, ROBOT, CONFIG))
_plan_push_batch = jax.jit(jax.vmap(lambda push, objects: plan_push(push, objects, ROBOT, CONFIG)))
_plan_with_robot = jax.jit(lambda state, objects, steady, robot: plan_fall(state, objects, steady, robot, CONFIG))


def forward_push(force, direction_deg=0.0):
    return Push(
        direction=jnp.float32(np.deg2rad(direction_deg)),
        force=jnp.float32(force),
        duration=jnp.float32(0.1),
        height=ROBOT.com_height,
    )


def objects_at(origin, placements):
    """Objects [x, y, r] at (direction deg, distance m, radius m) from ``origin``, padded to N_OBJECTS rows."""
    rows = np.zeros((N_OBJECTS, 3), np.float32)
    for i, (deg, dist, radius) in enumerate(placements):
        a = np.deg2rad(deg)
        rows[i] = [origin[0] + dist * np.cos(a), origin[1] + dist * np.sin(a), radius]
    return jnp.asarray(rows)


def host(tree):
    return jax.tree.map(np.asarray, tree)


@pytest.fixture(scope="module")
def mild():
    """A 230 N forward push: falls; lifting a foot turns the fall by tens of degrees."""
    trig = _trigger(forward_push(230.0))
    assert bool(trig.falls) and bool(trig.steady) and not bool(trig.late)
    free = host(_plan(trig.state, jnp.zeros((N_OBJECTS, 3)), trig.steady))
    return trig, free


@pytest.fixture(scope="module")
def hard():
    """A 350 N forward push: no step catches this fall; steps turn it by up to about 11 deg."""
    trig = _trigger(forward_push(350.0))
    assert bool(trig.falls)
    free = host(_plan(trig.state, jnp.zeros((N_OBJECTS, 3)), trig.steady))
    assert not np.any(free.candidates.valid & ~free.candidates.falls)
    return trig, free


def deg(x):
    return float(np.degrees(x))


def test_no_objects_gives_no_action(mild):
    trig, free = mild
    assert int(free.strategy) == Strategy.NO_ACTION
    assert float(free.predicted_score) == 0.0 and not bool(free.partial_shaping) and not bool(free.unavoidable)


def test_default_fall_already_safe_gives_no_action(mild):
    trig, free = mild
    origin = np.asarray(trig.state.com_pos[:2])
    na = deg(free.candidates.direction[0])
    plan = host(_plan(trig.state, objects_at(origin, [(na + 90, 1.2, 0.2), (na - 150, 1.4, 0.3)]), trig.steady))
    assert int(plan.strategy) == Strategy.NO_ACTION and float(plan.predicted_score) <= 1.0


def test_unsafe_default_and_safe_lift_gives_that_lift(mild):
    trig, free = mild
    origin = np.asarray(trig.state.com_pos[:2])
    na, ll, lr = (deg(d) for d in free.candidates.direction[:3])
    assert abs(wrap_angle(np.deg2rad(ll - na))) > np.deg2rad(30) and abs(wrap_angle(np.deg2rad(lr - na))) > np.deg2rad(30)
    # Block the default fall and the left lift's fall; the right lift stays safe, its 15 deg error cone too (the
    # object blocking No Action sits 10 deg towards the left lift).
    towards_ll = 10.0 * np.sign(ll - na)
    plan = host(_plan(trig.state, objects_at(origin, [(na + towards_ll, 1.2, 0.2), (ll, 1.2, 0.2)]), trig.steady))
    assert plan.candidates.score[0] > 1 and plan.candidates.score[1] > 1 and plan.candidates.score[2] <= 1
    assert int(plan.strategy) == Strategy.LIFT_RIGHT and int(plan.chosen) == 2
    assert not bool(plan.partial_shaping)
    assert np.all(np.isnan(plan.step_target))


def test_unsteady_fall_considers_steps_before_lifts(mild):
    trig, free = mild
    origin = np.asarray(trig.state.com_pos[:2])
    na, ll, lr = (deg(d) for d in free.candidates.direction[:3])
    objects = objects_at(origin, [(na + 10.0 * np.sign(ll - na), 1.2, 0.2), (ll, 1.2, 0.2)])
    steady = host(_plan(trig.state, objects, True))
    unsteady = host(_plan(trig.state, objects, False))
    assert int(steady.strategy) == Strategy.LIFT_RIGHT
    # Unsteady: the lowest score over all candidates, steps included.
    assert int(unsteady.chosen) == int(np.argmin(unsteady.candidates.score))
    assert unsteady.candidates.score[unsteady.chosen] <= steady.candidates.score[2]


def test_a_prediction_within_its_error_cone_of_an_object_is_not_safe(mild):
    """An object whose blocked arc ends 5 deg from No Action's predicted direction: that direction scores <= 1, but
    No Action's 10 deg error cone reaches the object, so No Action is not safe (> 1) and the planner acts. Every
    candidate that is not caught scores the worst direction within its kind's cone (``worst_score_within``) where
    that is safe, and 1 + its own direction's score where it is not."""
    trig, free = mild
    origin = np.asarray(trig.state.com_pos[:2])
    na = deg(free.candidates.direction[0])
    probe = objects_at(origin, [(na + 90.0, 1.2, 0.2)])
    relative = probe.at[:, :2].add(-trig.state.com_pos[:2])
    regions = safe_fall_regions(relative, ROBOT.robot_radius, ROBOT.height, CONFIG.reach_factor)
    half_blocked = deg(np.pi - float(regions.width[np.argmax(regions.valid)]) / 2)
    objects = objects_at(origin, [(na + half_blocked + 5.0, 1.2, 0.2)])
    plan = host(_plan(trig.state, objects, trig.steady))
    c = plan.candidates
    own = float(score_directions(jnp.float32(c.direction[0]), plan.regions))
    assert own <= 1.0 < c.score[0]
    assert int(plan.strategy) != Strategy.NO_ACTION
    margins = np.asarray(CONFIG.score_margins)[np.where(c.strategy == 0, 0, np.where(c.strategy >= 3, 2, 1))]
    cone = np.asarray(worst_score_within(jnp.asarray(c.direction), jnp.asarray(margins), plan.regions, CONFIG.w1))
    own_scores = np.asarray(score_directions(jnp.asarray(c.direction), plan.regions, CONFIG.w1))
    want = np.where(cone <= 1.0, cone, 1.0 + own_scores)
    scored = c.valid & ~c.caught
    assert scored.sum() >= 3 and (cone[scored] <= 1.0).any() and (cone[scored] > 1.0).any()
    np.testing.assert_allclose(c.score[scored], want[scored], rtol=1e-6)
    assert not bool(plan.partial_shaping) or float(score_directions(jnp.float32(plan.predicted_direction),
                                                                    plan.regions)) > 1.0


def test_only_a_step_safe_gives_that_step(hard):
    """One object ahead blocks No Action and both lifts; only a step is safe, and the planner takes it.
    The legs are twice as fast here, so that a step lands soon enough to turn this fall past the object
    (with the swing leg alone at the spec's speeds, no step turns it by more than about 11 deg)."""
    trig, _ = hard
    fast = ROBOT.replace(leg_velocity_limits=ROBOT.leg_velocity_limits * 2)
    free = host(_plan_with_robot(trig.state, jnp.zeros((N_OBJECTS, 3)), trig.steady, fast))
    origin = np.asarray(trig.state.com_pos[:2])
    c = free.candidates
    na = deg(c.direction[0])
    # One object ahead blocks NA and both lifts (they all fall within a few degrees of straight ahead).
    objects = objects_at(origin, [(na, 1.1, 0.25)])
    plan = host(_plan_with_robot(trig.state, objects, trig.steady, fast))
    pc = plan.candidates
    # Safe by the predicted direction (no step's 30 deg cone fits past the object, so none is safe over its cone).
    assert np.all(pc.score[:3] > DIRECTION_SAFE)
    safe_steps = np.flatnonzero(pc.valid & (pc.score <= DIRECTION_SAFE) & (np.arange(len(pc.score)) >= 3))
    assert len(safe_steps) > 0
    assert int(plan.strategy) in (Strategy.STEP_LEFT, Strategy.STEP_RIGHT)
    assert int(plan.chosen) == int(np.argmin(pc.score)) and float(plan.predicted_score) <= DIRECTION_SAFE
    np.testing.assert_allclose(plan.step_target, pc.target[plan.chosen])


def test_nothing_safe_gives_lowest_score_and_a_desired_direction(hard):
    trig, free = hard
    origin = np.asarray(trig.state.com_pos[:2])
    # A ring of objects with one gap straight behind, where no candidate falls.
    ring = [(a, 1.0, 0.3) for a in (0, 45, 90, 135, -45, -90, -135)]
    plan = host(_plan(trig.state, objects_at(origin, ring), trig.steady))
    valid = plan.regions.valid
    assert valid.sum() == 1
    gap_bisector = float(plan.regions.start[valid][0] + plan.regions.width[valid][0] / 2)
    assert abs(wrap_angle(gap_bisector - np.pi)) < 1e-3
    assert np.all(plan.candidates.score[plan.candidates.valid] > 1)
    assert int(plan.chosen) == int(np.argmin(plan.candidates.score))
    assert bool(plan.partial_shaping) and not bool(plan.unavoidable)
    assert abs(wrap_angle(float(plan.desired_direction) - gap_bisector)) < 1e-4


def test_everything_blocked_is_unavoidable_no_action(hard):
    trig, _ = hard
    origin = np.asarray(trig.state.com_pos[:2])
    ring = [(a, 0.9, 0.4) for a in range(0, 360, 60)]
    plan = host(_plan(trig.state, objects_at(origin, ring), trig.steady))
    assert bool(plan.unavoidable) and int(plan.strategy) == Strategy.NO_ACTION
    assert not bool(plan.partial_shaping) and np.isinf(plan.predicted_score)


def _random_pushes_and_scenes(seed, count):
    rng = np.random.default_rng(seed)
    pushes = Push(
        direction=jnp.asarray(rng.uniform(-np.pi, np.pi, count), jnp.float32),
        force=jnp.asarray(rng.uniform(150, 700, count), jnp.float32),
        duration=jnp.asarray(rng.uniform(0.05, 0.2, count), jnp.float32),
        height=jnp.asarray(rng.uniform(0.5, 0.9, count), jnp.float32),
    )
    n = rng.integers(0, N_OBJECTS + 1, count)
    angle = rng.uniform(0, 2 * np.pi, (count, N_OBJECTS))
    radius = rng.uniform(0.1, 0.4, (count, N_OBJECTS))
    dist = radius + 0.3 + rng.uniform(0.3, 1.8, (count, N_OBJECTS))
    objects = np.stack([dist * np.cos(angle), dist * np.sin(angle), radius], -1)
    objects[np.arange(N_OBJECTS)[None, :] >= n[:, None]] = 0.0
    return pushes, jnp.asarray(objects, jnp.float32)


@pytest.fixture(scope="module")
def random_batch():
    pushes, objects = _random_pushes_and_scenes(0, BATCH)
    return pushes, objects, host(_plan_push_batch(pushes, objects))


def test_decision_rules_hold_on_random_pushes(random_batch):
    _, _, out = random_batch
    plan, trig = out.plan, out.trigger
    score = plan.candidates.score
    centre_scores = np.asarray(jax.jit(jax.vmap(score_directions))(plan.predicted_direction, plan.regions))
    seen = {"cone safe": 0, "none cone safe, own safe": 0}
    for i in np.flatnonzero(trig.falls):
        if plan.unavoidable[i]:
            assert plan.chosen[i] == 0 and plan.strategy[i] == Strategy.NO_ACTION
            continue
        want = chosen_candidate(score[i], trig.steady[i], False)
        seen["cone safe"] += int(score[i].min() <= 1)
        seen["none cone safe, own safe"] += int(1 < score[i, want] <= 2)
        assert plan.chosen[i] == want
        assert plan.candidates.valid[i, plan.chosen[i]]
        assert plan.candidates.complete[i, plan.chosen[i]]  # an incomplete step is never chosen
        # Shaping where the chosen prediction itself is unsafe (its score without the error cone, 0 if caught).
        centre = 0.0 if plan.candidates.caught[i, want] else centre_scores[i]
        assert plan.partial_shaping[i] == (centre > 1)
    assert min(seen.values()) > 0, seen  # both branches of the rule occurred


def test_mirrored_scene_and_push_give_the_mirrored_plan(random_batch):
    pushes, objects, out = random_batch
    mirrored_pushes = pushes.replace(direction=-pushes.direction)
    mirrored_objects = objects.at[..., 1].multiply(-1)
    mirror = host(_plan_push_batch(mirrored_pushes, mirrored_objects))
    n_grid = (CONFIG.n_candidates - 3) // 2
    perm = np.concatenate([[0, 2, 1], 3 + n_grid + np.arange(n_grid), 3 + np.arange(n_grid)])
    swap = {0: 0, 1: 2, 2: 1, 3: 4, 4: 3}
    a, b = out.plan.candidates, mirror.plan.candidates
    np.testing.assert_array_equal(out.trigger.falls, mirror.trigger.falls)
    checked = 0
    errors = []
    for i in np.flatnonzero(out.trigger.falls):
        np.testing.assert_array_equal(a.valid[i], b.valid[i][perm])
        falling = a.valid[i] & b.valid[i][perm] & a.falls[i] & b.falls[i][perm]
        errors.append(np.abs(wrap_angle(a.direction[i][falling] + b.direction[i][perm][falling])))
        np.testing.assert_allclose(a.score[i], b.score[i][perm], rtol=1e-4, atol=1e-4)
        # The choice mirrors unless the two best scores tie (e.g. two steps that catch the fall):
        # ties go to the lower index on both sides.
        ordered = np.sort(a.score[i][np.isfinite(a.score[i])])
        if len(ordered) > 1 and ordered[1] - ordered[0] < 1e-4:
            continue
        assert swap[int(mirror.plan.strategy[i])] == int(out.plan.strategy[i])
        checked += 1
    assert checked > 100
    errors = np.concatenate(errors)
    assert errors.max() < 1e-4


def test_lifting_a_leg_moves_the_pivot_to_the_other_sole():
    """Pushed to the left, the robot tips about the left sole's outer edge; lifting the left foot moves
    the pivot to the right sole's inner edge, so the fall still goes left but about another line."""
    trig = _trigger(forward_push(300.0, direction_deg=90.0))
    state = trig.state
    na_polygon, na_mask = support_polygon(state.sole_centers, state.sole_yaws, ROBOT.sole_half_extents, state.in_contact)
    na = predict_fall(state.com_pos, state.com_vel, na_polygon, na_mask, ROBOT.touchdown_height, dt=CONFIG.dt, n_steps=CONFIG.n_steps)
    left_outer = float(ROBOT.foot_positions[LEFT, 1] + ROBOT.sole_half_extents[LEFT, 1])
    assert float(na.initial_pivot[1]) == pytest.approx(left_outer, abs=1e-5)
    pos, vel = state_at(na.path_pos, na.path_vel, ROBOT.lift_time, CONFIG.dt)
    right_only = jnp.array([False, True])
    polygon, mask = support_polygon(state.sole_centers, state.sole_yaws, ROBOT.sole_half_extents, right_only)
    lifted = predict_fall(pos, vel, polygon, mask, ROBOT.touchdown_height, dt=CONFIG.dt, n_steps=CONFIG.n_steps)
    right_inner = float(ROBOT.foot_positions[RIGHT, 1] + ROBOT.sole_half_extents[RIGHT, 1])
    assert float(lifted.initial_pivot[1]) == pytest.approx(right_inner, abs=1e-5)
    near = nearest_boundary_point(capture_point(pos, vel), polygon, mask)
    np.testing.assert_allclose(np.asarray(lifted.initial_pivot), np.asarray(near.point), atol=1e-6)
    plan = host(_plan(state, jnp.zeros((N_OBJECTS, 3)), trig.steady))
    assert float(plan.candidates.direction[1]) == pytest.approx(float(lifted.direction), abs=1e-4)
    assert float(plan.candidates.direction[1]) == pytest.approx(np.pi / 2, abs=1e-3)  # a hinge: the edge normal



def test_single_support_sole_share_and_lift_unload_time():
    """With ``stance_sole_scale`` and ``lift_unload_time`` a lift tips about the scaled sole from the NA
    path's state at the unload time: the pivot on the stance sole's centre line moves inwards to
    ``centre + width share x half width``, and the closed form of the two pendulum phases is the planner's."""
    scale, unload = (0.9, 0.25), 0.08
    robot = ROBOT.replace(stance_sole_scale=jnp.asarray(scale, jnp.float32), lift_unload_time=jnp.float32(unload))
    trig = _trigger(forward_push(300.0, direction_deg=90.0))
    state = trig.state
    na_polygon, na_mask = support_polygon(state.sole_centers, state.sole_yaws, ROBOT.sole_half_extents, state.in_contact)
    na = predict_fall(state.com_pos, state.com_vel, na_polygon, na_mask, ROBOT.touchdown_height, dt=CONFIG.dt,
                      n_steps=CONFIG.n_steps)
    pos, vel = state_at(na.path_pos, na.path_vel, unload, CONFIG.dt)
    right_only = jnp.array([False, True])
    half = ROBOT.sole_half_extents * jnp.asarray(scale, jnp.float32)
    polygon, mask = support_polygon(state.sole_centers, state.sole_yaws, half, right_only)
    lifted = predict_fall(pos, vel, polygon, mask, ROBOT.touchdown_height, dt=CONFIG.dt, n_steps=CONFIG.n_steps)
    right_inner = float(ROBOT.foot_positions[RIGHT, 1] + scale[1] * ROBOT.sole_half_extents[RIGHT, 1])
    assert float(lifted.initial_pivot[1]) == pytest.approx(right_inner, abs=1e-5)
    plan = host(_plan_with_robot(state, jnp.zeros((N_OBJECTS, 3)), trig.steady, robot))
    rigid = host(_plan_with_robot(state, jnp.zeros((N_OBJECTS, 3)), trig.steady, ROBOT))
    assert float(plan.candidates.direction[1]) == pytest.approx(float(lifted.direction), abs=1e-4)
    assert float(plan.candidates.time[1]) == pytest.approx(unload + float(lifted.time), abs=1e-4)
    assert float(plan.candidates.switch_time[1]) == pytest.approx(unload, abs=1e-7)
    # NA stands on both soles: untouched by the single-support share.
    assert float(plan.candidates.direction[0]) == pytest.approx(float(rigid.candidates.direction[0]), abs=1e-6)
    assert float(plan.candidates.time[0]) == pytest.approx(float(rigid.candidates.time[0]), abs=1e-6)
    # The lift now tips sooner and about a line nearer the stance ankle: it lands sooner than the rigid sole's.
    assert float(plan.candidates.time[1]) < float(rigid.candidates.time[1])

def test_step_targets_respect_reach_side_and_time(random_batch):
    _, _, out = random_batch
    c = out.plan.candidates
    n_grid = (CONFIG.n_candidates - 3) // 2
    feet = np.asarray(ROBOT.foot_positions)
    for block, swing in ((slice(3, 3 + n_grid), LEFT), (slice(3 + n_grid, None), RIGHT)):
        stance = feet[1 - swing]
        targets = c.target[:, block]
        valid = c.valid[:, block]
        offset = targets - stance
        side = 1.0 if swing == LEFT else -1.0
        reach = np.linalg.norm(offset, axis=-1)
        assert np.all(reach[valid] <= float(ROBOT.leg_spread) + 1e-6)
        assert np.all(side * offset[..., 1][valid] >= float(ROBOT.min_foot_gap) - 1e-6)
        # Every landing happens before the predicted touchdown (at it, for a step that catches the fall).
        falls = c.falls[:, block]
        assert np.all(c.switch_time[:, block][valid & falls] < c.time[:, block][valid & falls])
        assert np.all(c.switch_time[:, block][valid] <= c.time[:, block][valid] + 1e-6)
    # Targets outside the region are never valid, and some inside are.
    assert c.valid[:, 3:].any() and not c.valid[:, 3:].all()


def test_incomplete_step_is_excluded():
    """A push so hard the robot lands before any step could: no step is valid or chosen."""
    trig = _trigger(forward_push(2500.0, direction_deg=-20.0))
    plan = host(_plan(trig.state, jnp.zeros((N_OBJECTS, 3)), trig.steady))
    c = plan.candidates
    assert not c.complete[3:].any() and not c.valid[3:].any()
    assert int(plan.strategy) not in (Strategy.STEP_LEFT, Strategy.STEP_RIGHT)


def test_batched_equals_unbatched_in_float64(random_batch):
    """vmap over pushes equals one push at a time. In float64, so that rounding cannot flip a borderline
    comparison (a step that lands just before touchdown) between the two differently fused programs."""
    pushes, objects, out32 = random_batch
    with jax.enable_x64(True):
        to64 = lambda tree: jax.tree.map(lambda a: jnp.asarray(a, jnp.float64) if jnp.issubdtype(a.dtype, jnp.floating) else a, tree)  # noqa: E731
        robot, config = to64(ROBOT), to64(CONFIG)
        count = 8
        sub_pushes = to64(jax.tree.map(lambda a: a[:count], pushes))
        sub_objects = jnp.asarray(objects[:count], jnp.float64)
        batched = host(jax.jit(jax.vmap(lambda p, o: plan_push(p, o, robot, config)))(sub_pushes, sub_objects))
        single = jax.jit(lambda p, o: plan_push(p, o, robot, config))
        assert batched.plan.candidates.direction.dtype == np.float64
        for i in range(count):
            one = host(single(jax.tree.map(lambda a: a[i], sub_pushes), sub_objects[i]))
            mine = jax.tree.map(lambda a: a[i], batched)
            for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(mine)):
                np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)
    # float32 agrees with float64 on the choice for most pushes, and on the falling directions closely.
    agree = out32.plan.chosen[:count] == batched.plan.chosen
    assert agree.mean() >= 0.75
    a, b = out32.plan.candidates, batched.plan.candidates
    both = a.falls[:count] & b.falls & a.valid[:count] & b.valid
    err = np.abs(wrap_angle(a.direction[:count][both] - b.direction[both]))
    assert np.median(err) < 1e-3 and np.percentile(err, 95) < 2e-2


def test_step_target_to_score_chain_is_differentiable(hard):
    """The score of a step's fall has a finite, non-zero gradient with respect to its target (DESIGN 3.5)."""
    trig, free = hard
    state = trig.state
    objects = objects_at(np.asarray(state.com_pos[:2]), [(0.0, 1.1, 0.25), (60.0, 1.3, 0.2)])
    from mjxfall.kernels.geometry import safe_fall_regions
    from mjxfall.kernels.scoring import score_directions
    from mjxfall.kernels.planner import _fall, _direction

    regions = safe_fall_regions(objects.at[:, :2].add(-state.com_pos[:2]), ROBOT.robot_radius, ROBOT.height)
    k = int(np.flatnonzero(free.candidates.valid & (np.arange(len(free.candidates.valid)) >= 3))[0])
    swing = LEFT if free.candidates.strategy[k] == Strategy.STEP_LEFT else RIGHT
    t_switch = float(free.candidates.switch_time[k])

    def score_of(target):
        stance_only = jnp.arange(2) == 1 - swing
        tip = _fall(state.com_pos, state.com_vel, state.sole_centers, state.sole_yaws, stance_only, ROBOT, CONFIG)
        pos, vel = state_at(tip.path_pos, tip.path_vel, t_switch, CONFIG.dt)
        after = _fall(pos, vel, state.sole_centers.at[swing].set(target), state.sole_yaws, jnp.ones(2, bool), ROBOT, CONFIG)
        return score_directions(_direction(state.com_pos, after.final_pos), regions)

    grad = np.asarray(jax.grad(score_of)(jnp.asarray(free.candidates.target[k])))
    assert np.all(np.isfinite(grad)) and np.linalg.norm(grad) > 0


def test_no_nan_over_a_random_grid_of_10k_pushes():
    for chunk in range(20):  # 20 x 512 = 10,240 pushes through the one compiled batch shape
        pushes, objects = _random_pushes_and_scenes(100 + chunk, BATCH)
        out = host(_plan_push_batch(pushes, objects))
        c = out.plan.candidates
        assert np.all(np.isfinite(c.direction)) and np.all(np.isfinite(c.time))
        assert not np.any(np.isnan(c.score))
        assert np.all(np.isfinite(out.plan.desired_direction)) and np.all(np.isfinite(out.trigger.state.com_pos))
        assert np.all(np.isfinite(c.score[:, 0]) | out.plan.unavoidable)



def test_jit_equals_no_jit_on_a_small_candidate_grid(mild):
    trig, _ = mild
    small = CONFIG.replace(step_radii=jnp.array([0.4]), step_angles=jnp.deg2rad(jnp.array([40.0, 100.0])))
    objects = objects_at(np.asarray(trig.state.com_pos[:2]), [(0.0, 1.2, 0.2), (50.0, 1.4, 0.3)])
    eager = host(plan_fall(trig.state, objects, trig.steady, ROBOT, small))
    jitted = host(jax.jit(lambda s, o: plan_fall(s, o, True, ROBOT, small))(trig.state, objects))
    assert eager.candidates.score.shape == (7,)
    np.testing.assert_allclose(eager.candidates.direction, jitted.candidates.direction, atol=1e-5)
    np.testing.assert_allclose(eager.candidates.score, jitted.candidates.score, rtol=1e-5, atol=1e-5)
    assert int(eager.chosen) == int(jitted.chosen)


def test_a_fall_still_going_at_the_horizon_is_not_scored_as_caught(hard):
    """A step whose pendulum has not landed when the planner's horizon ends is scored on the direction it was
    falling in, not 0: only a capture point back inside the polygon (a caught fall) scores 0."""
    from mjxfall.kernels.planner import make_planner_config
    from mjxfall.kernels.scoring import score_directions
    from mjxfall.kernels.geometry import safe_fall_regions

    trig, _ = hard
    short = make_planner_config(horizon=0.4)  # 0.4 s a phase: the quicker steps land, their fall goes on past it
    objects = objects_at(np.asarray(trig.state.com_pos[:2]), [(0.0, 1.0, 0.3), (60.0, 1.0, 0.3), (-60.0, 1.0, 0.3)])
    plan = host(jax.jit(lambda s, o, st: plan_fall(s, o, st, ROBOT, short))(trig.state, objects, trig.steady))
    c = plan.candidates
    going = c.valid & ~c.falls
    steps = c.strategy >= Strategy.STEP_LEFT
    assert (going & steps).sum() >= 3 and not c.caught[going].any()  # still falling at the horizon, not caught
    relative = np.asarray(objects).copy()
    relative[:, :2] -= np.asarray(trig.state.com_pos[:2])
    regions = safe_fall_regions(jnp.asarray(relative), ROBOT.robot_radius, ROBOT.height, short.reach_factor)
    raw = np.asarray(score_directions(jnp.asarray(c.direction), regions, short.w1))
    assert (c.score[going] > CONE_SAFE).all()  # falling into the objects' arcs: not safe over the cone either
    np.testing.assert_allclose(c.score[going], CONE_SAFE + raw[going], atol=1e-5)
    assert (c.score[going] > 0.0).any()


def test_a_caught_fall_scores_zero(mild):
    """Under the mild push some lift or step brings the capture point back inside the polygon: caught, score 0."""
    _, free = mild
    c = free.candidates
    caught = c.valid & c.caught
    assert caught.any() and not c.falls[caught].any()
    np.testing.assert_array_equal(c.score[caught], 0.0)
    # Caught is the pendulum's recovery, never a fall.
    assert not (c.caught & c.falls).any()
