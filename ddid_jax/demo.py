"""End-to-end demo on data the project makes itself: ``make demo`` (``ddid demo --out DIR``).

:func:`run_demo` runs a short sequence of named stages, each timed and reported as it ends:

1. **Inverse dynamics of one walk**: the 44-DOF skeleton, a synthetic walk
   (:func:`ddid_jax.synth.synthesize_walk`), its derivatives and inverse dynamics without
   contact; the root rows are the total external force and moment the motion asks of the ground.
2. **Synthetic motion database** (:func:`ddid_jax.synth.write_valid_database`): the
   package's embedded library of physically valid motions (walks at two speeds, turns, runs,
   jumps and hops of four subjects of different height and mass; kinematic motions of
   :mod:`ddid_jax.synth` corrected by the spacetime optimiser until the root rows of Eq. 3
   vanish with every force in its friction cone and every COP on its foot).
3. **Prior**: the database's feature rows (:class:`~ddid_jax.prior.database.PriorDatabase`) on
   the coordinates all subjects share, leaving the test subject out (leave-subject-out).
4. **Data-driven inverse dynamics** of the held-out walk (:func:`ddid_jax.solver.solve_clip`,
   ``method="ddid"``) and the **Ko & Badler** and **spacetime** baselines on the same clip and
   contact labels.
5. **Scores** (:func:`ddid_jax.evaluation.metrics.score_trial`) against the ground truth, a
   figure (vertical force per foot, COP, knee torque: ground truth, ddid, Ko & Badler) and
   ``report.md``.
6. **The main job on a motion file**: the held-out walk written as a ``.mot`` of its
   coordinates alone, through ``ddid estimate``'s path
   (:func:`ddid_jax.estimate.estimate_kinematics`: contact and floor from the feet, no ground
   truth used), scored like step 5.

7. **Rendering** (:mod:`ddid_jax.render`): the estimate as a clip and a still of the body with
   each foot's ground reaction force arrow (skipped, with the reason, without an OpenGL backend).

Step 1's outputs are ``motion.mot``, ``model.xml`` and ``inverse_dynamics.png``; steps 2-5 add
``synthetic_motions.h5``, ``ddid_vs_ko_badler.png`` and ``scores.json``; step 6 ``held_out_walk.mot``,
``estimate.h5`` and ``estimate_report/``; step 7 ``estimate.mp4`` and ``estimate.png``;
``report.md`` covers all.
"""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path
from typing import Callable, Iterator

import jax
import jax.numpy as jnp
import numpy as np

from ddid_jax.dynamics import InverseDynamicsResult, inverse_dynamics_sequence
from ddid_jax.io.importer import write_trial_kinematics
from ddid_jax.kinematics import derivatives, true_runs
from ddid_jax.model.build import BodyModel
from ddid_jax.synth import (
    DEMO_DURATION_S,
    DEMO_FPS,
    DEMO_SPEED_M_S,
    model_height,
    synthesize_walk,
    write_valid_database,
)

RIGHT_LEG = ("hip_flexion_r", "knee_angle_r", "ankle_angle_r")
DEMO_TEST_TRIAL = "SyntheticValid/s2/walk_slow"
"""The held-out walk of the demo (the 1.70 m, 65 kg subject: inside the database's range)."""
DEMO_SOLVE_FRAMES = 100
"""Frames of the held-out walk that are solved (1.0 s, most of a stride; the solver pads clips
to multiples of ``solver.solve.FRAME_BUCKET`` = 100 frames, and its cost grows with them)."""
DEMO_METRICS = (
    ("grf_err_n_per_kg", "GRF error [N/kg]"),
    ("vgrf_rmse_pct_bw", "vertical GRF RMSE [% BW]"),
    ("cop_err_cm", "COP error [cm]"),
    ("free_moment_rmse_n_m_per_kg", "free moment RMSE [N m/kg]"),
    ("tau_rmse_n_m_per_kg", "joint torque RMSE, all joints [N m/kg]"),
    ("tau_hka_rmse_n_m_per_kg", "joint torque RMSE, hip/knee/ankle [N m/kg]"),
    ("root_residual_pct_bw", "root force residual [% BW]"),
    ("friction_violation_frac", "friction-cone violations [fraction]"),
    ("seconds_per_frame", "wall time per frame, first call [s]"),
)


