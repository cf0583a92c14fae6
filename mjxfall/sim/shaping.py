"""Inertia shaping in MJX (DESIGN 3.6 step 4, 3.7): CRB inertia, its Jacobian, the pass-2 hook.

The array math lives in :mod:`mjxfall.kernels.inertia`; this module reads
the robot off an ``mjx.Data`` and closes the loop in pass 2
(:mod:`mjxfall.sim.validate`).

* :func:`crb_inertia_from_data`: ``I_P`` from ``data.xipos``, ``data.ximat``,
  ``model.body_mass`` and ``model.body_inertia``.
* :func:`angular_momentum_from_data`: L about P, from ``cvel`` (each body's
  spin ``I_b w_b`` plus ``m_b r_b x v_b``).
* :func:`inertia_jacobian`: ``d vec(I_P) / dq`` (6, n) over the controlled
  joints by ``jax.jacfwd`` through ``mjx.kinematics`` on ``qpos``. With an
  ``anchor_body`` the joint motion is taken with that body held where it is
  (the stance foot on the floor, the pivot fixed to it); without, with the
  free root held.
* :func:`pivot_point`: the centre of pressure P of a tipping robot, the
  point of the support polygon's boundary nearest the capture point (the
  pendulum's pivot, DESIGN 3.3), on the floor; and the foot it lies on.
* :class:`InertiaShaper`: the pass-2 controller hook (partial shaping while
  a lift or step executes, whole-body shaping once it is done and the
  monitored fall direction is unsafe), with its per-environment
  :class:`ShapingContext` (safe regions, flags) and :class:`ShapingState`.

All functions are of one environment; ``RobotModel`` index arrays are static.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from mjxfall import _struct
from mjxfall.kernels import inertia as ik
from mjxfall.kernels.angles import safe_atan2, safe_norm
from mjxfall.kernels.geometry import SafeRegions, safe_fall_regions
from mjxfall.kernels.scoring import nearest_safe_bisector, score_directions, unsafe_depth, worst_score_on_arc
from mjxfall.kernels.support import capture_point, nearest_boundary_point, support_polygon
from mjxfall.sim import mjx_state

#: Default share of the spec's joint speed limits that shaping may use (see
#: ``kernels.inertia.DEFAULT_SHAPING_GAIN``: faster shaping turned falls the wrong way).
DEFAULT_SPEED_FRACTION = 0.3

#: Below this CoM displacement from the control trigger (m) the monitored fall
#: direction is the CoM velocity's; above, the displacement's.
DEFAULT_MIN_DISPLACEMENT = 0.02

#: Whole-body shaping waits for the fall to be certain: the trunk inclined at
#: least this much (rad) and the capture point outside the support polygon.
#: A robot the step has caught stands within a few degrees of upright, and
#: shaping it then only pushes it over.
DEFAULT_MIN_INCLINATION = float(np.deg2rad(10.0))

#: m the capture point must lie outside the support polygon for a fall to be certain.
DEFAULT_CAPTURE_MARGIN = 0.0

#: Whole-body shaping starts only when the monitored fall direction lies at
#: least this far (rad) inside a blocked arc: a fall near the edge of a safe
#: region is as likely safe as not, and shaping it only adds reach (the arms
#: swing out) and noise. Measured on the paper scene grid and the ring of
#: posts (README, "The full controller"): 5 deg still harmed the paper scene
#: (75 hits against placement's 74), 10 and 15 deg helped both, 15 most.
DEFAULT_MIN_UNSAFE_DEPTH = float(np.deg2rad(15.0))


def robot_bodies(robot) -> np.ndarray:
    """Body ids (numpy int32) of the robot: the free trunk's kinematic tree."""
    return mjx_state._robot_bodies(robot)


def _bodies(model, bodies):
    if bodies is None:
        return np.arange(1, int(model.nbody), dtype=np.int32)
    return np.asarray(bodies, dtype=np.int32)


