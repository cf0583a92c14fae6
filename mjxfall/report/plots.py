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


def draw_topdown(ax, objects, names, robot_radius, reach, regions, *, view_radius=None, origin=(0.0, 0.0)):
    """Objects, grown objects, robot circle, reach circle and safe cones.

    Args:
      ax: a matplotlib Axes (Cartesian).
      objects: (N, 3) rows [x, y, r], m.
      names: N labels (may be empty strings).
      robot_radius: m. reach: m, radius of the counting circle.
      regions: a SafeRegions (start, width, valid), rad, about ``origin``.
      view_radius: half-size of the view, m (default from the objects).
      origin: (2,) the CoM ground projection the regions are measured from, m.
    """
    ox, oy = (float(v) for v in origin)
    objects = np.asarray(objects, dtype=float).reshape(-1, 3)
    start, width, valid = (np.asarray(a) for a in (regions.start, regions.width, regions.valid))
    extent = max([reach * 0.75] + [np.hypot(x, y) + r + robot_radius for x, y, r in objects])
    view_radius = view_radius or 1.15 * extent
    cone_radius = view_radius * 1.5
    for s, w in zip(start[valid], width[valid]):
        ax.add_patch(
            patches.Wedge((ox, oy), cone_radius, np.degrees(s), np.degrees(s + w), color=_SAFE, alpha=0.15, lw=0)
        )
        for edge in (s, s + w):
            ax.plot(
                [ox, ox + cone_radius * np.cos(edge)], [oy, oy + cone_radius * np.sin(edge)], color=_SAFE, lw=0.8, alpha=0.6
            )
    ax.add_patch(patches.Circle((ox, oy), reach, fill=False, ls=":", color="0.5", lw=1))
    ax.text(ox + reach / np.sqrt(2), oy - reach / np.sqrt(2), "reach", color="0.45", fontsize=7, ha="left", va="top")
    for (x, y, r), name in zip(objects, names):
        ax.add_patch(patches.Circle((x, y), r + robot_radius, fill=False, ls="--", color=_GROWN, lw=1))
        ax.add_patch(patches.Circle((x, y), r, color=_OBJECT, alpha=0.85))
        if name:
            ax.text(x, y, name, ha="center", va="center", fontsize=7, color="white")
    ax.add_patch(patches.Circle((ox, oy), robot_radius, fill=False, color="0.2", lw=1.2))
    ax.plot([ox], [oy], "k+", ms=8)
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


