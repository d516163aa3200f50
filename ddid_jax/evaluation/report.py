"""The ``--report DIR`` of ``ddid evaluate``: a Fig. 7-style figure per trial and ``report.md``.

Per trial (:func:`trial_figure`): right and left knee torque, vertical force and the two floor
coordinates of the centre of pressure over time, the measured ground truth (black) against every
method, with a shaded 95 % interval for a method with posterior bands (``ddid``); grey bands mark the foot-frames that are not scored (off the plates, unmeasured
support). The COP is drawn only where the foot carries more than 5 % of body weight (the
``cop_err_cm`` rule; an unloaded foot has no COP). ``report.md`` (:func:`write_markdown`) holds
the tables: methods x metrics overall, per category group, per category, and per trial.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ddid_jax.evaluation.metrics import COP_MIN_LOAD_BW, COVERAGE_LEVELS, MEDIAN_KEYS, METRIC_KEYS
from ddid_jax.constants import STANDARD_GRAVITY
from ddid_jax.kinematics import true_runs

__all__ = ["figure_name", "trial_figure", "write_markdown"]

GRAVITY = STANDARD_GRAVITY
#: Short column titles of the markdown tables (metric key -> title with unit).
TITLES = {
    "grf_err_n_per_kg": "GRF err (N/kg)",
    "vgrf_rmse_pct_bw": "vGRF RMSE (%BW)",
    "cop_err_cm": "COP err (cm)",
    "free_moment_rmse_n_m_per_kg": "free moment (N m/kg)",
    "tau_rmse_n_m_per_kg": "tau RMSE (N m/kg)",
    "tau_hka_rmse_n_m_per_kg": "tau hip/knee/ankle (N m/kg)",
    "root_residual_pct_bw": "root residual (%BW)",
    "friction_violation_frac": "friction viol.",
    "seconds_per_frame": "s/frame",
}
TITLES.update({f"{k}_median": f"{TITLES[k]}, median" for k in list(TITLES) if f"{k}_median" in MEDIAN_KEYS})
TITLES.update({f"{k}_all_frames": f"{TITLES[k]}, all frames" for k in list(TITLES) if "_median" not in k})


def figure_name(trial: str) -> str:
    """File name of a trial's figure (``DATASET__SUBJECT__TRIAL.png``)."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", trial.replace("/", "__")) + ".png"


def _knee_columns(names: Sequence[str]) -> tuple[int | None, int | None]:
    def find(side):
        hits = [j for j, n in enumerate(names) if "knee" in n and n.endswith(f"_{side}") and "beta" not in n]
        return hits[0] if hits else None

    return find("r"), find("l")


