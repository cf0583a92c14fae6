"""``mjxfall report``: a self-contained HTML report and its Markdown twin from a results dataset.

``build_report(results, out)`` writes into the folder ``out``:

- ``report.html``: one file, every picture embedded as a base64 PNG data URI
  (no external reference, no script), from the jinja2 template
  ``templates/report.html.j2``;
- ``report.md`` with the same content, its pictures as PNG files beside it.

Sections (each where the dataset has what it needs, else a note): outcome
counts (every status of the baseline and the controller, hits, harmless,
rescued, harmed); fidelity (prediction errors against MJX and their cone by
push direction, fall-trigger false alarms and lead times, predicted safe but
hit, and in the oracle tier the rescue rate among rescuable pushes and the
planner's regret); polar success maps of the baseline and the controller
(angle = push direction, radius = force; the plan tier's are the planner's
predictions); the strategy map; the prediction-error map; tables by
``controller_variant`` and ``planner_variant`` (the ablation), by strategy,
planner vs oracle; Figure-1-style pictures of chosen pushes; a MuJoCo
filmstrip of one push.

The report never flatters: every status is shown, a hit is always shown as a
hit (whatever the rollout's status), and ``delayed`` and ``diverged`` rollouts
are never harmless.

The dataset's manifest is read typed (``mjxfall.store.load_manifest``: the
config parsed back into a ``ResolvedSweep``, its hash checked); the sections
are ``mjxfall.report.sections`` objects, shared with the filmstrip.
"""

from __future__ import annotations

import datetime as _dt
import os
import pathlib
import textwrap
from typing import Optional

import numpy as np
import pandas as pd

from mjxfall import store
from mjxfall._io import atomic_path, write_text_atomic
from mjxfall.report import tables
from mjxfall.report.sections import Image, Section, Table
from mjxfall.report.sections import png_bytes as _png
from mjxfall.sweep.config import ResolvedSweep

TEMPLATE = "report.html.j2"


class ReportError(ValueError):
    """Bad input to the report (one line)."""


# --------------------------------------------------------------------------
# Outcome classes


#: Outcome classes of a simulated rollout, in the order the maps and legends list them.
OUTCOME_CLASSES = ("hit", "diverged", "delayed", "caught", "no fall", "unavoidable", "safe")
#: What each outcome class means (the map captions).
CLASS_MEANING = {
    "hit": "an object was hit, whatever the status (a hit is always shown as a hit)",
    "diverged": "non-finite or runaway simulation, no hit (never harmless)",
    "delayed": "neither fallen nor standing at rest by the rollout cap, no hit (never harmless)",
    "caught": "a fall trigger fired but the robot ended standing at rest, no hit",
    "no fall": "no fall trigger, standing at rest at the end",
    "unavoidable": "fell without a hit, and the planner found no safe fall region",
    "safe": "fell and hit nothing",
    "unknown": "a status the report does not know, no hit",
}
_STATUS_CLASS = {"fell": "safe", "caught": "caught", "no_fall": "no fall", "delayed": "delayed",
                 "diverged": "diverged", "unavoidable": "unavoidable"}
#: Classes of the plan tier's maps (the planner's predictions).
PREDICTED_CLASSES = ("predicted safe", "predicted unsafe", "unavoidable", "no fall")


def outcome_class(frame: pd.DataFrame, who: str) -> np.ndarray:
    """Per row, the outcome class of rollout ``who`` (baseline | controller), one of ``OUTCOME_CLASSES``.

    ``hit`` wherever ``P_hit``, whatever the status (a delayed, caught or
    diverged rollout that hit an object is a hit); else from the status:
    diverged, delayed, caught, no fall (``no_fall``), unavoidable (fell
    without a hit, no safe region), safe (``fell`` without a hit); a status
    the report does not know is ``unknown``, never safe.
    """
    out = np.array([_STATUS_CLASS.get(s, "unknown") for s in tables.status(frame, who)], dtype=object)
    out[frame[f"{who}_hit"].fillna(False).to_numpy(bool)] = "hit"
    return out