def draw_plan(ax, plan, state, path, sole_half_extents, view_radius, *, labels):
    """Candidates, chosen strategy, desired direction, step targets and CoM path over a top-down view.

    Args:
      ax: the Axes already holding ``draw_topdown``.
      plan: a host (NumPy) Plan of one push. state: its RobotState (host).
      path: (T, 3) predicted CoM path of the chosen candidate, m.
      sole_half_extents: (2, 2) m. view_radius: m.
      labels: strategy labels indexed by Strategy value.

    Returns:
      The ScalarMappable of the score colours (for a colour bar).
    """
    cmap = plt.get_cmap("RdYlGn_r")
    norm = matplotlib.colors.Normalize(vmin=0.0, vmax=2.0)
    cands = plan.candidates
    origin = np.asarray(state.com_pos[:2], float)
    ray = 0.92 * view_radius
    for k in np.flatnonzero(cands.valid):
        colour = cmap(norm(min(float(cands.score[k]), 2.0)))
        d = float(cands.direction[k])
        falls = bool(cands.falls[k])
        if falls:  # a candidate that catches the fall has no fall direction to draw
            ax.plot(
                [origin[0], origin[0] + ray * np.cos(d)], [origin[1], origin[1] + ray * np.sin(d)],
                color=colour, lw=0.9, alpha=0.8, zorder=3,
            )
        if np.all(np.isfinite(cands.target[k])):
            style = dict(marker="o", ms=4, color=colour, mec="0.3", mew=0.4) if falls else dict(
                marker="o", ms=6, mfc="none", mec="#1f5fbf", mew=1.2
            )
            ax.plot(*cands.target[k], ls="none", zorder=4, **style)
    if np.any(cands.valid & ~cands.falls & np.all(np.isfinite(cands.target), axis=-1)):
        ax.plot([], [], ls="none", marker="o", ms=6, mfc="none", mec="#1f5fbf", mew=1.2, label="step that catches the fall")
    for foot in range(2):
        corners = _rectangle(state.sole_centers[foot], state.sole_yaws[foot], sole_half_extents[foot])
        ax.add_patch(patches.Polygon(corners, closed=True, fill=True, color="0.35", alpha=0.6, zorder=4))
    chosen = int(plan.chosen)
    d = float(plan.predicted_direction)
    if bool(cands.falls[chosen]):
        ax.annotate(
            "", xy=(origin[0] + ray * np.cos(d), origin[1] + ray * np.sin(d)), xytext=tuple(origin),
            arrowprops=dict(arrowstyle="-|>", color="k", lw=2.2), zorder=6,
        )
        ax.text(
            origin[0] + 1.02 * ray * np.cos(d), origin[1] + 1.02 * ray * np.sin(d),
            labels[int(plan.strategy)], fontsize=8, weight="bold", ha="center", va="center", zorder=7,
        )
    if bool(plan.partial_shaping):
        dd = float(plan.desired_direction)
        ax.annotate(
            "", xy=(origin[0] + ray * np.cos(dd), origin[1] + ray * np.sin(dd)), xytext=tuple(origin),
            arrowprops=dict(arrowstyle="-|>", color="#1f5fbf", lw=1.8, ls="--"), zorder=6,
        )
        ax.text(
            origin[0] + 1.05 * ray * np.cos(dd), origin[1] + 1.05 * ray * np.sin(dd), "desired",
            color="#1f5fbf", fontsize=7, ha="center", va="center",
        )
    if np.all(np.isfinite(plan.step_target)):
        ax.plot(*plan.step_target, "*", ms=13, color="k", mec="w", zorder=8)
    path = np.asarray(path, float)
    ax.plot(path[:, 0], path[:, 1], color="#6a1b9a", lw=2.0, zorder=5, label="predicted CoM path")
    caught = "" if bool(cands.falls[chosen]) else ", catches the fall"
    ax.plot([], [], color="k", lw=2.2, label=f"chosen: {labels[int(plan.strategy)]} (candidate {chosen}{caught})")
    ax.legend(loc="upper left", fontsize=7)
    return matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)


def _rectangle(center, yaw, half):
    signs = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)
    local = signs * np.asarray(half, float)
    c, s = np.cos(float(yaw)), np.sin(float(yaw))
    return np.asarray(center, float) + local @ np.array([[c, s], [-s, c]])


def plan_figure(objects, names, robot_radius, reach, plan, state, path, sole_half_extents, title, labels, w1=0.5):
    """Figure 1 of the paper for one push: the scene with every candidate, and the polar scores."""
    fig = plt.figure(figsize=(11.5, 5.4))
    ax_map = fig.add_subplot(1, 2, 1)
    ax_polar = fig.add_subplot(1, 2, 2, projection="polar")
    origin = np.asarray(state.com_pos[:2], float)
    objects = np.asarray(objects, float).reshape(-1, 3)
    extent = max([reach * 0.75] + [np.hypot(x - origin[0], y - origin[1]) + r + robot_radius for x, y, r in objects])
    view = 1.15 * extent
    draw_topdown(ax_map, objects, names, robot_radius, reach, plan.regions, view_radius=view, origin=origin)
    ax_map.set_xlim(origin[0] - view, origin[0] + view)
    ax_map.set_ylim(origin[1] - view, origin[1] + view)
    mappable = draw_plan(ax_map, plan, state, path, sole_half_extents, view, labels=labels)
    fig.colorbar(mappable, ax=ax_map, fraction=0.04, pad=0.02, label="candidate score (lower is safer)")
    ax_map.set_title(title, fontsize=10)
    cands = plan.candidates
    theta = np.linspace(0.0, 2 * np.pi, 721)
    from mjxfall.kernels.scoring import score_directions

    scores = np.asarray(score_directions(theta, plan.regions, w1))
    draw_score_polar(ax_polar, theta, scores, plan.regions)
    valid = np.asarray(cands.valid, bool) & np.asarray(cands.falls, bool)
    top = ax_polar.get_ylim()[1]
    shown = np.minimum(np.where(np.isfinite(cands.score), cands.score, top), top)
    ax_polar.scatter(
        np.asarray(cands.direction)[valid], shown[valid], c=np.minimum(cands.score[valid], 2.0),
        cmap="RdYlGn_r", vmin=0, vmax=2, s=18, edgecolors="0.2", linewidths=0.4, zorder=5,
    )
    if bool(cands.falls[int(plan.chosen)]):
        ax_polar.scatter(
            [float(plan.predicted_direction)], [min(float(plan.predicted_score), top)], marker="*", s=160, color="k",
            zorder=6,
        )
    fig.tight_layout()
    return fig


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


