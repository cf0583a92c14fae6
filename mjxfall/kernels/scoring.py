"""Fall direction scores (DESIGN 3.2, our reconstruction of the paper's eqs. 2-4).

Lower is safer. For a direction theta and the region j* that contains it (or
else the region nearest to it):

  s1 = 1 - D_j* / D_max inside a region, 1 outside   (prefer wide regions)
  s2 = d(theta, b_j*) / (D_j* / 2)                    (prefer the bisector)
  s  = w1 * s1 + w2 * s2,  w2 = 1 - w1

so s <= 1 exactly inside a safe region (for w1 < 1), s = 0 only on the
bisector of the widest region, s = 0 everywhere when the whole circle is
free and s = +inf when no region exists.
"""

from __future__ import annotations

import jax.numpy as jnp

from mjxfall.kernels.angles import TWO_PI, angular_distance, mod_2pi, wrap_angle
from mjxfall.kernels.geometry import ANGLE_EPS, SafeRegions

# Two regions closer than this (rad) to theta count as equally near (tie rule).
_TIE_EPS = 1e-6


def _region_of(theta, regions: SafeRegions):
    """Index of the region containing theta, else of the nearest one.

    Nearness is the angular distance to a region's nearer edge; ties go to
    the wider region, then to the lower index.

    Args:
      theta: directions, rad, any shape S.
      regions: SafeRegions of size N.

    Returns:
      (index int32 of shape S, inside bool of shape S).
    """
    offset = mod_2pi(theta[..., None] - regions.start)
    inside = regions.valid & (offset <= regions.width)
    edge_distance = jnp.minimum(offset - regions.width, TWO_PI - offset)
    distance = jnp.where(inside, 0.0, edge_distance)
    distance = jnp.where(regions.valid, distance, jnp.inf)
    nearest = jnp.min(distance, axis=-1, keepdims=True)
    tied = regions.valid & (distance <= nearest + _TIE_EPS)
    index = jnp.argmax(jnp.where(tied, regions.width, -1.0), axis=-1)
    return index, jnp.any(inside, axis=-1)


def nearest_region(theta, regions: SafeRegions):
    """Index (int32, shape of theta) of the region containing ``theta``, else of the nearest one (ties to the wider)."""
    theta = jnp.asarray(theta, dtype=jnp.result_type(theta, regions.start))
    return _region_of(theta, regions)[0]


def score_directions(theta, regions: SafeRegions, w1=0.5):
    """Score fall directions against safe regions; lower is safer.

    Args:
      theta: directions, rad, any shape.
      regions: SafeRegions of one scene (unbatched; vmap for many scenes).
      w1: weight of the width term s1, in [0, 1); w2 = 1 - w1.

    Returns:
      Scores with the shape of theta: <= 1 inside a safe region, > 1
      outside, 0 everywhere if the whole circle is free, +inf if no region.
    """
    theta = jnp.asarray(theta, dtype=jnp.result_type(theta, regions.start))
    index, inside = _region_of(theta, regions)
    width = regions.width[index]
    widest = jnp.max(jnp.where(regions.valid, regions.width, 0.0))
    s1 = jnp.where(inside, 1.0 - width / jnp.where(widest > 0, widest, 1.0), 1.0)
    s2 = angular_distance(theta, regions.bisector[index]) / (0.5 * jnp.maximum(width, ANGLE_EPS))
    score = w1 * s1 + (1.0 - w1) * s2
    score = jnp.where(width >= TWO_PI - ANGLE_EPS, 0.0, score)
    return jnp.where(jnp.any(regions.valid), score, jnp.inf).astype(theta.dtype)


def nearest_safe_bisector(theta, regions: SafeRegions):
    """Direction to steer a fall towards: the bisector of theta's region.

    The region is the one containing theta, else the nearest (ties to the
    wider). When the whole circle is free, or when no region exists, there is
    nothing to steer towards and theta itself is returned.

    Args:
      theta: directions, rad, any shape.
      regions: SafeRegions of one scene.

    Returns:
      Angles wrapped to [-pi, pi), shape of theta.
    """
    theta = jnp.asarray(theta, dtype=jnp.result_type(theta, regions.start))
    index, _ = _region_of(theta, regions)
    keep = (regions.width[index] >= TWO_PI - ANGLE_EPS) | ~jnp.any(regions.valid)
    return wrap_angle(jnp.where(keep, theta, regions.bisector[index])).astype(theta.dtype)


def unsafe_depth(theta, regions: SafeRegions):
    """How far ``theta`` lies inside a blocked arc: its angular distance to the nearest safe region, rad.

    0 inside a safe region, +inf where no region exists. A fall direction
    known only to a few degrees is surely unsafe only when this exceeds that
    uncertainty.

    Args:
      theta: directions, rad, any shape.
      regions: SafeRegions of one scene.

    Returns:
      rad, the shape of theta.
    """
    theta = jnp.asarray(theta, dtype=jnp.result_type(theta, regions.start))
    index, inside = _region_of(theta, regions)
    depth = angular_distance(theta, regions.bisector[index]) - 0.5 * regions.width[index]
    depth = jnp.where(inside, 0.0, jnp.maximum(depth, 0.0))
    return jnp.where(jnp.any(regions.valid), depth, jnp.inf).astype(theta.dtype)


