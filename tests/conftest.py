"""Shared fixtures of the dynamics and model-import tests.

Body models are loaded once per session (``load_case``). MJX compilation dominates the
runtime (tens of seconds per model on CPU), so every per-state quantity that the tests compare
is computed by ONE jitted *probe* per model (``probe``), called once per state and cached;
both ``test_dynamics.py`` and ``test_osim_import.py`` read the same cached results. Tests of one
model share an ``xdist_group`` so that ``pytest -n 2 --dist loadgroup`` compiles each model once.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ddid_jax

ddid_jax.configure()  # XLA flags, pinning of xdist workers, compilation cache: before any computation

from ddid_jax import dynamics as dyn  # noqa: E402
from ddid_jax.model.build import BodyModel

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"

# Model cases: real OpenSim models (the 8 under ../shared/data) and the 44-DOF skeleton.
OSIM_FILES = {
    "gait2354": "OpenSimGait2354_Walk/subject01/subject01_simbody.osim",
    "rajagopal": "Rajagopal2016_Walk/subject_walk/subject_walk_scaled.osim",
    "hamner2010": "Hamner2010_Run/subject02/subject02_scaled.osim",
    "hamner2013": "Hamner2013_AddBiomechanics/subject01/final.osim",
    "arnold2013": "Arnold2013_Walk/subject02/subject02.osim",
    "opencap5": "OpenCap2023_Mocap/subject5/LaiArnoldModified2017_poly_withArms_weldHand_scaled.osim",
    "opencap6": "OpenCap2023_Mocap/subject6/LaiArnoldModified2017_poly_withArms_weldHand_scaled.osim",
    "ja1": "Sprint_JA1Gait35/JA1/rescaled.osim",
}

try:  # written by another helper; collected only once it imports
    from ddid_jax.model.skeleton import skeleton44 as _skeleton44

    SKELETON_SKIP = ""
except Exception as exc:  # noqa: BLE001 - any import failure means "not there yet"
    _skeleton44 = None
    SKELETON_SKIP = f"ddid_jax.model.skeleton.skeleton44 not importable yet ({type(exc).__name__}: {exc})"

N_STATES = 3


def osim_params():
    """One pytest param per .osim case, marked ``shared`` and grouped per model."""
    return [
        pytest.param(k, id=k, marks=[pytest.mark.shared, pytest.mark.xdist_group(name=k)])
        for k in OSIM_FILES
    ]


def model_params():
    """The .osim cases plus the 44-DOF skeleton (skipped with a reason until it imports)."""
    skel_marks = [pytest.mark.xdist_group(name="skeleton44")]
    if SKELETON_SKIP:
        skel_marks.append(pytest.mark.skip(reason=SKELETON_SKIP))
    return osim_params() + [pytest.param("skeleton44", id="skeleton44", marks=skel_marks)]


def osim_path(key: str) -> Path:
    p = DATA / OSIM_FILES[key]
    if not p.is_file():
        pytest.skip(f"../shared/data not found: {p}")
    return p


# ------------------------------------------------------------------------------------------------
# Session caches (module level so that both test files and all fixtures share them)
# ------------------------------------------------------------------------------------------------
_MODELS: dict[str, BodyModel] = {}
_PROBES: dict[int, tuple[BodyModel, object]] = {}  # id(model) -> (model kept alive, jitted fn)
_RESULTS: dict[str, list["State"]] = {}


def load_case(key: str) -> BodyModel:
    if key not in _MODELS:
        if key == "skeleton44":
            if _skeleton44 is None:
                pytest.skip(SKELETON_SKIP)
            _MODELS[key] = _skeleton44(1.75, 70.0)
        else:
            from ddid_jax.model.osim import load_osim

            _MODELS[key] = load_osim(osim_path(key))
    return _MODELS[key]


_TRIALS: dict[tuple[str, str], object] = {}


def real_trial(key: str, name: str):
    """``(model, trial)``: the ``../shared/data`` trial ``name`` imported for model case ``key``
    (cached per session); skips with the reason when the data are absent."""
    if not DATA.is_dir():
        pytest.skip(f"../shared/data not found at {DATA}")
    if (key, name) not in _TRIALS:
        from ddid_jax.io.importer import discover_trials, import_trial

        files = next(t for t in discover_trials(DATA)[0] if t.name == name)
        _TRIALS[key, name] = import_trial(files, load_case(key))[0]
    return load_case(key), _TRIALS[key, name]


@pytest.fixture(scope="session")
def models():
    """``models(key) -> BodyModel``, loaded once per session."""
    return load_case


@dataclasses.dataclass(frozen=True)
class State:
    """One seeded random state and what the probe computed there (numpy, float64)."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    qvel: np.ndarray  # random MuJoCo-level velocity (independent of q, qd)
    qacc: np.ndarray
    wrench: dyn.FootWrench
    out: dict


