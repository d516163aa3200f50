"""Physics-based motion editing (issue 13, paper Section 6.1) over trials and edits.

    python experiments/editing.py --db dev.h5 [--trials T1,T2] [--edits E1,E2] [--results-dir experiments/results]
        [--no-synthetic] [--resume]

Edits (names for ``--edits``): ``mu0.8``, ``mu0.2``, ``mu0.1``, ``mu0.05`` (friction), ``moon``
(gravity 1.62 m/s^2), ``heavy_foot`` (10 kg at ``calcn_r``). Trials: the dev walks (Gait2354 walk1,
Rajagopal walk, Arnold 2013 walk3; prior: the database's other subjects) and, unless
``--no-synthetic``, a synthetic walk of two whole strides (2.28 s) of the 44-DOF body (1.75 m,
70 kg; prior: the embedded synthetic library; the kinematic generator's walk, not physically
valid as it is; :func:`synthetic_walk`). A trial named
``SyntheticValid/SUBJECT/TRIAL`` is a walk of the embedded library of physically valid motions
(spacetime-corrected), with the library's other subjects as the prior. Every result is checked outside the editor
(:func:`ddid_jax.edit.validity.motion_validity`: host MuJoCo inverse dynamics under the edited
physics) and written to ``editing.json`` after each edit (``--resume`` skips the edits already
there), with ``editing.md`` (one table per edit) beside it. Each edited motion is kept in
``editing_motions/`` (npz, not committed) so that ``joint_change_vs_mu0.8_deg_rms`` (the joint
angles' RMS distance from the ``mu0.8`` edit of the same trial) can be read beside
``joint_change_deg_rms`` (from the input). ``mu0.8`` is the default friction: its edit changes
no physics and is the editor's validity alone (the foot-skate filter's problem), and real motion
capture has its planted feet centimetres into or above the floor, which the validity the issue
asks for moves the joints to fix whatever the edit; the distance from it is the edit's own
change.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

import ddid_jax

DEV_WALKS = ("OpenSimGait2354_Walk/subject01/walk1", "Rajagopal2016_Walk/subject_walk/walk", "Arnold2013_Walk/subject02/walk3")
SYNTHETIC = "synthetic/skeleton44/walk"
EDITS = ("mu0.8", "moon", "heavy_foot", "mu0.2", "mu0.1", "mu0.05")
REFERENCE = "mu0.8"


def synthetic_walk(model, strides: int = 2):
    """The synthetic trial: the kinematic generator's walk at 1.2 m/s at about 1.2 m/s (adjusted so that ``strides``
    strides take a whole number of frames) over exactly ``strides`` whole strides (its last frame exactly ``strides`` periods after its first, so the clip
    starts and ends in the same phase: the clip's change of vertical momentum, which enters the
    mean vertical GRF, is that of a periodic gait, ~0, and a heavy foot's mean GRF rise is its
    weight; a 2 s clip ends mid-stride with the shoe moving)."""
    from ddid_jax.synth.gait import stride_length
    from ddid_jax.synth.walking import walk

    fps = 100.0
    period = stride_length(model, 1.2) / 1.2  # 1.14 s for this body; the period goes as speed^-1/2
    frames = round(strides * period * fps)  # a whole number of frames per `strides` strides
    speed = 1.2 * (strides * period * fps / frames) ** 2
    return walk(model, speed=speed, duration_s=(frames + 1) / fps, fps=fps)


def make_edit(name: str):
    from ddid_jax.edit.editor import AddedMass, Edit

    if name.startswith("mu"):
        return Edit(mu=float(name[2:]))
    if name == "moon":
        return Edit(gravity=(0.0, -1.62, 0.0))
    if name == "heavy_foot":
        return Edit(added_mass=(AddedMass("calcn_r", 10.0),))
    raise SystemExit(f"unknown edit {name!r}; choose from {', '.join(EDITS)}")


def picture(out: Path, folder: str, trial: str, name: str, result, summary: dict) -> str | None:
    """A still of the result beside its input at mid-clip (``ddid render --compare-input``: the
    input with its data-driven contact under the edit, left; the edit, right), as
    ``out/folder/<trial>__<name>.png``; the path relative to ``out``, or None without a headless
    OpenGL backend (the report then says so)."""
    import tempfile

    from ddid_jax.edit.run import write_edit_result
    from ddid_jax.errors import InputError
    from ddid_jax.render import gl_backend, render_result

    try:
        gl_backend()
    except InputError:
        return None
    rel = f"{folder}/{trial.replace('/', '__')}__{name}.png"
    (out / folder).mkdir(parents=True, exist_ok=True)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            h5 = write_edit_result(Path(tmp) / "edit.h5", result, summary)
            t = np.asarray(result.time)
            render_result(h5, out / rel, compare_input=True, still=0.5 * float(t[-1] - t[0]), width=400, height=300)
    except Exception as exc:  # noqa: BLE001 - a picture is optional: the edit's numbers are kept
        print(f"  no picture: {type(exc).__name__}: {exc}", flush=True)
        return None
    return rel


def pictures_markdown(rows: list[dict], caption: str) -> list[str]:
    """The report's lines for the rows' ``picture`` entries (a table of images)."""
    pics = [(r["trial"], r["picture"]) for r in rows if r.get("picture")]
    if not pics:
        return []
    return ["", caption, "", "| trial | input (left) and result (right), mid-clip |", "|---|---|",
            *[f"| {t} | ![{t}]({p}) |" for t, p in pics]]


def swing_hip(result) -> dict:
    """The right hip flexion torque over the right foot's swing frames (its mean and the peak of
    its magnitude, N m), and a rigid-body estimate of what a load at ``calcn_r``'s origin asks of
    that hip: ``((p_load - p_hip) x m (a_load - g)) . axis`` per kilogram of load, with ``p`` from
    the motion's host kinematics, ``a_load`` its central second difference and ``axis`` the hip
    flexion joint's world axis (the torque that accelerates and holds up the load alone; the rest
    of the leg's dynamics changes too). ``rigid_per_kg_mean`` is its mean over the same frames."""
    import mujoco

    model = result.model
    m = model.mj_model
    names = list(model.coordinate_names)
    act = [names[i] for i in model.actuated_index]
    if "hip_flexion_r" not in act:
        return {}
    tau = np.asarray(result.tau)[:, act.index("hip_flexion_r")]
    swing = ~np.asarray(result.contact, bool)[:, 0]
    swing[[0, -1]] = False
    if swing.sum() < 3:
        return {}
    jid = next(j for j in range(m.njnt) if f":hip_flexion_r:" in (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) or ""))
    foot = model.body_id("calcn_r")
    data = mujoco.MjData(m)
    qpos = model.cmap.host_qpos(np.asarray(result.q))
    p_load, p_hip, axis = (np.empty((qpos.shape[0], 3)) for _ in range(3))
    for t in range(qpos.shape[0]):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, data)
        p_load[t], axis[t] = data.xpos[foot], data.xaxis[jid]
        p_hip[t] = data.xanchor[jid]
    dt = float(np.mean(np.diff(result.time)))
    acc = np.zeros_like(p_load)
    acc[1:-1] = (p_load[2:] - 2 * p_load[1:-1] + p_load[:-2]) / dt**2
    g = np.asarray(model.gravity, float)
    demand = np.einsum("ti,ti->t", np.cross(p_load - p_hip, acc - g), axis)  # per kg of load
    return {"tau_mean_n_m": float(tau[swing].mean()), "tau_peak_n_m": float(np.abs(tau[swing]).max()),
            "rigid_per_kg_mean_n_m": float(demand[swing].mean()), "frames": int(swing.sum())}


