"""Whether a humanoid can go through mjxfall: its figures, MJX compatibility, and a stand test.

:func:`check_model` is what ``mjxfall check-model SPEC.toml`` prints. It
loads the MJCF and the spec (``load_robot``: every spec error is already one
line), then checks, each as a :class:`Check` with a verdict and, where one
fails, a suggested fix:

* the nominal pose puts the CoM ground projection inside the support polygon
  of the soles (else the robot tips over before any push);
* ``mjx.put_model`` accepts the model and one MJX step stays finite (MJX
  implements fewer geom pairs, solvers and options than MuJoCo C);
* a stand test: ``stand_s`` seconds unpushed under the spec's joint PD,
  in MuJoCo C and (``use_mjx``) in MJX, must keep the CoM within
  :data:`STAND_DRIFT_M` of where it started, its height within
  :data:`STAND_DROP_M`, and every controlled joint within
  :data:`STAND_JOINT_ERR_RAD` of its target. A failure names the joint that
  strays most and the gain it needs: twice the m g l of what it holds up
  (:func:`supported_load`), shared by both legs.

The MJX stand test is :func:`trunk_force_rollout`, the same compiled scan
the robot tests run (with a push profile instead of zeros).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable, Optional

import numpy as np

STAND_DRIFT_M = 0.02
"""Largest CoM displacement (horizontal) in the stand test, m."""

STAND_DROP_M = 0.03
"""Largest CoM height loss in the stand test, m."""

STAND_JOINT_ERR_RAD = 0.1
"""Largest distance of a controlled joint from its nominal angle at the end of the stand test, rad."""


@dataclasses.dataclass(frozen=True)
class Check:
    """One line of the check: what was measured, whether it passes, and what to change if not."""

    name: str
    value: str
    ok: bool
    fix: str = ""


@dataclasses.dataclass
class ModelCheck:
    """The checks of one robot and the figures the planner takes from it (SI units)."""

    name: str
    spec: str
    figures: dict
    checks: list

    @property
    def problems(self) -> list:
        return [c for c in self.checks if not c.ok]

    def as_json(self) -> dict:
        return {"name": self.name, "spec": self.spec, "ok": not self.problems, "figures": self.figures,
                "checks": [dataclasses.asdict(c) for c in self.checks]}


def stand_rollout_c(robot, forces: np.ndarray):
    """MuJoCo C from the nominal pose: the joint PD holding it, ``forces`` (n, 3) N on the trunk per step.

    Returns:
      (trunk CoM per step (n, 3) m, all states finite, the final MjData).
    """
    import mujoco

    from mjxfall.robot import nominal_data
    from mjxfall.sim.pd import pd_ctrl

    m = robot.mj_model
    d = nominal_data(robot)
    coms = np.empty((len(forces), 3))
    finite = True
    for i, f in enumerate(forces):
        d.ctrl[:] = pd_ctrl(robot, d.qpos, d.qvel, robot.nominal_joints)
        d.xfrc_applied[robot.trunk_body, :3] = f
        mujoco.mj_step(m, d)
        coms[i] = d.subtree_com[robot.trunk_body]
        if not np.all(np.isfinite(d.qpos)):
            finite = False
            coms[i:] = np.nan
            break
    return coms, finite, d


@functools.lru_cache(maxsize=8)
def trunk_force_rollout(robot) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """The MJX twin of :func:`stand_rollout_c`: one jitted ``lax.scan`` of ``mjx.step``, one environment.

    Returns:
      ``run(forces (n, 3)) -> (trunk CoM per step (n, 3) m, qpos finite per step (n,))``; compiled once per
      robot and number of steps.
    """
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    from mjxfall.sim.pd import pd_ctrl

    mx = mjx.put_model(robot.mj_model)
    trunk, nbody = robot.trunk_body, robot.mj_model.nbody
    q_nom = jnp.asarray(robot.nominal_joints, dtype=jnp.float32)

    def step(dx, force):
        ctrl = pd_ctrl(robot, dx.qpos, dx.qvel, q_nom)
        xfrc = jnp.zeros((nbody, 6), dtype=jnp.float32).at[trunk, :3].set(force)
        dx = mjx.step(mx, dx.replace(ctrl=ctrl, xfrc_applied=xfrc))
        return dx, (dx.subtree_com[trunk], jnp.all(jnp.isfinite(dx.qpos)))

    @jax.jit
    def rollout(qpos0, forces):
        dx0 = mjx.make_data(mx).replace(qpos=qpos0)
        _, out = jax.lax.scan(step, dx0, forces)
        return out

    qpos0 = jnp.asarray(robot.nominal_qpos, dtype=jnp.float32)

    def run(forces: np.ndarray):
        com, finite = rollout(qpos0, jnp.asarray(forces, dtype=jnp.float32))
        return np.asarray(com, dtype=np.float64), np.asarray(finite)

    return run


def _fmt_m(x: float) -> str:
    return f"{x * 1e3:.1f} mm"


def _support_check(robot) -> Check:
    return support_check(robot.planner_params())


@functools.cache
def _com_depth_in_soles():
    """Jitted (foot_positions (2, 2) m, foot_yaws (2,) rad, sole_half_extents (2,) m) -> how far the origin
    lies inside the support polygon of both soles, m (negative outside). One program: run op by op, the
    polygon's few dozen small operations were compiled one at a time in every process (every sweep)."""
    import jax
    import jax.numpy as jnp

    from mjxfall.kernels.support import polygon_signed_distance, support_polygon

    def depth(foot_positions, foot_yaws, sole_half_extents):
        verts, mask = support_polygon(foot_positions, foot_yaws, sole_half_extents, jnp.ones(2, bool))
        return -polygon_signed_distance(jnp.zeros(2, verts.dtype), verts, mask)

    return jax.jit(depth)


