"""Compiled programs kept on disk whole, so that a new process runs them without tracing them.

JAX's persistent compilation cache keys an entry by the lowered program, so
a process traces and lowers every program before it can look one up. For
the MJX passes that is most of a warm process's start-up: on the 10^4-push
GPU sweep 27 of 42.7 s, on a CPU 39.6 of 44.5 s (benchmarks/README.md).
A :class:`Program` keys its executables by what its trace is made of
instead, all of it known before tracing:

* the function (module and name) and the source of the parts of the
  package a pass is made of: the kernels, robot and sim layers and the
  shared helpers (``tests/test_layers.py`` keeps them from importing the
  sweep, store, report or CLI, so an edit there keeps every key);
* the versions of jax, jaxlib, mujoco and numpy, ``XLA_FLAGS``, the JAX
  settings that change a trace, the backend and its devices;
* the static arguments by content (arrays by their bytes, an ``MjModel``
  by its binary, dataclasses field by field, functions of this package by
  name and closure, paths by their file name only, so that a moved or
  cloned checkout keeps its keys);
* the dynamic arguments by tree structure (with its static fields by
  content, as above), shapes, dtypes and placement.

On a miss it traces, lowers and compiles as ``jax.jit`` would (afresh,
without the persistent cache: :func:`_fresh_compile` says why) and writes
the serialised executable; on a hit it loads it and calls it. Anything it cannot key by
content (a function from outside the package, an object it does not know)
makes that call a plain ``jax.jit`` call: a miss costs the usual start-up,
never a wrong program. The store is off until :func:`enable` names a
folder; ``mjxfall sweep`` puts it beside the compilation cache.

A module-level setting of the package changed at run time is not in the
key unless :func:`_environment` reads it (``lapack_guard.needed()`` and
``pendulum.MATERIALIZE`` are): leave the store off in a process that
patches another. Under ``jax.disable_jit`` a call is the plain one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import functools
import hashlib
import importlib.metadata
import os
import pathlib
import pickle
import tempfile
import types
import weakref
from typing import Any, Callable, Optional

import jax
import numpy as np

#: Bumped when the key's recipe or the file format changes (older entries then miss).
FORMAT = 2
#: An entry's file name: its key and this suffix.
SUFFIX = ".exe"
#: An empty file under a key whose executable could not be serialised: calls with that key are plain jit calls.
NOT_KEPT_SUFFIX = ".not-kept"
#: The store's size bound, bytes; past it the least recently used entries go (an MJX pass is 5-15 MB).
LIMIT_BYTES = 4 * 1024**3
#: JAX settings that change what a function traces to.
_TRACE_SETTINGS = ("jax_enable_x64", "jax_default_matmul_precision", "jax_numpy_dtype_promotion",
                   "jax_numpy_rank_promotion", "jax_default_prng_impl", "jax_threefry_partitionable")

_FOLDER: Optional[pathlib.Path] = None
_PACKAGE = pathlib.Path(__file__).resolve().parents[1]
#: The package's source that a compiled pass can be made of (its layers up to sim and the shared helpers).
TRACED_SOURCES = ("kernels", "robot", "sim", "__init__.py", "_struct.py", "_io.py")


class Unkeyable(TypeError):
    """An argument the store cannot key by content: that call runs as a plain ``jax.jit`` call."""


def enable(folder: Optional[os.PathLike]) -> Optional[pathlib.Path]:
    """Keep compiled programs in ``folder`` (created); None turns the store off. Returns the folder."""
    global _FOLDER
    _FOLDER = None if folder is None else pathlib.Path(folder)
    if _FOLDER is not None:
        _FOLDER.mkdir(parents=True, exist_ok=True)
    return _FOLDER


def folder() -> Optional[pathlib.Path]:
    """The store's folder, None while it is off."""
    return _FOLDER


