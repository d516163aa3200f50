"""The ``ddid`` command line.

Every command exits non-zero with one clear line on error (``ddid: error: ...``); a database
is only ever replaced atomically, so an interrupted or failed command leaves it as it was.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

from ddid_jax.errors import DDIDError

__all__ = ["build_parser", "main", "run"]


def _console():
    from rich.console import Console

    return Console(stderr=False, highlight=False, soft_wrap=True)


def cmd_import(args: argparse.Namespace) -> int:
    from ddid_jax.io.importer import discover_trials

    con = _console()
    db = _import_target(args)
    trials, skipped = discover_trials(args.dir)
    return _import_found(con, args, db, trials, skipped, source=str(Path(args.dir).resolve()))


def cmd_import_b3d(args: argparse.Namespace) -> int:
    from ddid_jax.estimate import check_output_path
    from ddid_jax.io.b3d import read_b3d, write_opensim_folder
    from ddid_jax.io.importer import discover_trials

    con = _console()
    db = _import_target(args)
    files = Path(args.files) if args.files else db.with_name(f"{Path(args.b3d).stem}_opensim")
    check_output_path(files, "OpenSim files", folder=True)
    subject = read_b3d(args.b3d)  # before anything is written
    con.print(f"{args.b3d}: {len(subject.trials)} trial(s), {subject.mass_kg:g} kg, {subject.height_m:g} m; "
              + ", ".join(f"{t.name} ({t.time.size} frames, {t.pass_type.lower()} pass, {t.plate_force.shape[1]} plates)"
                          for t in subject.trials))
    write_opensim_folder(subject, files, dataset=args.dataset, subject_name=args.subject)
    con.print(f"wrote the model, coordinates and plates as OpenSim files in {files}/ (the database's trials point at them)")
    trials, skipped = discover_trials(files)
    return _import_found(con, args, db, trials, skipped, source=str(Path(args.b3d).resolve()))


def _import_target(args: argparse.Namespace) -> Path:
    db = Path(args.db)
    if db.is_dir() or not db.parent.is_dir():
        raise DDIDError(f"{db}: cannot write the database here (a folder, or its folder does not exist)")
    if db.exists() and not args.overwrite:
        from ddid_jax.io.database import MotionDatabase

        MotionDatabase(db).close()  # a file to add to must be a database this version reads: checked first
    return db


def _import_found(con, args: argparse.Namespace, db: Path, trials, skipped, source: str) -> int:
    """The import of discovered trials into ``db`` (``ddid import`` and ``ddid import-b3d``)."""
    from rich.progress import Progress

    from ddid_jax.io.database import update_database, write_database
    from ddid_jax.io.importer import ImportOptions, import_trials

    for name, why in skipped:
        con.print(f"skipped {name}: {why}")
    if not trials:
        if skipped:
            why = "; ".join(f"{n}: {r}" for n, r in skipped[:2]) + (f" (and {len(skipped) - 2} more above)" if len(skipped) > 2 else "")
            raise DDIDError(f"no trial could be imported, the database was not written: {why}")
        raise DDIDError(f"{source}: no trial found (a trials.csv manifest, or DATASET/SUBJECT folders with an .osim "
                        "model and .mot files)")
    cutoff = "auto" if args.cutoff_hz is None else (None if args.cutoff_hz <= 0 else args.cutoff_hz)
    opts = ImportOptions(fps=args.fps, cutoff_hz=cutoff, derivatives=args.derivatives)
    import dataclasses

    from ddid_jax.io.journal import Journal, file_identity

    journal = Journal(db, "import", {"dir": source, "options": dataclasses.asdict(opts),
                                     "overwrite": bool(args.overwrite), "db": file_identity(db)}, resume=args.resume)
    if journal.stale and not args.resume:
        con.print("an interrupted import's checkpoints were discarded (pass --resume to continue one)")
    elif journal.stale:
        con.print("--resume: the checkpoints beside the database are of other work (other files, options or "
                  "database); starting over")
    with Progress(console=con, transient=True) as prog:
        task = prog.add_task("importing", total=len(trials))

        def report(tf, rec, rep, err):
            prog.advance(task)
            if err:
                con.print(f"skipped {tf.name}: {err}")
            elif rep.get("resumed"):
                con.print(f"resumed {tf.name}: imported before the interruption")
            elif not rep["force_plates"]:
                con.print(
                    f"imported {tf.name}: {tf.category}, {rep['frames']} frames at {rep['fps']:g} fps "
                    f"(file {rep['raw_fps']:.4g} Hz, low-pass {rep['cutoff_hz']} Hz), kinematics only: "
                    "no force plates (it can be solved, not scored; the prior does not learn from it)"
                )
            else:
                plates = ", ".join(
                    sorted({f"{a['plate']}->{a['foot']}" for a in rep["plate_assignment"]})
                )
                flag = f", {rep['flagged_bouts']} bouts far from both feet" if rep["flagged_bouts"] else ""
                con.print(
                    f"imported {tf.name}: {tf.category}, {rep['frames']} frames at {rep['fps']:g} fps "
                    f"(file {rep['raw_fps']:.4g} Hz, low-pass {rep['cutoff_hz']} Hz), plates {plates}{flag}"
                )

        subjects, records, failed = import_trials(trials, opts, on_result=report, journal=journal)
    if not records:
        journal.finish()
        why = [f"{name}: {reason}" for name, reason in [*skipped, *failed]]
        more = f" (and {len(why) - 2} more above)" if len(why) > 2 else ""
        raise DDIDError("no trial could be imported, the database was not written: " + "; ".join(why[:2]) + more)
    if db.exists() and not args.overwrite:
        update_database(db, subjects=subjects, trials=records, replace=True)
    else:
        write_database(db, subjects, records, overwrite=True)
    journal.finish()
    con.print(f"{len(records)} trial(s) imported into {db}; {len(failed) + len(skipped)} skipped"
              + (f" ({journal.resumed} taken from the interrupted run)" if journal.resumed else ""))
    return 0


def cmd_list(args: argparse.Namespace) -> int:
    from ddid_jax.io.database import MotionDatabase

    with MotionDatabase(args.db) as db:
        for line in db.summary_lines():
            print(line)
    return 0


def cmd_compare_id(args: argparse.Namespace) -> int:
    from ddid_jax.evaluation.compare_id import compare_database
    from ddid_jax.io.database import MotionDatabase

    con = _console()

    def show(name, errs):
        worst = max(errs.items(), key=lambda kv: kv[1].rmse_pct_peak)
        con.print(
            f"{name}: {len(errs)} coordinates, worst {worst[0]} {worst[1].rmse_pct_peak:.2f} % of peak "
            f"({worst[1].rmse_n_m:.3g} {'N' if worst[0].endswith(('_tx', '_ty', '_tz')) else 'N m'})"
        )

    if args.json:
        from ddid_jax.estimate import check_output_path

        check_output_path(args.json, "JSON")
    with MotionDatabase(args.db) as db:
        result = compare_database(db, trim_s=args.trim_s, on_trial=show)
    if not result["trials"]:
        raise DDIDError(f"{args.db}: no trial has an OpenSim ID output to compare with")
    if args.json:
        from ddid_jax.evaluation.protocols import write_json_atomic

        write_json_atomic(args.json, result)  # strict JSON: NaN -> null
        con.print(f"wrote {args.json}")
    return 0


def cmd_preprocess(args: argparse.Namespace) -> int:
    from ddid_jax.preprocess.pipeline import preprocess_database

    from ddid_jax.io.journal import Journal

    from ddid_jax.estimate import check_output_path

    con = _console()
    if args.json:
        check_output_path(args.json, "JSON")  # before the work: a bad place would lose it
    try:
        result = preprocess_database(args.db, on_event=con.print, resume=args.resume)
    except DDIDError:
        Journal.discard(args.db, "preprocess")
        raise
    if args.json:
        from ddid_jax.evaluation.protocols import write_json_atomic

        write_json_atomic(args.json, result)  # strict JSON: NaN -> null
        con.print(f"wrote {args.json}")
    con.print(f"preprocessed {len(result['trials'])} trial(s) in {result['timing_s']['total']:.1f} s; results stored in {args.db}")
    return 0


def _solve_result_file(path: Path, out, meta: dict, trial) -> None:
    """Writes one solve (``TrialOutcome``) of the database trial ``trial`` (an
    :class:`ddid_jax.api.Trial`: its motion and body go in too, :mod:`ddid_jax.io.results`) to
    HDF5, atomically (temporary sibling + rename).

    A trial without force plates (``out.truth`` None) has no ``chi_measured``,
    ``tau_ground_truth`` or ``scored_mask``; its attributes say ``scored`` False and why."""
    import h5py
    import numpy as np

    from ddid_jax.io.database import atomic_write
    from ddid_jax.io.records import CHI_FIELDS, FEET
    from ddid_jax.io.results import write_body

    if path.is_dir() or not path.parent.is_dir():
        raise DDIDError(f"{path}: cannot write here (a folder, or its folder does not exist)")
    est, truth, rec = out.estimate, out.truth, out.record

    def scalar(v):
        return np.nan if v is None else v

    def fill(f: h5py.File) -> None:
        f.attrs.update({"format": "ddid_jax.solve", "version": 2, "chi_fields": list(CHI_FIELDS), "feet": list(FEET)})
        f.attrs.update({k: v for k, v in meta.items() if v is not None})
        f["time"] = out.time
        f["q"] = trial.q
        f["qdd"] = trial.qdd
        f["coordinate_names"] = np.array(list(trial.model.coordinate_names), dtype=h5py.string_dtype())
        f["cop_height"] = np.asarray(est.cop_height, np.float64)
        write_body(f, trial.model)
        f["chi"] = est.chi
        f["tau"] = est.tau
        f["root_residual"] = est.root_residual
        f["contact"] = out.contact
        f["actuated_names"] = np.array(list(est.coordinate_names), dtype=h5py.string_dtype())
        if truth is not None:
            f["chi_measured"] = truth.chi
            f["tau_ground_truth"] = truth.tau
            f["scored_mask"] = truth.mask
        if est.stage1_failed is not None:
            f["stage1_failed"] = est.stage1_failed
        if est.chi_std is not None:  # the posterior bands (ddid_jax.solver.uncertainty)
            f["chi_std"] = est.chi_std
            if est.tau_std is not None:
                f["tau_std"] = est.tau_std
        for k, v in est.arrays.items():  # method-specific outputs (spacetime: its optimised motion)
            f[k] = v
        g = f.create_group("metrics")
        for k, v in rec.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool) or v is None:
                g.attrs[k] = scalar(v)
            elif isinstance(v, (str, bool)):  # text, and "scored"
                g.attrs[k] = v
            elif k == "tau_rmse_per_joint" or (k.startswith("coverage_") or k == "band_calibration") and isinstance(v, dict):
                gj = g.create_group(k)
                gj.attrs.update({j: scalar(x) for j, x in v.items()})
            elif k == "breakdown_s":
                g.create_group(k).attrs.update({j: float(x) for j, x in v.items()})

    atomic_write(path, fill)


def cmd_solve(args: argparse.Namespace) -> int:
    from ddid_jax.evaluation.protocols import Evaluation, check_methods

    from ddid_jax.estimate import check_output_path

    con = _console()
    check_output_path(args.out, "result")  # before the work
    method = check_methods([args.method])[0]
    protocol = {"trial": "leave-trial-out", "subject": "leave-subject-out", "category": "leave-category-out"}[args.exclude]
    with Evaluation(args.db, protocol, labels=args.labels, on_event=lambda e: con.print(e.message),
                    reference=args.reference_torques) as ev:
        ev.test_trials([args.trial])
        out = ev.run(args.trial, method)
    from ddid_jax.api import Database

    with Database(args.db) as d:
        trial = d.load_trial(args.trial)  # its motion and body go into the result (ddid export reads them)
    if "error" in out.record:
        raise DDIDError(f"{args.trial}: {method} failed: {out.record['error']}")
    rec = out.record
    meta = {
        "trial": args.trial, "method": method, "exclude": args.exclude, "protocol": protocol,
        "labels": args.labels, "reference_torques": args.reference_torques, "db": str(args.db),
        "category": rec["category"], "subject": rec["subject"],
        "mass_kg": rec["mass_kg"], "stage2_result": rec.get("stage2_result"),
        "scored": bool(rec.get("scored", True)), "not_scored_reason": rec.get("not_scored_reason"),
    }
    if not meta["scored"]:
        meta["labels"] = rec["labels"]  # the kinematics' labels: there are no plates to take them from
    _solve_result_file(Path(args.out), out, meta, trial)
    from ddid_jax.evaluation.protocols import outcome_line

    con.print(outcome_line(out))
    con.print(f"wrote {args.out}")
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from ddid_jax.evaluation.protocols import check_methods, evaluate

    con = _console()
    methods = check_methods(args.methods)
    protocol = args.protocol or ("test-db" if args.test_db else None)
    if protocol is None:
        raise DDIDError("--protocol is required (leave-trial-out, leave-subject-out, leave-category-out, test-db)")
    trials = args.trials.split(",") if args.trials else None
    json_dir = Path(args.json).parent
    if not json_dir.is_dir():
        raise DDIDError(f"{args.json}: folder {str(json_dir)!r} does not exist")
    cols = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*cols, console=con, transient=True) as prog:
        task = prog.add_task("evaluating", total=None)

        def show(e):
            if e.kind == "start":
                prog.update(task, total=e.total * len(methods), description=f"{e.trial} {e.method}")
            elif e.kind == "done":
                prog.advance(task)
                con.print(e.message)
            elif e.kind == "prior":
                prog.update(task, description=e.message)
                con.print(e.message)

        result = evaluate(
            args.db, protocol, methods, test_db=args.test_db, trials=trials, labels=args.labels,
            on_event=show, json_path=args.json, report_dir=args.report,
            command=getattr(args, "command_line", None), resume=args.resume, reference=args.reference_torques,
        )
    for m, d in result["methods"].items():
        o = d["overall"]

        def f(k, fmt=".3f"):
            return "n/a" if o.get(k) is None else format(o[k], fmt)

        unscored = f", {o['not_scored']} not scored (no force plates)" if o.get("not_scored") else ""
        con.print(
            f"{m} overall ({o['trials']} trial(s), {o['failed']} failed{unscored}): grf {f('grf_err_n_per_kg')} N/kg, "
            f"cop {f('cop_err_cm', '.2f')} cm, tau_hka {f('tau_hka_rmse_n_m_per_kg')} N m/kg, "
            f"root {f('root_residual_pct_bw', '.2f')} %BW, friction {f('friction_violation_frac')}, "
            f"{f('seconds_per_frame', '.4f')} s/frame"
        )
    con.print(f"wrote {args.json}" + (f" and {Path(args.report) / 'report.md'}" if args.report else ""))
    return 0


def cmd_estimate(args: argparse.Namespace) -> int:
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    from ddid_jax.estimate import check_output_path, estimate_kinematics, write_report, write_result

    con = _console()
    # every output place is checked before the work starts; nothing is written unless all succeeds
    out = check_output_path(args.out, "result")
    if out.suffix.lower() not in (".h5", ".hdf5"):
        raise DDIDError(f"{args.out}: the result file is HDF5; give --out a name ending in .h5")
    js = None if args.json is None else check_output_path(args.json, "JSON")
    rep = None if args.report is None else check_output_path(args.report, "report", folder=True)
    osim = None if args.opensim is None else check_output_path(args.opensim, "OpenSim", folder=True)
    if args.external_loads and not args.grf:
        raise DDIDError("--external-loads goes with --grf")
    if osim is not None and not str(args.model).lower().endswith(".osim"):
        raise DDIDError("--opensim needs an OpenSim .osim model")
    model = args.model
    if model == "skeleton44":  # the package's 44-DOF body, built for this subject
        if args.height is None or args.mass is None:
            raise DDIDError("--model skeleton44 needs the subject's --height M and --mass KG")
        from ddid_jax.api import _positive
        from ddid_jax.model.skeleton import skeleton44

        model = skeleton44(_positive(args.height, "--height"), _positive(args.mass, "--mass"))
    with Progress(SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(), console=con, transient=True) as prog:
        task = prog.add_task("starting", total=None)
        result = estimate_kinematics(
            model, args.kinematics, mass_kg=args.mass, height_m=args.height, prior=args.prior,
            prior_exclude=args.prior_exclude.split(",") if args.prior_exclude else None, method=args.method,
            grf=args.grf, external_loads=args.external_loads, floor_height_m=args.floor_height, name=args.name,
            category=args.category, on_stage=lambda text: prog.update(task, description=text),
            cutoff_hz="auto" if args.cutoff_hz is None else (None if args.cutoff_hz <= 0 else args.cutoff_hz),
        )
        prog.update(task, description="writing")
        s = result.summary()
        if osim is not None:  # first: it refuses what OpenSim could not take (e.g. non-finite torques)
            from ddid_jax.io.opensim_export import write_opensim

            write_opensim(osim, args.model, result.trial.model, result.trial.time, result.trial.q, result.estimate)
        write_result(out, result)
        if js is not None:
            from ddid_jax.evaluation.protocols import write_json_atomic

            write_json_atomic(js, s)
        if rep is not None:
            write_report(rep, result)
    con.print(
        f"{s['trial']}: {s['method']} on {s['frames']} frames, prior {s['prior'] or 'none'}; {s['floor']}; "
        f"contact frames r {s['contact_frames']['r']}, l {s['contact_frames']['l']}; "
        f"solve {result.seconds['solve_s']:.1f} s of {result.seconds['total_s']:.1f} s"
    )
    step = float(result.trial.record.attrs.get("raw_time_resampled_from_s", -1.0))
    if step > 0:
        con.print(f"the motion's time stamps are not evenly spaced: resampled at its mean step {step:.6g} s before filtering")
    st = s.get("stats") or {}
    if st.get("clip_prior_weight") is not None and st["clip_prior_weight"] < 1.0:
        con.print(
            f"the motion is unlike the prior's (median distance {st['query_distance_median']:.1f} standard deviations): "
            f"prior weight x{st['clip_prior_weight']:.3g}, physics decides"
        )
    if s["failed_frames"]:
        con.print(f"FAILED {s['failed_frames']} frame(s): " + "; ".join(s["failure_reasons"] or ["see status"]))
    if s["scored"]:
        con.print(
            f"against the plates: grf {s['grf_err_n_per_kg']:.3f} N/kg, cop {s['cop_err_cm']:.2f} cm, "
            f"tau_hka {s['tau_hka_rmse_n_m_per_kg']:.3f} N m/kg, root {s['root_residual_pct_bw']:.2f} %BW, "
            f"floor error {100 * s['floor_height_error_m']:.2f} cm, contact agreement {s['contact_agreement']:.3f}"
        )
    written = [str(out)] + [str(p) for p in (js, rep, osim) if p is not None]
    con.print("wrote " + ", ".join(written))
    return 0


def _parse_added_mass(items: list[str] | None):
    from ddid_jax.edit.editor import AddedMass

    out = []
    for it in items or []:
        body, sep, kg = it.rpartition(":")
        if not sep or not body:
            raise DDIDError(f"--add-mass {it!r}: give BODY:KG (e.g. calcn_r:10)")
        try:
            value = float(kg)
        except ValueError:
            raise DDIDError(f"--add-mass {it!r}: {kg!r} is not a number of kg") from None
        out.append(AddedMass(body=body, kg=value))
    return tuple(out)


def _edit_progress(con, run):
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    with Progress(SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(), console=con, transient=True) as prog:
        task = prog.add_task("starting", total=None)
        return run(lambda text: prog.update(task, description=text))


def _edit_outputs(args, con, result, summary) -> None:
    from ddid_jax.edit.run import write_edit_opensim, write_edit_result
    from ddid_jax.evaluation.protocols import write_json_atomic

    if args.opensim is not None:  # first: it refuses what OpenSim could not take (e.g. non-finite torques)
        write_edit_opensim(args.opensim, result)
        if result.velocity == "backward":
            con.print("  note: OpenSim's ID tool differentiates a spline (central velocities); the paper's backward "
                      "velocities are half a frame late for it, so its velocity-dependent torques differ by a few "
                      "% of their peak: solve with --velocity central for an edit that OpenSim reproduces")
    write_edit_result(args.out, result, summary)
    write_json_atomic(args.json, summary)
    i, o = summary["input"], summary["output"]
    added = ", ".join(f"{a['kg']:g} kg at {a['body']}" for a in summary["added_mass"]) or "nothing"
    gravity = ", ".join(f"{g:g}" for g in summary["gravity"])
    con.print(
        f"{summary['trial']}: mu {summary['mu']:g}, gravity {gravity}, added {added}; "
        f"optimiser {summary['result']} in {sum(w['steps'] for w in summary['windows'])} steps, {o['seconds']:.1f} s"
    )
    for name, v in (("input ", i), ("output", o)):
        con.print(
            f"  {name}: root residual {v['root_residual_force_pct_bw_mean']:.2f} % BW mean, "
            f"{v['root_residual_force_pct_bw_max']:.2f} max; peak friction r {v['peak_friction_ratio'][0]:.3f} "
            f"l {v['peak_friction_ratio'][1]:.3f}; slip {v['slip_mm_per_frame']:.2f} mm/frame; "
            f"joint change {v['joint_change_deg_rms']:.2f} deg"
        )
    con.print(f"wrote {args.out}, {args.json}" + (f", {args.opensim}/ (OpenSim)" if args.opensim is not None else ""))


_OPENSIM_EDIT_HELP = ("folder for OpenSim files of the result: model.osim (with the edit's gravity and masses), motion.mot, "
                      "grf.mot, external_loads.xml, torques.sto")
_VELOCITY_HELP = ("velocities of the edited motion: central differences (default: physically valid for the motion as a "
                  "smooth curve, what OpenSim checks) or backward differences (the paper's)")


def _check_edit_outputs(args):
    from ddid_jax.estimate import check_output_path

    out = check_output_path(args.out, "result")
    if out.suffix.lower() not in (".h5", ".hdf5"):
        raise DDIDError(f"{args.out}: the result file is HDF5; give --out a name ending in .h5")
    check_output_path(args.json, "JSON")
    if out.resolve() == Path(args.db).resolve():
        raise DDIDError("--out must not be the database")
    if args.opensim is not None:
        check_output_path(args.opensim, "OpenSim", folder=True)
        _check_trial_osim(args.db, args.trial)


def _check_trial_osim(db, trial) -> None:
    """``--opensim`` of an edit needs the trial's model to come from an .osim that still exists
    (checked before the edit runs, so that nothing is written when it cannot be exported)."""
    from ddid_jax.api import Database

    if not Path(db).is_file():
        return  # the edit itself says so
    with Database(db) as d:
        if trial not in d.trial_names():
            return
        model = d.load_trial(trial).model
    source = str(model.spec.source or "")
    if not source.lower().endswith(".osim"):
        raise DDIDError(f"--opensim needs the trial's OpenSim model, and {trial!r} has none ({model.name})")
    if not Path(source).is_file():
        raise DDIDError(f"--opensim: the trial's OpenSim model {source} is not there any more")


def cmd_edit(args: argparse.Namespace) -> int:
    import math

    from ddid_jax.edit.editor import Edit, EditConfig
    from ddid_jax.edit.run import edit_summary, edit_trial

    con = _console()
    _check_edit_outputs(args)
    mu = 0.8 if args.friction is None else args.friction
    if not (math.isfinite(mu) and mu > 0):
        raise DDIDError(f"--friction must be a positive number, got {args.friction}")
    edit = Edit(mu=mu, gravity=None if args.gravity is None else tuple(args.gravity), added_mass=_parse_added_mass(args.add_mass))
    config = EditConfig(velocity=args.velocity)
    result = _edit_progress(con, lambda say: edit_trial(args.db, args.trial, edit, surface_velocity=args.surface_velocity,
                                                       config=config, on_stage=say))
    summary = edit_summary(result, args.trial)
    _edit_outputs(args, con, result, summary)
    return 0


def cmd_filter(args: argparse.Namespace) -> int:
    from ddid_jax.edit.editor import FILTER_SETTINGS, EditConfig
    from ddid_jax.edit.run import edit_summary, filter_trial

    con = _console()
    _check_edit_outputs(args)
    config = EditConfig(velocity=args.velocity, **FILTER_SETTINGS)
    result, extras = _edit_progress(con, lambda say: filter_trial(args.db, args.trial, skate_seed=args.skate_noise,
                                                                  surface_velocity=args.surface_velocity, config=config,
                                                                  on_stage=say))
    summary = edit_summary(result, args.trial, extras)
    _edit_outputs(args, con, result, summary)
    if "foot_lock" in summary:
        f = summary["foot_lock"]
        con.print(f"  foot-lock baseline: root residual {f['root_residual_force_pct_bw_mean']:.2f} % BW mean; "
                  f"slip {f['slip_mm_per_frame']:.2f} mm/frame; joint change {f['joint_change_deg_rms']:.2f} deg")
    return 0


def cmd_control(args: argparse.Namespace) -> int:
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from ddid_jax.control.run import control_summary, control_trial, write_control_result
    from ddid_jax.control.samcon import SamconConfig
    from ddid_jax.estimate import check_output_path
    from ddid_jax.evaluation.protocols import write_json_atomic

    con = _console()
    out = check_output_path(args.out, "result")
    if out.suffix.lower() not in (".h5", ".hdf5"):
        raise DDIDError(f"{args.out}: the result file is HDF5; give --out a name ending in .h5")
    if out.resolve() == Path(args.db).resolve():
        raise DDIDError("--out must not be the database")
    if args.json is not None:
        check_output_path(args.json, "JSON")
    if args.video is not None:
        check_output_path(args.video, "video")
    config = SamconConfig(samples=args.samples, save=args.save, window_s=args.window, seed=args.seed, engine=args.engine).checked()
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                  TimeElapsedColumn(), console=con, transient=True) as prog:
        task = prog.add_task("starting", total=None)

        def say(text: str) -> None:
            if text.startswith("window "):
                k, n = text.split(":")[0].split()[1].split("/")
                prog.update(task, description=text, completed=int(k), total=int(n))
            else:
                prog.update(task, description=text)

        result = control_trial(args.db, args.trial, args.feedforward, config, mu=args.friction, on_stage=say)
    summary = control_summary(result)
    write_control_result(out, result, summary)
    if args.json is not None:
        write_json_atomic(args.json, summary)
    o = summary["overall"]
    con.print(f"{args.trial}: {args.feedforward} feed-forward, {args.samples}/{args.save}: "
              f"{'FELL at ' + format(o['tracked_s'], '.2f') + ' s' if o['fell'] else 'tracked to the end'}; joints "
              f"{o['joint_error_deg_rms']:.2f} deg RMS, root {o['root_error_cm_rms']:.2f} cm RMS, pelvis orientation "
              f"{o['root_orientation_error_deg_rms']:.2f} deg RMS; {o['steps_per_second']:.0f} steps/s, {o['seconds']:.1f} s")
    if "grf_err_n_per_kg" in o:
        own = f" (ddid's own estimate {o['estimate_grf_err_n_per_kg']:.2f})" if "estimate_grf_err_n_per_kg" in o else ""
        con.print(f"  simulated floor force against the plates: {o['grf_err_n_per_kg']:.2f} N/kg{own}")
    if args.video is not None:
        from ddid_jax.control.video import write_control_video

        write_control_video(args.video, result)
        con.print(f"wrote {args.video}")
    con.print(f"wrote {args.out}" + (f" and {args.json}" if args.json else ""))
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from ddid_jax.estimate import check_output_path
    from ddid_jax.io.results import RESULT_FORMATS, export_opensim, read_result

    con = _console()
    folder = check_output_path(args.opensim, "OpenSim", folder=True)  # before the work
    result = read_result(args.result)
    paths = export_opensim(result, folder, model_file=args.model)
    what = RESULT_FORMATS[result.kind]
    trial = result.attrs.get("trial") or result.path.stem
    con.print(f"{trial}: {what} result, {result.time.shape[0]} frames, model {result.model.name!r}")
    if result.attrs.get("velocity_differences") == "backward":
        con.print("  note: this edit was solved with the paper's backward velocities; OpenSim's spline velocities "
                  "are central, so its velocity-dependent torques will differ by a few % of their peak")
    con.print(f"wrote {', '.join(p.name for p in paths.values())} in {folder}/ (check: python ../shared/tools/osim_check.py {folder})")
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from ddid_jax.render import render_result

    con = _console()
    t0 = time.perf_counter()
    cols = (TextColumn("rendering"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*cols, console=con, transient=True) as prog:
        task = prog.add_task("rendering", total=None)
        path = render_result(args.result, args.out, compare=args.compare, compare_input=args.compare_input,
                             gif=args.gif, still=args.still,
                             width=args.width, height=args.height, fps=args.fps,
                             on_frame=lambda done, total: prog.update(task, completed=done, total=total))
    con.print(f"wrote {path} in {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from ddid_jax.demo import run_demo

    t0 = time.perf_counter()
    summary = run_demo(Path(args.out))
    print(json.dumps(summary, indent=1, default=str))
    print(f"demo written to {args.out} in {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_synthesize(args: argparse.Namespace) -> int:
    from rich.progress import Progress

    from ddid_jax import synth as S

    specs = S.LIBRARY if not args.trials else tuple(
        s for s in S.LIBRARY if s.name in args.trials.split(",") or s.category in args.trials.split(",")
    )
    if not specs:
        raise DDIDError(f"no library motion matches {args.trials!r}; names are like {S.LIBRARY[0].name}")
    t0 = time.perf_counter()
    with Progress(console=_console()) as bar:
        task = bar.add_task("physically valid motions", total=len(specs))

        def step(name: str, i: int, n: int) -> None:
            bar.update(task, completed=i, description=name)

        S.generate_library(args.out, specs, on_motion=step)
        bar.update(task, completed=len(specs), description="done")
    lib = S.load_library(args.out)
    for name, (_, a) in lib.items():
        print(f"{name} ({a['category']}): root force residual max {a['validity_root_force_max_pct_bw']:.4f} % BW, "
              f"friction ratio max {a['validity_friction_ratio_max']:.2f}, COP outside support max "
              f"{100 * a['validity_cop_outside_max_m']:.2f} cm")
    print(f"wrote {len(lib)} motion(s) to {args.out} in {time.perf_counter() - t0:.1f} s")
    return 0


def _import_arguments(s: argparse.ArgumentParser) -> None:
    """The options ``ddid import`` and ``ddid import-b3d`` share."""
    s.add_argument("--fps", type=float, default=100.0, help="frame rate of the database (default 100, the paper's)")
    s.add_argument("--cutoff-hz", type=float, default=None, help="low-pass cutoff for coordinates; <=0 for none; default per category")
    s.add_argument("--derivatives", choices=["spline", "paper"], default="spline")
    s.add_argument("--overwrite", action="store_true", help="replace the database instead of adding to it")
    s.add_argument("--resume", action="store_true",
                   help="continue an interrupted import: trials it finished are taken from its checkpoints")


def build_parser() -> argparse.ArgumentParser:
    """The ``ddid`` argument parser: one subcommand per job (``ddid --help`` lists them)."""
    p = argparse.ArgumentParser(prog="ddid", description="Data-driven inverse dynamics for human motion.")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("import", help="import a folder of trials (dataset/subject/files) into a database")
    s.add_argument("dir", help="folder laid out as DATASET/SUBJECT/files, with an optional trials.csv manifest")
    s.add_argument("--db", required=True, help="HDF5 motion database to create or update")
    _import_arguments(s)
    s.set_defaults(func=cmd_import)

    s = sub.add_parser("import-b3d", help="import an AddBiomechanics .b3d subject file (needs nimblephysics) into a database")
    s.add_argument("b3d", help="the .b3d file: a subject's scaled OpenSim model, coordinates and force plates")
    s.add_argument("--db", required=True, help="HDF5 motion database to create or update")
    s.add_argument("--dataset", default="AddBiomechanics", help="the trials' DATASET name (default AddBiomechanics)")
    s.add_argument("--subject", help="the trials' SUBJECT name (default the file's stem)")
    s.add_argument("--files", help="folder for the model, coordinates and plates as OpenSim files, which the database's "
                                   "trials point at (default: <b3d stem>_opensim beside the database)")
    _import_arguments(s)
    s.set_defaults(func=cmd_import_b3d)

    s = sub.add_parser("list", help="one line per trial: DATASET/SUBJECT/TRIAL category frames fps")
    s.add_argument("--db", required=True)
    s.set_defaults(func=cmd_list)

    s = sub.add_parser("compare-id", help="our inverse dynamics with measured GRF vs OpenSim's ID output")
    s.add_argument("--db", required=True)
    s.add_argument("--json", help="write per-trial, per-coordinate RMSE here")
    s.add_argument("--trim-s", type=float, default=0.1, help="seconds left out at each end (default 0.1)")
    s.set_defaults(func=cmd_compare_id)

    s = sub.add_parser("preprocess", help="time alignment, segment parameters (Eq. 4), contact reconciliation (Eq. 5)")
    s.add_argument("--db", required=True)
    s.add_argument("--json", help="write the per-subject / per-trial summary here")
    s.add_argument("--resume", action="store_true",
                   help="continue an interrupted preprocess: subjects it finished are taken from its checkpoints")
    s.set_defaults(func=cmd_preprocess)

    s = sub.add_parser("solve", help="data-driven inverse dynamics (or a baseline) of one database trial")
    s.add_argument("--db", required=True, help="preprocessed motion database (the prior learns from it)")
    s.add_argument("--trial", required=True, help="DATASET/SUBJECT/TRIAL to solve")
    s.add_argument("--method", default="ddid", help="ddid, physics-only, prior-only, global-pca, ko-badler or spacetime (default ddid)")
    s.add_argument("--exclude", choices=["trial", "subject", "category"], default="trial",
                   help="what the prior leaves out: the trial itself, its subject or its category (default trial)")
    s.add_argument("--labels", choices=["ground-truth", "kinematic"], default="ground-truth",
                   help="contact labels from the measured plates (the paper's protocol) or from the kinematics")
    s.add_argument("--out", required=True, help="HDF5 file to write (chi, tau, root residual, contact, metrics)")
    s.add_argument("--reference-torques", choices=["same-model", "fitted"], default="same-model",
                   help="ground-truth torques on the model the method solves on (default) or on the Eq. 4 fitted model")
    s.set_defaults(func=cmd_solve)

    s = sub.add_parser("evaluate", help="cross-validate methods on database trials, scored against the plates")
    s.add_argument("--db", required=True, help="preprocessed motion database (the prior learns from it)")
    s.add_argument("--test-db", help="solve every trial of this database with the prior of --db (protocol test-db)")
    s.add_argument("--protocol", choices=["leave-trial-out", "leave-subject-out", "leave-category-out", "test-db"])
    s.add_argument("--methods", required=True, help="comma-separated: ddid,ko-badler,spacetime,physics-only,prior-only,global-pca")
    s.add_argument("--json", required=True, help="write the results here (updated after every trial)")
    s.add_argument("--report", help="folder for the per-trial figures and report.md")
    s.add_argument("--trials", help="comma-separated DATASET/SUBJECT/TRIAL names (default: every test trial)")
    s.add_argument("--labels", choices=["ground-truth", "kinematic"], default="ground-truth")
    s.add_argument("--reference-torques", choices=["same-model", "fitted"], default="same-model",
                   help="ground-truth torques: inverse dynamics with the reconciled contact on the model the methods "
                        "solve on (default), or on the subject's Eq. 4 fitted model (the preprocess's torques)")
    s.add_argument("--resume", action="store_true",
                   help="continue an interrupted evaluation: the trials its --json holds are not solved again")
    s.set_defaults(func=cmd_evaluate)

    s = sub.add_parser("estimate", help="forces and torques of your own recording from a model and its kinematics alone")
    s.add_argument("--model", required=True, help="OpenSim .osim model of the subject, or skeleton44 (the package's 44-DOF body; needs --height, --mass)")
    s.add_argument("--kinematics", required=True, help=".mot/.sto of the model's coordinates (e.g. OpenSim IK output)")
    s.add_argument("--mass", type=float, help="body mass, kg (default: the model's)")
    s.add_argument("--height", type=float, help="standing height, m (default: unknown)")
    s.add_argument("--prior", help="preprocessed motion database for the prior (default: the embedded synthetic library)")
    s.add_argument("--prior-exclude", help="comma-separated trials or subjects of --prior to leave out")
    s.add_argument("--method", default="ddid", help="ddid (default), physics-only, ko-badler, spacetime, prior-only, global-pca")
    s.add_argument("--floor-height", type=float, help="floor height (ground-frame y), m (default: found from the feet)")
    s.add_argument("--name", help="trial name (default: the motion file's stem)")
    s.add_argument("--category", help="walk, run, sprint, jump, hop, ... (default: guessed from the name; picks the filter)")
    s.add_argument("--cutoff-hz", type=float, default=None, help="low-pass cutoff for the coordinates; <=0 for none; default per category")
    s.add_argument("--out", required=True, help="HDF5 result file (per-foot force, COP, free moment, torques)")
    s.add_argument("--json", help="summary JSON (with --grf: the DESIGN.md metrics, floor and contact checks)")
    s.add_argument("--report", help="folder for report.md and estimate.png")
    s.add_argument("--opensim", help="folder for OpenSim files: model.osim, motion.mot, grf.mot, external_loads.xml, torques.sto")
    s.add_argument("--grf", help="force plates of the same recording, used only to score the result afterwards")
    s.add_argument("--external-loads", help="OpenSim ExternalLoads .xml that goes with --grf")
    s.set_defaults(func=cmd_estimate)

    s = sub.add_parser("edit", help="physics-based motion editing of a database trial (friction, gravity, added mass)")
    s.add_argument("--db", required=True, help="preprocessed motion database (the prior: its other subjects)")
    s.add_argument("--trial", required=True, help="DATASET/SUBJECT/TRIAL to edit")
    s.add_argument("--friction", type=float, help="friction coefficient mu (default 0.8)")
    s.add_argument("--gravity", type=float, nargs=3, metavar=("GX", "GY", "GZ"), help="gravity vector, m/s^2 (moon: 0 -1.62 0)")
    s.add_argument("--add-mass", action="append", metavar="BODY:KG", help="a point mass at a body's origin (repeatable), e.g. calcn_r:10")
    s.add_argument("--surface-velocity", type=float, nargs=3, metavar=("VX", "VY", "VZ"),
                   help="treadmill belt velocity, m/s (default: estimated from the trial, 0 overground)")
    s.add_argument("--out", required=True, help="HDF5 result file (edited motion, contact, torques)")
    s.add_argument("--json", required=True, help="summary JSON (validity of the input and the output)")
    s.add_argument("--opensim", help=_OPENSIM_EDIT_HELP)
    s.add_argument("--velocity", choices=["central", "backward"], default="central", help=_VELOCITY_HELP)
    s.set_defaults(func=cmd_edit)

    s = sub.add_parser("filter", help="foot-skate filtering of a database trial (physics-based, with the foot-lock baseline)")
    s.add_argument("--db", required=True, help="preprocessed motion database (the prior: its other subjects)")
    s.add_argument("--trial", required=True, help="DATASET/SUBJECT/TRIAL to filter")
    s.add_argument("--skate-noise", type=int, metavar="SEED", help="first corrupt the trial with seeded foot skate and pose noise")
    s.add_argument("--surface-velocity", type=float, nargs=3, metavar=("VX", "VY", "VZ"),
                   help="treadmill belt velocity, m/s (default: estimated from the trial, 0 overground)")
    s.add_argument("--out", required=True, help="HDF5 result file (filtered motion, contact, torques)")
    s.add_argument("--json", required=True, help="summary JSON (validity of the input, the output and the foot-lock baseline)")
    s.add_argument("--opensim", help=_OPENSIM_EDIT_HELP)
    s.add_argument("--velocity", choices=["central", "backward"], default="central", help=_VELOCITY_HELP)
    s.set_defaults(func=cmd_filter)

    s = sub.add_parser("control", help="sampling-based control (SAMCON) tracking a database trial in MuJoCo, with feed-forward torques")
    s.add_argument("--db", required=True, help="preprocessed motion database (ddid feed-forward: the prior of its other subjects)")
    s.add_argument("--trial", required=True, help="DATASET/SUBJECT/TRIAL to track")
    s.add_argument("--samples", type=int, default=500, help="nSample: rollouts per window (default 500)")
    s.add_argument("--save", type=int, default=100, help="nSave: states kept per window (default 100)")
    s.add_argument("--feedforward", choices=["ddid", "offset", "physics-only", "none"], default="ddid",
                   help="feed-forward torques: ddid (default), offset (Liu et al.: single-frame ID as PD-target offsets), "
                        "physics-only, none (PD alone)")
    s.add_argument("--window", type=float, default=0.1, help="control window, s (default 0.1)")
    s.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    s.add_argument("--friction", type=float, default=0.8, help="the floor's friction coefficient (default 0.8)")
    s.add_argument("--engine", choices=["rollout", "mjx"], default="rollout",
                   help="batched rollouts: MuJoCo's multi-threaded rollout (default; faster on a CPU) or jax.vmap of mjx.step")
    s.add_argument("--out", required=True, help="HDF5 result file (simulated motion, controls, floor forces)")
    s.add_argument("--json", help="summary JSON (tracking errors overall and per window, speed)")
    s.add_argument("--video", help="mp4 or GIF of the simulated body beside the reference")
    s.set_defaults(func=cmd_control)

    s = sub.add_parser("export", help="OpenSim files of a solve, estimate, edit or filter result (model, motion, GRF, torques)")
    s.add_argument("--result", required=True, help="result HDF5 of ddid solve, estimate, edit or filter")
    s.add_argument("--opensim", required=True, help="folder for model.osim, motion.mot, grf.mot, external_loads.xml, torques.sto")
    s.add_argument("--model", help="the model's .osim, when the file the result was solved on has moved")
    s.set_defaults(func=cmd_export)

    s = sub.add_parser("render", help="a clip (mp4, GIF) or still of a result: the body with each foot's force arrow at its COP")
    s.add_argument("--result", required=True, help="result HDF5 of ddid solve, estimate, edit or filter")
    s.add_argument("--out", required=True, help="file to write: .mp4 (default), .gif with --gif, .png with --still")
    s.add_argument("--compare", help="a second result of the same clip, drawn beside the first (e.g. input and edit)")
    s.add_argument("--compare-input", action="store_true",
                   help="an edit's or filter's own input motion beside it (its contact: the input's solve under the edit)")
    s.add_argument("--gif", action="store_true", help="write an animated GIF instead of an mp4")
    s.add_argument("--still", type=float, metavar="SECONDS", help="one picture (PNG) of the frame this long after the first")
    s.add_argument("--width", type=int, default=640, help="pixels (default 640)")
    s.add_argument("--height", type=int, default=480, help="pixels (default 480)")
    s.add_argument("--fps", type=float, help="frames per second of the clip (default the result's; lower skips frames)")
    s.set_defaults(func=cmd_render)

    s = sub.add_parser("synthesize", help="generate the physically valid synthetic motion library (spacetime-corrected)")
    s.add_argument("--out", required=True, help="HDF5 library file to write (resumed if it holds some motions already)")
    s.add_argument("--trials", help="comma-separated library trial names or categories (default: all)")
    s.set_defaults(func=cmd_synthesize)

    s = sub.add_parser("demo", help="end-to-end demo on motion the project generates itself")
    s.add_argument("--out", default="demo_output")
    s.set_defaults(func=cmd_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run ``ddid`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status (0 ok, 2 a
    clear error on one line, 130 interrupted)."""
    import ddid_jax

    ddid_jax.configure()  # XLA flags, worker pinning, compilation cache: before any computation
    parser = build_parser()
    args = parser.parse_args(argv)
    args.command_line = "ddid " + " ".join(shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv))
    try:
        return int(args.func(args) or 0)
    except (DDIDError, FileNotFoundError, PermissionError) as exc:
        print(f"ddid: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # e.g. `ddid list ... | head`
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        print({"import": "ddid: interrupted; the database was left as it was (run it again with --resume to continue "
                         "from the trials it finished)",
               "preprocess": "ddid: interrupted; the database was left as it was (run it again with --resume to "
                             "continue from the subjects it finished)",
               "import-b3d": "ddid: interrupted; the database was left as it was (the OpenSim files are written; run it "
                             "again with --resume to continue from the trials it finished)",
               "evaluate": "ddid: interrupted; the JSON holds the trials finished so far (run it again with --resume "
                           "to continue)"}.get(args.command, "ddid: interrupted; nothing was written"), file=sys.stderr)
        return 130


def run() -> None:  # pragma: no cover - the console script; tests call main()
    """The ``ddid`` console script (and ``python -m ddid_jax.cli``): :func:`main`, then a prompt
    exit.

    Every file a command writes is closed, and its output flushed, when :func:`main` returns;
    what the interpreter's teardown would do after that (destroy XLA's loaded programs and
    buffers, collect every object: 0.5-0.8 s after a ``ddid estimate``) is skipped by
    ``os._exit``. Argument errors (``SystemExit``) and uncaught exceptions leave the usual way.
    """
    import logging
    import os

    rc = main()
    sys.stdout.flush()
    sys.stderr.flush()
    logging.shutdown()
    os._exit(rc)


if __name__ == "__main__":  # pragma: no cover
    run()
