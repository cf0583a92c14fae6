"""The report never flatters: outcome classes, status counts and the Fidelity section, on synthetic frames.

Every expected number below is computed by hand from the eight rows of
``validate_frame`` (percentiles as np.percentile's default, linear
interpolation: p of n sorted values is at index p/100 * (n - 1)).

The rows (b = baseline, c = controller; "hit" marks a hit):

| row | push | strategy | b status     | c status        | trigger t | b touchdown | NA err | err |
| --- | ---- | -------- | ------------ | --------------- | --------- | ----------- | ------ | --- |
| 0   | 0    | NA       | fell hit     | fell hit        | 0.2       | 1.0         | 10     | -10 |
| 1   | 0    | TS-L     | fell hit     | caught          | 0.3       | 1.1         | -20    | NaN |
| 2   | 90   | TS-L     | fell         | fell            | 0.25      | 0.9         | 30     | 15  |
| 3   | 90   | LL       | caught       | delayed hit     | 0.2       | NaN         | NaN    | NaN |
| 4   | 180  | LL       | fell         | fell hit        | 0.4       | 1.3         | 40     | -25 |
| 5   | 180  | (none)   | no_fall      | no_fall         | no trigger| NaN         | NaN    | NaN |
| 6   | 270  | NA       | diverged     | diverged hit    | 0.1       | NaN         | NaN    | NaN |
| 7   | 270  | TS-R     | unavoidable hit | unavoidable  | 0.5       | 1.5         | -50    | 60  |
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mjxfall import store
from mjxfall.report import build, plots, tables
from tests.test_store import synthetic_config

NEVER_HARMLESS = ("delayed", "diverged")


def _outcome(prefix: str, status, hit) -> dict:
    status, hit = np.asarray(status, object), np.asarray(hit, bool)
    fell = np.isin(status, ("fell", "unavoidable"))
    return {
        f"{prefix}_status": status,
        f"{prefix}_fell": fell,
        f"{prefix}_caught": status == "caught",
        f"{prefix}_safe": fell & ~hit & (status != "diverged"),
        f"{prefix}_harmless": ~hit & ~np.isin(status, NEVER_HARMLESS),
        f"{prefix}_hit": hit,
        f"{prefix}_hit_object": np.where(hit, 0, -1).astype(np.int32),
        f"{prefix}_hit_object_name": np.where(hit, "box", ""),
        f"{prefix}_hit_body_name": np.where(hit, "trunk", ""),
        f"{prefix}_hit_time_s": np.where(hit, 0.9, np.nan),
        f"{prefix}_hit_speed_mps": np.where(hit, 1.5, np.nan),
        f"{prefix}_hit_energy_j": np.where(hit, 40.0, np.nan),
        f"{prefix}_direction_deg": np.where(fell, 10.0, np.nan),
        f"{prefix}_end_time_s": np.full(len(status), 2.5),
        f"{prefix}_at_rest": status != "delayed",
    }


def validate_frame() -> pd.DataFrame:
    nan = np.nan
    b_status = ["fell", "fell", "fell", "caught", "fell", "no_fall", "diverged", "unavoidable"]
    b_hit = [True, True, False, False, False, False, False, True]
    c_status = ["fell", "caught", "fell", "delayed", "fell", "no_fall", "diverged", "unavoidable"]
    c_hit = [True, False, False, True, True, False, True, False]
    strategy = ["NA", "TS-L", "TS-L", "LL", "LL", "", "NA", "TS-R"]
    trig = np.array(strategy) != ""
    n = len(strategy)
    data = {
        "push_id": np.arange(n, dtype=np.int64),
        "push_direction_deg": [0.0, 0.0, 90.0, 90.0, 180.0, 180.0, 270.0, 270.0],
        "push_force_n": [300.0, 400.0] * 4,
        "push_duration_s": np.full(n, 0.1),
        "push_height_m": np.full(n, 0.7),
        "fall_triggered": trig,
        "fall_trigger_time_s": [0.2, 0.3, 0.25, 0.2, 0.4, nan, 0.1, 0.5],
        "control_triggered": trig,
        "control_trigger_time_s": np.where(trig, 0.35, nan),
        "unavoidable": np.array(b_status) == "unavoidable",
        "strategy": strategy,
        "chosen_candidate": np.where(trig, 0, -1).astype(np.int32),
        "step_target_x_m": [nan, 0.3, 0.2, nan, nan, nan, nan, -0.1],
        "step_target_y_m": [nan, 0.1, 0.25, nan, nan, nan, nan, -0.2],
        "predicted_direction_deg": [5.0, 20.0, 100.0, 95.0, 170.0, nan, 265.0, 280.0],
        "predicted_safe": [True, True, True, True, False, False, False, False],
        "na_direction_deg": [0.0, 10.0, 90.0, 90.0, 180.0, nan, 270.0, 270.0],
        "na_predicted_safe": [True, False, True, False, True, False, False, False],
        "candidate_direction_deg": [np.array([0.0, 45.0, 90.0], np.float32)] * n,
        "candidate_score": [np.array([0.5, 1.5, 0.9], np.float32)] * n,
        "candidate_valid": [np.array([True, True, False])] * n,
        **_outcome("baseline", b_status, b_hit),
        **_outcome("controller", c_status, c_hit),
        "baseline_touchdown_time_s": [1.0, 1.1, 0.9, nan, 1.3, nan, nan, 1.5],
        "controller_touchdown_time_s": [1.0, nan, 1.0, nan, 1.2, nan, nan, 1.4],
        "na_prediction_error_deg": [10.0, -20.0, 30.0, nan, 40.0, nan, nan, -50.0],
        "prediction_error_deg": [-10.0, nan, 15.0, nan, -25.0, nan, nan, 60.0],
        "model": "asimo_like",
        "scene": "two_objects",
        "planner_variant": "default",
    }
    frame = pd.DataFrame(data)
    b_harmless, c_harmless = frame["baseline_harmless"], frame["controller_harmless"]
    frame["rescued"] = frame["baseline_hit"] & c_harmless
    frame["harmed"] = ~frame["baseline_hit"] & frame["controller_hit"]
    assert frame["rescued"].tolist() == [False, True, False, False, False, False, False, True]
    assert frame["harmed"].tolist() == [False, False, False, True, True, False, True, False]
    assert b_harmless.sum() == 4
    return frame


def oracle_frame() -> pd.DataFrame:
    """validate_frame plus the oracle's three candidates per triggered push (none for row 5)."""
    frame = validate_frame()
    harmless = {0: [False, False, True], 1: [True, False, False], 2: [True, False, False], 3: [False] * 3,
                4: [False, False, True], 6: [False] * 3, 7: [True, False, False]}
    rejected = {i: ["", "", "incomplete"] for i in harmless}
    rejected[0] = ["", "not_allowable+incomplete", "incomplete"]
    best = {0: 2, 1: 0, 2: 0, 3: 0, 4: 2, 6: 0, 7: 0}
    chosen = {0: 0, 1: 0, 2: 0, 3: 0, 4: 1, 6: 0, 7: 0}
    rows = range(len(frame))
    frame["chosen_candidate"] = np.array([chosen.get(i, -1) for i in rows], np.int32)
    frame["oracle_n_simulated"] = np.array([3 if i in harmless else 0 for i in rows], np.int32)
    frame["oracle_n_harmless"] = np.array([sum(harmless.get(i, [])) for i in rows], np.int32)
    frame["oracle_any_harmless"] = frame["oracle_n_harmless"] > 0
    frame["rescuable"] = frame["baseline_hit"] & frame["oracle_any_harmless"]
    frame["oracle_best_candidate"] = np.array([best.get(i, -1) for i in rows], np.int32)
    frame["oracle_best_strategy"] = np.where(frame["oracle_best_candidate"] >= 0, "NA", "")
    frame["oracle_best_harmless"] = [i in harmless and harmless[i][best[i]] for i in rows]
    frame["planner_choice_harmless"] = [i in harmless and harmless[i][chosen[i]] for i in rows]
    frame["planner_regret"] = ~frame["planner_choice_harmless"] & frame["oracle_any_harmless"]
    frame["oracle_candidate_status"] = [["fell"] * 3 if i in harmless else [] for i in rows]
    frame["oracle_candidate_harmless"] = [harmless.get(i, []) for i in rows]
    frame["oracle_candidate_hit"] = [[not h for h in harmless.get(i, [])] for i in rows]
    frame["oracle_candidate_direction_deg"] = [[0.0, 45.0, 90.0] if i in harmless else [] for i in rows]
    frame["oracle_candidate_rejected"] = [rejected.get(i, []) for i in rows]
    frame["oracle_n_planner_valid"] = np.array([sum(r == "" for r in rejected.get(i, [])) for i in rows], np.int32)
    frame["oracle_best_rejected"] = [rejected[i][best[i]] if i in best else "" for i in rows]
    frame["oracle_candidate_score"] = [[0.5, 1.2, 0.8] if i in harmless else [] for i in rows]
    frame["oracle_step_target_x_m"] = np.nan
    frame["oracle_step_target_y_m"] = np.nan
    # planner choice harmless <=> the controller (which ran the planner's choice) harmless, on triggered rows
    assert (frame["planner_choice_harmless"] == (frame["controller_harmless"] & frame["control_triggered"])).all()
    assert frame["rescuable"].tolist() == [True, True, False, False, False, False, False, True]
    assert frame["planner_regret"].tolist() == [True, False, False, False, True, False, False, False]
    return frame


