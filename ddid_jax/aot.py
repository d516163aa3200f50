"""Traced programs kept on disk, so that a new process does not trace the big solvers again.

JAX's persistent compilation cache (:func:`ddid_jax.configure`) saves XLA's work, but every new
process still *traces* each jitted function in Python before it can look the executable up:
15 s of a cold ``ddid estimate`` on this 2-core CPU went to tracing the MJX dynamics, the
labeler, the prior and the two-stage solver. :func:`cached_jit` wraps such a function like
:func:`equinox.filter_jit` (array leaves are traced, every other leaf is static) and, on the
first call with a new signature, exports the traced program (:func:`jax.export.export`, the
StableHLO of the whole call) to ``<compilation cache>/exported/``; a later process deserializes
it (milliseconds) and runs it through :meth:`jax.export.Exported.call`, whose XLA executable is
then found in the compilation cache.

The key of a program is everything that can change it: the function, the package's source
code (a digest of every ``ddid_jax`` module), the versions of jax, jaxlib, equinox, optimistix,
lineax and mujoco, float64, the platform, the input tree with its static values (MJX's static
numpy arrays by content; a model's host-side companions by topology, their ``cache_key``) and
the shapes and dtypes of the array leaves. A call the cache cannot key safely (a static value
whose only description is its address, such as a lambda) or that runs under a transformation
(a tracer among the inputs: ``jax.grad``, ``jax.vmap``, an enclosing ``jit``) simply runs the
plain :func:`equinox.filter_jit` function, and so does every call when the compilation cache is
off, ``DDID_JAX_EXPORT=off``, or ``jax_disable_jit`` / ``jax_debug_nans`` is on; a program
:func:`jax.export.export` cannot serialize (a host callback, say) is traced per process, with a
warning. A file that cannot be read is written anew; files are written atomically. Each version
of the package's code writes its own files (a few MB per model and clip length).
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import hashlib
import os
import pickle
import tempfile
import threading
import warnings
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any, TypeVar

import equinox as eqx
import jax
import numpy as np

__all__ = ["CachedFunction", "cached_jit", "export_dir"]

F = TypeVar("F", bound=Callable[..., Any])

_OFF = ("", "0", "off", "no", "none", "false")
_PACKAGES = ("jax", "jaxlib", "equinox", "optimistix", "lineax", "mujoco", "mujoco-mjx")


@functools.cache
def _device():
    return jax.devices()[0]


@functools.cache
def _device_count() -> int:
    return jax.device_count()


class _Uncacheable(Exception):
    """A static value the key cannot describe by content."""


@functools.cache
def _environment_digest() -> str:
    """The package's source code and the versions of what it traces through."""
    h = hashlib.sha256()
    root = Path(__file__).resolve().parent
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    for name in _PACKAGES:
        try:
            h.update(f"{name}={metadata.version(name)}".encode())
        except metadata.PackageNotFoundError:
            h.update(f"{name}=absent".encode())
    return h.hexdigest()


def export_dir() -> Path | None:
    """Where exported programs live: ``DDID_JAX_EXPORT`` when it names a folder, else
    ``exported/`` in JAX's compilation cache; None (plain tracing) when that variable says
    ``off``, the compilation cache is off, or ``jax_disable_jit`` / ``jax_debug_nans`` is on."""
    setting = os.environ.get("DDID_JAX_EXPORT", "on").strip()
    if setting.lower() in _OFF:
        return None
    if jax.config.jax_disable_jit or jax.config.jax_debug_nans or jax.config.jax_debug_infs:
        return None
    if setting.lower() not in ("on", "1", "yes", "true"):
        return Path(setting)
    cache = jax.config.jax_compilation_cache_dir
    if not cache:
        return None
    return Path(cache) / "exported"


