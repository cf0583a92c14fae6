"""The handful of robot numbers the planner kernels need (a pytree).

The robot layer (``mjxfall.robot``) fills this from an MJCF model and its
spec file; ``mjxfall.robot.asimo_like_params()`` gives a hand-written default
for an ASIMO-like robot. Frames: the planner's ground frame has its origin at
the CoM ground projection at rest, x forward, y left, z up.
"""

from __future__ import annotations

import jax

from mjxfall import _struct

LEFT = 0
RIGHT = 1


@_struct.dataclass
class RobotParams:
    """Robot parameters for the pendulum planner.

    Attributes:
      mass: total mass, kg. Scalar.
      com_height: CoM height at the nominal pose, m. Scalar.
      height: standing height, m (sets the reach of objects, DESIGN 3.1).
      leg_spread: maximum distance between the two foot centres, m; the robot
        circle of DESIGN 3.1 has this diameter.
      touchdown_height: CoM height at which the fall counts as landed, m.
      sole_half_extents: (2, 2) half length (x) and half width (y) of the
        left and right sole rectangles, m.
      foot_positions: (2, 2) nominal sole centres [left, right] in the ground
        frame, m.
      foot_yaws: (2,) nominal sole yaw angles, rad.
      foot_jacobian: (3, n_leg) Jacobian of the right-minus-left sole centre
        position with respect to the leg joint angles at the nominal pose,
        m/rad (J_RL of DESIGN 3.5 and 3.8).
      leg_velocity_limits: (n_leg,) leg joint speed limits, rad/s.
      lift_time: time to lift a foot clear of the ground, s.
      landing_time: time to set a swing foot down, s.
      min_foot_gap: smallest lateral gap between sole centres that keeps the
        feet from crossing or colliding, m.
      stance_sole_scale: (2,) shares of a sole's length and width that the
        pendulum tips about while that sole alone supports the robot. A
        robot held by joint PD is not rigid: on one foot its stance ankle
        and hip give, and it rolls about the ankle before the centre of
        pressure reaches the sole's side edge. 1, 1 is the rigid sole.
      lift_unload_time: when a lifted foot stops bearing weight, s after the
        lift starts (its support polygon changes then); at most
        ``lift_time``.
    """

    mass: jax.Array
    com_height: jax.Array
    height: jax.Array
    leg_spread: jax.Array
    touchdown_height: jax.Array
    sole_half_extents: jax.Array
    foot_positions: jax.Array
    foot_yaws: jax.Array
    foot_jacobian: jax.Array
    leg_velocity_limits: jax.Array
    lift_time: jax.Array
    landing_time: jax.Array
    min_foot_gap: jax.Array
    stance_sole_scale: jax.Array
    lift_unload_time: jax.Array

    @property
    def robot_radius(self) -> jax.Array:
        """Radius of the robot circle of DESIGN 3.1: half the leg spread, m."""
        return 0.5 * self.leg_spread