def manifest(objects=None, controller="placement") -> store.Manifest:
    """The typed manifest of the synthetic frames' sweep (scene two_objects; no model file is read)."""
    config = synthetic_config("synthetic", forces=(300.0, 400.0), directions=(0.0, 90.0, 180.0, 270.0),
                              tier="validate", objects=objects or [], controller=controller, scene="two_objects")
    return store.Manifest(config, versions={"mjxfall": "0.1.0"}, device={"platform": "cpu", "kind": "cpu",
                                                                         "count": 1})


def _row(frame, strategy):
    return frame[frame["strategy"] == strategy].iloc[0]


# --------------------------------------------------------------------------
# Outcome classes and counts


def test_a_hit_is_a_hit_whatever_the_status():
    statuses = ["delayed", "caught", "no_fall", "diverged", "fell", "unavoidable"]
    frame = pd.DataFrame({"controller_status": statuses, "controller_hit": [True] * len(statuses)})
    assert build.outcome_class(frame, "controller").tolist() == ["hit"] * len(statuses)


def test_every_status_gets_its_class():
    statuses = ["fell", "caught", "no_fall", "delayed", "diverged", "unavoidable", "ok"]
    frame = pd.DataFrame({"baseline_status": statuses, "baseline_hit": [False] * len(statuses)})
    assert build.outcome_class(frame, "baseline").tolist() == [
        "safe", "caught", "no fall", "delayed", "diverged", "unavoidable", "unknown"]
    got = build.outcome_class(validate_frame(), "controller").tolist()
    assert got == ["hit", "caught", "safe", "hit", "hit", "no fall", "hit", "unavoidable"]
    assert set(build.OUTCOME_CLASSES) <= set(build.CLASS_MEANING)


