"""The control before the fall trigger: a pluggable, jit-able function of the MJX state (pass 1).

Pass 1 runs a pre-fall controller until the fall trigger fires; from then on
the joints are locked at the trigger's angles (and the motors go off past the
maximum inclination), whatever controller ran before. The built-in one,
``"stand"``, holds the nominal pose with the robot's joint PD
(``RolloutConfig.pre_fall = None``). Any other is a function

    control(mjx_model, mjx_data, time, params, state) -> (ctrl, state)

of one environment (pass 1 vmaps it): ``mjx_data`` has the current state's
kinematics and velocities (``rollout.controlled_step``), ``time`` is the
simulation time (s, a scalar), ``params`` the sweep's
``[controller] pre_fall_params`` table as a dict of float32 arrays (traced:
other values reuse the compiled program), ``state`` the controller's own
pytree, and ``ctrl`` the (nu,) actuator command. An ``init_state`` attribute
of the function, ``init_state(mjx_model, params) -> state``, gives the state
at time 0; without one the state is None. The function must be pure and
traceable by JAX (a policy network written in JAX qualifies): it runs inside
``jit``, ``vmap`` and ``lax.scan``.

A sweep names it ``[controller] pre_fall = "module:function"`` (an
importable module) or ``"file.py:function"`` (a file, relative to the sweep
file); :func:`load_pre_fall` imports it once per process.

A controller that steps (a gait) may also have a ``next_foothold``
attribute, ``next_foothold(mjx_model, mjx_data, time, params, state) ->
(foot, centre, present)``: the foot (0 left, 1 right, int32) it puts down
next, that sole's centre (2,) m in the world x-y, and whether there is one.
Pass 1's fall trigger then counts the hull of the soles in contact *and*
that foothold as the robot's support: in walking the capture point leaves
the stance sole every step and the next footstep catches it, which is no
fall. Without the attribute the support is the soles in contact.

The built-in ``"walk"`` (``mjxfall.sim.walking.walk_pre_fall``) has one, and
holds several plans (a walking speed each) as stacked parameters
(``PreFall.variants``): each push picks its own through
``Push.pre_fall_variant``, which pass 1 passes as ``params["variant"]``.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import pathlib
import sys
from typing import Any, Callable, Optional

import jax.numpy as jnp
import numpy as np

from mjxfall import _struct
from mjxfall.sim.pd import pd_ctrl

#: The built-in pre-fall controller: the joint PD holding the nominal pose.
STAND = "stand"


@_struct.dataclass
class PreFall:
    """A pre-fall controller and its parameters (a ``RolloutConfig`` field).

    Attributes:
      control: ``control(mjx_model, mjx_data, time, params, state) ->
        (ctrl (nu,), state)`` (static: compiled in; it is hashed by identity).
      params: dict name -> float32 array (traced).
      variants: the params have a leading axis of variants (static); each
        environment's controller gets them whole with its
        ``Push.pre_fall_variant`` as ``params["variant"]``.
    """

    params: dict
    control: Callable = _struct.static_field(default=None)
    variants: bool = _struct.static_field(default=False)

    def params_for(self, variant) -> dict:
        """The params an environment's controller sees: ``params``, with ``"variant"`` when ``variants``."""
        if not self.variants:
            return self.params
        return {**self.params, "variant": jnp.asarray(0 if variant is None else variant, jnp.int32)}

    def init_state(self, mjx_model, variant=None) -> Any:
        """The controller's state at time 0 (None without an ``init_state`` attribute)."""
        init = getattr(self.control, "init_state", None)
        return None if init is None else init(mjx_model, self.params_for(variant))

    def next_foothold(self, mjx_model, mjx_data, time, params, state):
        """The controller's ``next_foothold`` (module docstring), or None without one."""
        fn = getattr(self.control, "next_foothold", None)
        return None if fn is None else fn(mjx_model, mjx_data, time, params, state)


def make_pre_fall(control: Callable, params: Optional[dict] = None) -> PreFall:
    """A :class:`PreFall` of ``control`` with ``params`` (name -> number or list of numbers) as float32 arrays."""
    if not callable(control):
        raise TypeError(f"pre_fall: {control!r} is not callable")
    values = {str(k): jnp.asarray(np.asarray(v, np.float32)) for k, v in sorted((params or {}).items())}
    return PreFall(params=values, control=control)


def stand_control(robot) -> Callable:
    """The built-in ``"stand"`` controller in the pre-fall signature: the robot's joint PD towards its nominal
    pose (no state, no parameters). A starting point for controllers of one's own."""
    nominal = np.asarray(robot.nominal_joints, np.float32)

    def control(mjx_model, mjx_data, time, params, state):
        return pd_ctrl(robot, mjx_data.qpos, mjx_data.qvel, nominal), state

    return control


class PreFallError(ValueError):
    """A pre-fall controller that cannot be found or is not callable (one line: what and why)."""


_LOADED: dict[tuple[str, str], tuple[Callable, Optional[pathlib.Path]]] = {}


def load_pre_fall(text: str, base: Optional[pathlib.Path] = None) -> tuple[Callable, Optional[pathlib.Path]]:
    """The function named by ``"module:function"`` or ``"file.py:function"`` and its source file (or None).

    A ``.py`` file is looked for relative to ``base`` (the sweep file's
    folder), then the current folder; it is imported under a name of its
    own, once per process.

    Raises:
      PreFallError: a malformed name, a module or file that does not import,
        a missing or non-callable attribute.
    """
    base = pathlib.Path.cwd() if base is None else pathlib.Path(base)
    key = (text, str(base))
    if key in _LOADED:
        return _LOADED[key]
    module_text, sep, attr = text.rpartition(":")
    if not sep or not module_text or not attr.isidentifier():
        raise PreFallError(f"must be {STAND!r}, 'module:function' or 'file.py:function' (got {text!r})")
    source: Optional[pathlib.Path] = None
    try:
        if module_text.endswith(".py"):
            candidates = [pathlib.Path(module_text).expanduser()]
            if not candidates[0].is_absolute():
                candidates = [base / module_text, pathlib.Path.cwd() / module_text]
            source = next((p.resolve() for p in candidates if p.is_file()), None)
            if source is None:
                raise PreFallError(f"no such file {module_text!r} (looked next to the sweep file and in the current "
                                   f"folder)")
            name = "mjxfall_pre_fall_" + hashlib.sha256(str(source).encode()).hexdigest()[:12]
            spec = importlib.util.spec_from_file_location(name, source)
            module = importlib.util.module_from_spec(spec)
            sys.modules[name] = module
            spec.loader.exec_module(module)
        else:
            module = importlib.import_module(module_text)
            found = inspect.getsourcefile(module) if hasattr(module, "__file__") else None
            source = pathlib.Path(found).resolve() if found else None
    except PreFallError:
        raise
    except Exception as exc:  # the user's module: any import error is reported in one line
        raise PreFallError(f"{module_text!r} does not import: {type(exc).__name__}: {exc}".splitlines()[0]) from None
    control = getattr(module, attr, None)
    if control is None:
        raise PreFallError(f"{module_text!r} has no attribute {attr!r}")
    if not callable(control):
        raise PreFallError(f"{text!r} is not callable")
    _LOADED[key] = (control, source)
    return control, source


def source_sha256(source: Optional[pathlib.Path]) -> Optional[str]:
    """The sha256 of a controller's source file (None if it has none): part of a sweep's identity."""
    return None if source is None else hashlib.sha256(source.read_bytes()).hexdigest()


__all__ = ["PreFall", "PreFallError", "STAND", "load_pre_fall", "make_pre_fall", "source_sha256", "stand_control"]
