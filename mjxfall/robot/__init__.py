"""Robot layer: an MJCF humanoid plus its spec file, resolved once (DESIGN 4).

``load_robot(model_path, spec_path)`` reads a spec TOML that *names* the
parts of a humanoid, loads the MJCF with ``mujoco.MjSpec`` (adding a floor
and floor contact pairs where the spec asks), resolves every name to indices
once and returns a frozen :class:`RobotModel`. Any MJCF humanoid with such a
spec works without code changes. Bad input raises :class:`RobotSpecError`
with a one-line message naming the file and the field.

Modules:

- :mod:`mjxfall.robot.spec`: the spec schema (documented there), reading it,
  ``RobotSpecError`` and the one-line error messages.
- :mod:`mjxfall.robot.loader`: ``load_robot`` and its stages (parse, floor,
  trunk, soles, contacts, joints, actuators, per-joint tables, nominal pose,
  planner figures).
- :mod:`mjxfall.robot.model`: ``RobotModel`` and ``nominal_data``.
- :mod:`mjxfall.robot.asimo_like`: ``asimo_like_params``, hand-written
  planner parameters of an ASIMO-like robot; needs neither MuJoCo nor
  pydantic.

Only :mod:`~mjxfall.robot.asimo_like` is imported with this package; the
names that need MuJoCo and pydantic (``load_robot``, ``RobotModel``,
``nominal_data``, ``RobotSpecError``) load their module on first use, so
``from mjxfall.robot.asimo_like import asimo_like_params`` works without
them.
"""

from __future__ import annotations

import importlib
import pathlib
from typing import TYPE_CHECKING

from mjxfall.robot.asimo_like import asimo_like_params, default_foot_jacobian  # noqa: F401

if TYPE_CHECKING:
    from mjxfall.robot.loader import load_robot
    from mjxfall.robot.model import RobotModel, nominal_data
    from mjxfall.robot.spec import RobotSpecError

#: The models shipped with the repository (``models/`` at the repository root).
MODELS_DIR = pathlib.Path(__file__).resolve().parent.parent.parent / "models"

_LAZY = {
    "load_robot": "mjxfall.robot.loader",
    "RobotModel": "mjxfall.robot.model",
    "nominal_data": "mjxfall.robot.model",
    "RobotSpecError": "mjxfall.robot.spec",
}

__all__ = [
    "MODELS_DIR",
    "RobotModel",
    "RobotSpecError",
    "asimo_like_params",
    "default_foot_jacobian",
    "load_robot",
    "nominal_data",
]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
