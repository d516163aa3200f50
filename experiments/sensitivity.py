"""Sensitivities of edited motions to their physics (issue 13, beyond the paper), checked against
finite differences of re-solves.

    python experiments/sensitivity.py --db dev.h5 [--trial T] [--cases C1,C2] [--results-dir experiments/results]

Cases (``--cases``): ``heavy_foot`` (10 kg at ``calcn_r``: the peak right hip flexion torque and
the mean vertical GRF per kg of the load), ``mu0.2`` (friction 0.2: each foot's peak required
friction ratio per unit of mu), ``moon`` (gravity 1.62 m/s^2: the mean vertical GRF per m/s^2 of
the gravity's vertical component). For each: the edit (``ddid edit``'s solver), then its
solution re-solved tightly (:func:`ddid_jax.edit.editor.solve_window`, ``outer`` iterations, energy
tolerance 1e-10), the implicit sensitivity there
(:func:`ddid_jax.edit.sensitivity.window_sensitivity`) and the central difference of the
same scalar between two re-solves (the editor's own solver, from that solution) at the
parameter plus and minus ``delta``. Writes ``sensitivity.json`` and ``sensitivity.md`` (one row per
case and scalar: implicit, finite difference, their relative difference, seconds).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import ddid_jax

TRIAL = "OpenSimGait2354_Walk/subject01/walk1"
CASES = ("heavy_foot", "mu0.2", "moon")


def case_setup(name: str):
    """``(edit, [(label, scalar, parameter field, index, delta)])`` of a case."""
    from ddid_jax.edit import sensitivity as se
    from ddid_jax.edit.editor import AddedMass, Edit

    if name == "heavy_foot":
        return Edit(added_mass=(AddedMass("calcn_r", 10.0),)), [
            ("peak right hip flexion torque (N m) per kg", se.peak_torque("hip_flexion_r"), "added_kg", 0, 0.5),
            ("mean vertical GRF (N) per kg", se.mean_vertical_grf(), "added_kg", 0, 0.5),
        ]
    if name == "mu0.2":
        return Edit(mu=0.2), [
            ("peak friction ratio, right foot, per unit mu", se.peak_friction_ratio(0), "mu", None, 0.01),
            ("peak friction ratio, left foot, per unit mu", se.peak_friction_ratio(1), "mu", None, 0.01),
        ]
    if name == "moon":
        return Edit(gravity=(0.0, -1.62, 0.0)), [
            ("mean vertical GRF (N) per m/s^2 of gravity's vertical component", se.mean_vertical_grf(), "gravity", 1, 0.05),
        ]
    raise SystemExit(f"unknown case {name!r}; choose from {', '.join(CASES)}")


def _shift(params, field: str, index, delta: float):
    import jax.numpy as jnp

    x = getattr(params, field)
    x = x + delta if index is None else x.at[index].add(delta)
    return params._replace(**{field: jnp.asarray(x)})


def _pick(grad, field: str, index) -> float:
    x = np.asarray(getattr(grad, field))
    return float(x if index is None else x[index])


def run_case(db: str, trial: str, name: str, outer: int) -> list[dict]:
    import jax.numpy as jnp

    from ddid_jax.edit import editor as ed
    from ddid_jax.edit import sensitivity as se
    from ddid_jax.edit.run import edit_trial

    edit, scalars = case_setup(name)
    t0 = time.perf_counter()
    result = edit_trial(db, trial, edit)
    if len(result.windows) != 1:
        raise SystemExit(f"{trial}: {len(result.windows)} windows; the check takes a one-window trial (<= 200 frames)")
    win = result.windows[0]
    data = win.data
    scales = ed.trust_scales(data.model, win.y.shape[1], ed.EditConfig())
    key = ed.Edit(mu=float(edit.mu), added_mass=tuple(ed.AddedMass(a.body, float(a.kg)) for a in edit.added_mass))
    p0 = se.edit_parameters(key, data.model)

    def resolve(params, y_start):
        d = se.with_parameters(data, key, params)
        y, _, st = ed.solve_window(y_start, d, outer=outer, prox_scale=scales, tol=1e-10)
        return y, d, st

    y0, d0, st0 = resolve(p0, win.y)
    t_edit = time.perf_counter() - t0
    rows = []
    for label, scalar, field, index, delta in scalars:
        t1 = time.perf_counter()
        s = se.window_sensitivity(y0, d0, key, scalar, refine_steps=2)
        t_sens = time.perf_counter() - t1
        vals = []
        for sign in (1.0, -1.0):
            y, d, _ = resolve(_shift(p0, field, index, sign * delta), y0)
            vals.append(float(se.scalar_at(jnp.asarray(y), d, scalar)))
        fd = (vals[0] - vals[1]) / (2.0 * delta)
        implicit = _pick(s.gradient, field, index)
        rel = abs(implicit - fd) / max(abs(fd), 1e-12)
        rows.append({"trial": trial, "case": name, "scalar": label, "value": s.value, "implicit": implicit,
                     "finite_difference": fd, "delta": delta, "relative_difference": rel,
                     "hessian_solve": s.solve, "refine": s.refine, "sensitivity_s": t_sens, "edit_and_resolve_s": t_edit,
                     "base_outer_iterations": len(st0["outer"])})
        print(f"  {label}: implicit {implicit:.5g}, finite difference {fd:.5g} ({100 * rel:.2f} %), {t_sens:.0f} s", flush=True)
    return rows


def write_markdown(path: Path, rows: list[dict]) -> None:
    lines = ["# Sensitivities of edits (issue 13)", "",
             "Written by `python experiments/sensitivity.py`. Implicit: "
             "`ddid_jax.edit.sensitivity.window_sensitivity` at the tightly re-solved edit; finite difference: "
             "the central difference of the scalar between two re-solves (the editor's solver) at the parameter "
             "plus and minus delta.", "",
             "| trial | case | scalar | value | implicit | finite difference | delta | rel. diff. % | MINRES iterations | s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['trial']} | {r['case']} | {r['scalar']} | {r['value']:.4g} | {r['implicit']:.5g} | "
                     f"{r['finite_difference']:.5g} | {r['delta']:g} | {100 * r['relative_difference']:.2f} | "
                     f"{r['hessian_solve']['iterations']} | {r['sensitivity_s']:.0f} |")
    path.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--db", required=True, help="preprocessed database of the dev data")
    p.add_argument("--trial", default=TRIAL)
    p.add_argument("--cases", help=f"comma-separated cases (default: {','.join(CASES)})")
    p.add_argument("--outer", type=int, default=40, help="outer iterations of each re-solve")
    p.add_argument("--results-dir", default="experiments/results")
    a = p.parse_args(argv)
    ddid_jax.configure()
    cases = a.cases.split(",") if a.cases else list(CASES)
    for c in cases:
        case_setup(c)
    out = Path(a.results_dir)
    out.mkdir(parents=True, exist_ok=True)
    from ddid_jax.evaluation.protocols import write_json_atomic

    rows: list[dict] = []
    for c in cases:
        print(f"{a.trial}: {c} ...", flush=True)
        rows += run_case(a.db, a.trial, c, a.outer)
        write_json_atomic(out / "sensitivity.json", {"command": "python " + " ".join([sys.argv[0]] + (argv or sys.argv[1:])),
                                                     "results": rows})
        write_markdown(out / "sensitivity.md", rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
