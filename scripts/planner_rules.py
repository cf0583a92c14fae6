"""Decision rules of the planner, scored against an oracle dataset: regret, rescue rate, predicted safe but hit.

An oracle-tier dataset simulates every candidate strategy of every push in
MJX (``oracle_candidate_harmless``, ``oracle_candidate_hit``). Which
candidate a rule would choose needs only the planner, so a rule can be
scored without simulating again: this script reruns MJX pass 1 of the
dataset's pushes (deterministic on a CPU: the same latched control-trigger
states), evaluates every candidate with the planner, and for each rule
chooses one per push as ``plan_fall`` does (No Action if steady and safe,
else the better lift if steady and safe, else the lowest score), then reads
the chosen candidate's MJX outcome off the dataset. Printed per rule, over
the pushes with a control trigger: planner regret (its choice harmful while
some candidate is harmless), rescue rate among the rescuable, harmed, and
predicted safe but hit; on all pushes, and on the even and odd push
directions apart (a rule tuned on one half is checked on the other).

Rules:

* ``planner``: the sweep's planner as it is (``tiered`` with its
  ``score_margins_deg``; where the dataset was made by
  the same planner, its choices match the dataset's ``chosen_candidate``:
  a check of the rerun).
* ``margin NA/L/S``: each candidate scored by its worst score within
  +-margin deg of its predicted direction (``kernels.scoring.worst_score_within``,
  the planner's ``score_margins_deg``), margins per kind (No Action, lifts,
  steps): a fall predicted near the edge of a safe region is as likely
  unsafe as safe. ``margin 0/0/0`` is the planner without margins.
* ``tiered NA/L/S``: as ``margin``, but a candidate whose cone is not
  safe scores 1 + its direction's own score, and where no candidate's cone
  is safe the rule runs on those (No Action or a lift if its own direction
  is safe, <= 2): the cones decide only where some candidate is surely safe.
* ``catch v``: a step's pendulum catch counts only where the CoM's ground
  speed at landing is at most v (m/s); otherwise the step is scored on the
  direction its pendulum moves in.

    .venv/bin/python scripts/planner_rules.py sweeps/paper_scene_oracle.toml out/paper_scene_oracle

Writes ``out/planner_rules.json``. Only model 0, scene 0 and planner variant 0 are read.
"""

from __future__ import annotations

import itertools
import json
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mjxfall.kernels.geometry import safe_fall_regions  # noqa: E402
from mjxfall.kernels.planner import evaluate_candidates  # noqa: E402
from mjxfall.kernels.scoring import score_directions, worst_score_within  # noqa: E402
from mjxfall.sweep import runner  # noqa: E402
from scripts.calibrate_single_support import latched_states, load_oracle, oracle_parser  # noqa: E402
from scripts.step_catch import landing_features  # noqa: E402

MARGINS_DEG = (0.0, 5.0, 10.0, 15.0, 20.0, 30.0)
CATCH_SPEEDS = (np.inf, 0.6, 0.5, 0.45, 0.4, 0.35, 0.3)


def candidate_features(state, objects, params, planner, margins):
    """Per candidate (C,): valid, caught, raw score, worst score within each margin (M, C), landing speed (m/s,
    NaN for No Action and lifts); and whether the scene leaves no safe region."""
    cands = evaluate_candidates(state, params, planner)
    relative = objects.at[:, :2].add(-state.com_pos[:2])
    regions = safe_fall_regions(relative, params.robot_radius, params.height, planner.reach_factor)
    raw = score_directions(cands.direction, regions, planner.w1)
    worst = jax.vmap(lambda m: worst_score_within(cands.direction, m, regions, planner.w1))(margins)
    speed = landing_features(state, params, planner)[3]
    speed = jnp.concatenate([jnp.full(3, jnp.nan, speed.dtype), speed])
    return dict(valid=cands.valid, caught=cands.caught, raw=raw, worst=worst, speed=speed,
                unavoidable=~jnp.any(regions.valid))


