"""Which MJX implementation advances the physics: MJX's JAX implementation or its Warp one.

Every controller in mjxfall reads the kinematics and velocities of the state
it acts on (``xpos``, ``geom_xpos``, ``subtree_com``, ``cdof``, ``cvel``, the
mass matrix), so a controlled step is MuJoCo's ``mj_step1``, the control,
``mj_step2`` (:func:`mjxfall.sim.rollout.controlled_step`).

* ``"jax"`` (the default; any device): the split step of MJX's stages,
  ``fwd_position`` ... ``euler``.
* ``"warp"``: MJX's Warp implementation (``mujoco.mjx`` with
  ``impl="warp"``; it needs the ``warp-lang`` package and runs on a CUDA GPU,
  or slowly on the CPU). It exposes only whole steps, so the control's view
  is computed by JAX's kinematic stages alone (:func:`kinematics_view`:
  kinematics, CoM, composite inertia, CoM velocities; no collision, no
  constraints, the cheap part of a step) and one Warp ``mjx.step`` then
  advances the same state with that control. Warp's Newton solver exits
  each world once it has converged, and it sizes contacts over all worlds
  together, where the JAX implementation pays for the slowest world and for
  every possible contact.

Both return the same ``mjx.Data`` pytree (JAX layout) with the next state and
the kinematics of the state the control saw, so everything downstream
(monitor, records, refill, pass 2) is shared. Outputs agree to the solvers'
differences, not bit for bit.
"""

from __future__ import annotations

import functools
import importlib
from typing import Optional

import jax
from mujoco import mjx

from mjxfall import _struct

#: The implementations a sweep may ask for (``[sim] impl``).
IMPLS = ("jax", "warp")
#: Integration state a step advances; every other field of ``mjx.Data`` is recomputed from these.
STATE_FIELDS = ("qpos", "qvel", "act", "qacc_warmstart", "time")


class ImplUnavailable(RuntimeError):
    """The asked-for MJX implementation cannot run here (one line: what is missing and how to get it)."""


@_struct.dataclass
class WarpEngine:
    """MJX's Warp implementation for a batch of ``worlds`` environments (a pytree: arrays travel through jit).

    Attributes:
      model: ``mjx.put_model(mj_model, impl="warp")``.
      template: ``mjx.make_data(mj_model, impl="warp")`` sized for the batch:
        every world may hold all the contacts and constraint rows the JAX
        implementation allocates for one environment. A step replaces its
        integration state and control (inside ``vmap``; Warp broadcasts the
        rest per world).
    """

    #: Warp registers its kernels with the process that built them: a program that takes this engine cannot be
    #: loaded by another process (``mjxfall.sim.executables``).
    store_executables = False

    model: mjx.Model
    template: mjx.Data


def warp_installed() -> bool:
    """Whether ``warp-lang`` imports (MJX's Warp implementation itself ships with ``mujoco-mjx``)."""
    try:
        importlib.import_module("warp")
    except ImportError:
        return False
    return True


def check_impl(impl: str) -> str:
    """``impl`` if it is known and can run here; ValueError (unknown) or ImplUnavailable (not installed)."""
    if impl not in IMPLS:
        raise ValueError(f"impl: must be one of {', '.join(IMPLS)} (got {impl!r})")
    if impl == "warp" and not warp_installed():
        raise ImplUnavailable("impl = 'warp' needs the warp-lang package: pip install 'mjxfall[warp]'")
    return impl


def contact_capacity(mj_model) -> tuple[int, int]:
    """(contacts, constraint rows) the JAX implementation allocates for one environment of ``mj_model``."""
    d = mjx.make_data(mj_model, impl="jax")
    return int(d._impl.contact.dist.shape[0]), int(d._impl.efc_J.shape[0])