def predicted_class(frame: pd.DataFrame, safe_col: str) -> np.ndarray:
    out = np.where(frame[safe_col].to_numpy(bool), "predicted safe", "predicted unsafe").astype(object)
    out[frame["unavoidable"].to_numpy(bool)] = "unavoidable"
    out[~frame["fall_triggered"].to_numpy(bool)] = "no fall"
    return out


# --------------------------------------------------------------------------


def _groups(frame: pd.DataFrame, limit: int = 6):
    keys = [c for c in ("model", "scene", "planner_variant", "controller_variant") if c in frame.columns]
    out = []
    for value, part in frame.groupby(keys, sort=True, observed=True):
        value = value if isinstance(value, tuple) else (value,)
        label = ", ".join(f"{k} {v}" for k, v in zip(keys, value))
        out.append((label, part))
    return out[:limit], max(0, len(out) - limit)


def _named(items, name: str):
    """The item of a config's list (scenes, models) called ``name``, else None."""
    return next((item for item in items if item.name == name), None)


def _slug(text: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in text)[:60]


def _class_caption() -> str:
    return "; ".join(f"{k}: {CLASS_MEANING[k]}" for k in OUTCOME_CLASSES) + "."


def _success_figure(part: pd.DataFrame, tier: str, label: str):
    """The baseline and controller polar success maps of some pushes: (figure, caption)."""
    import matplotlib.pyplot as plt

    from mjxfall.report import plots

    d, f = part["push_direction_deg"].to_numpy(), part["push_force_n"].to_numpy()
    fig = plt.figure(figsize=(12.5, 4.8))
    ax1 = fig.add_subplot(1, 2, 1, projection="polar")
    ax2 = fig.add_subplot(1, 2, 2, projection="polar")
    if tier == "plan":
        kw = dict(split=True, legend_keys=PREDICTED_CLASSES)
        plots.polar_category_map(ax1, d, f, predicted_class(part, "na_predicted_safe"), plots.OUTCOME_COLOURS,
                                 "baseline (No Action), predicted by the planner", **kw)
        plots.polar_category_map(ax2, d, f, predicted_class(part, "predicted_safe"), plots.OUTCOME_COLOURS,
                                 "controller (chosen strategy), predicted by the planner", **kw)
        caption = ("Plan tier: safety predicted by the pendulum planner (score <= 1), not simulated. "
                   "Run the validate tier for MJX outcomes.")
    else:
        kw = dict(split=True, legend_keys=OUTCOME_CLASSES)
        plots.polar_category_map(ax1, d, f, outcome_class(part, "baseline"), plots.OUTCOME_COLOURS,
                                 "baseline: no controller (MJX pass 1)", **kw)
        plots.polar_category_map(ax2, d, f, outcome_class(part, "controller"), plots.OUTCOME_COLOURS,
                                 "controller: the plan executed (MJX pass 2)", **kw)
        caption = "MJX outcomes. " + _class_caption()
    fig.suptitle(label, fontsize=10)
    fig.tight_layout()
    return fig, caption


def map_section(frame: pd.DataFrame, tier: str) -> Section:
    sec = Section("Polar success maps", "Angle: push direction (deg, counter-clockwise from the robot's forward "
                  "axis); radius: push force (N). Each cell is split into slices in proportion to the outcomes of "
                  "its pushes (other axes: durations, heights, push times, jitter, pooled), so that no outcome is "
                  "hidden by a majority; the legend counts the pushes of every class, zeros included.")
    groups, more = _groups(frame)
    for label, part in groups:
        fig, caption = _success_figure(part, tier, label)
        sec.images.append(Image(f"success_{_slug(label)}.png", f"success map: {label}", caption, _png(fig)))
    if more:
        sec.notes.append(f"{more} more group(s) not drawn.")
    return sec


#: ``support_at_push`` values in the order the gait section lists them, with what they mean.
SUPPORT_MEANING = {"double": "double support (both soles on the floor)",
                   "left": "single support on the left foot (the right one swinging)",
                   "right": "single support on the right foot (the left one swinging)",
                   "none": "no sole on the floor"}


