"""A walking gait for humanoids with 6-joint legs: ZMP preview control, analytic leg IK, CoM feedback.

The gait is planned once on the host (NumPy, :func:`plan_walk`) and tracked
every step by a pre-fall controller (:func:`walk_control`, the signature of
``mjxfall.sim.pre_fall``), in MJX or, through :func:`walk_ctrl_numpy`, in
MuJoCo C:

1. **Footsteps**: from the nominal stance, 1 s standing, then ``n_steps``
   steps of ``step_length`` (the first a half step), the left foot first,
   each a single-support phase of ``single_support_s`` after a
   double-support phase of ``double_support_s``; then both feet side by
   side and 2.5 s standing.
2. **CoM**: the ZMP reference steps from foot to foot (on the stance sole's
   centre in single support, moving linearly in double support); Kajita's
   ZMP preview control of the cart-table model (CoM height constant, 1.6 s
   preview, integral action) gives the CoM path that tracks it.
3. **Pose**: the swing ankle follows a smooth-step in x-y with a sine lift
   of ``lift_height``; the pelvis, upright and at its nominal height, is
   placed so that the whole-body CoM (swing leg included, MuJoCo's
   kinematics) is on the planned path (3 fixed-point iterations).
4. **Tracking**: every control step the pelvis target moves by
   ``com_kp (c* - c) + com_kd (v* - v)`` (the CoM error, and the trunk's
   velocity against the planned CoM velocity: the preview plan ignores the
   legs' dynamics, and without this the sideways sway grows step by step),
   the leg angles come from the closed-form IK of each leg for its planned
   ankle position, and the robot's joint PD tracks them with the planned
   joint speeds as feed-forward. Other joints hold the nominal pose.

Leg IK (``_leg_ik``): legs of hip yaw, roll, pitch (one point), knee pitch,
ankle pitch, roll (one point), straight segments, feet kept level and yaw
zero: hip roll ``atan2(dy, -dz)``; knee and hip pitch from the
thigh-shank triangle in the rolled plane; ankle pitch and roll cancel them.
:func:`plan_walk` checks that the robot's legs are of this form.

Measured on the ASIMO-like robot (tests/test_walking.py): 0.15 m steps of
0.8 s (0.1875 m/s planned) walk 12 steps in MJX and in MuJoCo C at 0.18 m/s,
the CoM height 0.679-0.692 m (nominal 0.6845), each step within 1.4 cm of
where the plan puts it from the stance foot. In MuJoCo C, 0.10 m and 0.15 m
steps of 0.8 s walked 20 steps; 0.20 and 0.25 m steps walk 12 with 1.0 s per
step, and 0.20 m steps of 0.8 s fall sideways.

In sweeps (``[controller] pre_fall = "walk"``, :func:`walk_pre_fall`) the
plans are traced parameters, one per walking speed, and the controller tells
pass 1's fall trigger where it puts its next foot (:func:`next_foothold`): in
single support the capture point leaves the stance sole in normal walking,
and the next footstep catches it.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import mujoco
import numpy as np

from mjxfall.sim.pd import pd_ctrl
from mjxfall.sim.pre_fall import PreFall

GRAVITY = 9.81
#: How far ahead the ZMP preview control looks, s.
PREVIEW_S = 1.6


@dataclasses.dataclass(frozen=True)
class GaitPlan:
    """A planned walk, sampled at the model's time step.

    Attributes:
      dt: s. times: (T,) s.
      pelvis: (T, 3) world pelvis position targets, m.
      ankles: (T, 2, 3) world ankle (foot body) positions, left then right, m.
      com: (T, 2) planned CoM x-y, m; com_vel: (T, 2) m/s.
      joint_vel: (T, n) feed-forward joint speeds of ``robot.joint_names``, rad/s.
      phase: (T,) int8: 0 both feet down, 1 the left foot swinging, 2 the right.
      footsteps: (K, 3) rows [time the foot lands (s), x, y] of each step's
        ankle target, in order (the left foot first).
      leg_lengths: (thigh, shank) m. hip_offsets: (2, 3) hips in the pelvis frame, m.
      com_kp, com_kd: the tracking feedback (1, s).
    """

    dt: float
    times: np.ndarray
    pelvis: np.ndarray
    ankles: np.ndarray
    com: np.ndarray
    com_vel: np.ndarray
    joint_vel: np.ndarray
    phase: np.ndarray
    footsteps: np.ndarray
    leg_lengths: tuple[float, float]
    hip_offsets: np.ndarray
    com_kp: float
    com_kd: float

    @property
    def duration(self) -> float:
        return float(self.times[-1])


def _leg_ik(rel, thigh: float, shank: float, xp=np):
    """Leg angles (yaw, hip roll, hip pitch, knee, ankle pitch, ankle roll) putting the ankle at ``rel``
    (the ankle minus the hip, pelvis frame, m; (..., 3)), the foot level; the reach is clipped to the leg."""
    dx, dy, dz = rel[..., 0], rel[..., 1], rel[..., 2]
    roll = xp.arctan2(dy, -dz)
    planar = xp.sqrt(dy * dy + dz * dz)
    reach = xp.minimum(xp.sqrt(dx * dx + planar * planar), thigh + shank - 1e-6)
    cos_knee = (thigh * thigh + shank * shank - reach * reach) / (2 * thigh * shank)
    knee = np.pi - xp.arccos(xp.clip(cos_knee, -1.0, 1.0))
    hip_to_thigh = xp.arcsin(xp.clip(shank * xp.sin(knee) / reach, -1.0, 1.0))
    pitch = xp.arctan2(-dx, planar) - hip_to_thigh
    zero = 0.0 * roll
    return xp.stack([zero, roll, pitch, knee, -(pitch + knee), -roll], axis=-1)


def _check_legs(robot) -> tuple[tuple[float, float], np.ndarray, list[np.ndarray]]:
    """(thigh, shank) lengths, hip offsets (2, 3) in the pelvis frame, and each leg's qpos addresses; raises
    ValueError for legs the closed-form IK does not fit."""
    m = robot.mj_model
    axes = ((0, 0, 1), (1, 0, 0), (0, 1, 0), (0, 1, 0), (0, 1, 0), (1, 0, 0))
    lengths, hips, addresses = [], [], []
    for side, leg in (("left", robot.left_leg), ("right", robot.right_leg)):
        names = [robot.joint_names[i] for i in leg]
        if len(names) != 6:
            raise ValueError(f"walk: the {side} leg has {len(names)} joints; the gait needs 6 (hip yaw, roll, "
                             f"pitch, knee, ankle pitch, roll)")
        ids = [m.joint(n).id for n in names]
        bodies = [int(m.jnt_bodyid[j]) for j in ids]
        for n, j, axis in zip(names, ids, axes):
            if not np.allclose(np.abs(m.jnt_axis[j]), axis, atol=1e-6) or np.any(m.jnt_pos[j] != 0):
                raise ValueError(f"walk: joint {n!r} of the {side} leg: axis {m.jnt_axis[j].tolist()} at "
                                 f"{m.jnt_pos[j].tolist()}; the gait needs axes z, x, y, y, y, x at the body origins")
        hip_body, shank_body, foot_body = bodies[0], bodies[3], bodies[4]
        if bodies[:3] != [hip_body] * 3 or bodies[4:] != [foot_body] * 2 or m.body_parentid[foot_body] != shank_body \
                or m.body_parentid[shank_body] != hip_body or m.body_parentid[hip_body] != robot.trunk_body:
            raise ValueError(f"walk: the {side} leg is not pelvis -> thigh (3 hip joints) -> shank (knee) -> foot "
                             f"(2 ankle joints)")
        for b in (shank_body, foot_body):
            if np.any(np.abs(m.body_pos[b][:2]) > 1e-9) or np.any(m.body_quat[b] != (1, 0, 0, 0)):
                raise ValueError(f"walk: body {m.body(b).name!r} of the {side} leg is not straight below its parent")
        lengths.append((float(-m.body_pos[shank_body][2]), float(-m.body_pos[foot_body][2])))
        hips.append(m.body_pos[hip_body].copy())
        addresses.append(np.asarray([m.jnt_qposadr[j] for j in ids]))
    if not np.allclose(lengths[0], lengths[1]):
        raise ValueError(f"walk: the legs differ in length ({lengths[0]} and {lengths[1]} m)")
    return lengths[0], np.stack(hips), addresses


def _foot_bodies(robot) -> list[int]:
    """The bodies of the ankle joints (the feet), left then right."""
    m = robot.mj_model
    return [int(m.jnt_bodyid[m.joint(robot.joint_names[leg[4]]).id]) for leg in (robot.left_leg, robot.right_leg)]


def _preview_gains(dt: float, com_height: float, n_preview: int):
    """Kajita's preview controller of the cart-table model: (integral gain, state gains (3,), preview (N,))."""
    a = np.array([[1, dt, dt * dt / 2], [0, 1, dt], [0, 0, 1]])
    b = np.array([[dt ** 3 / 6], [dt * dt / 2], [dt]])
    c = np.array([[1, 0, -com_height / GRAVITY]])
    aa = np.block([[np.eye(1), c @ a], [np.zeros((3, 1)), a]])
    bb = np.vstack([c @ b, b])
    q, r = np.diag([1.0, 0, 0, 0]), 1e-6
    p = np.eye(4)
    for _ in range(20000):  # the discrete Riccati equation, by iteration
        k = np.linalg.solve(r + bb.T @ p @ bb, bb.T @ p @ aa)
        nxt = aa.T @ p @ aa - aa.T @ p @ bb @ k + q
        done = np.max(np.abs(nxt - p)) < 1e-10 * max(1.0, np.max(np.abs(p)))
        p = nxt
        if done:
            break
    k = np.linalg.solve(r + bb.T @ p @ bb, bb.T @ p @ aa)
    closed = aa - bb @ k
    x = -closed.T @ p @ np.vstack([[1.0], np.zeros((3, 1))])
    preview = []
    for _ in range(n_preview):
        preview.append((np.linalg.inv(r + bb.T @ p @ bb) @ bb.T @ x).item())
        x = closed.T @ x
    return float(k[0, 0]), k[0, 1:], np.asarray(preview), (a, b[:, 0], c[0])


