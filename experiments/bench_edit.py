"""Benchmark (not a test): editing a 2 s, 100 fps clip, compilation and the edit after it.

    python experiments/bench_edit.py [--trial SyntheticValid/s1/walk_slow] [--db DB.h5] [--edit mu0.2]
        [--repeats 1] [--json experiments/results/bench_edit.json]

Runs :func:`ddid_jax.edit.run.edit_trial` on one trial in one process, with a new, empty
compilation cache folder (``DDID_JAX_CACHE``), ``1 + --repeats`` times:

1. ``first``: every XLA program traced and compiled, then the edit;
2. ``warm``: the same edit again in the same process (nothing compiled): the time "after
   compilation" of the issue's bar.

``compile_s`` = first - median(warm) is what compilation cost. Default trial: a walk of the
embedded library of physically valid motions (the 44-DOF body, 198 frames at 100 fps, the
largest model the package ships), prior the library's other subjects, no ``../shared`` needed.
Prints both and the editor's own step times (start, setup, solve) and the inner and outer
iteration counts. The issue's bars: warm <= 60 s, compilation <= 120 s on the 2-core CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trial", default="SyntheticValid/s1/walk_slow")
    p.add_argument("--db", default=None, help="database of --trial (default: the embedded library)")
    p.add_argument("--edit", default="mu0.2", help="an edit name of experiments/editing.py")
    p.add_argument("--repeats", type=int, default=1, help="warm runs after the first")
    p.add_argument("--cache", default=None, help="compilation cache folder (default: a new, empty one)")
    p.add_argument("--json", default="experiments/results/bench_edit.json")
    a = p.parse_args(argv)
    os.environ["DDID_JAX_CACHE"] = a.cache or tempfile.mkdtemp(prefix="bench_edit_xla_")

    import ddid_jax

    ddid_jax.configure()
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from editing import make_edit  # the experiment's edit names

    from ddid_jax.edit.run import edit_trial

    db = a.db or ddid_jax.default_prior().source
    edit = make_edit(a.edit)
    runs = []
    for k in range(1 + max(0, a.repeats)):
        label = "first" if k == 0 else f"warm{k}"
        t0 = time.perf_counter()
        result = edit_trial(db, a.trial, edit)
        wall = time.perf_counter() - t0
        steps = sum(int(s["steps"]) for s in result.stats)
        outer = sum(len(s["outer"]) for s in result.stats)
        runs.append({"run": label, "wall_s": wall, "frames": int(result.q.shape[0]), "inner_steps": steps,
                     "outer_iterations": outer, **{k2: float(v) for k2, v in result.seconds.items()}})
        print(f"{label}: {wall:.1f} s ({result.q.shape[0]} frames; start {result.seconds['start_s']:.1f} s, "
              f"solve {result.seconds['solve_s']:.1f} s; {outer} outer iterations, {steps} inner steps)", flush=True)
    warm = statistics.median(r["wall_s"] for r in runs[1:]) if len(runs) > 1 else float("nan")
    out = {"trial": a.trial, "edit": a.edit, "runs": runs, "warm_s": warm, "compile_s": runs[0]["wall_s"] - warm,
           "bars": {"warm_s": 60.0, "compile_s": 120.0}, "command": "python experiments/bench_edit.py " + " ".join(argv or sys.argv[1:])}
    print(f"after compilation: {warm:.1f} s (bar 60 s); compilation: {out['compile_s']:.1f} s (bar 120 s)")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