# ------------------------------------------------------------------------------------------------
# Stages
# ------------------------------------------------------------------------------------------------
@contextlib.contextmanager
def _stages(quiet: bool) -> Iterator[Callable[[str], contextlib.AbstractContextManager]]:
    """``stage(name)`` context managers that show a rich spinner and record wall times;
    ``stage.log(text)`` prints a progress line."""
    from rich.console import Console

    console = Console(stderr=True, quiet=quiet)
    times: dict[str, float] = {}

    @contextlib.contextmanager
    def stage(name: str):
        t0 = time.perf_counter()
        with console.status(f"[bold]{name}[/bold] ..."):
            yield
        times[name] = time.perf_counter() - t0
        console.log(f"{name}: {times[name]:.2f} s")

    stage.times = times  # type: ignore[attr-defined]
    stage.log = console.log  # type: ignore[attr-defined]
    yield stage


# ------------------------------------------------------------------------------------------------
# Step 1: inverse dynamics of one walk
# ------------------------------------------------------------------------------------------------
def _timed_inverse_dynamics(model, q, qd, qdd) -> tuple[InverseDynamicsResult, float, float]:
    """Inverse dynamics of the clip; (result, compile seconds, run seconds)."""
    args = [jnp.asarray(a) for a in (q, qd, qdd)]
    t0 = time.perf_counter()
    jax.block_until_ready(inverse_dynamics_sequence(model, *args))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = jax.block_until_ready(inverse_dynamics_sequence(model, *args))
    run = time.perf_counter() - t0
    return res, max(first - run, 0.0), run