def gait_section(frame: pd.DataFrame, tier: str) -> Optional[Section]:
    """Counts and success maps by the support phase at the push (and by push time and walking speed), and the
    forward pushes one by one: where the gait's next footstep would have been, where the planner stepped.
    None for datasets of pushes from standing at rest at one time."""
    if tier == "plan" or "support_at_push" not in frame.columns:
        return None
    phases = [p for p in SUPPORT_MEANING if p in set(frame["support_at_push"])]
    times = frame["push_time_s"].nunique() if "push_time_s" in frame.columns else 1
    walking = "walk_speed_mps" in frame.columns
    if len(phases) <= 1 and times <= 1 and not walking:
        return None
    text = ("Pushes by the support phase when the push began (``support_at_push``, measured in MJX pass 1: "
            + "; ".join(f"{p}: {SUPPORT_MEANING[p]}" for p in phases) + ")"
            + (", by push time and by walking speed. The robot was walking (controller.pre_fall = 'walk'): "
               "pass 1's fall trigger counts the gait's next foothold as support, so a normal step is no fall; "
               "in single support at the control trigger the lifts do not exist and only the swinging foot can "
               "step, from where it is." if walking else ", and by push time."))
    sec = Section("By gait phase", text)
    sec.tables.append(Table("by support phase at the push", tables.group_table(frame, "support_at_push")))
    if times > 1:
        sec.tables.append(Table("by push time (s)", tables.group_table(frame, "push_time_s")))
    if walking and frame["walk_speed_mps"].nunique() > 1:
        sec.tables.append(Table("by walking speed (m/s)", tables.group_table(frame, "walk_speed_mps")))
    for phase in phases:
        part = frame[frame["support_at_push"] == phase]
        fig, caption = _success_figure(part, tier, f"{SUPPORT_MEANING[phase]}: {len(part)} pushes")
        sec.images.append(Image(f"success_support_{phase}.png", f"success map: {phase}", caption, _png(fig)))
    if walking:
        forward = frame[np.isclose(np.mod(frame["push_direction_deg"] + 180.0, 360.0) - 180.0, 0.0, atol=1e-6)]
        if len(forward):
            cols = [c for c in ("push_force_n", "push_time_s", "walk_speed_mps", "support_at_push",
                                "gait_next_step_foot", "gait_next_step_x_m", "gait_next_step_y_m", "strategy",
                                "step_target_x_m", "step_target_y_m", "baseline_status", "baseline_hit_object_name",
                                "controller_status", "controller_hit_object_name", "controller_at_rest", "rescued",
                                "harmed") if c in forward.columns]
            rows = forward.sort_values(["push_force_n", "push_time_s"])[cols].head(48).round(3)
            sec.tables.append(Table("forward pushes (0 deg): the gait's next footstep (as planned) against the "
                                    "planner's step", rows.reset_index(drop=True)))
    return sec


def strategy_section(frame: pd.DataFrame) -> Section:
    import matplotlib.pyplot as plt

    from mjxfall.report import plots

    sec = Section("Strategy map", "The planner's chosen strategy per push (majority per cell): NA no action, "
                  "LL/LR lift the left/right leg, TS-L/TS-R step with the left/right foot.")
    groups, more = _groups(frame)
    for label, part in groups:
        labels = part["strategy"].replace("", "no fall").to_numpy(object)
        fig = plt.figure(figsize=(6.2, 4.8))
        ax = fig.add_subplot(1, 1, 1, projection="polar")
        plots.polar_category_map(ax, part["push_direction_deg"], part["push_force_n"], labels, plots.STRATEGY_COLOURS,
                                 f"chosen strategy: {label}")
        fig.tight_layout()
        sec.images.append(Image(f"strategy_{_slug(label)}.png", f"strategy map: {label}", "", _png(fig)))
    sec.tables.append(Table("pushes by chosen strategy", tables.strategy_counts(frame)))
    if more:
        sec.notes.append(f"{more} more group(s) not drawn.")
    return sec


