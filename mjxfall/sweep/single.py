"""One push, planned and explained: what ``mjxfall plan`` prints, and the data of the picture it draws.

:func:`plan_one` returns the plan as a JSON-ready dict and a :class:`PlanPicture`
(the arguments of ``mjxfall.report.plots.plan_figure``, which the CLI draws:
the sweep layer does not import the report).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np

from mjxfall.kernels.planner import candidate_path
from mjxfall.kernels.push import Push, plan_push
from mjxfall.sweep.config import SceneFile
from mjxfall.sweep.plan_tier import STRATEGY_LABELS

LABELS = STRATEGY_LABELS.tolist()


@dataclasses.dataclass(frozen=True)
class PlanPicture:
    """What the top-down picture of one plan shows (``mjxfall.report.plots.plan_figure``'s arguments).

    Attributes:
      objects: (N, 3) ``[x, y, r]``, m. names: the objects' names.
      robot_radius, reach: the robot circle and the reach (reach factor x height), m.
      plan: the host ``Plan``. state: the control-trigger state. path: the chosen candidate's CoM path.
      sole_half_extents: the robot's sole rectangle, m. title: the picture's title.
      labels: strategy labels by value. w1: the score weight.
    """

    objects: np.ndarray
    names: list
    robot_radius: float
    reach: float
    plan: Any
    state: Any
    path: np.ndarray
    sole_half_extents: np.ndarray
    title: str
    labels: list
    w1: float


def _finite_or_none(x: float):
    return float(x) if math.isfinite(float(x)) else None


def plan_one(
    spec: SceneFile, direction_deg: float, force_n: float, duration_s: float, height_m: Optional[float], robot=None
):
    """Plan one push on a scene file's objects.

    Args:
      spec: the validated scene file.
      direction_deg, force_n, duration_s: the push. height_m: its height
        above the ground (None: the CoM height).
      robot: RobotParams to use; None for the scene file's (the ASIMO-like
        defaults with its [robot] circle and height).

    Returns:
      (report dict ready for JSON, PlanPicture to draw).
    """
    robot = spec.robot_params() if robot is None else robot
    config = spec.planner.to_config(spec.scene.reach_factor, robot)
    objects = jnp.asarray(spec.scene.object_array())
    height = float(robot.com_height) if height_m is None else height_m
    push = Push(
        direction=jnp.float32(np.deg2rad(direction_deg)),
        force=jnp.float32(force_n),
        duration=jnp.float32(duration_s),
        height=jnp.float32(height),
    )
    result = jax.jit(plan_push)(push, objects, robot, config)
    plan, trig = result.plan, result.trigger
    path = jax.jit(candidate_path)(
        trig.state, plan.strategy, jnp.nan_to_num(plan.step_target), plan.candidates.switch_time[plan.chosen], robot, config
    )
    host = jax.tree.map(np.asarray, result)
    cands = host.plan.candidates
    falls = bool(host.trigger.falls)
    report = {
        "scene": spec.scene.name,
        "push": {"direction_deg": direction_deg, "force_n": force_n, "duration_s": duration_s, "height_m": height},
        "fall_triggered": falls,
        "control_trigger_time_s": float(host.trigger.control_time) if falls else None,
        "steady": bool(host.trigger.steady),
        "n_safe_regions": int(host.plan.regions.valid.sum()),
        "safe_regions_deg": [
            {"start": float(np.degrees(s)), "width": float(np.degrees(w))}
            for s, w, v in zip(host.plan.regions.start, host.plan.regions.width, host.plan.regions.valid)
            if v
        ],
        "plan": {
            "strategy": LABELS[int(host.plan.strategy)],
            "chosen_candidate": int(host.plan.chosen),
            "step_target_m": [float(v) for v in host.plan.step_target] if np.all(np.isfinite(host.plan.step_target)) else None,
            "predicted_direction_deg": float(np.degrees(host.plan.predicted_direction)),
            "predicted_touchdown_s": float(host.trigger.control_time + host.plan.predicted_time),
            "predicted_score": _finite_or_none(host.plan.predicted_score),
            "desired_direction_deg": float(np.degrees(host.plan.desired_direction)),
            "catches_fall": not bool(cands.falls[int(host.plan.chosen)]),
            "step_refined": bool(host.plan.refined),
            "partial_shaping": bool(host.plan.partial_shaping),
            "unavoidable": bool(host.plan.unavoidable),
        },
        "candidates": [
            {
                "index": k,
                "strategy": LABELS[int(cands.strategy[k])],
                "target_m": [float(v) for v in cands.target[k]] if np.all(np.isfinite(cands.target[k])) else None,
                "valid": bool(cands.valid[k]),
                "complete": bool(cands.complete[k]),
                "falls": bool(cands.falls[k]),
                "direction_deg": float(np.degrees(cands.direction[k])),
                "score": _finite_or_none(cands.score[k]),
                "time_s": float(cands.time[k]),
            }
            for k in range(len(cands.strategy))
        ],
    }
    outcome = f"{LABELS[int(host.plan.strategy)]}" if falls else "no fall"
    title = f"{force_n:.0f} N towards {direction_deg:.0f} deg on '{spec.scene.name}': {outcome}"
    picture = PlanPicture(
        objects=spec.scene.object_array(), names=[o.name for o in spec.scene.objects],
        robot_radius=float(robot.robot_radius), reach=float(config.reach_factor * robot.height), plan=host.plan,
        state=host.trigger.state, path=np.asarray(path), sole_half_extents=np.asarray(robot.sole_half_extents),
        title=title, labels=LABELS, w1=float(config.w1),
    )
    return report, picture


__all__ = ["PlanPicture", "plan_one"]