# --------------------------------------------------------------------------
# Sweep maps (the report): angle = push direction, radius = push force.

#: Colours of the outcome classes of the polar maps (mjxfall.report.build.outcome_class and predicted_class).
#: Each class has its own colour: a hit (whatever the status) red, delayed amber, caught teal.
OUTCOME_COLOURS = {
    "hit": "#c0392b",
    "diverged": "#111111",
    "delayed": "#f39c12",
    "caught": "#138d90",
    "no fall": "#a9bfd6",
    "unavoidable": "#7b3f9e",
    "safe": "#2e9e44",
    "unknown": "#8c8c8c",
    "predicted safe": "#2e9e44",
    "predicted unsafe": "#c0392b",
}
#: Colours of the strategies (labels of mjxfall.kernels.strategies.Strategy).
STRATEGY_COLOURS = {"NA": "#7f7f7f", "LL": "#1f77b4", "LR": "#17becf", "TS-L": "#ff7f0e", "TS-R": "#d62728",
                    "no fall": "#dde6ee"}


def _edges(centres, lo=None, hi=None):
    c = np.asarray(centres, float)
    if len(c) == 1:
        half = 0.5 if lo is None else max(c[0] - lo, 1e-3)
        return np.array([c[0] - half, c[0] + half])
    mid = 0.5 * (c[1:] + c[:-1])
    first = c[0] - (mid[0] - c[0]) if lo is None else lo
    last = c[-1] + (c[-1] - mid[-1]) if hi is None else hi
    return np.concatenate([[first], mid, [last]])


def polar_bins(direction_deg, force_n, max_bins=72):
    """Bin centres and edges for the polar maps: the grid values themselves, or uniform bins if too many.

    Returns:
      (direction edges rad (D+1,), force edges N (F+1,), direction index (P,), force index (P,)).
    """
    d = np.mod(np.asarray(direction_deg, float), 360.0)
    f = np.asarray(force_n, float)
    ud = np.unique(np.round(d, 6))
    if len(ud) <= max_bins:
        d_edges = _edges(ud)
        if len(ud) > 1:  # close the circle: the gap from the last direction round to the first is split evenly
            gap = (ud[0] + 360.0 - ud[-1]) / 2.0
            d_edges[0], d_edges[-1] = ud[0] - gap, ud[-1] + gap
        else:
            d_edges = np.array([ud[0] - 180.0, ud[0] + 180.0])
        di = np.searchsorted(ud, np.round(d, 6))
    else:
        d_edges = np.linspace(0.0, 360.0, 37)
        di = np.clip(np.searchsorted(d_edges, d, side="right") - 1, 0, 35)
    uf = np.unique(np.round(f, 6))
    if len(uf) <= max_bins:
        f_edges = _edges(uf, lo=max(0.0, uf[0] - (uf[1] - uf[0]) / 2 if len(uf) > 1 else uf[0] * 0.5))
        fi = np.searchsorted(uf, np.round(f, 6))
    else:
        f_edges = np.quantile(f, np.linspace(0, 1, 16))
        fi = np.clip(np.searchsorted(f_edges, f, side="right") - 1, 0, 14)
    return np.radians(d_edges), f_edges, di, fi


def _cell_majority(labels, di, fi, shape):
    out = np.full(shape, "", dtype=object)
    for i in range(shape[0]):
        for j in range(shape[1]):
            sel = labels[(di == i) & (fi == j)]
            if len(sel):
                values, counts = np.unique(sel.astype(str), return_counts=True)
                out[i, j] = values[np.argmax(counts)]
    return out


