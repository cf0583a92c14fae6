"""Small angle and norm helpers with safe gradients.

Every kernel measures directions counter-clockwise from +x in radians. These
helpers keep gradients finite where the textbook formula has a kink or a
0/0 (a zero vector, an exact multiple of 2*pi).
"""

from __future__ import annotations

import jax.numpy as jnp

TWO_PI = 2.0 * jnp.pi


def wrap_angle(angle):
    """Wrap angles to [-pi, pi). Any shape; gradient 1 almost everywhere."""
    return mod_2pi(angle + jnp.pi) - jnp.pi


def mod_2pi(angle):
    """Angles modulo 2*pi in [0, 2*pi), exactly.

    ``jnp.mod`` of a tiny negative float rounds up to 2*pi itself in float32;
    folding that case back keeps the result inside the half-open interval.
    """
    two_pi = jnp.asarray(TWO_PI, dtype=jnp.result_type(angle, float))
    out = jnp.mod(angle, two_pi)
    return jnp.where(out >= two_pi, out - two_pi, out)


def angular_distance(a, b):
    """|wrap(a - b)| in [0, pi]: the shorter way round from b to a."""
    return jnp.abs(wrap_angle(a - b))


def safe_norm(x, axis=-1, eps=1e-12):
    """Euclidean norm with gradient 0 (not NaN) at the zero vector."""
    sq = jnp.sum(x * x, axis=axis)
    nonzero = sq > eps * eps
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, sq, 1.0)), 0.0)


def safe_atan2(y, x, eps=1e-12):
    """atan2 that returns 0 with zero gradient at the origin instead of NaN."""
    at_origin = (jnp.abs(x) <= eps) & (jnp.abs(y) <= eps)
    return jnp.where(at_origin, 0.0, jnp.arctan2(jnp.where(at_origin, 0.0, y), jnp.where(at_origin, 1.0, x)))
