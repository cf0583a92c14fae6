"""Safe fall regions (DESIGN 3.1) against a NumPy interval sweep, brute-force sampling and closed forms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjxfall
from tests import reference

ROBOT_RADIUS = 0.3
ROBOT_HEIGHT = 1.3
N_MAX = 6
TWO_PI = 2 * np.pi

regions_batched = jax.jit(jax.vmap(lambda o: mjxfall.safe_fall_regions(o, ROBOT_RADIUS, ROBOT_HEIGHT)))
regions_single = jax.jit(lambda o: mjxfall.safe_fall_regions(o, ROBOT_RADIUS, ROBOT_HEIGHT))


def random_scenes(seed, count, n_max=N_MAX, spread=3.0):
    """Scenes of 1..n_max objects clear of the robot circle, padded with r = 0 rows."""
    rng = np.random.default_rng(seed)
    scenes = np.zeros((count, n_max, 3), dtype=np.float32)
    for i in range(count):
        n = rng.integers(1, n_max + 1)
        r = rng.uniform(0.05, 0.5, n)
        angle = rng.uniform(0, TWO_PI, n)
        dist = r + ROBOT_RADIUS + rng.uniform(0.02, spread, n)
        scenes[i, :n] = np.stack([dist * np.cos(angle), dist * np.sin(angle), r], axis=1)
        scenes[i] = scenes[i][rng.permutation(n_max)]
    return scenes


def as_pairs(regions, index=None):
    """Valid (start, width) pairs of one scene of a (possibly batched) SafeRegions, sorted."""
    start, width, valid = (np.asarray(a, dtype=float) for a in (regions.start, regions.width, regions.valid))
    if index is not None:
        start, width, valid = start[index], width[index], valid[index].astype(bool)
    return sorted(zip(start[valid.astype(bool)], width[valid.astype(bool)]))


def assert_same_regions(got, want, atol=2e-5):
    assert len(got) == len(want), (got, want)
    for (s0, w0), (s1, w1) in zip(sorted(got), sorted(want)):
        assert abs(reference.wrap(s0 - s1)) < atol, (got, want)
        assert abs(w0 - w1) < atol, (got, want)


@pytest.fixture(scope="module")
def scenes():
    return random_scenes(0, 256)


@pytest.fixture(scope="module")
def batched(scenes):
    return regions_batched(jnp.asarray(scenes))


def test_regions_match_numpy_interval_sweep(scenes, batched):
    for i, scene in enumerate(scenes):
        want = reference.safe_regions(scene, ROBOT_RADIUS, ROBOT_HEIGHT)
        assert_same_regions(as_pairs(batched, i), want)


def test_sampled_directions_agree_with_interval_membership(scenes, batched):
    theta = np.linspace(0, TWO_PI, 10_000, endpoint=False) + 1e-4
    checked = 0
    for i, scene in enumerate(scenes[:64]):
        arcs = reference.blocked_arcs(scene, ROBOT_RADIUS, ROBOT_HEIGHT)
        gap = np.array([np.abs(reference.wrap(theta - c)) - h for c, h in arcs] or [np.ones_like(theta)]).T
        blocked = np.any(gap < 0, axis=1)
        clear_of_edges = np.all(np.abs(gap) > 1e-4, axis=1)
        start, width, valid = (np.asarray(a[i]) for a in (batched.start, batched.width, batched.valid))
        offset = (theta[:, None] - start[None, :]) % TWO_PI
        member = np.any(valid[None, :] & (offset <= width[None, :]), axis=1)
        np.testing.assert_array_equal(member[clear_of_edges], ~blocked[clear_of_edges])
        checked += clear_of_edges.sum()
    assert checked > 0.99 * 64 * theta.size


def test_rotating_the_scene_rotates_the_regions(scenes, batched):
    alpha = 0.7
    c, s = np.cos(alpha), np.sin(alpha)
    rotated = scenes.copy()
    rotated[..., 0] = c * scenes[..., 0] - s * scenes[..., 1]
    rotated[..., 1] = s * scenes[..., 0] + c * scenes[..., 1]
    out = regions_batched(jnp.asarray(rotated))
    for i in range(len(scenes)):
        original = as_pairs(batched, i)
        if len(original) == 1 and original[0][1] >= TWO_PI - 1e-6:
            continue  # the whole circle has no start to rotate
        assert_same_regions(as_pairs(out, i), [((s0 + alpha) % TWO_PI, w) for s0, w in original], atol=5e-5)


def test_mirroring_the_scene_mirrors_the_regions(scenes, batched):
    mirrored = scenes.copy()
    mirrored[..., 1] *= -1
    out = regions_batched(jnp.asarray(mirrored))
    for i in range(len(scenes)):
        original = as_pairs(batched, i)
        if len(original) == 1 and original[0][1] >= TWO_PI - 1e-6:
            continue
        assert_same_regions(as_pairs(out, i), [((-s0 - w) % TWO_PI, w) for s0, w in original], atol=5e-5)


def test_padding_rows_change_nothing(scenes, batched):
    padded = np.concatenate([np.zeros((len(scenes), 3, 3), np.float32), scenes], axis=1)
    padded[:, 0] = [5.0, 5.0, 0.0]  # a zero-radius row far away is padding too
    padded[:, 1] = [0.5, 0.5, -1.0]  # so is a negative radius
    out = jax.vmap(lambda o: mjxfall.safe_fall_regions(o, ROBOT_RADIUS, ROBOT_HEIGHT))(jnp.asarray(padded))
    for i in range(len(scenes)):
        assert_same_regions(as_pairs(out, i), as_pairs(batched, i))


def test_region_count_matches_paper_equation_1_when_its_assumptions_hold():
    """n_sf = n_obj - n_int when the arcs' overlap graph is a forest of paths not covering the circle."""
    scenes = random_scenes(1, 512, spread=2.0)
    out = regions_batched(jnp.asarray(scenes))
    counts = np.asarray(out.count)
    tested = 0
    for i, scene in enumerate(scenes):
        arcs = reference.blocked_arcs(scene, ROBOT_RADIUS, ROBOT_HEIGHT)
        n = len(arcs)
        edges = [
            (a, b)
            for a in range(n)
            for b in range(a + 1, n)
            if abs(reference.wrap(arcs[a][0] - arcs[b][0])) < arcs[a][1] + arcs[b][1]
        ]
        degree = np.bincount(np.array(edges, dtype=int).ravel(), minlength=n) if edges else np.zeros(n)
        parent = list(range(n))

        def find(k):
            while parent[k] != k:
                k = parent[k]
            return k

        acyclic = True
        for a, b in edges:
            ra, rb = find(a), find(b)
            acyclic &= ra != rb
            parent[ra] = rb
        covers = len(reference.safe_regions(scene, ROBOT_RADIUS, ROBOT_HEIGHT)) == 0
        if n >= 1 and acyclic and np.all(degree <= 2) and not covers:
            assert counts[i] == n - len(edges), (scene, arcs)
            tested += 1
    assert tested > 200


