"""A pre-fall controller of one's own: the ASIMO-like robot's standing PD with its torques scaled.

Named in a sweep file, it runs in pass 1 until the fall trigger, in place of
the built-in ``"stand"``; mjxfall is not changed (``mjxfall.sim.pre_fall``):

    [controller]
    pre_fall = "../examples/soft_stand.py:soft_stand"   # relative to the sweep file
    pre_fall_params = {gain = 0.5}

``gain`` 1 is the built-in ``"stand"``; 0 leaves the joints limp, and the
robot sinks and falls without a push. The state counts the steps the
controller ran (its ``init_state`` gives 0), so a test can see it stop at
the fall trigger.
"""

import pathlib

import jax.numpy as jnp

from mjxfall.robot import load_robot
from mjxfall.sim.pre_fall import stand_control

_SPEC = pathlib.Path(__file__).resolve().parent.parent / "models" / "asimo_like.toml"
_STAND = stand_control(load_robot(None, _SPEC))


def soft_stand(mjx_model, mjx_data, time, params, state):
    """ctrl (nu,) = gain x the standing PD's; the state (int32) counts the steps run."""
    ctrl, _ = _STAND(mjx_model, mjx_data, time, params, None)
    return params["gain"] * ctrl, state + 1


def _init_state(mjx_model, params):
    return jnp.zeros((), jnp.int32)


soft_stand.init_state = _init_state
