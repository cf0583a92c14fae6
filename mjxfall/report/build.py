"""``mjxfall report``: a self-contained HTML report and its Markdown twin from a results dataset.

``build_report(results, out)`` writes into the folder ``out``:

- ``report.html``: one file, every picture embedded as a base64 PNG data URI
  (no external reference, no script), from the jinja2 template
  ``templates/report.html.j2``;
- ``report.md`` with the same content, its pictures as PNG files beside it.

Sections (each where the dataset has what it needs, else a note): outcome
counts; polar success maps of the baseline and the controller (angle = push
direction, radius = force; the plan tier's are the planner's predictions);
the strategy map; the prediction-error map; tables by ``controller_variant``
and ``planner_variant`` (the ablation), by strategy, planner vs oracle;
Figure-1-style pictures of chosen pushes; a MuJoCo filmstrip of one push.
"""

from __future__ import annotations

import base64
import dataclasses
import datetime as _dt
import io
import os
import pathlib
from typing import Optional

import numpy as np
import pandas as pd

from mjxfall import store
from mjxfall._io import atomic_path, write_text_atomic
from mjxfall.report import tables

TEMPLATE = "report.html.j2"


class ReportError(ValueError):
    """Bad input to the report (one line)."""


@dataclasses.dataclass
class Image:
    name: str  # file name of the PNG
    title: str
    caption: str
    png: bytes

    @property
    def data_uri(self) -> str:
        return "data:image/png;base64," + base64.b64encode(self.png).decode()


@dataclasses.dataclass
class Table:
    title: str
    frame: pd.DataFrame
    note: str = ""

    def html(self) -> str:
        return self.frame.to_html(index=False, border=0, classes="tbl", na_rep="", float_format=lambda v: f"{v:.3g}")

    def markdown(self) -> str:
        return frame_to_markdown(self.frame)


@dataclasses.dataclass
class Section:
    title: str
    text: str = ""
    images: list = dataclasses.field(default_factory=list)
    tables: list = dataclasses.field(default_factory=list)
    notes: list = dataclasses.field(default_factory=list)


def frame_to_markdown(frame: pd.DataFrame) -> str:
    def cell(v):
        if isinstance(v, float):
            return "" if not np.isfinite(v) else f"{v:.3g}"
        return str(v).replace("|", "\\|")

    cols = [str(c) for c in frame.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join(" --- " for _ in cols) + "|"]
    for row in frame.itertuples(index=False):
        lines.append("| " + " | ".join(cell(v) for v in row) + " |")
    return "\n".join(lines)