def worst_score_on_arc(theta, target, regions: SafeRegions, w1=0.5, n_samples: int = 33):
    """The highest score on the shorter arc from ``theta`` to ``target``, both ends included.

    Steering a fall from ``theta`` towards ``target`` sweeps it through
    every direction in between; a steer is harmless only if none of them is
    less safe than where the fall already goes. The arc is sampled at
    ``n_samples`` evenly spaced directions (about 6 deg apart for a half
    turn), finer than the narrowest blocked arc a grown object of the
    bundled scenes makes.

    Args:
      theta, target: directions, rad, one shape S (broadcastable).
      regions: SafeRegions of one scene.
      w1: the score weight.
      n_samples: directions sampled on the arc (>= 2).

    Returns:
      Scores of shape S (+inf where no region exists).
    """
    theta = jnp.asarray(theta, dtype=jnp.result_type(theta, regions.start))
    turn = wrap_angle(jnp.asarray(target, theta.dtype) - theta)
    fractions = jnp.linspace(0.0, 1.0, n_samples, dtype=theta.dtype)
    arc = theta[..., None] + turn[..., None] * fractions
    return jnp.max(score_directions(arc, regions, w1), axis=-1)


def worst_score_within(theta, margin, regions: SafeRegions, w1=0.5, n_samples: int = 2):
    """The highest score within ``margin`` of ``theta``: a prediction's score over its error cone.

    A fall predicted to within +-margin is safe only if every direction in
    that cone is: a prediction near the edge of a safe region is as likely
    unsafe as safe. The cone's safety is decided exactly: where it does not
    lie inside one safe region (a narrow blocked arc included), the result
    is above 1. Inside one region the score grows with the distance from the
    region's bisector, so it is largest at one of the cone's two ends, and
    those two samples (the default) give the exact value; more samples only
    raise the value where the cone leaves its region, which is above 1
    already. With ``margin`` 0 it is ``score_directions`` of ``theta``.

    Args:
      theta: directions, rad, shape S.
      margin: half-width of the cone, rad, in [0, pi/2], broadcastable to S.
      regions: SafeRegions of one scene.
      w1: the score weight.
      n_samples: directions sampled across the cone, its ends included (>= 2).

    Returns:
      Scores of shape S (+inf where no region exists).
    """
    theta = jnp.asarray(theta, dtype=jnp.result_type(theta, regions.start))
    margin = jnp.broadcast_to(jnp.asarray(margin, theta.dtype), theta.shape)
    sampled = worst_score_on_arc(theta - margin, theta + margin, regions, w1, n_samples)
    offset = mod_2pi(theta[..., None] - margin[..., None] - regions.start)
    contained = jnp.any(regions.valid & (offset + 2.0 * margin[..., None] <= regions.width), axis=-1)
    whole_circle = jnp.any(regions.valid & (regions.width >= TWO_PI - ANGLE_EPS))
    leaves = ~contained & ~whole_circle
    return jnp.where(leaves, jnp.maximum(sampled, jnp.nextafter(jnp.ones((), theta.dtype), 2)), sampled)


def bisector_surrogate(theta, regions: SafeRegions):
    """A smooth distance from ``theta`` to the bisector b of its region: 1 - cos(theta - b).

    The region is the one containing theta, else the nearest (as
    ``nearest_safe_bisector``), and the choice carries no gradient. Unlike
    the score it is smooth at the bisector and finite where the score is
    infinite or flat, so a gradient step on it turns a fall towards the
    middle of the nearest safe region (``kernels.refine``).

    Args:
      theta: directions, rad, any shape.
      regions: SafeRegions of one scene.

    Returns:
      Values in [0, 2], the shape of theta.
    """
    theta = jnp.asarray(theta, dtype=jnp.result_type(theta, regions.start))
    index, _ = _region_of(theta, regions)
    return 1.0 - jnp.cos(theta - regions.bisector[index])


def clip_to_region(theta, index, regions: SafeRegions, margin=1e-3):
    """The direction of region ``index`` (its ends drawn in by ``margin``, rad) nearest ``theta``, rad in [0, 2 pi)."""
    start, width = regions.start[index], regions.width[index]
    inner = jnp.maximum(width - 2 * margin, 0.0)
    offset = mod_2pi(jnp.asarray(theta) - start - margin)
    past_end = offset - inner
    clipped = jnp.where(offset <= inner, offset, jnp.where(past_end < TWO_PI - offset, inner, 0.0))
    return mod_2pi(start + margin + clipped)
