"""Fall and control triggers (DESIGN 3.4).

The fall trigger ends the pre-fall controller (balance, or a gait): from then
on the joints are locked and the robot tips as a rigid body. The control
trigger waits until the tipping is steady (the capture point moves along a
line) before the planner commits to a strategy, or gives up waiting after a
time limit.
"""

from __future__ import annotations

import jax.numpy as jnp

from mjxfall.kernels.support import nearest_boundary_point

# Sample times are multiples of the control period in float32 (10 x 0.02 s is
# 0.19999999 s); a time limit counts as reached within this tolerance, s.
TIME_EPS = 1e-6


def _exit_direction(point, near):
    """Unit (2,) outward direction where ``point`` leaves the polygon: the nearest edge's outward normal, or,
    outside at a vertex, the direction from the vertex to the point (``near``: its ``BoundaryPoint``)."""
    off = point - near.point
    size = jnp.linalg.norm(off)
    toward = jnp.where(size > 1e-9, off / jnp.where(size > 1e-9, size, 1.0), near.outward_normal)
    return jnp.where(near.is_vertex & (near.signed_distance > 0), toward, near.outward_normal)


def _margin_at(capture_point, near, margin, lateral_margin, sole_yaws):
    """``directional_margin`` from the capture point's nearest boundary point ``near``."""
    heading = jnp.arctan2(jnp.sum(jnp.sin(sole_yaws)), jnp.sum(jnp.cos(sole_yaws)))
    lateral = jnp.stack([-jnp.sin(heading), jnp.cos(heading)])
    return margin + lateral_margin * jnp.abs(jnp.dot(_exit_direction(capture_point, near), lateral))


def directional_margin(capture_point, polygon, polygon_mask, margin, lateral_margin, sole_yaws):
    """The fall trigger's margin (m) where the capture point leaves the polygon: more for a sideways exit.

    ``margin + lateral_margin |u . y|``, with ``u`` the unit outward direction
    of the exit (the nearest boundary point's edge normal, or at a vertex the
    direction from it to the capture point) and ``y = (-sin h, cos h)`` the
    robot's lateral axis, ``h`` the mean of the sole yaws. Why sideways
    differs: with both feet down, a locked robot's legs and pelvis form a
    four-bar linkage in the frontal plane, so the joint PD gives and damps a
    sideways tip, where a lean over the toes or heels has nothing to absorb
    it (on the ASIMO-like robot, 60 of the 64 false alarms of the 0 m trigger
    on the paper grid are pushes 50 deg or more off the sagittal plane).

    Args:
      capture_point: (2,) m. polygon: (M, 2), polygon_mask: (M,) bool.
      margin, lateral_margin: m. sole_yaws: (F,) the soles' yaws, rad.

    Returns:
      scalar margin, m.
    """
    near = nearest_boundary_point(capture_point, polygon, polygon_mask)
    return _margin_at(capture_point, near, margin, lateral_margin, sole_yaws)


def fall_trigger(capture_point, polygon, polygon_mask, margin, trunk_inclination, inclination_limit,
                 lateral_margin=0.0, sole_yaws=None):
    """Whether the fall is inevitable enough to stop balancing.

    Args:
      capture_point: (2,) m.
      polygon: (M, 2) support polygon, m; polygon_mask: (M,) bool.
      margin: how far outside the polygon the capture point must be, m.
      trunk_inclination: trunk tilt from vertical, rad.
      inclination_limit: tilt past which the robot counts as falling, rad.
      lateral_margin, sole_yaws: with ``sole_yaws`` ((F,) rad), the margin
        grows by ``lateral_margin`` (m) for a sideways exit
        (``directional_margin``, from the same nearest boundary point).

    Returns:
      bool scalar.
    """
    near = nearest_boundary_point(capture_point, polygon, polygon_mask)
    if sole_yaws is not None:
        margin = _margin_at(capture_point, near, margin, lateral_margin, sole_yaws)
    return (near.signed_distance > margin) | (trunk_inclination > inclination_limit)


def collinearity_residual(points):
    """Largest perpendicular distance of points from their total-least-squares line.

    The line passes through the centroid along the principal axis of the
    points' scatter matrix; its 2x2 eigenproblem has a closed form.

    Args:
      points: (..., K, 2) m.

    Returns:
      (...,) m; 0 for K <= 2 or coincident points.
    """
    centred = points - jnp.mean(points, axis=-2, keepdims=True)
    sxx = jnp.sum(centred[..., 0] ** 2, axis=-1)
    syy = jnp.sum(centred[..., 1] ** 2, axis=-1)
    sxy = jnp.sum(centred[..., 0] * centred[..., 1], axis=-1)
    # Principal axis angle of the scatter: tan(2 phi) = 2 sxy / (sxx - syy).
    phi = 0.5 * jnp.arctan2(2.0 * sxy, jnp.where((sxx == syy) & (sxy == 0), 1.0, sxx - syy))
    normal = jnp.stack([-jnp.sin(phi), jnp.cos(phi)], axis=-1)
    return jnp.max(jnp.abs(jnp.sum(centred * normal[..., None, :], axis=-1)), axis=-1)


def control_trigger(recent_capture_points, time_since_fall_trigger, tolerance, time_limit):
    """Whether to plan now, and whether the fall is steady.

    Args:
      recent_capture_points: (K, 2) the last K capture points sampled at the
        control rate, oldest first, m.
      time_since_fall_trigger: s.
      tolerance: collinearity tolerance (largest residual), m.
      time_limit: plan at the latest this long after the fall trigger, s.

    Returns:
      (triggered, steady) bool scalars.
    """
    steady = collinearity_residual(recent_capture_points) < tolerance
    return steady | (time_since_fall_trigger >= time_limit - TIME_EPS), steady


def first_control_trigger(capture_points, sample_times, tolerance, time_limit, window):
    """First control-trigger sample along a capture point trajectory.

    Args:
      capture_points: (T, 2) capture points at the control rate from the fall
        trigger on, m.
      sample_times: (T,) their times since the fall trigger, s.
      tolerance, time_limit: as for ``control_trigger``.
      window: K, the number of recent capture points tested (static int).

    Returns:
      (index int32, steady bool): the first sample at which K samples are
      collinear or the time limit is reached (the last sample if neither).
    """
    count = capture_points.shape[0]
    starts = jnp.arange(count - window + 1)
    windows = capture_points[starts[:, None] + jnp.arange(window)[None, :]]
    residual = collinearity_residual(windows)
    end_index = starts + window - 1
    steady_at = jnp.zeros(count, bool).at[end_index].set(residual < tolerance)
    fire = steady_at | (sample_times >= time_limit - TIME_EPS)
    fire = fire.at[-1].set(True)
    index = jnp.argmax(fire).astype(jnp.int32)
    return index, steady_at[index]
