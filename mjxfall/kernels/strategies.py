"""Candidate strategies (DESIGN 3.5): no action, lift a leg, take a step.

A strategy changes the support polygon the falling robot tips about. This
module builds the candidate set's geometry: which feet stay down, where a
step may land (the allowable stepping region), and how long a step takes.
"""

from __future__ import annotations

import enum

import jax.numpy as jnp

from mjxfall.kernels.robot_params import LEFT, RIGHT


class Strategy(enum.IntEnum):
    """What the robot does at the control trigger. Values are stored in results."""

    NO_ACTION = 0
    LIFT_LEFT = 1
    LIFT_RIGHT = 2
    STEP_LEFT = 3  # the left foot swings, the right foot is the stance
    STEP_RIGHT = 4  # the right foot swings, the left foot is the stance

    @property
    def label(self) -> str:
        return _LABELS[self]


_LABELS = {
    Strategy.NO_ACTION: "NA",
    Strategy.LIFT_LEFT: "LL",
    Strategy.LIFT_RIGHT: "LR",
    Strategy.STEP_LEFT: "TS-L",
    Strategy.STEP_RIGHT: "TS-R",
}


def damped_pinv(matrix, damping):
    """Damped least-squares pseudo-inverse A^T (A A^T + lambda^2 I)^-1.

    Stays bounded near singular poses (a straight knee), where the plain
    pseudo-inverse blows up.

    Args:
      matrix: (m, n). damping: lambda, in the units of the matrix entries.

    Returns:
      (n, m).
    """
    m = matrix.shape[0]
    gram = matrix @ matrix.T + (damping**2) * jnp.eye(m, dtype=matrix.dtype)
    return matrix.T @ jnp.linalg.solve(gram, jnp.eye(m, dtype=matrix.dtype))


def step_targets(stance_center, stance_yaw, radii, angles):
    """A polar grid of swing-foot targets around the stance foot.

    Args:
      stance_center: (2,) stance sole centre, m.
      stance_yaw: stance sole yaw, rad.
      radii: (R,) distances from the stance sole centre, m.
      angles: (A,) directions relative to the stance sole's x axis, rad.

    Returns:
      (R * A, 2) targets in the ground frame, m (radius-major order).
    """
    r = jnp.repeat(radii, angles.shape[0])
    a = jnp.tile(angles, radii.shape[0]) + stance_yaw
    return stance_center + jnp.stack([r * jnp.cos(a), r * jnp.sin(a)], axis=-1)


#: Peak over mean speed of the minimum-jerk (quintic) move the stepping
#: controller executes: ds/du = 30 u^2 (1 - u)^2 peaks at 15/8 at u = 1/2.
QUINTIC_PEAK_FACTOR = 15.0 / 8.0


def step_radii_for(stance_width, leg_spread, count: int = 3) -> tuple[float, ...]:
    """Step distances for a robot: the midpoints of ``count`` equal bins between its stance width and leg spread, m.

    Every radius is wider than the stance, so a step moves the swing foot
    outwards, and within the leg spread, so it is reachable
    (``allowable_step``). The ASIMO-like robot (0.18 m stance, 0.60 m
    spread) gets 0.25, 0.39 and 0.53 m.

    Args:
      stance_width: distance between the nominal sole centres, m.
      leg_spread: the largest distance between sole centres, m (> stance_width).
      count: how many radii.
    """
    w, spread = float(stance_width), float(leg_spread)
    if not spread > w:
        raise ValueError(f"leg spread {spread:.3f} m is not wider than the stance ({w:.3f} m)")
    return tuple(round(w + (spread - w) * (k + 0.5) / count, 4) for k in range(count))


def swing_leg_jacobian(foot_jacobian, swing):
    """J_RL (3, 2n) with the stance leg's columns zeroed: the swing leg alone moves the foot.

    The executor moves only the swing leg (``mjxfall.sim.execution``, stance
    weight 0), so each of its joints turns about twice as far as under the
    minimum-norm J_RL# over both legs; timing a step from the full J_RL
    would give it half the time its joints need and the foot would land late.

    Args:
      foot_jacobian: (3, 2n) J_RL, columns left leg then right leg.
      swing: ``LEFT`` (0) or ``RIGHT`` (1), the moving foot.
    """
    n = foot_jacobian.shape[1] // 2
    left = jnp.arange(2 * n) < n
    moving = jnp.where(swing == 0, left, ~left)
    return jnp.where(moving[None, :], foot_jacobian, 0.0)


