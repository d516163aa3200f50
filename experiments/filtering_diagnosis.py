"""Why foot-skate filtering does not bring the joints back to the clean motion (issue 13): a
diagnosis on a physically valid library walk, the one kind of clean motion that is itself valid.

    python experiments/filtering_diagnosis.py [--trial SyntheticValid/s1/walk_slow] [--seed 0]
        [--closeness 1,10,50] [--json OUT.json]

Prints, for the corruption of :func:`ddid_jax.edit.foot_lock.add_foot_skate` (seed ``--seed``):

* the oracle bounds: the joint-angle RMS distance to the clean motion of the full corruption,
  of its pose noise alone (the skate's drift set to 0) and of its skate alone (no pose noise);
  the issue's bar is half the first, and no filter can undo the pose noise (smooth, 3 Hz, itself
  physically valid motion), so the bar is out of reach whenever the second is above it;
* the filter (:func:`ddid_jax.edit.run.filter_trial`, the library's other subjects as the
  prior) on the skate alone, for each ``--closeness`` (the weak pull of every coordinate
  towards the input, ``Constraints.closeness``): its distance to the clean motion, planted slip
  and root residual, and the five coordinates it moves furthest from the clean motion.

Measured in session 16 (seed 0, the library walk): full 0.67 deg, pose noise alone 0.50, skate
alone 0.39; the filter on the skate alone 0.60 / 0.47 / 0.41 deg at closeness 1 / 10 / 50, its
largest errors in coordinates the corruption does not touch (neck bending 1.64 deg, right
clavicle elevation 1.40, pelvis rotation 0.90 at closeness 1).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import sys
from pathlib import Path

import numpy as np

import ddid_jax


def oracle_bounds(trial: str, seed: int) -> dict[str, float]:
    """Distances (deg RMS) to the clean motion of the full corruption, its pose noise alone and
    its skate alone (the same random draws: the drift's numbers are drawn even when it is 0)."""
    from ddid_jax.contact import labels_from_forces
    from ddid_jax.edit.foot_lock import add_foot_skate
    from ddid_jax.edit.validity import joint_change_deg
    from ddid_jax.model.skeleton import skeleton44
    from ddid_jax.synth import load_library

    v, a = load_library()[trial]
    model = skeleton44(float(a["height_m"]), float(a["mass_kg"]))
    contact = labels_from_forces(v.chi)
    corrupt = functools.partial(add_foot_skate, model, v.q, contact, seed=seed, fps=v.fps)
    return {
        "full_deg": joint_change_deg(model, corrupt(), v.q),
        "pose_noise_only_deg": joint_change_deg(model, corrupt(drift_m=(0.0, 0.0)), v.q),
        "skate_only_deg": joint_change_deg(model, corrupt(pose_noise_deg=0.0), v.q),
    }


def filter_skate_only(trial: str, seed: int, closeness: float) -> dict:
    """The filter of ``trial`` corrupted by the skate alone, with ``closeness``."""
    from ddid_jax.edit import run as R
    from ddid_jax.edit.editor import DEFAULT_CONSTRAINTS

    res, extras = R.filter_trial(
        ddid_jax.default_prior().source, trial, skate_seed=seed, skate_options={"pose_noise_deg": 0.0},
        constraints=dataclasses.replace(DEFAULT_CONSTRAINTS["none"], closeness=closeness),
    )
    s = R.edit_summary(res, trial, extras)
    o = s["output"]
    err = np.degrees(np.sqrt(np.mean((np.asarray(res.q) - extras["clean_q"]) ** 2, axis=0)))
    top = [(res.model.coordinate_names[i], round(float(err[i]), 3)) for i in np.argsort(err)[::-1][:5]]
    return {
        "closeness": closeness, "noisy_deg": s["input"]["joint_error_to_clean_deg_rms"],
        "filter_deg": o["joint_error_to_clean_deg_rms"], "slip_mm_per_frame": o["slip_mm_per_frame"],
        "root_residual_force_pct_bw": [o["root_residual_force_pct_bw_mean"], o["root_residual_force_pct_bw_max"]],
        "result": s["result"], "largest_errors_deg": top,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trial", default="SyntheticValid/s1/walk_slow", help="a walk of the embedded library")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--closeness", default="1,10,50", help="comma-separated closeness weights ('' for none)")
    p.add_argument("--json", help="write the numbers here too")
    a = p.parse_args(argv)
    ddid_jax.configure()
    if not a.trial.startswith("SyntheticValid/"):
        print(f"error: --trial must be a walk of the embedded library (SyntheticValid/...), got {a.trial!r}", file=sys.stderr)
        return 2
    out = {"trial": a.trial, "seed": a.seed, "oracle": oracle_bounds(a.trial, a.seed), "filter_skate_only": []}
    o = out["oracle"]
    print(f"{a.trial}, seed {a.seed}: full corruption {o['full_deg']:.2f} deg from clean (bar: half, "
          f"{o['full_deg'] / 2:.2f}); pose noise alone {o['pose_noise_only_deg']:.2f}; skate alone {o['skate_only_deg']:.2f}")
    for c in [float(x) for x in a.closeness.split(",") if x.strip()]:
        r = filter_skate_only(a.trial, a.seed, c)
        out["filter_skate_only"].append(r)
        print(f"  skate only, closeness {c:g}: filter {r['filter_deg']:.2f} deg from clean (input {r['noisy_deg']:.2f}), "
              f"slip {r['slip_mm_per_frame']:.2f} mm/frame, largest {r['largest_errors_deg']}", flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
