"""Projected gradient refinement of the planner's grid choices (beyond DESIGN 3.6, which searches the grid alone).

The paper searches step targets over a fixed grid, so a safe region narrower
than the grid spacing (as seen from the stance foot) can fall between two
targets. The planner is differentiable end to end, so from the best grid
target a few gradient steps on a smooth surrogate of the fall-direction
score can reach it. These helpers are the generic part: what is predicted,
scored and projected is passed in by the planner (``kernels.planner``).

Every move is a normalised gradient step whose length shrinks
geometrically: the score's slope in metres varies by orders of magnitude
across pushes (a hinge fall barely turns, a vertex fall swings), and a move
of fixed length followed by a projection keeps every iterate inside the
allowable region. The best iterate by the true score is kept, so refinement
never returns a worse plan than the grid's.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from mjxfall import _struct

#: Each move is this fraction of the one before: with the default first move of 6 cm,
#: eight moves reach up to 29 cm, past the neighbouring grid targets (14 cm apart in
#: radius, 20 cm in angle at the middle radius), and the later moves settle to 2 cm.
STEP_DECAY = 0.85


@_struct.dataclass
class Refined:
    """The best point a refinement visited.

    Attributes:
      point: the refined variable (a step target (2,) m, or a direction, rad).
      prediction: whatever ``predict`` returned there (a pytree).
      score: its true score (lower is better; +inf where not allowed).
      improved: bool, strictly better than the starting point's score.
    """

    point: jax.Array
    prediction: object
    score: jax.Array
    improved: jax.Array


def _normalised(gradient):
    """The unit vector of a gradient; 0 where it is zero or not finite (a flat or broken surrogate stops the walk)."""
    finite = jnp.all(jnp.isfinite(gradient))
    gradient = jnp.where(finite, gradient, 0.0)
    norm = jnp.sqrt(jnp.sum(gradient * gradient))
    return jnp.where(norm > 0, gradient / jnp.where(norm > 0, norm, 1.0), 0.0)


def projected_descent(
    predict: Callable,
    surrogate: Callable,
    score: Callable,
    project: Callable,
    start,
    start_score,
    n_steps: int,
    step_size,
) -> Refined:
    """Minimise ``score(predict(x))`` from ``start`` by projected normalised gradient steps on ``surrogate``.

    Iteration k evaluates x_k (value and gradient of the surrogate, the true
    score), keeps it if it beats the best so far, and moves to
    x_{k+1} = project(x_k - step_size * STEP_DECAY^k * g / |g|). ``n_steps``
    evaluations in all, each one forward and one backward pass of
    ``predict``.

    Args:
      predict: x -> prediction pytree (differentiable in x).
      surrogate: prediction -> smooth scalar to descend.
      score: prediction -> true score (+inf where x is not allowed).
      project: x -> the nearest allowed x.
      start: x_0 (any float array shape). start_score: its true score.
      n_steps: evaluations (static, >= 1).
      step_size: length of the first move, in x's units.

    Returns:
      Refined: the best x seen (``start`` itself unless one scored strictly lower).
    """
    start = jnp.asarray(start)

    def objective(x):
        prediction = predict(x)
        return surrogate(prediction), prediction

    value_and_grad = jax.value_and_grad(objective, has_aux=True)
    template = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), jax.eval_shape(predict, start))

    def body(carry, k):
        x, best_x, best_pred, best_score = carry
        (_, prediction), gradient = value_and_grad(x)
        s = score(prediction)
        better = s < best_score
        best_x = jnp.where(better, x, best_x)
        best_pred = jax.tree.map(lambda new, old: jnp.where(better, new, old), prediction, best_pred)
        best_score = jnp.where(better, s, best_score)
        move = step_size * STEP_DECAY ** k.astype(x.dtype)
        x = project(x - move * _normalised(gradient))
        return (x, best_x, best_pred, best_score), None

    start_score = jnp.asarray(start_score, start.dtype)
    init = (project(start), start, template, start_score)
    (_, best_x, best_pred, best_score), _ = jax.lax.scan(body, init, jnp.arange(n_steps))
    return Refined(point=best_x, prediction=best_pred, score=best_score, improved=best_score < start_score)