def _motion_file(out: Path, trial: str, edit_name: str) -> Path:
    return out / "editing_motions" / f"{trial.replace('/', '__')}__{edit_name}.npz"


def run_one(db: str | None, trial: str, edit_name: str, out: Path | None = None) -> dict:
    from ddid_jax.edit.editor import edit_motion
    from ddid_jax.edit.run import edit_summary, edit_trial
    from ddid_jax.edit.validity import joint_change_deg

    edit = make_edit(edit_name)
    t0 = time.perf_counter()
    if trial == SYNTHETIC:
        from ddid_jax.model.skeleton import skeleton44

        model = skeleton44(1.75, 70.0)
        mot = synthetic_walk(model)
        result = edit_motion(model, mot.time, mot.q, mot.contact, ddid_jax.default_prior().data(model), edit, height_m=1.75)
    elif trial.startswith("SyntheticValid/"):  # a physically valid library walk; prior: the library's other subjects
        result = edit_trial(ddid_jax.default_prior().source, trial, edit)
    else:
        result = edit_trial(db, trial, edit)
    s = edit_summary(result, trial)
    s["edit_name"] = edit_name
    s["wall_s"] = time.perf_counter() - t0
    s["output"]["swing_hip_flexion"] = swing_hip(result)
    if out is not None:
        s["picture"] = picture(out, "editing_pictures", trial, edit_name, result, s)
        f = _motion_file(out, trial, edit_name)
        f.parent.mkdir(parents=True, exist_ok=True)
        np.savez(f, q=result.q, input_q=result.input_q)
        ref = _motion_file(out, trial, REFERENCE)
        if ref.is_file() and edit_name != REFERENCE:
            s["output"][f"joint_change_vs_{REFERENCE}_deg_rms"] = joint_change_deg(result.model, result.q, np.load(ref)["q"])
    return s