def _com_path(zmp: np.ndarray, start: np.ndarray, dt: float, com_height: float) -> np.ndarray:
    """(T, 2) CoM x-y whose cart-table ZMP tracks ``zmp`` (T, 2) (preview control), from rest at ``start``."""
    n_preview = int(round(PREVIEW_S / dt))
    ke, kx, preview, (a, b, c) = _preview_gains(dt, com_height, n_preview)
    out = np.zeros_like(zmp)
    for axis in range(2):
        x, integral = np.array([start[axis], 0.0, 0.0]), 0.0
        ref = np.concatenate([zmp[:, axis], np.full(n_preview, zmp[-1, axis])])
        for i in range(len(zmp)):
            out[i, axis] = x[0]
            integral += c @ x - ref[i]
            x = a @ x + b * (-ke * integral - kx @ x - preview @ ref[i + 1:i + 1 + n_preview])
    return out


def plan_walk(robot, *, step_length: float = 0.15, single_support_s: float = 0.6, double_support_s: float = 0.2,
              n_steps: int = 12, lift_height: float = 0.04, com_kp: float = 1.0, com_kd: float = 0.1) -> GaitPlan:
    """Plan a straight walk along +x from the robot's nominal stance (module docstring).

    Args:
      robot: a RobotModel with 6-joint legs of the closed-form form (ValueError otherwise).
      step_length: m per step (the first is half); single_support_s, double_support_s: s per phase;
      n_steps: steps; lift_height: m the swing ankle rises; com_kp, com_kd: the tracking feedback (1, s).

    Returns:
      GaitPlan.
    """
    for name, value in (("step_length", step_length), ("single_support_s", single_support_s),
                        ("double_support_s", double_support_s), ("lift_height", lift_height)):
        if not np.isfinite(value) or value < 0 or (value == 0 and name != "step_length"):
            raise ValueError(f"walk: {name} must be a positive number (got {value})")
    if int(n_steps) < 1:
        raise ValueError(f"walk: n_steps must be >= 1 (got {n_steps})")
    (thigh, shank), hips, leg_adr = _check_legs(robot)
    m = robot.mj_model
    dt = float(m.opt.timestep)
    d = mujoco.MjData(m)
    d.qpos[:] = robot.nominal_qpos
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    pelvis0 = d.xpos[robot.trunk_body].copy()
    com0 = d.subtree_com[0].copy()
    ankle0 = np.stack([d.xpos[b].copy() for b in _foot_bodies(robot)])
    sole_offset = np.asarray(robot.sole_pos, float)[:, :2]  # the sole centres in the foot frames (feet level)

    # Footsteps and the ZMP reference.
    feet = ankle0[:, :2].copy()
    knots = [(0.0, com0[:2].copy()), (1.0, com0[:2].copy())]
    swings = []  # (t0, t1, foot, from (2,), to (2,))
    t, swing = 1.0, 0
    for k in range(int(n_steps) + 1):
        stance = 1 - swing
        centre = feet[stance] + sole_offset[stance]
        t += double_support_s
        knots.append((t, centre.copy()))
        if k == n_steps:
            break
        target = np.array([feet[stance][0] + (step_length if k else step_length / 2), feet[swing][1]])
        swings.append((t, t + single_support_s, swing, feet[swing].copy(), target))
        t += single_support_s
        knots.append((t, centre.copy()))
        feet[swing] = target
        swing = stance
    middle = feet.mean(axis=0) + sole_offset.mean(axis=0)
    knots += [(t + 0.5, middle), (t + 3.0, middle)]
    n = int(round(knots[-1][0] / dt)) + 1
    times = np.arange(n) * dt
    kt, kp = np.array([k[0] for k in knots]), np.stack([k[1] for k in knots])
    zmp = np.stack([np.interp(times, kt, kp[:, i]) for i in range(2)], axis=1)
    com = _com_path(zmp, com0[:2], dt, float(com0[2]))

    # Ankle paths and phases.
    ankles = np.broadcast_to(ankle0, (n, 2, 3)).copy()
    phase = np.zeros(n, np.int8)
    for t0, t1, foot, start, end in swings:
        during = (times >= t0) & (times < t1)
        u = (times[during] - t0) / (t1 - t0)
        ease = u * u * (3 - 2 * u)
        ankles[during, foot, :2] = start + ease[:, None] * (end - start)
        ankles[during, foot, 2] = ankle0[foot, 2] + lift_height * np.sin(np.pi * u)
        ankles[times >= t1, foot, :2] = end
        phase[during] = foot + 1

    # Pelvis placed so that the whole-body CoM is on the path; joint angles for the feed-forward speeds.
    qpos = np.broadcast_to(np.asarray(robot.nominal_qpos, float), (n, m.nq)).copy()
    pelvis = np.broadcast_to(pelvis0, (n, 3)).copy()
    pelvis[:, :2] += com - com0[:2]
    for _ in range(3):
        for foot in range(2):
            qpos[:, leg_adr[foot]] = _leg_ik(ankles[:, foot] - (pelvis + hips[foot]), thigh, shank)
        root = int(robot.root_qpos_adr)
        qpos[:, root:root + 3] = pelvis
        actual = np.empty((n, 2))
        for i in range(n):
            d.qpos[:] = qpos[i]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            actual[i] = d.subtree_com[0][:2]
        pelvis[:, :2] += com - actual
    for foot in range(2):
        qpos[:, leg_adr[foot]] = _leg_ik(ankles[:, foot] - (pelvis + hips[foot]), thigh, shank)
    joint_vel = np.gradient(qpos[:, robot.qpos_adr], dt, axis=0)
    steps = np.array([[t1, end[0], end[1]] for t0, t1, foot, start, end in swings])
    return GaitPlan(dt=dt, times=times, pelvis=pelvis, ankles=ankles, com=com, com_vel=np.gradient(com, dt, axis=0),
                    joint_vel=joint_vel, phase=phase, footsteps=steps, leg_lengths=(thigh, shank), hip_offsets=hips,
                    com_kp=float(com_kp), com_kd=float(com_kd))


