"""Joint PD control and the map from joint torques to MuJoCo's ``ctrl``.

The controllers of mjxfall command joint torques; the robot's actuators are
plain motors (``mjxfall.robot``), so holding a pose, tracking a trajectory and
"motors off" are all exact: torques are a PD law clipped to the torque
limits, and zero torques are zero ``ctrl``.

The functions are array-API agnostic: given NumPy arrays they compute with
NumPy (for MuJoCo's C engine), given any JAX array (or tracer) with
``jax.numpy`` (inside ``jit``/``vmap``/``scan`` for MJX). They broadcast over
leading batch axes.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np


def _xp(*arrays: Any):
    """``jax.numpy`` if any argument is a JAX array or tracer, else NumPy."""
    return jnp if any(isinstance(a, jax.Array) for a in arrays) else np


def joint_pd_torques(q, qd, q_target, qd_target, kp, kd, torque_limit):
    """Joint PD torques ``kp (q* - q) + kd (qd* - qd)``, clipped to +-``torque_limit``.

    Args:
      q, qd: joint angles (rad) and speeds (rad/s), shape (..., n).
      q_target, qd_target: their targets, broadcastable to (..., n).
      kp, kd: gains (N m/rad, N m s/rad), broadcastable to (..., n).
      torque_limit: symmetric limits (N m), broadcastable to (..., n).

    Returns:
      Torques (..., n), N m; NumPy for NumPy inputs, JAX if any input is JAX.
    """
    xp = _xp(q, qd, q_target, qd_target, kp, kd, torque_limit)
    tau = kp * (q_target - q) + kd * (qd_target - qd)
    return xp.clip(tau, -torque_limit, torque_limit)


def torques_to_ctrl(tau, actuator_ids, actuator_scale, nu: int):
    """Scatter joint torques (..., n) into a ``ctrl`` vector (..., nu).

    Args:
      tau: torques of the controlled joints, N m, shape (..., n).
      actuator_ids: (n,) int, the actuator of each joint
        (``RobotModel.actuator_ids``).
      actuator_scale: (n,) joint torque per unit ctrl, gear x gain
        (``RobotModel.actuator_scale``; 1 for the gear-1 motors of
        models/asimo_like.xml).
      nu: number of actuators of the model.

    Returns:
      ctrl (..., nu); actuators not in ``actuator_ids`` get 0.
    """
    xp = _xp(tau, actuator_scale)
    u = tau / actuator_scale
    shape = tuple(u.shape[:-1]) + (nu,)
    if xp is jnp:
        return jnp.zeros(shape, dtype=u.dtype).at[..., np.asarray(actuator_ids)].set(u)
    ctrl = np.zeros(shape, dtype=np.result_type(u.dtype, np.float64))
    ctrl[..., np.asarray(actuator_ids)] = u
    return ctrl


def pd_ctrl(robot, qpos, qvel, q_target, qd_target=0.0, torque_scale=1.0):
    """``ctrl`` of a joint PD on a robot's controlled joints.

    Args:
      robot: a ``mjxfall.robot.RobotModel`` (gains, limits, index arrays).
      qpos, qvel: full MuJoCo state vectors (..., nq), (..., nv).
      q_target: targets of the controlled joints (..., n), e.g.
        ``robot.nominal_joints`` to hold the nominal pose.
      qd_target: speed targets (..., n); 0 holds still.
      torque_scale: multiplies the torques after clipping (0 = motors off).

    Returns:
      ctrl (..., nu).
    """
    q = qpos[..., robot.qpos_adr]
    qd = qvel[..., robot.dof_adr]
    tau = joint_pd_torques(q, qd, q_target, qd_target, robot.kp, robot.kd, robot.torque_limit)
    return torques_to_ctrl(tau * torque_scale, robot.actuator_ids, robot.actuator_scale, robot.mj_model.nu)