@functools.lru_cache(maxsize=8)
def warp_engine(robot, worlds: int, device: Optional[jax.Device] = None) -> WarpEngine:
    """The WarpEngine of ``robot`` for ``worlds`` environments side by side on ``device`` (cached).

    Each world gets the JAX implementation's contact and constraint sizes, so
    no contact the JAX implementation would see is dropped.
    """
    check_impl("warp")
    import warp

    # No banner or kernel-cache lines on stdout (the CLI prints tables and JSON there); warnings still print.
    if hasattr(warp, "LOG_WARNING"):
        warp.config.log_level = max(int(warp.config.log_level), int(warp.LOG_WARNING))
    else:  # warp-lang before 1.12
        warp.config.quiet = True
    ncon, nefc = contact_capacity(robot.mj_model)
    model = mjx.put_model(robot.mj_model, impl="warp", device=device)
    model = model.tree_replace({"opt._impl.warn_overflow": _quiet_overflows(model.opt._impl.warn_overflow)})
    template = mjx.make_data(robot.mj_model, impl="warp", device=device, naconmax=max(1, int(worlds) * ncon),
                             njmax=max(1, nefc))
    return WarpEngine(model=model, template=template)


def _quiet_overflows(flags: int) -> int:
    """Warp's overflow warnings without the solver's iteration-limit ones.

    A solver stopping at the model's ``iterations`` is how the JAX
    implementation always runs (a fixed iteration count, no warning); Warp
    prints a line per world per step for it. Contact and constraint
    overflows (real losses) still print.
    """
    from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType

    return int(flags) & ~int(OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS)


def kinematics_view(m: mjx.Model, dx: mjx.Data) -> mjx.Data:
    """``dx`` (JAX layout) with the kinematics, CoM quantities, mass matrix and velocities of its own state.

    JAX's ``kinematics``, ``com_pos``, ``crb`` and ``com_vel``: what the
    controllers and the outcome monitor read, without collision detection or
    constraints (the step that follows does those).
    """
    dx = mjx.kinematics(m, dx)
    dx = mjx.com_pos(m, dx)
    dx = mjx.crb(m, dx)
    return mjx.com_vel(m, dx)


def warp_step(engine: WarpEngine, dk: mjx.Data, ctrl: jax.Array, xfrc: jax.Array) -> mjx.Data:
    """One Warp ``mjx.step`` of ``dk``'s state with this control; ``dk`` with the next state (one environment).

    The returned data keeps ``dk``'s kinematics (the state the control saw),
    as the JAX split step's does.
    """
    wd = engine.template.replace(
        **{f: getattr(dk, f).astype(getattr(engine.template, f).dtype) for f in STATE_FIELDS},
        ctrl=ctrl.astype(engine.template.ctrl.dtype),
        xfrc_applied=xfrc.astype(engine.template.xfrc_applied.dtype),
    )
    wd = mjx.step(engine.model, wd)
    return dk.replace(
        **{f: getattr(wd, f).astype(getattr(dk, f).dtype) for f in STATE_FIELDS},
        qacc=wd.qacc.astype(dk.qacc.dtype),
        ctrl=ctrl.astype(dk.ctrl.dtype),
        xfrc_applied=xfrc.astype(dk.xfrc_applied.dtype),
    )


def model_device(m: mjx.Model) -> Optional[jax.Device]:
    """The one device ``m`` is committed to (None: uncommitted or sharded)."""
    leaf = next((x for x in jax.tree.leaves(m) if isinstance(x, jax.Array)), None)
    if leaf is None or not leaf.committed or len(leaf.devices()) != 1:
        return None
    return next(iter(leaf.devices()))


def engine_for(impl: str, robot, worlds: int, m: mjx.Model) -> Optional[WarpEngine]:
    """None for ``"jax"``; the cached WarpEngine for ``worlds`` environments on ``m``'s device for ``"warp"``."""
    if check_impl(impl) == "jax":
        return None
    return warp_engine(robot, int(worlds), model_device(m))


__all__ = ["IMPLS", "ImplUnavailable", "STATE_FIELDS", "WarpEngine", "check_impl", "contact_capacity", "engine_for",
           "kinematics_view", "warp_engine", "warp_installed", "warp_step"]
