"""``ddid preprocess``: the paper's Section 4 pipeline over a motion database.

Per subject, in order (each stage is a module of :mod:`ddid_jax.preprocess`):

1. :mod:`~ddid_jax.preprocess.checks` — per trial: the kinematics-to-plate time offset, the
   stated mass against the plates, frames with a loaded foot off the plates; the measured
   contact is re-sampled at the estimated offset (``chi_aligned``) and the unmeasured support is
   removed from the trial's ``measured`` mask.
   A subject whose stated mass the plates contradict (the mean ratio of plate-implied to stated
   mass over its trials with a reliable check is off by more than
   ``CheckOptions.mass_tolerance``) gets the plate-implied mass: every segment mass and inertia
   is scaled by that ratio before Eq. 4 and Eq. 5 (``PreprocessConfig.correct_mass``); the
   subject is named in its ``flags`` and ``mass_correction`` entry, never averaged silently.
2. :mod:`~ddid_jax.preprocess.bsp` — Eq. 4: segment masses, centres of mass and inertias from K
   equally spaced frames of each aligned trial, averaged over the subject's trials.
3. :mod:`~ddid_jax.preprocess.reconcile` — Eq. 5 with the fitted segment parameters: per frame,
   the contact closest to the measured one that makes the root force rows of Eq. 3 hold; the
   joint torques with that contact are the ground truth that the prior learns from.

Every stage needs measured forces: a trial without force plates (kinematics only,
:attr:`~ddid_jax.io.records.TrialRecord.has_measured_contact` False) is skipped with a message,
listed with its reason under ``summary["skipped"]`` and left as imported (no derived arrays); a
subject with no trial with plates gets no fit, and its summary entry says ``skipped``.

Everything is written back atomically: per trial ``derived/chi_aligned``, ``chi_reconciled``,
``tau``, ``reconciled``, ``unmeasured_support`` and ``measured_checked``; per subject the fitted
segment parameters as attribute ``bsp_fit_json`` and its part of the summary as
``preprocess_summary_json`` (:func:`stored_summary` puts the summary back together). The raw
measured ``chi`` stays as it was.

Timing (``summary["timing_s"]``): ``total`` wall time, ``compile`` the time JAX spent tracing,
lowering and compiling (``jax.monitoring`` events), ``run`` = total - compile, and the wall time
of each stage.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import time
from pathlib import Path
from typing import Callable

import jax.monitoring
import numpy as np

from ddid_jax.config import require_x64
from ddid_jax.errors import InputError
from ddid_jax.io.database import MotionDatabase, update_database
from ddid_jax.io.records import TrialRecord
from ddid_jax.model.build import BodyModel
from ddid_jax.preprocess import bsp, checks, reconcile


@dataclasses.dataclass(frozen=True)
class PreprocessConfig:
    """Stage configurations (each stage's own defaults are the paper's numbers)."""

    bsp: bsp.BSPConfig = dataclasses.field(default_factory=bsp.BSPConfig)
    reconcile: reconcile.ReconcileConfig = reconcile.CONSISTENT
    checks: checks.CheckOptions = dataclasses.field(default_factory=checks.CheckOptions)
    align: bool = True
    fit_bsp: bool = True
    correct_mass: bool = True


_COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)


@contextlib.contextmanager
def compile_timer():
    """Sums the seconds JAX spends tracing, lowering and compiling inside the block."""
    acc = {"s": 0.0}

    def listen(event: str, duration: float, **_):
        if event in _COMPILE_EVENTS:
            acc["s"] += float(duration)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        yield acc
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)


def scale_mass(model: BodyModel, ratio: float) -> BodyModel:
    """``model`` with every segment mass and inertia times ``ratio``.

    Uniform scaling keeps the centres of mass and the mass distribution: the model of the same
    body with the mass the plates imply.
    """
    mx = model.mjx_model
    return model.with_segments(mass=mx.body_mass * ratio, inertia=mx.body_inertia * ratio)


def subject_mass_ratio(tcs, tolerance: float) -> tuple[float, int, bool]:
    """Mean plate-implied / stated mass over the trials with a reliable check; flagged?"""
    ratios = [c.mass.ratio for c in tcs if c.mass.reliable and np.isfinite(c.mass.ratio)]
    if not ratios:
        return float("nan"), 0, False
    r = float(np.mean(ratios))
    return r, len(ratios), bool(abs(r - 1.0) > tolerance)


#: Why a trial without force plates is left out of every stage.
NO_PLATES = (
    "no force plates (kinematics only): time alignment, segment parameters (Eq. 4) and "
    "reconciliation (Eq. 5) need measured forces"
)


def stored_summary(path: str | Path) -> dict | None:
    """The summary of the last ``preprocess_database(write=True)`` on ``path``, or None."""
    out: dict = {"subjects": {}, "trials": {}, "skipped": {}, "timing_s": {}}
    with MotionDatabase(path) as db:
        for key in db.subject_keys():
            text = db.subject(key).attrs.get("preprocess_summary_json")
            if not text:
                return None
            part = json.loads(text)
            out["subjects"][key] = part["subject"]
            out["trials"].update(part["trials"])
            out["skipped"].update(part.get("skipped", {}))
            out["timing_s"] = part["timing_s"]
    return out

def aligned_trial(trial: TrialRecord, tc: checks.TrialChecks) -> TrialRecord:
    """The trial with its contact re-sampled at the estimated offset and the checked mask."""
    shifted = checks.shift_chi(trial, tc.alignment.offset_s)
    measured = tc.measured & shifted.valid[:, None]
    return dataclasses.replace(trial, chi=shifted.chi, contact=shifted.contact, measured=measured)


def _bsp_json(fit: bsp.BSPFit) -> str:
    return json.dumps(
        {
            "body_names": list(fit.body_names),
            "mass_kg": fit.mass.tolist(),
            "com_m": fit.com.tolist(),
            "principal_inertia_kg_m2": fit.inertia.tolist(),
            "mass_init_kg": fit.mass_init.tolist(),
            "flags": list(fit.flags),
        }
    )


def preprocess_database(
    path: str | Path,
    config: PreprocessConfig = PreprocessConfig(),
    *,
    write: bool = True,
    on_event: Callable[[str], None] | None = None,
    resume: bool = False,
) -> dict:
    """Run the pipeline on every subject of the database; returns the DESIGN.md summary dict.

    With ``write`` each finished subject is kept in a journal beside the database
    (:class:`ddid_jax.io.journal.Journal`) until the database is rewritten at the end, so an
    interrupted run leaves the database as it was; ``resume`` takes the subjects an interrupted
    run of the same database and configuration finished from that journal."""
    require_x64("ddid preprocess")
    say = on_event or (lambda msg: None)
    out: dict = {"subjects": {}, "trials": {}, "skipped": {}, "timing_s": {}}
    derived: dict[str, dict[str, np.ndarray]] = {}
    subject_attrs: dict[str, dict] = {}
    stage = {"checks": 0.0, "bsp": 0.0, "reconcile": 0.0}
    t_start = time.perf_counter()
    journal = None
    if write:
        from ddid_jax.io.journal import Journal, file_identity

        journal = Journal(path, "preprocess", {"db": file_identity(path), "config": repr(config)}, resume=resume)
        if journal.stale:
            say("an interrupted preprocess's checkpoints were discarded"
                + (" (they are of another database or configuration)" if resume else " (pass --resume to continue one)"))
    with compile_timer() as compiled, MotionDatabase(path) as db:
        if not db.trial_names():
            raise InputError("holds no trial to preprocess; import some first (ddid import)", path)

        def one_subject(key: str) -> None:
            subject = db.subject(key)
            model: BodyModel = subject.body_model()
            trials = []
            for t in db.trials(subject=key):
                if t.has_measured_contact:
                    trials.append(t)
                else:
                    out["skipped"][t.name] = NO_PLATES
                    say(f"{t.name}: skipped: {NO_PLATES}")
            if not trials:
                out["subjects"][key] = {
                    "mass_kg": float(subject.mass_kg),
                    "model_mass_kg": float(model.mass),
                    "segment_masses_kg": {},
                    "mass_ratio_plates_over_stated": float("nan"),
                    "mass_flagged": False,
                    "mass_correction": None,
                    "flags": [],
                    "skipped": "no trial with force plates: nothing to fit or reconcile",
                }
                say(f"{key}: skipped: no trial with force plates: nothing to fit or reconcile")
                return
            # 1. checks and alignment
            t0 = time.perf_counter()
            tc = {t.name: checks.check_trial(model, t, config.checks, mass_kg=subject.mass_kg) for t in trials}
            aligned = [aligned_trial(t, tc[t.name]) if config.align else t for t in trials]
            stage["checks"] += time.perf_counter() - t0
            for t in trials:
                c = tc[t.name]
                say(
                    f"{t.name}: offset {1000 * c.alignment.offset_s:+.1f} ms, mass ratio "
                    f"{c.mass.ratio:.3f}{' (flagged)' if c.mass.flagged else ''}, "
                    f"unmeasured support {int(c.unmeasured_support.sum())} foot-frames"
                )
            # stated mass against the plates, per subject
            ratio, n_ratio, mass_flagged = subject_mass_ratio(tc.values(), config.checks.mass_tolerance)
            base = model
            mass_flags = []
            correction = None
            if mass_flagged:
                mass_flags.append(
                    f"{key}: stated mass {subject.mass_kg:.2f} kg disagrees with the plates (implied "
                    f"{ratio * subject.mass_kg:.2f} kg, ratio {ratio:.3f} over {n_ratio} trial(s))"
                    + ("; segment masses scaled to the plate-implied mass" if config.correct_mass else "")
                )
                say(mass_flags[-1])
                if config.correct_mass:
                    base = scale_mass(model, ratio)
                    correction = {"ratio": ratio, "implied_mass_kg": ratio * subject.mass_kg,
                                  "corrected_mass_kg": base.mass, "trials": n_ratio}
            # 2. segment parameters
            t0 = time.perf_counter()
            fit = None
            fitted = base
            if config.fit_bsp:
                fit = bsp.fit_subject(base, aligned, config.bsp, subject=key, stated_mass_kg=base.mass)
                fitted = fit.model
                for flag in fit.flags:
                    say(f"{key}: {flag}")
                subject_attrs[key] = {"bsp_fit_json": _bsp_json(fit)}
            stage["bsp"] += time.perf_counter() - t0
            masses = np.asarray(fitted.mj_model.body_mass) if fit is None else fit.mass
            names = fit.body_names if fit is not None else fitted.body_names
            out["subjects"][key] = {
                "mass_kg": float(subject.mass_kg),
                "model_mass_kg": float(np.sum(masses)),
                "segment_masses_kg": {n: float(m) for n, m in zip(names, masses) if m > 0},
                "mass_ratio_plates_over_stated": ratio,
                "mass_flagged": mass_flagged,
                "mass_correction": correction,
                "flags": mass_flags + (list(fit.flags) if fit is not None else []),
            }
            if fit is not None:
                # Eq. 4's own check: the measured (aligned) contact, every valid frame, the
                # subject's averaged segments against the model's
                # (the model's side is the per-trial fit's ``before_all``, on the same frames)
                res = {}
                before = {tf.name: tf.before_all for tf in fit.trials}
                for t in aligned:
                    every = bsp.trial_frames(t, bsp.valid_frames(t, config.bsp.edge_frames))
                    b = before.get(t.name) or bsp.residual_stats(base, bsp.root_residuals(base, every))
                    a = bsp.residual_stats(fitted, bsp.root_residuals(fitted, every))
                    res[t.name] = {"force_pct_bw_before": b.force_rms_pct_bw, "force_pct_bw_after": a.force_rms_pct_bw,
                                   "moment_n_m_before": b.moment_rms_n_m, "moment_n_m_after": a.moment_rms_n_m,
                                   "frames": b.frames}
                    say(f"{t.name}: Eq. 4 root residual (measured contact) {b.force_rms_pct_bw:.2f} -> "
                        f"{a.force_rms_pct_bw:.2f} % BW, moment {b.moment_rms_n_m:.1f} -> {a.moment_rms_n_m:.1f} N m")
                out["subjects"][key]["bsp_root_residual"] = res
            # 3. reconciliation with the fitted parameters
            t0 = time.perf_counter()
            for t_raw, t in zip(trials, aligned):
                before = reconcile.reconcile_trial(model, t_raw, config.reconcile)
                rec = reconcile.reconcile_trial(fitted, t, config.reconcile)
                sb, sa = before.stats, rec.stats
                c = tc[t.name]
                entry = {
                    "root_residual_force_pct_bw_before": sb.root_force_rms_pct_bw_before,
                    "root_residual_force_pct_bw_after": sa.root_force_rms_pct_bw_after,
                    "root_residual_force_n_before": sb.root_force_rms_n_before,
                    "root_residual_force_n_after": sa.root_force_rms_n_after,
                    "root_residual_moment_n_m_before": sb.root_moment_rms_n_m_before,
                    "root_residual_moment_n_m_after": sa.root_moment_rms_n_m_after,
                    "root_residual_moment_pct_bw_m_before": 100 * sb.root_moment_rms_n_m_before / sb.body_weight_n,
                    "root_residual_moment_pct_bw_m_after": 100 * sa.root_moment_rms_n_m_after / sa.body_weight_n,
                    "body_weight_n_before": sb.body_weight_n,
                    "body_weight_n_after": sa.body_weight_n,
                    "root_residual_force_pct_bw_aligned_fitted": sa.root_force_rms_pct_bw_before,
                    "force_change_pct_bw": sa.force_change_rms_pct_bw,
                    "time_offset_ms": 1000.0 * c.alignment.offset_s,
                    "plate_disagreement_pct_bw_before": c.alignment.rms_before_pct_bw,
                    "plate_disagreement_pct_bw_after": c.alignment.rms_after_pct_bw,
                    "mass_ratio_plates_over_stated": c.mass.ratio,
                    "mass_flagged": bool(c.mass.flagged),
                    "unmeasured_support_frames": [int(v) for v in c.unmeasured_support.sum(0)],
                    "frames_reconciled": sa.frames_reconciled,
                    "solver_failures": sa.solver_failures,
                }
                out["trials"][t.name] = entry
                d = rec.derived_arrays()
                d["chi_aligned"] = t.chi
                d["measured_checked"] = t.measured
                # which off-plate frames only the 0.3 BW deficit test found (the reports say why)
                d["unmeasured_support_by_deficit"] = c.support.by_deficit & ~c.support.by_kinematics
                d["off_plate_support"] = c.support.unmeasured_support
                derived[t.name] = d
                say(
                    f"{t.name}: root residual {entry['root_residual_force_pct_bw_before']:.2f} -> "
                    f"{entry['root_residual_force_pct_bw_after']:.3f} % BW, moment "
                    f"{entry['root_residual_moment_n_m_before']:.1f} -> {entry['root_residual_moment_n_m_after']:.1f} N m, "
                    f"force change {entry['force_change_pct_bw']:.2f} % BW"
                )
            stage["reconcile"] += time.perf_counter() - t0

        for key in db.subject_keys():
            if journal is not None and key in journal:
                unit = journal.get(key)
                out["subjects"][key] = unit["subject"]
                for part in ("trials", "skipped"):
                    out[part].update(unit[part])
                derived.update(unit["derived"])
                if unit["attrs"] is not None:
                    subject_attrs[key] = unit["attrs"]
                say(f"{key}: resumed: preprocessed before the interruption")
                continue
            seen = {k: set(v) for k, v in (("trials", out["trials"]), ("skipped", out["skipped"]), ("derived", derived))}
            one_subject(key)
            if journal is not None:
                journal.save(key, {
                    "subject": out["subjects"].get(key), "attrs": subject_attrs.get(key),
                    "trials": {n: v for n, v in out["trials"].items() if n not in seen["trials"]},
                    "skipped": {n: v for n, v in out["skipped"].items() if n not in seen["skipped"]},
                    "derived": {n: v for n, v in derived.items() if n not in seen["derived"]},
                })
    total = time.perf_counter() - t_start
    out["timing_s"] = {"total": total, "compile": compiled["s"], "run": total - compiled["s"],
                       **{f"stage_{k}": v for k, v in stage.items()}}
    say("timing: " + ", ".join(f"{k} {v:.1f} s" for k, v in out["timing_s"].items()))
    if write:
        for key, sub in out["subjects"].items():
            part = {"subject": sub, "trials": {n: e for n, e in out["trials"].items() if n.startswith(key + "/")},
                    "skipped": {n: e for n, e in out["skipped"].items() if n.startswith(key + "/")},
                    "timing_s": out["timing_s"]}
            subject_attrs.setdefault(key, {})["preprocess_summary_json"] = json.dumps(part)
        update_database(path, derived=derived, subject_attrs=subject_attrs)
        journal.finish()
    return out


__all__ = [
    "PreprocessConfig",
    "aligned_trial",
    "compile_timer",
    "preprocess_database",
    "scale_mass",
    "stored_summary",
    "subject_mass_ratio",
]