def _summarize(model: BodyModel, t, q, tau: np.ndarray, speed: float) -> dict:
    ix = {n: i for i, n in enumerate(model.coordinate_names)}
    weight = model.mass * float(np.linalg.norm(model.gravity))
    fy = tau[:, ix["pelvis_ty"]] / weight
    peaks = {n: float(np.abs(tau[:, ix[n]]).max()) for n in model.coordinate_names if ix[n] in model.actuated_index}
    return {
        "model": model.name,
        "mass_kg": model.mass,
        "height_m": model_height(model),
        "n_dofs": model.nc,
        "n_bodies": len(model.spec.bodies),
        "n_frames": int(t.size),
        "fps": float(1.0 / (t[1] - t[0])),
        "duration_s": float(t[-1] - t[0] + (t[1] - t[0])),
        "speed_m_s": float(speed),
        "distance_m": float(q[-1, ix["pelvis_tx"]] - q[0, ix["pelvis_tx"]]),
        "pelvis_height_range_m": [float(q[:, ix["pelvis_ty"]].min()), float(q[:, ix["pelvis_ty"]].max())],
        "peak_torque_n_m": {n: peaks[n] for n in (*RIGHT_LEG, "hip_flexion_l", "knee_angle_l", "ankle_angle_l") if n in peaks},
        "peak_torque_max_n_m": max(peaks.values()) if peaks else 0.0,
        "root_vertical_force_bw": {"min": float(fy.min()), "max": float(fy.max()), "mean": float(fy.mean())},
        "root_horizontal_force_max_n": float(np.abs(tau[:, [ix["pelvis_tx"], ix.get("pelvis_tz", ix["pelvis_tx"])]]).max()),
    }


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plot(path: Path, model: BodyModel, t, tau: np.ndarray) -> None:
    plt = _pyplot()
    ix = {n: i for i, n in enumerate(model.coordinate_names)}
    weight = model.mass * float(np.linalg.norm(model.gravity))
    fig, (a0, a1) = plt.subplots(2, 1, figsize=(8, 6), sharex=True, constrained_layout=True)
    for n in RIGHT_LEG:
        a0.plot(t, tau[:, ix[n]], label=n)
    a0.set_ylabel("generalized force [N m]")
    a0.set_title(f"{model.name}: inverse dynamics without contact (right leg)")
    a0.legend(loc="upper right", fontsize="small")
    a0.grid(alpha=0.3)
    a1.plot(t, tau[:, ix["pelvis_ty"]] / weight, color="k")
    a1.axhline(1.0, color="0.6", ls="--", lw=1)
    a1.set_ylabel("root vertical force / BW")
    a1.set_xlabel("time [s]")
    a1.grid(alpha=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _walk_inverse_dynamics(stage, out: Path, model: BodyModel | None, duration_s, fps, speed, method) -> dict:
    """Step 1 (module docstring): returns the summary and writes motion.mot, model.xml, the figure."""
    with stage("build model"):
        if model is None:
            from ddid_jax.model.skeleton import skeleton44

            model = skeleton44()
    with stage("synthesize motion"):
        t, q = synthesize_walk(model, duration_s, fps, speed)
    with stage("derivatives"):
        qd, qdd = derivatives(t, q, method=method)  # type: ignore[arg-type]
    with stage("inverse dynamics"):
        result, compile_s, run_s = _timed_inverse_dynamics(model, q, qd, qdd)
        tau = np.asarray(result.generalized)
    summary = _summarize(model, t, q, tau, speed)
    summary.update(build_s=stage.times["build model"], synthesize_s=stage.times["synthesize motion"],
                   compile_s=compile_s, run_s=run_s)
    write_trial_kinematics(out / "motion.mot", model, t, q, name=f"{model.name}_walk")
    (out / "model.xml").write_text(model.mjcf, encoding="utf-8")
    _plot(out / "inverse_dynamics.png", model, t, tau)
    return summary


# ------------------------------------------------------------------------------------------------
# Steps 2-5: data-driven inverse dynamics on the synthetic database
# ------------------------------------------------------------------------------------------------
def first_frames(trial, n: int):
    """The trial's first ``n`` frames (every per-frame array, ``derived`` included)."""
    import dataclasses

    T = trial.n_frames
    cut = lambda x: x[:n] if np.ndim(x) and np.shape(x)[0] == T else x  # noqa: E731
    fields = ("time", "q", "qd", "qdd", "chi", "contact", "measured")
    return dataclasses.replace(
        trial, **{f: cut(getattr(trial, f)) for f in fields}, derived={k: cut(v) for k, v in trial.derived.items()}
    )


def leave_subject_out(db_path: str | Path, test_trial: str):
    """The prior rows without the test trial's subject, and that trial, its subject and model.

    Returns ``(prior_data, trial, subject, model, prior_database)``.
    """
    from ddid_jax.io.database import MotionDatabase
    from ddid_jax.prior import PriorDatabase, shared_layout

    pdb = PriorDatabase.from_database(db_path)
    with MotionDatabase(db_path) as db:
        trial = db.trial(test_trial)
        subject = db.subject(trial.subject)
    layout = shared_layout(list(pdb.models.values()))
    data = pdb.select(layout, keep=lambda r: r.subject != trial.subject)
    return data, trial, subject, pdb.models[trial.subject], pdb


def solve_both(model: BodyModel, trial, subject, data) -> dict:
    """ddid, Ko & Badler and spacetime on one database trial with its ground-truth labels; per
    method ``(chi, tau, root_residual, wall seconds of the first call)`` and the ddid SolveResult."""
    from ddid_jax.baselines import solve_ko_badler, solve_spacetime
    from ddid_jax.solver import solve_clip

    t0 = time.perf_counter()
    res = solve_clip(model, trial.q, trial.qd, trial.qdd, trial.fps, trial.contact, trial.cop_height, data,
                     height_m=subject.height_m, method="ddid")
    t_ddid = time.perf_counter() - t0
    t0 = time.perf_counter()
    kb = jax.block_until_ready(solve_ko_badler(model, trial.q, trial.qd, trial.qdd, trial.contact, trial.cop_height))
    t_kb = time.perf_counter() - t0
    t0 = time.perf_counter()
    st = solve_spacetime(model, trial.q, trial.qd, trial.qdd, trial.fps, trial.contact, trial.cop_height,
                         height_m=subject.height_m)
    t_st = time.perf_counter() - t0
    return {
        "ddid": (res.chi, res.tau, res.root_residual, t_ddid),
        "ko-badler": (np.asarray(kb.chi), np.asarray(kb.tau), np.asarray(kb.root_residual), t_kb),
        "spacetime": (st.chi, st.tau, st.root_residual, t_st),
        "solve_result": res,
    }


def score_methods(model: BodyModel, trial, subject, estimates: dict) -> dict[str, dict]:
    """DESIGN.md metrics of every method in ``estimates`` against the trial's ground truth."""
    from ddid_jax.evaluation.metrics import score_trial
    from ddid_jax.prior.database import scored_mask

    gt = np.asarray(trial.derived["chi_aligned"])
    tau_gt = np.asarray(trial.derived["tau"])[:, list(model.actuated_index)]
    mask = scored_mask(trial)
    return {
        name: score_trial(chi, tau, gt, tau_gt, mask, subject.mass_kg, model, root, seconds)
        for name, (chi, tau, root, seconds) in estimates.items()
    }


def _shade_double_support(ax, t, contact) -> None:
    for a, b in true_runs(contact.all(1)):
        ax.axvspan(t[a], t[min(b, t.size - 1)], color="0.92", lw=0)


def plot_comparison(path: str | Path, model: BodyModel, trial, subject, estimates: dict) -> Path:
    """Vertical force per foot, fore-aft COP (relative to the pelvis) and right knee torque:
    ground truth against every method; grey bands mark double support."""
    plt = _pyplot()
    t, c = trial.time, np.asarray(trial.contact, bool)
    bw = subject.mass_kg * float(np.linalg.norm(model.gravity))
    pelvis_x = trial.q[:, list(model.coordinate_names).index("pelvis_tx")]
    knee = [model.coordinate_names[i] for i in model.actuated_index].index("knee_angle_r")
    series = {"ground truth": (trial.derived["chi_aligned"], trial.derived["tau"][:, list(model.actuated_index)])}
    series.update({k: (v[0], v[1]) for k, v in estimates.items()})
    style = {"ground truth": dict(color="k", lw=2.2), "ddid": dict(color="tab:blue", lw=1.4),
             "ko-badler": dict(color="tab:orange", lw=1.2, ls="--"),
             "spacetime": dict(color="tab:green", lw=1.2, ls="-.")}
    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True, constrained_layout=True)
    for ax in axes:
        _shade_double_support(ax, t, c)
        ax.grid(alpha=0.3)
    for name, (chi, tau) in series.items():
        kw = style.get(name, {})
        for k, side in enumerate(("right", "left")):
            axes[k].plot(t, chi[:, k, 1] / bw, label=name, **kw)
        for k, ls in ((0, "-"), (1, ":")):
            cop = np.where(c[:, k], chi[:, k, 3] - pelvis_x, np.nan)
            axes[2].plot(t, cop, **{**kw, "ls": ls if name not in ("ko-badler", "spacetime") else kw["ls"]})
        axes[3].plot(t, tau[:, knee] / subject.mass_kg, **kw)
    axes[0].set_ylabel("right vertical GRF [BW]")
    axes[1].set_ylabel("left vertical GRF [BW]")
    axes[2].set_ylabel("COP x - pelvis x [m]\n(solid right, dotted left)")
    axes[3].set_ylabel("right knee torque [N m/kg]")
    axes[3].set_xlabel("time [s]")
    axes[0].legend(loc="upper right", fontsize="small", ncol=4)
    axes[0].set_title(f"{trial.name} (held out with its subject): grey = double support")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def _database_summary(db_path: Path, models: dict[str, BodyModel]) -> dict:
    from ddid_jax.contact import PRIMITIVES, primitive_codes
    from ddid_jax.io.database import MotionDatabase
    from ddid_jax.synth import EMBEDDED_PATH, load_library

    with MotionDatabase(db_path) as db:
        trials = db.trials()
    counts = np.zeros(4, int)
    for tr in trials:
        counts += np.bincount(primitive_codes(tr.contact), minlength=4)
    lib = load_library(EMBEDDED_PATH)
    validity = {k: max(float(a[f"validity_{k}"]) for _, a in lib.values())
                for k in ("root_force_max_pct_bw", "root_moment_max_pct_bwh", "friction_ratio_max", "cop_outside_max_m")}
    return {
        "path": str(db_path),
        "subjects": {k: {"height_m": float(m.spec.height_m or model_height(m)), "mass_kg": float(m.mass)}
                     for k, m in models.items()},
        "trials": {tr.name: {"frames": tr.n_frames, "category": tr.category} for tr in trials},
        "categories": {c: sum(tr.category == c for tr in trials) for c in dict.fromkeys(tr.category for tr in trials)},
        "frames": int(sum(tr.n_frames for tr in trials)),
        "primitive_frames": {p: int(n) for p, n in zip(PRIMITIVES, counts)},
        "validity_max": validity,
    }


