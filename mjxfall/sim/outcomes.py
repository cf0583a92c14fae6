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
    """What happened in one simulated push (DESIGN 3.9); stored in results as :attr:`label`.

    Exactly one per rollout, decided at its end (:func:`finish_outcome`), in
    this order: diverged, fell (unavoidable where the planner found no safe
    region), caught or no fall (standing at rest), else delayed.
    """

    FELL = 0  #: touchdown (CoM below the touchdown height, or a non-foot geom on the floor)
    CAUGHT = 1  #: a fall trigger fired, yet the robot ended standing at rest
    NO_FALL = 2  #: no fall trigger at all; standing at rest at the end
    DELAYED = 3  #: neither fallen nor standing at rest by the cap: the verdict is unknown
    DIVERGED = 4  #: a non-finite or runaway state
    UNAVOIDABLE = 5  #: fell, and the planner found no safe fall region (set after the planner)

    @property
    def label(self) -> str:
        """The name stored in results: ``fell``, ``caught``, ``no_fall``, ``delayed``, ``diverged``, ``unavoidable``."""
        return self.name.lower()


#: Status labels, indexed by the Status value.
STATUS_LABELS: tuple[str, ...] = tuple(s.label for s in Status)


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
    return hits_from_centres(sphere_centres(geom_xpos, geom_xmat, tables), objects, tables, floor_z)


def hits_from_centres(centres: jax.Array, objects: jax.Array, tables: GeomTables, floor_z=0.0) -> ObjectHits:
    """:func:`object_hits` from the cover spheres' world centres (S, 3) already computed."""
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
# Severity of a hit


def approach_speeds(dx, centres: jax.Array, objects: jax.Array, hits: ObjectHits, tables: GeomTables,
                    body_root: np.ndarray) -> jax.Array:
    """Speed (N,) m/s of each object's deepest overlapping sphere towards that object (0 when moving away).

    The direction is from the sphere centre to the nearest point of the
    solid cylinder (horizontal towards the axis when the centre is inside
    it), so a torso falling onto a table top counts its vertical speed and
    one sliding along a post's side counts nothing.

    Args:
      dx: one environment's MJX data (velocities current).
      centres: (S, 3) world sphere centres. objects: (N, 4) rows.
      hits: the state's ObjectHits (its ``sphere`` per object).
      tables: GeomTables. body_root: (nbody,) the model's ``body_rootid``.
    """
    sphere = hits.sphere
    c = centres[sphere]  # (N, 3)
    body = jnp.asarray(tables.sphere_body)[sphere]
    root = jnp.asarray(body_root)[body]
    vel = dx.cvel[body, 3:] + jnp.cross(dx.cvel[body, :3], c - dx.subtree_com[root])
    rel = c[:, :2] - objects[:, :2]
    dist = safe_norm(rel)
    radial = rel / jnp.maximum(dist, 1e-9)[:, None]
    nearest_xy = objects[:, :2] + radial * jnp.minimum(dist, objects[:, 2])[:, None]
    nearest = jnp.concatenate([nearest_xy, jnp.clip(c[:, 2:], 0.0, objects[:, 3:4])], axis=1)
    gap = nearest - c
    gap_norm = safe_norm(gap)
    inward = jnp.concatenate([-radial, jnp.zeros_like(radial[:, :1])], axis=1)
    toward = jnp.where((gap_norm > 1e-6)[:, None], gap / jnp.maximum(gap_norm, 1e-9)[:, None], inward)
    return jnp.maximum(jnp.sum(vel * toward, axis=1), 0.0)


def kinetic_energy(m, dx) -> jax.Array:
    """The robot's kinetic energy 0.5 qvel^T M qvel, J (needs ``fwd_position``: ``qM``)."""
    from mujoco import mjx

    return 0.5 * jnp.dot(dx.qvel, mjx.mul_m(m, dx, dx.qvel))