def test_every_class_has_its_own_colour_and_the_legend_shows_every_class():
    colours = [plots.OUTCOME_COLOURS[c] for c in build.OUTCOME_CLASSES]
    assert len(set(colours)) == len(colours)
    assert plots.OUTCOME_COLOURS["hit"] == "#c0392b"
    import matplotlib.pyplot as plt
    from matplotlib.colors import to_rgba

    # one cell, two safe pushes and one hit: the majority would hide the hit, the split map shows it
    fig = plt.figure()
    ax = fig.add_subplot(1, 1, 1, projection="polar")
    plots.polar_category_map(ax, [0.0, 0.0, 0.0], [300.0] * 3, np.array(["safe", "safe", "hit"], object),
                             plots.OUTCOME_COLOURS, "t", split=True, legend_keys=build.OUTCOME_CLASSES)
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend == ["hit (1)", "diverged (0)", "delayed (0)", "caught (0)", "no fall (0)", "unavoidable (0)",
                      "safe (2)"]
    faces = [tuple(p.get_facecolor()) for p in ax.patches if p.get_fill()]
    assert to_rgba(plots.OUTCOME_COLOURS["hit"]) in faces and to_rgba(plots.OUTCOME_COLOURS["safe"]) in faces
    widths = sorted(p.get_width() for p in ax.patches if p.get_fill())
    assert widths[1] == pytest.approx(2 * widths[0])  # slices in proportion to the pushes
    plt.close(fig)


