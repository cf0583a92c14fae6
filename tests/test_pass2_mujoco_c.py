"""MJX pass 2 against MuJoCo C under the same controller (DESIGN 3.6-3.9; 9: "MuJoCo C for MJX").

MuJoCo C is stepped from pass 1's latched control-trigger state (``qpos``,
``qvel``, ``act``, ``qacc_warmstart``, ``time``) as pass 2 steps MJX:
``mj_step1``; ``mjx.put_data`` of the C state (its kinematics and
velocities); the pass-2 controller step ``controller.control`` (foot
placement, partial / whole-body inertia shaping, motors off) and the push
wrench, jitted once per controller structure; ``mj_step2``; then the
outcome monitor ``outcomes.monitor_step`` on the same put_data'd state
(and the C state after the step for divergence), from ``latched.monitor``,
until rest or the cap exactly as ``monitor_step`` decides, and
``finish_outcome``. The controller's initial state is ``init_control`` on
the C kinematics of the latched state; its ExecutionPlan, desired direction
and ShapingContext are pass 2's (``pass2.execution_plans``,
``plans.desired_direction``, ``pass2.shaping_contexts``), sliced at the env.
The C side is thus pass 2 with MuJoCo C doing the physics.

The MJX side: tests/test_shaping.py's batch and its ``validate_variants``
(``batch_variants``: ASIMO-like robot, 4 pushes of 0.1 s at the CoM height,
-90/-75/-105/0 deg, 450/450/450/420 N, its two posts,
``make_rollout_config(dt, horizon=1.5, max_time=3.0)`` with ``qpos``
recorded every step, since pass 2 records no CoM), computed once per
process for both modules (tests/conftest.py runs them on one worker);
placement, partial, all; plus ``pass2`` of hand-built lifts (left leg in
env 2, right leg in env 3, 5 cm in ``lift_time``) on the same pass 1.

Cases: a lift each way (hand-built); the planner's two steps (env 3
STEP_LEFT, env 2 STEP_RIGHT, placement); partial shaping (env 2, variant
"partial": the step with the upper body shaped, 84 steps of it); the full
controller (env 0, variant "all": No Action, shaped towards the plan's
desired direction, 144 deg, from the trigger to the end of the run; this
fall never gets surely unsafe, so whole-body shaping towards the nearest
bisector never takes over). Compared: the CoM path (``subtree_com`` of the
trunk before every step) over the first 0.3 s after the control trigger;
the moving sole's centre at ``t_end`` and its peak height (not for No
Action); touchdown time; actual fall direction; status; hit or not, which
object, first hit time; motors-off time, zero torques after it; the
shaping step counts and start. And, exactly: pass 2's touchdown and first
hit are on the first of its own recorded frames where the monitor's rules
(``read_state`` on MuJoCo C kinematics of the frame) see them.

Measured (CPU, float32 MJX vs float64 C, 5 ms Euler, Newton 4 iterations;
``pytest -s`` prints them), MJX vs C:

  case        CoM 0.3 s  sole@t_end  peak h   touchdown  direction  hit t   motors off
  lift_left   0.95 mm    0.24 mm     0.064mm  5 ms       0.27 deg   10 ms   5 ms
  lift_right  0.11 mm    0.2 um      0.1 um   0          0.17 deg   0       0
  step_left   0.20 mm    12.3 mm     0.025mm  30 ms      1.84 deg   140 ms  30 ms
  step_right  2.13 mm    12.7 mm     0.69 mm  0          1.67 deg   55 ms   5 ms
  partial     0.2 um     0.4 um      0.2 um   0          0.00 deg   0       0
  whole       1.31 mm    -           -        20 ms      0.78 deg   -       20 ms

  Status (fell) and hit objects agree in every case (lift_left, lift_right,
  step_left, step_right and partial hit the same object with the same body;
  whole hits nothing). The steps' soles at t_end differ mostly in height:
  step_left's landing sole is 13.6 mm into the floor in MJX, 1.3 mm in C.
  Over 0.5 s the CoM paths differ by 0.00-21 mm, over 1 s by 2.8-38 mm;
  rest times are not compared (lift_left: MJX at rest at 2.680 s, C still
  moving at the 3 s cap; whole: 2.195 vs 2.060 s). The shaping records
  agree: partial 84 = 84 steps; whole: shaped on every step of both runs
  (406 MJX, 379 C: C comes to rest earlier), whole-body shaping started on
  neither. (Measured with the steps timed for the swing leg alone.)

Where the paths part: while the contacts stay the same, C and MJX agree to
float32 round-off (0.1-0.3 um; the partial case until 0.4 s). They part when
a sole rolls onto an edge: MJX's plane-box collider keeps only the box
corners within 1 mm of the deepest one ("1mm skin depth" in
``mjx/_src/collision_convex.py``), C keeps every penetrating corner. In
step_right at 0.095 s the stance sole's far corner touches 2.0 mm above its
near one: C takes it, MJX does not; one MJX step from C's own state differs
then by 0.3 rad/s in ``qvel``, and the paths part from there (46 um at the
next step, 2.3 mm by 0.3 s, 11 mm at landing). That is a physics
difference, not the controller's; the tolerances of the cases it hits
allow for it. The 0.3 s window is where the comparison is meaningful:
after touchdown the falls part chaotically (post contacts, rolling on the
floor), so later events (hit and motors-off times, rest) get tolerances of
their own, set from the same measurements.

Tolerances (``CASES``): about 2.5x each measured figure, floored at 2 um for
positions, one step (6 ms) for times and 0.1 deg for directions where the
difference measured is round-off. Mutations of the C side show they bite:
with the controller's clock one step late every case fails (the CoM paths
of partial, lift_right and step_left part by 3.0, 0.44 and 2.1 mm,
lift_left's sole is 0.99 mm off at t_end, step_right hits the post it
missed, whole-body shaping starts a step late); with the controller
reading the previous step's state every case fails (CoM paths 3-19 mm
apart over 0.3 s). (The step_right details of these two paragraphs were
measured before steps were timed for the swing leg alone; its step now
lands later and hits the post in both.)

Note: ``mjx.put_data`` after ``mj_step1`` copies ``efc_force``, which C has
not solved yet (stale arena memory, at times ~1e267: numpy warns when it is
cast to float32); neither the controller nor the monitor reads it, so the
cast's warning is silenced there.

Runtime: about 60 s with the compilation cache warm (pass 1, planner, three
pass 2 variants and the lifts in MJX about 35 s; the six C runs, 370-570
steps each at about 5 ms a step, about 25 s); about 2.5 min cold.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjxfall.kernels.push import Push
from mjxfall.kernels.strategies import Strategy
from mjxfall.sim import controller as ctl
from mjxfall.sim import execution as ex
from mjxfall.sim import outcomes, rollout
from mjxfall.sim import pass2 as P2


# The batch of tests/test_shaping.py (imported, so the two cannot drift apart).
from tests.test_shaping import PUSH_S, batch_variants, make_config, make_objects, make_pushes, make_robot  # noqa: E402
LIFT_HEIGHT = 0.05  # m, the hand-built lifts

DT = 0.005  # s, the model's time step (asserted)
COM_WINDOW_S = 0.3  # the CoM paths are compared over this long after the control trigger


@dataclasses.dataclass(frozen=True)
class Case:
    """One MJX-vs-C comparison and its tolerances (measured figures in the module docstring).

    Attributes:
      env: the environment of the batch. variant: the controller variant.
      hand: the hand-built lift plans (else the planner's Plan).
      strategy: the strategy the case must execute.
      com: m, CoM path over the first COM_WINDOW_S. landing: m, swing sole at t_end.
      swing_max: m, peak swing sole height. touchdown, hit_time, motors_off: s. direction: rad.
    """

    env: int
    variant: str
    hand: bool
    strategy: int
    com: float
    landing: float
    swing_max: float
    touchdown: float
    direction: float
    hit_time: float
    motors_off: float


_UM, _MM, _MS, _DEG = 1e-6, 1e-3, 1e-3, math.radians(1.0)
_NA = math.nan  # does not apply (no swing sole, no hit)
# Tolerances: about 2.5x the differences measured (module docstring), with floors where the measured
# difference is float32 round-off: 2 um for positions, one step (6 ms) for times, 0.1 deg for directions.
CASES = {
    "lift_left": Case(env=2, variant="placement", hand=True, strategy=Strategy.LIFT_LEFT, com=2.5 * _MM,
                      landing=0.6 * _MM, swing_max=0.16 * _MM, touchdown=15 * _MS, direction=0.7 * _DEG,
                      hit_time=25 * _MS, motors_off=15 * _MS),
    "lift_right": Case(env=3, variant="placement", hand=True, strategy=Strategy.LIFT_RIGHT, com=0.3 * _MM,
                       landing=2 * _UM, swing_max=2 * _UM, touchdown=6 * _MS, direction=0.5 * _DEG,
                       hit_time=6 * _MS, motors_off=6 * _MS),
    "step_left": Case(env=3, variant="placement", hand=False, strategy=Strategy.STEP_LEFT, com=0.5 * _MM,
                      landing=31 * _MM, swing_max=0.06 * _MM, touchdown=75 * _MS, direction=5 * _DEG,
                      hit_time=350 * _MS, motors_off=75 * _MS),
    "step_right": Case(env=2, variant="placement", hand=False, strategy=Strategy.STEP_RIGHT, com=6 * _MM,
                       landing=32 * _MM, swing_max=1.7 * _MM, touchdown=6 * _MS, direction=4 * _DEG,
                       hit_time=140 * _MS, motors_off=15 * _MS),
    "partial": Case(env=2, variant="partial", hand=False, strategy=Strategy.STEP_RIGHT, com=2 * _UM,
                    landing=2 * _UM, swing_max=2 * _UM, touchdown=6 * _MS, direction=0.1 * _DEG,
                    hit_time=6 * _MS, motors_off=6 * _MS),
    "whole": Case(env=0, variant="all", hand=False, strategy=Strategy.NO_ACTION, com=3.5 * _MM,
                  landing=_NA, swing_max=_NA, touchdown=50 * _MS, direction=2 * _DEG,
                  hit_time=_NA, motors_off=50 * _MS),
}


@pytest.fixture(scope="module")
def robot():
    r = make_robot()  # test_shaping.py's: the robot of ``batch_variants``
    assert r.mj_model.opt.timestep == DT
    return r


@pytest.fixture(scope="module")
def mx(robot):
    return mjx.put_model(robot.mj_model)


@pytest.fixture(scope="module")
def config(robot):
    return make_config(robot)  # test_shaping.py's config: qpos recorded every step, MJX's trajectories


@pytest.fixture(scope="module")
def pushes(robot):
    return make_pushes(robot)


@pytest.fixture(scope="module")
def objects():
    return make_objects()


@pytest.fixture(scope="module")
def validation():
    """Pass 1, the planner and pass 2 of the three controller variants (the MJX side): test_shaping.py's."""
    vals = batch_variants()
    return {k: vals[k] for k in ("placement", "partial", "all")}


def _hand_plans(robot):
    """No Action, No Action, lift the left leg, lift the right leg."""
    na = ex.make_execution_plan(Strategy.NO_ACTION)
    items = [na, na] + [
        ex.make_execution_plan(s, lift_time=robot.lift_time, lift_height=LIFT_HEIGHT)
        for s in (Strategy.LIFT_LEFT, Strategy.LIFT_RIGHT)
    ]
    return jax.tree.map(lambda *a: jnp.stack(a), *items)


@pytest.fixture(scope="module")
def lifts(mx, robot, pushes, objects, config, validation):
    """Pass 2 (placement) of the hand-built lifts on the same pass 1: same batch and static config, so the
    placement program of ``validation`` (a new dispatch entry, its XLA program from the persistent cache)."""
    p1 = jax.tree.map(jnp.asarray, validation["placement"].pass1)
    return jax.tree.map(np.asarray, P2.pass2(mx, robot, pushes, objects, p1, _hand_plans(robot), config))


# --------------------------------------------------------------------------
# MuJoCo C driven by the controller and the monitor of pass 2


@dataclasses.dataclass
class CRun:
    """What MuJoCo C did from the latched state under pass 2's controller (one environment).

    com: (K, 3) world CoM before each step k (time t0 + k dt), m. landing: (3,) the swing sole centre at
    t_end (None before). swing_max: m. motors_off_time: s (NaN never). max_ctrl_after_off: |ctrl| max.
    outcome: the Outcome of ``finish_outcome``. state: the final ControlState. steps: K.
    """

    com: np.ndarray
    landing: Optional[np.ndarray]
    swing_max: float
    motors_off_time: float
    max_ctrl_after_off: float
    outcome: outcomes.Outcome
    state: ctl.ControlState
    steps: int


class CReplay:
    """MuJoCo C stepped with ``mj_step1``; ``controller.control`` on ``mjx.put_data``; ``mj_step2``.

    The controller step, the push wrench and the monitor are the functions of
    ``mjxfall.sim.pass2._env_pass2``, each jitted once (per controller
    structure) over the put_data'd C state; the C engine does the physics.
    """

    def __init__(self, robot, mx, config, tables):
        self.robot, self.mx, self.config, self.tables = robot, mx, config, tables
        self.dt = float(robot.mj_model.opt.timestep)
        dt, floor_z = self.dt, float(robot.floor_z)

        def control(m, dk, cs, t_exec, desired, context, push, config, controller):
            ctrl, cs = ctl.control(m, dk, cs, t_exec, desired, context, robot, config, controller, dt)
            return ctrl, rollout.push_wrench(dk, robot, push, floor_z, dt), cs

        def init(m, dk, eplan, q_lock, motors_off, controller, context):
            return ctl.init_control(m, robot, dk, eplan, q_lock, motors_off, controller, context)

        def monitor(m, dk, qpos_next, qvel_next, mon, objects, config, settle_from):
            nxt = dk.replace(qpos=qpos_next.astype(dk.qpos.dtype), qvel=qvel_next.astype(dk.qvel.dtype))
            return outcomes.monitor_step(m, dk, nxt, mon, jnp.ones((), bool), robot, tables, objects, config,
                                         settle_from)

        def events(m, dk, objects, config):
            r = outcomes.read_state(m, dk, robot, tables, objects, config, 0.0)
            return r.touchdown, r.hits.hit

        self._control, self._init, self._monitor = jax.jit(control), jax.jit(init), jax.jit(monitor)
        self._finish, self._events = jax.jit(outcomes.finish_outcome), jax.jit(events)

    def first_events(self, qpos_path, objects, until: int):
        """The first frame (index) of touchdown and of each object's hit on ``qpos_path[:until]``, by the
        monitor's rules (``outcomes.read_state``) on MuJoCo C kinematics of each frame; -1 if none."""
        m = self.robot.mj_model
        d = mujoco.MjData(m)
        touch, hits = -1, np.full(int(objects.shape[0]), -1)
        for k, q in enumerate(qpos_path[:until]):
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            td, hit = self._events(self.mx, mjx.put_data(m, d), objects, self.config)
            if touch < 0 and bool(td):
                touch = k
            hits = np.where((hits < 0) & np.asarray(hit), k, hits)
        return touch, hits

    def run(self, latched, eplan, desired, context, push: Push, objects, com_at_control, controller) -> CRun:
        """One environment (unbatched pytrees) from its latched control-trigger state to rest or the cap."""
        robot, m, dt = self.robot, self.robot.mj_model, self.dt
        d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:] = np.asarray(latched.qpos), np.asarray(latched.qvel)
        d.act[:], d.qacc_warmstart[:] = np.asarray(latched.act), np.asarray(latched.qacc_warmstart)
        d.time = float(latched.time)
        d0 = mujoco.MjData(m)  # the kinematics of the latched state, for init_control
        d0.qpos[:], d0.qvel[:], d0.time = d.qpos, d.qvel, d.time
        mujoco.mj_forward(m, d0)
        cs = self._init(self.mx, mjx.put_data(m, d0), eplan, latched.controller.q_lock,
                        latched.controller.motors_off, controller, context)
        mon = jax.device_put(latched.monitor, jax.devices()[0])  # committed, as the monitor's outputs: one program
        t_end, swing = float(cs.execution.t_end), int(cs.execution.swing)
        t0 = float(latched.time)
        off_time = t0 if bool(cs.motors_off) else math.nan
        com, landing, swing_max, max_off = [], None, -math.inf, 0.0
        steps = 0
        for k in range(self.config.n_steps):
            mujoco.mj_step1(m, d)
            with np.errstate(over="ignore"):  # efc_force is not solved yet: stale arena memory, read by nothing
                dk = mjx.put_data(m, d)
            t_exec = np.float32(k) * np.float32(dt)  # as pass 2: k.astype(float32) * dt
            ctrl, xfrc, cs_new = self._control(self.mx, dk, cs, t_exec, desired, context, push, self.config,
                                               controller)
            ctrl, xfrc = np.asarray(ctrl), np.asarray(xfrc)
            assert not xfrc.any(), "the push must be over at the control trigger"
            d.ctrl[:], d.xfrc_applied[:] = ctrl, xfrc
            # Records of the state the controller saw (as pass 2's).
            com.append(d.subtree_com[robot.trunk_body].copy())
            swing_c = robot.sole_frames(d)[0][swing]
            if t_exec <= t_end + 0.5 * dt:
                swing_max = max(swing_max, float(swing_c[2] - robot.floor_z))
            if abs(t_exec - t_end) < 0.5 * dt:
                landing = swing_c.copy()
            if bool(cs_new.motors_off):
                max_off = max(max_off, float(np.abs(ctrl).max()))
                if not bool(cs.motors_off):
                    off_time = d.time
            mujoco.mj_step2(m, d)
            mon, _, finished = self._monitor(self.mx, dk, jnp.asarray(d.qpos, jnp.float32),
                                             jnp.asarray(d.qvel, jnp.float32), mon, objects, self.config,
                                             push.duration)
            cs = cs_new
            steps = k + 1
            if bool(finished):
                break
        out = self._finish(mon, jnp.asarray(com_at_control), jnp.ones((), bool), jnp.ones((), bool))
        return CRun(com=np.asarray(com), landing=landing, swing_max=swing_max, motors_off_time=off_time,
                    max_ctrl_after_off=max_off, outcome=jax.tree.map(np.asarray, out),
                    state=jax.tree.map(np.asarray, cs), steps=steps)