def _describe(x: Any, depth: int = 0) -> Any:
    """A content description of a static value (hashable by repr), or raise _Uncacheable."""
    if depth > 50:
        raise _Uncacheable("nested too deep")
    if x is None or isinstance(x, (bool, int, float, complex, str, bytes)):
        return (type(x).__name__, x)
    if isinstance(x, enum.Enum):
        return ("enum", type(x).__qualname__, x.name)
    if isinstance(x, type):
        return ("type", x.__module__, x.__qualname__)
    if isinstance(x, np.ndarray):
        return ("ndarray", x.dtype.str, x.shape, hashlib.sha1(np.ascontiguousarray(x).tobytes()).hexdigest())
    if isinstance(x, np.generic):
        return ("npscalar", x.dtype.str, x.item())
    if isinstance(x, np.dtype):
        return ("dtype", x.str)
    key = getattr(x, "cache_key", None)
    if callable(key):
        return ("keyed", type(x).__qualname__, _describe(key(), depth + 1))
    wrapped = getattr(x, "array", None)
    if isinstance(wrapped, np.ndarray):  # MJX's hash wrapper of a static numpy array
        return ("wrapped", type(x).__qualname__, _describe(wrapped, depth + 1))
    if isinstance(x, (tuple, list)):
        return (type(x).__qualname__, tuple(_describe(v, depth + 1) for v in x))
    if isinstance(x, dict):
        return ("dict", tuple((repr(k), _describe(v, depth + 1)) for k, v in sorted(x.items(), key=lambda kv: repr(kv[0]))))
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return ("dataclass", type(x).__qualname__,
                tuple((f.name, _describe(getattr(x, f.name), depth + 1)) for f in dataclasses.fields(x)))
    text = repr(x)
    if " at 0x" in text or "object at" in text:
        raise _Uncacheable(f"static {type(x).__qualname__} has no content key")
    return ("repr", type(x).__qualname__, text)


def _describe_tree(treedef) -> Any:
    """The input tree's structure, static node data included, by content."""
    if treedef.num_nodes == 1 and treedef.num_leaves == 1:
        return "*"
    data = treedef.node_data()
    node = None if data is None else (_describe(data[0]), _describe(data[1]))
    return (node, tuple(_describe_tree(c) for c in treedef.children()))


def _round_trips(treedef) -> bool:
    try:
        return pickle.loads(pickle.dumps(treedef)) == treedef
    except Exception:  # noqa: BLE001 - any failure means: do not store it
        return False


_KEY_MEMO_SIZE = 256
"""Signatures whose key each :class:`CachedFunction` keeps (the oldest is dropped first)."""