def trial_figure(outcomes: Sequence[Any], path: str | Path) -> Path | None:
    """Fig. 7-style comparison of one trial (all methods); returns the path, None without data.

    ``outcomes``: :class:`~ddid_jax.evaluation.protocols.TrialOutcome` of one trial, one per
    method; failed ones are listed in the title and left out of the curves. A trial without
    force plates (``truth`` None) is drawn without ground truth and said so in the title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [o for o in outcomes if o.estimate is not None]
    failed = [o.method for o in outcomes if o.estimate is None]
    if not ok:
        return None
    first = ok[0]
    truth, t = first.truth, first.time
    mass = float(first.record["mass_kg"])
    names = list(first.record.get("tau_rmse_per_joint") or first.estimate.coordinate_names)
    knees = _knee_columns(names)
    load = COP_MIN_LOAD_BW * mass * GRAVITY
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]

    rows = ("knee torque (N m/kg)", "vertical GRF (N/kg)", "COP x, fore-aft (m)", "COP z, lateral (m)")
    fig, axes = plt.subplots(len(rows), 2, figsize=(12, 11), sharex=True, squeeze=False)
    for k, side in enumerate(("right", "left")):
        series_gt = [None] * len(rows) if truth is None else [
            truth.tau[:, knees[k]] / mass if knees[k] is not None else None,
            truth.chi[:, k, 1] / mass,
            np.where(truth.chi[:, k, 1] > load, truth.chi[:, k, 3], np.nan),
            np.where(truth.chi[:, k, 1] > load, truth.chi[:, k, 4], np.nan),
        ]
        for r, ax in enumerate(axes[:, k]):
            for a, b in (true_runs(~truth.mask[:, k]) if truth is not None else ()):
                ax.axvspan(t[a], t[min(b, len(t) - 1)], color="0.9", lw=0)
            if series_gt[r] is not None:
                ax.plot(t, series_gt[r], color="k", lw=2.2, label="measured (ground truth)")
            for i, o in enumerate(ok):
                e = o.estimate
                fy = e.chi[:, k, 1]
                est = [
                    e.tau[:, knees[k]] / mass if knees[k] is not None else None,
                    fy / mass,
                    np.where(fy > load, e.chi[:, k, 3], np.nan),
                    np.where(fy > load, e.chi[:, k, 4], np.nan),
                ][r]
                if est is not None:
                    ax.plot(t, est, color=colors[i % len(colors)], lw=1.3, label=o.method)
                    sd = _band_std(e, r, k, knees[k], mass)
                    if sd is not None:  # the posterior's 95 % interval (ddid_jax.solver.uncertainty)
                        z = COVERAGE_LEVELS["coverage_95"]
                        ax.fill_between(t, est - z * sd, est + z * sd, color=colors[i % len(colors)], alpha=0.2, lw=0)
            ax.grid(alpha=0.3)
            if k == 0:
                ax.set_ylabel(rows[r])
            if r == 0:
                knee = names[knees[k]] if knees[k] is not None else "no knee coordinate"
                ax.set_title(f"{side} foot ({knee})")
        axes[-1, k].set_xlabel("time (s)")
    handles, labels = axes[1, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", ncol=min(len(labels), 6), bbox_to_anchor=(0.5, 0.955), frameon=False)
    title = f"{first.trial} ({first.record['category']}); " + (
        "grey: not scored" if truth is not None else "no force plates: no ground truth, not scored")
    if failed:
        title += f"; failed: {', '.join(failed)}"
    fig.suptitle(title, y=0.985)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _band_std(e: Any, row: int, foot: int, knee: int | None, mass: float) -> np.ndarray | None:
    """The standard deviation of figure row ``row`` of an estimate with bands, in the row's units
    (None without bands)."""
    if e.chi_std is None:
        return None
    if row == 0:
        return None if knee is None or e.tau_std is None else np.asarray(e.tau_std)[:, knee] / mass
    return np.asarray(e.chi_std)[:, foot, (1, 3, 4)[row - 1]] / (mass if row == 1 else 1.0)


# ------------------------------------------------------------------------------------------------
# Markdown
# ------------------------------------------------------------------------------------------------
def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "–"
    if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
        return str(v)
    a = abs(float(v))
    return f"{v:.3g}" if a < 100 else f"{v:.1f}"


def _table(rows: list[tuple[str, dict]], first: str, keys: Sequence[str] = METRIC_KEYS, extra=("trials",)) -> list[str]:
    head = [first, *[TITLES.get(k, k) for k in keys], *extra]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label, d in rows:
        out.append("| " + " | ".join([label, *[_fmt(d.get(k)) for k in keys], *[_fmt(d.get(k)) for k in extra]]) + " |")
    return out


def write_markdown(result: dict, folder: str | Path) -> Path:
    """``folder/report.md`` from an :func:`~ddid_jax.evaluation.protocols.evaluate` dict."""
    folder = Path(folder)
    methods = result["methods"]
    lines = [
        f"# Evaluation: {result['protocol']}",
        "",
        *([f"Command: `{result['command']}`", ""] if result.get("command") else []),
        f"- database: `{result['db']}`" + (f", test database: `{result['test_db']}`" if result.get("test_db") else ""),
        f"- contact labels: {result['labels']}; scores against the measured plates (DESIGN.md)",
        f"- trials: {len(result['trials'])}" + ("" if result.get("complete") else " (partial: the run has not finished)"),
        "",
        "## Overall (mean over trials)",
        "",
        *([f"Every method is averaged over the {len(result['common_trials'])} trial(s) that all of them solved.", ""]
          if result.get("common_trials") is not None and len(methods) > 1 else []),
        *_table([(m, d.get("overall", {})) for m, d in methods.items()], "method", extra=("root_residual_support_pct_bw", "trials", "failed", "not_scored", "compile_s", "solve_s")),
        "",
        "Medians over each trial's scored frames (mean over trials), beside the means above:",
        "",
        *_table([(m, d.get("overall", {})) for m, d in methods.items()], "method", MEDIAN_KEYS),
        "",
    ]
    if "ddid" in methods and "ko-badler" in methods:
        lines.append("ddid / ko-badler, `grf_err_n_per_kg`:")
        lines.append("")
        for group in ("overall", "walk+run"):
            a = methods["ddid"].get(group, {}).get("grf_err_n_per_kg")
            b = methods["ko-badler"].get(group, {}).get("grf_err_n_per_kg")
            if a is not None and b:
                lines.append(f"- {group}: {a / b:.2f}")
        lines.append("")
    for group in ("walk+run",):
        if any(d.get(group, {}).get("trials") for d in methods.values()):
            lines += [f"## {group}", "", *_table([(m, d.get(group, {})) for m, d in methods.items()], "method"), ""]
    cats = sorted({c for d in methods.values() for c in d.get("per_category", {})})
    for c in cats:
        lines += [f"## Category {c}", "", *_table([(m, d["per_category"].get(c, {})) for m, d in methods.items()], "method"), ""]
    lines += ["## Frames left out of scoring", ""]
    from ddid_jax.evaluation.protocols import EXCLUSION_REASONS

    for trial in result["trials"]:
        rec = next((d["per_trial"][trial] for d in methods.values()
                    if trial in d.get("per_trial", {}) and "excluded_frames" in d["per_trial"][trial]), None)
        if rec is not None:
            ex = rec.get("excluded_frames") or {}
            why = "; ".join(f"{v['frames']} {EXCLUSION_REASONS.get(k, k)} (frames {v['ranges']})" for k, v in ex.items())
            lines.append(f"- {trial}: {rec.get('scored_frames')} of {rec.get('frames')} frames scored; "
                         + (f"left out: {why}" if why else "none left out"))
    lines += ["", "## All frames (sensitivity: every measured frame scored, none left out for off-plate support)", ""]
    lines += _table([(m, d.get("overall", {})) for m, d in methods.items()], "method",
                    [f"{k}_all_frames" for k in METRIC_KEYS if k != "seconds_per_frame"])
    lines += ["", "## Per trial", ""]
    head = ["trial", "method", *[TITLES[k] for k in METRIC_KEYS], "compile_s", "stage-1 failed"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for trial in result["trials"]:
        for m, d in methods.items():
            r = d.get("per_trial", {}).get(trial)
            if r is None:
                continue
            if "error" in r:
                lines.append(f"| {trial} | {m} | failed: {r['error']} |" + " |" * (len(head) - 3))
                continue
            if not r.get("scored", True):
                lines.append(f"| {trial} | {m} | not scored: {r.get('not_scored_reason')} |" + " |" * (len(head) - 3))
                continue
            lines.append(
                "| " + " | ".join([trial, m, *[_fmt(r.get(k)) for k in METRIC_KEYS], _fmt(r.get("compile_s")),
                                    _fmt(r.get("stage1_failed_frames"))]) + " |"
            )
    lines += ["", "## Figures", ""]
    for trial in result["trials"]:
        fig = folder / figure_name(trial)
        if fig.exists():
            lines.append(f"![{trial}]({fig.name})")
            lines.append("")
    path = folder / "report.md"
    tmp = path.with_name(".report.md.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(path)
    return path