def test_no_counted_object_gives_the_whole_circle():
    for objects in (np.zeros((0, 3)), np.zeros((4, 3)), np.array([[9.0, 0.0, 0.3], [0.0, -8.0, 0.5]])):
        out = mjxfall.safe_fall_regions(jnp.asarray(objects, jnp.float32), ROBOT_RADIUS, ROBOT_HEIGHT)
        assert int(out.count) == 1
        assert_same_regions(as_pairs(out), [(0.0, TWO_PI)])


def test_object_just_inside_and_just_beyond_reach():
    reach = 1.5 * ROBOT_HEIGHT
    r = 0.2
    near = r + ROBOT_RADIUS + reach - 1e-3
    far = r + ROBOT_RADIUS + reach + 1e-3
    assert int(regions_single(jnp.array([[near, 0.0, r]])).count) == 1
    assert as_pairs(regions_single(jnp.array([[near, 0.0, r]])))[0][1] < TWO_PI - 0.1
    assert_same_regions(as_pairs(regions_single(jnp.array([[far, 0.0, r]]))), [(0.0, TWO_PI)])


def test_object_overlapping_the_origin_blocks_a_half_circle():
    """d <= R: the half-width is pi/2, and gradients stay finite at d = R exactly."""
    for d in (0.0, 0.2, 0.5):  # R = 0.2 + 0.3 = 0.5
        out = regions_single(jnp.array([[0.0, d, 0.2]]))
        pairs = as_pairs(out)
        assert len(pairs) == 1 and abs(pairs[0][1] - np.pi) < 1e-5
        if d > 0:
            assert abs(reference.wrap(pairs[0][0] - (np.pi / 2 + np.pi / 2))) < 1e-5

    def free_width(objects):
        return jnp.sum(jnp.where(regions_single(objects).valid, regions_single(objects).width, 0.0))

    for d in (0.5, 0.5 + 1e-7, 0.0):
        grad = jax.grad(free_width)(jnp.array([[0.0, d, 0.2], [2.0, 0.0, 0.1]]))
        assert np.all(np.isfinite(np.asarray(grad))), (d, grad)


