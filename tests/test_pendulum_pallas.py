"""The Pallas pendulum kernel against ``predict_fall``'s scan (Pallas's interpreter on the CPU; Triton lowering)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxfall.kernels import planner
from mjxfall.kernels.pendulum import FallPrediction, predict_fall
from mjxfall.kernels.pendulum_pallas import BLOCK, FallEnd, predict_fall_end
from mjxfall.kernels.push import Push, plan_push
from mjxfall.kernels.support import support_polygon
from mjxfall.robot.asimo_like import asimo_like_params

ROBOT = asimo_like_params()
SETTINGS = dict(dt=0.02, n_steps=75)  # the planner's defaults
LANES = 200  # Pallas blocks of BLOCK lanes (not a multiple of it: the last block is padded)
TOUCHDOWN = 0.3


def _lanes(seed=0):
    """LANES CoM states near the ASIMO-like soles on four supports: both feet, each foot, none (free fall)."""
    rng = np.random.default_rng(seed)
    pos = np.stack([rng.uniform(-0.15, 0.15, LANES), rng.uniform(-0.15, 0.15, LANES),
                    rng.uniform(0.5, 0.8, LANES)], -1)
    vel = np.concatenate([rng.normal(0.0, 0.4, (LANES, 2)), rng.normal(0.0, 0.05, (LANES, 1))], -1)
    pos[:5, 2] = 0.25  # at or below the touchdown height: landed at time 0
    contact = np.stack([np.arange(LANES) % 4 != 1, np.arange(LANES) % 4 != 2], -1)
    contact[np.arange(LANES) % 16 == 3] = False  # no support: free fall
    polygon, mask = jax.vmap(lambda c: support_polygon(ROBOT.foot_positions, ROBOT.foot_yaws,
                                                       ROBOT.sole_half_extents, c))(jnp.asarray(contact))
    return jnp.asarray(pos, jnp.float32), jnp.asarray(vel, jnp.float32), polygon, mask


@pytest.fixture(scope="module")
def lanes():
    return _lanes()


@pytest.fixture(scope="module")
def scan_and_pallas(lanes):
    scan = jax.jit(jax.vmap(lambda p, v, poly, m: predict_fall(p, v, poly, m, TOUCHDOWN, **SETTINGS)))(*lanes)
    pallas = jax.jit(jax.vmap(lambda p, v, poly, m: predict_fall_end(p, v, poly, m, TOUCHDOWN, **SETTINGS)))(*lanes)
    return jax.device_get(scan), jax.device_get(pallas)


def test_the_lanes_cover_every_kind_of_fall(scan_and_pallas):
    """The comparison below means something: hinge and vertex starts, landed, caught, still falling at the horizon."""
    scan, _ = scan_and_pallas
    still_falling = ~scan.falls & ~scan.recovered & (scan.final_pos[:, 2] > TOUCHDOWN)
    assert scan.initial_is_vertex.sum() >= 20 and (~scan.initial_is_vertex).sum() >= 20
    assert scan.falls.sum() >= 20 and scan.recovered.sum() >= 20 and still_falling.sum() >= 1
    assert np.all(scan.falls[:5]) and np.all(scan.time[:5] == 0)  # landed at time 0


def test_pallas_kernel_matches_the_scan(scan_and_pallas):
    """The same step (``pendulum._fall_step``) in both: flags equal, values within float32 roundoff."""
    scan, pallas = scan_and_pallas
    assert isinstance(pallas, FallEnd) and pallas.final_pos.shape == (LANES, 3)
    for flag in ("falls", "recovered", "initial_is_vertex"):
        np.testing.assert_array_equal(getattr(pallas, flag), getattr(scan, flag), err_msg=flag)
    turn = np.angle(np.exp(1j * (pallas.direction.astype(np.float64) - scan.direction)))
    np.testing.assert_allclose(turn, 0.0, atol=1e-5)
    np.testing.assert_allclose(pallas.time, scan.time, atol=1e-5)
    np.testing.assert_allclose(pallas.final_pos, scan.final_pos, atol=1e-5)
    np.testing.assert_allclose(pallas.final_vel, scan.final_vel, atol=1e-4)
    np.testing.assert_allclose(pallas.initial_pivot, scan.initial_pivot, atol=1e-6)


def _queries(scan, times):
    """``planner.state_at`` of the scan's path at each lane's query times: (lanes, K, 3) twice."""
    read = jax.vmap(lambda pp, pv, ts: jax.vmap(lambda t: planner.state_at(pp, pv, t, SETTINGS["dt"]))(ts))
    return jax.device_get(read(scan.path_pos, scan.path_vel, times))


def test_queries_read_the_path_as_state_at_does(lanes, scan_and_pallas):
    """The kernel's states at query times (in place of the path) are ``state_at`` of the scan's path: between
    samples, at time 0, past the horizon."""
    scan, _ = scan_and_pallas
    rng = np.random.default_rng(1)
    times = jnp.asarray(np.concatenate([np.zeros((LANES, 1)), rng.uniform(0, 1.6, (LANES, 3))], -1), jnp.float32)
    out = jax.jit(jax.vmap(lambda p, v, poly, m, t: predict_fall_end(p, v, poly, m, TOUCHDOWN, t, **SETTINGS)))(
        *lanes, times)
    pos, vel = _queries(scan, times)
    assert out.query_pos.shape == (LANES, 4, 3)
    np.testing.assert_allclose(out.query_pos, pos, atol=1e-5)
    np.testing.assert_allclose(out.query_vel, vel, atol=1e-4)


def test_a_block_that_lands_early_stops_and_still_answers_late_queries():
    """A block whose lanes have all landed stops stepping: its outcome and its queries after that are the full
    loop's (the path repeats the final state)."""
    rng = np.random.default_rng(2)
    n = BLOCK
    heading = rng.uniform(-np.pi, np.pi, n)
    pos = jnp.asarray(np.stack([0.2 * np.cos(heading), 0.2 * np.sin(heading), np.full(n, 0.6)], -1), jnp.float32)
    vel = jnp.asarray(np.stack([1.5 * np.cos(heading), 1.5 * np.sin(heading), np.zeros(n)], -1), jnp.float32)
    polygon, mask = support_polygon(ROBOT.foot_positions, ROBOT.foot_yaws, ROBOT.sole_half_extents, jnp.ones(2, bool))
    polygon, mask = jnp.broadcast_to(polygon, (n,) + polygon.shape), jnp.broadcast_to(mask, (n,) + mask.shape)
    times = jnp.tile(jnp.asarray([0.1, 1.2, 1.49], jnp.float32), (n, 1))
    scan = jax.device_get(jax.jit(jax.vmap(
        lambda p, v, poly, m: predict_fall(p, v, poly, m, TOUCHDOWN, **SETTINGS)))(pos, vel, polygon, mask))
    assert scan.falls.all() and scan.time.max() < 1.0  # the whole block lands well before the horizon
    out = jax.device_get(jax.jit(jax.vmap(lambda p, v, poly, m, t: predict_fall_end(
        p, v, poly, m, TOUCHDOWN, t, **SETTINGS)))(pos, vel, polygon, mask, times))
    np.testing.assert_array_equal(out.falls, scan.falls)
    np.testing.assert_allclose(out.time, scan.time, atol=1e-5)
    np.testing.assert_allclose(out.final_pos, scan.final_pos, atol=1e-5)
    pos_q, vel_q = _queries(scan, times)
    np.testing.assert_allclose(out.query_pos, pos_q, atol=1e-5)
    np.testing.assert_allclose(out.query_vel, vel_q, atol=1e-4)
    np.testing.assert_allclose(out.query_pos[:, 1:], np.repeat(scan.final_pos[:, None], 2, 1), atol=1e-5)


