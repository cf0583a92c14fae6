"""Hand-written planner parameters of an ASIMO-like robot (no MJCF needed).

:func:`asimo_like_params` gives the :class:`RobotParams` of an ASIMO-like
robot (1.3 m, 50 kg) and :func:`default_foot_jacobian` its J_RL. This module
needs only NumPy and JAX (neither MuJoCo nor pydantic), so planner-only code
can import it alone: ``from mjxfall.robot.asimo_like import asimo_like_params``.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from mjxfall.kernels.robot_params import RobotParams

# Leg joint order, per leg: hip yaw, hip roll, hip pitch, knee, ankle pitch, ankle roll.
_LEG_LENGTH = 0.60  # m, hip to sole
_SHANK_LENGTH = 0.30  # m, knee to sole


def default_foot_jacobian() -> np.ndarray:
    """J_RL (3, 12) of the right-minus-left sole centre at a slightly bent stance.

    Columns 0-5 are the left leg, 6-11 the right leg. A hip pitch swings the
    sole forward by about the leg length per radian, the knee by the shank
    length, a hip roll sideways by the leg length; the hip yaw moves the sole
    centre little. The left block is the mirror image of the right one
    (y flipped, roll and yaw joints flipped, and a minus sign because the
    left foot enters p_R - p_L negatively), so that mirrored steps take
    equally long, as they do for the MJCF model. float64, a fresh array.
    """
    right = np.zeros((3, 6))
    right[:, 0] = [0.0, 0.02, 0.0]  # hip yaw
    right[:, 1] = [0.0, _LEG_LENGTH, 0.0]  # hip roll
    right[:, 2] = [_LEG_LENGTH, 0.0, 0.02]  # hip pitch
    right[:, 3] = [_SHANK_LENGTH, 0.0, -0.07]  # knee
    right[:, 4] = [0.10, 0.0, 0.02]  # ankle pitch
    right[:, 5] = [0.0, 0.10, 0.0]  # ankle roll
    mirror_y = np.diag([1.0, -1.0, 1.0])
    flip_roll_yaw = np.diag([-1.0, -1.0, 1.0, 1.0, 1.0, -1.0])
    left = -mirror_y @ right @ flip_roll_yaw
    return np.concatenate([left, right], axis=1)




def asimo_like_params() -> RobotParams:
    """Hand-written planner parameters of an ASIMO-like robot (1.3 m, 50 kg).

    Figures follow ../shared/NOTES.md: CoM 0.65 m up, soles 0.22 x 0.15 m,
    feet 0.18 m apart, touchdown when the CoM is below 0.35 m. Every leaf is
    a float32 JAX array.
    """
    f32 = lambda x: jnp.asarray(x, dtype=jnp.float32)  # noqa: E731
    return RobotParams(
        mass=f32(50.0),
        com_height=f32(0.65),
        height=f32(1.30),
        leg_spread=f32(0.60),
        touchdown_height=f32(0.35),
        sole_half_extents=f32([[0.11, 0.075], [0.11, 0.075]]),
        foot_positions=f32([[0.0, 0.09], [0.0, -0.09]]),
        foot_yaws=f32([0.0, 0.0]),
        foot_jacobian=f32(default_foot_jacobian()),
        leg_velocity_limits=f32(np.full(12, 5.0)),
        lift_time=f32(0.15),
        landing_time=f32(0.15),
        min_foot_gap=f32(0.16),
        stance_sole_scale=f32([1.0, 1.0]),
        lift_unload_time=f32(0.15),
    )
