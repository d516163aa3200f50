"""Benchmark (not a test): the README quick tour's single-frame inverse dynamics, first and later calls.

    python experiments/bench_first_call.py [--json experiments/results/bench_first_call.json]
        [--model ../shared/data/OpenSimGait2354_Walk/subject01/subject01_simbody.osim]

Runs the tour's ``dynamics.inverse_dynamics(model, q, qd, qdd)`` in fresh child processes that
share one new compilation cache (a temporary folder): the first process fills it (``cold``), the
second finds it warm (``warm``), as a user's second session does. Each child times its first
call (tracing or loading the program, compiling or loading the executable, running) and then the
median of 100 further calls on other states (``later_ms``), and its time from start to the
first result including imports and the model import (``process_s``). Without ``--model`` (or when
the file is absent) the paper's 44-DOF body is used. The issue's bars: warm ``first_s <= 2`` and
``later_ms <= 5`` on this CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = r"""
import json, statistics, sys, time
t0 = time.perf_counter()
import jax.numpy as jnp
import ddid_jax
ddid_jax.configure()
from ddid_jax import dynamics
path = sys.argv[1]
if path:
    from ddid_jax.model.osim import load_osim
    model = load_osim(path)
else:
    from ddid_jax.model.skeleton import skeleton44
    model = skeleton44(height_m=1.75, mass_kg=70.0)
q = jnp.asarray(model.default_q()); qd = qdd = jnp.zeros_like(q)
t = time.perf_counter()
dynamics.inverse_dynamics(model, q, qd, qdd).generalized.block_until_ready()
first = time.perf_counter() - t
process = time.perf_counter() - t0
later = []
for i in range(100):
    t = time.perf_counter()
    dynamics.inverse_dynamics(model, q + 1e-3 * (i + 1), qd, qdd).generalized.block_until_ready()
    later.append(time.perf_counter() - t)
print(json.dumps({"first_s": first, "later_ms": 1e3 * statistics.median(later), "process_s": process,
                  "model": model.name}))
"""

DEFAULT_MODEL = Path(__file__).resolve().parents[1].parent / "shared/data/OpenSimGait2354_Walk/subject01/subject01_simbody.osim"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", type=Path, default=Path("experiments/results/bench_first_call.json"))
    p.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    a = p.parse_args(argv)
    model = str(a.model) if a.model and a.model.is_file() else ""
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, DDID_JAX_CACHE=cache)
        for run in ("cold", "warm"):
            r = subprocess.run([sys.executable, "-c", CHILD, model], env=env, capture_output=True, text=True)
            if r.returncode != 0:
                print(r.stderr[-2000:], file=sys.stderr)
                return 1
            out[run] = json.loads(r.stdout.strip().splitlines()[-1])
            o = out[run]
            print(f"{run} cache: first call {o['first_s']:.2f} s (process start to first result {o['process_s']:.1f} s), "
                  f"later calls {o['later_ms']:.2f} ms (median of 100)", flush=True)
    result = {"command": "python experiments/bench_first_call.py " + " ".join(argv if argv is not None else sys.argv[1:]),
              **out, "machine": {"platform": platform.platform(), "cpus": os.cpu_count()}}
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from ddid_jax.evaluation.protocols import write_json_atomic

    write_json_atomic(a.json, result)
    print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
