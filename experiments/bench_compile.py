"""Benchmark (not a test): one compilation per model topology.

    python experiments/bench_compile.py --db DB.h5 [--json OUT.json] [--frames 200]

In one cold process (no persistent compilation cache), times the first data-driven solve
(:func:`ddid_jax.solver.solve.solve_clip`, ``method="ddid"``) of a clip of OpenCap subject 5,
then of OpenCap subject 6 (another subject scaled from the same base model), then of subject 5
with a 10 kg load at ``calcn_r`` (:meth:`~ddid_jax.model.build.BodyModel.with_added_mass`).
All three use one prior (the database without the OpenCap subjects) and clips of one length.

For each: ``compile_s``, the compile time JAX itself reports during that first call, and
``first_call_s`` / ``steady_s`` (the first call and a second one). The ratios print the second
and third compile against the first; the issue's bar is <= 10 %.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("DDID_JAX_CACHE", "off")  # a real compilation, not a cache hit

import ddid_jax  # noqa: E402

ddid_jax.configure()

from ddid_jax.io.database import MotionDatabase  # noqa: E402
from ddid_jax.preprocess.pipeline import compile_timer  # noqa: E402
from ddid_jax.prior.database import PriorDatabase, contact_labels  # noqa: E402
from ddid_jax.prior.features import shared_layout  # noqa: E402
from ddid_jax.solver.solve import solve_clip  # noqa: E402

CASES = (
    ("subject5", "OpenCap2023_Mocap/subject5/DJ1", None),
    ("subject6", "OpenCap2023_Mocap/subject6/walking1", None),
    ("subject5 + 10 kg at calcn_r", "OpenCap2023_Mocap/subject5/DJ1", ("calcn_r", 10.0)),
)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--db", type=Path, required=True, help="preprocessed motion database with the OpenCap trials")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--frames", type=int, default=200)
    a = p.parse_args(argv)
    pdb = PriorDatabase.from_database(a.db)
    layout = shared_layout(list(pdb.models.values()))
    prior = pdb.select(layout, keep=lambda r: not r.subject.startswith("OpenCap2023_Mocap/"))
    print(f"prior: {prior.n_rows} rows from the trials of the other subjects", flush=True)
    rows = []
    with MotionDatabase(a.db) as db:
        for label, name, load in CASES:
            trial, subject = db.trial(name), db.subject(name.rsplit("/", 1)[0])
            model = pdb.models[trial.subject]
            if load is not None:
                model = model.with_added_mass(*load)
            n = min(a.frames, trial.n_frames)
            sl = slice(0, n)
            clip = (trial.q[sl], trial.qd[sl], trial.qdd[sl], trial.fps, contact_labels(trial)[sl], trial.cop_height)

            def solve():
                t = time.perf_counter()
                res = solve_clip(model, *clip, prior, height_m=subject.height_m)
                return time.perf_counter() - t, res

            with compile_timer() as compiled:
                first, res = solve()
            steady, _ = solve()
            rows.append({"case": label, "trial": name, "frames": n, "mass_kg": model.mass,
                         "compile_s": compiled["s"], "first_call_s": first, "steady_s": steady,
                         "stage2_result": res.stage2_result})
            print(f"{label:<30} {n} frames, {model.mass:.1f} kg: compile {compiled['s']:.2f} s, "
                  f"first call {first:.2f} s, second {steady:.2f} s", flush=True)
    base = rows[0]["compile_s"]
    for r in rows[1:]:
        r["compile_ratio_vs_first"] = r["compile_s"] / base
        print(f"{r['case']:<30} compile {r['compile_s']:.2f} s = {100 * r['compile_ratio_vs_first']:.1f} % of the first "
              f"({'within' if r['compile_ratio_vs_first'] <= 0.10 else 'above'} the 10 % bar)")
    if a.json:
        a.json.write_text(json.dumps({"cases": rows}, indent=1))
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