def _at(tree, e):
    """Environment ``e`` of a batched pytree, as JAX arrays."""
    return jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[e]), tree)


def _com_of_qpos(robot, qpos_path) -> np.ndarray:
    """World CoM (K, 3) of recorded ``qpos`` frames (MuJoCo C kinematics)."""
    m = robot.mj_model
    d = mujoco.MjData(m)
    out = []
    for q in qpos_path:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        out.append(d.subtree_com[robot.trunk_body].copy())
    return np.asarray(out)


@dataclasses.dataclass
class Compared:
    """One case: MJX pass 2 (env slice), MuJoCo C, and what was measured between them.

    com_err: (K,) m, |CoM MJX - CoM C| before each step from the control trigger.
    t0: s, the control trigger. frame_touch, frame_hits: the first frames of MJX's own recorded trajectory
    where the monitor's rules, on MuJoCo C kinematics, see touchdown and each object hit (-1: none).
    """

    case: Case
    mjx: P2.Pass2Result
    mjx_status: int
    c: CRun
    c_status: int
    com_err: np.ndarray
    t0: float
    frame_touch: int
    frame_hits: np.ndarray


def _ms(x):
    return f"{x * 1e3:.1f} ms" if np.isfinite(x) else "-"


@pytest.fixture(scope="module")
def compared(robot, mx, config, pushes, objects, validation, lifts):
    replay = CReplay(robot, mx, config, outcomes.geom_tables(robot))
    val = validation["placement"]
    p1, plans = val.pass1, val.plan
    planner_eplans = P2._f32_plan(P2.execution_plans(jax.tree.map(jnp.asarray, plans), robot))
    contexts = P2.shaping_contexts(objects, p1.com_at_control, plans.partial_shaping, robot.planner_params(),
                                   config.planner.reach_factor)
    out = {}
    for name, case in CASES.items():
        e = case.env
        controller = ctl.controller_for(case.variant, robot)
        if case.hand:
            res, eplans, desired = lifts, P2._f32_plan(jax.tree.map(jnp.asarray, lifts.plan)), jnp.float32(np.nan)
            mjx_status = int(res.outcome.status[e])
        else:
            res, eplans = validation[case.variant].pass2, planner_eplans
            desired = jnp.float32(plans.desired_direction[e])
            mjx_status = int(validation[case.variant].controller.status[e])  # unavoidable marked
        ctx = None if controller.shaper is None else _at(contexts, e)
        objs = jnp.asarray(np.asarray(objects)[e])
        c = replay.run(_at(p1.latched, e), _at(eplans, e), desired, ctx, _at(pushes, e), objs,
                       p1.com_at_control[e], controller)
        c_status = int(c.outcome.status)
        if not case.hand:
            c_status = int(outcomes.mark_unavoidable(c.outcome, plans.unavoidable[e] & p1.control_triggered[e]).status)
        mine = jax.tree.map(lambda x: np.asarray(x)[e], res)
        t0 = float(p1.latched.time[e])
        n = min(c.steps, mine.qpos_path.shape[0])
        err = np.linalg.norm(_com_of_qpos(robot, mine.qpos_path[:n]) - c.com[:n], axis=1)
        o, co = mine.outcome, c.outcome
        last = max(o.touchdown_time if o.fell else t0, o.hit_time if o.hit else t0)
        touch, hits = replay.first_events(mine.qpos_path, objs, int(round((last - t0) / DT)) + 2)
        out[name] = Compared(case, mine, mjx_status, c, c_status, err, t0, touch, hits)

        w = lambda s: err[: int(round(s / DT))].max()  # noqa: E731
        print(f"\n{name} (env {e}, {case.variant}, {Strategy(case.strategy).name}), C {c.steps} steps: CoM path "
              f"{w(COM_WINDOW_S) * 1e6:.1f} um over {COM_WINDOW_S} s ({w(0.5) * 1e3:.2f} mm over 0.5 s, "
              f"{w(1.0) * 1e3:.1f} mm over 1 s)")
        ddir = (co.actual_direction - o.actual_direction + math.pi) % (2 * math.pi) - math.pi
        print(f"  touchdown MJX {o.touchdown_time:.3f} C {co.touchdown_time:.3f} s "
              f"({_ms(abs(co.touchdown_time - o.touchdown_time))}); direction MJX "
              f"{math.degrees(o.actual_direction):.2f} C {math.degrees(co.actual_direction):.2f} deg "
              f"({abs(math.degrees(ddir)):.2f}); status MJX {outcomes.STATUS_LABELS[mjx_status]} C {outcomes.STATUS_LABELS[c_status]}; end MJX {o.end_time:.3f} "
              f"(rest {o.at_rest}) C {co.end_time:.3f} (rest {co.at_rest})")
        print(f"  hit MJX {o.hit} obj {o.hit_object} body {o.hit_body} at {o.hit_time:.3f}; C {co.hit} obj "
              f"{co.hit_object} body {co.hit_body} at {co.hit_time:.3f} ({_ms(abs(co.hit_time - o.hit_time))}); "
              f"motors off MJX {mine.motors_off_time:.3f} C {c.motors_off_time:.3f} s "
              f"({_ms(abs(c.motors_off_time - mine.motors_off_time))})")
        print(f"  on MJX's frames, C kinematics: touchdown at {t0 + touch * DT:.3f} s, first hits {hits}")
        if c.landing is not None and case.strategy != Strategy.NO_ACTION:
            print(f"  swing sole at t_end: MJX {np.round(mine.landing_pos, 4)} C {np.round(c.landing, 4)}: "
                  f"{np.linalg.norm(mine.landing_pos - c.landing) * 1e6:.1f} um; peak height MJX "
                  f"{mine.swing_max_height * 1e3:.3f} C {c.swing_max * 1e3:.3f} mm "
                  f"({abs(mine.swing_max_height - c.swing_max) * 1e6:.1f} um)")
        if mine.shaping is not None:
            s, cs = mine.shaping, c.state.shaping
            print(f"  shaping steps MJX partial {s.partial_steps} whole {s.whole_steps} from {s.whole_start:.3f} s; "
                  f"C partial {cs.partial_steps} whole {cs.whole_steps} from {cs.whole_start:.3f} s")
    return out