# --------------------------------------------------------------------------
# Running monitor and the outcome


@_struct.dataclass
class Readout:
    """What the monitor reads off one state (one environment).

    Attributes:
      time: s. com: (3,) world CoM, m.
      touchdown: bool, the touchdown condition holds.
      hits: the state's ObjectHits.
      approach_speed: (N,) m/s, each object's deepest sphere's speed towards it.
      energy: J, the robot's kinetic energy.
      trunk_rot: (3, 3) the trunk body's world orientation.
      settled: bool, past the push (the rest test may hold).
      resting: bool, the rest test holds at this step: settled, and the CoM
        and the trunk within the rest tolerances of where the current rest
        window began (set by :func:`monitor_step`; False from
        :func:`read_state`).
      standing: bool, a sole on the floor and the CoM height within the
        standing band of nominal.
    """

    time: jax.Array
    com: jax.Array
    touchdown: jax.Array
    hits: ObjectHits
    approach_speed: jax.Array
    energy: jax.Array
    trunk_rot: jax.Array
    settled: jax.Array
    resting: jax.Array
    standing: jax.Array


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
      hit_speed: m/s, the hitting sphere's speed towards the object at the
        first hit (NaN before).
      hit_energy: J, the robot's kinetic energy at the first hit (NaN before).
      hit_objects: (N,) bool, every object hit so far.
      diverged: bool, a non-finite or runaway state occurred.
      rest_steps: int32, consecutive monitored steps at rest so far.
      rest_com: (3,) m, rest_rot: (3, 3), the CoM and trunk orientation where
        the current rest window began (NaN before any).
      at_rest: bool, the last ``rest_steps`` reached the rest time.
      standing: bool, the last monitored state was standing (``Readout``).
      end_time: s, the time of the last monitored state (NaN before any).
    """

    touched: jax.Array
    touchdown_time: jax.Array
    touchdown_com: jax.Array
    hit: jax.Array
    hit_object: jax.Array
    hit_geom: jax.Array
    hit_body: jax.Array
    hit_time: jax.Array
    hit_speed: jax.Array
    hit_energy: jax.Array
    hit_objects: jax.Array
    diverged: jax.Array
    rest_steps: jax.Array
    rest_com: jax.Array
    rest_rot: jax.Array
    at_rest: jax.Array
    standing: jax.Array
    end_time: jax.Array


def init_monitor(n_objects: int, dtype=jnp.float32) -> Monitor:
    """A Monitor before the first step: nothing happened yet."""
    nan = jnp.full((), jnp.nan, dtype)
    minus = jnp.full((), -1, jnp.int32)
    false = jnp.zeros((), bool)
    return Monitor(
        touched=false,
        touchdown_time=nan,
        touchdown_com=jnp.full((3,), jnp.nan, dtype),
        hit=false,
        hit_object=minus,
        hit_geom=minus,
        hit_body=minus,
        hit_time=nan,
        hit_speed=nan,
        hit_energy=nan,
        hit_objects=jnp.zeros((n_objects,), bool),
        diverged=false,
        rest_steps=jnp.zeros((), jnp.int32),
        rest_com=jnp.full((3,), jnp.nan, dtype),
        rest_rot=jnp.full((3, 3), jnp.nan, dtype),
        at_rest=false,
        standing=false,
        end_time=nan,
    )


def update_monitor(mon: Monitor, r: Readout, active, rest_steps_needed: int) -> Monitor:
    """Fold one step's Readout into the monitor.

    Args:
      mon: the monitor so far.
      r: the Readout of the state checked.
      active: bool; False leaves the monitor unchanged (a finished or
        frozen environment).
      rest_steps_needed: consecutive resting steps that make "at rest"
        (static: the rest time over the time step).
    """
    first_touch = active & ~mon.touched & r.touchdown
    rest_steps = jnp.where(r.resting, mon.rest_steps + 1, 0).astype(jnp.int32)
    # A step that is not at rest starts a new rest window where the robot is now.
    rest_com = jnp.where(active & ~r.resting, r.com, mon.rest_com)
    rest_rot = jnp.where(active & ~r.resting, r.trunk_rot, mon.rest_rot)
    new = mon.replace(
        touched=mon.touched | first_touch,
        touchdown_time=jnp.where(first_touch, r.time, mon.touchdown_time),
        touchdown_com=jnp.where(first_touch, r.com, mon.touchdown_com),
        rest_steps=jnp.where(active, rest_steps, mon.rest_steps),
        rest_com=rest_com,
        rest_rot=rest_rot,
        at_rest=jnp.where(active, rest_steps >= rest_steps_needed, mon.at_rest),
        standing=jnp.where(active, r.standing, mon.standing),
        end_time=jnp.where(active, r.time, mon.end_time),
    )
    if r.hits.hit.shape[0] == 0:  # a scene without objects
        return new
    any_hit = active & jnp.any(r.hits.hit)
    first_hit = any_hit & ~mon.hit
    which = jnp.argmax(jnp.where(r.hits.hit, r.hits.depth, -jnp.inf)).astype(jnp.int32)
    return new.replace(
        hit=mon.hit | any_hit,
        hit_object=jnp.where(first_hit, which, mon.hit_object),
        hit_geom=jnp.where(first_hit, r.hits.geom[which], mon.hit_geom),
        hit_body=jnp.where(first_hit, r.hits.body[which], mon.hit_body),
        hit_time=jnp.where(first_hit, r.time, mon.hit_time),
        hit_speed=jnp.where(first_hit, r.approach_speed[which], mon.hit_speed),
        hit_energy=jnp.where(first_hit, r.energy, mon.hit_energy),
        hit_objects=mon.hit_objects | (active & r.hits.hit),
    )


@functools.lru_cache(maxsize=32)
def nominal_com_height(robot) -> float:
    """The robot's CoM height above the floor at its nominal pose, m (host, once per robot)."""
    from mjxfall.robot import nominal_data

    return float(nominal_data(robot).subtree_com[robot.trunk_body][2] - robot.floor_z)