class CachedFunction:
    """A jitted function whose traced programs are kept on disk (see the module docstring)."""

    def __init__(self, fn: Callable[..., Any], name: str | None = None):
        self._fn = fn
        self._jit = eqx.filter_jit(fn)
        self._name = name or f"{fn.__module__}.{fn.__qualname__}"
        self._calls: dict[str, tuple[Callable[..., Any], Any]] = {}
        self._keys: dict = {}  # (treedef, static descriptions, array shapes, settings) -> key
        self._lock = threading.Lock()
        self._unexportable: set[str] = set()
        self.traced = 0  # programs this process traced (exported) itself
        self.loaded = 0  # programs this process read from disk
        functools.update_wrapper(self, fn)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        folder = export_dir()
        if folder is None:
            return self._jit(*args, **kwargs)
        leaves, treedef = jax.tree_util.tree_flatten((args, kwargs))
        dynamic = [i for i, x in enumerate(leaves) if eqx.is_array(x)]
        if any(isinstance(leaves[i], jax.core.Tracer) for i in dynamic):
            return self._jit(*args, **kwargs)
        try:
            key = self._key(treedef, leaves, dynamic)
        except _Uncacheable:
            return self._jit(*args, **kwargs)
        if key in self._unexportable:
            return self._jit(*args, **kwargs)
        with self._lock:
            entry = self._calls.get(key)
            if entry is None:
                entry = self._load(folder, key) or self._export(folder, key, treedef, leaves, dynamic)
                if entry is None:
                    return self._jit(*args, **kwargs)
                self._calls[key] = entry
        call, out_tree = entry
        # Every argument committed to the one device: jit keys its executables on whether an
        # argument is committed (an output of a computation) or not (a host array, jnp.asarray of
        # one), so a loop that feeds a result back in would otherwise compile the same program
        # twice (the editor's linearization: twice ~2 minutes cold).
        dev = _device()
        arrays = [leaves[i] for i in dynamic]
        one_device = _device_count() == 1
        move = [j for j, x in enumerate(arrays)
                if not (isinstance(x, jax.Array) and x.committed and (one_device or x.sharding.device_set == {dev}))]
        if move:
            for j, x in zip(move, jax.device_put([arrays[j] for j in move], dev)):
                arrays[j] = x
        flat = call(*arrays)
        return jax.tree_util.tree_unflatten(out_tree, flat)

    # -- keys and files --------------------------------------------------------------------------
    def _key(self, treedef, leaves: list, dynamic: list[int]) -> str:
        dyn = set(dynamic)
        static = tuple(_describe(x) if i not in dyn else None for i, x in enumerate(leaves))
        # a JAX or numpy array's own dtype (jnp.result_type is ~60 us a leaf), else its JAX type
        arrays = tuple((np.shape(leaves[i]), leaves[i].dtype.str if isinstance(leaves[i], (jax.Array, np.ndarray))
                        else str(jax.numpy.result_type(leaves[i]))) for i in dynamic)
        settings = (bool(jax.config.jax_enable_x64), jax.default_backend())
        try:  # the same call again (a notebook's loop): one dict lookup, not the repr and its hash
            memo = (treedef, static, arrays, settings)
            hit = self._keys.get(memo)
        except TypeError:
            memo, hit = None, None
        if hit is not None:
            return hit
        text = repr((self._name, _environment_digest(), *settings, _describe_tree(treedef), static, arrays))
        key = hashlib.sha256(text.encode()).hexdigest()[:32]
        if memo is not None:
            if len(self._keys) >= _KEY_MEMO_SIZE:
                self._keys.pop(next(iter(self._keys)))
            self._keys[memo] = key
        return key

    def _path(self, folder: Path, key: str) -> Path:
        return folder / f"{self._name.rsplit('.', 1)[-1].strip('_')}-{key}.bin"

    def _load(self, folder: Path, key: str):
        path = self._path(folder, key)
        if not path.is_file():
            return None
        try:
            blob = pickle.loads(path.read_bytes())
            exported = jax.export.deserialize(bytearray(blob["exported"]))
            out_tree = blob["out_tree"]
        except Exception:  # noqa: BLE001 - an unreadable file is written anew
            path.unlink(missing_ok=True)
            return None
        self.loaded += 1
        return jax.jit(exported.call), out_tree

    def _export(self, folder: Path, key: str, treedef, leaves: list, dynamic: list[int]):
        out_tree_box: list = []

        def flat(*arrays):
            full = list(leaves)
            for i, a in zip(dynamic, arrays):
                full[i] = a
            args, kwargs = jax.tree_util.tree_unflatten(treedef, full)
            out = self._fn(*args, **kwargs)
            out_leaves, out_tree = jax.tree_util.tree_flatten(out)
            out_tree_box.append(out_tree)
            return out_leaves

        specs = [jax.ShapeDtypeStruct(np.shape(leaves[i]), jax.numpy.result_type(leaves[i])) for i in dynamic]
        try:
            exported = jax.export.export(jax.jit(flat))(*specs)
        except Exception as err:  # noqa: BLE001 - e.g. a custom call jax.export cannot serialize
            if not out_tree_box:  # the function itself failed to trace: plain jit raises it again
                return None
            warnings.warn(f"{self._name}: not kept on disk ({type(err).__name__}: {err}); traced per process",
                          RuntimeWarning, stacklevel=3)
            self._unexportable.add(key)
            return None
        out_tree = out_tree_box[-1]
        self.traced += 1
        if not _round_trips(out_tree):
            raise TypeError(
                f"{self._name}: its output tree {out_tree} does not survive pickling; return arrays in "
                "tuples, lists, dicts or NamedTuples from a cached_jit function"
            )
        try:
            folder.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
            with os.fdopen(fd, "wb") as fh:
                pickle.dump({"exported": bytes(exported.serialize()), "out_tree": out_tree}, fh)
            os.replace(tmp, self._path(folder, key))
        except OSError:
            pass  # a read-only cache still runs the exported program
        return jax.jit(exported.call), out_tree


def cached_jit(fn: F | None = None, *, name: str | None = None) -> F:
    """Decorator: :func:`equinox.filter_jit` whose traced programs a new process reuses from disk.

    The function's outputs must be arrays in tuples, lists, dicts or NamedTuples (their tree
    is stored with the program). See the module docstring for the key and the fallbacks.
    """
    if fn is None:
        return lambda f: CachedFunction(f, name)  # type: ignore[return-value]
    return CachedFunction(fn, name)  # type: ignore[return-value]