def source_digest(package: pathlib.Path) -> str:
    """sha256 of the ``TRACED_SOURCES`` of the package at ``package``: their paths and bytes."""
    digest = hashlib.sha256()
    for part in TRACED_SOURCES:
        root = package / part
        for path in sorted(root.rglob("*.py")) if root.is_dir() else [root]:
            digest.update(str(path.relative_to(package)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


@functools.lru_cache(maxsize=1)
def _package_digest() -> str:
    return source_digest(_PACKAGE)


@functools.lru_cache(maxsize=None)
def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "-"


def _environment() -> tuple:
    """What every key shares: the package's source, library versions, flags, settings, devices, and the
    package's own trace-time choices that depend on the machine or on a module setting."""
    from mjxfall.kernels import pendulum
    from mjxfall.sim import lapack_guard

    devices = jax.devices()
    return (
        FORMAT, _package_digest(),
        tuple(_version(d) for d in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy")),
        os.environ.get("XLA_FLAGS", ""),
        tuple(repr(getattr(jax.config, name, None)) for name in _TRACE_SETTINGS),
        devices[0].platform, devices[0].client.platform_version,
        tuple((d.id, d.device_kind) for d in devices),
        lapack_guard.needed(), pendulum.MATERIALIZE,
    )


def _in_package(fn) -> bool:
    module = getattr(fn, "__module__", None) or ""
    return module == "mjxfall" or module.startswith("mjxfall.")


class _Digest:
    """A sha256 of Python values by content; raises :class:`Unkeyable` for what it cannot read."""

    def __init__(self):
        self._hash = hashlib.sha256()
        self._open: set[int] = set()  # ids of the objects whose fields are being digested

    def add(self, *parts: str) -> None:
        for part in parts:
            self._hash.update(part.encode())
            self._hash.update(b"\0")

    def hexdigest(self) -> str:
        return self._hash.hexdigest()

    def value(self, x: Any) -> None:  # noqa: C901 (one case per kind of value)
        if x is None or isinstance(x, (bool, int, float, complex, str, bytes, enum.Enum)):
            self.add(type(x).__qualname__, repr(x))
        elif isinstance(x, (np.ndarray, np.generic)):
            a = np.ascontiguousarray(x)
            self.add("ndarray", str(a.dtype), repr(a.shape))
            if a.dtype == object:
                for item in a.ravel():
                    self.value(item)
            else:
                self._hash.update(a.tobytes())
        elif isinstance(x, jax.Array):
            self.value(np.asarray(x))
        elif isinstance(x, pathlib.PurePath):
            # By name only: a pass reads no file at trace time (what it loaded from one is keyed by content), and
            # a checkout moved or cloned elsewhere keeps its keys, as the compilation cache's do.
            self.add("path", x.name)
        elif isinstance(x, (tuple, list, frozenset, set)):
            items = sorted(x, key=repr) if isinstance(x, (set, frozenset)) else x
            self.add(type(x).__qualname__, str(len(items)))
            for item in items:
                self.value(item)
        elif isinstance(x, dict):
            self.add("dict", str(len(x)))
            for k in sorted(x, key=repr):
                self.value(k)
                self.value(x[k])
        elif isinstance(x, type):
            self.add("type", x.__module__, x.__qualname__)
        elif type(x).__name__ in ("MjModel",) and type(x).__module__.startswith("mujoco"):
            import mujoco

            buffer = np.zeros(mujoco.mj_sizeModel(x), np.uint8)
            mujoco.mj_saveModel(x, None, buffer)
            self.add("MjModel")
            self._hash.update(buffer.tobytes())
        elif isinstance(x, functools.partial):
            self.add("partial")
            self.value(x.func)
            self.value(x.args)
            self.value(x.keywords)
        elif isinstance(x, (types.FunctionType, types.BuiltinFunctionType, types.MethodType)):
            self._function(x)
        elif dataclasses.is_dataclass(x) and getattr(x, "store_executables", True):
            self._object(x, [(f.name, getattr(x, f.name)) for f in dataclasses.fields(x)])
        elif type(x).__name__ == "_NumPyArrayHashWrapper":  # MJX's static arrays
            self.value(x.array)
        elif isinstance(x, jax.tree_util.PyTreeDef):
            self._treedef(x)
        else:
            raise Unkeyable(f"{type(x).__module__}.{type(x).__qualname__}")

    def _object(self, x, fields) -> None:
        if id(x) in self._open:  # a cycle back to an object being digested
            self.add("cycle")
            return
        self._open.add(id(x))
        self.add("object", type(x).__module__, type(x).__qualname__)
        for name, v in fields:
            self.add(name)
            self.value(v)
        self._open.discard(id(x))

    def _function(self, fn) -> None:
        if isinstance(fn, types.MethodType):
            self.add("method")
            self.value(fn.__self__)
            fn = fn.__func__
        if not _in_package(fn) or isinstance(fn, types.BuiltinFunctionType):
            # Outside the package its source is not in the key (nor what it reads at run time).
            if getattr(fn, "__module__", "").split(".")[0] in ("jax", "numpy", "mujoco"):
                self.add("library function", fn.__module__, fn.__qualname__)
                return
            raise Unkeyable(f"function {getattr(fn, '__module__', '?')}.{getattr(fn, '__qualname__', fn)}")
        self.add("function", fn.__module__, fn.__qualname__)
        self.value(fn.__defaults__)
        self.value(fn.__kwdefaults__)
        for cell in fn.__closure__ or ():
            self.value(cell.cell_contents)
        for name in ("init_state", "next_foothold"):  # attributes the passes read (pre_fall.PreFall)
            if hasattr(fn, name):
                self.add(name)
                self.value(getattr(fn, name))

    def _treedef(self, treedef) -> None:
        node = treedef.node_data()
        if node is None:  # a leaf
            self.add("leaf")
            return
        kind, aux = node
        if not getattr(kind, "store_executables", True):
            raise Unkeyable(f"{kind.__qualname__} keeps its programs out of the store")
        self.add("node", kind.__module__, kind.__qualname__, str(treedef.num_nodes))
        self.value(aux)
        for child in treedef.children():
            self._treedef(child)


def _leaf_signature(x) -> tuple:
    """What ``jax.jit`` keys an argument by: dtype, shape, weak type, and the placement of a committed array.

    A NumPy array and an uncommitted JAX array of the same dtype and shape share a key, as they share a trace
    (both go to the default device)."""
    if isinstance(x, jax.core.Tracer):  # called inside another trace: that trace compiles it
        raise Unkeyable("a traced argument")
    if isinstance(x, jax.Array):
        sharding = x.sharding
        placement = ((tuple(sorted(d.id for d in sharding.device_set)), repr(getattr(sharding, "spec", None)))
                     if x.committed else None)
        return ("array", str(x.dtype), x.shape, bool(getattr(x, "weak_type", False)), placement)
    if isinstance(x, (np.ndarray, np.generic)):
        return ("array", str(x.dtype), np.shape(x), False, None)
    if isinstance(x, (bool, int, float, complex)):
        return ("python", type(x).__name__)
    raise Unkeyable(f"leaf {type(x).__qualname__}")


#: How this process's Program calls went: executables ``loaded`` from the store, ``compiled`` and kept there,
#: compiled and ``not kept`` (not serialisable), and ``plain`` jit calls (store off, or a call it cannot key).
STATS = {"loaded": 0, "compiled": 0, "not kept": 0, "plain": 0}
_PROGRAMS: "weakref.WeakSet[Program]" = weakref.WeakSet()


class Program:
    """A jitted function whose compiled executables are kept in the store (the module docstring).

    Called like ``jax.jit(fun, static_argnames=...)``; with the store off it is that call.
    """

    def __init__(self, fun: Callable, *, static_argnames: tuple[str, ...] = ()):
        self.fun = fun
        self.static_argnames = tuple(static_argnames)
        self.jitted = jax.jit(fun, static_argnames=self.static_argnames)
        self.name = f"{fun.__module__}.{fun.__qualname__}"
        self._loaded: dict[str, Any] = {}
        functools.update_wrapper(self, fun)
        _PROGRAMS.add(self)

    def _split(self, kwargs: dict) -> tuple[dict, dict]:
        static = {k: v for k, v in kwargs.items() if k in self.static_argnames}
        return static, {k: v for k, v in kwargs.items() if k not in self.static_argnames}

    def key(self, *args, **kwargs) -> str:
        """The store's key of a call with these arguments, a sha256 hex string (raises :class:`Unkeyable`)."""
        return self._key(args, *self._split(kwargs))

    def _key(self, args: tuple, static: dict, dynamic: dict) -> str:
        digest = _Digest()
        digest.add(self.name)
        digest.value(_environment())
        digest.value(static)
        leaves, treedef = jax.tree_util.tree_flatten((args, dynamic))
        digest.value(treedef)
        digest.value(tuple(_leaf_signature(x) for x in leaves))
        return digest.hexdigest()

    def __call__(self, *args, **kwargs):
        store = _FOLDER
        static, dynamic = self._split(kwargs)
        try:
            if store is None:
                raise Unkeyable("the store is off")
            if jax.config.jax_disable_jit:
                raise Unkeyable("jit is disabled")
            key = self._key(args, static, dynamic)
        except Unkeyable:
            STATS["plain"] += 1
            return self.jitted(*args, **kwargs)
        compiled = self._loaded.get(key)
        if compiled is None:
            if (store / f"{key}{NOT_KEPT_SUFFIX}").exists():  # found unserialisable before: the compilation cache's
                STATS["plain"] += 1
                return self.jitted(*args, **kwargs)
            path = store / f"{key}{SUFFIX}"
            in_tree = jax.tree_util.tree_structure((args, dynamic))
            compiled = _load(path, in_tree)
            if compiled is not None:
                STATS["loaded"] += 1
            else:
                with _fresh_compile():
                    compiled = self.jitted.lower(*args, **kwargs).compile()
                if _save(path, compiled, in_tree):
                    STATS["compiled"] += 1
                else:  # a later process calls it as plain jit, served by the compilation cache, not afresh
                    STATS["not kept"] += 1
                    _mark_not_kept(store / f"{key}{NOT_KEPT_SUFFIX}")
            self._loaded[key] = compiled
        # The executable's tree holds the static fields of the call that compiled or loaded it, which some types
        # compare by identity: a later call's arguments travel in that tree (its key matched them by content).
        args, dynamic = compiled.in_tree.unflatten(jax.tree_util.tree_leaves((args, dynamic)))
        return compiled(*args, **dynamic)

    def lower(self, *args, **kwargs):
        """``jax.jit(fun).lower`` (the store is not consulted)."""
        return self.jitted.lower(*args, **kwargs)

    def release(self) -> None:
        """Drop the executables this process holds (the store keeps them)."""
        self._loaded.clear()


def release_all() -> None:
    """Drop every Program's executables held in this process (``program_memory.release_if_crowded``)."""
    for program in list(_PROGRAMS):
        program.release()


@contextlib.contextmanager
def _fresh_compile():
    """Compile without the persistent compilation cache.

    An executable that XLA:CPU loaded from that cache serialises without its
    compiled functions (jaxlib 0.10: the copy fails with "Function ... not
    found" when it runs), so what the store keeps is compiled afresh. JAX
    reads the cache's on/off setting once per process, so the cache's state
    is reset around the compile.
    """
    from jax.experimental.compilation_cache import compilation_cache

    before = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    compilation_cache.reset_cache()
    try:
        yield
    finally:
        jax.config.update("jax_enable_compilation_cache", before)
        compilation_cache.reset_cache()


@functools.lru_cache(maxsize=1)
def _prepare_runtime() -> None:
    """Initialise what lowering initialises and a loaded executable needs.

    jaxlib loads its LAPACK kernels (``potrf`` of every MJX step on a CPU)
    when it first lowers a linear-algebra operation; an executable loaded
    without any such lowering in the process calls null kernels and crashes.
    Lowering one small Cholesky factorisation loads them.
    """
    jax.jit(jax.numpy.linalg.cholesky).lower(np.eye(2, dtype=np.float32))


def _load(path: pathlib.Path, in_tree):
    """The executable kept under ``path``, for a call whose arguments have the tree ``in_tree``; None if absent."""
    from jax.experimental import serialize_executable

    try:
        payload = path.read_bytes()
    except OSError:
        return None
    _prepare_runtime()
    try:
        serialized, out_tree = pickle.loads(payload)
        compiled = serialize_executable.deserialize_and_load(serialized, in_tree, out_tree)
    except Exception:  # a truncated, stale or foreign entry: compile instead
        return None
    try:
        os.utime(path)  # most recently used: the last to be pruned
    except OSError:
        pass
    return compiled


def _save(path: pathlib.Path, compiled, in_tree) -> bool:
    """Write ``compiled`` under ``path``; False if it cannot be serialised. Then bound the folder's size.

    The arguments' tree is not written: a later call rebuilds it from its own arguments (``in_tree``, which must
    be the executable's), so static fields that cannot be pickled (a closure as a pre-fall controller) do not
    keep a program out of the store.
    """
    from jax.experimental import serialize_executable

    if compiled.in_tree != in_tree:
        return False
    try:
        serialized, _, out_tree = serialize_executable.serialize(compiled)
        payload = pickle.dumps((serialized, out_tree))
    except Exception:  # not serialisable (closed-over constants, foreign custom calls): it runs, it is not kept
        return False
    # Written to a temporary name and renamed: a reader never sees half an entry.
    with tempfile.NamedTemporaryFile(dir=path.parent, prefix=".tmp-", delete=False) as tmp:
        tmp.write(payload)
    os.replace(tmp.name, path)
    prune(path.parent, LIMIT_BYTES)
    return True


def _mark_not_kept(path: pathlib.Path) -> None:
    try:
        path.touch()
    except OSError:  # a read-only store: this process compiles it afresh next time too
        pass


def prune(folder: pathlib.Path, limit: int, pattern: str = f"*{SUFFIX}") -> None:
    """Delete the least recently used files matching ``pattern`` (by modification time: a load touches an entry)
    until those left hold at most ``limit`` bytes. Folders are left alone."""
    entries = []
    for path in folder.glob(pattern):
        try:
            stat = path.stat()
        except OSError:  # removed meanwhile by another process
            continue
        if path.is_file():
            entries.append((stat.st_mtime, stat.st_size, path))
    total = sum(size for _, size, _ in entries)
    for _, size, path in sorted(entries):
        if total <= limit:
            break
        path.unlink(missing_ok=True)
        total -= size