def plan_walk_keywords(params: dict) -> dict:
    """:func:`plan_walk`'s keywords from a sweep's ``[controller] pre_fall_params`` (numbers), every default
    filled in (``n_steps`` an int)."""
    import inspect

    defaults = {k: v.default for k, v in inspect.signature(plan_walk).parameters.items()
                if v.kind == inspect.Parameter.KEYWORD_ONLY}
    out = {**defaults, **{k: float(v) for k, v in params.items()}}
    n = out["n_steps"]
    if float(n) != int(n):
        raise ValueError(f"walk: n_steps must be a whole number (got {n})")
    out["n_steps"] = int(n)
    return out


_MEMO: dict = {}


def _memo(kind: str, owner, key, make):
    """``make()`` once per process for each (kind, owner, key), the owner compared by identity (the cache keeps
    it alive, so its id is not reused)."""
    hit = _MEMO.get((kind, id(owner), key))
    if hit is None or hit[0] is not owner:
        hit = (owner, make())
        _MEMO[(kind, id(owner), key)] = hit
    return hit[1]


def cached_plan(robot, **keywords) -> GaitPlan:
    """:func:`plan_walk` of a robot, made once per process for each set of keywords."""
    return _memo("plan", robot, tuple(sorted(keywords.items())), lambda: plan_walk(robot, **keywords))


