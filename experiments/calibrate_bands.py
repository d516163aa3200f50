"""Fit the calibration factors of ddid's posterior bands on leave-subject-out dev results.

    python experiments/calibrate_bands.py --db DB.h5 [--json experiments/results/band_calibration.json]
        [--write-package] [--trials T1,T2]

The solve's standard deviations are the Laplace approximation of its MAP objective
(:mod:`ddid_jax.solver.uncertainty`); the objective's weights fix their scale only up to the
paper's unstated noise levels. This script solves every trial of ``--db`` with ``ddid`` under
the leave-subject-out protocol (the prior never sees the trial's subject), divides each error
against the plates (and against the reference torques) by its *uncalibrated* standard deviation,
and fits one factor per kind (:data:`ddid_jax.solver.uncertainty.BAND_KINDS`): the factor whose
68 % and 95 % intervals come closest to their nominal coverage on walking and on running (the
smallest worst deviation over the four), by a search over factors. The foot-frames counted are
those of :func:`ddid_jax.evaluation.metrics.band_coverage`.

Reported per category: the coverage with the fitted factors (in-sample), and, for honesty about
the fit, the coverage where each trial's factors were fitted without its own subject
(``cross_validated``). ``--write-package`` stores the factors in
``ddid_jax/data/band_calibration.json``, where the solver reads them.
"""

from __future__ import annotations

import argparse
import datetime
import sys
from pathlib import Path

import numpy as np

import ddid_jax

ddid_jax.configure()

from ddid_jax.evaluation.metrics import COVERAGE_LEVELS, band_errors, body_weight  # noqa: E402
from ddid_jax.evaluation.protocols import Evaluation, write_json_atomic, write_text_atomic  # noqa: E402
from ddid_jax.solver.uncertainty import BAND_KINDS, CALIBRATION_FILE, CHI_KINDS  # noqa: E402

FIT_CATEGORIES = ("walk", "run")
"""The categories the factors are fitted on (the issue's calibration bar)."""

FACTORS = np.geomspace(0.1, 1000.0, 2001)
"""The factors searched (ratio 1.0046 between neighbours)."""


def normalised_errors(out, factors: dict[str, float]) -> dict[str, np.ndarray]:
    """``|estimate - truth| / uncalibrated std`` of one solved trial, per kind, over the values
    that :func:`band_coverage` counts (:func:`band_errors`, the one definition)."""
    est, truth = out.estimate, out.truth
    chi_raw = est.chi_std / np.asarray([factors[k] for k in CHI_KINDS])
    tau_raw = est.tau_std / factors["torque"]
    errs = band_errors(est.chi, chi_raw, truth.chi, truth.mask, np.asarray(out.contact, bool),
                       body_weight(out.record["mass_kg"], 9.80665), tau_est=est.tau, tau_std=tau_raw, tau_gt=truth.tau)
    with np.errstate(divide="ignore", invalid="ignore"):
        return {kind: err / sd for kind, (err, sd) in errs.items()}


def coverage(r: np.ndarray, c: float) -> dict[str, float]:
    a = np.abs(r)
    return {k: float(np.mean(a <= z * c)) if a.size else float("nan") for k, z in COVERAGE_LEVELS.items()}