def crb_inertia_from_data(mjx_model, mjx_data, point, bodies=None) -> jax.Array:
    """CRB inertia (3, 3) about the world ``point`` of ``bodies`` (default all but the world), kg m^2.

    Args:
      mjx_model: ``mjx.Model`` (or ``mujoco.MjModel``): ``body_mass``,
        ``body_inertia``.
      mjx_data: ``mjx.Data`` with current kinematics (``xipos``, ``ximat``).
      point: (3,) world point P, m.
      bodies: body ids (numpy), e.g. ``robot_bodies(robot)``.
    """
    b = _bodies(mjx_model, bodies)
    dtype = mjx_data.xipos.dtype
    return ik.crb_inertia(
        mjx_data.xipos[b],
        mjx_data.ximat[b],
        jnp.asarray(mjx_model.body_mass, dtype)[b],
        jnp.asarray(mjx_model.body_inertia, dtype)[b],
        point,
    )


def crb_inertia_vec_from_data(mjx_model, mjx_data, point, bodies=None) -> jax.Array:
    """The 6-vector ``[xx, yy, zz, xy, xz, yz]`` of :func:`crb_inertia_from_data`."""
    return ik.inertia_to_vec(crb_inertia_from_data(mjx_model, mjx_data, point, bodies))


def angular_momentum_from_data(mjx_model, mjx_data, point, bodies=None) -> jax.Array:
    """Angular momentum (3,) of ``bodies`` about the fixed world ``point``, kg m^2/s.

    ``sum_b R_b I_b R_b^T w_b + m_b (c_b - P) x v_b`` with MuJoCo's
    ``cvel = [w; v at subtree_com[rootid]]`` (needs ``fwd_velocity``).
    """
    b = _bodies(mjx_model, bodies)
    d = mjx_data
    dtype = d.xipos.dtype
    root = np.asarray(mjx_model.body_rootid)[b]
    ang, lin = d.cvel[b, :3], d.cvel[b, 3:]
    c = d.xipos[b]
    v = lin + jnp.cross(ang, c - d.subtree_com[root])
    rot = d.ximat[b].reshape(-1, 3, 3)
    inertia = jnp.asarray(mjx_model.body_inertia, dtype)[b]
    mass = jnp.asarray(mjx_model.body_mass, dtype)[b]
    spin = jnp.einsum("bij,bj,bkj,bk->i", rot, inertia, rot, ang)
    orbit = jnp.sum(mass[:, None] * jnp.cross(c - jnp.asarray(point, dtype), v), axis=0)
    return spin + orbit


def inertia_jacobian(mjx_model, mjx_data, robot, point, anchor_body=None, bodies=None):
    """The CRB inertia 6-vector about ``point`` and its Jacobian over the controlled joints.

    ``jax.jacfwd`` of ``q -> vec(I_P(q))`` with ``q`` the controlled joint
    angles written into ``qpos`` (``robot.qpos_adr``) and the kinematics
    recomputed by ``mjx.kinematics``. With ``anchor_body`` (an int, may be
    traced) every body pose is re-expressed so that the anchor keeps its
    current pose: the joints then move the rest of the robot about the
    anchored foot, as they do for a robot standing (tipping) on that foot,
    and P (fixed to the world) stays on its sole. Without it the free root
    keeps its pose.

    Args:
      mjx_model: ``mjx.Model``. mjx_data: ``mjx.Data`` (its ``qpos``).
      robot: RobotModel (static). point: (3,) world P, m.
      anchor_body: body id held fixed, or None (the root).
      bodies: the bodies summed (default ``robot_bodies(robot)``).

    Returns:
      (vec (6,) kg m^2, jacobian (6, n) kg m^2/rad).
    """
    bodies = robot_bodies(robot) if bodies is None else np.asarray(bodies, np.int32)
    adr = np.asarray(robot.qpos_adr)
    d0 = mjx_data
    point = jnp.asarray(point, d0.qpos.dtype)
    mass = jnp.asarray(mjx_model.body_mass, d0.xipos.dtype)[bodies]
    inertia = jnp.asarray(mjx_model.body_inertia, d0.xipos.dtype)[bodies]
    if anchor_body is not None:
        d_ref = mjx.kinematics(mjx_model, d0)
        rot0 = jax.lax.stop_gradient(d_ref.xmat[anchor_body])
        pos0 = jax.lax.stop_gradient(d_ref.xpos[anchor_body])

    def f(q):
        d = mjx.kinematics(mjx_model, d0.replace(qpos=d0.qpos.at[adr].set(q)))
        xipos, ximat = d.xipos[bodies], d.ximat[bodies].reshape(-1, 3, 3)
        if anchor_body is not None:
            t = rot0 @ d.xmat[anchor_body].T
            xipos = (xipos - d.xpos[anchor_body]) @ t.T + pos0
            ximat = jnp.einsum("ij,bjk->bik", t, ximat)
        vec = ik.inertia_to_vec(ik.crb_inertia(xipos, ximat, mass, inertia, point))
        return vec, vec

    jac, vec = jax.jacfwd(f, has_aux=True)(d0.qpos[adr])
    return vec, jac


