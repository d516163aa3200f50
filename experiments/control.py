"""Sampling-based control with the torque prior (issue 16, paper Section 6.3): SAMCON tracking of
walks against nSample for each feed-forward variant.

    python experiments/control.py [--db dev.h5] [--trials T1,T2] [--samples 100,250,500,...]
        [--variants ddid,offset,physics-only,none] [--no-synthetic] [--results-dir experiments/results]
        [--resume] [--reduced]

Clips: the dev walks (Gait2354 walk1 and Rajagopal walk, from ``--db``; the ddid prior: the
database's other subjects) and, unless ``--no-synthetic``, two walks of the embedded library of
physically valid synthetic motions (``SyntheticValid/s1/walk_slow``, ``SyntheticValid/s2/walk_fast``;
the prior: the library's other subjects). For each clip and feed-forward variant
(:data:`ddid_jax.control.run.FEEDFORWARD`) the feed-forward torques are computed once, then SAMCON
(:func:`ddid_jax.control.samcon.samcon`, default settings, seed 0) tracks the clip with nSample in
the sweep (default 25, 50, 100, 250, 500, 1000, 2000, 4000: the issue's 100-4000 and, below them,
25 and 50, which tell the variants apart on clips that 100 samples already track) and nSave =
nSample / 5 up to 500. A run
*tracks* its clip when it reaches the end without a fall, with ``joint_error_deg_rms`` <= 5 and
``root_error_cm_rms`` <= 5. The paper's claim: offset feed-forward needs at least 4 x the samples
of ddid feed-forward for that tracking (4000 / 500 against 500 / 100).

Also measured in the same run: simulated steps per second of MuJoCo's native multi-threaded
rollout and of ``jax.vmap`` of an ``mjx.step`` scan on the same batch (4 rollouts of 50 steps of
the 44-DOF body, :data:`MJX_BATCH`; MJX's compile time beside it; the native rollout also on a batch
of 500), and the simulated floor forces of the 500 / 100
ddid run against the plates beside ddid's own estimate (N/kg).

``--reduced``: nSample 100, 500, 2000 only (``run_all.py``'s sweep). Results go to
``control.json`` (after every run; ``--resume`` skips the runs already there) and ``control.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common as C  # noqa: E402

DEV_WALKS = ("OpenSimGait2354_Walk/subject01/walk1", "Rajagopal2016_Walk/subject_walk/walk")
SYNTHETIC_WALKS = ("SyntheticValid/s1/walk_slow", "SyntheticValid/s2/walk_fast")
SAMPLES = (25, 50, 100, 250, 500, 1000, 2000, 4000)
REDUCED = (100, 500, 2000)
JOINT_BAR, ROOT_BAR = 5.0, 5.0


def save_of(samples: int) -> int:
    return max(1, min(500, samples // 5))


def tracks(o: dict) -> bool:
    return (not o["fell"]) and o["joint_error_deg_rms"] <= JOINT_BAR and o["root_error_cm_rms"] <= ROOT_BAR


MJX_BATCH = 4
"""The batch of the engine comparison. On this 2-core CPU (jax 0.7, MuJoCo 4.1) the vmapped MJX
program with a batch of 16 or 64 stalled after compiling (0 % CPU, no result within minutes);
with 4 it runs: the comparison uses 4, and the native rollout is also timed at SAMCON's batch."""


def engine_speed(db: Path, trial: str, batch: int = MJX_BATCH, steps: int = 50, rollout_batch: int = 500) -> dict:
    """Steps per second of both rollout engines on one batch (the same states and controls), and
    of the native rollout on a batch of SAMCON's size."""
    from ddid_jax.api import Database
    from ddid_jax.control.samcon import Rollouts
    from ddid_jax.control.sim import simulation_body

    with Database(db) as d:
        tr = d.load_trial(trial)
    sim = simulation_body(tr.model, floor_height=float(np.mean(tr.cop_height)))
    out = {"trial": trial, "batch": batch, "steps": steps}
    finals = {}
    for engine in ("mjx", "rollout"):
        t0 = time.perf_counter()
        ro = Rollouts(sim, engine)
        try:
            s = ro.state(*sim.state_of(tr.q[0], tr.qd[0]))
            u = np.repeat(sim.controls(np.repeat(tr.q[None, :1, sim.actuated], steps, 1), None,
                                       np.repeat(tr.qd[None, :1, sim.actuated], steps, 1)), batch, 0)
            first = ro.run(np.repeat(s[None], batch, 0), u)
            t1 = time.perf_counter()
            reps = 3
            for _ in range(reps):
                last = ro.run(np.repeat(s[None], batch, 0), u)
            t2 = time.perf_counter()
        finally:
            ro.close()
        finals[engine] = ro.split(last[:, -1])[0]
        out[engine] = {"steps_per_second": batch * steps * reps / (t2 - t1), "first_call_s": t1 - t0,
                       "threads": ro.threads}
        del first
    out["max_qpos_difference"] = float(np.max(np.abs(finals["rollout"] - finals["mjx"])))
    ro = Rollouts(sim, "rollout")
    try:
        s = ro.state(*sim.state_of(tr.q[0], tr.qd[0]))
        u = np.repeat(sim.controls(np.repeat(tr.q[None, :1, sim.actuated], steps, 1)), rollout_batch, 0)
        t1 = time.perf_counter()
        ro.run(np.repeat(s[None], rollout_batch, 0), u)
        out["rollout_large"] = {"batch": rollout_batch, "steps_per_second": rollout_batch * steps / (time.perf_counter() - t1)}
    finally:
        ro.close()
    out["faster"] = max(("rollout", "mjx"), key=lambda e: out[e]["steps_per_second"])
    return out


