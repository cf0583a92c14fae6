"""Robot quantities read off an MJX state (DESIGN 3.3-3.4), as pure JAX functions.

Every function takes one environment's ``mjx.Data`` (no batch axis; ``vmap``
outside) and a :class:`mjxfall.robot.RobotModel`, whose numpy index arrays
and figures are captured as constants when the function is traced. The data
must hold the kinematics of its own ``qpos``/``qvel``: after ``mjx.forward``,
or after ``mjx.fwd_position`` and ``mjx.fwd_velocity`` as in the rollout's
split step (``mjxfall.sim.rollout.controlled_step``). After a plain
``mjx.step`` the derived fields (``xpos``, ``cvel``, ...) lag one step behind
``qpos``.

Frames: MuJoCo's world frame, z up. The planner's ground frame is the world
frame with heights measured from the floor plane z = ``robot.floor_z``
(``mjxfall.robot`` puts the CoM above the world origin at the nominal pose),
so :func:`planner_state` only subtracts ``floor_z`` from the CoM height.

Contact of a sole is decided geometrically, not from MJX's contact list
(which is padded and solver-dependent): a sole is *in contact* when the
lowest corner of its sole rectangle is within ``height_tol`` of the floor
(default 5 mm; penetration counts as contact) **and** the sole is nearly
level, its normal within ``tilt_tol`` of vertical (default 20 deg). A sole
rocking on its edge by a few degrees while the robot tips stays in contact;
a foot that lifts off, or one that has rolled onto its side, does not.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from mjxfall.kernels.angles import safe_norm
from mjxfall.kernels.planner import RobotState

#: Default height of the lowest sole corner above the floor that still counts as contact, m.
CONTACT_HEIGHT_TOL = 0.005
#: Default largest sole tilt (normal from vertical) that still counts as contact, rad.
CONTACT_TILT_TOL = math.radians(20.0)


def _robot_bodies(robot) -> np.ndarray:
    """Ids of the bodies of the trunk's subtree (the free root's tree), numpy int32."""
    rootid = np.asarray(robot.mj_model.body_rootid)
    return np.nonzero(rootid == robot.trunk_body)[0].astype(np.int32)


def com_position(dx: mjx.Data, robot) -> jnp.ndarray:
    """Whole-robot CoM, (3,) m, world frame: ``subtree_com`` of the trunk.

    MuJoCo's ``subtree_com`` of the free root body is the mass-weighted mean
    of the body CoMs (``xipos``) of its subtree, i.e. of the whole robot.
    """
    return dx.subtree_com[robot.trunk_body]


def com_velocity(dx: mjx.Data, robot) -> jnp.ndarray:
    """Whole-robot CoM velocity, (3,) m/s, world frame.

    Mass-weighted mean of the body CoM velocities of the robot's bodies.
    MuJoCo's ``cvel[b] = [angular; linear]`` is body b's spatial velocity
    about the CoM of its kinematic tree (``subtree_com[rootid]``), so the
    linear velocity of its CoM is ``lin - (xipos - subtree_com[root]) x ang``
    (as ``mujoco.mj_subtreeVel`` computes it). Needs ``fwd_velocity``.
    """
    bodies = _robot_bodies(robot)
    mass = np.asarray(robot.mj_model.body_mass)[bodies]
    root = np.asarray(robot.mj_model.body_rootid)[bodies]
    cvel = dx.cvel[bodies]
    offset = dx.xipos[bodies] - dx.subtree_com[root]
    lin = cvel[:, 3:] - jnp.cross(offset, cvel[:, :3])
    weights = jnp.asarray(mass / mass.sum(), lin.dtype)
    return jnp.sum(weights[:, None] * lin, axis=0)


def trunk_inclination(dx: mjx.Data, robot) -> jnp.ndarray:
    """Angle of the trunk body's z axis from world z, rad in [0, pi].

    ``atan2(|z_xy|, z_z)`` of the trunk's z axis (finite gradient at 0, unlike
    ``acos``). 0 at the nominal pose of robots whose root frame is upright
    there (as the spec's conventions ask).
    """
    axis = dx.xmat[robot.trunk_body][:, 2]
    return jnp.arctan2(safe_norm(axis[:2]), axis[2])


def sole_frames(dx: mjx.Data, robot) -> tuple[jnp.ndarray, jnp.ndarray]:
    """World sole centres (2, 3) m and sole axes (2, 3, 3) (columns x, y, normal).

    Order [left, right]. The centre lies on the sole plane (the bottom of the
    foot), as in ``RobotModel.sole_frames`` (its MuJoCo C twin).
    """
    feet = np.asarray(robot.foot_bodies)
    rot = dx.xmat[feet]  # (2, 3, 3)
    sole_pos = jnp.asarray(robot.sole_pos, rot.dtype)
    sole_rot = jnp.asarray(robot.sole_rot, rot.dtype)
    centres = dx.xpos[feet] + jnp.einsum("kij,kj->ki", rot, sole_pos)
    axes = jnp.einsum("kij,kjl->kil", rot, sole_rot)
    return centres, axes


def sole_yaws(axes: jnp.ndarray) -> jnp.ndarray:
    """Yaw (2,) rad of each sole's x axis projected on the ground, from sole axes (2, 3, 3)."""
    return jnp.arctan2(axes[:, 1, 0], axes[:, 0, 0])


def sole_corners_world(centres: jnp.ndarray, axes: jnp.ndarray, robot) -> jnp.ndarray:
    """The 4 corners of each sole rectangle in the world, (2, 4, 3) m."""
    half = jnp.asarray(robot.sole_half_extents, centres.dtype)  # (2, 2)
    signs = jnp.asarray([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]], centres.dtype)
    local = signs[None, :, :] * half[:, None, :]  # (2, 4, 2)
    return centres[:, None, :] + jnp.einsum("kij,kcj->kci", axes[:, :, :2], local)