def test_outcome_counts_count_every_status_exactly():
    counts = tables.outcome_counts(validate_frame())
    expected = {
        "pushes": 8, "falls": 7,
        "controller_fell": 3, "controller_caught": 1, "controller_no_fall": 1, "controller_delayed": 1,
        "controller_diverged": 1, "controller_unavoidable": 1, "controller_hit": 4, "controller_safe": 2,
        "controller_harmless": 4,
        "baseline_fell": 4, "baseline_caught": 1, "baseline_no_fall": 1, "baseline_delayed": 0,
        "baseline_diverged": 1, "baseline_unavoidable": 1, "baseline_hit": 3, "baseline_safe": 2,
        "baseline_harmless": 4,
        "rescued": 2, "harmed": 3,
    }
    assert counts == expected
    assert set(counts) <= set(tables.COUNT_LABELS)


def test_harmless_never_trusts_an_inconsistent_column():
    frame = validate_frame()
    frame["controller_harmless"] = True  # a delayed, diverged or hitting rollout is still not harmless
    assert tables.outcome_counts(frame)["controller_harmless"] == 4


def test_unknown_status_is_counted_not_dropped():
    frame = validate_frame()
    frame.loc[5, "controller_status"] = "ok"
    counts = tables.outcome_counts(frame)
    assert counts["controller_no_fall"] == 0 and counts["controller_other"] == 1
    assert sum(counts[f"controller_{s}"] for s in (*tables.STATUSES, "other")) == 8
    table = tables.status_table(frame).set_index("status")
    assert table.loc["other", "controller"] == 1 and table.loc["all", "controller"] == 8


def test_status_table_shows_the_hits_in_every_status():
    table = tables.status_table(validate_frame()).set_index("status")
    assert table["controller"].tolist() == [3, 1, 1, 1, 1, 1, 8]
    assert table["controller: of which hit"].tolist() == [2, 0, 0, 1, 1, 0, 4]
    assert table["baseline"].tolist() == [4, 1, 1, 0, 1, 1, 8]
    assert table["baseline: of which hit"].tolist() == [2, 0, 0, 0, 0, 1, 3]
    assert table.loc["fell", "baseline %"] == 50.0


def test_group_table_by_controller_variant():
    frame = validate_frame()
    both = pd.concat([frame.assign(controller_variant="placement"), frame.assign(controller_variant="none")],
                     ignore_index=True)
    both.loc[both["controller_variant"] == "none", "controller_hit"] = True
    table = tables.group_table(both, "controller_variant")
    assert table["controller_variant"].tolist() == ["none", "placement"]
    assert table["pushes"].tolist() == [8, 8] and table["controller_hit"].tolist() == [8, 4]
    assert table["controller harmless (%)"].tolist() == [0.0, 50.0]
    assert table["controller_delayed"].tolist() == [1, 1]


# --------------------------------------------------------------------------
# Fidelity tables


