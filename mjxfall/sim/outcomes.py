"""Outcomes of a simulated fall (DESIGN 3.9): object hits, touchdown, status.

Object hits are geometric, checked every step; objects need no physics
contacts (they do not exist in the MuJoCo model). An object is a vertical
cylinder standing on the floor, a row ``[x, y, r, height]`` of an (N, 4)
array in the world frame (m; ``height`` above the floor); rows with
``r <= 0`` or ``height <= 0`` are padding and never hit.

**Which geoms.** The robot's *collision geoms*: the geoms of the trunk's
subtree that take part in any contact, through an explicit ``<pair>`` or a
non-zero ``contype``/``conaffinity`` (this includes
``RobotModel.floor_contact_geoms``). Purely visual geoms (the ASIMO-like
visor, the ankle spheres) are left out: they lie within the collision geoms'
envelope or carry no contact in the model either.

**Sphere cover.** At load (host, numpy; :func:`geom_tables`) each collision
geom becomes a few spheres fixed in the geom frame:

- sphere: itself (exact).
- capsule (radius rho, half length h): spheres of radius rho along the axis
  from -h to h, spaced at most rho/2 apart. Exact at the ends; between two
  spheres the surface dips by at most rho (1 - sqrt(15/16)) = 0.032 rho
  (1.9 mm for the thigh's 6 cm).
- box (half sizes a): radius rho = min(min(a), ``box_radius``) (4 cm by
  default); centres on the *surface* of the box shrunk by rho, on a grid
  spaced at most rho. The union lies inside the box, and every point of the
  box's *surface* is within 0.29 rho of it at a face, 0.41 rho at an edge
  and 0.73 rho at a corner (the corners are rounded): 1.2, 1.6 and 2.9 cm
  for the ASIMO-like torso. A vertical cylinder standing on the floor
  cannot meet a box above the floor without crossing its surface, so the
  interior needs no spheres (the ASIMO-like model: 507 spheres, 13 geoms).
- cylinder: capsule-like, radius r along the axis over +-max(h - r, 0)
  (rims rounded); ellipsoid: spheres of the second-largest semi-axis along
  the largest; anything else (meshes): the box of its ``geom_aabb``. These
  are rough and not used by the bundled models.

**Hit test** (per step, JAX): sphere world centres from ``geom_xpos`` /
``geom_xmat``; a sphere (c, rho) hits a cylinder when the distance from c to
the solid cylinder is below rho: with dh = max(|c_xy - axis| - r, 0) and
dz = max(c_z - height, 0) + max(-c_z, 0) (heights above the floor), a hit
iff dh^2 + dz^2 < rho^2. This is exact for the sphere (a sphere that passes
over the rim is not counted early, as the plain "horizontal distance <
r + rho and bottom below the top" test would).

**Touchdown** (DESIGN 3.9): the CoM below the robot's touchdown height, or a
non-foot collision geom at the floor: its lowest point (exact for spheres,
capsules, boxes, cylinders and ellipsoids; the AABB box otherwise) within
``floor_tol`` of the floor.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjxfall import _struct
from mjxfall.kernels.angles import safe_atan2, safe_norm, wrap_angle

_GEOM = mujoco.mjtGeom
#: Default largest sphere radius of a box's cover, m.
BOX_RADIUS = 0.04
#: Default sphere spacing along a capsule, in capsule radii.
CAPSULE_SPACING = 0.5
#: Default height above the floor at which a geom counts as touching it, m.
FLOOR_TOL = 0.005


class Status(enum.IntEnum):
    """Outcome status of one simulated push (stored in results)."""

    OK = 0  #: simulated to the end; see ``fell``, ``hit``, ``safe``
    NO_FALL = 1  #: no touchdown within the horizon (no fall trigger, or recovered)
    DIVERGED = 2  #: a non-finite or runaway state; never a success
    UNAVOIDABLE = 3  #: set by the planner stage: no safe fall region existed


# --------------------------------------------------------------------------
# Host side: geom tables


@dataclasses.dataclass(frozen=True, eq=False)
class GeomTables:
    """Host-side (numpy) geometry of a robot's collision geoms, built once per robot.

    Attributes:
      geoms: (G,) collision geom ids (see the module docstring).
      sphere_geom: (S,) the geom of each cover sphere.
      sphere_body: (S,) its body.
      sphere_local: (S, 3) sphere centre in the geom frame, m.
      sphere_radius: (S,) m.
      floor_geoms: (F,) the non-foot collision geoms (touchdown test).
      floor_type: (F,) their MuJoCo geom types.
      floor_size: (F, 3) their ``geom_size``.
      floor_aabb: (F, 6) their ``geom_aabb`` (centre, half sizes) in the geom frame.
    """

    geoms: np.ndarray
    sphere_geom: np.ndarray
    sphere_body: np.ndarray
    sphere_local: np.ndarray
    sphere_radius: np.ndarray
    floor_geoms: np.ndarray
    floor_type: np.ndarray
    floor_size: np.ndarray
    floor_aabb: np.ndarray

    @property
    def n_spheres(self) -> int:
        return int(self.sphere_geom.shape[0])


def collision_geoms(robot) -> np.ndarray:
    """Robot geoms in a ``<pair>`` or with non-zero contype/conaffinity, (G,) int32."""
    m = robot.mj_model
    paired = set(np.asarray(m.pair_geom1).tolist()) | set(np.asarray(m.pair_geom2).tolist())
    keep = [
        int(g)
        for g in robot.robot_geoms
        if int(g) in paired or m.geom_contype[g] != 0 or m.geom_conaffinity[g] != 0
    ]
    keep = sorted(set(keep) | set(int(g) for g in robot.floor_contact_geoms))
    return np.asarray(keep, dtype=np.int32)


def _segment_spheres(half_length: float, radius: float, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Spheres of ``radius`` along local z over [-half_length, half_length]."""
    n = 1 if half_length <= 1e-12 else int(math.ceil(2.0 * half_length / spacing - 1e-9)) + 1
    z = np.linspace(-half_length, half_length, n) if n > 1 else np.zeros(1)
    local = np.stack([np.zeros(n), np.zeros(n), z], axis=1)
    return local, np.full(n, radius)


