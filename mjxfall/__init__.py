"""mjxfall: direction-changing fall control of humanoid robots, in batch.

The public kernels are pure JAX functions of one scenario; batch them with
``jax.vmap`` and compile them with ``jax.jit`` in your own code.
"""

from mjxfall.kernels.angles import angular_distance, safe_norm, wrap_angle
from mjxfall.kernels.geometry import BlockedArcs, SafeRegions, blocked_arcs, safe_fall_regions
from mjxfall.kernels.inertia import (
    DesiredInertia,
    crb_inertia,
    desired_inertia,
    fall_rotation_axis,
    inertia_constraint_matrix,
    inertia_to_vec,
    parallel_axis,
    shaping_velocity,
    vec_to_inertia,
)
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
from mjxfall.kernels.strategies import (
    Strategy,
    allowable_step,
    damped_pinv,
    step_targets,
    step_time,
    swing_leg_jacobian,
)
from mjxfall.kernels.support import (
    BoundaryPoint,
    capture_point,
    nearest_boundary_point,
    polygon_signed_distance,
    sole_corners,
    support_polygon,
)
from mjxfall.kernels.triggers import (
    collinearity_residual,
    control_trigger,
    directional_margin,
    fall_trigger,
    first_control_trigger,
)

__version__ = "0.1.0"

__all__ = [
    "BlockedArcs",
    "BoundaryPoint",
    "Candidates",
    "DesiredInertia",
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
    "crb_inertia",
    "damped_pinv",
    "default_planner_config",
    "desired_inertia",
    "directional_margin",
    "evaluate_candidates",
    "fall_rotation_axis",
    "fall_trigger",
    "first_control_trigger",
    "impulse_push_state",
    "inertia_constraint_matrix",
    "inertia_to_vec",
    "make_planner_config",
    "nearest_boundary_point",
    "nearest_safe_bisector",
    "parallel_axis",
    "plan_fall",
    "plan_push",
    "polygon_signed_distance",
    "predict_fall",
    "safe_fall_regions",
    "safe_norm",
    "score_directions",
    "shaping_velocity",
    "sole_corners",
    "step_targets",
    "step_time",
    "swing_leg_jacobian",
    "support_polygon",
    "to_control_trigger",
    "vec_to_inertia",
    "wrap_angle",
]