def polar_category_map(ax, direction_deg, force_n, labels, colours, title, *, split=False, legend_keys=None):
    """A polar map of categories; angle = push direction, radius = force (N).

    Each cell shows the majority category of its pushes, or with ``split``
    every category present in it, as angular slices in proportion to their
    pushes (in the order of ``colours``), so that no outcome is hidden by a
    majority. The legend names every category present with its count of
    pushes, and every key of ``legend_keys`` even at zero; a category without
    a colour is drawn grey.
    """
    d_edges, f_edges, di, fi = polar_bins(direction_deg, force_n)
    shape = (len(d_edges) - 1, len(f_edges) - 1)
    labels = np.asarray(labels, dtype=object).astype(str)
    present = list(_distinct(labels))
    order = [k for k in colours if k in present or k in (legend_keys or ())]
    order += [k for k in present if k not in order]
    colour = {k: colours.get(k, "#cccccc") for k in order}
    if split:  # pushes per (cell, category), one pass per category
        cell = di * shape[1] + fi
        per = np.stack([np.bincount(cell[labels == k], minlength=shape[0] * shape[1]) for k in order])
        per = per.reshape(len(order), shape[0], shape[1])
    else:
        cells = _cell_majority(labels, di, fi, shape)
    for i in range(shape[0]):
        for j in range(shape[1]):
            width = d_edges[i + 1] - d_edges[i]
            height = f_edges[j + 1] - f_edges[j]
            if split:
                total = per[:, i, j].sum()
                if not total:
                    continue
                start = d_edges[i]
                for k in np.flatnonzero(per[:, i, j]):  # in the order of ``colours``
                    w = width * per[k, i, j] / total
                    ax.bar(start + w / 2, height, width=w, bottom=f_edges[j], color=colour[order[k]], linewidth=0)
                    start += w
                ax.bar(0.5 * (d_edges[i] + d_edges[i + 1]), height, width=width, bottom=f_edges[j], fill=False,
                       edgecolor="white", linewidth=0.6)
            elif cells[i, j]:
                ax.bar(0.5 * (d_edges[i] + d_edges[i + 1]), height, width=width, bottom=f_edges[j],
                       color=colour[cells[i, j]], edgecolor="white", linewidth=0.3)
    _polar_axes(ax, f_edges, title)
    handles = [patches.Patch(color=colour[k], label=f"{k} ({int(np.sum(labels == k))})") for k in order]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=7, frameon=False,
              title="pushes" if split else "majority per cell (pushes)", title_fontsize=7)


def _distinct(values):
    """Distinct values in order of first appearance."""
    seen = {}
    for v in values:
        seen.setdefault(v, None)
    return list(seen)


def polar_error_cone(ax, direction_deg, abs_error_deg, by_direction, title):
    """The error cone: |prediction error| (radius, deg) by push direction (angle).

    Points: the pushes; lines: the median and the 90th percentile per push
    direction (``by_direction``, a table of ``tables.error_by_direction``),
    closed round the circle.
    """
    d = np.radians(np.asarray(direction_deg, float))
    e = np.asarray(abs_error_deg, float)
    keep = np.isfinite(d) & np.isfinite(e)
    ax.scatter(d[keep], e[keep], s=16, color="0.15", alpha=0.6, linewidths=0, label="a push", zorder=5)
    top = max(10.0, float(e[keep].max()) * 1.08) if keep.any() else 10.0
    if len(by_direction):
        theta = np.radians(by_direction["push_direction_deg"].to_numpy(float))
        for col, colour, name in (("|error| median (deg)", "#1f5fbf", "median"),
                                  ("|error| p90 (deg)", "#c0392b", "90th percentile")):
            r = by_direction[col].to_numpy(float)
            if len(theta) > 1:
                ax.plot(np.append(theta, theta[0]), np.append(r, r[0]), color=colour, lw=1.6, label=name, zorder=4)
            else:
                ax.plot(theta, r, "o", color=colour, label=name, zorder=4)
    ax.set_theta_zero_location("E")
    ax.set_theta_direction(1)
    ax.set_ylim(0, top)
    ax.tick_params(labelsize=7)
    ax.set_title(title, fontsize=9, pad=12)
    ax.text(np.radians(100), top * 1.02, "|error| (deg)", fontsize=7, color="0.4")
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=7, frameon=False)