def choose(score, steady, unavoidable, bound=1.0):
    """``plan_fall``'s rule on (B, C) scores (+inf invalid): No Action if steady and safe (<= ``bound``), else the
    better lift if steady and safe, else the lowest score; No Action where no region exists. ``bound`` may be per
    push. Returns (B,) int."""
    lifts = np.where(np.isin(np.arange(score.shape[1]), [1, 2]), score, np.inf)
    best_lift = np.argmin(lifts, axis=1)
    best_any = np.argmin(score, axis=1)
    rows = np.arange(score.shape[0])
    chosen = np.where(steady & (score[:, 0] <= bound), 0,
                      np.where(steady & (lifts[rows, best_lift] <= bound), best_lift, best_any))
    return np.where(unavoidable, 0, chosen)


def tiered_bound(score):
    """The planner's "safe" per push for tiered scores: <= 1 where some candidate is safe over its cone, else <= 2
    (1 + the direction's own score <= 1)."""
    return np.where(score.min(axis=1) <= 1.0, 1.0, 2.0)


def rule_scores(f, margin_index, catch_speed, tiered=False):
    """(B, C) scores of a rule: the worst score within each kind's margin (``margin_index``: indices into the
    margins grid for No Action, lifts, steps), 0 where caught (a step only when it lands at most
    ``catch_speed`` m/s), +inf where invalid. ``tiered``: a candidate whose cone is not safe scores 1 + its
    direction's own score instead (every cone-safe candidate first, then the rest ranked as without margins)."""
    n = f["raw"].shape[1]
    kind = np.where(np.arange(n) == 0, 0, np.where(np.arange(n) < 3, 1, 2))
    worst = f["worst"][:, np.asarray(margin_index)[kind], np.arange(n)]
    if tiered:
        worst = np.where(worst <= 1.0, worst, 1.0 + f["raw"])
    trusted = f["caught"] & ~((kind == 2) & ~(f["speed"] <= catch_speed))
    score = np.where(trusted & np.isfinite(worst), 0.0, worst)
    return np.where(f["valid"], score, np.inf)


def metrics(chosen, score, frame, rows):
    """Regret, rescue and harm of the chosen candidates over ``rows`` (a bool mask of pushes with a control
    trigger)."""
    pick = lambda column: np.array([c[k] for c, k in zip(frame[column], chosen)])  # noqa: E731
    harmless, hit = pick("oracle_candidate_harmless"), pick("oracle_candidate_hit")
    simulated = pick("oracle_candidate_status") != ""
    any_harmless = frame["oracle_any_harmless"].to_numpy()
    baseline_hit = frame["baseline_hit"].to_numpy()
    chosen_score = score[np.arange(len(chosen)), chosen]
    r = rows & simulated
    regret = r & ~harmless & any_harmless
    rescuable = r & baseline_hit & any_harmless
    out = {"pushes": int(r.sum()), "not_simulated": int((rows & ~simulated).sum()),
           "regret": int(regret.sum()), "regret_pct": round(100.0 * regret.sum() / max(r.sum(), 1), 1),
           "rescuable": int(rescuable.sum()), "rescued": int((rescuable & harmless).sum()),
           "harmed": int((r & ~baseline_hit & hit).sum()),
           "predicted_safe": int((r & (chosen_score <= 1.0)).sum()),
           "predicted_safe_hit": int((r & (chosen_score <= 1.0) & hit).sum()),
           "hits": int((r & hit).sum())}
    out["rescue_pct"] = round(100.0 * out["rescued"] / max(out["rescuable"], 1), 1)
    out["predicted_safe_hit_pct"] = round(100.0 * out["predicted_safe_hit"] / max(out["predicted_safe"], 1), 1)
    return out