#: The plan's per-sample arrays (T, ...), indexed every step; the rest of :func:`walk_tables` is constants.
_PER_SAMPLE = ("pelvis", "ankles", "com", "com_vel", "joint_vel", "phase")


def walk_tables(plan: GaitPlan, robot, dtype=np.float32) -> dict:
    """The plan as a dict of NumPy arrays: what :func:`walk_pre_fall` passes as traced parameters.

    Per sample: ``pelvis`` (T, 3), ``ankles`` (T, 2, 3), ``com`` and ``com_vel`` (T, 2), ``joint_vel``
    (T, n), ``phase`` (T,) (0, 1, 2 as numbers); constants: ``footsteps`` (K, 3), ``sole_offset`` (2, 2)
    (the sole centres in the foot frames), ``com_gains`` (2,) [kp, kd] and ``dt`` (). Plans of the same
    timing and step count have the same shapes, so they share one compiled program.
    """
    f = lambda a: np.asarray(a, dtype)  # noqa: E731
    return {"pelvis": f(plan.pelvis), "ankles": f(plan.ankles), "com": f(plan.com), "com_vel": f(plan.com_vel),
            "joint_vel": f(plan.joint_vel), "phase": f(plan.phase), "footsteps": f(plan.footsteps),
            "sole_offset": f(np.asarray(robot.sole_pos)[:, :2]), "com_gains": f([plan.com_kp, plan.com_kd]),
            "dt": f(plan.dt)}