def test_prediction_error_tables_by_strategy():
    frame = validate_frame()
    na = tables.prediction_error_table(frame, "na").set_index("strategy")
    # |NA error| = 10, 20, 30, 40, 50: median 30, p90 at index 3.6 = 40 + 0.6 * 10 = 46
    assert na.loc["all"].tolist() == pytest.approx([5, 30.0, 46.0, 50.0])
    assert na.index.tolist() == ["all", "NA", "LL", "TS-L", "TS-R"]  # no "no plan" row: it has no prediction
    assert na.loc["TS-L"].tolist() == pytest.approx([2, 25.0, 29.0, 30.0])  # 20, 30
    chosen = tables.prediction_error_table(frame, "chosen").set_index("strategy")
    # |error| = 10, 15, 25, 60: median 20, p90 at index 2.7 = 25 + 0.7 * 35 = 49.5
    assert chosen.loc["all"].tolist() == pytest.approx([4, 20.0, 49.5, 60.0])
    assert chosen.loc["TS-L"].tolist() == pytest.approx([1, 15.0, 15.0, 15.0])
    assert chosen.loc["TS-R"].tolist() == pytest.approx([1, 60.0, 60.0, 60.0])


def test_prediction_error_by_controller_variant():
    frame = validate_frame()
    other = frame.assign(controller_variant="none", prediction_error_deg=frame["prediction_error_deg"] * 2)
    both = pd.concat([frame.assign(controller_variant="placement"), other], ignore_index=True)
    table = tables.prediction_error_table(both, "chosen")
    assert "controller_variant" in table.columns
    overall = table[table["strategy"] == "all"].set_index("controller_variant")
    assert overall.loc["placement", "|error| median (deg)"] == pytest.approx(20.0)
    assert overall.loc["none", "|error| median (deg)"] == pytest.approx(40.0)
    assert overall.loc["none", "|error| max (deg)"] == pytest.approx(120.0)


def test_error_cone_by_push_direction():
    cone = tables.error_by_direction(validate_frame(), "na").set_index("push_direction_deg")
    assert cone.index.tolist() == [0.0, 90.0, 180.0, 270.0]
    assert cone.loc[0.0].tolist() == pytest.approx([2, 15.0, 19.0])  # 10, 20
    assert cone.loc[270.0].tolist() == pytest.approx([1, 50.0, 50.0])
    chosen = tables.error_by_direction(validate_frame(), "chosen")
    assert chosen["|error| median (deg)"].tolist() == pytest.approx([10.0, 15.0, 25.0, 60.0])


def test_fall_trigger_false_alarms_and_lead_time():
    table = tables.trigger_table(validate_frame()).set_index("strategy")
    row = table.loc["all"]
    assert row["fall triggers"] == 7 and row["false alarms"] == 2  # rows 3 (caught) and 6 (diverged)
    assert row["false alarms (% of triggers)"] == pytest.approx(28.6)
    assert row["baseline falls missed (no trigger)"] == 0 and row["triggers followed by a fall"] == 5
    # leads 0.8, 0.8, 0.65, 0.9, 1.0 -> sorted 0.65, 0.8, 0.8, 0.9, 1.0
    assert row["lead time median (s)"] == pytest.approx(0.8)
    assert row["lead time p10 (s)"] == pytest.approx(0.71)
    assert row["lead time p90 (s)"] == pytest.approx(0.96)
    assert table.loc["NA", "false alarms"] == 1 and table.loc["NA", "false alarms (% of triggers)"] == 50.0
    assert table.loc["no plan", "fall triggers"] == 0
    assert np.isnan(table.loc["no plan", "false alarms (% of triggers)"])  # 0 of 0 is no percentage
    missed = validate_frame()
    missed.loc[5, "baseline_fell"] = True
    assert tables.trigger_stats(missed)["baseline falls missed (no trigger)"] == 1