def test_everything_blocked_gives_no_region():
    angles = np.linspace(0, TWO_PI, 5, endpoint=False)
    ring = np.stack([0.9 * np.cos(angles), 0.9 * np.sin(angles), np.full(5, 0.45)], axis=1)
    out = regions_single(jnp.asarray(ring, jnp.float32))
    assert int(out.count) == 0
    assert np.all(np.isinf(np.asarray(mjxfall.score_directions(jnp.linspace(0, 6, 7), out))))


def test_two_touching_objects_leave_no_sliver_between_them():
    r, d = 0.2, 1.5
    half = np.arcsin((r + ROBOT_RADIUS) / d)
    objects = np.array([[d, 0.0, r], [d * np.cos(2 * half), d * np.sin(2 * half), r]], np.float32)
    out = regions_single(jnp.asarray(objects))
    assert int(out.count) == 1
    (start, width), = as_pairs(out)
    assert abs(width - (TWO_PI - 4 * half)) < 1e-5
    assert abs(reference.wrap(start - 3 * half)) < 1e-5


def test_identical_objects_give_one_region():
    out = regions_single(jnp.array([[1.0, 1.0, 0.2], [1.0, 1.0, 0.2], [1.0, 1.0, 0.2]]))
    assert int(out.count) == 1


def test_start_is_in_half_open_range_and_widths_positive(batched):
    start, width, valid = (np.asarray(a) for a in (batched.start, batched.width, batched.valid))
    assert np.all((start >= 0) & (start < TWO_PI))
    assert np.all(width[valid] > 0) and np.all(width[valid] <= TWO_PI)


def test_jit_equals_no_jit_and_vmap_equals_loop(scenes, batched):
    for i in range(8):
        eager = mjxfall.safe_fall_regions(jnp.asarray(scenes[i]), ROBOT_RADIUS, ROBOT_HEIGHT)
        jitted = regions_single(jnp.asarray(scenes[i]))
        for a, b, c in zip(jax.tree.leaves(eager), jax.tree.leaves(jitted), jax.tree.leaves(batched)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-6)
            np.testing.assert_allclose(np.asarray(b), np.asarray(c)[i], atol=1e-6)


def test_float32_matches_float64(scenes, batched):
    with jax.enable_x64(True):
        out64 = jax.vmap(lambda o: mjxfall.safe_fall_regions(o, ROBOT_RADIUS, ROBOT_HEIGHT))(
            jnp.asarray(scenes, jnp.float64)
        )
        assert out64.start.dtype == jnp.float64
        for i in range(len(scenes)):
            assert_same_regions(as_pairs(batched, i), as_pairs(out64, i), atol=1e-5)