def read_state(m, dk, robot, tables: GeomTables, objects: jax.Array, config, settle_from) -> Readout:
    """The monitor's Readout of one state (DESIGN 3.9), shared by pass 1 and pass 2.

    Args:
      m: the MJX model. dk: one environment's data holding the kinematics
        and velocities of its own state (``controlled_step``'s view).
      robot: RobotModel (static). tables: its GeomTables.
      objects: (N, 4) world ``[x, y, r, height]`` rows, m.
      config: the ``RolloutConfig`` (touchdown, rest and standing settings).
      settle_from: s; the rest test holds only from this time on (the end
        of the push: a robot at rest before the push is not finished).
    """
    from mjxfall.sim import mjx_state

    floor_z = float(robot.floor_z)
    com = mjx_state.com_position(dk, robot)
    low_com = com[2] - floor_z < robot.touchdown_height
    on_floor = non_foot_on_floor(dk.geom_xpos, dk.geom_xmat, tables, floor_z, config.floor_tol)
    centres = sphere_centres(dk.geom_xpos, dk.geom_xmat, tables)
    hits = hits_from_centres(centres, objects, tables, floor_z)
    speeds = approach_speeds(dk, centres, objects, hits, tables, np.asarray(robot.mj_model.body_rootid))
    soles, axes = mjx_state.sole_frames(dk, robot)
    on_soles = jnp.any(mjx_state.contact_from_frames(soles, axes, robot, config.contact_height_tol,
                                                     config.contact_tilt_tol))
    nominal = nominal_com_height(robot)
    upright = jnp.abs(com[2] - floor_z - nominal) <= config.standing_band * nominal
    return Readout(
        time=dk.time,
        com=com,
        touchdown=low_com | on_floor,
        hits=hits,
        approach_speed=speeds,
        energy=kinetic_energy(m, dk),
        trunk_rot=dk.xmat[robot.trunk_body],
        settled=dk.time >= settle_from,
        resting=jnp.zeros((), bool),
        standing=on_soles & upright & ~(low_com | on_floor),
    )