def random_state(model: BodyModel, seed: int) -> tuple:
    """Coordinates drawn inside their ranges (clipped to +-pi), rates, random MuJoCo qvel/qacc,
    and a foot wrench with the COP on the floor near the origin."""
    rng = np.random.default_rng(seed)
    lo, hi = [], []
    for name in model.coordinate_names:
        r = model.spec.coordinate(name).range
        a, b = max(r[0], -np.pi), min(r[1], np.pi)
        if not a < b:
            a, b = -0.5, 0.5
        lo.append(a)
        hi.append(b)
    lo, hi = np.array(lo), np.array(hi)
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    q = mid + 0.9 * half * rng.uniform(-1, 1, model.nc)  # keep clear of range ends
    qd = rng.normal(0, 2.0, model.nc)
    qdd = rng.normal(0, 10.0, model.nc)
    nv = model.mj_model.nv
    qvel = rng.normal(0, 2.0, nv)
    qacc = rng.normal(0, 10.0, nv)
    up = model.up_axis
    force = rng.normal(0, 100.0, (2, 3))
    force[:, up] = rng.uniform(200, 800, 2)
    cop = rng.normal(0, 0.4, (2, 3))
    cop[:, up] = 0.0
    free_moment = rng.normal(0, 5.0, 2)
    return q, qd, qdd, qvel, qacc, dyn.FootWrench(force, cop, free_moment)


def _probe_body(model: BodyModel, q, qd, qdd, wrench: dyn.FootWrench, qvel, qacc) -> dict:
    """Every per-state quantity the tests check, from the library's public functions."""
    mx = model.mjx_model
    qpos = model.cmap.qpos(q)
    d = dyn.position_stage(mx, qpos)
    lifted = model.cmap.lift(q, qd, qdd)

    def along(x):  # all coordinates (independent + dependent) and their first two derivatives
        return jax.jvp(model.cmap.all_coordinates, (x,), (qd,))

    (ac, acd), (_, acdd_v) = jax.jvp(along, (q,), (qd,))
    _, acdd_a = jax.jvp(model.cmap.all_coordinates, (q,), (qdd,))
    ident = dyn.inverse_dynamics(model, q, qd, qdd, wrench)
    return dict(
        qpos=qpos,
        lift_qpos=lifted[0],
        lift_qvel=lifted[1],
        lift_qacc=lifted[2],
        all_q=ac,
        all_qd=acd,
        all_qdd=acdd_v + acdd_a,
        all_jac=jax.jacfwd(model.cmap.all_coordinates)(q),
        qpos_jac=jax.jacfwd(model.cmap.qpos)(q),
        # MuJoCo level
        M_mj=dyn.mass_matrix_mj(mx, qpos),
        bias_mj=dyn.bias_force_mj(mx, qpos, qvel),
        inverse_mj=dyn.inverse_mj(mx, qpos, qvel, qacc),
        jac_mj=[dyn.point_jacobian_mj(mx, d, wrench.cop[k], f.body_id) for k, f in enumerate(model.feet)],
        # coordinate level
        M=dyn.mass_matrix(model, q),
        bias=dyn.bias_force(model, q, qd),
        generalized=dyn.generalized_force(model, q, qd, qdd),
        wrench_jac=[dyn.wrench_jacobian(model, q, k, wrench.cop[k]) for k in range(len(model.feet))],
        contact=dyn.contact_generalized_force(model, q, wrench),
        id_generalized=ident.generalized,
        id_root=ident.root_residual,
        id_joint=ident.joint_torques,
    )


# Lower XLA's backend optimisation: the probe runs a handful of times, compile time dominates.
COMPILER_OPTIONS = {"xla_backend_optimization_level": 0}


def _jitted(model: BodyModel, body, compiler_options=None):
    """``body(model, *args)`` jitted with the model's arrays as arguments (cached per model id).

    Models that differ only in array values (``with_body_masses``) reuse the compilation.
    """
    key = (id(model), body)
    if key not in _PROBES:
        arrays, static = eqx.partition(model, eqx.is_array)
        fn = jax.jit(
            lambda arrs, *args: body(eqx.combine(arrs, static), *args), compiler_options=compiler_options
        )
        _PROBES[key] = (model, fn)
    return lambda m, *args: _PROBES[key][1](eqx.filter(m, eqx.is_array), *args)


def run_probe(model: BodyModel, variant: BodyModel | None, q, qd, qdd, wrench, qvel, qacc) -> dict:
    """The probe of ``model`` evaluated on ``variant`` (same structure, other values) or itself."""
    fn = _jitted(model, _probe_body, COMPILER_OPTIONS)
    out = fn(variant if variant is not None else model, *map(jnp.asarray, (q, qd, qdd)),
             dyn.FootWrench(*map(jnp.asarray, wrench)), jnp.asarray(qvel), jnp.asarray(qacc))
    return jax.tree.map(np.asarray, out)


