"""Benchmark (not a test): ``ddid estimate`` of a 10 s walk in a cold process with a warm cache.

    python experiments/bench_estimate.py [--seconds 10] [--repeats 3] [--json OUT.json] [--model M.osim --kinematics K.mot --mass KG]

Writes a walk of the 44-DOF body (1.75 m, 70 kg; :func:`ddid_jax.synth.synthesize_walk`, the
kinematic walk of ``make demo``, ``--seconds`` long at 100 Hz) as a ``.mot`` (or takes the given
model and motion), then runs ``ddid estimate`` on it in a fresh Python process twice, both with
one new compilation cache folder (``DDID_JAX_CACHE``) and the default synthetic prior:

1. ``cold``: empty compilation cache (every XLA program compiled);
2. ``warm``: a new process, the cache filled by run 1 -- what a user sees from the second
   recording on; ``--repeats`` such processes, one after another (the median is the number
   reported: the wall time of one process on this shared 2-core machine varies by a few seconds).

Prints and writes each run's wall time (process start to exit) and the command's own step times,
and the warm/cold ratio. The issue's bar: the warm run <= 30 s for 10 s of walking.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def write_walk(folder: Path, seconds: float) -> list[str]:
    from ddid_jax.io.importer import write_trial_kinematics
    from ddid_jax.model.skeleton import skeleton44
    from ddid_jax.synth import synthesize_walk

    model = skeleton44(1.75, 70.0)
    t, q = synthesize_walk(model, seconds, 100.0)
    path = write_trial_kinematics(folder / "walk10s.mot", model, t, q, name="walk10s")
    return ["--model", "skeleton44", "--height", "1.75", "--mass", "70", "--kinematics", str(path), "--category", "walk"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--json", default="experiments/results/bench_estimate.json")
    p.add_argument("--model")
    p.add_argument("--kinematics")
    p.add_argument("--mass")
    p.add_argument("--repeats", type=int, default=3, help="warm processes to run (the median is reported)")
    a = p.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="bench_estimate_"))
    if a.model:
        args = ["--model", a.model, "--kinematics", a.kinematics] + (["--mass", a.mass] if a.mass else [])
    else:
        args = write_walk(work, a.seconds)
    env = dict(os.environ, DDID_JAX_CACHE=str(work / "xla"))
    runs = {}
    labels = ["cold"] + [f"warm{i + 1}" for i in range(max(1, a.repeats))]
    for label in labels:
        out = work / label
        out.mkdir()
        cmd = [sys.executable, "-m", "ddid_jax.cli", "estimate", *args, "--out", str(out / "r.h5"), "--json", str(out / "r.json")]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            print(proc.stdout, proc.stderr, file=sys.stderr)
            return proc.returncode
        s = json.loads((out / "r.json").read_text())
        runs[label] = {"wall_s": wall, "frames": s["frames"], "seconds": s["seconds"], "timings": s["timings"],
                       "failed_frames": s["failed_frames"]}
        print(f"{label}: {wall:.1f} s wall for {s['frames']} frames; steps "
              + ", ".join(f"{k} {v:.1f} s" for k, v in s["seconds"].items()))
    warm = sorted(runs[k]["wall_s"] for k in labels[1:])
    median = float(np.median(warm))
    ratio = median / runs["cold"]["wall_s"]
    print(f"warm wall: median {median:.1f} s of {len(warm)} ({', '.join(f'{w:.1f}' for w in warm)}); "
          f"warm / cold: {ratio:.3f}")
    result = {"command": "python experiments/bench_estimate.py " + " ".join(argv or sys.argv[1:]),
              "ddid_estimate_args": args, "runs": runs, "warm_wall_s_median": median,
              "warm_wall_s_all": warm, "warm_over_cold": ratio}
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(result, indent=1))
    print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
