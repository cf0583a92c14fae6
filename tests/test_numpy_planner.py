"""The NumPy-loop baseline of benchmarks/planner.py computes what the JAX plan tier computes.

The benchmark's speed-up means something only if both sides do the same
work: here the per-push NumPy loop (benchmarks/numpy_planner.py) and the
jitted ``plan_push`` kernel agree on a few fixed pushes that cover no fall,
no action, a lift, a step, an unsafe best candidate (partial inertia shaping)
and a scene with no safe region at all. Also: the benchmark's TOML reader
equals ``load_scene``, and it imports neither mujoco nor pydantic.
"""

import subprocess
import sys
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks import numpy_planner as npp
from benchmarks.planner import load_scene_toml
from mjxfall.kernels.planner import default_planner_config
from mjxfall.kernels.push import Push, plan_push
from mjxfall.robot import asimo_like_params
from mjxfall.sweep.config import load_scene

ROOT = pathlib.Path(__file__).resolve().parent.parent
SCENE = ROOT / "sweeps" / "figure1_scene.toml"
N_OBJECTS = 8  # every scene padded to this many rows (r = 0), so one compile serves all

FIGURE1 = load_scene(SCENE).scene.object_array()
# Four objects drawn once from a seeded generator (x, y in [-1.6, 1.6] m, r in [0.15, 0.35] m).
RANDOM = np.array(
    [[0.0378, -0.6021, 0.2599], [1.4415, -0.2454, 0.1555], [-1.1387, 1.0486, 0.3007], [1.4357, -0.2906, 0.2576]],
    np.float32,
)
# Eight objects in a ring 0.9 m away: their grown arcs cover every direction.
RING = np.array(
    [[0.9 * np.cos(a), 0.9 * np.sin(a), 0.3] for a in np.linspace(0, 2 * np.pi, 8, endpoint=False)], np.float32
)
SCENES = dict(figure1=FIGURE1, random=RANDOM, ring=RING)

# (scene, direction deg, force N, duration s) and what the planner does with it.
PUSHES = [
    ("figure1", 103.8, 529.4, 0.05),  # no fall trigger
    ("figure1", 166.2, 454.7, 0.20),  # steady, NA is safe
    ("figure1", -40.0, 300.0, 0.20),  # steady, NA unsafe, lifting the right leg is safe
    ("figure1", -61.3, 775.7, 0.05),  # a step
    ("figure1", -16.7, 879.2, 0.10),  # a step, still unsafe: partial shaping
    ("random", -10.1, 136.8, 0.20),  # lift the left leg
    ("random", -34.9, 323.1, 0.20),  # a step, unsafe
    ("ring", 40.0, 600.0, 0.10),  # no safe region: unavoidable
]


def _padded(objects):
    out = np.zeros((N_OBJECTS, 3), np.float32)
    out[: len(objects)] = objects
    return out


ROBOT = asimo_like_params()
CONFIG = default_planner_config()
_KERNEL = jax.jit(jax.vmap(lambda push, objects: plan_push(push, objects, ROBOT, CONFIG)))


@pytest.fixture(scope="module")
def kernel_out():
    push = Push(
        direction=jnp.asarray([np.deg2rad(p[1]) for p in PUSHES], jnp.float32),
        force=jnp.asarray([p[2] for p in PUSHES], jnp.float32),
        duration=jnp.asarray([p[3] for p in PUSHES], jnp.float32),
        height=jnp.full(len(PUSHES), 0.65, jnp.float32),
    )
    objects = jnp.asarray(np.stack([_padded(SCENES[p[0]]) for p in PUSHES]))
    return jax.device_get(_KERNEL(push, objects))


def _numpy(i, dtype=np.float64, lazy=False):
    scene, deg, force, duration = PUSHES[i]
    return npp.plan_push_numpy(
        np.float32(np.deg2rad(deg)), np.float32(force), np.float32(duration), np.float32(0.65),
        _padded(SCENES[scene]), npp.numpy_robot(ROBOT, dtype), npp.numpy_config(CONFIG, dtype), lazy=lazy,
    )


def _angle_diff(a, b):
    return np.abs(npp.wrap_angle(np.asarray(a, float) - np.asarray(b, float)))


def test_pushes_cover_every_branch(kernel_out):
    plan, trig = kernel_out.plan, kernel_out.trigger
    falls = trig.falls
    assert not falls.all() and falls.sum() >= 6
    labels = {npp.STRATEGY_LABELS[int(s)] for s in plan.strategy[falls]}
    assert {"NA", "LL", "LR"} <= labels and labels & {"TS-L", "TS-R"}
    assert plan.partial_shaping[falls].any() and plan.unavoidable[falls].any()
    assert (plan.regions.valid.sum(axis=1)[falls] >= 1).sum() >= 5


