"""Benchmark (not a test): the full data-driven inverse dynamics solve of a 2 s clip.

    python experiments/bench_solve.py --db DB.h5 --json OUT.json [--trial T] [--frames 200]

Builds the prior features of a preprocessed database, leaves the test trial's subject out
(leave-subject-out), takes ``--frames`` frames (default 200: 2 s at 100 fps) of a walking
trial with its ground-truth contact labels, and times :func:`ddid_jax.solver.solve.solve_clip`
(``method="ddid"``: prior + stage 1 + stage 2, outputs blocked on):

* ``compile_s``: the first call's wall time minus the median steady-state solve (what the first
  call costs on top of a solve: tracing and XLA compilation); ``first_call_s`` the raw wall time
  and ``jax_compile_events_s`` the compile time JAX itself reports for the first call;
* ``solve_s``: the median wall time of ``--repeats`` further calls (default 3);
* ``speedup_vs_paper``: ``paper_s / solve_s``, the paper's 5 minutes for its fastest sequence
  (Sec. 7) against this solve;
* ``breakdown_s``: the medians of ``SolveResult.seconds`` (``prior_s``, ``setup_s``, ``solve_s``,
  ``bands_s``);
* ``first_result_s``: from the start of this process (before JAX is imported) to the first
  solve's result: imports, the database's prior features, tracing or loading the compiled
  programs, and the solve;
* ``solve_no_bands_s`` and ``bands_cost``: the median of as many calls without the posterior
  bands (``solve_clip(..., bands=False)``, interleaved with the others), and what the bands add,
  ``solve_s / solve_no_bands_s - 1``.

The persistent compilation cache is off here (``DDID_JAX_CACHE=off`` unless set), so that
``compile_s`` is a real compilation.

The issue's bar on the 2-core CPU: ``solve_s <= 2``, ``compile_s <= 60``.
"""

from __future__ import annotations

import time

_T0 = time.perf_counter()  # first_result_s counts from here: imports included

import argparse
import dataclasses
import json
import os
import platform
import statistics
from pathlib import Path

# the compile time is part of what is measured: no persistent compilation cache here
os.environ.setdefault("DDID_JAX_CACHE", "off")

import jax  # noqa: E402
import numpy as np  # noqa: E402

import ddid_jax  # noqa: E402

ddid_jax.configure()  # XLA flags, worker pinning, compilation cache

from ddid_jax.io.database import MotionDatabase  # noqa: E402
from ddid_jax.preprocess.pipeline import compile_timer  # noqa: E402
from ddid_jax.prior.database import PriorDatabase, contact_labels  # noqa: E402
from ddid_jax.prior.features import shared_layout  # noqa: E402
from ddid_jax.solver.solve import solve_clip  # noqa: E402

PAPER_S = 300.0
"""The paper's reported solve time for its fastest sequence (5 minutes)."""


@dataclasses.dataclass(frozen=True)
class Config:
    db: Path
    json: Path
    trial: str = "Arnold2013_Walk/subject02/walk3"
    start: int = 0
    frames: int = 200
    repeats: int = 5
    method: str = "ddid"


def say(msg: str) -> None:
    print(msg, flush=True)