def _sample(tables, time, variant=None, xp=jnp):
    """The plan at ``time``: the per-sample rows at the nearest sample and the constants (one plan's).

    ``variant`` (an int, may be traced) picks one plan of stacked tables (leading axis); indexing plan and
    sample together gathers one row per environment, never a whole table.
    """
    pick = (lambda x: x) if variant is None else (lambda x: x[variant])
    dt = pick(tables["dt"])
    last = tables["pelvis"].shape[1 if variant is not None else 0] - 1
    if xp is np:
        index = int(np.clip(np.round(time / dt), 0, last))
    else:
        index = jnp.clip(jnp.round(time / dt).astype(jnp.int32), 0, last)
    out = {}
    for key, value in tables.items():
        if key in _PER_SAMPLE:
            out[key] = value[index] if variant is None else value[variant, index]
        else:
            out[key] = pick(value)
    return out


def _anchor(row, feet_xy, xp):
    """(2,) m: where the feet that bear the weight are against where the plan has them (one sample)."""
    ankles, phase = row["ankles"], row["phase"]
    weight = xp.stack([phase != 1, phase != 2]).astype(ankles.dtype)  # (2,): the feet down
    weight = weight / xp.sum(weight)
    return xp.sum(weight[:, None] * (feet_xy - ankles[:, :2]), axis=0)


