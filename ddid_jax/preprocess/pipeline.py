"""``ddid preprocess``: the paper's Section 4 pipeline over a motion database.

Per subject, in order (each stage is a module of :mod:`ddid_jax.preprocess`):

1. :mod:`~ddid_jax.preprocess.checks` — per trial: the kinematics-to-plate time offset, the
   stated mass against the plates, frames with a loaded foot off the plates; the measured
   contact is re-sampled at the estimated offset (``chi_aligned``) and the unmeasured support is
   removed from the trial's ``measured`` mask.
2. :mod:`~ddid_jax.preprocess.bsp` — Eq. 4: segment masses, centres of mass and inertias from K
   equally spaced frames of each aligned trial, averaged over the subject's trials.
3. :mod:`~ddid_jax.preprocess.reconcile` — Eq. 5 with the fitted segment parameters: per frame,
   the contact closest to the measured one that makes the root force rows of Eq. 3 hold; the
   joint torques with that contact are the ground truth that the prior learns from.

Everything is written back atomically: per trial ``derived/chi_aligned``, ``chi_reconciled``,
``tau``, ``reconciled``, ``unmeasured_support`` and ``measured_checked``; per subject the fitted
segment parameters as attribute ``bsp_fit_json``. The raw measured ``chi`` stays as it was.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Callable

import numpy as np

from ddid_jax.io.database import MotionDatabase, TrialRecord, update_database
from ddid_jax.model.build import BodyModel
from ddid_jax.preprocess import bsp, checks, reconcile


@dataclasses.dataclass(frozen=True)
class PreprocessConfig:
    """Stage configurations (each stage's own defaults are the paper's numbers)."""

    bsp: bsp.BSPConfig = dataclasses.field(default_factory=bsp.BSPConfig)
    reconcile: reconcile.ReconcileConfig = reconcile.CONSISTENT
    align: bool = True
    fit_bsp: bool = True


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
) -> dict:
    """Run the pipeline on every subject of the database; returns the DESIGN.md summary dict."""
    say = on_event or (lambda msg: None)
    out: dict = {"subjects": {}, "trials": {}, "timing_s": {}}
    derived: dict[str, dict[str, np.ndarray]] = {}
    subject_attrs: dict[str, dict] = {}
    t_start = time.perf_counter()
    with MotionDatabase(path) as db:
        for key in db.subject_keys():
            subject = db.subject(key)
            model: BodyModel = subject.body_model()
            trials = db.trials(subject=key)
            # 1. checks and alignment
            tc = {t.name: checks.check_trial(model, t, mass_kg=subject.mass_kg) for t in trials}
            aligned = [aligned_trial(t, tc[t.name]) if config.align else t for t in trials]
            for t in trials:
                c = tc[t.name]
                say(
                    f"{t.name}: offset {1000 * c.alignment.offset_s:+.1f} ms, mass ratio "
                    f"{c.mass.ratio:.3f}{' (flagged)' if c.mass.flagged else ''}, "
                    f"unmeasured support {int(c.unmeasured_support.sum())} foot-frames"
                )
            # 2. segment parameters
            fit = None
            fitted = model
            if config.fit_bsp:
                fit = bsp.fit_subject(model, aligned, config.bsp, subject=key, stated_mass_kg=subject.mass_kg)
                fitted = fit.model
                for flag in fit.flags:
                    say(f"{key}: {flag}")
                subject_attrs[key] = {"bsp_fit_json": _bsp_json(fit)}
            masses = np.asarray(fitted.mj_model.body_mass) if fit is None else fit.mass
            names = fit.body_names if fit is not None else fitted.body_names
            out["subjects"][key] = {
                "mass_kg": float(subject.mass_kg),
                "model_mass_kg": float(np.sum(masses)),
                "segment_masses_kg": {n: float(m) for n, m in zip(names, masses) if m > 0},
                "flags": list(fit.flags) if fit is not None else [],
            }
            # 3. reconciliation with the fitted parameters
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
                derived[t.name] = d
                say(
                    f"{t.name}: root residual {entry['root_residual_force_pct_bw_before']:.2f} -> "
                    f"{entry['root_residual_force_pct_bw_after']:.3f} % BW, moment "
                    f"{entry['root_residual_moment_n_m_before']:.1f} -> {entry['root_residual_moment_n_m_after']:.1f} N m, "
                    f"force change {entry['force_change_pct_bw']:.2f} % BW"
                )
    out["timing_s"]["total"] = time.perf_counter() - t_start
    if write:
        update_database(path, derived=derived, subject_attrs=subject_attrs)
    return out


__all__ = ["PreprocessConfig", "aligned_trial", "preprocess_database"]