def markdown(doc: dict) -> str:
    lines = ["# Sampling-based control (SAMCON) with feed-forward torques", "",
             f"Command: `{doc['command']}`; commit `{doc['commit']}`. A run *tracks* its clip when it reaches the end "
             f"without a fall, with joint error <= {JOINT_BAR:g} deg RMS and root error <= {ROOT_BAR:g} cm RMS.", ""]
    runs = doc["runs"]
    for trial in doc["trials"]:
        lines += [f"## {trial}", "", "| feed-forward | nSample / nSave | fell | joints, deg RMS | root, cm RMS | pelvis orientation, deg RMS "
                  "| sim GRF vs plates, N/kg | s | tracks |", "|---|---|---|---|---|---|---|---|---|"]
        for v in doc["variants"]:
            for n in doc["samples"]:
                r = runs.get(f"{trial}|{v}|{n}")
                if r is None:
                    continue
                o = r["overall"]
                lines.append(f"| {v} | {n} / {save_of(n)} | {'yes at ' + format(o['tracked_s'], '.2f') + ' s' if o['fell'] else 'no'} "
                             f"| {o['joint_error_deg_rms']:.2f} | {o['root_error_cm_rms']:.2f} | {o['root_orientation_error_deg_rms']:.2f} "
                             f"| {C.fmt(o.get('grf_err_n_per_kg'), 2)} | {o['sampling_seconds']:.1f} | {'yes' if tracks(o) else 'no'} |")
        lines.append("")
    lines += ["## The paper's claim: the smallest nSample that tracks each clip", "",
              "| clip | " + " | ".join(doc["variants"]) + " | offset / ddid | claim (>= 4 x) |",
              "|---|" + "---|" * (len(doc["variants"]) + 2)]
    for trial, row in doc["smallest"].items():
        ratio = row.get("offset_over_ddid")
        verdict = "holds" if ratio is not None and ratio >= 4 else ("does not hold" if ratio is not None else "not measurable")
        lines.append(f"| {trial} | " + " | ".join(str(row.get(v) or f"> {max(doc['samples'])}") for v in doc["variants"])
                     + f" | {C.fmt(ratio, 2)} | {verdict} |")
    lines += ["", "A variant that tracks at no nSample of the sweep shows `> max`; the ratio is then not measurable.", ""]
    g = doc.get("grf_500")
    if g:
        lines += ["## Simulated floor forces against the plates (ddid feed-forward, 500 / 100)", "",
                  "| clip | simulation, N/kg | ddid's own estimate, N/kg |", "|---|---|---|"]
        for trial, v in g.items():
            lines.append(f"| {trial} | {C.fmt(v.get('simulation'), 2)} | {C.fmt(v.get('estimate'), 2)} |")
        lines.append("")
    s = doc.get("speed")
    if s:
        lines += ["## Speed", "",
                  f"One batch of {s['batch']} rollouts x {s['steps']} steps of `{s['trial']}` (the same states and controls):", "",
                  "| engine | steps/s | first call, s |", "|---|---|---|",
                  f"| MuJoCo native rollout ({s['rollout']['threads']} threads) | {s['rollout']['steps_per_second']:.0f} | {s['rollout']['first_call_s']:.2f} |",
                  f"| jax.vmap(mjx.step) | {s['mjx']['steps_per_second']:.0f} | {s['mjx']['first_call_s']:.1f} (compile) |",
                  f"| MuJoCo native rollout, batch {s['rollout_large']['batch']} (SAMCON's) | {s['rollout_large']['steps_per_second']:.0f} | |", "",
                  "The MJX batch is 4: with 16 or 64 the vmapped MJX program stalled on this CPU after compiling "
                  "(0 % CPU, no result within minutes).", "",
                  f"Faster: **{s['faster']}** (the default engine); the two end states differ by at most "
                  f"{s['max_qpos_difference']:.2e} in qpos.", ""]
    w = doc.get("wall_per_tracked_s")
    if w:
        lines += ["Wall time per second of tracked motion at 500 / 100 (ddid feed-forward): "
                  + ", ".join(f"{t}: {v:.1f} s" for t, v in w.items()) + ".", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    import ddid_jax

    ddid_jax.configure()
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--db", help="preprocessed dev database (the dev walks); without it only the synthetic walks run")
    p.add_argument("--trials", help="comma-separated clips (default: the dev walks and the synthetic walks)")
    p.add_argument("--samples", help="comma-separated nSample values (default 25,50,100,250,500,1000,2000,4000)")
    p.add_argument("--variants", help="comma-separated feed-forward variants (default all)")
    p.add_argument("--no-synthetic", action="store_true")
    p.add_argument("--reduced", action="store_true", help="nSample 100, 500, 2000 only")
    p.add_argument("--results-dir", default=str(C.REPO / "experiments" / "results"))
    p.add_argument("--resume", action="store_true")
    a = p.parse_args(argv)
    from ddid_jax.api import Database, synthetic_database
    from ddid_jax.control.run import FEEDFORWARD, control_summary, control_trial, feedforward_torques
    from ddid_jax.control.samcon import SamconConfig

    results = Path(a.results_dir)
    results.mkdir(parents=True, exist_ok=True)
    out_json, out_md = results / "control.json", results / "control.md"
    samples = [int(x) for x in C.split_list(a.samples)] if a.samples else list(REDUCED if a.reduced else SAMPLES)
    variants = C.split_list(a.variants) or list(FEEDFORWARD)
    bad = [v for v in variants if v not in FEEDFORWARD]
    if bad:
        raise SystemExit(f"unknown variant(s) {bad}; choose from {', '.join(FEEDFORWARD)}")
    synth_db = Path(tempfile.mkdtemp(prefix="ddid_control_")) / "synthetic.h5"
    trials = C.split_list(a.trials) or (([*DEV_WALKS] if a.db else []) + ([] if a.no_synthetic else [*SYNTHETIC_WALKS]))
    if not trials:
        raise SystemExit("no clips: give --db for the dev walks, or leave the synthetic walks on")
    if any(t.startswith("SyntheticValid/") for t in trials):
        synthetic_database(synth_db, motions=["walk"])

    def db_of(trial: str) -> Path:
        if trial.startswith("SyntheticValid/"):
            return synth_db
        if not a.db:
            raise SystemExit(f"{trial} needs --db")
        return Path(a.db)

    old = C.load_json(out_json) if a.resume else None
    doc = {"command": C.command_line("experiments/control.py", argv), "commit": C.git_commit(), "trials": trials,
           "variants": variants, "samples": samples, "runs": (old or {}).get("runs", {}), "torque_seconds": (old or {}).get("torque_seconds", {})}

    def write() -> None:
        doc["smallest"] = {}
        for t in trials:
            row = {}
            for v in variants:
                ok = [n for n in samples if (r := doc["runs"].get(f"{t}|{v}|{n}")) and tracks(r["overall"])]
                row[v] = min(ok) if ok else None
            if row.get("offset") and row.get("ddid"):
                row["offset_over_ddid"] = row["offset"] / row["ddid"]
            doc["smallest"][t] = row
        doc["grf_500"] = {t: {"simulation": r["overall"].get("grf_err_n_per_kg"), "estimate": r["overall"].get("estimate_grf_err_n_per_kg")}
                          for t in trials if (r := doc["runs"].get(f"{t}|ddid|500"))}
        doc["wall_per_tracked_s"] = {t: r["overall"]["wall_seconds_per_tracked_second"] for t in trials
                                     if (r := doc["runs"].get(f"{t}|ddid|500"))}
        doc["results"] = [{"trial": k.split("|")[0], "feedforward": k.split("|")[1], "samples": int(k.split("|")[2]),
                           "save": save_of(int(k.split("|")[2])), **r["overall"]} for k, r in doc["runs"].items()]
        C.write_text_atomic(out_json, json.dumps(doc, indent=1, default=float))
        C.write_text_atomic(out_md, markdown(doc))

    if "speed" not in doc or not a.resume:
        C.say("timing the rollout engines (MJX compiles first: minutes)")
        doc["speed"] = engine_speed(synth_db if SYNTHETIC_WALKS[0] in trials else db_of(trials[0]),
                                    SYNTHETIC_WALKS[0] if SYNTHETIC_WALKS[0] in trials else trials[0])
        write()
    for t in trials:
        db = db_of(t)
        with Database(db) as d:
            tr = d.load_trial(t)
        for v in variants:
            todo = [n for n in samples if f"{t}|{v}|{n}" not in doc["runs"]]
            if not todo:
                continue
            t0 = time.perf_counter()
            torques, chi = feedforward_torques(tr, v, db=db)
            doc["torque_seconds"][f"{t}|{v}"] = time.perf_counter() - t0
            for n in todo:
                c = control_trial(db, t, v, SamconConfig(samples=n, save=save_of(n)), torques=torques)
                c.estimate_chi = chi
                s = control_summary(c)
                doc["runs"][f"{t}|{v}|{n}"] = {"overall": s["overall"], "windows": len(s["windows"])}
                o = s["overall"]
                C.say(f"{t} {v} {n}/{save_of(n)}: {'fell' if o['fell'] else 'ok'}, joints {o['joint_error_deg_rms']:.2f} deg, "
                      f"root {o['root_error_cm_rms']:.2f} cm, {o['sampling_seconds']:.1f} s")
                write()
    write()
    C.say(f"wrote {out_json} and {out_md}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