def support_check(p) -> Check:
    """The CoM (the origin of ``p.foot_positions``) against the support polygon of both soles."""
    inside = float(_com_depth_in_soles()(p.foot_positions, p.foot_yaws, p.sole_half_extents))  # CoM at the origin
    if inside > 0:
        return Check("CoM over the soles (nominal pose)", f"{_fmt_m(inside)} inside the support polygon", True)
    return Check("CoM over the soles (nominal pose)", f"{_fmt_m(-inside)} outside the support polygon", False,
                 "the nominal pose ([pose] in the spec) puts the CoM outside the soles: bend the hips or ankles "
                 "to bring it over the feet, or check [soles] (their size and place)")


MJX_REFUSALS = (NotImplementedError, ValueError, TypeError)
"""What ``mjx.put_model`` raises for a model MJX cannot run."""


def refusal_text(exc: BaseException) -> str:
    """A ``put_model`` refusal on one line: its type and message."""
    return f"{type(exc).__name__}: {' '.join(str(exc).split()) or type(exc).__name__}"


def _mjx_check(robot) -> tuple[Check, bool]:
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    try:
        mx = mjx.put_model(robot.mj_model)
    except MJX_REFUSALS as exc:
        what = refusal_text(exc)
        fix = "change that option of the MJCF (<option>) to one MJX implements"
        if "collisions not implemented" in what:
            fix = ("exclude that pair of geom types from colliding (contype/conaffinity, or <contact><exclude>), "
                   "or replace one of the geoms by a type MJX collides (box, capsule, sphere, mesh)")
        return Check("MJX (mjx.put_model, one step)", what, False, fix), False
    dx = mjx.make_data(mx).replace(qpos=jnp.asarray(robot.nominal_qpos, jnp.float32))
    dx = jax.jit(mjx.step)(mx, dx)
    if not bool(jnp.all(jnp.isfinite(dx.qpos))):
        return Check("MJX (mjx.put_model, one step)", "one step from the nominal pose is not finite", False,
                     "check the nominal pose for interpenetrating geoms and the timestep"), False
    contact = getattr(getattr(dx, "_impl", dx), "contact", None)
    slots = f"; {int(contact.dist.shape[0])} contact slots per step" if contact is not None else ""
    return Check("MJX (mjx.put_model, one step)", f"compatible{slots}", True), True


def _stand_check(robot, label: str, coms: np.ndarray, finite: bool, joint_err: Optional[np.ndarray],
                 torque: Optional[np.ndarray]) -> Check:
    com0 = _nominal_com(robot)
    if not finite:
        return Check(f"stand test ({label})", "the state became non-finite", False,
                     "lower the timestep or raise the joint damping (kd) in the spec")
    drift = float(np.linalg.norm(coms[:, :2] - com0[None, :2], axis=1).max())
    drop = float((com0[2] - coms[:, 2]).max())
    value = f"CoM drift {_fmt_m(drift)}, height loss {_fmt_m(max(drop, 0.0))}"
    ok = drift <= STAND_DRIFT_M and drop <= STAND_DROP_M
    fix = ""
    if joint_err is not None:
        worst = int(np.argmax(np.abs(joint_err)))
        value += f", joint error {np.degrees(abs(joint_err[worst])):.1f} deg ({robot.joint_names[worst]})"
        if abs(joint_err[worst]) > STAND_JOINT_ERR_RAD:
            ok = False
        if not ok:
            kp = float(robot.kp[worst])
            tau = float(abs(torque[worst])) if torque is not None else float("nan")
            limit = float(robot.torque_limit[worst])
            if np.isfinite(tau) and tau >= 0.99 * limit:
                fix = (f"joint {robot.joint_names[worst]} is at its torque limit ({limit:.0f} N m) holding the "
                       f"pose: raise its torque limit or lower the load on it")
            else:
                mass, lever = supported_load(robot, worst)
                need = 2.0 * mass * 9.81 * lever / 2.0  # m g l shared by two legs, with a factor 2 of margin
                fix = (f"joint {robot.joint_names[worst]} strays {np.degrees(abs(joint_err[worst])):.1f} deg: its "
                       f"gain kp = {kp:.0f} N m/rad is too low for m g l = {mass:.1f} kg x 9.81 x {lever:.2f} m "
                       f"above it (half per leg): give it at least {need:.0f} N m/rad")
    if not ok and not fix:
        fix = "the robot does not stand under the spec's PD: raise the leg gains (kp) or check the nominal pose"
    return Check(f"stand test ({label})", value, ok, fix)