def error_section(frame: pd.DataFrame, tier: str) -> Section:
    import matplotlib.pyplot as plt

    from mjxfall.report import plots

    sec = Section("Prediction error", "Mean |wrap(predicted - actual)| of the fall direction of the executed plan "
                  "(planner vs MJX), per cell.")
    if tier == "plan":
        sec.notes.append("This dataset is plan tier only: the prediction error needs MJX outcomes "
                         "(rerun with --tier validate).")
        return sec
    groups, _ = _groups(frame)
    for label, part in groups:
        err = np.abs(part["prediction_error_deg"].to_numpy(float))
        if not np.isfinite(err).any():
            sec.notes.append(f"{label}: no push with both a prediction and an MJX fall direction.")
            continue
        fig = plt.figure(figsize=(6.4, 4.8))
        ax = fig.add_subplot(1, 1, 1, projection="polar")
        plots.polar_value_map(ax, part["push_direction_deg"], part["push_force_n"], err, f"|prediction error|: {label}",
                              "deg", cmap="magma_r", vmin=0.0, vmax=max(10.0, float(np.nanpercentile(err, 95))))
        fig.tight_layout()
        sec.images.append(Image(f"prediction_error_{_slug(label)}.png", f"prediction error: {label}", "", _png(fig)))
        finite = err[np.isfinite(err)]
        sec.tables.append(Table(f"|prediction error| (deg), {label}", pd.DataFrame([{
            "pushes": len(finite), "median": float(np.median(finite)), "90th percentile": float(np.percentile(finite, 90)),
            "max": float(finite.max())}])))
    return sec


def _pick_rows(frame: pd.DataFrame, tier: str, count: int = 6) -> list[tuple[str, pd.Series]]:
    """Rows worth a picture: a rescued, a harmed, a delayed and a caught push (simulated tiers), then strategies.

    A reason whose rows are all picked already is added to the first one's
    label (e.g. "harmed, controller delayed"), so that none is lost.
    """
    picks, used = [], {}

    def take(mask, why) -> bool:
        idx = np.flatnonzero(np.asarray(mask, bool))
        fresh = [i for i in idx if i not in used]
        if fresh:
            used[fresh[0]] = len(picks)
            picks.append([why, frame.iloc[fresh[0]]])
        elif len(idx):
            picks[used[idx[0]]][0] += f", {why}"
        return bool(len(idx))

    strategy = frame["strategy"].fillna("").astype(str).to_numpy(object)
    if tier != "plan":
        take(frame["rescued"].fillna(False), "rescued")
        take(frame["harmed"].fillna(False), "harmed")
        take(tables.status(frame, "controller") == "delayed", "controller delayed")
        take(tables.status(frame, "controller") == "caught", "controller caught") or take(
            tables.status(frame, "baseline") == "caught", "baseline caught")
    for s in ("TS-L", "TS-R", "LL", "LR", "NA"):
        if len(picks) >= count:
            break
        if not np.any((strategy == s) & ~np.isin(np.arange(len(frame)), list(used))):
            continue
        take(strategy == s, f"strategy {s}")
    if not picks:
        take(np.ones(len(frame), bool), "first push")
    return [(why, row) for why, row in picks[:count]]


def _outcome_words(row: pd.Series, who: str) -> str:
    cls = outcome_class(row.to_frame().T, who)[0]
    return f"{who} hit ({row[f'{who}_status']})" if cls == "hit" else f"{who} {cls}"