@pytest.mark.parametrize("dtype", [np.float64, np.float32], ids=["float64", "float32"])
def test_numpy_loop_equals_kernel(kernel_out, dtype):
    plan, trig, cand = kernel_out.plan, kernel_out.trigger, kernel_out.plan.candidates
    for i in range(len(PUSHES)):
        r = _numpy(i, dtype)
        where = f"push {i} {PUSHES[i]} ({dtype.__name__})"
        assert r["falls"] == bool(trig.falls[i]), where
        assert r["steady"] == bool(trig.steady[i]) and r["late"] == bool(trig.late[i]), where
        assert r["control_time"] == pytest.approx(float(trig.control_time[i]), abs=1e-6), where
        np.testing.assert_array_equal(r["candidate_valid"], cand.valid[i], err_msg=where)
        np.testing.assert_array_equal(r["candidate_complete"], cand.complete[i], err_msg=where)
        np.testing.assert_array_equal(r["candidate_falls"], cand.falls[i], err_msg=where)
        np.testing.assert_array_equal(r["candidate_caught"], cand.caught[i], err_msg=where)
        np.testing.assert_array_equal(r["candidate_strategy"], cand.strategy[i], err_msg=where)
        assert r["chosen"] == int(plan.chosen[i]) and r["strategy"] == int(plan.strategy[i]), where
        both = r["candidate_falls"] & cand.falls[i]
        assert _angle_diff(r["candidate_direction"], cand.direction[i])[both].max(initial=0.0) < 1e-3, where
        np.testing.assert_allclose(r["candidate_time"][both], cand.time[i][both], atol=2e-3, err_msg=where)
        np.testing.assert_allclose(r["candidate_switch_time"], cand.switch_time[i], atol=1e-5, err_msg=where)
        finite = np.isfinite(cand.score[i])
        np.testing.assert_array_equal(np.isfinite(r["candidate_score"]), finite, err_msg=where)
        np.testing.assert_allclose(r["candidate_score"][finite], cand.score[i][finite], atol=1e-3, err_msg=where)
        steps = cand.strategy[i] >= npp.STEP_LEFT
        np.testing.assert_allclose(r["candidate_target"][steps], cand.target[i][steps], atol=1e-6, err_msg=where)
        assert r["unavoidable"] == bool(plan.unavoidable[i]), where
        assert r["partial_shaping"] == bool(plan.partial_shaping[i]), where
        assert r["n_regions"] == int(plan.regions.valid[i].sum()), where
        assert _angle_diff(r["predicted_direction"], plan.predicted_direction[i]) < 1e-3, where
        assert _angle_diff(r["desired_direction"], plan.desired_direction[i]) < 1e-3, where
        if np.isfinite(plan.predicted_score[i]):
            assert r["predicted_score"] == pytest.approx(float(plan.predicted_score[i]), abs=1e-3), where


def test_lazy_loop_makes_the_same_choice(kernel_out):
    plan, trig = kernel_out.plan, kernel_out.trigger
    for i in (0, 3, 4):
        r = _numpy(i, lazy=True)
        assert r["falls"] == bool(trig.falls[i])
        if not r["falls"]:
            assert not r["planned"]
            continue
        assert r["chosen"] == int(plan.chosen[i])
        valid = r["candidate_valid"]
        assert _angle_diff(r["candidate_direction"][valid], plan.candidates.direction[i][valid]).max() < 1e-3


def test_benchmark_scene_reader_equals_load_scene():
    objects, robot, config = load_scene_toml(SCENE)
    spec = load_scene(SCENE)
    np.testing.assert_array_equal(objects, spec.scene.object_array())
    expected_config = spec.planner.to_config(spec.scene.reach_factor)
    leaves, tree = jax.tree.flatten(config)
    expected_leaves, expected_tree = jax.tree.flatten(expected_config)
    assert tree == expected_tree  # the static fields (dt, n_steps, stride, window) too
    for a, b in zip(leaves, expected_leaves):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(jax.tree.leaves(robot), jax.tree.leaves(spec.robot_params())):
        np.testing.assert_array_equal(a, b)


def test_benchmark_imports_neither_mujoco_nor_pydantic():
    code = (
        "import sys; sys.modules['mujoco'] = None; sys.modules['pydantic'] = None\n"
        "import benchmarks.planner, benchmarks.numpy_planner\n"
        "bad = [m for m in ('mjxfall.robot.loader', 'mjxfall.robot.spec', 'mjxfall.robot.model', 'mjxfall.sweep', "
        "'mjxfall.sweep.config') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_lateral_fall_margin_spares_sideways_pushes_in_both_planners():
    """``lateral_fall_margin`` in the plan tier's fall trigger, JAX and NumPy alike: of pushes just past the
    capture point's threshold, the sideways ones no longer trigger, the forward and backward ones still do."""
    from mjxfall.kernels.planner import make_planner_config
    from mjxfall.kernels.push import to_control_trigger

    directions = np.deg2rad([0.0, 90.0, 180.0, 270.0, 45.0])
    forces = np.linspace(100.0, 400.0, 61)  # 5 N apart
    d, f = (a.ravel() for a in np.meshgrid(directions, forces, indexing="ij"))
    push = Push(direction=jnp.asarray(d, jnp.float32), force=jnp.asarray(f, jnp.float32),
                duration=jnp.full(d.size, 0.1, jnp.float32), height=jnp.full(d.size, 0.65, jnp.float32))
    falls = {}
    for lateral in (0.0, 0.06):
        config = make_planner_config(lateral_fall_margin=lateral)
        got = np.asarray(jax.jit(jax.vmap(lambda p: to_control_trigger(p, ROBOT, config).falls))(push))
        want = [npp.to_control_trigger(np.float32(a), np.float32(b), np.float32(0.1), np.float32(0.65),
                                       npp.numpy_robot(ROBOT), npp.numpy_config(config))["falls"]
                for a, b in zip(d, f)]
        np.testing.assert_array_equal(got, want)
        falls[lateral] = got.reshape(len(directions), len(forces))
    # Forward, backward, and 45 deg (its capture point leaves the 0.22 x 0.33 m polygon through the toes).
    sagittal, sideways = [0, 2, 4], [1, 3]
    np.testing.assert_array_equal(falls[0.06][sagittal], falls[0.0][sagittal])
    assert (falls[0.06][sideways] <= falls[0.0][sideways]).all()
    assert falls[0.0][sideways].sum() - falls[0.06][sideways].sum() >= 2  # at least one force spared per side
