"""Counts and tables over a results DataFrame (one row per push), for the CLI summary and the report.

Every function here is pure over a pandas DataFrame with the columns of
``mjxfall.store``; the simulated tiers carry one set of outcome columns per
rollout, prefixed ``baseline`` (MJX pass 1, no controller) and ``controller``
(MJX pass 2, the plan executed).

The tables never flatter: every status is counted, a hit counts as a hit
whatever the status, ``delayed`` and ``diverged`` rollouts are never harmless,
and a percentage whose denominator is zero is NaN (shown blank), never 0 or
100. Percentiles are ``np.percentile``'s (linear interpolation) over the
finite values only.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import pandas as pd

#: Rollout statuses, as written by the simulation (``P_status``).
STATUSES = ("fell", "caught", "no_fall", "delayed", "diverged", "unavoidable")
#: What each status means (the report's tables and captions).
STATUS_MEANING = {
    "fell": "touchdown (the robot fell)",
    "caught": "a fall trigger fired, but the robot ended standing at rest (feet on the floor, CoM height in the "
              "nominal band)",
    "no_fall": "no fall trigger at all, standing at rest at the end",
    "delayed": "neither fallen nor standing at rest by the rollout cap (never harmless)",
    "diverged": "non-finite or runaway state (never harmless)",
    "unavoidable": "fell, and the planner found no safe fall region",
}
#: Statuses that are never harmless, whatever was hit.
NEVER_HARMLESS = ("delayed", "diverged")
#: Strategies in the order the tables list them (labels of mjxfall.kernels.strategies.Strategy).
STRATEGY_ORDER = ("NA", "LL", "LR", "TS-L", "TS-R")
NO_PLAN = "no plan"


def tier_of(frame: pd.DataFrame) -> str:
    if "oracle_best_candidate" in frame.columns:
        return "oracle"
    if "controller_status" in frame.columns:
        return "validate"
    return "plan"


# --------------------------------------------------------------------------
# Column access: missing values count as False / NaN / "" (never as a success).


def _count(mask) -> int:
    return int(np.asarray(mask, bool).sum())


def _bool(frame: pd.DataFrame, col: str) -> np.ndarray:
    return frame[col].fillna(False).to_numpy(bool)


def _float(frame: pd.DataFrame, col: str) -> np.ndarray:
    return pd.to_numeric(frame[col], errors="coerce").to_numpy(float)


def _str(frame: pd.DataFrame, col: str) -> np.ndarray:
    return frame[col].fillna("").astype(str).to_numpy(object)


def status(frame: pd.DataFrame, who: str) -> np.ndarray:
    """The ``who`` (baseline | controller) status of every row, as strings ("" where missing)."""
    return _str(frame, f"{who}_status")


def harmless(frame: pd.DataFrame, who: str) -> np.ndarray:
    """No hit and status neither delayed nor diverged (and ``P_harmless`` where the dataset has it).

    The definition is applied on top of the column, so an inconsistent row is
    never counted as harmless.
    """
    ok = ~_bool(frame, f"{who}_hit") & ~np.isin(status(frame, who), NEVER_HARMLESS) & (status(frame, who) != "")
    if f"{who}_harmless" in frame.columns:
        ok &= _bool(frame, f"{who}_harmless")
    return ok


def pct(num, den) -> float:
    """100 num / den rounded to 0.1; NaN when ``den`` is 0 (never 0 % or 100 % of nothing)."""
    return round(100.0 * float(num) / float(den), 1) if den else float("nan")


def _percentiles(values, qs) -> list[float]:
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return [float(np.percentile(v, q)) if len(v) else float("nan") for q in qs]


# --------------------------------------------------------------------------
# Outcome counts


def outcome_counts(frame: pd.DataFrame) -> dict[str, int]:
    """Counts by outcome.

    Validate/oracle tiers: ``pushes``, ``falls`` (fall trigger fired), then
    for ``controller`` and ``baseline`` (prefix P): one count per status
    (``P_fell``, ``P_caught``, ``P_no_fall``, ``P_delayed``, ``P_diverged``,
    ``P_unavoidable``; ``P_other`` only where some status is none of these),
    which together add up to ``pushes``; ``P_hit`` (any status), ``P_safe``
    (fell, hit nothing), ``P_harmless`` (no hit, not delayed or diverged);
    then ``rescued`` and ``harmed``. Plan tier: ``pushes``, ``falls``,
    ``recovered`` (no fall trigger), ``predicted_safe`` (the chosen candidate
    scores <= 1), ``na_predicted_safe``, ``unavoidable``, ``partial_shaping``.
    """
    n = len(frame)
    if tier_of(frame) == "plan":
        return {
            "pushes": n,
            "falls": _count(_bool(frame, "fall_triggered")),
            "recovered": _count(~_bool(frame, "fall_triggered")),
            "predicted_safe": _count(_bool(frame, "predicted_safe")),
            "na_predicted_safe": _count(_bool(frame, "na_predicted_safe")),
            "unavoidable": _count(_bool(frame, "unavoidable")),
            "partial_shaping": _count(_bool(frame, "partial_shaping")),
        }
    out = {"pushes": n, "falls": _count(_bool(frame, "fall_triggered"))}
    for who in ("controller", "baseline"):
        st = status(frame, who)
        for s in STATUSES:
            out[f"{who}_{s}"] = _count(st == s)
        other = _count(~np.isin(st, STATUSES))
        if other:
            out[f"{who}_other"] = other
        hit = _bool(frame, f"{who}_hit")
        out[f"{who}_hit"] = _count(hit)
        out[f"{who}_safe"] = _count(_bool(frame, f"{who}_safe") & ~hit & (st != "diverged"))
        out[f"{who}_harmless"] = _count(harmless(frame, who))
    out["rescued"] = _count(_bool(frame, "rescued"))
    out["harmed"] = _count(_bool(frame, "harmed"))
    return out


def _count_labels() -> dict[str, str]:
    labels = {"pushes": "pushes", "falls": "fall trigger fired"}
    for who, name in (("controller", "controller"), ("baseline", "baseline (no controller)")):
        for s in STATUSES:
            labels[f"{who}_{s}"] = f"{name}: {s} ({STATUS_MEANING[s]})"
        labels[f"{who}_other"] = f"{name}: a status the report does not know"
        labels[f"{who}_hit"] = f"{name}: hit an object (any status)"
        labels[f"{who}_safe"] = f"{name}: safe (fell, hit nothing)"
        labels[f"{who}_harmless"] = f"{name}: harmless (no hit; not delayed, not diverged)"
    labels.update({
        "rescued": "rescued (baseline hit; controller harmless: fell without a hit, or caught)",
        "harmed": "harmed (baseline hit nothing, controller hit)",
        "recovered": "recovered (no fall trigger)",
        "predicted_safe": "predicted safe (chosen candidate, score <= 1)",
        "na_predicted_safe": "predicted safe under No Action",
        "unavoidable": "unavoidable (no safe fall region)",
        "partial_shaping": "partial inertia shaping planned",
    })
    return labels


#: Display labels of the keys of ``outcome_counts``.
COUNT_LABELS = _count_labels()


def status_table(frame: pd.DataFrame) -> pd.DataFrame:
    """Every status side by side for the baseline and the controller (simulated tiers), with the hits in each.

    Rows: each status (and ``other`` if any), then ``all``. Columns: the
    status, what it means, and per rollout its count, % of pushes and how many
    of those rollouts hit an object.
    """
    n = len(frame)
    st = {who: status(frame, who) for who in ("baseline", "controller")}
    hit = {who: _bool(frame, f"{who}_hit") for who in ("baseline", "controller")}
    names = list(STATUSES)
    if any((~np.isin(s, STATUSES)).any() for s in st.values()):
        names.append("other")
    rows = []
    for name in names:
        row = {"status": name, "meaning": STATUS_MEANING.get(name, "a status the report does not know")}
        for who in ("baseline", "controller"):
            sel = ~np.isin(st[who], STATUSES) if name == "other" else st[who] == name
            row[who] = _count(sel)
            row[f"{who} %"] = pct(_count(sel), n)
            row[f"{who}: of which hit"] = _count(sel & hit[who])
        rows.append(row)
    total = {"status": "all", "meaning": "every push"}
    for who in ("baseline", "controller"):
        total.update({who: n, f"{who} %": pct(n, n), f"{who}: of which hit": _count(hit[who])})
    rows.append(total)
    return pd.DataFrame(rows)


def group_table(frame: pd.DataFrame, by: str) -> pd.DataFrame:
    """Outcome counts per value of column ``by`` (e.g. ``controller_variant``), as a table."""
    rows = []
    for value, part in frame.groupby(by, sort=True, observed=True):
        counts = outcome_counts(part)
        n = counts["pushes"]
        row = {by: value, **counts}
        if "controller_harmless" in counts:
            row["controller harmless (%)"] = pct(counts["controller_harmless"], n)
            row["controller hit (%)"] = pct(counts["controller_hit"], n)
        else:
            row["predicted_safe (%)"] = pct(counts["predicted_safe"], n)
        rows.append(row)
    return pd.DataFrame(rows)


def strategy_counts(frame: pd.DataFrame) -> pd.DataFrame:
    strategy = frame["strategy"].fillna("").astype(str)
    falls = frame[strategy != ""]
    table = falls["strategy"].astype(str).value_counts().rename_axis("strategy").reset_index(name="pushes")
    by = falls["strategy"].astype(str).to_numpy(object)
    if "controller_status" in frame.columns:
        ok, hit = harmless(falls, "controller"), _bool(falls, "controller_hit")
        table["controller harmless (%)"] = [pct(_count(ok[by == s]), _count(by == s)) for s in table["strategy"]]
        table["controller hit (%)"] = [pct(_count(hit[by == s]), _count(by == s)) for s in table["strategy"]]
    else:
        safe = _bool(falls, "predicted_safe")
        table["predicted safe (%)"] = [pct(_count(safe[by == s]), _count(by == s)) for s in table["strategy"]]
    return table


# --------------------------------------------------------------------------
# Fidelity: how far the planner's predictions and the triggers are from MJX.


def variant_keys(frame: pd.DataFrame) -> list[str]:
    """The ablation columns with several values (``planner_variant``, ``controller_variant``)."""
    return [c for c in ("planner_variant", "controller_variant")
            if c in frame.columns and frame[c].nunique(dropna=False) > 1]


def _strategies(values) -> list[str]:
    present = [str(v) for v in pd.unique(np.asarray(values, object))]
    known = [s for s in STRATEGY_ORDER if s in present]
    return known + sorted(s for s in present if s not in STRATEGY_ORDER and s != "") + (
        [""] if "" in present else [])


def by_strategy(frame: pd.DataFrame, measure: Callable[[pd.DataFrame], dict], *, no_plan: bool = True) -> pd.DataFrame:
    """``measure`` of every group: per ablation variant (where several), all pushes, then each chosen strategy.

    Columns: the variant columns, ``strategy`` ("all", a strategy, or "no
    plan" for the pushes without one, left out when ``no_plan`` is False),
    then the keys of ``measure``'s dict.
    """
    keys = variant_keys(frame)
    parts = frame.groupby(keys, sort=True, observed=True, dropna=False) if keys else [((), frame)]
    rows = []
    for value, part in parts:
        value = value if isinstance(value, tuple) else (value,)
        head = dict(zip(keys, value))
        rows.append({**head, "strategy": "all", **measure(part)})
        strategy = _str(part, "strategy")
        for s in _strategies(strategy):
            if s == "" and not no_plan:
                continue
            rows.append({**head, "strategy": s or NO_PLAN, **measure(part[strategy == s])})
    return pd.DataFrame(rows)


#: The two prediction errors: column, what is compared.
ERRORS = {
    "na": ("na_prediction_error_deg", "No Action: the planner's prediction vs the baseline (MJX pass 1)"),
    "chosen": ("prediction_error_deg", "chosen strategy: the planner's prediction vs the controller (MJX pass 2)"),
}


def error_stats(values) -> dict:
    """|error| over the finite values: ``pushes`` (how many), median, p90 and max (deg; NaN without any)."""
    v = np.abs(np.asarray(values, float))
    v = v[np.isfinite(v)]
    median, p90 = _percentiles(v, (50, 90))
    return {"pushes": int(len(v)), "|error| median (deg)": median, "|error| p90 (deg)": p90,
            "|error| max (deg)": float(v.max()) if len(v) else float("nan")}


def prediction_error_table(frame: pd.DataFrame, which: str = "chosen") -> pd.DataFrame:
    """|wrap(predicted - actual)| of ``which`` ("na" | "chosen", see ``ERRORS``) by variant and strategy."""
    col = ERRORS[which][0]
    return by_strategy(frame, lambda part: error_stats(_float(part, col)), no_plan=False)


def error_by_direction(frame: pd.DataFrame, which: str = "chosen", max_directions: int = 72) -> pd.DataFrame:
    """|error| per push direction (the error cone): ``push_direction_deg``, ``pushes``, median, p90.

    Directions are the grid's (mod 360, rounded to 1e-6 deg); with more than
    ``max_directions`` distinct ones (jitter), 10-degree bins, named by their
    centre. Directions without a finite error are left out.
    """
    err = np.abs(_float(frame, ERRORS[which][0]))
    d = np.round(np.mod(_float(frame, "push_direction_deg"), 360.0), 6)
    if len(np.unique(d[np.isfinite(d)])) > max_directions:
        d = np.floor(d / 10.0) * 10.0 + 5.0
    keep = np.isfinite(err) & np.isfinite(d)
    rows = []
    for value in np.unique(d[keep]):
        sel = err[keep & (d == value)]
        median, p90 = _percentiles(sel, (50, 90))
        rows.append({"push_direction_deg": float(value), "pushes": int(len(sel)), "|error| median (deg)": median,
                     "|error| p90 (deg)": p90})
    return pd.DataFrame(rows, columns=["push_direction_deg", "pushes", "|error| median (deg)", "|error| p90 (deg)"])


def trigger_stats(frame: pd.DataFrame) -> dict:
    """Fall-trigger fidelity against the baseline (MJX pass 1).

    False alarm: the fall trigger fired but the baseline did not fall
    (``baseline_fell`` False: caught, no fall, delayed or diverged). Missed:
    the baseline fell without a fall trigger. Lead time: baseline touchdown
    minus fall trigger time, over the triggers followed by a baseline fall
    (s; median, p10, p90).
    """
    trig, fell = _bool(frame, "fall_triggered"), _bool(frame, "baseline_fell")
    lead = (_float(frame, "baseline_touchdown_time_s") - _float(frame, "fall_trigger_time_s"))[trig & fell]
    p10, median, p90 = _percentiles(lead, (10, 50, 90))
    return {
        "pushes": len(frame),
        "fall triggers": _count(trig),
        "false alarms": _count(trig & ~fell),
        "false alarms (% of triggers)": pct(_count(trig & ~fell), _count(trig)),
        "baseline falls missed (no trigger)": _count(~trig & fell),
        "triggers followed by a fall": _count(trig & fell),
        "lead time median (s)": median,
        "lead time p10 (s)": p10,
        "lead time p90 (s)": p90,
    }


def trigger_table(frame: pd.DataFrame) -> pd.DataFrame:
    """``trigger_stats`` by variant and chosen strategy."""
    return by_strategy(frame, trigger_stats)


def safety_stats(frame: pd.DataFrame) -> dict:
    """Predicted safe but hit, for the chosen strategy (vs the controller) and No Action (vs the baseline); harm."""
    ps, ch = _bool(frame, "predicted_safe"), _bool(frame, "controller_hit")
    nps, bh = _bool(frame, "na_predicted_safe"), _bool(frame, "baseline_hit")
    return {
        "pushes": len(frame),
        "predicted safe": _count(ps),
        "predicted safe, controller hit": _count(ps & ch),
        "predicted safe but hit (% of predicted safe)": pct(_count(ps & ch), _count(ps)),
        "NA predicted safe": _count(nps),
        "NA predicted safe, baseline hit": _count(nps & bh),
        "NA predicted safe but hit (% of NA predicted safe)": pct(_count(nps & bh), _count(nps)),
        "harmed": _count(_bool(frame, "harmed")),
        "rescued": _count(_bool(frame, "rescued")),
    }


def safety_table(frame: pd.DataFrame) -> pd.DataFrame:
    """``safety_stats`` by variant and chosen strategy."""
    return by_strategy(frame, safety_stats)


def _list(value) -> list:
    if value is None or pd.api.types.is_scalar(value):
        return []
    return list(value)


def best_rejected(frame: pd.DataFrame) -> np.ndarray:
    """Per row: the oracle's best candidate was rejected by the planner.

    From ``oracle_candidate_rejected`` at ``oracle_best_candidate`` (non-empty:
    rejected), else from ``oracle_best_rejected`` where only that is there.
    """
    if "oracle_candidate_rejected" not in frame.columns:
        return _str(frame, "oracle_best_rejected") != ""
    best = pd.to_numeric(frame["oracle_best_candidate"], errors="coerce").fillna(-1).to_numpy(int)
    out = np.zeros(len(frame), bool)
    for i, (b, rejected) in enumerate(zip(best, frame["oracle_candidate_rejected"])):
        rejected = _list(rejected)
        out[i] = 0 <= b < len(rejected) and str(rejected[b] or "") != ""
    return out


def oracle_stats(frame: pd.DataFrame) -> dict:
    """Rescue rate among the rescuable pushes and planner regret (oracle tier)."""
    rescuable, rescued = _bool(frame, "rescuable"), _bool(frame, "rescued")
    trig, regret = _bool(frame, "control_triggered"), _bool(frame, "planner_regret")
    return {
        "pushes": len(frame),
        "rescuable": _count(rescuable),
        "rescued of the rescuable": _count(rescued & rescuable),
        "rescue rate among rescuable (%)": pct(_count(rescued & rescuable), _count(rescuable)),
        "control triggers": _count(trig),
        "planner regret": _count(regret),
        "regret (% of control triggers)": pct(_count(regret), _count(trig)),
        "oracle's best rejected by the planner": _count(best_rejected(frame) & trig),
    }


def oracle_fidelity_table(frame: pd.DataFrame) -> pd.DataFrame:
    """``oracle_stats`` by variant and chosen strategy."""
    return by_strategy(frame, oracle_stats)


def oracle_table(frame: pd.DataFrame) -> pd.DataFrame:
    """Planner vs oracle over the pushes with a control trigger (% of those pushes)."""
    part = frame[_bool(frame, "control_triggered")]
    n = len(part)
    best = pd.to_numeric(part["oracle_best_candidate"], errors="coerce").fillna(-1).to_numpy(int)
    chosen = pd.to_numeric(part["chosen_candidate"], errors="coerce").fillna(-2).to_numpy(int)
    rows = [
        ("pushes with a control trigger", n),
        ("some candidate harmless in MJX (oracle)", _count(_bool(part, "oracle_any_harmless"))),
        ("rescuable (baseline hit, some candidate harmless)", _count(_bool(part, "rescuable"))),
        ("oracle's best candidate harmless", _count(_bool(part, "oracle_best_harmless"))),
        ("oracle's best rejected by the planner", _count(best_rejected(part))),
        ("planner's choice harmless in MJX", _count(_bool(part, "planner_choice_harmless"))),
        ("planner chose the oracle's best", _count((best >= 0) & (chosen == best))),
        ("planner regret: its choice harmful although some candidate is harmless",
         _count(_bool(part, "planner_regret"))),
    ]
    return pd.DataFrame([{"measure": k, "pushes": v, "%": pct(v, n)} for k, v in rows])


def oracle_candidate_table(frame: pd.DataFrame) -> pd.DataFrame:
    """The oracle's candidates over the pushes with a control trigger, the planner's rejected ones included.

    A candidate counts as simulated where its ``oracle_candidate_status`` is
    non-empty; rejection reasons are the ``+``-separated words of
    ``oracle_candidate_rejected``. % of the simulated candidates.
    """
    part = frame[_bool(frame, "control_triggered")]
    simulated = rejected = harmless_rejected = 0
    reasons: dict[str, int] = {}
    for st, rej, ok in zip(part["oracle_candidate_status"], part["oracle_candidate_rejected"],
                           part["oracle_candidate_harmless"]):
        st, rej, ok = _list(st), _list(rej), _list(ok)
        for k, s in enumerate(st):
            if not s:
                continue
            simulated += 1
            why = str(rej[k] or "") if k < len(rej) else ""
            if why:
                rejected += 1
                harmless_rejected += bool(ok[k]) if k < len(ok) else 0
                for word in why.split("+"):
                    reasons[word] = reasons.get(word, 0) + 1
    rows = [
        ("candidates simulated", simulated),
        ("harmless candidates", int(pd.to_numeric(part["oracle_n_harmless"]).fillna(0).sum())),
        ("allowed by the planner", simulated - rejected),
        ("rejected by the planner", rejected),
        *((f"rejected: {word}", count) for word, count in sorted(reasons.items())),
        ("rejected by the planner, harmless in MJX", harmless_rejected),
    ]
    return pd.DataFrame([{"measure": k, "candidates": v, "%": pct(v, simulated)} for k, v in rows])


__all__ = ["COUNT_LABELS", "ERRORS", "STATUSES", "STATUS_MEANING", "best_rejected", "by_strategy",
           "error_by_direction", "error_stats", "group_table", "harmless", "oracle_candidate_table",
           "oracle_fidelity_table", "oracle_stats", "oracle_table", "outcome_counts", "pct", "prediction_error_table",
           "safety_stats", "safety_table", "status", "status_table", "strategy_counts", "tier_of", "trigger_stats",
           "trigger_table", "variant_keys"]
