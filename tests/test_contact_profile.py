"""benchmarks/contact_profile.py: its model variants remove what they say, and its starts are pushed.

MuJoCo C only (no compile): the profile's MJX side is the bare scan that
tests/test_benchmark_validate.py checks against C.

1. ``soles_only`` keeps the two sole pairs; ``newton_1x1`` and the disable
   flags are set on a copy, never on the robot's own model;
2. ``pushed_states`` gives each start the nominal pose and its own qvel;
3. the benchmark's C runner ``time_c`` (2 threads, chunks of 2) ends where
   one plain rollout does; from pushed standing starts only the soles touch
   the floor, so over 20 steps ``soles_only`` rolls out exactly as ``full``
   (to 1e-12), while ``no_contact`` falls freely: the trunk drops by the
   Euler integrator's g dt^2 N (N + 1) / 2 (to 0.1 mm), at least 1 cm more
   than ``full``'s, whose legs sag under zero control but whose feet the
   floor holds.
"""

from __future__ import annotations

import mujoco
import mujoco.rollout
import numpy as np
import pytest

from benchmarks import contact_profile as CP
from benchmarks import validate as VB
from tests.test_robot import ASIMO_SPEC

N_ENVS, N_STEPS = 3, 20
SAME_TOL = 1e-12  # C, float64: the removed pairs generate no contact while standing
FREE_FALL_TOL = 1e-4  # m, trunk drop without contacts vs the Euler free fall (the joints move the trunk a little)


@pytest.fixture(scope="module")
def setup():
    return VB.Setup(ASIMO_SPEC)


@pytest.fixture(scope="module")
def starts(setup):
    pushes = VB.push_chunk(VB.make_pushes(N_ENVS, setup.com_height, seed=1), 0, N_ENVS, N_ENVS)
    mass = float(setup.mj_model.body_subtreemass[setup.robot.trunk_body])
    qvel = np.zeros((N_ENVS, setup.mj_model.nv))
    speed = np.asarray(pushes.force * pushes.duration, np.float64) / mass
    adr = setup.robot.root_dof_adr
    qvel[:, adr] = speed * np.cos(np.asarray(pushes.direction))
    qvel[:, adr + 1] = speed * np.sin(np.asarray(pushes.direction))
    return qvel


def _final_states(model, states):
    data = mujoco.MjData(model)
    out, _ = mujoco.rollout.rollout(model, data, states, np.zeros((states.shape[0], N_STEPS, model.nu)))
    return out[:, -1]


def test_variants_change_a_copy(setup):
    shipped = (setup.mj_model.npair, setup.mj_model.opt.iterations, setup.mj_model.opt.disableflags)
    soles = CP.variant_model(setup, "soles_only")
    names = {mujoco.mj_id2name(soles, mujoco.mjtObj.mjOBJ_PAIR, i) for i in range(soles.npair)}
    assert names == {"floor_l_sole", "floor_r_sole"}
    assert (soles.nq, soles.nv) == (setup.mj_model.nq, setup.mj_model.nv)
    assert CP.variant_model(setup, "newton_1x1").opt.iterations == 1
    assert CP.variant_model(setup, "no_contact").opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert CP.variant_model(setup, "no_constraint").opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    assert (setup.mj_model.npair, setup.mj_model.opt.iterations, setup.mj_model.opt.disableflags) == shipped
    with pytest.raises(SystemExit, match="unknown variant"):
        CP.variant_model(setup, "no_such_variant")


def test_pushed_states_carry_pose_and_velocity(setup, starts):
    states = CP.pushed_states(setup, setup.mj_model, starts)
    nq, nv = setup.mj_model.nq, setup.mj_model.nv
    np.testing.assert_array_equal(states[:, 1:1 + nq], np.repeat(setup.robot.nominal_qpos[None], N_ENVS, 0))
    np.testing.assert_array_equal(states[:, 1 + nq:1 + nq + nv], starts)
    assert np.abs(starts).max() > 0.1  # m/s: the pushes do move the trunk


def test_soles_only_is_exact_while_standing_and_no_contact_falls(setup, starts):
    z = 1 + setup.robot.root_qpos_adr + 2  # trunk height in a FULLPHYSICS row (time first)
    full = _final_states(setup.mj_model, CP.pushed_states(setup, setup.mj_model, starts))
    timing, timed_final = CP.time_c(setup.mj_model, CP.pushed_states(setup, setup.mj_model, starts), N_STEPS,
                                    nthread=2, chunk=2, repeats=1)  # the benchmark's own C runner, in chunks of 2
    np.testing.assert_array_equal(timed_final, full)
    assert timing["median_s"] > 0
    soles_model = CP.variant_model(setup, "soles_only")
    soles = _final_states(soles_model, CP.pushed_states(setup, soles_model, starts))
    free_model = CP.variant_model(setup, "no_contact")
    free = _final_states(free_model, CP.pushed_states(setup, free_model, starts))
    z0 = setup.robot.nominal_qpos[setup.robot.root_qpos_adr + 2]
    t = N_STEPS * setup.dt
    # semi-implicit Euler: v_k = k g dt, so after N steps the drop is g dt^2 N (N + 1) / 2 (g t^2 / 2 + g t dt / 2)
    free_fall = float(-setup.mj_model.opt.gravity[2]) * setup.dt**2 * N_STEPS * (N_STEPS + 1) / 2
    print(f"after {t:.2f} s: soles_only vs full max diff {np.abs(soles - full).max():.1e}; trunk drop "
          f"full {(z0 - full[:, z]).max() * 1e3:.1f} mm, no_contact {(z0 - free[:, z]).mean() * 1e3:.1f} mm "
          f"(free fall {free_fall * 1e3:.1f} mm)")
    np.testing.assert_allclose(soles, full, rtol=0, atol=SAME_TOL)
    assert (z0 - full[:, z]).max() < free_fall - 0.01  # the floor holds the feet (the legs sag, zero ctrl)
    np.testing.assert_allclose(z0 - free[:, z], free_fall, atol=FREE_FALL_TOL)
