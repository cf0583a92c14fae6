"""benchmarks/validate.py: its three simulators agree where they should (real behaviour, no timing).

The benchmark times pass 1 (controller in the loop) against a bare
``mjx.step`` scan with zero ctrl and against MuJoCo C's ``mujoco.rollout``
with zero control, all from the nominal pose at rest. Here, with the
benchmark's own functions (``Setup``, ``make_bare_rollout``,
``bare_initial_data``, ``CRollout``, ``run_pass1``):

1. bare ``mjx.step`` (float32) and ``mujoco.rollout`` (float64, 2 threads,
   one MjData per thread) reach the same final qpos after 41 steps of zero
   control;
2. pass 1 with the motors off from the first step (``max_inclination`` < 0)
   and no push computes the same dynamics: stopped after 41 steps (a rest
   test that holds from t = 0: its first step, then its 0.2 s), its final
   qpos equals the bare scan's;
3. with the controller on and no push, pass 1 holds the nominal pose and
   stops at rest 0.2 s after the (zero) push, while zero control sags;
4. the C rollout is deterministic across calls, chunks and threads.

Shapes are those of tests/test_validate.py's pass 1 (4 pushes, 2 object rows,
a 3.0 s cap = 600 steps, the ASIMO-like robot), so pass 1 reuses that
compiled program (persistent cache, conftest.py): the configs below differ
from it in traced values only. The one new compile is the 41-step bare scan
of 2 environments.

Measured (CPU, jax 0.10.2, mujoco 4.0.1 / mjx 3.17.0), printed with ``pytest -s``:
  bare MJX vs C after 20 steps: max |qpos| difference 2.2e-07 (tolerance
  2e-5), while zero control moved the joints by up to 0.23 rad;
  pass 1 motors off vs bare: 0 (bit for bit; tolerance 1e-5), final time 0.100 s;
  controller on: max joint deviation from nominal 0.0067 rad after 1.65 s,
  trunk 1.0 mm lower; zero control: 0.227 rad and 23.8 mm lower after 0.1 s.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks import validate as bench
from tests.test_robot import ASIMO_SPEC

B = 4  # pass 1's batch (tests/test_validate.py's shape)
B_BARE = 2  # the bare scan and the C rollout
N_OBJ = 2
MAX_TIME_S = 3.0  # 600 steps, as tests/test_validate.py
SHORT_STEPS = 41  # the rest window's first step sets where it starts, then 0.2 s of rest: pass 1 below stops then
PUSH_END_S = bench.PUSH_DURATION_S  # the rest test holds from the end of the push on

C_TOL = 2e-5  # rad or m, bare MJX (float32) vs MuJoCo C (float64) after 20 steps
P1_TOL = 1e-5  # pass 1 with the motors off vs bare MJX, both float32, same operations
HOLD_TOL = 0.02  # rad, largest joint deviation from nominal with the controller on
SAG_MIN = 0.02  # rad, zero control sags at least this much in 20 steps


@pytest.fixture(scope="module")
def setup():
    objects = np.zeros((N_OBJ, 4), np.float32)  # padding rows: no objects
    return bench.Setup(ASIMO_SPEC, max_time=MAX_TIME_S, objects=objects)


def _still_pushes(setup, n):
    arrays = bench.make_pushes(n, setup.com_height)
    arrays["force"][:] = 0.0
    return bench.push_chunk(arrays, 0, n, n)


@pytest.fixture(scope="module")
def bare_final(setup):
    run = bench.make_bare_rollout(SHORT_STEPS)
    final = run(setup.mx, bench.bare_initial_data(setup, B_BARE))
    return np.asarray(final.qpos, np.float64), float(np.asarray(final.time)[0])


@pytest.fixture(scope="module")
def c_roll(setup):
    roll = bench.CRollout(setup, nthread=2, chunk=2)
    yield roll
    roll.close()


def test_bare_mjx_matches_mujoco_c(setup, bare_final, c_roll):
    qpos_mjx, t_mjx = bare_final
    states = c_roll.run(B_BARE, SHORT_STEPS)
    qpos_c = c_roll.qpos(states)
    assert t_mjx == pytest.approx(SHORT_STEPS * setup.dt, abs=1e-6)
    assert states[:, 0] == pytest.approx(SHORT_STEPS * setup.dt)  # state[0] is the time
    diff = float(np.abs(qpos_mjx - qpos_c).max())
    sag = float(np.abs(setup.robot.joint_positions(qpos_c) - setup.robot.nominal_joints).max())
    print(f"bare MJX vs MuJoCo C after {SHORT_STEPS} steps: max |qpos diff| {diff:.2e}; joints sagged {sag:.3f} rad")
    assert np.isfinite(qpos_mjx).all()
    assert diff < C_TOL
    assert sag > SAG_MIN  # zero control: the robot does move, so the comparison means something


def test_pass1_with_motors_off_matches_bare(setup, bare_final):
    dt = setup.dt
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    config = setup.config.replace(
        max_inclination=f32(-1.0),  # motors off from the first step: zero ctrl
        rest_radius=f32(1e9), rest_angle=f32(1e9),  # "at rest" from the first step: frozen after SHORT_STEPS
    )
    assert config.n_steps == setup.config.n_steps == 600  # the compiled program of tests/test_validate.py
    assert config.rest_steps == SHORT_STEPS - 1
    pushes = _still_pushes(setup, B)
    pushes = pushes.replace(duration=jnp.full_like(pushes.duration, -1.0))  # the rest test holds from t = 0
    p1 = bench.rollout.pass1(setup.mx, setup.robot, pushes, setup.objects, config, setup.tables)
    qpos = np.asarray(p1.final_qpos, np.float64)
    final_time = np.asarray(p1.final_time)
    qpos_bare, _ = bare_final
    diff = float(np.abs(qpos - qpos_bare[:1]).max())
    print(f"pass 1 motors off vs bare MJX: final time {final_time[0]:.3f} s, max |qpos diff| {diff:.2e}")
    np.testing.assert_allclose(final_time, SHORT_STEPS * dt, atol=1e-5)
    assert diff < P1_TOL


def test_pass1_controller_holds_the_pose(setup, bare_final):
    p1 = bench.run_pass1(setup, _still_pushes(setup, B), setup.objects)
    robot = setup.robot
    qpos = np.asarray(p1.final_qpos, np.float64)
    dev = float(np.abs(robot.joint_positions(qpos) - robot.nominal_joints).max())
    drop = float(robot.nominal_qpos[robot.root_qpos_adr + 2] - qpos[:, robot.root_qpos_adr + 2].min())
    qpos_bare, _ = bare_final
    sag = float(np.abs(robot.joint_positions(qpos_bare) - robot.nominal_joints).max())
    drop_bare = float(robot.nominal_qpos[robot.root_qpos_adr + 2] - qpos_bare[:, robot.root_qpos_adr + 2].min())
    print(f"controller on, no push: {np.asarray(p1.final_time)[0]:.3f} s, max joint deviation {dev:.4f} rad, "
          f"trunk {drop * 1e3:.1f} mm lower; zero ctrl after {SHORT_STEPS} steps: {sag:.4f} rad, "
          f"{drop_bare * 1e3:.1f} mm lower")
    assert not np.asarray(p1.fall_triggered).any()
    # Standing still from the start: at rest for 0.2 s once the (zero) push is over, then stopped.
    assert (np.asarray(p1.outcome.status) == bench.outcomes.Status.NO_FALL).all() and np.asarray(p1.outcome.at_rest).all()
    np.testing.assert_allclose(np.asarray(p1.final_time), PUSH_END_S + setup.config.rest_steps * setup.dt, atol=1e-4)
    assert dev < HOLD_TOL
    assert sag > max(SAG_MIN, 2 * dev)


def test_c_rollout_is_deterministic_across_chunks(setup, c_roll):
    a = c_roll.run(5, SHORT_STEPS)  # chunks of 2, 2, 1 over 2 threads
    b = c_roll.run(1, SHORT_STEPS)
    np.testing.assert_array_equal(a, np.repeat(b, 5, axis=0))
    assert math.isfinite(float(a[:, 1:].sum()))