def test_predicted_safe_but_hit_harm_and_rescue():
    table = tables.safety_table(validate_frame()).set_index("strategy")
    row = table.loc["all"]
    assert row["predicted safe"] == 4 and row["predicted safe, controller hit"] == 2
    assert row["predicted safe but hit (% of predicted safe)"] == 50.0
    assert row["NA predicted safe"] == 3 and row["NA predicted safe, baseline hit"] == 1
    assert row["NA predicted safe but hit (% of NA predicted safe)"] == pytest.approx(33.3)
    assert row["harmed"] == 3 and row["rescued"] == 2
    assert table.loc["NA", "predicted safe but hit (% of predicted safe)"] == 100.0
    assert table.loc["TS-L", "predicted safe but hit (% of predicted safe)"] == 0.0
    assert np.isnan(table.loc["TS-R", "predicted safe but hit (% of predicted safe)"])


def test_oracle_rescue_rate_regret_and_rejected_best():
    frame = oracle_frame()
    table = tables.oracle_fidelity_table(frame).set_index("strategy")
    row = table.loc["all"]
    assert row["rescuable"] == 3 and row["rescued of the rescuable"] == 2
    assert row["rescue rate among rescuable (%)"] == pytest.approx(66.7)
    assert row["control triggers"] == 7 and row["planner regret"] == 2
    assert row["regret (% of control triggers)"] == pytest.approx(28.6)
    assert row["oracle's best rejected by the planner"] == 2  # rows 0 and 4: best candidate 2, "incomplete"
    assert table.loc["NA", "rescue rate among rescuable (%)"] == 0.0 and table.loc["NA", "planner regret"] == 1
    assert tables.best_rejected(frame).tolist() == [True, False, False, False, True, False, False, False]
    only_column = frame.drop(columns=["oracle_candidate_rejected"])
    assert tables.best_rejected(only_column).tolist() == tables.best_rejected(frame).tolist()

    overall = tables.oracle_table(frame).set_index("measure")["pushes"]
    assert overall["pushes with a control trigger"] == 7
    assert overall["some candidate harmless in MJX (oracle)"] == 5
    assert overall["rescuable (baseline hit, some candidate harmless)"] == 3
    assert overall["oracle's best candidate harmless"] == 5
    assert overall["oracle's best rejected by the planner"] == 2
    assert overall["planner's choice harmless in MJX"] == 3
    assert overall["planner chose the oracle's best"] == 5
    assert overall["planner regret: its choice harmful although some candidate is harmless"] == 2

    cands = tables.oracle_candidate_table(frame).set_index("measure")["candidates"]
    triggered = frame[frame["control_triggered"].astype(bool)]
    assert cands["candidates simulated"] == 21 == int(triggered["oracle_n_simulated"].sum())
    assert cands["harmless candidates"] == 5
    assert cands["rejected by the planner"] == 8 and cands["allowed by the planner"] == 13
    assert int(triggered["oracle_n_planner_valid"].sum()) == 13
    assert cands["rejected: incomplete"] == 8 and cands["rejected: not_allowable"] == 1
    assert cands["rejected by the planner, harmless in MJX"] == 2


# --------------------------------------------------------------------------
# Sections, metadata and rendering


def test_pictures_pick_rescued_harmed_delayed_and_caught():
    frame = validate_frame()
    picks = [(why, int(row["push_id"])) for why, row in build._pick_rows(frame, "validate")]
    # row 1 is rescued and caught, row 3 harmed and delayed: one picture each, both reasons named
    assert picks == [("rescued, controller caught", 1), ("harmed, controller delayed", 3), ("strategy TS-L", 2),
                     ("strategy TS-R", 7), ("strategy LL", 4), ("strategy NA", 0)]
    frame.loc[1, "rescued"] = False
    frame.loc[3, "harmed"] = False
    picks = [(why, int(row["push_id"])) for why, row in build._pick_rows(frame, "validate")]
    assert picks[:4] == [("rescued", 7), ("harmed", 4), ("controller delayed", 3), ("controller caught", 1)]