def _solver_summary(res) -> dict:
    converged = getattr(res, "stage1_converged", ~res.stage1_failed)
    return {
        "stage1_converged_frames": int(np.sum(converged)),
        "stage1_failed_frames": int(np.sum(res.stage1_failed)),
        "frames": int(res.stage1_failed.size),
        "stage1_mean_steps": float(np.mean(res.stage1_steps)),
        "stage2_result": res.stage2_result,
        "stage2_steps": int(res.stage2_steps),
        "nonfinite_frames": int(res.nonfinite_frames.sum()),
        "subspace_dim_range": [int(res.subspace_dim.min()), int(res.subspace_dim.max())],
        "gmm_components_range": [int(res.gmm_components.min()), int(res.gmm_components.max())],
        "seconds": {k: float(v) for k, v in res.seconds.items()},
    }


def _data_driven(stage, out: Path, test_trial: str) -> dict:
    """Steps 2-5 (module docstring): returns the summary and writes the database, figure, scores."""
    db_path = out / "synthetic_motions.h5"
    with stage("synthetic database"):
        models = write_valid_database(db_path)
        stage.log(f"  {len(models)} subjects, physically valid motions of the embedded library")
    with stage("prior (leave subject out)"):
        data, trial, subject, model, _ = leave_subject_out(db_path, test_trial)
        trial = first_frames(trial, DEMO_SOLVE_FRAMES)
        stage.log(f"  {data.n_rows} database frames from the other subjects: {data.counts()}")
    with stage("ddid + ko-badler + spacetime solve"):
        solved = solve_both(model, trial, subject, data)
    with stage("score + figure"):
        estimates = {k: solved[k] for k in ("ddid", "ko-badler", "spacetime")}
        scores = score_methods(model, trial, subject, estimates)
        plot_comparison(out / "ddid_vs_ko_badler.png", model, trial, subject, estimates)
    with stage("ddid estimate on the walk's motion file"):
        summary_est = _estimate_motion_file(out, db_path, model, trial, subject)
    with stage("render the estimate"):
        summary_est["render"] = _render_estimate(out)
    summary = {
        "estimate": summary_est,
        "database": _database_summary(db_path, models),
        "test_trial": test_trial,
        "test_subject": {"key": subject.key, "height_m": subject.height_m, "mass_kg": subject.mass_kg},
        "prior_rows": data.n_rows,
        "prior_rows_per_primitive": data.counts(),
        "solver": _solver_summary(solved["solve_result"]),
        "wall_s": {k: float(v[3]) for k, v in estimates.items()},
        "scores": scores,
    }
    (out / "scores.json").write_text(json.dumps(summary, indent=1, default=float), encoding="utf-8")
    return summary