def run(cfg: Config) -> dict:
    t0 = time.perf_counter()
    pdb = PriorDatabase.from_database(cfg.db)
    build_s = time.perf_counter() - t0
    with MotionDatabase(cfg.db) as db:
        trial = db.trial(cfg.trial)
        subject = db.subject(trial.subject)
    model = pdb.models[trial.subject]
    layout = shared_layout(list(pdb.models.values()))
    prior = pdb.select(layout, keep=lambda r: r.subject != trial.subject)
    sl = slice(cfg.start, cfg.start + cfg.frames)
    n = trial.q[sl].shape[0]
    if n < cfg.frames:
        raise SystemExit(f"{cfg.trial} has {trial.n_frames} frames; cannot take {cfg.frames} from frame {cfg.start}")
    clip = (trial.q[sl], trial.qd[sl], trial.qdd[sl], trial.fps, contact_labels(trial)[sl], trial.cop_height)
    say(f"prior features of {len(pdb.trials)} trials in {build_s:.1f} s; {prior.n_rows} rows leave-subject-out; "
        f"clip {cfg.trial} frames {cfg.start}..{cfg.start + n - 1}")

    def solve(bands: bool = True):
        t = time.perf_counter()
        res = solve_clip(model, *clip, prior, height_m=subject.height_m, method=cfg.method, bands=bands)
        jax.block_until_ready(res.chi)  # host arrays already; kept for clarity
        return time.perf_counter() - t, res

    with compile_timer() as compiled:
        first_s, res = solve()
    first_result_s = time.perf_counter() - _T0
    say(f"first call {first_s:.1f} s (JAX compile events {compiled['s']:.1f} s), stage 2 {res.stage2_result}")
    solve(bands=False)  # its own first call (the program without the bands' part)
    walls, parts, plain = [], [], []
    for i in range(cfg.repeats):
        w, res = solve()
        walls.append(w)
        parts.append(res.seconds)
        plain.append(solve(bands=False)[0])
        say(f"call {i + 1}: {w:.3f} s " + ", ".join(f"{k} {v:.3f}" for k, v in res.seconds.items())
            + f"; without bands {plain[-1]:.3f} s")
    solve_s = statistics.median(walls)
    plain_s = statistics.median(plain)
    out = {
        "clip_frames": int(n),
        "compile_s": float(first_s - solve_s),
        "solve_s": float(solve_s),
        "paper_s": PAPER_S,
        "speedup_vs_paper": float(PAPER_S / solve_s),
        "first_call_s": float(first_s),
        "first_result_s": float(first_result_s),
        "solve_no_bands_s": float(plain_s),
        "bands_cost": float(solve_s / plain_s - 1.0),
        "jax_compile_events_s": float(compiled["s"]),
        "solve_runs_s": [float(w) for w in walls],
        "breakdown_s": {k: float(statistics.median(p[k] for p in parts)) for k in parts[0]},
        "seconds_per_frame": float(solve_s / n),
        "stage1_failed_frames": int(np.sum(res.stage1_failed)),
        "stage2_result": res.stage2_result,
        "trial": cfg.trial,
        "method": cfg.method,
        "prior_rows": int(prior.n_rows),
        "prior_build_s": float(build_s),
        "compilation_cache": jax.config.jax_compilation_cache_dir or "off",
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "jax_backend": jax.default_backend()},
    }
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--db", type=Path, required=True, help="preprocessed motion database")
    p.add_argument("--json", type=Path, required=True, help="write the timings here")
    p.add_argument("--trial", default=Config.trial, help=f"walking trial to cut the clip from (default {Config.trial})")
    p.add_argument("--start", type=int, default=Config.start)
    p.add_argument("--frames", type=int, default=Config.frames)
    p.add_argument("--repeats", type=int, default=Config.repeats)
    a = p.parse_args(argv)
    cfg = Config(db=a.db, json=a.json, trial=a.trial, start=a.start, frames=a.frames, repeats=a.repeats)
    out = run(cfg)
    say(
        f"{out['clip_frames']} frames: compile {out['compile_s']:.1f} s, solve {out['solve_s']:.3f} s "
        f"(prior {out['breakdown_s'].get('prior_s', float('nan')):.3f} s, stages {out['breakdown_s'].get('solve_s', float('nan')):.3f} s), "
        f"{out['speedup_vs_paper']:.2f}x faster than the paper's {PAPER_S:.0f} s; without bands {out['solve_no_bands_s']:.3f} s "
        f"(bands add {100 * out['bands_cost']:.1f} %); first result {out['first_result_s']:.1f} s after the process started"
    )
    cfg.json.write_text(json.dumps(out, indent=1))
    say(f"wrote {cfg.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
