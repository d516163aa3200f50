"""Benchmark (not a test): a 10-minute recording (60,000 frames at 100 Hz) through ``ddid estimate``,
against a 2,000-frame one, for peak memory and time per frame.

    python experiments/bench_long.py [--minutes 10] [--short-frames 2000] [--json OUT.json]

Both recordings are walks of the 44-DOF body (1.75 m, 70 kg) that the project makes itself
(:func:`ddid_jax.synth.synthesize_walk` at 100 Hz, written as ``.mot``). Each is solved by
``ddid estimate`` (the default synthetic prior) in its own process under ``/usr/bin/time -v``,
all with one compilation cache: the short recording first (it fills the cache), then the long
one, then the short one again (warm, like the long one). A clip this long is solved in
overlapping windows of :data:`ddid_jax.solver.solve.WINDOW_FRAMES` frames: stage 1 in blocks of
one window, stage 2 window by window, so memory should not grow with the clip beyond its
arrays.

Printed and written (default ``experiments/results/bench_long.json``): per run the frames, the
wall time, the solve's own time per frame (compilation excluded), the peak resident memory
(``Maximum resident set size`` of ``time -v``) and the failed frames; and the ratios long /
short (warm) of time per frame and of peak memory. The issue's bar: peak memory <= 4 GB and
time per frame within 1.5 x the 2,000-frame trial's.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def write_walk(path: Path, frames: int) -> list[str]:
    from ddid_jax.io.importer import write_trial_kinematics
    from ddid_jax.model.skeleton import skeleton44
    from ddid_jax.synth import synthesize_walk

    model = skeleton44(1.75, 70.0)
    t, q = synthesize_walk(model, frames / 100.0, 100.0)
    write_trial_kinematics(path, model, t, q, name=path.stem)
    return ["--model", "skeleton44", "--height", "1.75", "--mass", "70", "--kinematics", str(path), "--category", "walk"]


def run_one(label: str, args: list[str], out: Path, env: dict) -> dict:
    out.mkdir()
    cmd = ["/usr/bin/time", "-v", sys.executable, "-c", "from ddid_jax.cli import run; run()", "estimate", *args,
           "--out", str(out / "r.h5"), "--json", str(out / "r.json")]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{label}: ddid estimate failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr[-3000:]}")
    rss_kb = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", proc.stderr).group(1))
    s = json.loads((out / "r.json").read_text())
    frames = int(s["frames"])
    solve_s = float(s["timings"]["solve_s"])
    r = {"frames": frames, "wall_s": wall, "solve_s": solve_s, "compile_s": float(s["timings"]["compile_s"]),
         "solve_s_per_frame": solve_s / frames, "wall_s_per_frame": wall / frames,
         "peak_rss_gb": rss_kb / 1024**2, "failed_frames": int(s["failed_frames"]),
         "time_v": [x.strip() for x in proc.stderr.splitlines() if ":" in x and x.startswith("\t")]}
    print(f"{label}: {frames} frames, wall {wall:.1f} s, solve {solve_s:.1f} s ({1000 * r['solve_s_per_frame']:.2f} ms/frame), "
          f"compile {r['compile_s']:.1f} s, peak RSS {r['peak_rss_gb']:.2f} GB, failed frames {r['failed_frames']}", flush=True)
    return r


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--short-frames", type=int, default=2000)
    p.add_argument("--json", default="experiments/results/bench_long.json")
    a = p.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="bench_long_"))
    long_frames = int(round(a.minutes * 60 * 100))
    short = write_walk(work / "short.mot", a.short_frames)
    long_ = write_walk(work / "long.mot", long_frames)
    env = dict(os.environ, DDID_JAX_CACHE=str(work / "xla"))
    runs = {"short_cold": run_one("short_cold", short, work / "short_cold", env)}
    runs["long"] = run_one("long", long_, work / "long", env)
    runs["short_warm"] = run_one("short_warm", short, work / "short_warm", env)
    ratio_t = runs["long"]["solve_s_per_frame"] / runs["short_warm"]["solve_s_per_frame"]
    ratio_m = runs["long"]["peak_rss_gb"] / runs["short_warm"]["peak_rss_gb"]
    print(f"long / short (warm): time per frame x{ratio_t:.3f} (bar 1.5), peak memory x{ratio_m:.3f}; "
          f"long peak {runs['long']['peak_rss_gb']:.2f} GB (bar 4 GB)")
    result = {"command": "python experiments/bench_long.py " + " ".join(argv if argv is not None else sys.argv[1:]),
              "runs": runs, "time_per_frame_long_over_short": ratio_t, "peak_memory_long_over_short": ratio_m}
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(result, indent=1))
    print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
