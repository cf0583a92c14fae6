"""Counts and tables over a results DataFrame (one row per push), for the CLI summary and the report."""

from __future__ import annotations

import numpy as np
import pandas as pd


def tier_of(frame: pd.DataFrame) -> str:
    if "oracle_best_candidate" in frame.columns:
        return "oracle"
    if "controller_status" in frame.columns:
        return "validate"
    return "plan"


def _count(mask) -> int:
    return int(np.asarray(mask, bool).sum())


def outcome_counts(frame: pd.DataFrame) -> dict[str, int]:
    """Counts by outcome.

    Validate/oracle tiers: ``pushes``, ``safe`` (controller fell and hit
    nothing), ``hit``, ``rescued``, ``harmed``, ``unavoidable``,
    ``recovered`` (no fall), ``diverged``, and the baseline's ``baseline_safe``,
    ``baseline_hit``. Plan tier: ``pushes``, ``falls``, ``recovered`` (no fall
    trigger), ``predicted_safe`` (the chosen candidate scores <= 1),
    ``na_predicted_safe``, ``unavoidable``, ``partial_shaping``.
    """
    n = len(frame)
    if tier_of(frame) == "plan":
        return {
            "pushes": n,
            "falls": _count(frame["fall_triggered"]),
            "recovered": _count(~frame["fall_triggered"].astype(bool)),
            "predicted_safe": _count(frame["predicted_safe"]),
            "na_predicted_safe": _count(frame["na_predicted_safe"]),
            "unavoidable": _count(frame["unavoidable"]),
            "partial_shaping": _count(frame["partial_shaping"]),
        }
    diverged = (frame["controller_status"] == "diverged") | (frame["baseline_status"] == "diverged")
    return {
        "pushes": n,
        "safe": _count(frame["controller_safe"] & ~diverged),
        "hit": _count(frame["controller_hit"]),
        "rescued": _count(frame["rescued"]),
        "harmed": _count(frame["harmed"]),
        "unavoidable": _count(frame["unavoidable"]),
        "recovered": _count(frame["controller_status"] == "no_fall"),
        "diverged": _count(diverged),
        "baseline_safe": _count(frame["baseline_safe"] & (frame["baseline_status"] != "diverged")),
        "baseline_hit": _count(frame["baseline_hit"]),
    }


COUNT_LABELS = {
    "pushes": "pushes",
    "safe": "safe (controller: fell, hit nothing)",
    "hit": "hit an object (controller)",
    "rescued": "rescued (baseline hit, controller hit nothing)",
    "harmed": "harmed (baseline hit nothing, controller hit)",
    "unavoidable": "unavoidable (no safe fall region)",
    "recovered": "recovered (no fall)",
    "diverged": "diverged (never counted as safe)",
    "baseline_safe": "baseline safe (no controller)",
    "baseline_hit": "baseline hit an object",
    "falls": "fall triggered",
    "predicted_safe": "predicted safe (chosen candidate, score <= 1)",
    "na_predicted_safe": "predicted safe under No Action",
    "partial_shaping": "partial inertia shaping planned",
}


def group_table(frame: pd.DataFrame, by: str) -> pd.DataFrame:
    """Outcome counts per value of column ``by`` (e.g. ``controller_variant``), as a table."""
    rows = []
    for value, part in frame.groupby(by, sort=True, observed=True):
        counts = outcome_counts(part)
        n = max(counts["pushes"], 1)
        row = {by: value, **counts}
        key = "safe" if "safe" in counts else "predicted_safe"
        row[f"{key} (%)"] = round(100.0 * counts[key] / n, 1)
        rows.append(row)
    return pd.DataFrame(rows)


def strategy_counts(frame: pd.DataFrame) -> pd.DataFrame:
    falls = frame[frame["strategy"] != ""]
    table = falls["strategy"].value_counts().rename_axis("strategy").reset_index(name="pushes")
    if "controller_safe" in frame.columns:
        safe = falls.groupby("strategy")["controller_safe"].mean().mul(100).round(1)
        table["controller safe (%)"] = table["strategy"].map(safe)
    else:
        safe = falls.groupby("strategy")["predicted_safe"].mean().mul(100).round(1)
        table["predicted safe (%)"] = table["strategy"].map(safe)
    return table


def oracle_table(frame: pd.DataFrame) -> pd.DataFrame:
    """Planner vs oracle over the pushes with a control trigger."""
    part = frame[frame["control_triggered"].astype(bool)]
    n = max(len(part), 1)
    rows = [
        ("pushes with a control trigger", len(part)),
        ("some candidate harmless in MJX (oracle)", _count(part["oracle_any_safe"])),
        ("oracle's best candidate harmless", _count(part["oracle_best_safe"])),
        ("planner's choice harmless in MJX", _count(part["planner_choice_safe"])),
        ("planner chose the oracle's best", _count(part["chosen_candidate"] == part["oracle_best_candidate"])),
        ("planner's choice harmful although some candidate is harmless",
         _count(part["oracle_any_safe"] & ~part["planner_choice_safe"].astype(bool))),
    ]
    return pd.DataFrame([{"measure": k, "pushes": v, "%": round(100.0 * v / n, 1)} for k, v in rows])


__all__ = ["COUNT_LABELS", "group_table", "oracle_table", "outcome_counts", "strategy_counts", "tier_of"]