def test_nested_vmaps_fold_into_one_call(lanes, scan_and_pallas):
    """vmap(vmap(.)) over (8, 25) lanes, a scalar touchdown broadcast, and one unbatched lane: the flat results."""
    _, flat = scan_and_pallas
    shaped = [x.reshape((8, 25) + x.shape[1:]) for x in lanes]
    nested = jax.jit(jax.vmap(jax.vmap(lambda p, v, poly, m: predict_fall_end(p, v, poly, m, TOUCHDOWN, **SETTINGS))))
    jaxpr = str(jax.make_jaxpr(nested)(*shaped))  # one kernel over the LANES lanes in blocks, not 8 calls of 25
    assert jaxpr.count("pallas_call") == 1 and f"grid=({-(-LANES // BLOCK)},)" in jaxpr
    out = jax.device_get(nested(*shaped))
    for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(flat)):
        np.testing.assert_array_equal(np.asarray(a).reshape(np.shape(b)), b)
    one = jax.device_get(predict_fall_end(*(x[7] for x in lanes), TOUCHDOWN, **SETTINGS))
    for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(flat)):
        np.testing.assert_allclose(a, np.asarray(b)[7], atol=1e-6)


def test_the_kernel_lowers_to_one_triton_call_for_a_gpu(lanes):
    """The GPU path compiles from what runs here: every operation of the step has a Triton lowering."""
    kernel = jax.jit(jax.vmap(lambda p, v, poly, m: predict_fall_end(p, v, poly, m, TOUCHDOWN, interpret=False,
                                                                     **SETTINGS)))
    text = kernel.trace(*lanes).lower(lowering_platforms=("cuda",)).as_text()
    assert text.count("__gpu$xla.gpu.triton") == 1
    assert f"grid_x = {-(-LANES // BLOCK)}" in text