def _f(x, fmt=".2f"):
    if isinstance(x, list):
        return "/".join(_f(v, fmt) for v in x)
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def _velocities(results: list[dict]) -> str:
    """The sentence saying which velocity differences the results' edits were solved with
    (``velocity_differences`` of their JSON; results without it were solved before the option
    existed, with the paper's backward differences)."""
    schemes = sorted({r.get("velocity_differences", "backward") for r in results})
    if len(schemes) == 1:
        return f"Velocities of the edited motion: {schemes[0]} differences (`EditConfig.velocity`)."
    per = ", ".join(f"{r['trial']} {r.get('edit_name', '')}: {r.get('velocity_differences', 'backward')}" for r in results)
    return f"Velocities of the edited motion (`EditConfig.velocity`) differ between results: {per}."


def write_markdown(path: Path, results: list[dict]) -> None:
    lines = ["# Motion editing (issue 13)", "",
             "Written by `python experiments/editing.py`; every number measured outside the editor "
             "(host MuJoCo inverse dynamics of the edited motion with its contact, under the edited physics). "
             "`in`/`out`: the input motion with its data-driven contact under the edited physics / the edited motion. "
             "Joint change: RMS from the input, and in brackets from the trial's `mu0.8` edit (the default friction: no "
             "physics changed, the motion only made valid, its planted feet put on the floor). " + _velocities(results), ""]
    for edit in EDITS:
        rows = [r for r in results if r.get("edit_name") == edit]
        if not rows:
            continue
        lines += [f"## {edit}", "",
                  "| trial | result | root F % BW mean / max (in -> out) | peak friction r/l (in -> out) | cone out | COP out | slip mm/frame | penetration mm | float mm | joint change deg (vs mu0.8) | root change cm | mean vGRF N (in -> out) | step m | cadence /min | Froude | s |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            i, o = r["input"], r["output"]
            lines.append(
                f"| {r['trial']} | {r['result']} | {_f(i['root_residual_force_pct_bw_mean'])} / {_f(i['root_residual_force_pct_bw_max'])} -> "
                f"{_f(o['root_residual_force_pct_bw_mean'])} / {_f(o['root_residual_force_pct_bw_max'])} | "
                f"{_f(i['peak_friction_ratio'], '.3f')} -> {_f(o['peak_friction_ratio'], '.3f')} | {_f(o['cone_violation_frac'], '.3f')} | "
                f"{_f(o['cop_outside_frac'], '.3f')} | {_f(o['slip_mm_per_frame'])} | {_f(o['penetration_mm'])} | {_f(o['float_mm'])} | "
                f"{_f(o['joint_change_deg_rms'])} ({_f(o.get(f'joint_change_vs_{REFERENCE}_deg_rms'))}) | {_f(o['root_change_cm_rms'])} | {_f(i['mean_vertical_grf_n'], '.1f')} -> {_f(o['mean_vertical_grf_n'], '.1f')} | "
                f"{_f(i['step_length_m'], '.3f')} -> {_f(o['step_length_m'], '.3f')} | {_f(i['cadence_steps_per_min'], '.1f')} -> {_f(o['cadence_steps_per_min'], '.1f')} | "
                f"{_f(o['froude'], '.3f')} | {_f(r['wall_s'], '.0f')} |"
            )
        lines.append("")
        if edit == "heavy_foot":
            lines += _heavy_rise_lines(rows, results)
        lines += pictures_markdown(rows, f"Pictures of `{edit}` (`ddid render --compare-input --still`; each foot's "
                                         "force as an arrow from its COP, one body weight per metre):") + [""]
    path.write_text("\n".join(lines) + "\n")


HEAVY_KG = 10.0


def _heavy_rise_lines(rows: list[dict], results: list[dict]) -> list[str]:
    """The heavy foot's mean vertical GRF rise over the same trial's ``mu0.8`` edit (both valid
    motions, both keeping the input's ends), against the added weight ``10 kg x g``."""
    ref = {r["trial"]: r for r in results if r.get("edit_name") == REFERENCE and "error" not in r}
    out = []
    for r in rows:
        base = ref.get(r["trial"])
        if base is None:
            continue
        g = abs(float(np.linalg.norm(r.get("gravity", (0.0, -9.81, 0.0)))))
        rise = r["output"]["mean_vertical_grf_n"] - base["output"]["mean_vertical_grf_n"]
        want = HEAVY_KG * g
        out.append(f"- {r['trial']}: mean vertical GRF rises by {rise:.1f} N over its `{REFERENCE}` edit, against"
                   f" {want:.1f} N for 10 kg ({100 * (rise - want) / want:+.1f} %)")
        h, h0 = r["output"].get("swing_hip_flexion") or {}, base["output"].get("swing_hip_flexion") or {}
        if h and h0:
            est = HEAVY_KG * h["rigid_per_kg_mean_n_m"]
            out.append(f"  - right swing-phase hip flexion torque: mean {h0['tau_mean_n_m']:.2f} -> {h['tau_mean_n_m']:.2f} N m "
                       f"({h['tau_mean_n_m'] - h0['tau_mean_n_m']:+.2f}; peak |tau| {h0['tau_peak_n_m']:.1f} -> "
                       f"{h['tau_peak_n_m']:.1f}); the rigid-body demand of the 10 kg load alone about the hip "
                       f"(`swing_hip`): {est:+.2f} N m over the same {h['frames']} frames")
    return out + [""] if out else out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--db", help="preprocessed database of the dev data (ddid import + ddid preprocess)")
    p.add_argument("--trials", help="comma-separated trials (default: the dev walks and the synthetic walk)")
    p.add_argument("--edits", help=f"comma-separated edits (default: {','.join(EDITS)})")
    p.add_argument("--results-dir", default="experiments/results")
    p.add_argument("--no-synthetic", action="store_true")
    p.add_argument("--resume", action="store_true", help="skip the trial/edit pairs already in editing.json")
    a = p.parse_args(argv)
    ddid_jax.configure()
    out = Path(a.results_dir)
    out.mkdir(parents=True, exist_ok=True)
    js = out / "editing.json"
    trials = a.trials.split(",") if a.trials else ([t for t in DEV_WALKS] if a.db else []) + ([] if a.no_synthetic else [SYNTHETIC])
    edits = a.edits.split(",") if a.edits else list(EDITS)
    for e in edits:
        make_edit(e)
    results = json.loads(js.read_text())["results"] if a.resume and js.is_file() else []
    done = {(r["trial"], r["edit_name"]) for r in results}
    from ddid_jax.evaluation.protocols import write_json_atomic

    for edit in edits:
        for trial in trials:
            if (trial, edit) in done:
                continue
            if trial != SYNTHETIC and not trial.startswith("SyntheticValid/") and not a.db:
                raise SystemExit("--db is needed for the database trials")
            print(f"{trial}: {edit} ...", flush=True)
            try:
                r = run_one(a.db, trial, edit, out)
            except Exception as exc:  # noqa: BLE001 - reported, the others still run
                r = {"trial": trial, "edit_name": edit, "error": f"{type(exc).__name__}: {exc}"}
                print(f"  failed: {r['error']}", flush=True)
            else:
                o = r["output"]
                print(f"  {r['result']}: root {o['root_residual_force_pct_bw_mean']:.2f}/{o['root_residual_force_pct_bw_max']:.2f} % BW, "
                      f"friction {_f(o['peak_friction_ratio'], '.3f')}, slip {o['slip_mm_per_frame']:.2f} mm, "
                      f"change {o['joint_change_deg_rms']:.2f} deg, {r['wall_s']:.0f} s", flush=True)
            results.append(r)
            write_json_atomic(js, {"command": "python " + " ".join([sys.argv[0]] + (argv or sys.argv[1:])), "results": results})
            write_markdown(out / "editing.md", [x for x in results if "error" not in x])
    return 0


if __name__ == "__main__":
    sys.exit(main())
