"""Top-down scene pictures in the style of the paper's Figure 1.

Drawing is host-side: inputs are NumPy arrays (or JAX arrays, converted).
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import patches  # noqa: E402

_SAFE = "#2e9e44"
_OBJECT = "#8c5a3c"
_GROWN = "#c0392b"


def draw_topdown(ax, objects, names, robot_radius, reach, regions, *, view_radius=None):
    """Objects, grown objects, robot circle, reach circle and safe cones.

    Args:
      ax: a matplotlib Axes (Cartesian).
      objects: (N, 3) rows [x, y, r], m.
      names: N labels (may be empty strings).
      robot_radius: m. reach: m, radius of the counting circle.
      regions: a SafeRegions (start, width, valid), rad.
      view_radius: half-size of the view, m (default from the objects).
    """
    objects = np.asarray(objects, dtype=float).reshape(-1, 3)
    start, width, valid = (np.asarray(a) for a in (regions.start, regions.width, regions.valid))
    extent = max([reach * 0.75] + [np.hypot(x, y) + r + robot_radius for x, y, r in objects])
    view_radius = view_radius or 1.15 * extent
    cone_radius = view_radius * 1.5
    for s, w in zip(start[valid], width[valid]):
        ax.add_patch(
            patches.Wedge((0, 0), cone_radius, np.degrees(s), np.degrees(s + w), color=_SAFE, alpha=0.15, lw=0)
        )
        for edge in (s, s + w):
            ax.plot([0, cone_radius * np.cos(edge)], [0, cone_radius * np.sin(edge)], color=_SAFE, lw=0.8, alpha=0.6)
    ax.add_patch(patches.Circle((0, 0), reach, fill=False, ls=":", color="0.5", lw=1))
    ax.text(reach / np.sqrt(2), -reach / np.sqrt(2), "reach", color="0.45", fontsize=7, ha="left", va="top")
    for (x, y, r), name in zip(objects, names):
        ax.add_patch(patches.Circle((x, y), r + robot_radius, fill=False, ls="--", color=_GROWN, lw=1))
        ax.add_patch(patches.Circle((x, y), r, color=_OBJECT, alpha=0.85))
        if name:
            ax.text(x, y, name, ha="center", va="center", fontsize=7, color="white")
    ax.add_patch(patches.Circle((0, 0), robot_radius, fill=False, color="0.2", lw=1.2))
    ax.plot([0], [0], "k+", ms=8)
    ax.annotate("", xy=(robot_radius, 0), xytext=(0, 0), arrowprops=dict(arrowstyle="->", color="0.2"))
    ax.set_xlim(-view_radius, view_radius)
    ax.set_ylim(-view_radius, view_radius)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, robot forward)")
    ax.set_ylabel("y (m, robot left)")
    ax.grid(alpha=0.2)


def draw_score_polar(ax, theta, scores, regions):
    """Score around the circle on a polar Axes; safe regions shaded; s = 1 marked.

    Args:
      ax: a matplotlib polar Axes.
      theta: (K,) directions, rad. scores: (K,) their scores.
      regions: SafeRegions.
    """
    theta = np.asarray(theta, dtype=float)
    scores = np.asarray(scores, dtype=float)
    finite = np.where(np.isfinite(scores), scores, np.nan)
    top = max(2.0, float(np.nanmax(finite)) if np.any(np.isfinite(finite)) else 2.0)
    start, width, valid = (np.asarray(a) for a in (regions.start, regions.width, regions.valid))
    for s, w in zip(start[valid], width[valid]):
        arc = np.linspace(s, s + w, 64)
        ax.fill_between(arc, 0, top, color=_SAFE, alpha=0.15, lw=0)
    ax.plot(theta, finite, color="k", lw=1.3, label="score s")
    ax.plot(np.linspace(0, 2 * np.pi, 256), np.ones(256), color=_GROWN, ls="--", lw=1, label="s = 1")
    ax.set_ylim(0, top)
    ax.set_title("fall direction score (lower is safer)", fontsize=9)
    ax.legend(loc="lower left", bbox_to_anchor=(-0.15, -0.15), fontsize=7)


def scene_figure(objects, names, robot_radius, reach, regions, theta, scores, title):
    """A two-panel figure: the top-down scene and the polar score."""
    fig = plt.figure(figsize=(10.5, 5.0))
    ax_map = fig.add_subplot(1, 2, 1)
    ax_polar = fig.add_subplot(1, 2, 2, projection="polar")
    draw_topdown(ax_map, objects, names, robot_radius, reach, regions)
    ax_map.set_title(title, fontsize=10)
    draw_score_polar(ax_polar, theta, scores, regions)
    fig.tight_layout()
    return fig


def save_figure(fig, path) -> None:
    """Save a figure as PNG atomically and close it."""
    from mjxfall._io import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=130, format="png")
    plt.close(fig)
