"""Plain NumPy references of the spec's formulas, written independently of the kernels."""

from __future__ import annotations

import numpy as np

TWO_PI = 2 * np.pi


def blocked_arcs(objects, robot_radius, robot_height, reach_factor=1.5):
    """List of (centre, half_width) for counted objects, straight from DESIGN 3.1."""
    arcs = []
    for x, y, r in np.asarray(objects, dtype=float).reshape(-1, 3):
        if r <= 0:
            continue
        grown = r + robot_radius
        d = np.hypot(x, y)
        if d - grown > reach_factor * robot_height:
            continue
        half = np.pi / 2 if d <= grown else np.arcsin(min(1.0, grown / d))
        arcs.append((np.arctan2(y, x) % TWO_PI, half))
    return arcs


def safe_regions(objects, robot_radius, robot_height, reach_factor=1.5):
    """Safe regions as a sorted list of (start, width) by a sweep over merged intervals."""
    arcs = blocked_arcs(objects, robot_radius, robot_height, reach_factor)
    if not arcs:
        return [(0.0, TWO_PI)]
    intervals = []
    for centre, half in arcs:
        a = (centre - half) % TWO_PI
        b = a + 2 * half
        if b > TWO_PI:
            intervals += [(a, TWO_PI), (0.0, b - TWO_PI)]
        else:
            intervals.append((a, b))
    intervals.sort()
    merged = [list(intervals[0])]
    for a, b in intervals[1:]:
        if a <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    gaps = []
    for (a0, b0), (a1, b1) in zip(merged, merged[1:]):
        gaps.append((b0, a1 - b0))
    wrap_gap = merged[0][0] + TWO_PI - merged[-1][1]
    if wrap_gap > 0:
        gaps.append((merged[-1][1] % TWO_PI, wrap_gap))
    gaps = [(s % TWO_PI, w) for s, w in gaps if w > 1e-9]
    # A gap split at 0 by the interval bookkeeping is one region.
    return sorted(gaps)


def wrap(a):
    return (np.asarray(a) + np.pi) % TWO_PI - np.pi


def scores(theta, regions, w1=0.5):
    """Scores of directions from DESIGN 3.2, for regions given as (start, width) pairs."""
    theta = np.asarray(theta, dtype=float)
    if not regions:
        return np.full(theta.shape, np.inf)
    start = np.array([s for s, _ in regions])
    width = np.array([w for _, w in regions])
    flat = theta.reshape(-1, 1)
    offset = (flat - start) % TWO_PI
    inside = offset <= width
    dist = np.where(inside, 0.0, np.minimum(offset - width, TWO_PI - offset))
    # Nearest region, ties (exactly equal distance) to the wider: lexicographic (dist, -width).
    order = np.lexsort((-np.broadcast_to(width, dist.shape), dist), axis=1)[:, 0]
    rows = np.arange(len(flat))
    w = width[order]
    s1 = np.where(inside[rows, order], 1 - w / width.max(), 1.0)
    s2 = np.abs(wrap(flat[:, 0] - (start[order] + w / 2))) / (w / 2)
    out = np.where(w >= TWO_PI - 1e-9, 0.0, w1 * s1 + (1 - w1) * s2)
    return out.reshape(theta.shape)


def chosen_candidate(score, steady, unavoidable):
    """The candidate the decision procedure picks (DESIGN 3.6) from one push's (C,) scores.

    Candidate 0 is No Action, 1 and 2 the lifts, the rest steps: No Action when
    the fall is unavoidable or steady and already safe; else the best safe lift
    of a steady fall; else the lowest score. Safe is <= 1 (over the error cone)
    where some candidate scores that; where none does, the scores are 1 + the
    directions' own, and safe is <= 2 (``planner.candidate_scores``).
    """
    score = np.asarray(score)
    bound = 1.0 if score.min() <= 1 else 2.0
    if unavoidable or (steady and score[0] <= bound):
        return 0
    if steady and score[1:3].min() <= bound:
        return 1 + int(np.argmin(score[1:3]))
    return int(np.argmin(score))
