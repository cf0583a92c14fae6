"""The resolved robot: :class:`RobotModel` and :func:`nominal_data`.

A :class:`RobotModel` is an MJCF humanoid with every name of its spec file
resolved to indices (built by :func:`mjxfall.robot.load_robot`); its methods
give sole frames, the foot-to-foot Jacobian J_RL and the planner's
:class:`RobotParams` at the nominal pose.
"""

from __future__ import annotations

import dataclasses
import pathlib
from typing import Optional

import jax.numpy as jnp
import mujoco
import numpy as np

from mjxfall.kernels.robot_params import RobotParams


@dataclasses.dataclass(frozen=True, eq=False)
class RobotModel:
    """An MJCF humanoid with its spec, every name resolved to indices.

    Joint order: the *controlled joints* are the left leg, the right leg, then
    the upper body, as listed in the spec; every per-joint array below
    (``qpos_adr``, ``kp``, ``torque_limit``, ...) is in this order, and
    ``leg_joints``, ``left_leg``, ``right_leg``, ``upper_body`` index into it.
    Feet and soles are ordered [left, right]. Index arrays are numpy int32;
    the sole geometry is in the foot body frames.

    Attributes:
      name: the spec's name.
      spec_path, model_path: the files it came from.
      mj_model: the compiled MuJoCo model (with any floor and floor pairs the
        spec asked for).
      trunk_body: body id of the free-floating trunk.
      root_qpos_adr, root_dof_adr: qpos (7) and qvel (6) addresses of its free
        joint.
      foot_bodies: (2,) body ids.
      sole_geoms: (2,) the sole box geoms, -1 where the spec gave a rectangle.
      sole_pos: (2, 3) sole centre in the foot body frame (on the sole plane).
      sole_rot: (2, 3, 3) sole frame axes (columns) in the foot body frame.
      sole_half_extents: (2, 2) half length (x) and half width (y), m.
      joint_names: (n,) names of the controlled joints.
      joint_ids, qpos_adr, dof_adr: (n,) MuJoCo joint ids and addresses.
      actuator_ids: (n,) the motor of each joint.
      actuator_scale: (n,) joint torque per unit ctrl (gear x gain).
      joint_range: (n, 2) joint limits, rad (-inf, inf where unlimited).
      left_leg, right_leg, leg_joints, upper_body: positions in joint order.
      kp, kd: (n,) PD gains.
      torque_limit: (n,) N m.
      velocity_limit: (n,) rad/s.
      nominal_qpos: (nq,) the nominal pose, soles on the floor, CoM above the
        origin.
      floor_geom: geom id of the floor plane.
      floor_z: height of the floor, m.
      foot_geoms: geom ids of the foot bodies.
      floor_contact_geoms: robot geoms that collide with the floor.
      robot_geoms: all geoms of the trunk's subtree.
      leg_spread, touchdown_height, height, lift_time, landing_time,
        min_foot_gap: planner figures (m, s).
      stance_sole_scale: (length, width) shares of a sole the planner's
        pendulum tips about in single support (``RobotParams``).
      lift_unload_time: s, when a lifted foot stops bearing weight.
    """

    name: str
    spec_path: pathlib.Path
    model_path: pathlib.Path
    mj_model: mujoco.MjModel
    trunk_body: int
    root_qpos_adr: int
    root_dof_adr: int
    foot_bodies: np.ndarray
    sole_geoms: np.ndarray
    sole_pos: np.ndarray
    sole_rot: np.ndarray
    sole_half_extents: np.ndarray
    joint_names: tuple[str, ...]
    joint_ids: np.ndarray
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    actuator_ids: np.ndarray
    actuator_scale: np.ndarray
    joint_range: np.ndarray
    left_leg: np.ndarray
    right_leg: np.ndarray
    leg_joints: np.ndarray
    upper_body: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    torque_limit: np.ndarray
    velocity_limit: np.ndarray
    nominal_qpos: np.ndarray
    floor_geom: int
    floor_z: float
    foot_geoms: np.ndarray
    floor_contact_geoms: np.ndarray
    robot_geoms: np.ndarray
    leg_spread: float
    touchdown_height: float
    height: float
    lift_time: float
    landing_time: float
    min_foot_gap: float
    stance_sole_scale: tuple[float, float] = (1.0, 1.0)
    lift_unload_time: Optional[float] = None

    # ---- sizes and views
    @property
    def n_joints(self) -> int:
        """Number of controlled joints (legs + upper body)."""
        return len(self.joint_names)

    @property
    def n_leg(self) -> int:
        """Joints per leg."""
        return len(self.left_leg)

    @property
    def nominal_joints(self) -> np.ndarray:
        """(n,) nominal angles of the controlled joints."""
        return self.nominal_qpos[self.qpos_adr]

    def joint_positions(self, qpos):
        """Controlled-joint angles (..., n) from a qpos (..., nq); numpy or JAX."""
        return qpos[..., self.qpos_adr]

    def joint_velocities(self, qvel):
        """Controlled-joint speeds (..., n) from a qvel (..., nv); numpy or JAX."""
        return qvel[..., self.dof_adr]

    # ---- geometry at a given MjData
    def sole_frames(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """World sole centres (2, 3) and sole axes (2, 3, 3) of ``data`` (after kinematics)."""
        rot_w = data.xmat[self.foot_bodies].reshape(2, 3, 3)
        centres = data.xpos[self.foot_bodies] + np.einsum("kij,kj->ki", rot_w, self.sole_pos)
        axes = np.einsum("kij,kjl->kil", rot_w, self.sole_rot)
        return centres, axes

    def foot_jacobian(self, data: mujoco.MjData) -> np.ndarray:
        """J_RL (3, 2n) = d(p_right_sole - p_left_sole)/d(q_legs) at ``data``.

        Columns: the leg joints in spec order (left leg, then right leg).
        ``data`` needs kinematics and ``mj_comPos`` (e.g. after ``mj_forward``).
        """
        m = self.mj_model
        centres, _ = self.sole_frames(data)
        jacs = []
        for k in range(2):
            jacp = np.zeros((3, m.nv))
            mujoco.mj_jac(m, data, jacp, None, centres[k], int(self.foot_bodies[k]))
            jacs.append(jacp)
        cols = self.dof_adr[self.leg_joints]
        return jacs[1][:, cols] - jacs[0][:, cols]

    def planner_params(self) -> RobotParams:
        """The planner's robot parameters at the nominal pose (float32 JAX arrays)."""
        m = self.mj_model
        data = nominal_data(self)
        com = data.subtree_com[self.trunk_body]
        centres, axes = self.sole_frames(data)
        yaws = np.arctan2(axes[:, 1, 0], axes[:, 0, 0])
        f32 = lambda x: jnp.asarray(np.asarray(x, dtype=np.float64), dtype=jnp.float32)  # noqa: E731
        return RobotParams(
            mass=f32(m.body_subtreemass[self.trunk_body]),
            com_height=f32(com[2] - self.floor_z),
            height=f32(self.height),
            leg_spread=f32(self.leg_spread),
            touchdown_height=f32(self.touchdown_height),
            sole_half_extents=f32(self.sole_half_extents),
            foot_positions=f32(centres[:, :2] - com[None, :2]),
            foot_yaws=f32(yaws),
            foot_jacobian=f32(self.foot_jacobian(data)),
            leg_velocity_limits=f32(self.velocity_limit[self.leg_joints]),
            lift_time=f32(self.lift_time),
            landing_time=f32(self.landing_time),
            min_foot_gap=f32(self.min_foot_gap),
            stance_sole_scale=f32(self.stance_sole_scale),
            lift_unload_time=f32(self.lift_time if self.lift_unload_time is None else self.lift_unload_time),
        )


def nominal_data(robot: RobotModel) -> mujoco.MjData:
    """A fresh ``MjData`` at the robot's nominal pose, at rest, after ``mj_forward``."""
    data = mujoco.MjData(robot.mj_model)
    data.qpos[:] = robot.nominal_qpos
    mujoco.mj_forward(robot.mj_model, data)
    return data