def _targets(row, legs, com, root_vel, feet_xy, nominal, xp):
    """Joint targets (n,) of the controlled joints at one plan sample (``_sample``), from the CoM x-y, the
    root's x-y velocity and the feet's x-y (2, 2).

    The plan is re-anchored on the feet that bear the weight (the stance foot, or both in double support):
    it is shifted by where they are against where the plan has them, so a step is placed from the foot the
    robot stands on, not from the plan's world position, and small slips do not add up over the steps.
    ``legs`` is the robot's constants: ((left leg, right leg) joint indices, (thigh, shank), hip offsets).
    """
    (left, right), (thigh, shank), hips = legs
    kp, kd = row["com_gains"][0], row["com_gains"][1]
    anchor = _anchor(row, feet_xy, xp)
    shift = anchor + kp * (row["com"] + anchor - com) + kd * (row["com_vel"] - root_vel)
    pelvis = row["pelvis"] + xp.concatenate([shift, xp.zeros(1, shift.dtype)])
    ankles = row["ankles"] + xp.concatenate([anchor, xp.zeros(1, anchor.dtype)])[None, :]
    q = nominal
    for foot, leg in enumerate((left, right)):
        angles = _leg_ik(ankles[foot] - (pelvis + hips[foot]), thigh, shank, xp)
        q = q.at[np.asarray(leg)].set(angles) if xp is not np else _set(q, leg, angles)
    return q


def _set(q, index, values):
    q = q.copy()
    q[np.asarray(index)] = values
    return q


def _legs(robot, dtype=np.float32):
    (thigh, shank), hips, _ = _check_legs(robot)
    return (tuple(robot.left_leg), tuple(robot.right_leg)), (thigh, shank), np.asarray(hips, dtype)


def next_foothold(row, time, feet_xy, xp=jnp):
    """Where the gait puts a foot down next: (foot 0 left / 1 right (int32), sole centre (2,) m, present bool).

    ``row`` is the plan at ``time`` (``_sample``). The first planned step that has not landed by ``time``
    (the swinging foot's target in single support, the coming step in double support), re-anchored as the
    joint targets are; ``present`` is False once the last step has landed. Pass 1's fall trigger counts it
    as support a walking robot relies on (``mjxfall.sim.rollout``).
    """
    steps = row["footsteps"]
    later = steps[:, 0] > time + 1e-6
    k = xp.argmax(later)
    foot = (k % 2).astype(np.int32) if xp is not np else int(k % 2)
    centre = steps[k, 1:3] + row["sole_offset"][foot] + _anchor(row, feet_xy, xp)
    return foot, centre, xp.any(later)


def walk_pre_fall(robot, plans) -> PreFall:
    """The built-in ``"walk"`` pre-fall controller over one or more plans (a walking speed each).

    The plans' tables (:func:`walk_tables`) are stacked into the PreFall's traced parameters with a leading
    variant axis (``Push.pre_fall_variant`` picks a push's plan; pass 1 hands it to the controller as
    ``params["variant"]``), so every plan of one timing and step count runs on one compiled program. The
    controller has a ``next_foothold`` attribute, which pass 1's fall trigger uses.
    """
    plans = list(plans)
    if not plans:
        raise ValueError("walk: at least one plan")
    tables = [walk_tables(p, robot) for p in plans]
    if any(len({t[k].shape for t in tables}) > 1 for k in tables[0]):
        raise ValueError("walk: the plans differ in timing or step count; the speeds of one sweep share both")
    stacked = {k: jnp.asarray(np.stack([t[k] for t in tables])) for k in tables[0]}
    return PreFall(params=stacked, control=_walk_control_of(robot), variants=True)