def box_spheres(half: np.ndarray, box_radius: float = BOX_RADIUS) -> tuple[np.ndarray, np.ndarray]:
    """Cover spheres of a box of half sizes ``half`` (3,), centred at the origin.

    Returns:
      (local centres (S, 3) m, radii (S,) m), as described in the module
      docstring.
    """
    half = np.asarray(half, dtype=np.float64)
    rho = float(min(half.min(), box_radius))
    inner = np.maximum(half - rho, 0.0)
    axes, counts = [], []
    for a in inner:
        n = 1 if a <= 1e-12 else int(math.ceil(2.0 * a / rho - 1e-9)) + 1
        axes.append(np.linspace(-a, a, n) if n > 1 else np.zeros(1))
        counts.append(n)
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in counts], indexing="ij"), axis=-1).reshape(-1, 3)
    interior = np.all((idx > 0) & (idx < np.asarray(counts) - 1), axis=1)
    idx = idx[~interior]
    local = np.stack([axes[k][idx[:, k]] for k in range(3)], axis=1)
    return local, np.full(len(local), rho)


def _geom_spheres(m: mujoco.MjModel, g: int, box_radius: float, capsule_spacing: float):
    t = int(m.geom_type[g])
    size = np.asarray(m.geom_size[g], dtype=np.float64)
    if t == _GEOM.mjGEOM_SPHERE:
        return np.zeros((1, 3)), np.array([size[0]])
    if t == _GEOM.mjGEOM_CAPSULE:
        return _segment_spheres(size[1], size[0], capsule_spacing * size[0])
    if t == _GEOM.mjGEOM_CYLINDER:
        return _segment_spheres(max(size[1] - size[0], 0.0), size[0], capsule_spacing * size[0])
    if t == _GEOM.mjGEOM_BOX:
        return box_spheres(size, box_radius)
    if t == _GEOM.mjGEOM_ELLIPSOID:
        order = np.argsort(size)
        k, rho = int(order[2]), float(size[order[1]])
        local, radius = _segment_spheres(max(size[k] - rho, 0.0), rho, capsule_spacing * rho)
        return local[:, [2, 2, 2]] * np.eye(3)[k], radius
    aabb = np.asarray(m.geom_aabb[g], dtype=np.float64)
    local, radius = box_spheres(aabb[3:], box_radius)
    return local + aabb[:3], radius


