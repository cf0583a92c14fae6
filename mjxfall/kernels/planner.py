"""The fall planner: candidate evaluation and the decision procedure (DESIGN 3.5-3.6).

At the control trigger, for one robot state and one scene, predict where the
robot falls under every candidate strategy (pendulum fall on each
candidate's sequence of support polygons), score each direction against the
safe fall regions, and choose as the paper's Figure 4 does.

Candidates are laid out in a fixed order, which is also the tie order:
``[NA, LL, LR, steps of the left foot (R x A), steps of the right foot (R x A)]``.
The candidate axis is evaluated with ``jax.vmap`` inside the planner: it is
part of one scenario, and the function still batches with ``vmap`` outside.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjxfall import _struct
from mjxfall.kernels.angles import safe_atan2, wrap_angle
from mjxfall.kernels.geometry import SafeRegions, safe_fall_regions
from mjxfall.kernels.pendulum import predict_fall
from mjxfall.kernels.pendulum_pallas import predict_fall_end
from mjxfall.kernels.robot_params import LEFT, RIGHT, RobotParams
from mjxfall.kernels.refine import projected_descent
from mjxfall.kernels.scoring import (bisector_surrogate, clip_to_region, nearest_region, nearest_safe_bisector,
                                     score_directions, worst_score_within)
from mjxfall.kernels.strategies import (Strategy, allowable_step, project_allowable, step_targets, step_time,
                                        swing_leg_jacobian)
from mjxfall.kernels.support import support_polygon


@_struct.dataclass
class PlannerConfig:
    """Planner parameters. Sizes and the time grid are static; values are traced.

    Attributes:
      step_radii: (R,) step distances from the stance sole centre, m.
      step_angles: (A,) step directions from the stance sole's forward axis
        towards the swing foot's side, rad (mirrored for the right foot, so
        the grid of each foot is the mirror image of the other's).
      w1: weight of the region-width score term, in [0, 1).
      reach_factor: objects within this many robot heights count.
      fall_margin: capture point distance outside the polygon that triggers
        the fall, m.
      lateral_fall_margin: extra margin for a capture point leaving the
        polygon sideways (``triggers.directional_margin``), m.
      inclination_limit: trunk tilt that triggers the fall, rad.
      collinear_tolerance: control trigger residual, m.
      control_time_limit: plan at the latest this long after the fall
        trigger, s.
      refine_step_size: first move of step refinement, m (each later move
        is ``refine.STEP_DECAY`` of the one before).
      shaping_turn_weight: refinement of the partial-shaping direction: the
        price of turning the fall, in score per (turn / pi)^2.
      score_margins: (3,) rad, the error cone of a prediction by kind [No
        Action, lifts, steps]: a candidate scores the worst direction within
        this much of its predicted one (``candidate_scores``).
      dt: pendulum time step, s (static).
      n_steps: pendulum steps per phase; horizon = dt * n_steps (static).
      control_stride: pendulum steps per control period (static).
      collinear_window: K, capture points tested for collinearity (static).
      refine_steps: projected gradient steps that refine the best grid step
        target off the grid (``refine_best_step``); 0 is the grid alone (static).
      refine_shaping_steps: gradient steps that refine the desired direction
        of partial inertia shaping (``refine_desired_direction``); 0
        keeps the bisector of the nearest safe region (static).
      pendulum: the kernel of the 41 pendulums per push that
        ``evaluate_candidates`` solves (NA, the stance-sole tippings, then
        the lifts and steps after their switch): ``"scan"``, the XLA scan
        of ``predict_fall``; ``"pallas"``, the same step in one Pallas
        kernel over all lanes (``pendulum_pallas``; interpreted, slow, off
        a GPU); ``"auto"``: Pallas on a process with one GPU, the scan
        elsewhere (``uses_pallas``; static).
    """

    step_radii: jax.Array
    step_angles: jax.Array
    w1: jax.Array
    reach_factor: jax.Array
    fall_margin: jax.Array
    lateral_fall_margin: jax.Array
    inclination_limit: jax.Array
    collinear_tolerance: jax.Array
    control_time_limit: jax.Array
    refine_step_size: jax.Array
    shaping_turn_weight: jax.Array
    score_margins: jax.Array
    dt: float = _struct.static_field(default=0.02)
    n_steps: int = _struct.static_field(default=75)
    control_stride: int = _struct.static_field(default=1)
    collinear_window: int = _struct.static_field(default=5)
    refine_steps: int = _struct.static_field(default=0)
    refine_shaping_steps: int = _struct.static_field(default=0)
    pendulum: str = _struct.static_field(default="auto")

    @property
    def n_candidates(self) -> int:
        return 3 + 2 * self.step_radii.shape[0] * self.step_angles.shape[0]


# Defaults in user units (m, deg, s); the config layer reads them too.
PLANNER_DEFAULTS = dict(
    step_radii=(0.25, 0.40, 0.55),
    step_angles_deg=(10.0, 40.0, 70.0, 100.0, 130.0, 160.0),
    w1=0.5,
    reach_factor=1.5,
    fall_margin=0.0,
    lateral_fall_margin=0.0,
    inclination_limit_deg=20.0,
    collinear_tolerance=0.005,
    control_time_limit=0.2,
    dt=0.02,
    horizon=1.5,
    control_period=0.02,
    collinear_window=5,
    refine_steps=0,
    refine_step_size=0.06,
    refine_shaping_steps=0,
    shaping_turn_weight=0.5,
    score_margins_deg=(10.0, 15.0, 30.0),
    pendulum="auto",
)

#: ``PlannerConfig.pendulum``: which kernel solves the candidates' pendulums (``uses_pallas``).
PENDULUM_KERNELS = ("auto", "scan", "pallas")


def make_planner_config(**values) -> PlannerConfig:
    """A PlannerConfig from user units (see ``PLANNER_DEFAULTS``); missing keys take the defaults."""
    unknown = set(values) - set(PLANNER_DEFAULTS)
    if unknown:
        raise TypeError(f"unknown planner settings: {sorted(unknown)}")
    v = {**PLANNER_DEFAULTS, **values}
    if v["pendulum"] not in PENDULUM_KERNELS:
        raise ValueError(f"pendulum must be one of {PENDULUM_KERNELS}, not {v['pendulum']!r}")
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return PlannerConfig(
        step_radii=f32(v["step_radii"]),
        step_angles=f32(jnp.deg2rad(jnp.asarray(v["step_angles_deg"], jnp.float32))),
        w1=f32(v["w1"]),
        reach_factor=f32(v["reach_factor"]),
        fall_margin=f32(v["fall_margin"]),
        lateral_fall_margin=f32(v["lateral_fall_margin"]),
        inclination_limit=f32(jnp.deg2rad(v["inclination_limit_deg"])),
        collinear_tolerance=f32(v["collinear_tolerance"]),
        control_time_limit=f32(v["control_time_limit"]),
        refine_step_size=f32(v["refine_step_size"]),
        shaping_turn_weight=f32(v["shaping_turn_weight"]),
        score_margins=f32(jnp.deg2rad(jnp.asarray(v["score_margins_deg"], jnp.float32))),
        dt=float(v["dt"]),
        n_steps=int(round(v["horizon"] / v["dt"])),
        control_stride=max(1, int(round(v["control_period"] / v["dt"]))),
        collinear_window=int(v["collinear_window"]),
        refine_steps=int(v["refine_steps"]),
        refine_shaping_steps=int(v["refine_shaping_steps"]),
        pendulum=str(v["pendulum"]),
    )


def default_planner_config() -> PlannerConfig:
    """Defaults: 3 radii x 6 angles per foot (39 candidates), 20 ms RK4 steps over 1.5 s.

    At 20 ms the fall directions stay within 1 degree (99th percentile) and the
    touchdown times within 0.5 ms (95th) of a 2.5 ms integration.
    """
    return make_planner_config()


@_struct.dataclass
class RobotState:
    """The robot at the control trigger, in the ground frame (z up).

    Attributes:
      com_pos: (3,) m. com_vel: (3,) m/s.
      sole_centers: (2, 2) [left, right] sole centres, m. sole_yaws: (2,) rad.
      in_contact: (2,) bool, which soles are on the ground.
    """

    com_pos: jax.Array
    com_vel: jax.Array
    sole_centers: jax.Array
    sole_yaws: jax.Array
    in_contact: jax.Array


@_struct.dataclass
class Candidates:
    """Every candidate's prediction, C = 3 + 2 R A rows in the fixed order.

    Attributes:
      strategy: (C,) int32 ``Strategy`` values.
      target: (C, 2) step target (sole centre), m; NaN for NA and lifts.
      valid: (C,) bool: possible here (feet in contact, allowable, complete).
      complete: (C,) bool: the lift or step finishes before touchdown.
      direction: (C,) predicted fall direction, rad in [-pi, pi).
      time: (C,) predicted time to touchdown from the control trigger, s.
      falls: (C,) bool: the pendulum reaches touchdown height.
      caught: (C,) bool: the pendulum recovers (its capture point comes
        inside the polygon after the lift or step): the fall is caught.
      switch_time: (C,) when the polygon changes, s: a lift's unload time, a step's landing; 0 for NA.
      score: (C,) fall score; +inf where invalid.
    """

    strategy: jax.Array
    target: jax.Array
    valid: jax.Array
    complete: jax.Array
    direction: jax.Array
    time: jax.Array
    falls: jax.Array
    caught: jax.Array
    switch_time: jax.Array
    score: jax.Array


@_struct.dataclass
class Plan:
    """The planner's decision for one push (DESIGN 3.6).

    Attributes:
      strategy: int32 ``Strategy``. chosen: int32 index into the candidates.
      step_target: (2,) m, NaN unless a step is chosen.
      predicted_direction: rad. predicted_time: s. predicted_score: scalar,
        the chosen candidate's score over its error cone.
      desired_direction: direction that inertia shaping steers towards, rad:
        the bisector of the safe region nearest the chosen prediction when
        the predicted direction is unsafe, else the prediction itself.
      partial_shaping: bool, the chosen candidate's predicted direction
        itself is unsafe (its score without the error cone > 1) but a safe
        region exists.
      steady: bool, the fall was steady at the control trigger.
      unavoidable: bool, no safe fall region exists.
      refined: bool, the chosen candidate is a step whose target gradient
        refinement moved off the grid (``PlannerConfig.refine_steps``).
      regions: the SafeRegions about the CoM ground projection.
      candidates: every candidate's prediction.
    """

    strategy: jax.Array
    chosen: jax.Array
    step_target: jax.Array
    predicted_direction: jax.Array
    predicted_time: jax.Array
    predicted_score: jax.Array
    desired_direction: jax.Array
    partial_shaping: jax.Array
    steady: jax.Array
    unavoidable: jax.Array
    refined: jax.Array
    regions: SafeRegions
    candidates: Candidates


def state_at(path_pos, path_vel, time, dt):
    """Linear interpolation of a recorded pendulum path at ``time``.

    Args:
      path_pos, path_vel: (T + 1, 3) samples at 0, dt, ..., T dt.
      time: s (clipped to the recorded span). dt: s.

    Returns:
      (pos (3,), vel (3,)).
    """
    last = path_pos.shape[0] - 1
    x = jnp.clip(time / dt, 0.0, last)
    i0 = jnp.clip(jnp.floor(x).astype(jnp.int32), 0, max(last - 1, 0))
    frac = (x - i0)[None]
    pos = (1 - frac) * path_pos[i0] + frac * path_pos[jnp.minimum(i0 + 1, last)]
    vel = (1 - frac) * path_vel[i0] + frac * path_vel[jnp.minimum(i0 + 1, last)]
    return pos, vel


def robot_polygon(centers, yaws, contact, robot: RobotParams):
    """The support polygon the pendulum tips about: the hull of the soles in contact.

    A sole that alone supports the robot counts with its ``stance_sole_scale``
    share of length and width (about its centre): on one foot a robot held
    by joint PD rolls about its ankle before its centre of pressure reaches
    the sole's edge (``RobotParams``). Two soles count whole.

    Returns:
      (vertices (8, 2), mask (8,)) as ``support_polygon``.
    """
    contact = jnp.asarray(contact, bool)
    single = jnp.sum(contact.astype(jnp.int32)) == 1
    scale = jnp.where(single, robot.stance_sole_scale, jnp.ones_like(robot.stance_sole_scale))
    return support_polygon(centers, yaws, robot.sole_half_extents * scale, contact)


def _fall(pos, vel, centers, yaws, contact, robot: RobotParams, config: PlannerConfig):
    polygon, mask = robot_polygon(centers, yaws, contact, robot)
    return predict_fall(pos, vel, polygon, mask, robot.touchdown_height, dt=config.dt, n_steps=config.n_steps)


def _direction(start, end):
    delta = end[:2] - start[:2]
    return wrap_angle(safe_atan2(delta[1], delta[0]))


class StepLanding(NamedTuple):
    """One step of the swing foot: its timing, whether it may be taken, and the robot as it lands.

    Attributes:
      target: (2,) swing sole centre after the step, m. duration: s, lift and
      landing included (the candidate's switch time). complete: the foot lands
      before the tipping robot touches down, within the horizon. valid: the
      stance foot is down, the target allowable and the step complete.
      land_pos, land_vel: (3,) CoM at landing, m, m/s. land_polygon, land_mask:
      the hull of both soles after the step (``robot_polygon``).
    """

    target: jax.Array
    duration: jax.Array
    complete: jax.Array
    valid: jax.Array
    land_pos: jax.Array
    land_vel: jax.Array
    land_polygon: jax.Array
    land_mask: jax.Array


def step_duration(state: RobotState, swing, target, robot: RobotParams):
    """How long a step of the ``swing`` foot to ``target`` takes, lift-off to landing, s (``step_time``)."""
    side = jnp.where(swing == LEFT, 1.0, -1.0).astype(state.com_pos.dtype)
    # d(p_R - p_L): the right foot moving adds, the left foot moving subtracts.
    displacement = side * -(target - state.sole_centers[swing])
    return step_time(
        displacement, swing_leg_jacobian(robot.foot_jacobian, swing), robot.leg_velocity_limits,
        robot.lift_time, robot.landing_time,
    )


def step_landing(state: RobotState, swing, target, tip, robot: RobotParams, config: PlannerConfig,
                 landed=None) -> StepLanding:
    """A step of the ``swing`` foot to ``target``, up to its landing (phase 1 of a step candidate).

    Args:
      state: the robot at the control trigger.
      swing: ``LEFT`` or ``RIGHT`` (may be traced). target: (2,) m.
      tip: (path_pos, path_vel, falls, time) of the pendulum tipping about
        the stance sole alone from the control trigger.
      robot, config: parameters.
      landed: optional (pos, vel), the tipping's state at the landing
        (``step_duration``) when it is known already (the Pallas kernel's
        query); then the path of ``tip`` is not read and may be None.
    """
    centers, yaws, contact = state.sole_centers, state.sole_yaws, state.in_contact
    tip_path_pos, tip_path_vel, tip_falls, tip_time = tip
    stance = 1 - swing
    duration = step_duration(state, swing, target, robot)
    complete = ~(tip_falls & (tip_time <= duration)) & (duration < config.dt * config.n_steps)
    allowed = allowable_step(target, centers[stance], yaws[stance], swing, robot.leg_spread, robot.min_foot_gap)
    if landed is None:
        land_pos, land_vel = state_at(tip_path_pos, tip_path_vel, duration, config.dt)
    else:
        land_pos, land_vel = landed
    land_poly, land_mask = robot_polygon(centers.at[swing].set(target), yaws, jnp.ones(2, bool), robot)
    valid = contact[stance] & allowed & complete
    return StepLanding(target, duration, complete, valid, land_pos, land_vel, land_poly, land_mask)


def stance_tipping(state: RobotState, swing, robot: RobotParams, config: PlannerConfig):
    """The pendulum tipping about the stance sole alone while the ``swing`` foot travels: a FallPrediction."""
    return _fall(state.com_pos, state.com_vel, state.sole_centers, state.sole_yaws, jnp.arange(2) == 1 - swing,
                 robot, config)


def step_prediction(state: RobotState, swing, target, tip, robot: RobotParams, config: PlannerConfig) -> dict:
    """A step candidate's whole prediction: ``step_landing``, then the fall on the polygon after it.

    Returns:
      dict of scalars: direction (rad), time (s from the control trigger to
      touchdown), falls, caught, switch_time (the landing, s), complete, valid.
    """
    land = step_landing(state, swing, target, tip, robot, config)
    after = predict_fall(land.land_pos, land.land_vel, land.land_polygon, land.land_mask, robot.touchdown_height,
                         dt=config.dt, n_steps=config.n_steps)
    return dict(direction=_direction(state.com_pos, after.final_pos), time=land.duration + after.time,
                falls=after.falls, caught=after.recovered, switch_time=land.duration, complete=land.complete,
                valid=land.valid)


def uses_pallas(config: PlannerConfig) -> bool:
    """Whether the planner's pendulums after the control trigger run in the Pallas kernel, read when the
    planner is traced: ``config.pendulum`` "pallas", or "auto" on a process with one GPU. (XLA cannot split a
    Pallas call over devices: a batch sharded over several would be gathered and solved whole on each.)"""
    if config.pendulum == "auto":
        return jax.default_backend() == "gpu" and jax.local_device_count() == 1
    return config.pendulum == "pallas"


def landing_pendulum(pos, vel, polygon, mask, robot: RobotParams, config: PlannerConfig):
    """The fall after a lift or a step's landing, by the kernel ``config.pendulum`` names.

    Only the outcome is needed (no path), so on a GPU it runs in the Pallas
    kernel, where the whole integration stays on chip; both kernels run the
    same step (``pendulum._fall_step``).

    Returns:
      A ``FallPrediction`` (scan) or ``pendulum_pallas.FallEnd`` (Pallas):
      both have ``final_pos``, ``time``, ``falls`` and ``recovered``.
    """
    kwargs = dict(dt=config.dt, n_steps=config.n_steps)
    if uses_pallas(config):
        return predict_fall_end(pos, vel, polygon, mask, robot.touchdown_height, **kwargs)
    return predict_fall(pos, vel, polygon, mask, robot.touchdown_height, **kwargs)


#: A candidate scoring at most this is safe over its whole error cone (``candidate_scores``).
CONE_SAFE = 1.0
#: At most this, its predicted direction is safe (a cone that is not safe scores 1 + the direction's own score).
DIRECTION_SAFE = 2.0


def candidate_scores(direction, caught, valid, regions: SafeRegions, w1, margin=0.0):
    """The planner's score of candidates: lower is safer, <= 1 safe over the whole error cone, +inf where invalid.

    A caught fall scores 0, not falling being the safest fall; one whose
    pendulum has merely not landed within the horizon is scored on the
    direction it was falling in. A prediction is only as good as its error
    cone (``margin``, rad, per candidate: ``candidate_margins``), so a
    candidate is safe (<= 1) only if every direction within it is, and it
    then scores the worst of them (``scoring.worst_score_within``). Any
    other scores 1 + its direction's own score: it ranks after every
    candidate whose cone is safe, and among the rest as without cones (where
    nothing is surely safe, the worst edge of a cone says less than the
    prediction itself: ranking by it made the ring of posts worse, README
    "Error cones in the score").
    """
    own = score_directions(direction, regions, w1)
    cone = worst_score_within(direction, margin, regions, w1)
    raw = jnp.where(cone <= CONE_SAFE, cone, CONE_SAFE + own)
    score = jnp.where(caught & jnp.isfinite(raw), 0.0, raw)
    return jnp.where(valid, score, jnp.inf)


def candidate_margins(strategy, config: PlannerConfig):
    """Each candidate's error cone, rad: ``config.score_margins`` of its kind (No Action, a lift, a step)."""
    kind = jnp.where(strategy == Strategy.NO_ACTION, 0, jnp.where(strategy >= Strategy.STEP_LEFT, 2, 1))
    return config.score_margins[kind]


def evaluate_candidates(state: RobotState, robot: RobotParams, config: PlannerConfig) -> Candidates:
    """Predict the fall of every candidate strategy (scores left at +inf).

    The 42 pendulum solves of a push run as two batched solves, one per
    phase: first from the control-trigger state on the current polygon (NA)
    and on each stance sole alone (the tipping while a foot swings); then
    from the end of a lift or a step's landing on the polygon after it
    (2 lifts, 2 R A steps). Fewer, wider scans compile faster and run with
    less per-step overhead than one scan per kind of candidate.

    Args:
      state: the robot at the control trigger.
      robot: robot parameters. config: planner parameters.

    Returns:
      Candidates with ``score`` unset (+inf); ``plan_fall`` fills it.
    """
    c0, v0 = state.com_pos, state.com_vel
    centers, yaws, contact = state.sole_centers, state.sole_yaws, state.in_contact
    dtype = c0.dtype
    both_down = contact[LEFT] & contact[RIGHT]
    feet = jnp.arange(2)
    swings = jnp.array([LEFT, RIGHT])

    def polygon(soles, touching):
        return robot_polygon(soles, yaws, touching, robot)

    def fall(pos, vel, poly, mask):
        return predict_fall(pos, vel, poly, mask, robot.touchdown_height, dt=config.dt, n_steps=config.n_steps)

    def landing_fall(pos, vel, poly, mask):
        return landing_pendulum(pos, vel, poly, mask, robot, config)

    # The step grid of each swing foot [LEFT, RIGHT] and each step's duration (lift-off to landing).
    def grid(swing):
        side = jnp.where(swing == LEFT, 1.0, -1.0).astype(dtype)
        stance = 1 - swing
        return step_targets(centers[stance], yaws[stance], config.step_radii, side * config.step_angles)

    grid_targets = jax.vmap(grid)(swings)
    grid_durations = jax.vmap(lambda swing, ts: jax.vmap(lambda t: step_duration(state, swing, t, robot))(ts))(
        swings, grid_targets)

    # Phase 1, from the control trigger: [NA, stance sole for a left step, for a right step]. Lifts start on
    # the NA path, which tips on the same polygon until the lifted foot unloads; a step lands on the tipping
    # about its stance sole at its duration.
    first_contact = jnp.stack([contact, feet == RIGHT, feet == LEFT])
    first_poly, first_mask = jax.vmap(lambda touching: polygon(centers, touching))(first_contact)
    if uses_pallas(config):
        unload = jnp.full(grid_durations.shape[1:], robot.lift_unload_time, dtype)
        queries = jnp.concatenate([unload[None], grid_durations.astype(dtype)])
        first = jax.vmap(lambda poly, mask, q: predict_fall_end(
            c0, v0, poly, mask, robot.touchdown_height, q, dt=config.dt, n_steps=config.n_steps))(
            first_poly, first_mask, queries)
        lift_pos, lift_vel = first.query_pos[0, 0], first.query_vel[0, 0]
        landed = (first.query_pos[1:], first.query_vel[1:])
    else:
        first = jax.vmap(fall, in_axes=(None, None, 0, 0))(c0, v0, first_poly, first_mask)
        lift_pos, lift_vel = state_at(first.path_pos[0], first.path_vel[0], robot.lift_unload_time, config.dt)
        landed = jax.vmap(lambda pp, pv, ds: jax.vmap(lambda d: state_at(pp, pv, d, config.dt))(ds))(
            first.path_pos[1:], first.path_vel[1:], grid_durations)
    na = jax.tree.map(lambda x: x[0], first)
    tipping = jax.tree.map(lambda x: x[1:], first)  # (2,) swing foot [LEFT, RIGHT]
    lift_complete = ~(na.falls & (na.time <= robot.lift_time))
    lift_poly, lift_mask = jax.vmap(lambda lifted: polygon(centers, contact & (feet != lifted)))(swings)

    # Steps: while the swing foot travels, the robot tips about the stance
    # sole alone; at landing the polygon becomes the hull of both soles.
    def steps(swing, targets, tip_falls, tip_time, land_pos, land_vel):
        tip = (None, None, tip_falls, tip_time)
        return jax.vmap(lambda target, pos, vel: step_landing(state, swing, target, tip, robot, config, (pos, vel)))(
            targets, land_pos, land_vel)

    step_results = jax.vmap(steps)(swings, grid_targets, tipping.falls, tipping.time, *landed)
    targets, durations, step_complete, step_valid = (step_results.target, step_results.duration,
                                                     step_results.complete, step_results.valid)
    land_pos, land_vel, land_poly, land_mask = (step_results.land_pos, step_results.land_vel,
                                                step_results.land_polygon, step_results.land_mask)
    n_step = 2 * targets.shape[1]

    # Phase 2: [LL, LR, steps of the left foot, steps of the right foot].
    flat = lambda x: x.reshape((n_step,) + x.shape[2:])  # noqa: E731
    second = jax.vmap(landing_fall)(
        jnp.concatenate([jnp.stack([lift_pos, lift_pos]), flat(land_pos)]),
        jnp.concatenate([jnp.stack([lift_vel, lift_vel]), flat(land_vel)]),
        jnp.concatenate([lift_poly, flat(land_poly)]),
        jnp.concatenate([lift_mask, flat(land_mask)]),
    )

    nan2 = jnp.full((3, 2), jnp.nan, dtype)
    strategy = jnp.concatenate(
        [
            jnp.array([Strategy.NO_ACTION, Strategy.LIFT_LEFT, Strategy.LIFT_RIGHT], jnp.int32),
            jnp.repeat(jnp.array([Strategy.STEP_LEFT, Strategy.STEP_RIGHT], jnp.int32), n_step // 2),
        ]
    )
    final = jnp.concatenate([na.final_pos[None], second.final_pos])
    falls = jnp.concatenate([na.falls[None], second.falls])
    caught = jnp.concatenate([na.recovered[None], second.recovered])
    switch = jnp.concatenate(
        [jnp.zeros(1, dtype), jnp.full(2, robot.lift_unload_time, dtype), durations.reshape(n_step).astype(dtype)]
    )
    time = jnp.concatenate([na.time[None], switch[1:] + second.time])
    complete = jnp.concatenate([jnp.ones(1, bool), jnp.full(2, lift_complete), step_complete.reshape(n_step)])
    valid = jnp.concatenate([jnp.ones(1, bool), jnp.full(2, lift_complete & both_down), step_valid.reshape(n_step)])
    direction = jax.vmap(lambda end: _direction(c0, end))(final)
    return Candidates(
        strategy=strategy,
        target=jnp.concatenate([nan2, targets.reshape(n_step, 2)]),
        valid=valid,
        complete=complete,
        direction=direction,
        time=time,
        falls=falls,
        caught=caught,
        switch_time=switch,
        score=jnp.full(direction.shape, jnp.inf, dtype),
    )


def refine_best_step(state: RobotState, cands: Candidates, regions: SafeRegions, robot: RobotParams,
                     config: PlannerConfig) -> tuple[Candidates, jax.Array]:
    """Move the best-scoring grid step off the grid where that lowers its score (``kernels.refine``).

    From the best step candidate's target, ``config.refine_steps``
    projected gradient steps on the bisector surrogate of its predicted fall
    direction (``scoring.bisector_surrogate``), each projected onto the
    allowable stepping region (``strategies.project_allowable``). A target
    that scores strictly lower and is valid (allowable, and landing before
    the tipping robot touches down) replaces that candidate's row: its
    target, timing, prediction and score. The candidate layout is unchanged,
    so the executor and the oracle run the refined step as any other.

    Returns:
      (candidates, index of the replaced row, or -1 when no row improved).
    """
    n = cands.score.shape[0]
    step_scores = jnp.where(jnp.arange(n) >= 3, cands.score, jnp.inf)
    best = jnp.argmin(step_scores).astype(jnp.int32)
    swing = jnp.where(cands.strategy[best] == Strategy.STEP_LEFT, LEFT, RIGHT)
    stance = 1 - swing
    tipping = stance_tipping(state, swing, robot, config)
    tip = (tipping.path_pos, tipping.path_vel, tipping.falls, tipping.time)

    def predict(target):
        return step_prediction(state, swing, target, tip, robot, config)

    result = projected_descent(
        predict,
        surrogate=lambda p: bisector_surrogate(p["direction"], regions),
        score=lambda p: candidate_scores(p["direction"], p["caught"], p["valid"], regions, config.w1,
                                         config.score_margins[2]),
        project=lambda t: project_allowable(t, state.sole_centers[stance], state.sole_yaws[stance], swing,
                                            robot.leg_spread, robot.min_foot_gap),
        start=jnp.nan_to_num(cands.target[best]),
        start_score=step_scores[best],
        n_steps=config.refine_steps,
        step_size=config.refine_step_size,
    )
    p = result.prediction

    def put(column, value):
        return jnp.where(result.improved, column.at[best].set(jnp.asarray(value, column.dtype)), column)

    cands = cands.replace(
        target=put(cands.target, result.point), direction=put(cands.direction, p["direction"]),
        time=put(cands.time, p["time"]), falls=put(cands.falls, p["falls"]), caught=put(cands.caught, p["caught"]),
        switch_time=put(cands.switch_time, p["switch_time"]), complete=put(cands.complete, p["complete"]),
        valid=put(cands.valid, p["valid"]), score=put(cands.score, result.score),
    )
    return cands, jnp.where(result.improved, best, -1).astype(jnp.int32)


def refine_desired_direction(predicted, regions: SafeRegions, config: PlannerConfig):
    """The partial-shaping direction: a point of the safe region nearest ``predicted`` that is safe and near.

    The grid's choice is the region's bisector, the safest direction in it
    but the farthest to turn to. Shaping turns a fall by a limited angle in
    the time it has, so ``config.refine_shaping_steps`` projected gradient
    steps (within the region) minimise score(u) + shaping_turn_weight *
    (turn / pi)^2, turn = |wrap(u - predicted)|, starting from the bisector.
    Without a valid region the bisector rule's answer is returned.

    Returns:
      rad in [-pi, pi).
    """
    index = nearest_region(predicted, regions)
    start = nearest_safe_bisector(predicted, regions)

    def objective(u):
        turn = wrap_angle(u - predicted) / jnp.pi
        return score_directions(u, regions, config.w1) + config.shaping_turn_weight * turn * turn

    result = projected_descent(
        predict=objective, surrogate=lambda j: j, score=lambda j: j,
        project=lambda u: clip_to_region(u, index, regions),
        start=start, start_score=objective(start), n_steps=config.refine_shaping_steps,
        step_size=0.25 * regions.width[index],
    )
    ok = jnp.any(regions.valid) & jnp.isfinite(result.score)
    return wrap_angle(jnp.where(ok, result.point, start))


def plan_fall(state: RobotState, objects, steady, robot: RobotParams, config: PlannerConfig) -> Plan:
    """Choose a strategy at the control trigger (DESIGN 3.6).

    1. No safe fall region: No Action, flagged unavoidable.
    2. A steady fall: if No Action is safe (score <= 1), do nothing; else if
       the better lift is safe, lift that leg. Doing less is preferred to a
       lower score: an action that is not needed only adds execution error.
    3. Otherwise take the lowest score over all valid candidates, steps
       included.
    4. If its predicted direction is unsafe, set partial inertia shaping
       towards the bisector of the safe region nearest that direction.

    "Safe" in 2 is safe over the candidate's error cone (``candidate_scores``).
    Where no candidate is, 2-3 run on the directions' own scores, as a
    planner without cones would: the cones only decide where some candidate
    is surely safe.

    With ``config.refine_steps`` > 0 the best grid step is first refined off
    the grid (``refine_best_step``), and the refined step competes in 2-3 as
    any other; with ``config.refine_shaping_steps`` > 0 the partial-shaping
    direction of 4 is refined within its region (``refine_desired_direction``).

    A candidate whose fall is caught (the pendulum's capture point comes
    inside the polygon after the lift or step) scores 0: not falling is the
    safest fall. One whose pendulum has merely not landed within the
    planner's horizon is scored on the direction it was falling in: a fall
    that is still going is not a caught one. Every other candidate scores
    the worst direction within its kind's error cone (``config.score_margins``)
    where the whole cone is safe (<= 1: safe even where the prediction is off
    by that much), else 1 + its own direction's score.

    Args:
      state: the robot at the control trigger (ground frame).
      objects: (N, 3) ``[x, y, r]`` rows in the ground frame, m; r <= 0 rows
        are padding. They are re-centred on the CoM ground projection here.
      steady: bool, from the control trigger.
      robot, config: parameters.

    Returns:
      Plan.
    """
    objects = jnp.asarray(objects, state.com_pos.dtype)
    relative = objects.at[:, :2].add(-state.com_pos[:2])
    regions = safe_fall_regions(relative, robot.robot_radius, robot.height, config.reach_factor)
    cands = evaluate_candidates(state, robot, config)
    cands = cands.replace(score=candidate_scores(cands.direction, cands.caught, cands.valid, regions, config.w1,
                                                 candidate_margins(cands.strategy, config)))
    refined_row = jnp.int32(-1)
    if config.refine_steps > 0:
        cands, refined_row = refine_best_step(state, cands, regions, robot, config)
    score = cands.score

    unavoidable = ~jnp.any(regions.valid)
    lifts = jnp.where((jnp.arange(score.shape[0]) >= 1) & (jnp.arange(score.shape[0]) < 3), score, jnp.inf)
    best_lift = jnp.argmin(lifts)
    best_any = jnp.argmin(score)

    def steady_rule(bound):
        # A steady fall: No Action if it scores within ``bound``, else the better lift if it does.
        return jnp.where(steady & (score[0] <= bound), 0, jnp.where(steady & (lifts[best_lift] <= bound), best_lift,
                                                                  best_any))

    # Where no candidate is safe over its error cone, every score is 1 + the direction's own (candidate_scores),
    # and "safe" is DIRECTION_SAFE: the rule runs as it would without cones.
    chosen = jnp.where(score[best_any] <= CONE_SAFE, steady_rule(CONE_SAFE), steady_rule(DIRECTION_SAFE))
    chosen = jnp.where(unavoidable, 0, chosen).astype(jnp.int32)

    predicted = cands.direction[chosen]
    chosen_score = score[chosen]
    # Shaping steers the fall only where its predicted direction itself is unsafe, not where merely its error
    # cone reaches an object: turning a fall that is predicted safe swings the arms towards what it would miss
    # (on the paper grid, shaping the cone-unsafe No Action choices hit 7 pushes the baseline left harmless).
    # (The chosen candidate is valid wherever a safe region exists.)
    partial = ~cands.caught[chosen] & (score_directions(predicted, regions, config.w1) > 1.0) & ~unavoidable
    aim = nearest_safe_bisector(predicted, regions)
    if config.refine_shaping_steps > 0:
        aim = refine_desired_direction(predicted, regions, config)
    desired = jnp.where(partial, aim, predicted)
    strategy = cands.strategy[chosen]
    is_step = strategy >= Strategy.STEP_LEFT
    return Plan(
        strategy=strategy,
        chosen=chosen,
        step_target=jnp.where(is_step, cands.target[chosen], jnp.nan),
        predicted_direction=predicted,
        predicted_time=cands.time[chosen],
        predicted_score=chosen_score,
        desired_direction=desired,
        partial_shaping=partial,
        steady=jnp.asarray(steady, bool),
        unavoidable=unavoidable,
        refined=chosen == refined_row,
        regions=regions,
        candidates=cands,
    )


def candidate_path(state: RobotState, strategy, target, switch_time, robot: RobotParams, config: PlannerConfig):
    """The predicted CoM path of one candidate, for pictures.

    Args:
      state: the robot at the control trigger.
      strategy: int ``Strategy``. target: (2,) step target (ignored unless a
        step). switch_time: when the polygon changes, s.
      robot, config: parameters.

    Returns:
      (2 * (n_steps + 1), 3) CoM positions, m: the first phase (up to the
      lift or landing), then the second; samples after touchdown repeat.
    """
    centers, yaws, contact = state.sole_centers, state.sole_yaws, state.in_contact
    index = jnp.arange(2)
    lift_left, lift_right = strategy == Strategy.LIFT_LEFT, strategy == Strategy.LIFT_RIGHT
    step_left, step_right = strategy == Strategy.STEP_LEFT, strategy == Strategy.STEP_RIGHT
    # Phase 1: the current polygon (NA, lifts) or the stance sole alone (steps).
    first = jnp.where(step_left, index == RIGHT, jnp.where(step_right, index == LEFT, contact))
    # Phase 2: the other sole only after a lift; both soles after a step.
    second = jnp.where(
        lift_left, contact & (index == RIGHT), jnp.where(lift_right, contact & (index == LEFT), jnp.ones(2, bool))
    )
    second = jnp.where(strategy == Strategy.NO_ACTION, contact, second)
    swing = jnp.where(step_left, LEFT, RIGHT)
    landed = jnp.where(step_left | step_right, centers.at[swing].set(target), centers)
    first_polygon, first_mask = robot_polygon(centers, yaws, first, robot)
    phase1 = predict_fall(
        state.com_pos, state.com_vel, first_polygon, first_mask, robot.touchdown_height,
        dt=config.dt, n_steps=config.n_steps, max_time=switch_time,
    )
    second_polygon, second_mask = robot_polygon(landed, yaws, second, robot)
    phase2 = predict_fall(
        phase1.final_pos, phase1.final_vel, second_polygon, second_mask, robot.touchdown_height,
        dt=config.dt, n_steps=config.n_steps,
    )
    return jnp.concatenate([phase1.path_pos, phase2.path_pos])