def probe_states(key: str) -> list[State]:
    """The probe at ``N_STATES`` seeded random states of model ``key`` (computed once)."""
    if key not in _RESULTS:
        model = load_case(key)
        states = []
        for seed in range(N_STATES):
            q, qd, qdd, qvel, qacc, w = random_state(model, seed)
            out = run_probe(model, None, q, qd, qdd, w, qvel, qacc)
            states.append(State(q, qd, qdd, qvel, qacc, w, out))
        _RESULTS[key] = states
    return _RESULTS[key]


def jitted(model: BodyModel, body):
    """Public handle on the per-model jit cache (see :func:`_jitted`); differentiable (no
    compiler options, which JAX allows on top-level jits only)."""
    return _jitted(model, body)


@pytest.fixture(scope="session")
def states():
    """``states(key) -> list[State]``: cached probe results per model."""
    return probe_states


# ------------------------------------------------------------------------------------------------
# Code memory: a test worker compiles hundreds of programs (eight body models, the editor), and
# every compiled program holds memory maps until the process ends; past the kernel's
# vm.max_map_count LLVM aborts ("out of memory") and the worker dies. After each test the worker
# drops its compiled programs once it holds 40 % of that limit (ddid_jax.config.release_compiled;
# they come back from the compilation cache). With DDID_TEST_MAPS=DIR each worker also appends
# its map count and resident memory after every test to DIR/<worker>.tsv.
# ------------------------------------------------------------------------------------------------
import os as _os  # noqa: E402

from ddid_jax.config import code_maps, release_compiled  # noqa: E402


def pytest_runtest_teardown(item, nextitem):
    released = release_compiled(0.4)
    out = _os.environ.get("DDID_TEST_MAPS")
    if not out:
        return
    maps = code_maps()
    rss = 0
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS"):
                rss = int(line.split()[1]) // 1024
    worker = _os.environ.get("PYTEST_XDIST_WORKER", "main")
    _os.makedirs(out, exist_ok=True)
    with open(_os.path.join(out, f"{worker}.tsv"), "a") as f:
        f.write(f"{item.nodeid}\t{maps[0] if maps else -1}\t{rss}\t{int(released)}\n")


# ------------------------------------------------------------------------------------------------
# OpenSim's own InverseDynamicsTool on an export folder (the OpenSim export and ddid export tests)
# ------------------------------------------------------------------------------------------------
def table_columns(path: Path) -> dict[str, np.ndarray]:
    from ddid_jax.io.opensim_export import read_opensim_table

    labels, values = read_opensim_table(path)
    return {c: values[:, i] for i, c in enumerate(labels)}


def opensim_inverse_dynamics(opensim, paths: dict, time: np.ndarray, folder: Path) -> dict[str, np.ndarray]:
    """OpenSim's InverseDynamicsTool on an export (no filtering, muscles excluded, as
    ``../shared/tools/osim_check.py``): its generalized forces by column."""
    osim = opensim.Model(str(paths["model"]))  # held: the tool keeps a bare pointer to it
    osim.initSystem()
    tool = opensim.InverseDynamicsTool()
    tool.setModel(osim)
    tool.setCoordinatesFileName(str(paths["motion"]))
    tool.setExternalLoadsFileName(str(paths["external_loads"]))
    tool.setStartTime(float(time[0]))
    tool.setEndTime(float(time[-1]))
    tool.setLowpassCutoffFrequency(-1)
    excluded = opensim.ArrayStr()
    excluded.append("Muscles")
    tool.setExcludedForces(excluded)
    tool.setResultsDir(str(folder))
    tool.setOutputGenForceFileName("id.sto")
    tool.run()
    return table_columns(folder / "id.sto")


def opensim_worst_torque(ours: dict, theirs: dict, keep=slice(2, -2), joints_only: bool = True) -> tuple[float, str]:
    """The worst RMS difference of OpenSim's generalized forces from ``torques.sto``, in fractions
    of the coordinate's peak (coordinates with a peak over 1 N m; without the root rows when
    ``joints_only``; ``keep``: OpenSim's spline derivatives are poor at the ends)."""
    worst, name = 0.0, ""
    for c in ours:
        if c == "time" or (joints_only and c.startswith("pelvis")) or np.abs(ours[c][keep]).max() <= 1.0:
            continue
        e = np.sqrt(np.mean((theirs[c][keep] - ours[c][keep]) ** 2)) / np.abs(ours[c][keep]).max()
        if e > worst:
            worst, name = float(e), c
    return worst, name