def _estimate_motion_file(out: Path, db_path: Path, model: BodyModel, trial, subject) -> dict:
    """Step 6 (module docstring): the held-out walk as a user would bring it, a ``.mot`` of its
    coordinates and nothing else, through ``ddid estimate``'s path
    (:func:`ddid_jax.estimate.estimate_kinematics`: filter, contact and floor from the feet, the
    prior without the subject, the solve), scored against the database's ground truth."""
    from ddid_jax.api import build_prior
    from ddid_jax.estimate import estimate_kinematics, write_report, write_result
    from ddid_jax.evaluation.metrics import score_trial
    from ddid_jax.contact import label_agreement
    from ddid_jax.prior.database import scored_mask

    mot = write_trial_kinematics(out / "held_out_walk.mot", model, trial.time, trial.q, name=trial.name.replace("/", "_"))
    prior = build_prior(db_path, exclude=subject.key)
    # the motion is exact (no marker noise): no low-pass filter (`ddid estimate --cutoff-hz 0`);
    # a 6 Hz filter of this 1 s synthetic clip cost 0.56 N/kg of GRF error (0.809 against 0.249)
    res = estimate_kinematics(model, mot, mass_kg=subject.mass_kg, height_m=subject.height_m, prior=prior,
                              category="walk", name=trial.name, cutoff_hz=None)
    write_result(out / "estimate.h5", res)
    write_report(out / "estimate_report", res)
    est = res.estimate
    n = min(est.n_frames, trial.n_frames)
    mask = scored_mask(trial)[:n]
    tau_gt = np.asarray(trial.derived["tau"])[:n, list(model.actuated_index)]
    scores = score_trial(est.chi[:n], est.tau[:n], np.asarray(trial.derived["chi_aligned"])[:n], tau_gt, mask,
                         subject.mass_kg, model, est.root_residual[:n], float(est.timings.get("solve_s", float("nan"))))
    return {
        "motion_file": str(mot), "frames": est.n_frames, "floor": res.floor.describe(),
        "floor_height_m": res.floor.height_m,
        "contact_agreement": label_agreement(res.contact[:n], np.asarray(trial.contact, bool)[:n], mask),
        "scores": {k: scores[k] for k, _ in DEMO_METRICS},
        "failed_frames": int(est.failed_frames.sum()),
        "seconds": dict(res.seconds),
    }