def soles_in_contact(
    dx: mjx.Data, robot, height_tol=CONTACT_HEIGHT_TOL, tilt_tol=CONTACT_TILT_TOL
) -> jnp.ndarray:
    """Which soles touch the floor, (2,) bool, by the geometric test of the module docstring.

    Args:
      dx: the MJX state (kinematics current).
      robot: the RobotModel.
      height_tol: lowest sole corner at most this far above the floor, m.
      tilt_tol: sole normal at most this far from vertical, rad.
    """
    centres, axes = sole_frames(dx, robot)
    return contact_from_frames(centres, axes, robot, height_tol, tilt_tol)


def contact_from_frames(centres, axes, robot, height_tol=CONTACT_HEIGHT_TOL, tilt_tol=CONTACT_TILT_TOL) -> jnp.ndarray:
    """:func:`soles_in_contact` from sole frames already computed (``sole_frames``)."""
    corners = sole_corners_world(centres, axes, robot)
    lowest = jnp.min(corners[..., 2], axis=-1) - robot.floor_z
    level = axes[:, 2, 2] >= jnp.cos(tilt_tol)
    return (lowest <= height_tol) & level


def planner_state(
    dx: mjx.Data, robot, height_tol=CONTACT_HEIGHT_TOL, tilt_tol=CONTACT_TILT_TOL
) -> RobotState:
    """The planner's RobotState (ground frame) of an MJX state.

    CoM position (height above the floor) and velocity, sole centres in the
    ground plane, sole yaws, and the geometric sole contacts.
    """
    com = com_position(dx, robot)
    com = com.at[2].add(-robot.floor_z)
    centres, axes = sole_frames(dx, robot)
    return RobotState(
        com_pos=com,
        com_vel=com_velocity(dx, robot),
        sole_centers=centres[:, :2],
        sole_yaws=sole_yaws(axes),
        in_contact=contact_from_frames(centres, axes, robot, height_tol, tilt_tol),
    )