def step_time(displacement, foot_jacobian, velocity_limits, lift_time, landing_time, damping=1e-2):
    """Time to move the swing foot by ``displacement``, lift and landing included.

    The joint motion is the minimum-norm solution of the foot-to-foot
    Jacobian, dtheta = J_RL# dp. The move follows a quintic (minimum-jerk)
    profile, whose peak speed is 15/8 of its mean, so the slowest joint
    reaches its speed limit at mid-move when the move takes
    (15/8) max_i |dtheta_i| / thetadot_max_i. Timing the move at the mean
    speed instead would ask the joints for 1.9x their limits and the foot
    lands short.

    Args:
      displacement: (3,) or (2,) change of the right-minus-left sole offset, m.
      foot_jacobian: (3, n) J_RL, m/rad. velocity_limits: (n,) rad/s.
      lift_time, landing_time: s.
      damping: pseudo-inverse damping, m.

    Returns:
      scalar, s.
    """
    dp = jnp.zeros(3, foot_jacobian.dtype).at[: displacement.shape[0]].set(displacement)
    dtheta = damped_pinv(foot_jacobian, damping) @ dp
    return lift_time + landing_time + QUINTIC_PEAK_FACTOR * jnp.max(jnp.abs(dtheta) / velocity_limits)


def allowable_step(target, stance_center, stance_yaw, swing, leg_spread, min_foot_gap):
    """Whether a target lies in the kinematically allowable stepping region.

    Reachable: the sole centres at most ``leg_spread`` apart. No crossing:
    in the stance sole's frame the swing foot keeps to its own side by at
    least ``min_foot_gap`` (a left swing foot to the left, a right one to
    the right).

    Args:
      target: (2,) swing sole centre after the step, m.
      stance_center: (2,) m. stance_yaw: rad.
      swing: LEFT or RIGHT, the swinging foot (int; may be traced).
      leg_spread, min_foot_gap: m.

    Returns:
      bool scalar.
    """
    offset = target - stance_center
    lateral = -jnp.sin(stance_yaw) * offset[0] + jnp.cos(stance_yaw) * offset[1]
    side = jnp.where(swing == LEFT, 1.0, -1.0)
    reachable = jnp.sum(offset * offset) <= leg_spread**2
    return reachable & (side * lateral >= min_foot_gap)


def project_allowable(target, stance_center, stance_yaw, swing, leg_spread, min_foot_gap, margin=1e-4):
    """The point of the allowable stepping region (``allowable_step``) nearest ``target``.

    The region is a disk (reach) cut by a half-plane (no crossing), both
    shrunk by ``margin`` so that the result passes ``allowable_step`` after
    rounding. The nearest point of a disk-and-half-plane is the disk's
    nearest point if that lies in the half-plane, else the half-plane's if
    that lies in the disk, else the nearer corner where the line meets the
    circle. An empty region (the gap wider than the spread) gives the
    stance-frame point at the gap on the swing side.

    Args:
      target: (2,) m. stance_center: (2,) m. stance_yaw: rad.
      swing: LEFT or RIGHT (may be traced). leg_spread, min_foot_gap: m.
      margin: m.

    Returns:
      (2,) m, in the ground frame.
    """
    c, s = jnp.cos(stance_yaw), jnp.sin(stance_yaw)
    offset = target - stance_center
    forward = c * offset[0] + s * offset[1]
    side = jnp.where(swing == LEFT, 1.0, -1.0)
    lateral = side * (-s * offset[0] + c * offset[1])  # > 0 towards the swing foot's own side
    radius = jnp.maximum(leg_spread - margin, 0.0)
    gap = min_foot_gap + margin

    norm = jnp.sqrt(forward**2 + lateral**2)
    shrink = jnp.where(norm > radius, radius / jnp.maximum(norm, 1e-12), 1.0)
    disk = (forward * shrink, lateral * shrink)
    plane = (forward, jnp.maximum(lateral, gap))
    chord = jnp.sqrt(jnp.maximum(radius**2 - gap**2, 0.0))
    corner = (jnp.clip(forward, -chord, chord), jnp.full_like(forward, gap))
    disk_ok = disk[1] >= gap
    plane_ok = plane[0] ** 2 + plane[1] ** 2 <= radius**2
    f = jnp.where(disk_ok, disk[0], jnp.where(plane_ok, plane[0], corner[0]))
    lat = jnp.where(disk_ok, disk[1], jnp.where(plane_ok, plane[1], corner[1]))
    lat = side * lat
    return stance_center + jnp.stack([c * f - s * lat, s * f + c * lat])


__all__ = ["LEFT", "QUINTIC_PEAK_FACTOR", "RIGHT", "Strategy", "allowable_step", "damped_pinv", "project_allowable",
           "step_radii_for", "step_targets", "step_time", "swing_leg_jacobian"]
