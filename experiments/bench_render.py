"""Benchmark (not a test): rendering a 2 s, 100 fps clip with ``ddid render``'s machinery.

    python experiments/bench_render.py [--width 640] [--height 480] [--json experiments/results/bench_render.json]

Renders the first 2 s (200 frames) of a physically valid walk of the embedded library (the 44-DOF
body with its own ground reaction forces, no ``../shared`` needed) as an mp4 at the given size
(:func:`ddid_jax.render.render_result` on a result file of the walk), and, in the same process, the
same frames without encoding (:func:`ddid_jax.render.render_frames`), so that the drawing and the
encoding can be told apart. Prints the seconds of each and per frame; issue 15's bar: the 2 s clip
in <= 20 s on this 2-core CPU.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _walk_result(path: Path, frames: int):
    """The library walk as a result file (its own contact and inverse dynamics)."""
    from ddid_jax.io.results import write_motion_result
    from ddid_jax.model.skeleton import skeleton44
    from ddid_jax.synth.library import load_library

    v, attrs = load_library()["SyntheticValid/s1/walk_slow"]
    model = skeleton44(float(attrs["height_m"]), float(attrs["mass_kg"]))
    n = np.asarray(v.q).shape[0]
    pick = np.minimum(np.arange(frames), n - 1)  # the walk is 198 frames: its last one repeated (the cost is per frame)
    q, chi = np.asarray(v.q)[pick], np.asarray(v.chi)[pick]
    write_motion_result(path, model, np.arange(frames) / v.fps, q, chi)
    cop = np.stack([chi[..., 3], np.zeros(chi.shape[:2]), chi[..., 4]], axis=-1)
    return model, q, chi[..., :3], cop


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--json", default="experiments/results/bench_render.json")
    a = p.parse_args(argv)

    import ddid_jax

    ddid_jax.configure()
    from ddid_jax.render import gl_backend, render_frames, render_result

    frames = 200
    with tempfile.TemporaryDirectory() as tmp:
        res = Path(tmp) / "walk.h5"
        model, q, force, cop = _walk_result(res, frames)
        backend = gl_backend()
        t0 = time.perf_counter()
        render_result(res, Path(tmp) / "walk.mp4", width=a.width, height=a.height)
        clip_s = time.perf_counter() - t0
        size = (Path(tmp) / "walk.mp4").stat().st_size
        t0 = time.perf_counter()
        n = sum(1 for _ in render_frames(model, q, force, cop, width=a.width, height=a.height))
        draw_s = time.perf_counter() - t0
    out = {"command": "python experiments/bench_render.py " + " ".join(argv if argv is not None else sys.argv[1:]),
           "backend": backend, "frames": frames, "width": a.width, "height": a.height, "clip_s": clip_s,
           "draw_only_s": draw_s, "ms_per_frame": 1000 * clip_s / frames, "mp4_bytes": size, "bar_s": 20.0}
    assert n == frames
    print(f"2 s clip ({frames} frames, {a.width} x {a.height}, {backend}): {clip_s:.2f} s with the mp4 "
          f"({1000 * clip_s / frames:.1f} ms/frame), drawing alone {draw_s:.2f} s; bar 20 s")
    Path(a.json).write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
