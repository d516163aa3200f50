"""The ``ddid`` command line.

Every command exits non-zero with one clear line on error (``ddid: error: ...``); a database
is only ever replaced atomically, so an interrupted or failed command leaves it as it was.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from ddid_jax.errors import DDIDError


def _console():
    from rich.console import Console

    return Console(stderr=False, highlight=False, soft_wrap=True)


def cmd_import(args: argparse.Namespace) -> int:
    from rich.progress import Progress

    from ddid_jax.io.database import update_database, write_database
    from ddid_jax.io.importer import ImportOptions, discover_trials, import_trials

    con = _console()
    trials, skipped = discover_trials(args.dir)
    for name, why in skipped:
        con.print(f"skipped {name}: {why}")
    if not trials:
        raise DDIDError(f"no trial found under {args.dir}")
    cutoff = "auto" if args.cutoff_hz is None else (None if args.cutoff_hz <= 0 else args.cutoff_hz)
    opts = ImportOptions(fps=args.fps, cutoff_hz=cutoff, derivatives=args.derivatives)
    with Progress(console=con, transient=True) as prog:
        task = prog.add_task("importing", total=len(trials))

        def report(tf, rec, rep, err):
            prog.advance(task)
            if err:
                con.print(f"skipped {tf.name}: {err}")
            else:
                plates = ", ".join(
                    sorted({f"{a['plate']}->{a['foot']}" for a in rep["plate_assignment"]})
                )
                flag = f", {rep['flagged_bouts']} bouts far from both feet" if rep["flagged_bouts"] else ""
                con.print(
                    f"imported {tf.name}: {tf.category}, {rep['frames']} frames at {rep['fps']:g} fps "
                    f"(file {rep['raw_fps']:.4g} Hz, low-pass {rep['cutoff_hz']} Hz), plates {plates}{flag}"
                )

        subjects, records, failed = import_trials(trials, opts, on_result=report)
    if not records:
        raise DDIDError("no trial could be imported; the database was not written")
    db = Path(args.db)
    if db.exists() and not args.overwrite:
        update_database(db, subjects=subjects, trials=records, replace=True)
    else:
        write_database(db, subjects, records, overwrite=True)
    con.print(f"{len(records)} trial(s) imported into {db}; {len(failed) + len(skipped)} skipped")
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

    with MotionDatabase(args.db) as db:
        result = compare_database(db, trim_s=args.trim_s, on_trial=show)
    if not result["trials"]:
        raise DDIDError(f"{args.db}: no trial has an OpenSim ID output to compare with")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
        con.print(f"wrote {args.json}")
    return 0


def cmd_preprocess(args: argparse.Namespace) -> int:
    from ddid_jax.preprocess.pipeline import preprocess_database

    con = _console()
    result = preprocess_database(args.db, on_event=con.print)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
        con.print(f"wrote {args.json}")
    con.print(f"preprocessed {len(result['trials'])} trial(s) in {result['timing_s']['total']:.1f} s; results stored in {args.db}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from ddid_jax.demo import run_demo

    t0 = time.perf_counter()
    summary = run_demo(Path(args.out))
    print(json.dumps(summary, indent=1, default=str))
    print(f"demo written to {args.out} in {time.perf_counter() - t0:.1f} s")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ddid", description="Data-driven inverse dynamics for human motion.")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("import", help="import a folder of trials (dataset/subject/files) into a database")
    s.add_argument("dir", help="folder laid out as DATASET/SUBJECT/files, with an optional trials.csv manifest")
    s.add_argument("--db", required=True, help="HDF5 motion database to create or update")
    s.add_argument("--fps", type=float, default=100.0, help="frame rate of the database (default 100, the paper's)")
    s.add_argument("--cutoff-hz", type=float, default=None, help="low-pass cutoff for coordinates; <=0 for none; default per category")
    s.add_argument("--derivatives", choices=["spline", "paper"], default="spline")
    s.add_argument("--overwrite", action="store_true", help="replace the database instead of adding to it")
    s.set_defaults(func=cmd_import)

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
    s.set_defaults(func=cmd_preprocess)

    s = sub.add_parser("demo", help="end-to-end demo on motion the project generates itself")
    s.add_argument("--out", default="demo_output")
    s.set_defaults(func=cmd_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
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
        print("ddid: interrupted; nothing was written", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