def _render_estimate(out: Path) -> dict:
    """Step 7: ``estimate.h5`` as a clip (``estimate.mp4``) and a still (``estimate.png``) of the
    body with each foot's force arrow (:mod:`ddid_jax.render`); skipped, with the reason, on a
    machine without a headless OpenGL backend."""
    from ddid_jax.errors import InputError
    from ddid_jax.render import gl_backend, render_result

    try:
        backend = gl_backend()
    except InputError as exc:
        return {"skipped": str(exc)}
    t0 = time.perf_counter()
    try:
        render_result(out / "estimate.h5", out / "estimate.mp4")
        render_result(out / "estimate.h5", out / "estimate.png", still=0.3)
    except (InputError, OSError, RuntimeError) as exc:  # pictures are optional: the demo's numbers stand
        return {"skipped": f"{type(exc).__name__}: {exc}"}
    return {"backend": backend, "clip": str(out / "estimate.mp4"), "still": str(out / "estimate.png"),
            "seconds": time.perf_counter() - t0}


# ------------------------------------------------------------------------------------------------
# Report
# ------------------------------------------------------------------------------------------------
def _render_lines(r: dict) -> list[str]:
    if "skipped" in r:
        return ["Rendering skipped: " + r["skipped"], ""]
    if not r:
        return []
    return ["![the estimate: each foot's force at its centre of pressure](estimate.png)", "",
            f"`estimate.mp4`: the clip ({r['backend']}, {r['seconds']:.1f} s; `ddid render --result estimate.h5 --out clip.mp4`).",
            ""]


def _report_walk(s: dict) -> list[str]:
    return [
        "## 1. Inverse dynamics of one synthetic walk",
        "",
        f"- model {s['model']}: mass {s['mass_kg']:.2f} kg, height {s['height_m']:.3f} m,"
        f" {s['n_dofs']} DOFs, {s['n_bodies']} bodies (de Leva 1996 segments as uniform cuboids)",
        f"- motion (synthesized, periodic): {s['n_frames']} frames at {s['fps']:.0f} fps ({s['duration_s']:.2f} s),"
        f" speed {s['speed_m_s']:.2f} m/s, distance {s['distance_m']:.2f} m,"
        f" pelvis height {s['pelvis_height_range_m'][0]:.3f}-{s['pelvis_height_range_m'][1]:.3f} m",
        "- inverse dynamics without contact: the root rows are the external wrench the motion requires",
        "",
        "| coordinate | peak abs generalized force [N m] |",
        "|---|---|",
        *[f"| {n} | {v:.1f} |" for n, v in s["peak_torque_n_m"].items()],
        "",
        f"- root vertical force / body weight: min {s['root_vertical_force_bw']['min']:.3f}, "
        f"max {s['root_vertical_force_bw']['max']:.3f}, mean {s['root_vertical_force_bw']['mean']:.3f}",
        f"- largest horizontal root force: {s['root_horizontal_force_max_n']:.1f} N",
        f"- model build {s['build_s']:.2f} s, motion synthesis {s['synthesize_s']:.2f} s;"
        f" inverse dynamics compile {s['compile_s']:.2f} s, run {s['run_s'] * 1e3:.1f} ms"
        f" ({s['run_s'] / s['n_frames'] * 1e6:.1f} us/frame)",
        "- figure: `inverse_dynamics.png`; files `motion.mot` (coordinates, degrees), `model.xml` (MJCF)",
        "",
    ]


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "n/a"
    return f"{v:.4g}" if abs(v) < 1e4 else f"{v:.3e}"


