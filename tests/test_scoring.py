"""Fall direction scores (DESIGN 3.2) against the spec's formulas evaluated directly in NumPy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjxfall
from tests import reference
from tests.test_geometry import ROBOT_HEIGHT, ROBOT_RADIUS, random_scenes

TWO_PI = 2 * np.pi
THETA = np.linspace(-np.pi, np.pi, 10_000, endpoint=False) + 3e-5


def _regions(objects):
    return mjxfall.safe_fall_regions(objects, ROBOT_RADIUS, ROBOT_HEIGHT)


scores_batched = jax.jit(jax.vmap(lambda o, t: mjxfall.score_directions(t, _regions(o)), in_axes=(0, None)))
bisector_batched = jax.jit(jax.vmap(lambda o, t: mjxfall.nearest_safe_bisector(t, _regions(o)), in_axes=(0, None)))


@pytest.fixture(scope="module")
def scenes():
    return random_scenes(2, 24)


@pytest.fixture(scope="module")
def scores(scenes):
    return np.asarray(scores_batched(jnp.asarray(scenes), jnp.asarray(THETA, jnp.float32)))


def _near_edge(theta, regions, tol=1e-4):
    edges = [e for s, w in regions for e in (s, s + w)]
    if not edges:
        return np.zeros(theta.shape, bool)
    return np.min(np.abs(reference.wrap(theta[:, None] - np.array(edges)[None, :])), axis=1) < tol


def test_scores_match_the_formulas_on_10k_directions(scenes, scores):
    for i, scene in enumerate(scenes):
        regions = reference.safe_regions(scene, ROBOT_RADIUS, ROBOT_HEIGHT)
        want = reference.scores(THETA, regions)
        keep = ~_near_edge(THETA, regions)
        np.testing.assert_allclose(scores[i][keep], want[keep], rtol=2e-4, atol=2e-4)


def test_score_at_most_one_exactly_inside_safe_regions(scenes, scores):
    for i, scene in enumerate(scenes):
        regions = reference.safe_regions(scene, ROBOT_RADIUS, ROBOT_HEIGHT)
        inside = np.zeros(THETA.shape, bool)
        for s, w in regions:
            inside |= (THETA - s) % TWO_PI <= w
        keep = ~_near_edge(THETA, regions)
        assert np.all(scores[i][keep & inside] <= 1.0)
        assert np.all(scores[i][keep & ~inside] > 1.0)


def test_zero_only_on_the_bisector_of_the_widest_region(scenes):
    for scene in scenes[:8]:
        regions = _regions(jnp.asarray(scene))
        valid = np.asarray(regions.valid)
        widest = np.argmax(np.where(valid, np.asarray(regions.width), -1))
        bisector = np.asarray(regions.bisector)[widest]
        assert float(mjxfall.score_directions(bisector, regions)) == pytest.approx(0.0, abs=1e-5)
        others = np.asarray(regions.bisector)[valid & (np.arange(len(valid)) != widest)]
        if len(others):
            assert np.all(np.asarray(mjxfall.score_directions(others, regions)) > 1e-3)


def test_whole_circle_free_scores_zero_everywhere():
    regions = _regions(jnp.zeros((3, 3)))
    np.testing.assert_array_equal(np.asarray(mjxfall.score_directions(jnp.asarray(THETA), regions)), 0.0)


def test_theta_broadcasts_over_any_shape(scenes, scores):
    grid = jnp.asarray(THETA[:120].reshape(2, 3, 20), jnp.float32)
    out = mjxfall.score_directions(grid, _regions(jnp.asarray(scenes[0])))
    assert out.shape == (2, 3, 20)
    np.testing.assert_allclose(np.asarray(out).ravel(), scores[0][:120], rtol=1e-6)


def test_weights_w1_shift_the_balance(scenes):
    regions_np = reference.safe_regions(scenes[3], ROBOT_RADIUS, ROBOT_HEIGHT)
    regions = _regions(jnp.asarray(scenes[3]))
    keep = ~_near_edge(THETA, regions_np)
    for w1 in (0.0, 0.25, 0.9):
        got = np.asarray(mjxfall.score_directions(jnp.asarray(THETA), regions, w1=w1))
        np.testing.assert_allclose(got[keep], reference.scores(THETA, regions_np, w1=w1)[keep], rtol=2e-4, atol=2e-4)


def test_nearest_safe_bisector_inside_and_outside(scenes):
    bis = np.asarray(bisector_batched(jnp.asarray(scenes), jnp.asarray(THETA[::50], jnp.float32)))
    for i, scene in enumerate(scenes):
        regions = reference.safe_regions(scene, ROBOT_RADIUS, ROBOT_HEIGHT)
        for t, got in zip(THETA[::50], bis[i]):
            best = None
            for s, w in regions:
                offset = (t - s) % TWO_PI
                dist = 0.0 if offset <= w else min(offset - w, TWO_PI - offset)
                if best is None or (dist, -w) < best[0]:
                    best = ((dist, -w), s + w / 2, w)
            want = t if best[2] >= TWO_PI - 1e-9 else best[1]
            assert abs(reference.wrap(got - want)) < 1e-4


def test_bisector_keeps_theta_when_nothing_to_steer_to():
    theta = jnp.array([0.3, -2.0])
    free = _regions(jnp.zeros((2, 3)))
    np.testing.assert_allclose(np.asarray(mjxfall.nearest_safe_bisector(theta, free)), [0.3, -2.0], atol=1e-6)


def test_gradients_finite_away_from_edges(scenes):
    def total(objects, theta):
        return jnp.sum(mjxfall.score_directions(theta, _regions(objects)))

    # jit: compiled once per shape (eager, every op of the gradient compiles and dispatches on its own)
    grad_both = jax.jit(jax.grad(total, argnums=(0, 1)))
    theta = jnp.asarray(THETA[::997], jnp.float32)
    for scene in scenes[:6]:
        g_obj, g_theta = grad_both(jnp.asarray(scene), theta)
        assert np.all(np.isfinite(np.asarray(g_obj))) and np.all(np.isfinite(np.asarray(g_theta)))
    # The width term is smooth in the object's position: check one derivative by central differences.
    scene = jnp.asarray(scenes[1])
    t = jnp.asarray([float(THETA[1234])])
    eps = 1e-3
    g = jax.jit(jax.grad(lambda o: total(o, t)))(scene)
    with jax.enable_x64(True):
        s64 = jnp.asarray(scenes[1], jnp.float64)
        bump = jnp.zeros_like(s64).at[0, 0].set(eps)
        total64 = jax.jit(total)
        fd = (total64(s64 + bump, t.astype(jnp.float64)) - total64(s64 - bump, t.astype(jnp.float64))) / (2 * eps)
    assert float(g[0, 0]) == pytest.approx(float(fd), rel=2e-2, abs=2e-3)


def test_float32_matches_float64(scenes, scores):
    with jax.enable_x64(True):
        s64 = jax.vmap(lambda o: mjxfall.score_directions(jnp.asarray(THETA), _regions(o)))(
            jnp.asarray(scenes, jnp.float64)
        )
        assert s64.dtype == jnp.float64
    s64 = np.asarray(s64)
    for i, scene in enumerate(scenes):
        keep = ~_near_edge(THETA, reference.safe_regions(scene, ROBOT_RADIUS, ROBOT_HEIGHT), tol=1e-3)
        np.testing.assert_allclose(scores[i][keep], s64[i][keep], rtol=1e-4, atol=1e-4)


def test_jit_equals_no_jit(scenes, scores):
    eager = np.asarray(mjxfall.score_directions(jnp.asarray(THETA, jnp.float32), _regions(jnp.asarray(scenes[5]))))
    np.testing.assert_allclose(eager, scores[5], rtol=1e-6, atol=1e-6)


def test_worst_score_on_arc_is_the_dense_maximum_and_sees_every_blocked_direction(scenes, scores):
    """``worst_score_on_arc`` against the maximum of the 10k-direction scores on the same arc (brute force), for
    64 random arcs of each random scene: never above it (beyond the dense grid's own resolution), and unsafe (> 1) exactly where some direction of
    the arc is (a grown object's blocked arc is at least 2 asin(r / reach) ~ 18 deg wide, wider than the <= 5.7 deg
    between the arc's samples, so none slips between them)."""
    from mjxfall.kernels.scoring import worst_score_on_arc

    rng = np.random.default_rng(3)
    theta = rng.uniform(-np.pi, np.pi, 64).astype(np.float32)
    target = rng.uniform(-np.pi, np.pi, 64).astype(np.float32)
    worst = np.asarray(jax.jit(jax.vmap(lambda o: worst_score_on_arc(theta, target, _regions(o))))(jnp.asarray(scenes)))
    ends = np.asarray(scores_batched(jnp.asarray(scenes), jnp.asarray(np.concatenate([theta, target]))))
    turn = reference.wrap(target - theta)
    mid = theta + turn / 2
    on_arc = np.abs(reference.wrap(THETA[None, :] - mid[:, None])) <= np.abs(turn)[:, None] / 2  # (64, 10k)
    checked = 0
    for k in range(len(scenes)):
        dense = np.maximum(np.where(on_arc, scores[k][None, :], -np.inf).max(axis=1),
                           np.maximum(ends[k, :64], ends[k, 64:]))
        if np.isinf(dense).all():
            assert np.isinf(worst[k]).all()
            continue
        regions = _regions(jnp.asarray(scenes[k]))
        narrowest = float(np.min(np.asarray(regions.width)[np.asarray(regions.valid)]))
        # The dense grid itself misses a peak by up to its spacing times the steepest score slope (w2 / half width).
        tol = 1e-4 + (TWO_PI / len(THETA)) / narrowest
        np.testing.assert_array_less(worst[k], dense + tol)
        np.testing.assert_array_equal(worst[k] > 1.0, dense > 1.0)
        checked += int((dense > 1.0).sum() and (dense <= 1.0).sum())
    assert checked > 0  # both kinds of arc occurred


def test_unsafe_depth_is_the_distance_to_the_nearest_safe_direction(scenes, scores):
    """``unsafe_depth`` against brute force: the angular distance from each of 512 random directions to the nearest
    of the 10k directions that score <= 1 (safe), within the grid's spacing; 0 for a safe direction."""
    from mjxfall.kernels.scoring import unsafe_depth

    rng = np.random.default_rng(5)
    theta = rng.uniform(-np.pi, np.pi, 512).astype(np.float32)
    depth = np.asarray(jax.jit(jax.vmap(lambda o: unsafe_depth(theta, _regions(o))))(jnp.asarray(scenes)))
    own = np.asarray(scores_batched(jnp.asarray(scenes), jnp.asarray(theta)))
    spacing = TWO_PI / len(THETA)
    for k in range(len(scenes)):
        safe = THETA[scores[k] <= 1.0]
        if safe.size == 0:
            assert np.isinf(depth[k]).all()
            continue
        dense = np.min(np.abs(reference.wrap(theta[:, None] - safe[None, :])), axis=1)
        np.testing.assert_allclose(depth[k], dense, atol=spacing + 1e-5)
        assert (depth[k][own[k] <= 1.0] == 0.0).all() and (depth[k][own[k] > 1.0 + 1e-4] > 0.0).all()


def test_the_worst_score_within_a_margin_is_the_dense_cones_worst(scenes, scores):
    """``worst_score_within`` against brute force: the maximum of the 10k-direction scores within +-margin of each of
    64 random directions (margins 0-30 deg) of each random scene. Safe (<= 1) exactly where every direction of the
    cone is; where the cone lies inside one region the value is the dense maximum (its ends, which are sampled);
    elsewhere above 1 and never above the dense maximum. Cones with an end within 1e-3 rad of a region edge are left
    out (there the dense grid itself cannot tell)."""
    from mjxfall.kernels.scoring import worst_score_within

    rng = np.random.default_rng(11)
    theta = rng.uniform(-np.pi, np.pi, 64).astype(np.float32)
    margin = np.deg2rad(rng.uniform(0.0, 30.0, 64)).astype(np.float32)
    margin[:4] = 0.0
    worst = np.asarray(jax.jit(jax.vmap(lambda o: worst_score_within(theta, margin, _regions(o))))(jnp.asarray(scenes)))
    ends = np.asarray(scores_batched(jnp.asarray(scenes), jnp.asarray(np.concatenate([theta - margin, theta + margin]))))
    centre = np.asarray(scores_batched(jnp.asarray(scenes), jnp.asarray(theta)))
    in_cone = np.abs(reference.wrap(THETA[None, :] - theta[:, None])) <= margin[:, None]  # (64, 10k)
    seen = {"safe": 0, "unsafe": 0}
    for k, scene in enumerate(scenes):
        np.testing.assert_array_equal(worst[k][:4], centre[k][:4])  # margin 0: the direction's own score
        regions = reference.safe_regions(scene, ROBOT_RADIUS, ROBOT_HEIGHT)
        if not regions:
            assert np.isinf(worst[k]).all()
            continue
        dense = np.maximum(np.where(in_cone, scores[k][None, :], -np.inf).max(axis=1),
                           np.maximum(ends[k, :64], ends[k, 64:]))
        clear = ~(_near_edge(theta - margin, regions, 1e-3) | _near_edge(theta + margin, regions, 1e-3))
        narrowest = min(w for _, w in regions)
        tol = 1e-4 + (TWO_PI / len(THETA)) / narrowest
        safe = clear & (dense <= 1.0)
        np.testing.assert_array_equal(worst[k][clear] <= 1.0, dense[clear] <= 1.0)
        np.testing.assert_allclose(worst[k][safe], dense[safe], atol=tol)
        np.testing.assert_array_less(worst[k][clear & ~safe], dense[clear & ~safe] + tol)
        seen["safe"] += int(safe.sum())
        seen["unsafe"] += int((clear & ~safe).sum())
    assert seen["safe"] > 0 and seen["unsafe"] > 0


def test_a_cone_across_a_blocked_arc_narrower_than_its_samples_is_unsafe():
    """Two safe regions 2 deg apart; a +-20 deg cone (samples 5 deg apart) whose samples all fall in them: every
    sample scores <= 1, and the cone is still unsafe (> 1), since a direction between two samples is blocked."""
    from mjxfall.kernels.geometry import SafeRegions
    from mjxfall.kernels.scoring import worst_score_on_arc, worst_score_within

    d = np.deg2rad
    regions = SafeRegions(start=jnp.asarray([d(0.0), d(3.0), 0.0], jnp.float32),
                          width=jnp.asarray([d(1.0), d(180.0), 0.0], jnp.float32),
                          valid=jnp.asarray([True, True, False]))
    theta, margin = jnp.float32(d(20.5)), jnp.float32(d(20.0))  # samples at 0.5, 5.5, ..., 40.5 deg
    assert float(worst_score_on_arc(theta - margin, theta + margin, regions, n_samples=9)) <= 1.0
    assert float(worst_score_within(theta, margin, regions)) > 1.0
    inside = jnp.float32(d(60.0))  # a cone well inside the wide region: safe, and its worst is an end's score
    np.testing.assert_allclose(float(worst_score_within(inside, margin, regions)),
                               float(mjxfall.score_directions(inside - margin, regions)), rtol=1e-6)
