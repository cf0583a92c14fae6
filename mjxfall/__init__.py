"""mjxfall: direction-changing fall control of humanoid robots, in batch.

The public kernels are pure JAX functions of one scenario; batch them with
``jax.vmap`` and compile them with ``jax.jit`` in your own code.
"""

from mjxfall.kernels.angles import angular_distance, safe_norm, wrap_angle
from mjxfall.kernels.geometry import BlockedArcs, SafeRegions, blocked_arcs, safe_fall_regions
from mjxfall.kernels.robot_params import RobotParams
from mjxfall.kernels.scoring import nearest_safe_bisector, score_directions

__version__ = "0.1.0"

__all__ = [
    "BlockedArcs",
    "RobotParams",
    "SafeRegions",
    "angular_distance",
    "blocked_arcs",
    "nearest_safe_bisector",
    "safe_fall_regions",
    "safe_norm",
    "score_directions",
    "wrap_angle",
]