@_struct.dataclass
class Pivot:
    """The tipping pivot of one state.

    Attributes:
      point: (3,) world P on the floor, m.
      foot: int32, the foot (0 left, 1 right) whose sole centre is nearest P.
      contact: (2,) bool, the soles in contact.
      supported: bool, some sole is in contact (else P is the sole centre
        nearest the capture point, on the floor).
      capture_outside: m, the capture point's signed distance outside the
        support polygon (negative inside: the robot can still stop; +inf
        with no sole in contact).
    """

    point: jax.Array
    foot: jax.Array
    contact: jax.Array
    supported: jax.Array
    capture_outside: jax.Array


def pivot_point(robot, mjx_data, height_tol=mjx_state.CONTACT_HEIGHT_TOL, tilt_tol=mjx_state.CONTACT_TILT_TOL) -> Pivot:
    """The centre of pressure of a tipping robot: the support boundary point nearest the capture point."""
    state = mjx_state.planner_state(mjx_data, robot, height_tol, tilt_tol)
    dtype = state.com_pos.dtype
    cp = capture_point(state.com_pos, state.com_vel)
    poly, mask = support_polygon(state.sole_centers, state.sole_yaws, jnp.asarray(robot.sole_half_extents, dtype),
                                 state.in_contact)
    supported = jnp.any(state.in_contact)
    bp = nearest_boundary_point(cp, poly, mask)
    to_cp = jnp.linalg.norm(state.sole_centers - cp[None, :], axis=-1)
    nearest_sole = state.sole_centers[jnp.argmin(to_cp)]
    xy = jnp.where(supported & jnp.all(jnp.isfinite(bp.point)), bp.point, nearest_sole)
    dist = jnp.linalg.norm(state.sole_centers - xy[None, :], axis=-1)
    dist = jnp.where(state.in_contact | ~supported, dist, jnp.inf)
    foot = jnp.argmin(dist).astype(jnp.int32)
    point = jnp.concatenate([xy, jnp.full((1,), robot.floor_z, dtype)])
    outside = jnp.where(supported, bp.signed_distance, jnp.inf).astype(dtype)
    return Pivot(point=point, foot=foot, contact=state.in_contact, supported=supported, capture_outside=outside)


def fall_turn(reference, actual, desired):
    """How far ``actual`` turned towards ``desired`` from ``reference`` (all rad, any shape), rad.

    ``d(reference, desired) - d(actual, desired)`` with ``d`` the angular
    distance: positive when the fall with shaping (``actual``) ended nearer
    the desired direction than the one without (``reference``). NaN where an
    input is NaN.
    """
    from mjxfall.kernels.angles import angular_distance

    return angular_distance(reference, desired) - angular_distance(actual, desired)


# --------------------------------------------------------------------------
# The controller hook of pass 2


@_struct.dataclass
class ShapingContext:
    """What the shaping hook knows of one environment (built once, before pass 2).

    Attributes:
      regions: SafeRegions about the CoM ground projection at the control
        trigger (``safe_fall_regions`` of the env's objects, the planner's
        robot radius, height and reach).
      com_at_control: (3,) world CoM at the control trigger, m.
      partial: bool, the plan asks for partial shaping (its chosen
        candidate is unsafe and a safe region exists).
      enable_partial: bool, partial shaping is switched on (the variant).
      enable_whole: bool, whole-body shaping after the strategy is switched on.
      gain: k of ``dI/dt = k (I_d - I)``, 1/s (traced, so gains can be
        compared in one batch); NaN = the shaper's own.
      speed_fraction: shaping joint speeds are kept within this share of the
        spec's speed limits; NaN = the shaper's own.
      use_legs: bool, whole-body shaping may move the leg joints (those of
        the pivot foot's leg and of legs off the floor); False: upper body
        only.
    """

    regions: SafeRegions
    com_at_control: jax.Array
    partial: jax.Array
    enable_partial: jax.Array
    enable_whole: jax.Array
    gain: jax.Array = None
    speed_fraction: jax.Array = None
    use_legs: jax.Array = None