def rotation_angle(rot_a: jax.Array, rot_b: jax.Array) -> jax.Array:
    """Angle (rad) of the rotation between two orientations (3, 3): from the trace of ``rot_a^T rot_b``.

    Uses ``atan2(|axis|, cos)`` (the skew part's norm against the trace), which is accurate near 0, where the
    rest test needs it, unlike ``acos`` of the trace; NaN in, NaN out.
    """
    rel = rot_a.T @ rot_b
    cos = 0.5 * (jnp.trace(rel) - 1.0)
    skew = jnp.stack([rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]])
    return jnp.arctan2(0.5 * safe_norm(skew), cos)


def monitor_step(m, dk, dx_next, mon: Monitor, active, robot, tables: GeomTables, objects, config, settle_from):
    """One step of the run-to-rest monitor, shared by pass 1 and pass 2.

    Reads the state the controller saw (``dk``, time t), folds it into the
    monitor, checks the next state ``dx_next`` for divergence (a non-finite
    ``qpos``/``qvel`` or any speed above ``max_speed``) and decides whether
    the environment is finished: diverged, at rest, or at the cap
    ``config.n_steps * dt``. Hits are checked every step until then, so a
    body that rolls into an object after touchdown is a hit.

    **At rest** (fallen or standing): after the push, the CoM stayed within
    ``config.rest_radius`` of where it was, and the trunk turned less than
    ``config.rest_angle``, for ``config.rest_steps`` steps in a row. A
    displacement test rather than a speed test: a robot that stands but
    vibrates on its soles (speeds of 0.1-0.2 m/s, millimetres of motion)
    is at rest; one still tipping or sliding leaves the ball.

    Returns:
      (monitor, advance: bool, keep the new state (active and finite),
      finished: bool, the environment stops here).
    """
    dt = float(robot.mj_model.opt.timestep)
    r = read_state(m, dk, robot, tables, objects, config, settle_from)
    moved = safe_norm(r.com - mon.rest_com)
    turned = rotation_angle(mon.rest_rot, r.trunk_rot)
    still = (moved <= config.rest_radius) & (turned <= config.rest_angle)  # False against the NaN start
    mon = update_monitor(mon, r.replace(resting=r.settled & still), active, config.rest_steps)
    finite = jnp.all(jnp.isfinite(dx_next.qpos)) & jnp.all(jnp.isfinite(dx_next.qvel))
    bounded = jnp.all(jnp.abs(jnp.where(jnp.isfinite(dx_next.qvel), dx_next.qvel, 0.0)) <= config.max_speed)
    diverged_now = active & ~(finite & bounded)
    mon = mon.replace(diverged=mon.diverged | diverged_now)
    at_cap = r.time + dt >= config.n_steps * dt - 0.5 * dt
    finished = diverged_now | (active & (mon.at_rest | at_cap))
    return mon, active & ~diverged_now, finished