@functools.lru_cache(maxsize=32)
def _cached_tables(robot, box_radius: float, capsule_spacing: float) -> GeomTables:
    m = robot.mj_model
    geoms = collision_geoms(robot)
    sg, sb, sl, sr = [], [], [], []
    for g in geoms:
        local, radius = _geom_spheres(m, int(g), box_radius, capsule_spacing)
        sg.append(np.full(len(radius), g, dtype=np.int32))
        sb.append(np.full(len(radius), int(m.geom_bodyid[g]), dtype=np.int32))
        sl.append(local)
        sr.append(radius)
    feet = set(int(g) for g in robot.foot_geoms)
    floor = np.asarray([g for g in geoms if int(g) not in feet], dtype=np.int32)
    return GeomTables(
        geoms=geoms,
        sphere_geom=np.concatenate(sg),
        sphere_body=np.concatenate(sb),
        sphere_local=np.concatenate(sl).astype(np.float64),
        sphere_radius=np.concatenate(sr).astype(np.float64),
        floor_geoms=floor,
        floor_type=np.asarray(m.geom_type[floor], dtype=np.int32),
        floor_size=np.asarray(m.geom_size[floor], dtype=np.float64).reshape(-1, 3),
        floor_aabb=np.asarray(m.geom_aabb[floor], dtype=np.float64).reshape(-1, 6),
    )


def geom_tables(robot, box_radius: float = BOX_RADIUS, capsule_spacing: float = CAPSULE_SPACING) -> GeomTables:
    """The :class:`GeomTables` of a RobotModel (cached: one object per robot and setting)."""
    return _cached_tables(robot, float(box_radius), float(capsule_spacing))


# --------------------------------------------------------------------------
# Per step (JAX)


def sphere_centres(geom_xpos: jax.Array, geom_xmat: jax.Array, tables: GeomTables) -> jax.Array:
    """World centres (S, 3) m of the cover spheres, from MJX ``geom_xpos`` (ngeom, 3) and ``geom_xmat`` (ngeom, 3, 3)."""
    g = tables.sphere_geom
    local = jnp.asarray(tables.sphere_local, geom_xpos.dtype)
    return geom_xpos[g] + jnp.einsum("sij,sj->si", geom_xmat[g], local)


def valid_objects(objects: jax.Array) -> jax.Array:
    """(N,) bool: rows of an (N, 4) ``[x, y, r, height]`` array that are objects, not padding."""
    return (objects[:, 2] > 0) & (objects[:, 3] > 0)


def sphere_cylinder_distance(centres: jax.Array, objects: jax.Array, floor_z=0.0) -> jax.Array:
    """Distance (S, N) m from each sphere centre to each solid object cylinder (0 inside).

    Args:
      centres: (S, 3) world points, m.
      objects: (N, 4) ``[x, y, r, height]`` rows, m; the cylinders stand on
        the floor z = ``floor_z``.
      floor_z: floor height, m.
    """
    horizontal = safe_norm(centres[:, None, :2] - objects[None, :, :2])
    dh = jnp.maximum(horizontal - objects[None, :, 2], 0.0)
    z = centres[:, None, 2] - floor_z
    dz = jnp.maximum(z - objects[None, :, 3], 0.0) + jnp.maximum(-z, 0.0)
    return safe_norm(jnp.stack([dh, dz], axis=-1))


@_struct.dataclass
class ObjectHits:
    """Which objects the robot overlaps at one instant.

    Attributes:
      hit: (N,) bool, some cover sphere overlaps object n (never for padding).
      sphere: (N,) int32, the sphere overlapping it most deeply (0 when none).
      depth: (N,) m, that sphere's overlap rho - distance (-inf when none).
      geom, body: (N,) int32 geom and body of that sphere (-1 when none).
    """

    hit: jax.Array
    sphere: jax.Array
    depth: jax.Array
    geom: jax.Array
    body: jax.Array


def object_hits(geom_xpos: jax.Array, geom_xmat: jax.Array, objects: jax.Array, tables: GeomTables, floor_z=0.0) -> ObjectHits:
    """Per-object hit flags of one robot configuration (the test of the module docstring).

    Args:
      geom_xpos: (ngeom, 3), geom_xmat: (ngeom, 3, 3), from ``mjx.Data``.
      objects: (N, 4) ``[x, y, r, height]``, m; padding rows never hit.
      tables: the robot's GeomTables.
      floor_z: floor height, m.
    """
    centres = sphere_centres(geom_xpos, geom_xmat, tables)
    radius = jnp.asarray(tables.sphere_radius, centres.dtype)
    objects = jnp.asarray(objects, centres.dtype)
    depth = radius[:, None] - sphere_cylinder_distance(centres, objects, floor_z)  # (S, N)
    overlap = (depth > 0) & valid_objects(objects)[None, :]
    depth = jnp.where(overlap, depth, -jnp.inf)
    sphere = jnp.argmax(depth, axis=0).astype(jnp.int32)
    hit = jnp.any(overlap, axis=0)
    best = jnp.max(depth, axis=0)
    geom = jnp.where(hit, jnp.asarray(tables.sphere_geom)[sphere], -1).astype(jnp.int32)
    body = jnp.where(hit, jnp.asarray(tables.sphere_body)[sphere], -1).astype(jnp.int32)
    return ObjectHits(hit=hit, sphere=sphere, depth=best, geom=geom, body=body)


