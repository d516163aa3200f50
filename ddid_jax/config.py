"""Process settings the package needs, applied only when asked: :func:`configure`.

Importing :mod:`ddid_jax` changes no process state except one documented default, float64
(``jax_enable_x64``, which every solver needs; ``DDID_JAX_X64=0`` before the import leaves it
off, and then the solvers raise :class:`~ddid_jax.errors.InputError` via :func:`require_x64`).
Everything else is set by :func:`configure`, which the ``ddid`` command, the experiments and the
tests call first thing:

* XLA CPU flags (only where the user's ``XLA_FLAGS`` does not name them):
  ``--xla_cpu_multi_thread_eigen=false`` — the matrices are small, and a multi-threaded Eigen
  pool can wedge on vmapped graphs; ``--xla_cpu_enable_concurrency_optimized_scheduler=false`` —
  with the concurrency-optimised scheduler, long (500+ frame) stage-2 executables can wait
  forever on a thunk that never completes (jax 0.10 on a 2-core CPU). Flags act only if set
  before JAX creates its CPU backend: call :func:`configure` before the first computation.
* ``jax_cpu_enable_async_dispatch=False``: CPU computations run on the calling thread.
* CPU pinning of parallel workers (``DDID_JAX_PIN``, see :func:`pin_to_one_core`).
* A persistent compilation cache (``cache_dir`` argument, else ``DDID_JAX_CACHE``, else
  ``~/.cache/ddid_jax/xla``; ``off`` disables it; a cache configured for JAX itself wins).
  Every executable is kept, however quick its compilation (a cold ``ddid estimate`` compiles
  about 160 small ones at 15-40 ms each; loading them is faster), and :mod:`ddid_jax.aot` keeps
  the traced programs of the big solvers beside it (``exported/``).
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import jax

from ddid_jax.errors import InputError

XLA_CPU_FLAGS: tuple[tuple[str, str], ...] = (
    ("xla_cpu_multi_thread_eigen", "false"),
    ("xla_cpu_enable_concurrency_optimized_scheduler", "false"),
)
"""The XLA flags :func:`configure` adds (name, value), each only if ``XLA_FLAGS`` lacks it."""

_OFF = ("", "0", "off", "no", "none", "false")
_configured: dict[str, object] = {}


def x64_default() -> None:
    """Turn float64 on unless ``DDID_JAX_X64`` says off (called once by ``import ddid_jax``)."""
    if os.environ.get("DDID_JAX_X64", "1").strip().lower() not in _OFF:
        jax.config.update("jax_enable_x64", True)


def require_x64(what: str = "this solver") -> None:
    """Raise a clear :class:`InputError` when float64 is off (the solvers need it).

    Host code: a check of JAX's configuration.

    Args:
        what: the name of the caller, for the message.
    """
    if not jax.config.jax_enable_x64:
        raise InputError(
            f"{what} needs float64: jax_enable_x64 is off (DDID_JAX_X64=0 or a later "
            "jax.config.update); turn it on with jax.config.update('jax_enable_x64', True)"
        )


def _backend_started() -> bool:
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):
        return False


def pin_to_one_core(choice: str | None = None) -> int | None:
    """Pin this process (and the XLA threads it creates from now on) to one CPU core when it is
    one of several parallel workers; return the core, or None when not pinned.

    XLA's CPU runtime hands the operations of a while loop / scan between its pool threads; with
    every core busy (two test workers, or a solve beside another job) each hand-off waits for the
    OS to schedule a sleeping thread on another core. On an idle machine pinning costs a little
    (XLA compiles on several threads), so ``auto`` (the default of ``DDID_JAX_PIN``) pins only a
    pytest-xdist worker, to the core of its number. ``on`` pins any process (to its pid modulo
    the cores), an integer picks the core (modulo their number), ``off`` never pins. Children
    choose among the cores the first pinned process had (``DDID_JAX_CORES``).
    """
    choice = (choice if choice is not None else os.environ.get("DDID_JAX_PIN", "auto")).strip().lower()
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    is_worker = worker.startswith("gw") and worker[2:].isdigit()
    if choice in _OFF or not hasattr(os, "sched_setaffinity"):
        return None
    if choice == "auto" and not is_worker:
        return None
    try:
        inherited = os.environ.get("DDID_JAX_CORES", "")
        cores = [int(c) for c in inherited.split(",") if c.strip().isdigit()] or sorted(os.sched_getaffinity(0))
        if len(cores) < 2:
            return None
        os.environ["DDID_JAX_CORES"] = ",".join(map(str, cores))
        if choice.isdigit():
            index = int(choice)
        elif is_worker:
            index = int(worker[2:])
        else:
            index = os.getpid()
        core = cores[index % len(cores)]
        os.sched_setaffinity(0, {core})
        return core
    except OSError:
        return None


def configure(
    *,
    xla_flags: bool = True,
    pin: str | None = None,
    cache_dir: str | os.PathLike | None = None,
) -> dict[str, object]:
    """Apply the package's process settings (see the module docstring); returns what was set.

    Call it once, before the first JAX computation (later calls are harmless; XLA flags set after
    the backend exists have no effect, and a warning says so).

    Host code: process settings, no computation.

    Args:
        xla_flags: set the package's XLA CPU flags (each only if ``XLA_FLAGS`` does not name it).
        pin: overrides ``DDID_JAX_PIN`` (``"on"``, ``"off"`` or a core number).
        cache_dir: overrides ``DDID_JAX_CACHE`` (a folder; ``"off"`` disables the cache).
    """
    done: dict[str, object] = {}
    if xla_flags:
        current = os.environ.get("XLA_FLAGS", "")
        added = [f"--{k}={v}" for k, v in XLA_CPU_FLAGS if k not in current]
        if added:
            if _backend_started():
                warnings.warn(
                    "ddid_jax.configure() was called after JAX created its CPU backend: the XLA flags "
                    f"{added} take effect only in a new process", RuntimeWarning, stacklevel=2,
                )
            os.environ["XLA_FLAGS"] = " ".join([current, *added]).strip()
        done["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "")
    jax.config.update("jax_cpu_enable_async_dispatch", False)
    done["core"] = pin_to_one_core(pin)
    cache = str(cache_dir) if cache_dir is not None else os.environ.get(
        "DDID_JAX_CACHE", str(Path.home() / ".cache" / "ddid_jax" / "xla")
    )
    if cache.strip().lower() not in _OFF and not (
        os.environ.get("JAX_COMPILATION_CACHE_DIR") or jax.config.jax_compilation_cache_dir
    ):
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    done["cache_dir"] = jax.config.jax_compilation_cache_dir
    _configured.update(done)
    return done


def _count_lines(path: str) -> int | None:
    try:
        with open(path, "rb") as f:
            return sum(1 for _ in f)
    except OSError:
        return None


def code_maps() -> tuple[int, int] | None:
    """``(memory maps of this process, the kernel's limit vm.max_map_count)`` on Linux, else None.

    Every compiled XLA CPU program holds a few memory maps for its code and constants, and JAX
    keeps every program it compiled for the life of the process. A process that compiles many
    programs (several body models, the editor's large programs, a test session) can reach the
    kernel's limit (65530 by default), where LLVM aborts with "out of memory" whatever the free
    RAM; :func:`release_compiled` is the guard."""
    n = _count_lines("/proc/self/maps")
    try:
        limit = int(Path("/proc/sys/vm/max_map_count").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None
    return None if n is None else (n, limit)


def release_compiled(fraction: float = 0.5) -> bool:
    """Drop JAX's in-memory compiled programs (``jax.clear_caches``) when this process holds more
    than ``fraction`` of the kernel's memory-map limit (:func:`code_maps`); returns whether it did.

    Cheap to call between trials or models: below the bar it only counts the maps. Programs
    dropped are compiled again when next called, from the persistent compilation cache when
    :func:`configure` set one (a fraction of a second each), so results are unchanged."""
    maps = code_maps()
    if maps is None or maps[0] <= fraction * maps[1]:
        return False
    import gc

    jax.clear_caches()
    gc.collect()
    return True


__all__ = ["XLA_CPU_FLAGS", "code_maps", "configure", "pin_to_one_core", "release_compiled", "require_x64",
           "x64_default"]
