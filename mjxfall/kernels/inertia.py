"""Inertia shaping about the centre of pressure (DESIGN 3.7): pure array math.

A falling humanoid tips about a pivot P on its support polygon (the centre
of pressure). Its composite rigid body (CRB) inertia about P,

    I_P = sum_b [R_b I_b R_b^T + m_b (|r_b|^2 E - r_b r_b^T)],  r_b = c_b - P,

and its angular momentum about P, L = I_P w, fix the angular velocity
w = I_P^-1 L of the (locked) body, hence the direction it falls in: a
rotation about the horizontal axis z x u tips the CoM towards u. Inertia
shaping changes I_P with the joints so that w turns towards
w_d ~ z x u_d for a desired fall direction u_d.

Conventions:

* 6-vector form of a symmetric 3 x 3 inertia: ``[xx, yy, zz, xy, xz, yz]``,
  the order of MuJoCo's ``cinert`` / ``crb`` (``inertia_to_vec``).
* ``desired_inertia``: the I_d nearest I_P (minimum-norm correction of the
  6-vector) with ``I_d w_d = L``, kept positive definite. Two choices the
  spec leaves open are made here (see its docstring): the magnitude of w_d
  (the one that keeps the moment of inertia about w_d unchanged) and what to
  do when no positive definite I_d exists (w_d more than ``max_angle`` from
  L: w_d is turned towards L until it is not).
* ``shaping_velocity``: the damped least-squares joint velocities of
  ``d/dt I = k (I_d - I)`` (a first-order approach with gain k, 1/s: the
  spec's ``qdot = J_I# (I_d - I)`` read as a rate), with a fixed part of the
  rate already committed (the foot placement's ``J_FP qdot_FP``, the paper's
  eq. 8), joint limits held and the speed limits kept.

Every function is a pure function of one scenario (no vmap inside); batch
with ``jax.vmap`` outside. Gradients are finite at the edges (zero
momentum, a desired direction along L, a joint at its limit).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjxfall import _struct
from mjxfall.kernels.angles import safe_norm

#: Default gain k of ``dI/dt = k (I_d - I)``, 1/s. Slow on purpose: in MJX
#: fast shaping (k = 10 at the full joint speed limits) turned falls the
#: wrong way, its joint reaction torques outweighing the inertia change
#: (scripts/inertia_ablation.py, tests/test_shaping.py).
DEFAULT_SHAPING_GAIN = 3.0
#: Default damping of the inertia Jacobian's pseudo-inverse, kg m^2 (per rad).
DEFAULT_SHAPING_DAMPING = 0.05
#: Default largest angle between w_d and L, rad (a positive definite I_d with
#: I_d w_d = L exists only below pi/2).
DEFAULT_MAX_ANGLE = 1.2217304763960306  # 70 deg
#: Default floor of the Schur complement's eigenvalues, as a share of the
#: smallest eigenvalue of I_P (keeps I_d well inside the positive definite cone).
DEFAULT_PD_FLOOR = 0.05
#: Below this |L| (kg m^2/s) there is no fall to steer: I_d = I_P.
MIN_MOMENTUM = 1e-4

_IDX = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


def inertia_to_vec(inertia: jax.Array) -> jax.Array:
    """The 6 unique elements ``[xx, yy, zz, xy, xz, yz]`` of a symmetric (..., 3, 3) inertia."""
    inertia = jnp.asarray(inertia)
    return jnp.stack([inertia[..., i, j] for i, j in _IDX], axis=-1)


def vec_to_inertia(vec: jax.Array) -> jax.Array:
    """The symmetric (..., 3, 3) inertia of a 6-vector ``[xx, yy, zz, xy, xz, yz]``."""
    v = jnp.asarray(vec)
    xx, yy, zz, xy, xz, yz = (v[..., k] for k in range(6))
    return jnp.stack(
        [jnp.stack([xx, xy, xz], -1), jnp.stack([xy, yy, yz], -1), jnp.stack([xz, yz, zz], -1)], axis=-2
    )


def crb_inertia(xipos, ximat, mass, inertia, point) -> jax.Array:
    """CRB inertia (3, 3) about ``point`` of a set of rigid bodies, kg m^2, world frame.

    Args:
      xipos: (nb, 3) world body CoMs, m.
      ximat: (nb, 3, 3) (or (nb, 9)) world orientations of the bodies'
        principal inertia frames.
      mass: (nb,) kg.
      inertia: (nb, 3) principal moments, kg m^2 (MuJoCo's ``body_inertia``).
      point: (3,) world point P, m.

    Returns:
      sum_b [R_b diag(I_b) R_b^T + m_b (|r_b|^2 E - r_b r_b^T)], r_b = c_b - P.
    """
    xipos = jnp.asarray(xipos)
    rot = jnp.asarray(ximat).reshape(xipos.shape[0], 3, 3)
    mass = jnp.asarray(mass, xipos.dtype)
    inertia = jnp.asarray(inertia, xipos.dtype)
    r = xipos - jnp.asarray(point, xipos.dtype)
    local = jnp.einsum("bij,bj,bkj->ik", rot, inertia, rot)
    sq = jnp.sum(mass * jnp.sum(r * r, axis=-1))
    outer = jnp.einsum("b,bi,bj->ij", mass, r, r)
    return local + sq * jnp.eye(3, dtype=xipos.dtype) - outer


def parallel_axis(inertia_com, mass, com, point) -> jax.Array:
    """Steiner: the inertia (3, 3) about ``point`` of a body with ``inertia_com`` about its CoM ``com``."""
    d = jnp.asarray(com) - jnp.asarray(point)
    return jnp.asarray(inertia_com) + mass * (jnp.dot(d, d) * jnp.eye(3, dtype=d.dtype) - jnp.outer(d, d))


def fall_rotation_axis(direction) -> jax.Array:
    """Unit axis (3,) of the rotation that tips the CoM towards ``direction`` (rad): z x u."""
    direction = jnp.asarray(direction)
    return jnp.stack([-jnp.sin(direction), jnp.cos(direction), jnp.zeros_like(direction)])


def inertia_constraint_matrix(w) -> jax.Array:
    """A(w) (3, 6) with ``vec_to_inertia(i) @ w == A(w) @ i``."""
    wx, wy, wz = w[0], w[1], w[2]
    z = jnp.zeros_like(wx)
    return jnp.stack(
        [
            jnp.stack([wx, z, z, wy, wz, z]),
            jnp.stack([z, wy, z, wx, z, wz]),
            jnp.stack([z, z, wz, z, wx, wy]),
        ]
    )


@_struct.dataclass
class DesiredInertia:
    """The target of inertia shaping (one scenario).

    Attributes:
      inertia: (3, 3) I_d, symmetric positive definite, kg m^2.
      omega: (3,) w_d with ``inertia @ omega == momentum``, rad/s.
      axis: (3,) unit direction of w_d actually used (the requested
        ``z x u_d``, turned towards L by at most what ``max_angle`` needs).
      limited: bool, the requested axis was more than ``max_angle`` from L
        and was turned.
      active: bool, |L| >= ``MIN_MOMENTUM`` (otherwise I_d = I_P, omega = 0).
    """

    inertia: jax.Array
    omega: jax.Array
    axis: jax.Array
    limited: jax.Array
    active: jax.Array


def _orthonormal_frame(e1):
    """(3, 3) rotation whose first column is the unit vector ``e1``."""
    helper = jnp.where(jnp.abs(e1[2]) < 0.9, jnp.array([0.0, 0.0, 1.0], e1.dtype), jnp.array([1.0, 0.0, 0.0], e1.dtype))
    e2 = jnp.cross(helper, e1)
    e2 = e2 / safe_norm(e2)
    e3 = jnp.cross(e1, e2)
    return jnp.stack([e1, e2, e3], axis=1)


def _sym2_eig_clip(s, floor):
    """Clip the eigenvalues of a symmetric 2 x 2 matrix to >= floor (closed form, finite gradients)."""
    a, b, c = s[0, 0], s[0, 1], s[1, 1]
    mean = 0.5 * (a + c)
    half = 0.5 * (a - c)
    rad = jnp.sqrt(half * half + b * b + 1e-30)
    lam1, lam2 = mean + rad, mean - rad
    # Eigenvector of lam1: (cos t, sin t), t = 0.5 atan2(2b, a - c).
    t = 0.5 * jnp.arctan2(2.0 * b, a - c + 1e-30)
    v1 = jnp.stack([jnp.cos(t), jnp.sin(t)])
    v2 = jnp.stack([-jnp.sin(t), jnp.cos(t)])
    l1, l2 = jnp.maximum(lam1, floor), jnp.maximum(lam2, floor)
    clipped = l1 * jnp.outer(v1, v1) + l2 * jnp.outer(v2, v2)
    return jnp.where(lam2 >= floor, s, clipped)


def desired_inertia(
    inertia,
    momentum,
    desired_direction,
    max_angle=DEFAULT_MAX_ANGLE,
    pd_floor=DEFAULT_PD_FLOOR,
) -> DesiredInertia:
    """The desired inertia I_d of DESIGN 3.7 for a desired fall direction.

    1. Axis: ``a = z x u_d`` (``fall_rotation_axis``). A symmetric positive
       definite I_d with ``I_d w_d = L`` exists iff ``w_d . L > 0``; if ``a``
       is more than ``max_angle`` from L it is turned towards L (in their
       common plane) until it is ``max_angle`` away.
    2. Magnitude: ``w_d = s a`` with ``s = (a . L) / (a^T I_P a)``, which keeps
       the moment of inertia about the axis unchanged (``a^T I_d a = a^T I_P
       a``); the correction then only turns the principal axes.
    3. ``i_d = i + A^T (A A^T)^-1 (L - A i)``: the minimum-norm correction of
       the 6-vector ``i`` of I_P with ``A(w_d) i_d = L`` (``A A^T`` is invertible for
       any w != 0).
    4. Positive definiteness: in a frame whose first axis is ``a``, the
       constraint fixes I_d's first column ``(alpha, b)`` (``alpha = a^T I_P
       a > 0``); I_d is positive definite iff the Schur complement
       ``M - b b^T / alpha`` of its lower 2 x 2 block M is. Its eigenvalues are
       clipped to at least ``pd_floor`` times the smallest eigenvalue of I_P
       (only if needed), which changes M alone and keeps the constraint.

    Args:
      inertia: (3, 3) I_P, symmetric positive definite, kg m^2.
      momentum: (3,) L about the same point, kg m^2/s.
      desired_direction: u_d, rad (counter-clockwise from +x).
      max_angle: largest angle between w_d and L, rad, below pi/2.
      pd_floor: the eigenvalue floor of step 4, a share of I_P's smallest.

    Returns:
      DesiredInertia. Where |L| < ``MIN_MOMENTUM`` or the direction is not
      finite, I_d = I_P and w_d = 0 (``active`` False).
    """
    inertia = jnp.asarray(inertia)
    dtype = inertia.dtype
    inertia = 0.5 * (inertia + inertia.T)
    momentum = jnp.asarray(momentum, dtype)
    direction = jnp.asarray(desired_direction, dtype)
    finite = jnp.isfinite(direction) & jnp.all(jnp.isfinite(momentum)) & jnp.all(jnp.isfinite(inertia))
    direction = jnp.where(finite, direction, 0.0)
    l_norm = safe_norm(momentum)
    active = finite & (l_norm >= MIN_MOMENTUM)
    l_hat = jnp.where(active, momentum / jnp.where(active, l_norm, 1.0), jnp.array([0.0, 1.0, 0.0], dtype))

    # 1. The axis, turned towards L if needed.
    a = fall_rotation_axis(direction).astype(dtype)
    cos_a = jnp.dot(a, l_hat)
    perp = a - cos_a * l_hat
    perp_n = safe_norm(perp)
    # a along -L: any perpendicular direction will do; take one orthogonal to L.
    fallback = _orthonormal_frame(l_hat)[:, 1]
    perp_hat = jnp.where(perp_n > 1e-6, perp / jnp.where(perp_n > 1e-6, perp_n, 1.0), fallback)
    cos_max = jnp.cos(jnp.asarray(max_angle, dtype))
    limited = cos_a < cos_max
    turned = cos_max * l_hat + jnp.sin(jnp.asarray(max_angle, dtype)) * perp_hat
    axis = jnp.where(limited, turned, a)
    axis = axis / safe_norm(axis)

    # 2. The magnitude.
    alpha = axis @ inertia @ axis
    s = jnp.dot(axis, momentum) / alpha
    w = s * axis

    # 3. Minimum-norm correction of the 6-vector.
    i_vec = inertia_to_vec(inertia)
    amat = inertia_constraint_matrix(w)
    gram = amat @ amat.T  # |w|^2 E plus the off-diagonal w_i w_j: invertible for w != 0
    gram = jnp.where(active, gram, jnp.eye(3, dtype=dtype))
    resid = momentum - amat @ i_vec
    i_d = i_vec + amat.T @ jnp.linalg.solve(gram, resid)
    corrected = vec_to_inertia(i_d)

    # 4. Positive definiteness through the Schur complement in the axis frame.
    frame = _orthonormal_frame(axis)
    local = frame.T @ corrected @ frame
    alpha_l = local[0, 0]
    b = local[1:, 0]
    block = local[1:, 1:]
    schur = block - jnp.outer(b, b) / alpha_l
    lam_min = jnp.linalg.eigvalsh(inertia)[0]
    floor = jnp.asarray(pd_floor, dtype) * lam_min
    schur = _sym2_eig_clip(schur, floor)
    local = local.at[1:, 1:].set(schur + jnp.outer(b, b) / alpha_l)
    fixed = frame @ local @ frame.T
    fixed = 0.5 * (fixed + fixed.T)

    return DesiredInertia(
        inertia=jnp.where(active, fixed, inertia),
        omega=jnp.where(active, w, 0.0),
        axis=axis,
        limited=active & limited,
        active=active,
    )


def _hold_limits(qd, q, joint_range, dt, margin):
    """Zero speeds that push a joint past its range; shorten those that would overshoot in ``dt``."""
    lo, hi = joint_range[:, 0], joint_range[:, 1]
    blocked = ((q <= lo + margin) & (qd < 0.0)) | ((q >= hi - margin) & (qd > 0.0))
    qd = jnp.where(blocked, 0.0, qd)
    room_hi = jnp.maximum(hi - q, 0.0) / dt
    room_lo = jnp.minimum(lo - q, 0.0) / dt
    return jnp.clip(qd, room_lo, room_hi), blocked


def shaping_velocity(
    jacobian,
    error,
    joints,
    q,
    joint_range,
    velocity_limit,
    dt,
    committed_rate=None,
    gain=DEFAULT_SHAPING_GAIN,
    damping=DEFAULT_SHAPING_DAMPING,
    limit_margin=1e-3,
) -> jax.Array:
    """Inertia shaping joint velocities (n,), rad/s: ``J_S# (k (I_d - I) - committed)``.

    Whole-body shaping (``joints`` all True, no committed rate) is
    ``qdot = J_I# k (I_d - I)``; partial shaping (``joints`` = those the foot
    placement leaves alone, ``committed_rate = J_FP qdot_FP``) is the paper's
    eq. 8, ``qdot_PIS = J_PIS# (k (I_d - I) - J_FP qdot_FP)``.

    Joint limits are held: a first damped least-squares solve over the
    allowed joints; joints at a limit (within ``limit_margin``) that it
    pushes outwards are taken out and the rest solved again; then speeds are
    shortened so that ``q + dt qdot`` stays in range, and all scaled down
    together (direction kept) to the speed limits.

    Args:
      jacobian: (6, n) d(inertia 6-vector)/dq, kg m^2/rad.
      error: (6,) ``vec(I_d) - vec(I)``, kg m^2.
      joints: (n,) bool, the joints shaping may move.
      q: (n,) current joint angles (or PD targets) the limits apply to, rad.
      joint_range: (n, 2) rad (+-inf where unlimited).
      velocity_limit: (n,) rad/s.
      dt: s, the control step the speeds are held for.
      committed_rate: (6,) rate of change of the inertia 6-vector already
        commanded by other joints, kg m^2/s; None = 0.
      gain: k, 1/s. damping: lambda, kg m^2.
      limit_margin: rad.

    Returns:
      (n,) rad/s, zero outside ``joints`` and wherever an input is not finite.
    """
    jac = jnp.asarray(jacobian)
    dtype = jac.dtype
    q = jnp.asarray(q, dtype)
    joint_range = jnp.asarray(joint_range, dtype)
    rate = jnp.asarray(gain, dtype) * jnp.asarray(error, dtype)
    if committed_rate is not None:
        rate = rate - jnp.asarray(committed_rate, dtype)
    lam2 = jnp.asarray(damping, dtype) ** 2
    eye = jnp.eye(6, dtype=dtype)

    def solve(mask):
        jm = jac * mask.astype(dtype)[None, :]
        return jm.T @ jnp.linalg.solve(jm @ jm.T + lam2 * eye, rate)

    allowed = jnp.asarray(joints, bool)
    qd = solve(allowed)
    _, blocked = _hold_limits(qd, q, joint_range, dt, limit_margin)
    allowed = allowed & ~blocked
    qd = solve(allowed)
    qd, _ = _hold_limits(qd, q, joint_range, dt, limit_margin)
    qd = jnp.where(allowed, qd, 0.0)
    limits = jnp.asarray(velocity_limit, dtype)
    ratio = jnp.max(jnp.abs(qd) / limits)
    qd = qd / jnp.maximum(ratio, 1.0)
    ok = jnp.all(jnp.isfinite(qd))
    return jnp.where(ok, qd, 0.0)


__all__ = [
    "DEFAULT_MAX_ANGLE",
    "DEFAULT_PD_FLOOR",
    "DEFAULT_SHAPING_DAMPING",
    "DEFAULT_SHAPING_GAIN",
    "DesiredInertia",
    "crb_inertia",
    "desired_inertia",
    "fall_rotation_axis",
    "inertia_constraint_matrix",
    "inertia_to_vec",
    "parallel_axis",
    "shaping_velocity",
    "vec_to_inertia",
]