# --------------------------------------------------------------------------

NAMES = list(CASES)


def test_cases_run_what_they_claim(compared, validation):
    """Each case executes its strategy (and its shaping) in MJX pass 2 and in C alike."""
    plan = validation["placement"].plan
    for name, r in compared.items():
        case, e = r.case, r.case.env
        assert validation["placement"].control_triggered[e] and r.mjx.executed, name
        assert r.t0 > PUSH_S, name  # the push is over at the control trigger (the replay asserts a zero wrench)
        assert int(r.mjx.plan.strategy) == case.strategy, name
        if not case.hand:
            assert int(plan.strategy[e]) == case.strategy, name
        s, cs = r.mjx.shaping, r.c.state.shaping
        assert (s is None) == (cs is None) == (case.variant == "placement"), name
        if case.variant == "partial":
            assert plan.partial_shaping[e] and s.partial_steps > 0 and s.whole_steps == 0, name
            # Partial shaping runs while the step executes: the same steps on both sides, no whole-body.
            assert cs.partial_steps == s.partial_steps and cs.whole_steps == 0, name
        if case.variant == "all":
            # No Action under the full controller: shaped on every step from the control trigger to the end of the
            # run on both sides (towards the plan's desired direction; whole-body shaping towards the nearest
            # bisector would take over once the fall got surely unsafe, on the same step on both sides).
            mjx_steps = int(round((r.mjx.outcome.end_time - r.t0) / DT))
            assert abs((s.partial_steps + s.whole_steps) - mjx_steps) <= 1, name
            assert cs.partial_steps + cs.whole_steps == r.c.steps, name
            never = np.isnan(s.whole_start) and np.isnan(cs.whole_start)
            assert never or abs(cs.whole_start - s.whole_start) < 0.5 * DT, name