@_struct.dataclass
class ShapingState:
    """The hook's memory and records (one environment).

    Attributes:
      whole_active: bool, whole-body shaping has started (latches).
      whole_start: s since the control trigger when it started (NaN if never).
      partial_steps, whole_steps: int32 steps with partial / whole-body
        shaping commanded.
      direction: rad, the last desired fall direction shaped towards (NaN
        before any shaping).
      max_speed: rad/s, largest |shaping qdot| commanded.
      jacobian_finite: bool, the inertia, its Jacobian and L were finite at
        every step so far (a diagnostic; non-finite steps command zero).
    """

    whole_active: jax.Array
    whole_start: jax.Array
    partial_steps: jax.Array
    whole_steps: jax.Array
    direction: jax.Array
    max_speed: jax.Array
    jacobian_finite: jax.Array


def make_shaping_context(objects, com_at_control, partial, robot_params, reach_factor, enable_partial=True,
                         enable_whole=True, gain=jnp.nan, speed_fraction=jnp.nan, use_legs=True) -> ShapingContext:
    """The ShapingContext of one environment.

    Args:
      objects: (N, 4) world rows ``[x, y, r, height]`` (rows with r <= 0 or
        height <= 0 are padding, as for the outcome test).
      com_at_control: (3,) world CoM at the control trigger, m.
      partial: bool, the plan's ``partial_shaping``.
      robot_params: RobotParams (``robot_radius``, ``height``).
      reach_factor: the planner's reach factor.
      enable_partial, enable_whole: bools (the controller variant).
      gain, speed_fraction, use_legs: see ShapingContext (NaN: the shaper's).
    """
    objects = jnp.asarray(objects, jnp.float32)
    com = jnp.asarray(com_at_control, jnp.float32)
    valid = (objects[:, 2] > 0) & (objects[:, 3] > 0)
    rows = objects[:, :3].at[:, 2].set(jnp.where(valid, objects[:, 2], 0.0))
    rows = rows.at[:, :2].add(-com[:2])
    com_ok = jnp.all(jnp.isfinite(com))
    rows = jnp.where(com_ok, rows, rows.at[:, 2].set(0.0))
    rows = jnp.where(jnp.isfinite(rows), rows, 0.0)
    regions = safe_fall_regions(rows, robot_params.robot_radius, robot_params.height, reach_factor)
    return ShapingContext(
        regions=regions,
        com_at_control=jnp.where(com_ok, com, 0.0),
        partial=jnp.asarray(partial, bool),
        enable_partial=jnp.asarray(enable_partial, bool),
        enable_whole=jnp.asarray(enable_whole, bool),
        gain=jnp.asarray(gain, jnp.float32),
        speed_fraction=jnp.asarray(speed_fraction, jnp.float32),
        use_legs=jnp.asarray(use_legs, bool),
    )