def lowest_points(geom_xpos: jax.Array, geom_xmat: jax.Array, tables: GeomTables) -> jax.Array:
    """Height (F,) m of the lowest point of each non-foot collision geom (``tables.floor_geoms``).

    Exact support functions along -z: sphere z - r; capsule z - |R_zz| h - r;
    cylinder z - |R_zz| h - r sqrt(1 - R_zz^2); box z - |R_z.| . a; ellipsoid
    z - |R_z. * a|; other types the box of their ``geom_aabb``.
    """
    g = tables.floor_geoms
    dtype = geom_xpos.dtype
    z = geom_xpos[g, 2]
    row = geom_xmat[g, 2, :]  # (F, 3): world z of the geom's axes
    size = jnp.asarray(tables.floor_size, dtype)
    aabb = jnp.asarray(tables.floor_aabb, dtype)
    rzz = jnp.abs(row[:, 2])
    sphere = z - size[:, 0]
    capsule = z - rzz * size[:, 1] - size[:, 0]
    cylinder = z - rzz * size[:, 1] - size[:, 0] * jnp.sqrt(jnp.maximum(1.0 - rzz * rzz, 0.0))
    box = z - jnp.sum(jnp.abs(row) * size, axis=-1)
    ellipsoid = z - safe_norm(row * size)
    other = z + jnp.sum(row * aabb[:, :3], axis=-1) - jnp.sum(jnp.abs(row) * aabb[:, 3:], axis=-1)
    t = tables.floor_type
    out = other
    for kind, value in (
        (_GEOM.mjGEOM_SPHERE, sphere),
        (_GEOM.mjGEOM_CAPSULE, capsule),
        (_GEOM.mjGEOM_CYLINDER, cylinder),
        (_GEOM.mjGEOM_BOX, box),
        (_GEOM.mjGEOM_ELLIPSOID, ellipsoid),
    ):
        out = jnp.where(jnp.asarray(t == int(kind)), value, out)
    return out


def non_foot_on_floor(geom_xpos: jax.Array, geom_xmat: jax.Array, tables: GeomTables, floor_z=0.0, tol=FLOOR_TOL) -> jax.Array:
    """bool: some non-foot collision geom reaches within ``tol`` (m) of the floor."""
    if tables.floor_geoms.size == 0:
        return jnp.zeros((), bool)
    return jnp.min(lowest_points(geom_xpos, geom_xmat, tables)) - floor_z <= tol


# --------------------------------------------------------------------------
# Running monitor and the outcome


@_struct.dataclass
class Monitor:
    """What the outcome needs, accumulated step by step (one environment).

    Attributes:
      touched: bool, touchdown happened (CoM low or a non-foot geom down).
      touchdown_time: s, NaN before touchdown.
      touchdown_com: (3,) world CoM at touchdown, m (NaN before).
      hit: bool, some object was hit.
      hit_object, hit_geom, hit_body: int32 of the first hit, -1 before.
      hit_time: s of the first hit, NaN before.
      hit_objects: (N,) bool, every object hit so far.
      diverged: bool, a non-finite or runaway state occurred.
    """

    touched: jax.Array
    touchdown_time: jax.Array
    touchdown_com: jax.Array
    hit: jax.Array
    hit_object: jax.Array
    hit_geom: jax.Array
    hit_body: jax.Array
    hit_time: jax.Array
    hit_objects: jax.Array
    diverged: jax.Array


def init_monitor(n_objects: int, dtype=jnp.float32) -> Monitor:
    """A Monitor before the first step: nothing happened yet."""
    nan = jnp.full((), jnp.nan, dtype)
    minus = jnp.full((), -1, jnp.int32)
    return Monitor(
        touched=jnp.zeros((), bool),
        touchdown_time=nan,
        touchdown_com=jnp.full((3,), jnp.nan, dtype),
        hit=jnp.zeros((), bool),
        hit_object=minus,
        hit_geom=minus,
        hit_body=minus,
        hit_time=nan,
        hit_objects=jnp.zeros((n_objects,), bool),
        diverged=jnp.zeros((), bool),
    )