@pytest.mark.parametrize("name", NAMES)
def test_com_path_matches(compared, name):
    """The CoM (subtree_com of the trunk) before every step over the first COM_WINDOW_S after the trigger."""
    r = compared[name]
    n = int(round(COM_WINDOW_S / DT))
    assert r.com_err.shape[0] >= n
    assert r.com_err[0] < 1e-6  # both start from the latched state
    assert r.com_err[:n].max() < r.case.com


@pytest.mark.parametrize("name", [n for n in NAMES if CASES[n].strategy != Strategy.NO_ACTION])
def test_swing_sole_matches(compared, name):
    """The moving sole's centre at the end of execution (landing or top of the lift) and its peak height."""
    r = compared[name]
    assert r.mjx.done_executing and r.c.landing is not None
    assert np.linalg.norm(r.mjx.landing_pos - r.c.landing) < r.case.landing
    assert abs(r.mjx.swing_max_height - r.c.swing_max) < r.case.swing_max


@pytest.mark.parametrize("name", NAMES)
def test_outcome_matches(compared, name):
    """Status, touchdown time, actual fall direction, hit or not and which object, hit time."""
    r = compared[name]
    o, c = r.mjx.outcome, r.c.outcome
    assert r.c_status == r.mjx_status
    assert bool(c.fell) == bool(o.fell)
    if o.fell:
        assert abs(c.touchdown_time - o.touchdown_time) < r.case.touchdown
        diff = (c.actual_direction - o.actual_direction + math.pi) % (2 * math.pi) - math.pi
        assert abs(diff) < r.case.direction
    assert bool(c.hit) == bool(o.hit)
    assert int(c.hit_object) == int(o.hit_object)
    np.testing.assert_array_equal(c.hit_objects, o.hit_objects)
    if o.hit:
        assert abs(c.hit_time - o.hit_time) < r.case.hit_time