def polar_value_map(ax, direction_deg, force_n, values, title, label, cmap="viridis", vmin=None, vmax=None):
    """A polar map of the mean of ``values`` per cell (NaN cells left blank)."""
    d_edges, f_edges, di, fi = polar_bins(direction_deg, force_n)
    shape = (len(d_edges) - 1, len(f_edges) - 1)
    grid = np.full(shape, np.nan)
    values = np.asarray(values, float)
    for i in range(shape[0]):
        for j in range(shape[1]):
            sel = values[(di == i) & (fi == j)]
            sel = sel[np.isfinite(sel)]
            if len(sel):
                grid[i, j] = sel.mean()
    theta, radius = np.meshgrid(d_edges, f_edges, indexing="ij")
    mesh = ax.pcolormesh(theta, radius, np.ma.masked_invalid(grid), cmap=cmap, vmin=vmin, vmax=vmax, shading="flat")
    _polar_axes(ax, f_edges, title)
    ax.figure.colorbar(mesh, ax=ax, fraction=0.046, pad=0.1, label=label)


def _polar_axes(ax, f_edges, title):
    ax.set_theta_zero_location("E")
    ax.set_theta_direction(1)
    ax.set_ylim(0, f_edges[-1])
    ax.set_rorigin(0)
    ax.tick_params(labelsize=7)
    ax.set_title(title, fontsize=9, pad=12)
    ax.text(np.radians(100), f_edges[-1] * 1.02, "force (N)", fontsize=7, color="0.4")


def row_figure(row, objects, names, robot_radius, reach, regions, title):
    """A Figure-1-style top-down picture of one result row.

    Candidates' predicted directions coloured by score, the chosen one (bold),
    No Action (dashed), the push, the step target, and where the validate
    tier ran, the actual fall directions of the baseline and the controller.
    Rays start at the CoM ground projection at rest (the safe regions too).
    """
    fig, ax = plt.subplots(figsize=(5.6, 5.2))
    draw_topdown(ax, objects, names, robot_radius, reach, regions)
    view = ax.get_xlim()[1]
    ray = 0.9 * view
    cmap = plt.get_cmap("RdYlGn_r")
    norm = matplotlib.colors.Normalize(vmin=0.0, vmax=2.0)
    dirs = np.radians(np.asarray(row["candidate_direction_deg"], float))
    scores = np.asarray(row["candidate_score"], float)
    valid = np.asarray(row["candidate_valid"], bool)
    for d, s in zip(dirs[valid], scores[valid]):
        ax.plot([0, ray * np.cos(d)], [0, ray * np.sin(d)], color=cmap(norm(min(s, 2.0))), lw=0.8, alpha=0.7)
    pd_ = np.radians(float(row["push_direction_deg"]))
    ax.annotate("", xy=(0.35 * np.cos(pd_), 0.35 * np.sin(pd_)), xytext=(0, 0),
                arrowprops=dict(arrowstyle="-|>", color="#1f5fbf", lw=2.0))
    ax.plot([], [], color="#1f5fbf", lw=2, label=f"push {row['push_force_n']:.0f} N")

    def arrow(deg, colour, label, ls="-"):
        if deg is None or not np.isfinite(deg):
            return
        a = np.radians(float(deg))
        ax.annotate("", xy=(ray * np.cos(a), ray * np.sin(a)), xytext=(0, 0),
                    arrowprops=dict(arrowstyle="-|>", color=colour, lw=2.0, ls=ls))
        ax.plot([], [], color=colour, lw=2, ls=ls, label=label)

    arrow(row.get("na_direction_deg"), "0.45", "No Action (predicted)", "--")
    if row.get("strategy"):
        arrow(row.get("predicted_direction_deg"), "k", f"chosen {row['strategy']} (predicted)")
    if "controller_direction_deg" in row:
        arrow(row.get("baseline_direction_deg"), "#8e44ad", "baseline (MJX)", ":")
        arrow(row.get("controller_direction_deg"), "#e67e22", "controller (MJX)")
    if np.isfinite(row.get("step_target_x_m", np.nan)):
        ax.plot(row["step_target_x_m"], row["step_target_y_m"], "*", ms=13, color="k", mec="w", zorder=8,
                label="step target")
    ax.legend(loc="upper left", fontsize=6.5)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig
