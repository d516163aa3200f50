"""Benchmark (not a test): batched inverse dynamics per frame, ours against MuJoCo C and Pinocchio.

    python experiments/bench_dynamics.py [--frames 10000] [--repeats 5] [--models rajagopal,skeleton44]
        [--json experiments/results/bench_dynamics.json]

For each model (the Rajagopal 2016 model of ``../shared/data/Rajagopal2016_Walk``, skipped with
the reason when that folder is absent, and the package's own 44-DOF body), a measured or
generated motion (the Rajagopal walk's IK; the 44-DOF body's synthetic walk) is tiled to
``--frames`` frames, its velocities and accelerations are the paper's finite differences, and the
generalized forces ``M qdd + C + G`` (no contact) of every frame are computed five ways, float64,
each timed as the median of ``--repeats`` calls over all frames after a first, untimed one:

* ``jax_model``: :func:`ddid_jax.dynamics.inverse_dynamics_sequence` (jitted, vmapped over
  frames) on the model's coordinates: the coupled-coordinate lift to MuJoCo's ``qpos`` /
  ``qvel`` / ``qacc`` and the projection back included (what every solver in the package calls);
* ``jax_mjx``: ``jax.jit(jax.vmap(inverse_mj))`` on MuJoCo's ``qpos`` / ``qvel`` / ``qacc`` (MJX's
  recursive Newton-Euler alone: the same quantity as the two below);
* ``mujoco_c``: MuJoCo's C ``mj_inverse`` in a Python loop over the frames (contacts, constraints
  and passive forces (springs, dampers) disabled, so that ``qfrc_inverse`` is ``M qacc + C + G``), the state copied in
  per frame;
* ``mujoco_c_rne``: the C pipeline stages that RNE needs (``mj_kinematics``, ``mj_comPos``,
  ``mj_comVel``, ``mj_rne`` with accelerations) in the same loop;
* ``pinocchio``: Pinocchio's ``rnea`` on the same MJCF (``pinocchio.buildModelFromMJCF``; the
  benchmark-only ``pin`` package: ``pip install pin``), in the same loop; recorded as absent,
  with the reason, when it is not installed or cannot read the model.

The C and Pinocchio loops pay a Python call per frame (a few microseconds, stated in the numbers:
that is how a Python user calls them). Every engine's result is checked against ``mujoco_c``
(``max_abs_diff``, N or N m); the ratios are per-frame times over ``mujoco_c``'s (below 1: faster
than MuJoCo C). The issue's goal: ``jax_model`` at or below ``mujoco_c`` per frame.
"""

from __future__ import annotations

import argparse
import copy
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import ddid_jax

ddid_jax.configure()  # XLA flags, worker pinning, compilation cache

import jax  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from ddid_jax.evaluation.protocols import write_json_atomic  # noqa: E402
from ddid_jax.dynamics import inverse_dynamics_sequence, inverse_mj  # noqa: E402
from ddid_jax.kinematics import finite_differences  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
RAJAGOPAL = REPO.parent / "shared" / "data" / "Rajagopal2016_Walk" / "subject_walk"
ENGINES = ("jax_model", "jax_mjx", "mujoco_c", "mujoco_c_rne", "pinocchio")


def _motion(name: str) -> tuple[Any, np.ndarray, float]:
    """``(model, q (T, nc), fps)`` of a benchmark model's motion."""
    if name == "rajagopal":
        from ddid_jax.io.importer import read_trial_kinematics
        from ddid_jax.model.osim import load_osim

        model = load_osim(RAJAGOPAL / "subject_walk_scaled.osim")
        raw = read_trial_kinematics(RAJAGOPAL / "coordinates.sto", model)
        return model, raw.q, 1.0 / float(np.median(np.diff(raw.time)))
    if name == "skeleton44":
        from ddid_jax.model.skeleton import skeleton44
        from ddid_jax.synth.walking import walk

        model = skeleton44(1.75, 70.0)
        mot = walk(model, duration_s=2.0)
        return model, mot.q, float(mot.fps)
    raise SystemExit(f"bench_dynamics: unknown model {name!r} (rajagopal, skeleton44)")