def pictures_section(frame: pd.DataFrame, config: ResolvedSweep, tier: str) -> Section:
    from mjxfall.kernels.geometry import safe_fall_regions
    from mjxfall.report import plots

    sec = Section("Chosen pushes, top down (as the paper's Figure 1)",
                  "Objects (brown), grown objects (dashed), safe fall regions (green) about the CoM ground projection "
                  "at rest, every valid candidate's predicted direction coloured by its score (green safe, red "
                  "unsafe), the chosen prediction (black), No Action (grey dashed), and for simulated tiers the "
                  "actual MJX directions of the baseline (purple dotted) and the controller (orange).")
    for why, row in _pick_rows(frame, tier):
        scene = _named(config.scenes, str(row.get("scene", "")))
        model = _named(config.models, str(row.get("model", "")))
        objs = scene.object_array() if scene is not None else np.zeros((0, 3), np.float32)
        names = scene.object_names if scene is not None else []
        reach_factor = float(scene.reach_factor) if scene is not None else 1.5
        radius, height = (float(model.robot_radius_m), float(model.height_m)) if model is not None else (0.3, 1.3)
        regions = safe_fall_regions(objs if len(objs) else np.zeros((1, 3), np.float32), radius, height,
                                    reach_factor)
        if "controller_status" in row:
            outcome = f"{_outcome_words(row, 'baseline')}, {_outcome_words(row, 'controller')}"
        else:
            outcome = "predicted safe" if row["predicted_safe"] else ("no fall" if not row["fall_triggered"] else
                                                                        "predicted unsafe")
        title = (f"{why}: {row['push_force_n']:.0f} N towards {row['push_direction_deg']:.0f} deg, "
                 f"{row['strategy'] or 'no plan'}; {outcome}")
        fig = plots.row_figure(row, objs, names, radius, reach_factor * height, regions,
                               textwrap.fill(title, 70))
        variant = f"_{_slug(str(row['controller_variant']))}" if "controller_variant" in row else ""
        caption = f"push_id {int(row['push_id'])}" + (f", controller variant {row['controller_variant']}"
                                                      if variant else "")
        sec.images.append(Image(f"push_{int(row['push_id'])}{variant}.png", title, caption, _png(fig)))
    return sec


def _status_text() -> str:
    return "; ".join(f"{k}: {v}" for k, v in tables.STATUS_MEANING.items())


def counts_section(frame: pd.DataFrame, tier: str) -> Section:
    counts = tables.outcome_counts(frame)
    n = counts["pushes"]
    if tier == "plan":
        text = ("Plan tier: the pendulum planner's predictions; nothing was simulated in MJX, so statuses, hits, "
                "harmless, rescued and harmed are not available.")
        keys = list(counts)
        sec = Section("Outcome counts", text)
    else:
        text = ("MJX outcomes of every push: the baseline (MJX pass 1, no controller) and the controller (MJX "
                "pass 2, the plan executed). Each rollout has one status: " + _status_text() + ". A hit counts "
                "as a hit whatever the status (the 'of which hit' columns). Harmless: no hit, and the status "
                "neither delayed nor diverged (delayed and diverged are never harmless). Safe: fell and hit "
                "nothing. Rescued: the baseline hit and the controller was harmless (fell without a hit, or "
                "caught). Harmed: the baseline hit nothing and the controller hit.")
        status_keys = {f"{who}_{s}" for who in ("baseline", "controller") for s in (*tables.STATUSES, "other")}
        keys = [k for k in counts if k not in status_keys]
        sec = Section("Outcome counts", text,
                      tables=[Table("every status, baseline and controller", tables.status_table(frame))])
    rows = [{"outcome": tables.COUNT_LABELS.get(k, k), "pushes": counts[k], "%": tables.pct(counts[k], n)}
            for k in keys]
    sec.tables.append(Table("all pushes", pd.DataFrame(rows)))
    for col in ("controller_variant", "planner_variant"):
        if col in frame.columns and frame[col].nunique() > 1:
            sec.tables.append(Table(f"by {col} (ablation)", tables.group_table(frame, col)))
    if "controller_variant" in frame.columns and frame["controller_variant"].nunique() <= 1:
        sec.notes.append("controller_variant has a single value: no ablation table.")
    return sec


#: Columns each part of the fidelity section needs.
_FIDELITY_NEEDS = {
    "errors": ("strategy", "push_direction_deg", "na_prediction_error_deg", "prediction_error_deg"),
    "triggers": ("strategy", "fall_triggered", "fall_trigger_time_s", "baseline_fell", "baseline_touchdown_time_s"),
    "safety": ("strategy", "predicted_safe", "na_predicted_safe", "controller_hit", "baseline_hit", "harmed",
               "rescued"),
    "oracle": ("strategy", "rescuable", "rescued", "control_triggered", "planner_regret", "oracle_best_candidate",
               "oracle_candidate_rejected"),
}


def _missing(frame: pd.DataFrame, part: str) -> list[str]:
    return [c for c in _FIDELITY_NEEDS[part] if c not in frame.columns]