def test_the_planner_plans_the_same_with_either_kernel():
    """``PlannerConfig.pendulum``: the plan tier with the Pallas landing pendulums gives the scan's plans."""
    config = planner.default_planner_config()
    objects = jnp.asarray([[1.2, 0.3, 0.3], [-0.4, -1.0, 0.25]], jnp.float32)
    angles = np.linspace(-np.pi, np.pi, 16, endpoint=False)
    pushes = Push(direction=jnp.asarray(angles, jnp.float32), force=jnp.full(16, 500.0),
                  duration=jnp.full(16, 0.1), height=jnp.full(16, 0.65))
    plans = {}
    for name in ("scan", "pallas"):
        kernel = jax.jit(jax.vmap(lambda push: plan_push(push, objects, ROBOT, config.replace(pendulum=name))))
        plans[name] = jax.device_get(kernel(pushes))
    scan, pallas = plans["scan"].plan, plans["pallas"].plan
    assert plans["scan"].trigger.falls.sum() >= 8
    np.testing.assert_array_equal(pallas.chosen, scan.chosen)
    np.testing.assert_array_equal(pallas.strategy, scan.strategy)
    for flag in ("valid", "falls", "caught"):
        np.testing.assert_array_equal(getattr(pallas.candidates, flag), getattr(scan.candidates, flag))
    valid = scan.candidates.valid
    np.testing.assert_allclose(pallas.candidates.direction[valid], scan.candidates.direction[valid], atol=1e-5)
    np.testing.assert_allclose(pallas.candidates.time[valid], scan.candidates.time[valid], atol=1e-5)


def test_auto_is_the_scan_off_a_gpu_and_bad_names_are_refused():
    config = planner.default_planner_config()
    assert config.pendulum == "auto"
    args = (jnp.zeros(3), jnp.zeros(3), jnp.zeros((8, 2)), jnp.zeros(8, bool))
    shape = jax.eval_shape(lambda *a: planner.landing_pendulum(*a, ROBOT, config), *args)
    assert isinstance(shape, FallPrediction) and jax.default_backend() == "cpu"
    pallas = jax.eval_shape(lambda *a: planner.landing_pendulum(*a, ROBOT, config.replace(pendulum="pallas")), *args)
    assert isinstance(pallas, FallEnd)
    with pytest.raises(ValueError, match="pendulum must be one of"):
        planner.make_planner_config(pendulum="triton")
