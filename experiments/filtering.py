"""Foot-skate filtering (issue 13, paper Section 6.2) of walks corrupted with seeded foot skate.

    python experiments/filtering.py --db dev.h5 [--trials T1,T2] [--seed 0] [--results-dir experiments/results]
        [--no-synthetic] [--resume]

Each trial (the dev walks Gait2354 walk1, Rajagopal walk, Arnold 2013 walk3, prior: the database's
other subjects; unless ``--no-synthetic``, the synthetic walk of ``editing.py`` (two whole strides
of the 44-DOF body's kinematic generator, with the embedded library's prior); and any
``SyntheticValid/SUBJECT/TRIAL`` walk of the embedded library of physically valid motions, with
the library's other subjects as the prior: the one kind of clean motion that is itself valid, so
that the filter's distance to it measures the filter and not the validity a motion-capture
walk lacks) is corrupted by :func:`ddid_jax.edit.foot_lock.add_foot_skate` (each
planted foot drifting 2-5 cm over its stance plus 0.5 deg of smooth pose noise, seeded), then
filtered by the editor with no physical change (:func:`ddid_jax.edit.run.filter_trial`) and by the
kinematic foot-lock baseline. Everything is judged outside the editor
(:func:`ddid_jax.edit.validity.motion_validity`) and written to ``filtering.json`` after each
trial, with ``filtering.md`` beside it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import ddid_jax

sys.path.insert(0, str(Path(__file__).resolve().parent))

from editing import DEV_WALKS, SYNTHETIC, _f, _velocities, picture, pictures_markdown, synthetic_walk  # noqa: E402


def run_one(db: str | None, trial: str, seed: int, out: Path | None = None) -> dict:
    from ddid_jax.edit.run import edit_summary, filter_trial

    t0 = time.perf_counter()
    if trial == SYNTHETIC:
        from ddid_jax.contact import labels_from_kinematics
        from ddid_jax.edit.editor import Constraints, Edit, edit_motion
        from ddid_jax.edit.foot_lock import add_foot_skate, foot_lock
        from ddid_jax.kinematics import finite_differences
        from ddid_jax.model.skeleton import skeleton44

        model = skeleton44(1.75, 70.0)
        mot = synthetic_walk(model)
        qd, _ = finite_differences(mot.q, 1.0 / mot.fps)
        contact = labels_from_kinematics(model, mot.q, qd, mot.fps)
        noisy = add_foot_skate(model, mot.q, contact, seed=seed, fps=mot.fps)
        locked = foot_lock(model, noisy, contact, fps=mot.fps)
        result = edit_motion(model, mot.time, noisy, contact, ddid_jax.default_prior().data(model), Edit(),
                             constraints=Constraints(root_path="path", keep_ends=2), height_m=1.75)
        extras = {"clean_q": mot.q, "foot_lock_q": locked}
    elif trial.startswith("SyntheticValid/"):  # a physically valid library walk; prior: the library's other subjects
        result, extras = filter_trial(ddid_jax.default_prior().source, trial, skate_seed=seed)
    else:
        result, extras = filter_trial(db, trial, skate_seed=seed)
    s = edit_summary(result, trial, extras)
    s["seed"] = seed
    s["wall_s"] = time.perf_counter() - t0
    if out is not None:
        s["picture"] = picture(out, "filtering_pictures", trial, f"seed{seed}", result, s)
    return s


def write_markdown(path: Path, results: list[dict]) -> None:
    lines = ["# Foot-skate filtering (issue 13)", "",
             "Written by `python experiments/filtering.py`; every number measured outside the editor (host MuJoCo inverse "
             "dynamics of each motion with its contact). `noisy`: the corrupted input (with its data-driven contact); "
             "`filter`: the physics-based filter; `foot-lock`: the kinematic baseline (the noisy input's contact). "
             + _velocities(results), "",
             "| trial | motion | root F % BW mean / max | slip mm/frame | penetration mm | float mm | joint error to clean deg | COP out | s |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        for name, v in (("noisy", r["input"]), ("filter", r["output"]), ("foot-lock", r.get("foot_lock"))):
            if v is None:
                continue
            lines.append(
                f"| {r['trial']} | {name} | {_f(v['root_residual_force_pct_bw_mean'])} / {_f(v['root_residual_force_pct_bw_max'])} | "
                f"{_f(v['slip_mm_per_frame'])} | {_f(v['penetration_mm'])} | {_f(v['float_mm'])} | "
                f"{_f(v.get('joint_error_to_clean_deg_rms'))} | {_f(v['cop_outside_frac'], '.3f')} | "
                f"{_f(r['wall_s'], '.0f') if name == 'filter' else ''} |"
            )
    lines += pictures_markdown(results, "Pictures (`ddid render --compare-input --still`: the noisy input with its "
                                        "data-driven contact, left, and the filtered motion, right):")
    path.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--db")
    p.add_argument("--trials")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--results-dir", default="experiments/results")
    p.add_argument("--no-synthetic", action="store_true")
    p.add_argument("--resume", action="store_true")
    a = p.parse_args(argv)
    ddid_jax.configure()
    out = Path(a.results_dir)
    out.mkdir(parents=True, exist_ok=True)
    js = out / "filtering.json"
    trials = a.trials.split(",") if a.trials else ([t for t in DEV_WALKS] if a.db else []) + ([] if a.no_synthetic else [SYNTHETIC])
    results = json.loads(js.read_text())["results"] if a.resume and js.is_file() else []
    done = {r["trial"] for r in results}
    from ddid_jax.evaluation.protocols import write_json_atomic

    for trial in trials:
        if trial in done:
            continue
        print(f"{trial}: filtering (seed {a.seed}) ...", flush=True)
        try:
            r = run_one(a.db, trial, a.seed, out)
        except Exception as exc:  # noqa: BLE001 - reported, the others still run
            r = {"trial": trial, "error": f"{type(exc).__name__}: {exc}"}
            print(f"  failed: {r['error']}", flush=True)
        else:
            o, i = r["output"], r["input"]
            print(f"  slip {i['slip_mm_per_frame']:.2f} -> {o['slip_mm_per_frame']:.2f} mm/frame, joint error "
                  f"{_f(i.get('joint_error_to_clean_deg_rms'))} -> {_f(o.get('joint_error_to_clean_deg_rms'))} deg, "
                  f"root {o['root_residual_force_pct_bw_mean']:.2f} % BW, {r['wall_s']:.0f} s", flush=True)
        results.append(r)
        write_json_atomic(js, {"command": "python " + " ".join([sys.argv[0]] + (argv or sys.argv[1:])), "results": results})
        write_markdown(out / "filtering.md", [x for x in results if "error" not in x])
    return 0


if __name__ == "__main__":
    sys.exit(main())