def supported_load(robot, joint: int) -> tuple[float, float]:
    """What controlled joint ``joint`` holds up at the nominal pose: (mass above it kg, its CoM height over the
    joint m).

    The mass above a leg joint is the robot's less the joint's own subtree
    (the part between it and the foot); the inverted pendulum it forms needs
    a stiffness of at least m g l.
    """
    from mjxfall.robot import nominal_data

    m = robot.mj_model
    d = nominal_data(robot)
    jid = int(robot.joint_ids[joint])
    body = int(m.jnt_bodyid[jid])
    total, sub = float(m.body_subtreemass[robot.trunk_body]), float(m.body_subtreemass[body])
    above = max(total - sub, 1e-9)
    com = (total * d.subtree_com[robot.trunk_body] - sub * d.subtree_com[body]) / above
    return above, float(abs(com[2] - d.xanchor[jid][2]))


def _nominal_com(robot) -> np.ndarray:
    from mjxfall.robot import nominal_data

    return np.asarray(nominal_data(robot).subtree_com[robot.trunk_body], dtype=np.float64)


def figures(robot) -> dict:
    """The model's figures that mjxfall uses (SI units)."""
    m = robot.mj_model
    p = robot.planner_params()
    legs = {"left": int(len(robot.left_leg)), "right": int(len(robot.right_leg))}
    return {
        "mass_kg": float(m.body_subtreemass[robot.trunk_body]),
        "height_m": float(robot.height),
        "com_height_m": float(p.com_height),
        "dof_per_leg": legs,
        "nv": int(m.nv),
        "sole_half_extents_m": np.asarray(robot.sole_half_extents, float).round(4).tolist(),
        "feet_from_com_m": np.asarray(p.foot_positions, float).round(4).tolist(),
        "floor_contact_pairs": int(len(robot.floor_contact_geoms)),
        "leg_spread_m": float(robot.leg_spread),
        "touchdown_height_m": float(robot.touchdown_height),
        "lift_time_s": float(robot.lift_time),
        "landing_time_s": float(robot.landing_time),
        "min_foot_gap_m": float(robot.min_foot_gap),
        "timestep_s": float(m.opt.timestep),
    }


def check_model(robot, *, stand_s: float = 2.5, use_mjx: bool = True) -> ModelCheck:
    """Every check of :mod:`mjxfall.sim.model_check` on a loaded ``RobotModel``."""
    checks = [_support_check(robot)]
    mjx_check, mjx_ok = _mjx_check(robot)
    checks.append(mjx_check)
    n = max(1, int(round(stand_s / robot.mj_model.opt.timestep)))
    zeros = np.zeros((n, 3))
    coms, finite, d = stand_rollout_c(robot, zeros)
    joint_err = np.asarray(d.qpos[robot.qpos_adr] - robot.nominal_joints) if finite else None
    torque = np.asarray(d.qfrc_actuator[robot.dof_adr]) if finite else None
    checks.append(_stand_check(robot, "MuJoCo C", coms, finite, joint_err, torque))
    if use_mjx and mjx_ok:
        coms_mjx, finite_mjx = trunk_force_rollout(robot)(zeros)
        checks.append(_stand_check(robot, "MJX", coms_mjx, bool(finite_mjx.all()), None, None))
    return ModelCheck(name=robot.name, spec=str(robot.spec_path), figures=figures(robot), checks=checks)


__all__ = ["Check", "ModelCheck", "STAND_DRIFT_M", "STAND_DROP_M", "STAND_JOINT_ERR_RAD", "check_model", "figures",
           "stand_rollout_c", "trunk_force_rollout"]