@dataclasses.dataclass(frozen=True)
class InertiaShaper:
    """The inertia shaping controller of pass 2 (a static, hashable hook).

    Every MJX step, before the joint targets are integrated:

    1. Pivot P (:func:`pivot_point`), ``I_P`` and ``J_I`` anchored on the
       pivot foot (:func:`inertia_jacobian`), L about P
       (:func:`angular_momentum_from_data`).
    2. Monitored fall direction: the CoM ground projection's displacement
       from the control trigger, or, while that is below
       ``min_displacement``, the CoM velocity's direction. Unsafe: its score
       against ``ctx.regions`` exceeds 1.
    3. Whole-body shaping (``ctx.enable_whole``) starts once the strategy is
       done (``t >= t_end``; at once for No Action), the fall is certain
       (trunk inclination >= ``min_inclination`` and the capture point
       more than ``capture_margin`` outside the support polygon) and the
       monitored direction is surely unsafe (at least ``min_unsafe_depth``
       inside a blocked arc), and then stays on (latched), towards
       the bisector of the safe region nearest the monitored direction
       (recomputed every step).
    4. Otherwise partial shaping (``ctx.enable_partial`` and
       ``ctx.partial``) while the lift or step executes, towards the plan's
       desired direction, on the joints the foot placement leaves alone,
       with the placement's own inertia rate ``J_FP qdot_FP`` compensated.
       For No Action (nothing to execute) partial shaping is whole-body
       shaping towards the plan's desired direction from the control
       trigger on, until whole-body shaping (3) takes over.
    5. Never towards a grown object: once the fall has a direction of its
       own (the CoM moved ``min_displacement`` from the control trigger),
       shaping runs only if no direction on the arc from the monitored
       direction to the shaping direction scores worse than the monitored
       one (and than 1, the safe bound)
       (``kernels.scoring.worst_score_on_arc``). Before that the plan's
       desired direction stands: it is the bisector nearest the planner's
       prediction, so the turn towards it crosses no object.
    6. ``qdot = shaping_velocity(...)`` on the allowed joints: every joint
       except the placement's (partial) and except the legs of soles in
       contact other than the pivot foot's (they are on the floor). Zero
       where no shaping is on, or no safe region exists.

    Attributes:
      robot: RobotModel.
      gain, damping, max_angle, pd_floor: of ``shaping_velocity`` /
        ``desired_inertia``.
      speed_fraction: share of the joint speed limits shaping may use.
      use_legs: shaping may move leg joints (see 6).
      min_displacement: m, see 2.
      min_inclination: rad, capture_margin: m, when a fall is certain (3).
      min_unsafe_depth: rad, when it is surely unsafe (3).
      w1: the score weight (the planner's default).
      anchored: anchor the Jacobian on the pivot foot (True) or the root.
    """

    robot: object
    gain: float = ik.DEFAULT_SHAPING_GAIN
    damping: float = ik.DEFAULT_SHAPING_DAMPING
    max_angle: float = ik.DEFAULT_MAX_ANGLE
    pd_floor: float = ik.DEFAULT_PD_FLOOR
    min_displacement: float = DEFAULT_MIN_DISPLACEMENT
    min_inclination: float = DEFAULT_MIN_INCLINATION
    capture_margin: float = DEFAULT_CAPTURE_MARGIN
    min_unsafe_depth: float = DEFAULT_MIN_UNSAFE_DEPTH
    speed_fraction: float = DEFAULT_SPEED_FRACTION
    use_legs: bool = True
    w1: float = 0.5
    anchored: bool = True

    #: validate.pass2 calls hooks with this attribute with the extended signature.
    uses_context = True

    def init_state(self, ctx: ShapingContext, dtype=jnp.float32) -> ShapingState:
        del ctx
        nan = jnp.full((), jnp.nan, dtype)
        zero_i = jnp.zeros((), jnp.int32)
        return ShapingState(jnp.zeros((), bool), nan, zero_i, zero_i, nan, jnp.zeros((), dtype), jnp.ones((), bool))

    def __call__(self, mjx_model, mjx_data, es, t, desired, ctx: ShapingContext, state: ShapingState, qd_placement,
                 dt: float):
        """One step: (extra_qd (n,) rad/s, new ShapingState)."""
        robot = self.robot
        d = mjx_data
        dtype = d.qpos.dtype
        n = robot.n_joints
        legs = np.asarray(robot.leg_joints)
        n_leg = robot.n_leg
        bodies = robot_bodies(robot)

        pivot = pivot_point(robot, d)
        feet = jnp.asarray(np.asarray(robot.foot_bodies), jnp.int32)
        anchor = feet[pivot.foot] if self.anchored else None
        vec, jac = inertia_jacobian(mjx_model, d, robot, pivot.point, anchor, bodies)
        momentum = angular_momentum_from_data(mjx_model, d, pivot.point, bodies)

        # Monitored fall direction.
        com = mjx_state.com_position(d, robot)
        vel = mjx_state.com_velocity(d, robot)
        delta = com[:2] - ctx.com_at_control[:2]
        use_disp = safe_norm(delta) >= self.min_displacement
        vec_dir = jnp.where(use_disp, delta, vel[:2])
        theta = safe_atan2(vec_dir[1], vec_dir[0])
        any_region = jnp.any(ctx.regions.valid)
        now = score_directions(theta, ctx.regions, self.w1)
        unsafe = unsafe_depth(theta, ctx.regions) >= jnp.maximum(self.min_unsafe_depth, 1e-6)
        whole_dir = nearest_safe_bisector(theta, ctx.regions)
        bound = jnp.maximum(now, 1.0)
        clear_whole = worst_score_on_arc(theta, whole_dir, ctx.regions, self.w1) <= bound
        clear_partial = ~use_disp | (worst_score_on_arc(theta, desired, ctx.regions, self.w1) <= bound)
        certain = ((mjx_state.trunk_inclination(d, robot) >= self.min_inclination)
                   & (pivot.capture_outside > self.capture_margin))

        t = jnp.asarray(t, dtype)
        in_place = t < es.t_end
        is_na = es.sign == 0
        start_whole = ctx.enable_whole & ~in_place & certain & unsafe & clear_whole & any_region & ~state.whole_active
        whole = state.whole_active | start_whole
        partial = (ctx.enable_partial & ctx.partial & jnp.isfinite(desired) & any_region & clear_partial
                   & (in_place | is_na) & ~whole)
        on = whole | partial
        direction = jnp.where(whole, whole_dir, jnp.where(jnp.isfinite(desired), desired, theta))

        target = ik.desired_inertia(ik.vec_to_inertia(vec), momentum, direction, self.max_angle, self.pd_floor)
        error = ik.inertia_to_vec(target.inertia) - vec

        placement = jnp.zeros(n, bool).at[legs].set(es.column_mask > 0.0)
        other = jnp.arange(2) != pivot.foot
        on_floor_legs = jnp.repeat(pivot.contact & other, n_leg)
        use_legs = jnp.asarray(self.use_legs if ctx.use_legs is None else ctx.use_legs, bool)
        free = jnp.ones(n, bool).at[legs].set(~on_floor_legs & use_legs)
        joints = jnp.where(whole, free, free & ~placement)
        committed = jnp.where(whole, 0.0, jac @ jnp.asarray(qd_placement, dtype))
        gain = self.gain if ctx.gain is None else jnp.where(jnp.isfinite(ctx.gain), ctx.gain, self.gain)
        frac = (self.speed_fraction if ctx.speed_fraction is None
                else jnp.where(jnp.isfinite(ctx.speed_fraction), ctx.speed_fraction, self.speed_fraction))
        qd = ik.shaping_velocity(
            jac, error, joints, es.q_target, jnp.asarray(robot.joint_range, dtype),
            jnp.asarray(frac, dtype) * jnp.asarray(robot.velocity_limit, dtype), dt, committed, gain, self.damping,
        )
        finite = jnp.all(jnp.isfinite(jac)) & jnp.all(jnp.isfinite(vec)) & jnp.all(jnp.isfinite(momentum))
        qd = jnp.where(on & target.active & finite, qd, 0.0)
        new = ShapingState(
            whole_active=whole,
            whole_start=jnp.where(start_whole, t, state.whole_start),
            partial_steps=state.partial_steps + (partial & ~whole).astype(jnp.int32),
            whole_steps=state.whole_steps + whole.astype(jnp.int32),
            direction=jnp.where(on, direction, state.direction),
            max_speed=jnp.maximum(state.max_speed, jnp.max(jnp.abs(qd))),
            jacobian_finite=state.jacobian_finite & finite,
        )
        return qd.astype(dtype), new


__all__ = [
    "DEFAULT_CAPTURE_MARGIN",
    "DEFAULT_MIN_DISPLACEMENT",
    "DEFAULT_MIN_INCLINATION",
    "DEFAULT_MIN_UNSAFE_DEPTH",
    "DEFAULT_SPEED_FRACTION",
    "InertiaShaper",
    "Pivot",
    "ShapingContext",
    "ShapingState",
    "angular_momentum_from_data",
    "crb_inertia_from_data",
    "crb_inertia_vec_from_data",
    "fall_turn",
    "inertia_jacobian",
    "make_shaping_context",
    "pivot_point",
    "robot_bodies",
]