def test_fidelity_section_plan_tier_says_it_needs_mjx():
    sec = build.fidelity_section(validate_frame(), "plan")
    assert sec.title == "Fidelity" and not sec.tables and not sec.images
    assert any("MJX" in note for note in sec.notes)


@pytest.mark.parametrize("tier", ["validate", "oracle"])
def test_build_sections_have_fidelity_and_render(tier):
    frame = oracle_frame() if tier == "oracle" else validate_frame()
    assert tables.tier_of(frame) == tier
    objects = [{"name": "box", "x": 0.8, "y": 0.0, "radius": 0.15, "height": 1.0}] if tier == "validate" else []
    man = manifest(objects)
    sections = build.build_sections(frame, man, filmstrip=False)
    titles = [s.title for s in sections]
    assert titles[:2] == ["Outcome counts", "Fidelity"]
    fidelity = sections[1]
    assert len(fidelity.images) == 1 and fidelity.images[0].png.startswith(b"\x89PNG")
    names = [t.title for t in fidelity.tables]
    assert len(names) == (5 if tier == "oracle" else 4)
    assert any("rescue rate" in n for n in names) == (tier == "oracle")
    assert ("Planner vs oracle" in titles) == (tier == "oracle")
    counts = sections[0]
    status = counts.tables[0].frame.set_index("status")
    assert status.loc["delayed", "controller: of which hit"] == 1
    for word in ("delayed", "diverged", "caught", "rescued", "harmed"):
        assert word in counts.text.lower()

    meta = build.report_meta(frame, man, "/data/synthetic")
    assert meta["controller"] == "placement" and meta["tier"] == tier
    html = build.render_html(meta, sections)
    md = build.render_markdown(meta, sections)
    assert "<h2>Fidelity</h2>" in html and "## Fidelity" in md
    assert "<dt>controller</dt><dd>placement</dd>" in html and "- **controller**: placement" in md
    assert "lead time median (s)" in html and "lead time median (s)" in md
    assert "| strategy | pushes | \\|error\\| median (deg) |" in md  # a pipe in a header does not split it
    assert "a hit is always shown as a hit" in html
    assert html.count("<img") == sum(len(s.images) for s in sections)


def test_plan_tier_sections_render_with_a_fidelity_note():
    frame = validate_frame()
    sim = [c for c in frame.columns if c.startswith(("baseline_", "controller_", "control_"))]
    plan = frame.drop(columns=sim + ["rescued", "harmed", "na_prediction_error_deg", "prediction_error_deg"])
    plan = plan.assign(partial_shaping=False, late=False)
    assert tables.tier_of(plan) == "plan"
    sections = build.build_sections(plan, manifest(), filmstrip=False)
    fidelity = next(s for s in sections if s.title == "Fidelity")
    assert fidelity.notes and "MJX" in fidelity.notes[0]
    md = build.render_markdown(build.report_meta(plan, manifest(), "x"), sections)
    assert "## Fidelity" in md and "plan tier only" in md


def test_report_meta_controller_variants():
    frame = validate_frame()
    man = manifest()
    both = pd.concat([frame.assign(controller_variant="none"), frame.assign(controller_variant="placement")])
    assert build.report_meta(both, man, "x")["controller"] == "none, placement"
    assert build.report_meta(frame, manifest(controller="partial"), "x")["controller"] == "partial"
    plan = frame[["push_id", "strategy"]]
    assert build.report_meta(plan, manifest(), "x")["controller"] == "placement (not run: plan tier)"


def test_synthetic_frames_follow_the_store_schema():
    """The frames above use the dataset's real column names and status labels (mjxfall.store)."""
    from mjxfall import store

    assert tables.STATUSES == tuple(store.STATUS_LABELS)
    for tier, frame in (("validate", validate_frame()), ("oracle", oracle_frame())):
        names = {c.name for c in store.columns_for(tier)} | set(store.PARTITIONS)
        assert set(frame.columns) <= names, sorted(set(frame.columns) - names)