def _tile(q: np.ndarray, frames: int) -> np.ndarray:
    """``q`` played forwards and backwards until ``frames`` rows (no jumps at the seams)."""
    loop = np.concatenate([q, q[::-1]], 0)
    reps = -(-frames // loop.shape[0])
    return np.concatenate([loop] * reps, 0)[:frames]


def _time(fn: Callable[[], Any], repeats: int) -> tuple[float, float, Any]:
    """``(first call s, median of repeats s, the result)``."""
    t0 = time.perf_counter()
    out = fn()
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return first, statistics.median(times), out


def _c_loops(m: mujoco.MjModel, qpos, qvel, qacc) -> dict[str, Callable[[], np.ndarray]]:
    m = copy.deepcopy(m)  # the flags below must not reach the model's own C model
    m.opt.disableflags |= (mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
                           | mujoco.mjtDisableBit.mjDSBL_SPRING | mujoco.mjtDisableBit.mjDSBL_DAMPER)
    d = mujoco.MjData(m)
    T = qpos.shape[0]

    def inverse() -> np.ndarray:
        out = np.empty((T, m.nv))
        for t in range(T):
            d.qpos[:] = qpos[t]
            d.qvel[:] = qvel[t]
            d.qacc[:] = qacc[t]
            mujoco.mj_inverse(m, d)
            out[t] = d.qfrc_inverse
        return out

    def rne() -> np.ndarray:
        out = np.empty((T, m.nv))
        for t in range(T):
            d.qpos[:] = qpos[t]
            d.qvel[:] = qvel[t]
            d.qacc[:] = qacc[t]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            mujoco.mj_comVel(m, d)
            mujoco.mj_rne(m, d, 1, out[t])
        return out

    return {"mujoco_c": inverse, "mujoco_c_rne": rne}


def _pinocchio(mjcf: str, m: mujoco.MjModel, qpos, qvel, qacc) -> tuple[Callable[[], np.ndarray] | None, str]:
    """A loop of Pinocchio's ``rnea`` giving MuJoCo's dof order, or ``(None, why not)``."""
    try:
        import pinocchio as pin
    except ImportError as e:
        return None, f"pinocchio is not installed ({e}); `pip install pin` for this benchmark"
    try:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "model.xml"
            path.write_text(mjcf)
            pm = pin.buildModelFromMJCF(str(path))
    except Exception as e:  # noqa: BLE001 - any reader failure is the recorded reason
        return None, f"pinocchio could not read the model's MJCF: {type(e).__name__}: {str(e)[:200]}"
    if pm.nq != m.nq or pm.nv != m.nv:
        return None, f"pinocchio's model has nq={pm.nq}, nv={pm.nv}, MuJoCo's nq={m.nq}, nv={m.nv}"
    # Pinocchio's joints (index 0 is the universe): a body's several MuJoCo joints become one
    # composite joint named after the first, its sub-joints in the MJCF's (MuJoCo's dof) order
    pin_of_mj = np.full(m.nv, -1, dtype=np.int64)
    for j in range(1, pm.njoints):
        name = pm.names[j].removeprefix("Composite_")
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        if jid < 0:
            return None, f"pinocchio's joint {pm.names[j]!r} has no MuJoCo joint {name!r}"
        for k in range(pm.joints[j].nv):
            pin_of_mj[int(m.jnt_dofadr[jid]) + k] = pm.joints[j].idx_v + k
    if (pin_of_mj < 0).any() or np.unique(pin_of_mj).size != m.nv:
        return None, "pinocchio's joints do not cover MuJoCo's dofs one to one"
    if pm.nq != pm.nv:
        return None, "pinocchio's model has nq != nv"

    pm.gravity.linear = np.asarray(m.opt.gravity, dtype=np.float64)
    pd = pm.createData()
    qp, vp, ap = (np.ascontiguousarray(x[:, np.argsort(pin_of_mj)]) for x in (qpos, qvel, qacc))
    # Pinocchio's column i is MuJoCo's dof inv[i]; results are put back into MuJoCo's order
    inv = np.argsort(pin_of_mj)
    T = qpos.shape[0]

    def loop() -> np.ndarray:
        out = np.empty((T, m.nv))
        for t in range(T):
            out[t, inv] = pin.rnea(pm, pd, qp[t], vp[t], ap[t])
        return out

    return loop, ""


def bench_model(name: str, frames: int, repeats: int) -> dict[str, Any]:
    model, q0, fps = _motion(name)
    q = _tile(q0, frames)
    qd, qdd = finite_differences(q, 1.0 / fps)
    qpos, qvel, qacc, jac = model.cmap.host_lift(q, qd, qdd)
    m = model.mj_model  # the C model carrying the model's physical parameters, as MJX's does
    out: dict[str, Any] = {"model": model.name, "nc": int(model.nc), "nv": int(m.nv), "nbody": int(m.nbody),
                           "frames": int(frames), "engines": {}}
    qj, qdj, qddj = (jax.numpy.asarray(x) for x in (q, qd, qdd))

    def jax_model() -> np.ndarray:
        res = inverse_dynamics_sequence(model, qj, qdj, qddj)
        return np.asarray(jax.block_until_ready(res.generalized))

    mx = model.mjx_model
    mjx_fn = jax.jit(jax.vmap(inverse_mj, in_axes=(None, 0, 0, 0)))
    pj, vj, aj = (jax.numpy.asarray(x) for x in (qpos, qvel, qacc))

    def jax_mjx() -> np.ndarray:
        return np.asarray(jax.block_until_ready(mjx_fn(mx, pj, vj, aj)))

    runs: dict[str, Callable[[], np.ndarray]] = {"jax_model": jax_model, "jax_mjx": jax_mjx}
    runs.update(_c_loops(m, qpos, qvel, qacc))
    pin_loop, why = _pinocchio(model.mjcf, m, qpos, qvel, qacc)
    if pin_loop is not None:
        runs["pinocchio"] = pin_loop
    results = {}
    for eng, fn in runs.items():
        first, med, res = _time(fn, repeats)
        results[eng] = res
        out["engines"][eng] = {"first_call_s": first, "seconds": med, "per_frame_us": 1e6 * med / frames}
        print(f"  {name:>10} {eng:>13}: {1e6 * med / frames:9.2f} us/frame (first call {first:.2f} s)", flush=True)
    if pin_loop is None:
        out["engines"]["pinocchio"] = {"absent": why}
        print(f"  {name:>10}     pinocchio: absent: {why}", flush=True)
    ref = results["mujoco_c"]
    for eng, res in results.items():
        # jax_model is on the model's coordinates: compare its projection of MuJoCo C's result
        other = ref if eng != "jax_model" else np.einsum("tqc,tq->tc", jac, ref)
        out["engines"][eng]["max_abs_diff"] = float(np.max(np.abs(res - other)))
    base = out["engines"]["mujoco_c"]["per_frame_us"]
    out["ratio_to_mujoco_c"] = {e: v["per_frame_us"] / base for e, v in out["engines"].items() if "per_frame_us" in v}
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=10_000)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--models", default="rajagopal,skeleton44")
    p.add_argument("--json", type=Path, default=REPO / "experiments" / "results" / "bench_dynamics.json")
    a = p.parse_args(argv)
    if a.frames < 3 or a.repeats < 1:
        p.error("--frames must be at least 3 and --repeats at least 1")
    report: dict[str, Any] = {"command": "python " + " ".join(["experiments/bench_dynamics.py", *sys.argv[1:]]),
                              "machine": {"platform": platform.platform(), "processor": platform.processor(),
                                          "jax": jax.__version__, "mujoco": mujoco.__version__,
                                          "devices": [str(d) for d in jax.devices()]},
                              "models": {}, "skipped": {}}
    for name in [s.strip() for s in a.models.split(",") if s.strip()]:
        if name == "rajagopal" and not RAJAGOPAL.is_dir():
            report["skipped"][name] = f"{RAJAGOPAL} is absent"
            print(f"  {name}: skipped ({RAJAGOPAL} is absent)")
            continue
        report["models"][name] = bench_model(name, a.frames, a.repeats)
        for eng, r in report["models"][name]["ratio_to_mujoco_c"].items():
            print(f"  {name:>10} {eng:>13}: {r:6.2f} x MuJoCo C per frame")
    a.json.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(a.json, report)
    print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