def fidelity_section(frame: pd.DataFrame, tier: str) -> Section:
    """How far the planner's predictions and the triggers are from MJX (validate and oracle tiers).

    Tables: |prediction error| of No Action (vs the baseline) and of the
    chosen strategy (vs the controller); fall-trigger false alarms and lead
    times; predicted safe but hit, harm and rescue; in the oracle tier the
    rescue rate among rescuable pushes and the planner's regret. Each by
    chosen strategy and, where several, by planner and controller variant.
    Pictures: the error cone (|error| by push direction) per group. The plan
    tier gets a note: all of this needs MJX outcomes.
    """
    from mjxfall.report import plots

    text = ("How far the planner and the triggers are from MJX. Prediction error: |wrap(predicted - actual)| "
            "of the fall direction, No Action's prediction against the baseline (MJX pass 1) and the chosen "
            "strategy's against the controller (MJX pass 2), over the pushes that have both (median, 90th "
            "percentile (np.percentile, linear interpolation) and max, deg). Fall-trigger false alarm: the "
            "fall trigger fired but the baseline did not fall (it was caught, did not fall, was delayed or "
            "diverged); missed: the baseline fell without a fall trigger; lead time: baseline touchdown minus "
            "fall trigger time, over the triggers followed by a baseline fall (median, 10th and 90th "
            "percentiles, s). Predicted safe but hit: the planner's candidate scored <= 1 and its rollout hit "
            "an object. Rows: all pushes, then by the planner's chosen strategy ('no plan': no control "
            "trigger); by planner and controller variant where there are several. A blank percentage has a "
            "zero denominator.")
    if tier == "oracle":
        text += (" Oracle: rescuable = the baseline hit and some simulated candidate (the planner's rejected "
                 "ones included) was harmless; rescue rate = rescued among the rescuable; planner regret = the "
                 "planner's choice harmful while some candidate was harmless, % of the pushes with a control "
                 "trigger.")
    sec = Section("Fidelity", text)
    if tier == "plan":
        sec.notes.append("This dataset is plan tier only: fidelity (prediction errors against MJX, fall-trigger "
                         "false alarms and lead times, predicted safe but hit, rescue rate, regret) needs MJX "
                         "outcomes (rerun with --tier validate or --tier oracle).")
        return sec
    for part in ("errors", "triggers", "safety") + (("oracle",) if tier == "oracle" else ()):
        missing = _missing(frame, part)
        if missing:
            sec.notes.append(f"No {part} table: the dataset lacks column(s) {', '.join(missing)}.")
            continue
        if part == "errors":
            for which in ("na", "chosen"):
                sec.tables.append(Table(f"|prediction error|, {tables.ERRORS[which][1]}",
                                        tables.prediction_error_table(frame, which)))
        elif part == "triggers":
            sec.tables.append(Table("fall trigger: false alarms, missed falls and lead time (vs the baseline)",
                                    tables.trigger_table(frame)))
        elif part == "safety":
            sec.tables.append(Table("predicted safe but hit; harmed and rescued", tables.safety_table(frame)))
        else:
            sec.tables.append(Table("oracle: rescue rate among rescuable pushes, planner regret",
                                    tables.oracle_fidelity_table(frame)))
    if not _missing(frame, "errors"):
        _error_cones(sec, frame, plots)
    return sec


_CONE_TITLES = {"na": "No Action: predicted vs the baseline (MJX pass 1)",
                "chosen": "chosen strategy: predicted vs the controller (MJX pass 2)"}