def _png(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


# --------------------------------------------------------------------------
# Outcome classes


def outcome_class(frame: pd.DataFrame, who: str) -> np.ndarray:
    """Per row: safe, hit, no fall, diverged (``who`` = baseline | controller)."""
    status = frame[f"{who}_status"].astype(str).to_numpy()
    out = np.where(frame[f"{who}_hit"].to_numpy(bool), "hit", "safe").astype(object)
    out[~frame[f"{who}_fell"].to_numpy(bool)] = "no fall"
    out[status == "diverged"] = "diverged"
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


def _scene_of(manifest: dict, name: str) -> Optional[dict]:
    for s in manifest["config"]["scenes"]:
        if s["name"] == name:
            return s
    return None


def _model_of(manifest: dict, name: str) -> Optional[dict]:
    for m in manifest["config"]["models"]:
        if m["name"] == name:
            return m
    return None


def _slug(text: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in text)[:60]


def map_section(frame: pd.DataFrame, tier: str) -> Section:
    from mjxfall.report import plots

    sec = Section("Polar success maps", "Angle: push direction (deg, counter-clockwise from the robot's forward "
                  "axis); radius: push force (N). Each cell shows the majority outcome of its pushes (other axes: "
                  "durations, heights, jitter, pooled).")
    groups, more = _groups(frame)
    for label, part in groups:
        import matplotlib.pyplot as plt

        d, f = part["push_direction_deg"].to_numpy(), part["push_force_n"].to_numpy()
        fig = plt.figure(figsize=(11.5, 4.6))
        ax1 = fig.add_subplot(1, 2, 1, projection="polar")
        ax2 = fig.add_subplot(1, 2, 2, projection="polar")
        if tier == "plan":
            plots.polar_category_map(ax1, d, f, predicted_class(part, "na_predicted_safe"), plots.OUTCOME_COLOURS,
                                     "baseline (No Action), predicted by the planner")
            plots.polar_category_map(ax2, d, f, predicted_class(part, "predicted_safe"), plots.OUTCOME_COLOURS,
                                     "controller (chosen strategy), predicted by the planner")
            caption = ("Plan tier: safety predicted by the pendulum planner (score <= 1), not simulated. "
                       "Run the validate tier for MJX outcomes.")
        else:
            plots.polar_category_map(ax1, d, f, outcome_class(part, "baseline"), plots.OUTCOME_COLOURS,
                                     "baseline: no controller (MJX pass 1)")
            plots.polar_category_map(ax2, d, f, outcome_class(part, "controller"), plots.OUTCOME_COLOURS,
                                     "controller: the plan executed (MJX pass 2)")
            caption = "MJX outcomes: safe = fell and hit nothing; diverged rollouts are never safe."
        fig.suptitle(label, fontsize=10)
        fig.tight_layout()
        sec.images.append(Image(f"success_{_slug(label)}.png", f"success map: {label}", caption, _png(fig)))
    if more:
        sec.notes.append(f"{more} more group(s) not drawn.")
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


def _pick_rows(frame: pd.DataFrame, tier: str, count: int = 4) -> list[tuple[str, pd.Series]]:
    picks, used = [], set()

    def take(mask, why):
        idx = np.flatnonzero(np.asarray(mask, bool))
        for i in idx:
            if i not in used:
                used.add(i)
                picks.append((why, frame.iloc[i]))
                return

    falls = frame["strategy"].to_numpy(str) != ""
    if tier != "plan":
        take(frame["rescued"], "rescued")
        take(frame["harmed"], "harmed")
    for s in ("TS-L", "TS-R", "LL", "LR", "NA"):
        if len(picks) >= count:
            break
        take(falls & (frame["strategy"].to_numpy(str) == s), f"strategy {s}")
    if not picks:
        take(np.ones(len(frame), bool), "first push")
    return picks[:count]


def pictures_section(frame: pd.DataFrame, manifest: dict, tier: str) -> Section:
    from mjxfall.kernels.geometry import safe_fall_regions
    from mjxfall.report import plots

    sec = Section("Chosen pushes, top down (as the paper's Figure 1)",
                  "Objects (brown), grown objects (dashed), safe fall regions (green) about the CoM ground projection "
                  "at rest, every valid candidate's predicted direction coloured by its score (green safe, red "
                  "unsafe), the chosen prediction (black), No Action (grey dashed), and for simulated tiers the "
                  "actual MJX directions of the baseline (purple dotted) and the controller (orange).")
    for why, row in _pick_rows(frame, tier):
        scene = _scene_of(manifest, str(row.get("scene", ""))) or {"objects": [], "reach_factor": 1.5}
        model = _model_of(manifest, str(row.get("model", ""))) or {"robot_radius_m": 0.3, "height_m": 1.3}
        objs = np.asarray([[o["x"], o["y"], o["radius"]] for o in scene["objects"]], np.float32).reshape(-1, 3)
        names = [o["name"] for o in scene["objects"]]
        radius, height = float(model["robot_radius_m"]), float(model["height_m"])
        regions = safe_fall_regions(objs if len(objs) else np.zeros((1, 3), np.float32), radius, height,
                                    float(scene["reach_factor"]))
        if "controller_status" in row:
            outcome = f"baseline {outcome_class(row.to_frame().T, 'baseline')[0]}, controller " \
                      f"{outcome_class(row.to_frame().T, 'controller')[0]}"
        else:
            outcome = "predicted safe" if row["predicted_safe"] else ("no fall" if not row["fall_triggered"] else
                                                                        "predicted unsafe")
        title = (f"{why}: {row['push_force_n']:.0f} N towards {row['push_direction_deg']:.0f} deg, "
                 f"{row['strategy'] or 'no plan'}; {outcome}")
        fig = plots.row_figure(row, objs, names, radius, float(scene["reach_factor"]) * height, regions, title)
        sec.images.append(Image(f"push_{int(row['push_id'])}.png", title, f"push_id {int(row['push_id'])}", _png(fig)))
    return sec


def counts_section(frame: pd.DataFrame, tier: str) -> Section:
    counts = tables.outcome_counts(frame)
    n = max(counts["pushes"], 1)
    rows = [{"outcome": tables.COUNT_LABELS.get(k, k), "pushes": v, "%": round(100.0 * v / n, 1)}
            for k, v in counts.items()]
    text = ("Validate tier: MJX outcomes of the baseline (no controller) and the controller. Recovered: no "
            "touchdown within the horizon (no fall, or a step that caught it)." if tier != "plan" else
            "Plan tier: the pendulum planner's predictions; nothing was simulated in MJX, so safe, rescued, harmed "
            "and diverged are not available.")
    sec = Section("Outcome counts", text, tables=[Table("all pushes", pd.DataFrame(rows))])
    for col in ("controller_variant", "planner_variant"):
        if col in frame.columns and frame[col].nunique() > 1:
            sec.tables.append(Table(f"by {col} (ablation)", tables.group_table(frame, col)))
    if "controller_variant" in frame.columns and frame["controller_variant"].nunique() <= 1:
        sec.notes.append("controller_variant has a single value: no ablation table.")
    return sec


def oracle_section(frame: pd.DataFrame) -> Optional[Section]:
    if "oracle_best_candidate" not in frame.columns:
        return None
    return Section("Planner vs oracle", "The oracle simulates every candidate strategy in MJX (foot placement "
                   "only); the planner picks one from pendulum predictions. Harmless: no object hit and no "
                   "divergence (a safe fall, or a step that caught the fall).", tables=[Table("over the pushes with a control trigger",
                                                               tables.oracle_table(frame))])


def build_sections(frame: pd.DataFrame, manifest: dict, filmstrip: bool = True) -> list[Section]:
    tier = tables.tier_of(frame)
    sections = [counts_section(frame, tier), map_section(frame, tier), strategy_section(frame),
                error_section(frame, tier)]
    oracle = oracle_section(frame)
    if oracle is not None:
        sections.append(oracle)
    sections.append(pictures_section(frame, manifest, tier))
    if filmstrip:
        from mjxfall.report.filmstrip import filmstrip_section

        sections.append(filmstrip_section(frame, manifest))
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
        manifest = store.read_manifest(results)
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
    cfg = manifest["config"]
    meta = {
        "title": title or f"mjxfall report: {cfg['sweep']['name']}",
        "dataset": str(results),
        "tier": tables.tier_of(frame),
        "pushes": len(frame),
        "config_sha256": manifest["config_sha256"],
        "source": manifest.get("source", ""),
        "versions": ", ".join(f"{k} {v}" for k, v in manifest.get("versions", {}).items() if v),
        "device": "{platform} ({kind}) x{count}".format(**manifest.get("device", {"platform": "?", "kind": "?",
                                                                                    "count": 1})),
        "grid": (f"{len(cfg['grid']['directions_deg'])} directions x {len(cfg['grid']['forces_n'])} forces x "
                 f"{len(cfg['grid']['durations_s'])} durations x {max(1, len(cfg['grid']['heights_m']))} heights; "
                 f"models {', '.join(m['name'] for m in cfg['models'])}; scenes "
                 f"{', '.join(s['name'] for s in cfg['scenes'])}; planner variants "
                 f"{', '.join(v['name'] for v in cfg['planner_variants'])}"),
        "generated": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
    }
    out.mkdir(parents=True, exist_ok=True)
    new_names = {img.name for sec in sections for img in sec.images}
    for pattern in ("success_*.png", "strategy_*.png", "prediction_error_*.png", "push_*.png", "filmstrip.png"):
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


def render_html(meta: dict, sections: list[Section]) -> str:
    import jinja2

    env = jinja2.Environment(
        loader=jinja2.PackageLoader("mjxfall.report", "templates"),
        autoescape=jinja2.select_autoescape(["html", "j2"]),
    )
    return env.get_template(TEMPLATE).render(meta=meta, sections=sections)


def render_markdown(meta: dict, sections: list[Section]) -> str:
    lines = [f"# {meta['title']}", ""]
    for key in ("dataset", "tier", "pushes", "grid", "config_sha256", "source", "device", "versions", "generated"):
        lines.append(f"- **{key}**: {meta[key]}")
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


__all__ = ["ReportError", "build_report"]
