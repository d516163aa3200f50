"""ddid_jax: data-driven inverse dynamics for human motion in JAX + MuJoCo MJX.

The public surface is re-exported here; submodules hold the rest (see the README's map).
"""

import os as _os

# XLA's CPU runtime can wedge its multi-threaded Eigen pool on vmapped graphs (reported e.g. in
# PyAutoFit#1528, where single-threaded Eigen avoided it); our matrices are small, so little is
# lost. Set before the first computation creates the CPU backend; a user's own setting wins.
if "xla_cpu_multi_thread_eigen" not in _os.environ.get("XLA_FLAGS", ""):
    _os.environ["XLA_FLAGS"] = (_os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false").strip()

# XLA's concurrency-optimised scheduler (jax 0.10.2): with it on, the stage-2 executable of a
# whole-trial solve (566 frames, no windows) waited forever on a thunk that never completed,
# 3 of 3 runs (gdb: main thread in tsl::BlockUntilReady under CpuPjRtRawLoadedExecutable::
# Execute, every worker idle); with it off the same solve completed, 2 of 2 runs, and the
# 200-frame solve is as fast. It is not the whole story: a prior graph in which an EM loop ran
# beside independent work hung with it off too, so prior.gmm.fit_gmm is written as one chain.
if "xla_cpu_enable_concurrency_optimized_scheduler" not in _os.environ.get("XLA_FLAGS", ""):
    _os.environ["XLA_FLAGS"] = (
        _os.environ.get("XLA_FLAGS", "") + " --xla_cpu_enable_concurrency_optimized_scheduler=false"
    ).strip()


def _pin_to_one_core() -> None:
    """Run this process (and the XLA threads it creates from now on) on one CPU core, when it is
    one of several parallel workers.

    XLA's CPU runtime hands the operations of a while loop / scan between its pool threads. When
    every core is busy (two test workers, or a solve beside another job on this 2-core machine),
    each hand-off waits for the OS to schedule a sleeping thread on another core: the banded
    Cholesky of the spacetime solve (a 202-step scan of small matrices) took 3.1 s unpinned and
    0.014 s pinned to one core with the other core busy; a whole spacetime solve, 57 s against
    3.7 s. On an idle machine pinning costs a little (experiments/bench_solve.py: solve 2.44 s
    pinned against 2.27 s, compile 57 s against 38 s: XLA compiles on several threads), so the
    default ``DDID_JAX_PIN=auto`` pins only a pytest-xdist worker (to the core of its number);
    ``experiments/eval_*.py --jobs N`` give each child its core explicitly. ``DDID_JAX_PIN=on``
    pins any process (to its pid modulo the cores), an integer picks the core (modulo their
    number), ``off`` never pins. Children choose among the cores the first pinned process had
    (``DDID_JAX_CORES``), not the one core they inherit.
    """
    choice = _os.environ.get("DDID_JAX_PIN", "auto").strip().lower()
    worker = _os.environ.get("PYTEST_XDIST_WORKER", "")
    is_worker = worker.startswith("gw") and worker[2:].isdigit()
    if choice in ("off", "no", "false", "none") or not hasattr(_os, "sched_setaffinity"):
        return
    if choice == "auto" and not is_worker:
        return
    try:
        # a child of a pinned process inherits its one core: choose among the parent's original set
        inherited = _os.environ.get("DDID_JAX_CORES", "")
        cores = [int(c) for c in inherited.split(",") if c.strip().isdigit()] or sorted(_os.sched_getaffinity(0))
        if len(cores) < 2:
            return
        _os.environ["DDID_JAX_CORES"] = ",".join(map(str, cores))
        if choice.isdigit():
            index = int(choice)
        elif is_worker:
            index = int(worker[2:])
        else:
            index = _os.getpid()
        _os.sched_setaffinity(0, {cores[index % len(cores)]})
    except OSError:
        pass


_pin_to_one_core()

import jax as _jax  # noqa: E402

# The solvers and the comparisons against MuJoCo C / OpenSim need float64.
_jax.config.update("jax_enable_x64", True)
# Run CPU computations inline on the calling thread (cf. jax-ml/jax#25861, a CPU hang under
# asynchronous dispatch). Neither this nor the Eigen flag above stopped the hang of whole-trial
# solves of 500+ frames here (the scheduler flag above did); both stay as cheap insurance. Must
# precede the backend's creation.
_jax.config.update("jax_cpu_enable_async_dispatch", False)

# A persistent compilation cache: the solver's executables take 10-40 s to compile per body
# model on a 2-core CPU, and the same model is solved again in every protocol, notebook and
# session. ``DDID_JAX_CACHE`` names the folder (default ~/.cache/ddid_jax/xla; "off" disables
# it); a cache the user configured for JAX wins. Only compilations over a second are stored.
_cache = _os.environ.get("DDID_JAX_CACHE", _os.path.join(_os.path.expanduser("~"), ".cache", "ddid_jax", "xla"))
if _cache.strip().lower() not in ("", "0", "off", "none", "false") and not (
    _os.environ.get("JAX_COMPILATION_CACHE_DIR") or _jax.config.jax_compilation_cache_dir
):
    _jax.config.update("jax_compilation_cache_dir", _cache)
    _jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

__version__ = "0.1.0"

# MJX prints "Failed to import warp" to stdout when its optional GPU backend (NVIDIA Warp) is
# absent; that is expected on CPU, so the first import of MJX is made quietly.
import contextlib as _contextlib  # noqa: E402
import io as _io  # noqa: E402

with _contextlib.redirect_stdout(_io.StringIO()):
    import mujoco.mjx as _mjx  # noqa: E402,F401

from ddid_jax.dynamics import (  # noqa: E402
    FootWrench,
    InverseDynamicsResult,
    bias_force,
    contact_generalized_force,
    foot_segments,
    inverse_dynamics,
    inverse_dynamics_sequence,
    mass_matrix,
    wrench_jacobian,
)
from ddid_jax.errors import DDIDError, InputError, ModelError  # noqa: E402
from ddid_jax.io.database import MotionDatabase  # noqa: E402
from ddid_jax.io.records import SubjectRecord, TrialRecord  # noqa: E402
from ddid_jax.model.build import BodyModel, build_model  # noqa: E402
from ddid_jax.model.osim import load_osim  # noqa: E402
from ddid_jax.model.skeleton import skeleton44  # noqa: E402
from ddid_jax.api import (  # noqa: E402
    Database,
    Estimate,
    Prior,
    Trial,
    build_prior,
    ground_truth,
    load_trial,
    score,
    solve,
    synthetic_database,
)

__all__ = [
    "BodyModel",
    # the public API (ddid_jax.api)
    "Database",
    "Estimate",
    "Prior",
    "Trial",
    "build_prior",
    "ground_truth",
    "load_trial",
    "score",
    "solve",
    "synthetic_database",
    # building blocks
    "DDIDError",
    "FootWrench",
    "InputError",
    "InverseDynamicsResult",
    "ModelError",
    "MotionDatabase",
    "SubjectRecord",
    "TrialRecord",
    "bias_force",
    "build_model",
    "contact_generalized_force",
    "foot_segments",
    "inverse_dynamics",
    "inverse_dynamics_sequence",
    "load_osim",
    "mass_matrix",
    "skeleton44",
    "wrench_jacobian",
]