def fit_factor(groups: list[np.ndarray]) -> float:
    """The factor of :data:`FACTORS` with the smallest worst deviation from nominal over the
    groups (categories) and both levels."""
    nominal = {"coverage_68": 0.6827, "coverage_95": 0.95}
    best, best_dev = 1.0, np.inf
    sorted_groups = [np.sort(np.abs(g)) for g in groups if g.size]
    for c in FACTORS:
        dev = 0.0
        for a in sorted_groups:
            for k, z in COVERAGE_LEVELS.items():
                frac = np.searchsorted(a, z * c, side="right") / a.size
                dev = max(dev, abs(frac - nominal[k]))
        if dev < best_dev:
            best, best_dev = float(c), dev
    return best


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--db", type=Path, required=True, help="preprocessed development database")
    p.add_argument("--json", type=Path, default=Path("experiments/results/band_calibration.json"))
    p.add_argument("--trials", default=None, help="comma-separated trials (default: every trial)")
    p.add_argument("--write-package", action="store_true", help=f"store the factors in {CALIBRATION_FILE}")
    a = p.parse_args(argv)

    per: dict[str, dict] = {}
    with Evaluation(a.db, "leave-subject-out") as ev:
        names = ev.test_trials(a.trials.split(",") if a.trials else None)
        for i, name in enumerate(names):
            out = ev.run(name, "ddid")
            if out.estimate is None or out.truth is None or out.estimate.chi_std is None:
                print(f"[{i + 1}/{len(names)}] {name}: not solved or not scored ({out.record.get('error')})", flush=True)
                continue
            used = out.estimate.stats.get("band_calibration") or {k: 1.0 for k in BAND_KINDS}
            per[name] = {"category": out.record["category"], "subject": out.record["subject"],
                         "errors": normalised_errors(out, used)}
            print(f"[{i + 1}/{len(names)}] {name} ({out.record['category']}): solved", flush=True)

    def fit(keep) -> dict[str, float]:
        return {kind: fit_factor([np.concatenate([v["errors"][kind] for v in per.values()
                                                  if v["category"] == cat and keep(v)] or [np.zeros(0)])
                                  for cat in FIT_CATEGORIES])
                for kind in BAND_KINDS}

    factors = fit(lambda v: True)
    categories = sorted({v["category"] for v in per.values()})
    in_sample, cross = {}, {}
    cv_errors: dict[str, dict[str, list]] = {c: {k: [] for k in BAND_KINDS} for c in categories}
    for subject in sorted({v["subject"] for v in per.values()}):
        f_cv = fit(lambda v, s=subject: v["subject"] != s)
        for v in per.values():
            if v["subject"] == subject:
                for kind in BAND_KINDS:
                    cv_errors[v["category"]][kind].append(v["errors"][kind] / f_cv[kind])
    for cat in categories:
        in_sample[cat] = {kind: {**coverage(np.concatenate([v["errors"][kind] for v in per.values() if v["category"] == cat]),
                                            factors[kind]),
                                 "values": int(sum(v["errors"][kind].size for v in per.values() if v["category"] == cat))}
                          for kind in BAND_KINDS}
        cross[cat] = {kind: coverage(np.concatenate(cv_errors[cat][kind]), 1.0) for kind in BAND_KINDS}

    result = {
        "command": "python experiments/calibrate_bands.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "date": datetime.date.today().isoformat(),
        "protocol": "leave-subject-out",
        "fit_categories": list(FIT_CATEGORIES),
        "trials": {k: v["category"] for k, v in per.items()},
        "factors": factors,
        "coverage_in_sample": in_sample,
        "coverage_cross_validated": cross,
    }
    write_json_atomic(a.json, result)
    lines = [f"# ddid's posterior bands: calibration ({result['date']})", "", f"`{result['command']}`", "",
             "Factors (uncalibrated Laplace standard deviation x factor), fitted on "
             + ", ".join(FIT_CATEGORIES) + " under leave-subject-out:", "",
             "| kind | factor |", "|---|---|"]
    lines += [f"| {k} | {factors[k]:.3g} |" for k in BAND_KINDS]
    for title, table in (("in sample", in_sample), ("cross-validated (factors fitted without the trial's subject)", cross)):
        lines += ["", f"Coverage, {title}: 68 % / 95 % intervals, per category", "",
                  "| category | " + " | ".join(BAND_KINDS) + " |", "|---" * (len(BAND_KINDS) + 1) + "|"]
        for cat in categories:
            cells = [f"{100 * table[cat][k]['coverage_68']:.1f} / {100 * table[cat][k]['coverage_95']:.1f}" for k in BAND_KINDS]
            lines.append(f"| {cat} | " + " | ".join(cells) + " |")
    write_text_atomic(a.json.with_suffix(".md"), "\n".join(lines) + "\n")
    print("\n".join(lines))
    if a.write_package:
        write_json_atomic(CALIBRATION_FILE, {
            "factors": factors,
            "fitted_by": result["command"], "date": result["date"], "protocol": result["protocol"],
            "fit_categories": list(FIT_CATEGORIES), "trials": sorted(per),
            "note": "multiplies the Laplace standard deviations of ddid_jax.solver.uncertainty; see "
                    "experiments/results/band_calibration.md for the coverage these factors give",
        })
        print(f"wrote {CALIBRATION_FILE}")
    print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