def main(argv=None) -> int:
    args = oracle_parser(__doc__, "planner_rules.json").parse_args(argv)
    runner.enable_compile_cache()

    config, frame = load_oracle(args.sweep, args.dataset, "oracle_candidate_harmless")
    ctx = runner.context(config, 0, 0)
    planner = ctx.planner_configs[0]
    states, triggered, steady = latched_states(config, config.chunk_size)
    objects = jnp.asarray(runner.scene_objects(config, 0))[:, :3]  # [x, y, r], as validate's planner call
    own = tuple(float(m) for m in np.round(np.rad2deg(np.asarray(planner.score_margins, np.float64)), 3))
    grid_deg = tuple(sorted(set(MARGINS_DEG) | set(own)))
    margins = jnp.deg2rad(jnp.asarray(grid_deg, jnp.float32))
    f = jax.tree.map(np.asarray, jax.jit(jax.vmap(
        lambda s: candidate_features(s, objects, ctx.params, planner, margins)))(states))

    rows = triggered & frame["control_triggered"].to_numpy()
    even = (np.round(frame["push_direction_deg"].to_numpy()) // 10 % 2 == 0)
    results = []
    own_index = tuple(grid_deg.index(m) for m in own)
    own_scores = rule_scores(f, own_index, np.inf, tiered=True)
    base = choose(own_scores, steady, f["unavoidable"], tiered_bound(own_scores))
    agree = int((base[rows] == frame["chosen_candidate"].to_numpy()[rows]).sum())
    print(f"the planner (margins {own} deg) chooses as the dataset did in {agree} of {int(rows.sum())} control "
          f"triggers (all of them where the dataset was made by this planner)")
    n = len(grid_deg)
    rules = [("planner", own_index, np.inf, True)]  # the planner's own rule: tiered, its margins
    rules += [(f"{kind} {grid_deg[a]:g}/{grid_deg[b]:g}/{grid_deg[c]:g}", (a, b, c), np.inf, kind == "tiered")
              for kind in ("margin", "tiered") for a, b, c in itertools.product(range(n), range(n), range(n))]
    rules += [(f"catch {v:g}", own_index, v, True) for v in CATCH_SPEEDS if np.isfinite(v)]
    for name, margin_index, catch, tiered in rules:
        score = rule_scores(f, margin_index, catch, tiered)
        chosen = choose(score, steady, f["unavoidable"], tiered_bound(score) if tiered else 1.0)
        row = {"rule": name, "margins_deg": [grid_deg[i] for i in margin_index], "catch_speed": catch,
               "all": metrics(chosen, score, frame, rows), "even": metrics(chosen, score, frame, rows & even),
               "odd": metrics(chosen, score, frame, rows & ~even)}
        results.append(row)
    results.sort(key=lambda r: (r["all"]["regret"], -r["all"]["rescued"], r["all"]["harmed"]))
    named = ("planner", "margin 0/0/0", "margin 10/15/30", "tiered 10/15/30")
    shown = [r for r in results if r["rule"] in named] + [r for r in results[:15] if r["rule"] not in named]
    print("rule | regret (even/odd) | rescued of rescuable | harmed | predicted safe, hit | hits")
    for r in shown:
        a, e, o = r["all"], r["even"], r["odd"]
        print(f"{r['rule']:>22} | {a['regret']} ({a['regret_pct']} %; {e['regret']}/{o['regret']}) | "
              f"{a['rescued']} of {a['rescuable']} ({a['rescue_pct']} %) | {a['harmed']} | "
              f"{a['predicted_safe_hit']} of {a['predicted_safe']} ({a['predicted_safe_hit_pct']} %) | {a['hits']}")
    catches = [r for r in results if r["rule"].startswith("catch")]
    for r in sorted(catches, key=lambda r: -r["catch_speed"]):
        a = r["all"]
        print(f"{r['rule']:>22} | regret {a['regret']} | rescued {a['rescued']} | harmed {a['harmed']} | "
              f"predicted safe, hit {a['predicted_safe_hit']} of {a['predicted_safe']}")
    path = pathlib.Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"agree_with_dataset": agree, "control_triggers": int(rows.sum()),
                                "rules": results}, indent=2, default=float))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