def _result_text(result: str) -> str:
    """``optimistix.RESULTS<long message>`` -> its first sentence."""
    return result.split("<")[-1].rstrip(">").split(".")[0]


def _report_ddid(d: dict) -> list[str]:
    db, sv, sc = d["database"], d["solver"], d["scores"]
    subjects = ", ".join(f"{k.split('/')[-1]} {v['height_m']:.2f} m / {v['mass_kg']:.0f} kg" for k, v in db["subjects"].items())
    methods = list(sc)
    v = db["validity_max"]
    return [
        "## 2. Data-driven inverse dynamics on a synthetic database",
        "",
        "### Data",
        f"- `synthetic_motions.h5`: {len(db['trials'])} motions ({db['categories']}), {db['frames']} frames at 100 fps,"
        f" subjects {subjects}",
        f"- contact states (frames): {db['primitive_frames']}",
        "- **Physically valid ground truth.** Kinematic motions (`ddid_jax/synth/`) corrected by the",
        "  spacetime optimiser (`ddid_jax.synth.make_valid`): over every library motion the root",
        f"  rows of Eq. 3 stay below {v['root_force_max_pct_bw']:.3f} % of body weight (force) and"
        f" {v['root_moment_max_pct_bwh']:.3f} % of weight x height (moment),",
        f"  every loaded foot's force has |horizontal| / vertical <= {v['friction_ratio_max']:.2f} (cone: 0.8), and"
        f" every COP lies within {100 * v['cop_outside_max_m']:.2f} cm of its foot's support polygon",
        "  (`physical_validity`, host inverse dynamics). Among valid contacts the generator picks the",
        "  one closest to the contact patterns measured on real force-plate gait",
        "  (`ddid_jax.synth.patterns.MEASURED_PATTERNS`, from `experiments/contact_patterns.py`): the",
        "  heel-to-toe COP progression, the double-support load transfer and the free moment over the",
        "  stance, not the smallest joint torques (the spacetime baseline's own objective, which would",
        "  favour that baseline).",
        "",
        "### Protocol",
        f"- test trial `{d['test_trial']}` (its first {sv['frames']} frames), leave-subject-out: the prior learns from the"
        f" {d['prior_rows']} frames of the other three subjects ({d['prior_rows_per_primitive']})",
        "- contact labels: the ground truth's (the paper's protocol), the same for every method",
        f"- ddid solver on frames 0-{sv['frames'] - 1}: stage 1 met its tolerance on"
        f" {sv['stage1_converged_frames']}/{sv['frames']} frames (mean {sv['stage1_mean_steps']:.1f} steps),"
        f" failed on {sv['stage1_failed_frames']}; stage 2: {_result_text(sv['stage2_result'])} after"
        f" {sv['stage2_steps']} steps; non-finite frames {sv['nonfinite_frames']}; local PCA dimensions"
        f" {sv['subspace_dim_range']}, GMM components {sv['gmm_components_range']}",
        "",
        "### Scores against the ground truth",
        "",
        "| metric | " + " | ".join(methods) + " |",
        "|---|" + "---|" * len(methods),
        *[f"| {title} | " + " | ".join(_fmt(sc[m][key]) for m in methods) + " |" for key, title in DEMO_METRICS],
        "",
        "Per joint (N m/kg), hip / knee / ankle right: "
        + "; ".join(
            f"{m} " + " / ".join(_fmt(sc[m]["tau_rmse_per_joint"].get(j)) for j in RIGHT_LEG) for m in methods
        ),
        "",
        "### Timing (wall clock, first call: XLA compilation included)",
        f"- ddid {d['wall_s']['ddid']:.1f} s (prior {sv['seconds'].get('prior_s', float('nan')):.1f} s,"
        f" setup {sv['seconds'].get('setup_s', float('nan')):.1f} s, solve {sv['seconds'].get('solve_s', float('nan')):.1f} s);"
        f" ko-badler {d['wall_s']['ko-badler']:.1f} s; spacetime {d['wall_s']['spacetime']:.1f} s."
        " `experiments/bench_solve.py` measures compile and"
        " steady-state solve time apart.",
        "",
        "### 3. The main job on a motion file: `ddid estimate`",
        "",
        f"The same held-out walk written as `{Path(d['estimate']['motion_file']).name}` (its coordinates only) and"
        " given to `ddid estimate`'s path (`ddid_jax.estimate.estimate_kinematics`): differentiated as `ddid import`"
        " does (no low-pass filter: the motion is exact; a 6 Hz filter of this 1 s clip cost 0.56 N/kg of GRF error),"
        " contact states from the kinematics (agreeing with the ground truth's on"
        f" {100 * d['estimate']['contact_agreement']:.1f} % of the scored foot-frames), {d['estimate']['floor']},"
        " the prior without the subject, then the solve. Outputs `estimate.h5` and `estimate_report/`.",
        "",
        "| metric | ddid estimate |",
        "|---|---|",
        *[f"| {title} | {_fmt(d['estimate']['scores'][key])} |" for key, title in DEMO_METRICS],
        "",
        *_render_lines(d["estimate"].get("render", {})),
        "### Caveats",
        "- one held-out trial of synthetic data: these numbers show that the pipeline runs end to end;",
        "  they are not evidence about real motion. The real-data evaluations are in",
        "  `experiments/results/REPORT.md`.",
        "- figure: `ddid_vs_ko_badler.png`; all numbers: `scores.json`",
        "",
    ]