def _error_cones(sec: Section, frame: pd.DataFrame, plots) -> None:
    import matplotlib.pyplot as plt

    groups, more = _groups(frame)
    for label, part in groups:
        fig = plt.figure(figsize=(12.5, 4.8))
        drawn = False
        for k, which in enumerate(("na", "chosen")):
            ax = fig.add_subplot(1, 2, k + 1, projection="polar")
            err = np.abs(pd.to_numeric(part[tables.ERRORS[which][0]], errors="coerce").to_numpy(float))
            drawn |= bool(np.isfinite(err).any())
            plots.polar_error_cone(ax, part["push_direction_deg"].to_numpy(float), err,
                                   tables.error_by_direction(part, which), _CONE_TITLES[which])
        fig.suptitle(label, fontsize=10)
        fig.tight_layout()
        if not drawn:
            plt.close(fig)
            sec.notes.append(f"{label}: no push with both a prediction and an MJX fall direction (no error cone).")
            continue
        sec.images.append(Image(f"error_cone_{_slug(label)}.png", f"error cone: {label}",
                                "Angle: push direction (deg); radius: |wrap(predicted - actual)| of the fall "
                                "direction (deg). Points: pushes; lines: median and 90th percentile per push "
                                "direction. Left: No Action vs the baseline; right: the chosen strategy vs the "
                                "controller.", _png(fig)))
    if more:
        sec.notes.append(f"{more} more group(s) without an error cone.")


def oracle_section(frame: pd.DataFrame) -> Optional[Section]:
    if "oracle_best_candidate" not in frame.columns:
        return None
    return Section("Planner vs oracle", "The oracle simulates every candidate strategy the executor can run in MJX, "
                   "the ones the planner rejected included (flagged why), each under the sweep's controller variant; the "
                   "planner picks one from pendulum predictions. Harmless: no object hit, and the status neither "
                   "delayed nor diverged (a fall without a hit, or a caught one). Rescuable: the baseline hit and "
                   "some candidate was harmless. Planner regret: the planner's choice harmful while some "
                   "candidate was harmless.",
                   tables=[Table("over the pushes with a control trigger", tables.oracle_table(frame)),
                           Table("candidates, over the pushes with a control trigger",
                                 tables.oracle_candidate_table(frame))])


def build_sections(frame: pd.DataFrame, manifest: store.Manifest, filmstrip: bool = True) -> list[Section]:
    """Every section of the report of a dataset (its rows and its typed manifest)."""
    tier = tables.tier_of(frame)
    sections = [counts_section(frame, tier), fidelity_section(frame, tier), map_section(frame, tier)]
    gait = gait_section(frame, tier)
    if gait is not None:
        sections.append(gait)
    sections += [strategy_section(frame), error_section(frame, tier)]
    oracle = oracle_section(frame)
    if oracle is not None:
        sections.append(oracle)
    sections.append(pictures_section(frame, manifest.config, tier))
    if filmstrip:
        from mjxfall.report.filmstrip import filmstrip_section

        sections.append(filmstrip_section(frame, manifest.config))
    return sections


def build_report(results, out, *, filmstrip: bool = True, title: Optional[str] = None) -> dict[str, pathlib.Path]:
    """Write ``report.html`` (self-contained) and ``report.md`` (+ PNGs) into ``out``.

    Raises:
      ReportError: ``results`` is not a dataset folder.
    """
    results, out = pathlib.Path(results), pathlib.Path(out)
    if not results.is_dir():
        raise ReportError(f"{results}: no such dataset folder")
    try:
        manifest = store.load_manifest(results)
    except store.StoreError as exc:
        raise ReportError(str(exc)) from None
    if manifest is None:
        raise ReportError(f"{results}: not an mjxfall dataset (no {store.MANIFEST})")
    try:
        frame = store.read_dataset(results)
    except store.StoreError as exc:
        raise ReportError(str(exc)) from None
    if out.exists() and not out.is_dir():
        raise ReportError(f"--out: {out} is a file, not a folder")
    sections = build_sections(frame, manifest, filmstrip=filmstrip)
    meta = report_meta(frame, manifest, results, title)
    out.mkdir(parents=True, exist_ok=True)
    new_names = {img.name for sec in sections for img in sec.images}
    for pattern in ("success_*.png", "strategy_*.png", "prediction_error_*.png", "error_cone_*.png", "push_*.png",
                    "filmstrip.png"):
        for old in out.glob(pattern):  # pictures of an earlier report in this folder
            if old.name not in new_names:
                old.unlink()
    paths = {}
    for sec in sections:
        for img in sec.images:
            with atomic_path(out / img.name) as tmp:
                tmp.write_bytes(img.png)
            paths[img.name] = out / img.name
    html_text = render_html(meta, sections)
    write_text_atomic(out / "report.html", html_text)
    write_text_atomic(out / "report.md", render_markdown(meta, sections))
    paths["report.html"] = out / "report.html"
    paths["report.md"] = out / "report.md"
    for path in paths.values():
        os.chmod(path, 0o644)  # mkstemp makes files private
    return paths