@_struct.dataclass
class Outcome:
    """The outcome of one simulated push (DESIGN 3.9). NaN marks "does not apply".

    Attributes:
      status: int32 :class:`Status`.
      fell: bool, touchdown happened (at any time before the end).
      caught: bool, status CAUGHT: a fall trigger fired and the robot ended
        standing at rest.
      at_rest: bool, the rollout ended at rest (not at the cap).
      harmless: bool, no object hit and the status is neither DELAYED nor
        DIVERGED (a safe fall, a caught one, or no fall).
      safe: bool, fell and hit nothing and did not diverge.
      touchdown_time: s from the start of the rollout, NaN without touchdown.
      touchdown_com: (3,) world CoM at touchdown, m (NaN without).
      hit: bool, some object was hit (up to the end of the rollout).
      hit_object: int32 row of the first object hit, -1 if none.
      hit_geom, hit_body: int32 geom and body that hit it first, -1 if none.
      hit_time: s of the first hit, NaN if none.
      hit_speed: m/s, speed of the hitting body towards the object then.
      hit_energy: J, the robot's kinetic energy then.
      hit_objects: (N,) bool, every object hit.
      end_time: s, when the rollout stopped (at rest, diverged or the cap).
      actual_direction: rad in [-pi, pi): direction of the CoM ground
        projection's displacement from the control trigger to touchdown;
        NaN without both.
    """

    status: jax.Array
    fell: jax.Array
    caught: jax.Array
    at_rest: jax.Array
    harmless: jax.Array
    safe: jax.Array
    touchdown_time: jax.Array
    touchdown_com: jax.Array
    hit: jax.Array
    hit_object: jax.Array
    hit_geom: jax.Array
    hit_body: jax.Array
    hit_time: jax.Array
    hit_speed: jax.Array
    hit_energy: jax.Array
    hit_objects: jax.Array
    end_time: jax.Array
    actual_direction: jax.Array


def harmless(outcome: Outcome) -> jax.Array:
    """No object hit, and neither delayed nor diverged (bool, batch shape): a safe fall, a caught one, or no fall."""
    return outcome.harmless


def _is_harmless(hit, status):
    return ~hit & (status != Status.DELAYED) & (status != Status.DIVERGED)


def finish_outcome(mon: Monitor, com_at_control, controlled, fall_triggered) -> Outcome:
    """The Outcome from a final Monitor.

    Status, in this order: DIVERGED; FELL (a touchdown at any time before
    the end); standing at rest at the end: CAUGHT after a fall trigger,
    NO_FALL without one; else DELAYED (still moving at the cap, or at rest
    but neither standing nor down).

    Args:
      mon: the monitor after the last step.
      com_at_control: (3,) world CoM at the control trigger, m.
      controlled: bool, the control trigger fired.
      fall_triggered: bool, the fall trigger fired.
    """
    fell = mon.touched
    standing_still = ~fell & mon.at_rest & mon.standing
    status = jnp.where(
        mon.diverged, Status.DIVERGED,
        jnp.where(fell, Status.FELL,
                  jnp.where(standing_still, jnp.where(fall_triggered, Status.CAUGHT, Status.NO_FALL),
                            Status.DELAYED))).astype(jnp.int32)
    delta = mon.touchdown_com[:2] - com_at_control[:2]
    direction = wrap_angle(safe_atan2(delta[1], delta[0]))
    direction = jnp.where(fell & controlled, direction, jnp.nan)
    return Outcome(
        status=status,
        fell=fell,
        caught=status == Status.CAUGHT,
        at_rest=mon.at_rest,
        harmless=_is_harmless(mon.hit, status),
        safe=fell & ~mon.hit & ~mon.diverged,
        touchdown_time=mon.touchdown_time,
        touchdown_com=mon.touchdown_com,
        hit=mon.hit,
        hit_object=mon.hit_object,
        hit_geom=mon.hit_geom,
        hit_body=mon.hit_body,
        hit_time=mon.hit_time,
        hit_speed=mon.hit_speed,
        hit_energy=mon.hit_energy,
        hit_objects=mon.hit_objects,
        end_time=mon.end_time,
        actual_direction=direction,
    )


def mark_unavoidable(outcome: Outcome, unavoidable) -> Outcome:
    """Set ``Status.UNAVOIDABLE`` where the planner found no safe region (a FELL status only)."""
    status = jnp.where(unavoidable & (outcome.status == Status.FELL), Status.UNAVOIDABLE, outcome.status)
    return outcome.replace(status=status.astype(jnp.int32))
