"""mjxfall: direction-changing fall control of humanoid robots, in batch.

The public kernels are pure JAX functions of one scenario; batch them with
``jax.vmap`` and compile them with ``jax.jit`` in your own code.
"""

from mjxfall.kernels.angles import angular_distance, safe_norm, wrap_angle
from mjxfall.kernels.geometry import BlockedArcs, SafeRegions, blocked_arcs, safe_fall_regions
from mjxfall.kernels.pendulum import FallPrediction, predict_fall
from mjxfall.kernels.planner import (
    Candidates,
    Plan,
    PlannerConfig,
    RobotState,
    candidate_path,
    default_planner_config,
    evaluate_candidates,
    make_planner_config,
    plan_fall,
)
from mjxfall.kernels.push import Push, PushPlan, TriggerState, impulse_push_state, plan_push, to_control_trigger
from mjxfall.kernels.robot_params import RobotParams
from mjxfall.kernels.scoring import nearest_safe_bisector, score_directions
from mjxfall.kernels.strategies import Strategy, allowable_step, damped_pinv, step_targets, step_time
from mjxfall.kernels.support import (
    BoundaryPoint,
    capture_point,
    nearest_boundary_point,
    polygon_signed_distance,
    sole_corners,
    support_polygon,
)
from mjxfall.kernels.triggers import collinearity_residual, control_trigger, fall_trigger, first_control_trigger

__version__ = "0.1.0"

__all__ = [
    "BlockedArcs",
    "BoundaryPoint",
    "Candidates",
    "FallPrediction",
    "Plan",
    "PlannerConfig",
    "Push",
    "PushPlan",
    "RobotParams",
    "RobotState",
    "SafeRegions",
    "Strategy",
    "TriggerState",
    "allowable_step",
    "angular_distance",
    "blocked_arcs",
    "candidate_path",
    "capture_point",
    "collinearity_residual",
    "control_trigger",
    "damped_pinv",
    "default_planner_config",
    "evaluate_candidates",
    "fall_trigger",
    "first_control_trigger",
    "impulse_push_state",
    "make_planner_config",
    "nearest_boundary_point",
    "nearest_safe_bisector",
    "plan_fall",
    "plan_push",
    "polygon_signed_distance",
    "predict_fall",
    "safe_fall_regions",
    "safe_norm",
    "score_directions",
    "sole_corners",
    "step_targets",
    "step_time",
    "support_polygon",
    "to_control_trigger",
    "wrap_angle",
]
