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
step, and 0.20 m steps of 0.8 s fall sideways. Pass 1's fall trigger is not
yet told about walking: in single support the capture point leaves the
stance sole in normal walking, so the gait is not yet a sweep's
``pre_fall``.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import mujoco
import numpy as np

from mjxfall.sim.pd import pd_ctrl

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


def _targets(plan: GaitPlan, robot, index, com, root_vel, feet_xy, nominal, xp):
    """Joint targets (n,) of the controlled joints at plan sample ``index``, from the CoM x-y, the root's x-y
    velocity and the feet's x-y (2, 2).

    The plan is re-anchored on the feet that bear the weight (the stance foot, or both in double support):
    it is shifted by where they are against where the plan has them, so a step is placed from the foot the
    robot stands on, not from the plan's world position, and small slips do not add up over the steps.
    """
    table = (lambda a: a[index]) if xp is np else (lambda a: xp.asarray(a, xp.float32)[index])
    pelvis, ankles, ref_com, ref_vel = table(plan.pelvis), table(plan.ankles), table(plan.com), table(plan.com_vel)
    phase = table(plan.phase.astype(np.int32))
    weight = xp.stack([phase != 1, phase != 2]).astype(ankles.dtype)  # (2,): the feet down
    weight = weight / xp.sum(weight)
    anchor = xp.sum(weight[:, None] * (feet_xy - ankles[:, :2]), axis=0)  # (2,) m
    shift = anchor + plan.com_kp * (ref_com + anchor - com) + plan.com_kd * (ref_vel - root_vel)
    pelvis = pelvis + xp.concatenate([shift, xp.zeros(1, shift.dtype)])
    ankles = ankles + xp.concatenate([anchor, xp.zeros(1, anchor.dtype)])[None, :]
    q = nominal
    thigh, shank = plan.leg_lengths
    for foot, leg in enumerate((robot.left_leg, robot.right_leg)):
        angles = _leg_ik(ankles[foot] - (pelvis + plan.hip_offsets[foot]), thigh, shank, xp)
        q = q.at[np.asarray(leg)].set(angles) if xp is not np else _set(q, leg, angles)
    return q


def _set(q, index, values):
    q = q.copy()
    q[np.asarray(index)] = values
    return q


def walk_control(plan: GaitPlan, robot):
    """The pre-fall controller that walks ``plan`` (``mjxfall.sim.pre_fall`` signature; no state, no params)."""
    nominal = np.asarray(robot.nominal_joints, np.float32)
    last = len(plan.times) - 1
    feet = np.asarray(_foot_bodies(robot))

    def control(mjx_model, mjx_data, time, params, state):
        dtype = mjx_data.qpos.dtype
        index = jnp.clip(jnp.round(time / plan.dt).astype(jnp.int32), 0, last)
        com = mjx_data.subtree_com[0, :2]
        root_vel = mjx_data.qvel[int(robot.root_dof_adr):int(robot.root_dof_adr) + 2]
        feet_xy = mjx_data.xpos[feet, :2]
        target = _targets(plan, robot, index, com, root_vel, feet_xy, jnp.asarray(nominal, dtype), jnp)
        qd_target = jnp.asarray(plan.joint_vel, dtype)[index]
        return pd_ctrl(robot, mjx_data.qpos, mjx_data.qvel, target.astype(dtype), qd_target), state

    return control


def walk_ctrl_numpy(plan: GaitPlan, robot, data: mujoco.MjData) -> np.ndarray:
    """:func:`walk_control` for MuJoCo C: the ``ctrl`` of the current ``data`` (its ``subtree_com`` as the last
    ``mj_step`` left it), in float64."""
    index = int(np.clip(np.round(data.time / plan.dt), 0, len(plan.times) - 1))
    com = data.subtree_com[0, :2].copy()
    root_vel = data.qvel[int(robot.root_dof_adr):int(robot.root_dof_adr) + 2].copy()
    feet_xy = data.xpos[_foot_bodies(robot), :2].copy()
    target = _targets(plan, robot, index, com, root_vel, feet_xy, np.asarray(robot.nominal_joints, float), np)
    return pd_ctrl(robot, data.qpos, data.qvel, target, plan.joint_vel[index])


__all__ = ["GaitPlan", "plan_walk", "walk_control", "walk_ctrl_numpy"]