def controller_variants(frame: pd.DataFrame, config: ResolvedSweep) -> str:
    """The controller variant(s) that ran.

    The distinct ``controller_variant`` values, else the config's
    ``controller.variant``. The plan tier runs no controller; it says so.
    """
    names = []
    if "controller_variant" in frame.columns:
        names = sorted(str(v) for v in frame["controller_variant"].dropna().unique())
    if not names:
        names = [config.controller.variant]
    text = ", ".join(names)
    return text + " (not run: plan tier)" if tables.tier_of(frame) == "plan" else text


def report_meta(frame: pd.DataFrame, manifest: store.Manifest, results, title: Optional[str] = None) -> dict:
    """The header of the report: dataset, tier, pushes, controller variant(s), grid, config hash, device, versions."""
    cfg = manifest.config
    grid = cfg.grid
    device = {"platform": "?", "kind": "?", "count": 1, **manifest.device}
    return {
        "title": title or f"mjxfall report: {cfg.name}",
        "dataset": str(results),
        "tier": tables.tier_of(frame),
        "pushes": len(frame),
        "controller": controller_variants(frame, cfg),
        "config_sha256": cfg.sha256,
        "source": cfg.source,
        "versions": ", ".join(f"{k} {v}" for k, v in manifest.versions.items() if v),
        "device": "{platform} ({kind}) x{count}".format(**device)
                  + ("; MJX's Warp implementation (sim.impl = warp)" if cfg.sim.impl == "warp" else ""),
        "grid": (f"{len(grid.directions_deg)} directions x {len(grid.forces_n)} forces x "
                 f"{len(grid.durations_s)} durations x {max(1, len(grid.heights_m))} heights"
                 + (f" x {len(grid.push_times_s)} push times" if len(grid.push_times_s) > 1 else "")
                 + (f" x {len(grid.walk_speeds_mps)} walking speeds" if len(grid.walk_speeds_mps) > 1 else "")
                 + (f"; pre-fall controller {cfg.controller.pre_fall}" if cfg.controller.pre_fall != "stand" else "")
                 + "; "
                 f"models {', '.join(m.name for m in cfg.models)}; scenes "
                 f"{', '.join(s.name for s in cfg.scenes)}; planner variants "
                 f"{', '.join(v.name for v in cfg.planner_variants) or 'default'}"),
        "generated": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
    }


def render_html(meta: dict, sections: list[Section]) -> str:
    import jinja2

    env = jinja2.Environment(
        loader=jinja2.PackageLoader("mjxfall.report", "templates"),
        autoescape=jinja2.select_autoescape(["html", "j2"]),
    )
    return env.get_template(TEMPLATE).render(meta=meta, sections=sections)


def render_markdown(meta: dict, sections: list[Section]) -> str:
    lines = [f"# {meta['title']}", ""]
    for key in ("dataset", "tier", "pushes", "controller", "grid", "config_sha256", "source", "device", "versions",
                "generated"):
        lines.append(f"- **{key}**: {meta.get(key, '')}")
    for sec in sections:
        lines += ["", f"## {sec.title}", ""]
        if sec.text:
            lines += [sec.text, ""]
        for note in sec.notes:
            lines += [f"> **Note.** {note}", ""]
        for t in sec.tables:
            lines += [f"**{t.title}**", "", t.markdown(), ""]
        for img in sec.images:
            lines += [f"![{img.title}]({img.name})", ""]
            if img.caption:
                lines += [f"*{img.caption}*", ""]
    return "\n".join(lines).rstrip() + "\n"


__all__ = ["CLASS_MEANING", "OUTCOME_CLASSES", "ReportError", "build_report", "build_sections", "fidelity_section",
           "outcome_class", "render_html", "render_markdown", "report_meta"]