@pytest.mark.parametrize("name", NAMES)
def test_motors_off_matches(compared, name):
    """Motors off past the maximum inclination: when, and zero torques from then on, on both sides."""
    r = compared[name]
    assert bool(r.c.state.motors_off) == bool(r.mjx.motors_off)
    if r.mjx.motors_off:
        assert abs(r.c.motors_off_time - r.mjx.motors_off_time) < r.case.motors_off
    assert r.c.max_ctrl_after_off == 0.0 and r.mjx.max_ctrl_after_off == 0.0


@pytest.mark.parametrize("name", NAMES)
def test_monitor_reads_the_state_pass2_recorded(compared, name):
    """Pass 2's touchdown and first-hit times are exactly the first of its own recorded frames where the
    monitor's rules (``read_state`` on MuJoCo C kinematics of the frame) see them: the monitor reads the
    state the controller saw, labelled with its time (an off-by-one step fails here)."""
    r = compared[name]
    o = r.mjx.outcome
    if o.fell:
        assert r.frame_touch >= 0 and abs(r.t0 + r.frame_touch * DT - o.touchdown_time) < 0.5 * DT
    if o.hit and o.hit_time >= r.t0:
        k = int(r.frame_hits[o.hit_object])
        assert k >= 0 and abs(r.t0 + k * DT - o.hit_time) < 0.5 * DT
        first = r.frame_hits[r.frame_hits >= 0].min()
        assert k == first  # no other object was hit earlier
