"""Robot layer: an MJCF humanoid plus its spec file, resolved once.

For now it holds the hand-written ASIMO-like parameter set the planner uses
until the MJCF model provides it.
"""

from __future__ import annotations

import numpy as np
import jax.numpy as jnp

from mjxfall.kernels.robot_params import RobotParams

# Leg joint order, per leg: hip yaw, hip roll, hip pitch, knee, ankle pitch, ankle roll.
_LEG_LENGTH = 0.60  # m, hip to sole
_SHANK_LENGTH = 0.30  # m, knee to sole


def _default_foot_jacobian() -> np.ndarray:
    """J_RL (3, 12) of the right-minus-left sole centre at a slightly bent stance.

    Columns 0-5 are the left leg, 6-11 the right leg. A hip pitch swings the
    sole forward by about the leg length per radian, the knee by the shank
    length, a hip roll sideways by the leg length; the hip yaw moves the sole
    centre little. The left leg's motion enters with a minus sign.
    """
    per_leg = np.zeros((3, 6))
    per_leg[:, 0] = [0.0, 0.02, 0.0]  # hip yaw
    per_leg[:, 1] = [0.0, _LEG_LENGTH, 0.02]  # hip roll
    per_leg[:, 2] = [_LEG_LENGTH, 0.0, 0.05]  # hip pitch
    per_leg[:, 3] = [-_SHANK_LENGTH, 0.0, 0.10]  # knee
    per_leg[:, 4] = [0.05, 0.0, 0.0]  # ankle pitch
    per_leg[:, 5] = [0.0, 0.05, 0.0]  # ankle roll
    return np.concatenate([-per_leg, per_leg], axis=1)


def asimo_like_params() -> RobotParams:
    """Hand-written planner parameters of an ASIMO-like robot (1.3 m, 50 kg).

    Figures follow ../shared/NOTES.md: CoM 0.65 m up, soles 0.22 x 0.15 m,
    feet 0.18 m apart, touchdown when the CoM is below 0.35 m.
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
        foot_jacobian=f32(_default_foot_jacobian()),
        leg_velocity_limits=f32(np.full(12, 5.0)),
        lift_time=f32(0.10),
        landing_time=f32(0.10),
        min_foot_gap=f32(0.16),
    )