def _report(path: Path, summary: dict) -> None:
    lines = [f"# ddid_jax demo: {summary['model']}, data the project makes itself", ""]
    lines += _report_walk(summary)
    if "ddid" in summary:
        lines += _report_ddid(summary["ddid"])
    lines += ["## Stage times", "", *[f"- {k}: {v:.1f} s" for k, v in summary["stage_s"].items()], ""]
    path.write_text("\n".join(lines), encoding="utf-8")


# ------------------------------------------------------------------------------------------------
# Entry point
# ------------------------------------------------------------------------------------------------
def run_demo(
    out_dir: str | Path,
    *,
    model: BodyModel | None = None,
    duration_s: float = DEMO_DURATION_S,
    fps: float = DEMO_FPS,
    speed: float = DEMO_SPEED_M_S,
    method: str = "paper",
    ddid: bool = True,
    test_trial: str = DEMO_TEST_TRIAL,
    quiet: bool = False,
) -> dict:
    """Runs the demo (module docstring) and writes its outputs to ``out_dir``.

    Step 1 uses ``model`` (default :func:`~ddid_jax.model.skeleton.skeleton44` at its default
    height and mass), ``duration_s``, ``fps``, ``speed`` and the derivative ``method``; steps 2-5
    run when ``ddid`` is True and solve ``test_trial`` of the synthetic database. Returns the
    summary: model, motion, peak torques, root force / body weight, ``build_s``,
    ``synthesize_s``, ``compile_s``, ``run_s``, ``stage_s``, ``files`` and, with ``ddid``, the
    ``ddid`` sub-summary (database, protocol, solver status, scores per method, wall times).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with _stages(quiet) as stage:
        summary = _walk_inverse_dynamics(stage, out, model, duration_s, fps, speed, method)
        files = {"motion": out / "motion.mot", "model": out / "model.xml", "figure": out / "inverse_dynamics.png"}
        if ddid:
            summary["ddid"] = _data_driven(stage, out, test_trial)
            files.update(database=out / "synthetic_motions.h5", comparison=out / "ddid_vs_ko_badler.png",
                         scores=out / "scores.json", estimate=out / "estimate.h5",
                         estimate_report=out / "estimate_report" / "report.md")
            if "skipped" not in summary["ddid"]["estimate"].get("render", {"skipped": ""}):
                files.update(clip=out / "estimate.mp4", still=out / "estimate.png")
        files["report"] = out / "report.md"
        summary["stage_s"] = dict(stage.times)
        _report(files["report"], summary)
        summary["files"] = {k: str(v) for k, v in files.items()}
    return summary


__all__ = [
    "DEMO_SOLVE_FRAMES",
    "DEMO_TEST_TRIAL",
    "first_frames",
    "leave_subject_out",
    "plot_comparison",
    "run_demo",
    "score_methods",
    "solve_both",
    "synthesize_walk",
]