def update_monitor(mon: Monitor, time, com, touchdown_now, hits: ObjectHits, active) -> Monitor:
    """Fold one step into the monitor.

    Args:
      mon: the monitor so far.
      time: s, the time of the state checked.
      com: (3,) world CoM of that state, m.
      touchdown_now: bool, the touchdown condition holds in that state.
      hits: the state's ObjectHits.
      active: bool; False leaves the monitor unchanged (a finished or
        frozen environment).
    """
    first_touch = active & ~mon.touched & touchdown_now
    any_hit = active & jnp.any(hits.hit)
    first_hit = any_hit & ~mon.hit
    if hits.hit.shape[0] == 0:  # a scene without objects
        return mon.replace(
            touched=mon.touched | first_touch,
            touchdown_time=jnp.where(first_touch, time, mon.touchdown_time),
            touchdown_com=jnp.where(first_touch, com, mon.touchdown_com),
        )
    which = jnp.argmax(jnp.where(hits.hit, hits.depth, -jnp.inf)).astype(jnp.int32)
    return mon.replace(
        touched=mon.touched | first_touch,
        touchdown_time=jnp.where(first_touch, time, mon.touchdown_time),
        touchdown_com=jnp.where(first_touch, com, mon.touchdown_com),
        hit=mon.hit | any_hit,
        hit_object=jnp.where(first_hit, which, mon.hit_object),
        hit_geom=jnp.where(first_hit, hits.geom[which], mon.hit_geom),
        hit_body=jnp.where(first_hit, hits.body[which], mon.hit_body),
        hit_time=jnp.where(first_hit, time, mon.hit_time),
        hit_objects=mon.hit_objects | (active & hits.hit),
    )


@_struct.dataclass
class Outcome:
    """The outcome of one simulated push (DESIGN 3.9). NaN marks "does not apply".

    Attributes:
      status: int32 :class:`Status`.
      fell: bool, touchdown within the horizon.
      touchdown_time: s from the push start, NaN without touchdown.
      touchdown_com: (3,) world CoM at touchdown, m (NaN without).
      hit: bool, some object was hit (up to touchdown plus the margin).
      hit_object: int32 row of the first object hit, -1 if none.
      hit_geom, hit_body: int32 geom and body that hit it first, -1 if none.
      hit_time: s of the first hit, NaN if none.
      hit_objects: (N,) bool, every object hit.
      actual_direction: rad in [-pi, pi): direction of the CoM ground
        projection's displacement from the control trigger to touchdown;
        NaN without both.
      safe: bool, fell and hit nothing and did not diverge.
    """

    status: jax.Array
    fell: jax.Array
    touchdown_time: jax.Array
    touchdown_com: jax.Array
    hit: jax.Array
    hit_object: jax.Array
    hit_geom: jax.Array
    hit_body: jax.Array
    hit_time: jax.Array
    hit_objects: jax.Array
    actual_direction: jax.Array
    safe: jax.Array


def harmless(outcome: Outcome) -> jax.Array:
    """No object hit and no divergence: a safe fall, or no fall at all (bool, batch shape)."""
    return ~outcome.hit & (outcome.status != Status.DIVERGED)


def finish_outcome(mon: Monitor, com_at_control, controlled, horizon) -> Outcome:
    """The Outcome from a final Monitor.

    Args:
      mon: the monitor after the last step.
      com_at_control: (3,) world CoM at the control trigger, m.
      controlled: bool, the control trigger fired.
      horizon: s; a touchdown later than this does not count as a fall.
    """
    fell = mon.touched & (mon.touchdown_time <= horizon)
    delta = mon.touchdown_com[:2] - com_at_control[:2]
    direction = wrap_angle(safe_atan2(delta[1], delta[0]))
    direction = jnp.where(fell & controlled, direction, jnp.nan)
    status = jnp.where(mon.diverged, Status.DIVERGED, jnp.where(fell, Status.OK, Status.NO_FALL)).astype(jnp.int32)
    return Outcome(
        status=status,
        fell=fell,
        touchdown_time=jnp.where(fell, mon.touchdown_time, jnp.nan),
        touchdown_com=jnp.where(fell, mon.touchdown_com, jnp.nan),
        hit=mon.hit,
        hit_object=mon.hit_object,
        hit_geom=mon.hit_geom,
        hit_body=mon.hit_body,
        hit_time=mon.hit_time,
        hit_objects=mon.hit_objects,
        actual_direction=direction,
        safe=fell & ~mon.hit & ~mon.diverged,
    )


def mark_unavoidable(outcome: Outcome, unavoidable) -> Outcome:
    """Set ``Status.UNAVOIDABLE`` where the planner found no safe region (an OK status only)."""
    status = jnp.where(unavoidable & (outcome.status == Status.OK), Status.UNAVOIDABLE, outcome.status)
    return outcome.replace(status=status.astype(jnp.int32))