def _walk_control_of(robot):
    """The walking controller of a robot, reading its plan from ``params`` (stacked tables and
    ``params["variant"]``, or one plan's tables). One function object per robot: a pre-fall controller is a
    static argument, so sweeps of one robot share their compiled programs."""
    return _memo("control", robot, None, lambda: _make_walk_control(robot))


def _make_walk_control(robot):
    legs = _legs(robot)
    nominal = np.asarray(robot.nominal_joints, np.float32)
    feet = np.asarray(_foot_bodies(robot))
    root = int(robot.root_dof_adr)

    def row_of(mjx_data, time, params):
        dtype = mjx_data.qpos.dtype
        tables = {k: v for k, v in params.items() if k != "variant"}
        row = _sample(tables, time, params.get("variant"))
        return {k: jnp.asarray(v, dtype) for k, v in row.items()}

    def control(mjx_model, mjx_data, time, params, state):
        dtype = mjx_data.qpos.dtype
        row = row_of(mjx_data, time, params)
        com = mjx_data.subtree_com[0, :2]
        root_vel = mjx_data.qvel[root:root + 2]
        target = _targets(row, legs, com, root_vel, mjx_data.xpos[feet, :2], jnp.asarray(nominal, dtype), jnp)
        return pd_ctrl(robot, mjx_data.qpos, mjx_data.qvel, target.astype(dtype), row["joint_vel"]), state

    def foothold(mjx_model, mjx_data, time, params, state):
        return next_foothold(row_of(mjx_data, time, params), time, mjx_data.xpos[feet, :2])

    control.next_foothold = foothold
    return control


def walk_control(plan: GaitPlan, robot):
    """The pre-fall controller that walks ``plan`` (``mjxfall.sim.pre_fall`` signature; its ``params`` and
    ``state`` are ignored: the plan is compiled in). Sweeps use :func:`walk_pre_fall`."""
    tables = {k: jnp.asarray(v) for k, v in walk_tables(plan, robot).items()}
    inner = _walk_control_of(robot)

    def control(mjx_model, mjx_data, time, params, state):
        return inner(mjx_model, mjx_data, time, tables, state)

    return control


def _numpy_tables(plan: GaitPlan, robot) -> dict:
    """``walk_tables`` in float64, made once per plan."""
    return _memo("numpy tables", plan, None, lambda: walk_tables(plan, robot, np.float64))


def planned_next_footstep(plan: GaitPlan, robot, time: float):
    """:func:`next_foothold` as planned, on the host: (foot 0 left / 1 right, sole centre (2,) m, world x-y) of
    the first step landing after ``time``, or None after the last step."""
    row = _sample(_numpy_tables(plan, robot), time, xp=np)
    foot, centre, present = next_foothold(row, time, row["ankles"][:, :2], xp=np)  # feet where planned
    return (foot, centre) if present else None


def walk_ctrl_numpy(plan: GaitPlan, robot, data: mujoco.MjData) -> np.ndarray:
    """:func:`walk_control` for MuJoCo C: the ``ctrl`` of the current ``data`` (its ``subtree_com`` as the last
    ``mj_step`` left it), in float64."""
    row = _sample(_numpy_tables(plan, robot), data.time, xp=np)
    com = data.subtree_com[0, :2].copy()
    root_vel = data.qvel[int(robot.root_dof_adr):int(robot.root_dof_adr) + 2].copy()
    feet_xy = data.xpos[_foot_bodies(robot), :2].copy()
    target = _targets(row, _legs(robot, np.float64), com, root_vel, feet_xy, np.asarray(robot.nominal_joints, float),
                      np)
    return pd_ctrl(robot, data.qpos, data.qvel, target, row["joint_vel"])


__all__ = ["GaitPlan", "cached_plan", "next_foothold", "plan_walk", "plan_walk_keywords", "planned_next_footstep",
           "walk_control", "walk_ctrl_numpy", "walk_pre_fall", "walk_tables"]
