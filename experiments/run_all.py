"""Every Section 7 experiment in sequence, and ``REPORT.md`` from what they measured.

    python experiments/run_all.py [--db dev.h5] [--data DIR] [--results-dir experiments/results]
        [--only NAMES | --skip NAMES] [--quick] [--trials T1,T2] [--methods M1,M2]
        [--labels ground-truth|kinematic] [--resume] [--report-only] [--out-report PATH]

Runs, as subprocesses with the same ``--db``, in this order (names for ``--only`` / ``--skip``):

==================  ==========================================  =======================================
name                script                                      writes (under the results folder)
==================  ==========================================  =======================================
leave_subject_out   experiments/eval_leave_subject_out.py       evaluation_leave_subject_out/
leave_trial_out     experiments/eval_leave_trial_out.py         evaluation_leave_trial_out/
leave_category_out  experiments/eval_leave_category_out.py      evaluation_leave_category_out/
heavy_object        experiments/heavy_object.py                 heavy_object.{json,md,png}
editing             experiments/editing.py                      editing.{json,md} (Section 6.1)
filtering           experiments/filtering.py                    filtering.{json,md} (Section 6.2)
control             experiments/control.py                      control.{json,md} (Section 6.3)
==================  ==========================================  =======================================

Leave-subject-out runs first so that the two others take the records of the methods that need
no prior (Ko & Badler, spacetime: the same answer under every protocol) from its JSON
(``--reuse-json``) instead of solving them again, and those of the prior-based methods for the
trials whose prior learns from the same database trials under both protocols (see
``_common.py``). Each script's output goes to a log
(``RESULTS/logs/<name>.log``) and to the console; its wall time is recorded. A script that fails
(non-zero exit, a time-out, no JSON, an incomplete JSON) is reported in ``REPORT.md`` with the
tail of its log, and the others still run. ``REPORT.md`` (atomically replaced after every script)
holds: the headline table (leave-subject-out, walking and running, ddid vs Ko & Badler vs
spacetime), the paper's claims checked against the measured numbers, every script's tables read
from its JSON, links to every figure, the time each script took and the total, the command line
and the git commit.

``--db`` missing and ``--data DIR`` given: the database is built first with
``ddid import DIR --db DB`` and ``ddid preprocess --db DB --json RESULTS/logs/preprocess.json``.
``--quick``: two short walks per evaluation script (``--trials`` to choose others), one edit and
one filtered walk of Gait2354 for the applications; results go to
``--results-dir`` (default a folder under the system's temporary directory, never
``experiments/results``). ``--resume``: scripts that finished with the same arguments in an
earlier run (``RESULTS/logs/run_all_state.json``) are not run again. ``--report-only``: only
rewrite ``REPORT.md`` from the JSON already there.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import datetime as _dt
import json
import os
import shlex
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Sequence

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common as C  # noqa: E402

BUDGET_MIN = 30.0
"""The full run's time budget on the 2-core CPU, minutes (reported against, not enforced)."""
SCRIPT_TIMEOUT_MIN = 60.0
"""A script still running after this long is stopped and reported failed (a hung solve)."""
TAIL_LINES = 25
QUICK_TRIALS = ("OpenSimGait2354_Walk/subject01/walk1", "Rajagopal2016_Walk/subject_walk/walk")
"""The two shortest walks of the dev data (121 and 135 frames)."""
QUICK_RESULTS = Path(tempfile.gettempdir()) / "ddid_quick_results"


@dataclasses.dataclass(frozen=True)
class Script:
    """One experiment script run_all knows."""

    name: str
    path: str  # relative to the repository
    kind: str  # "evaluation", "heavy", "sensitivity", or one of APPLICATIONS
    folder: str = ""  # evaluation output folder under the results folder (ground-truth labels)
    reuse_from: str | None = None  # name of the script whose JSON feeds --reuse-json

    def out_dir(self, results: Path, labels: str = "ground-truth") -> Path:
        if self.kind == "sensitivity":
            return results / "sensitivity"
        if self.kind != "evaluation":
            return results
        return results / (self.folder + ("_kinematic_labels" if labels == "kinematic" else ""))

    def json_path(self, results: Path, labels: str = "ground-truth") -> Path:
        if self.kind == "heavy":
            return results / "heavy_object.json"
        if self.kind in APPLICATIONS:
            return results / f"{self.kind}.json"
        if self.kind == "sensitivity":
            return self.out_dir(results, labels) / "sensitivity.json"
        return self.out_dir(results, labels) / "evaluation.json"


APPLICATIONS = ("editing", "filtering", "control")
"""Script kinds of the paper's Section 6 (``experiments/editing.py``, ``filtering.py``,
``control.py``): their JSON and markdown tables sit in the results folder (``editing.json`` /
``editing.md`` ...)."""
QUICK_APPLICATION_ARGS = {
    "editing": ["--trials", "OpenSimGait2354_Walk/subject01/walk1", "--edits", "mu0.2", "--no-synthetic"],
    "filtering": ["--trials", "OpenSimGait2354_Walk/subject01/walk1", "--no-synthetic"],
    "control": ["--trials", "OpenSimGait2354_Walk/subject01/walk1", "--reduced", "--variants", "ddid,offset"],
}
FULL_APPLICATION_ARGS = {"control": ["--reduced"]}
"""The full run's arguments of an application whose whole sweep does not fit the time budget:
SAMCON's nSample sweep is reduced to 100, 500 and 2000 (the whole sweep, ``python
experiments/control.py --db DB``, takes about half an hour on the 2-core CPU)."""


SCRIPTS: tuple[Script, ...] = (
    Script("leave_subject_out", "experiments/eval_leave_subject_out.py", "evaluation", "evaluation_leave_subject_out"),
    Script("leave_trial_out", "experiments/eval_leave_trial_out.py", "evaluation", "evaluation_leave_trial_out",
           reuse_from="leave_subject_out"),
    Script("leave_category_out", "experiments/eval_leave_category_out.py", "evaluation",
           "evaluation_leave_category_out", reuse_from="leave_subject_out"),
    Script("heavy_object", "experiments/heavy_object.py", "heavy"),
    Script("sensitivity", "experiments/eval_sensitivity.py", "sensitivity"),
    Script("editing", "experiments/editing.py", "editing"),
    Script("filtering", "experiments/filtering.py", "filtering"),
    Script("control", "experiments/control.py", "control"),
)
BY_NAME = {s.name: s for s in SCRIPTS}


@dataclasses.dataclass
class Run:
    """What happened to one script (or a database-building step) in this invocation."""

    name: str
    status: str  # ok | failed | skipped | resumed | not run | interrupted
    argv: list[str] = dataclasses.field(default_factory=list)
    rc: int | None = None
    wall_s: float | None = None
    tail: str = ""
    log: str | None = None
    note: str = ""
    started: float | None = None  # time.time()


# ------------------------------------------------------------------------------------------------
# Arguments
# ------------------------------------------------------------------------------------------------
def script_names(arg: str | None) -> list[str] | None:
    """``--only`` / ``--skip`` names (``eval_`` prefixes and ``.py`` endings accepted)."""
    if arg is None:
        return None
    out = []
    for raw in C.split_list(arg) or []:
        n = Path(raw).name.removesuffix(".py").removeprefix("eval_")
        if n not in BY_NAME:
            raise C.UsageError(f"unknown script {raw!r}; known: {', '.join(BY_NAME)}")
        out.append(n)
    if not out:
        raise C.UsageError("--only / --skip got no script name")
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="experiments/run_all.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--db", type=Path, default=Path("dev.h5"), help="preprocessed motion database (default dev.h5)")
    p.add_argument("--data", type=Path, help="if --db does not exist: build it from this folder (ddid import + preprocess)")
    p.add_argument("--results-dir", type=Path, help="where the scripts write (default experiments/results; with "
                                                    f"--quick {QUICK_RESULTS})")
    p.add_argument("--out-report", type=Path, help="REPORT.md to write (default RESULTS/REPORT.md)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--only", help=f"comma-separated scripts to run ({', '.join(BY_NAME)})")
    g.add_argument("--skip", help="comma-separated scripts not to run")
    p.add_argument("--quick", action="store_true", help="a few short trials per evaluation script (for tests)")
    p.add_argument("--trials", help="comma-separated trials for every evaluation script (default all; --quick: two short walks)")
    p.add_argument("--methods", help="comma-separated methods for every evaluation script (default: each script's own)")
    p.add_argument("--labels", choices=["ground-truth", "kinematic"], default="ground-truth")
    p.add_argument("--resume", action="store_true", help="do not rerun scripts that finished with the same arguments")
    p.add_argument("--report-only", action="store_true", help="only rewrite REPORT.md from the JSON already written")
    p.add_argument("--script-timeout-min", type=float, default=SCRIPT_TIMEOUT_MIN,
                   help=f"stop a script after this many minutes (default {SCRIPT_TIMEOUT_MIN:g})")
    p.add_argument("--budget-min", type=float, default=BUDGET_MIN, help=f"time budget reported against (default {BUDGET_MIN:g})")
    return p


@dataclasses.dataclass
class Options:
    db: Path
    results: Path
    report: Path
    selected: list[str]
    skipped: list[str]
    quick: bool
    trials: list[str] | None
    methods: str | None
    labels: str
    resume: bool
    report_only: bool
    data: Path | None
    timeout_s: float
    budget_s: float
    command: str


def parse_options(argv: Sequence[str] | None) -> Options:
    a = build_parser().parse_args(argv)
    only, skip = script_names(a.only), script_names(a.skip)
    selected = [s.name for s in SCRIPTS if (only is None or s.name in only) and (skip is None or s.name not in skip)]
    real = C.RESULTS.resolve()
    results = a.results_dir if a.results_dir is not None else (QUICK_RESULTS if a.quick else C.RESULTS)
    if a.quick and results.resolve() == real:
        raise C.UsageError(f"--quick must not write into {C.RESULTS}; give another --results-dir")
    report = a.out_report if a.out_report is not None else results / "REPORT.md"
    if a.quick and report.resolve() == (real / "REPORT.md"):
        raise C.UsageError(f"--quick must not overwrite {real / 'REPORT.md'}; give another --out-report")
    if a.methods is not None:
        C.resolve_methods(a.methods, ())  # an unknown method is an error before anything runs
    trials = C.split_list(a.trials)
    if a.trials is not None and not trials:
        raise C.UsageError("--trials is empty")
    if a.script_timeout_min <= 0:
        raise C.UsageError("--script-timeout-min must be positive")
    return Options(
        db=a.db, results=results, report=report, selected=selected, skipped=[s.name for s in SCRIPTS if s.name not in selected],
        quick=a.quick, trials=trials, methods=a.methods, labels=a.labels, resume=a.resume, report_only=a.report_only,
        data=a.data, timeout_s=60.0 * a.script_timeout_min, budget_s=60.0 * a.budget_min,
        command=C.command_line("experiments/run_all.py", argv),
    )


def quick_trials(db: Path) -> list[str]:
    """QUICK_TRIALS when the database has them, else its two shortest trials."""
    from ddid_jax.io.database import MotionDatabase

    with MotionDatabase(db) as d:
        lines = [l.split() for l in d.summary_lines()]
    names = {l[0] for l in lines}
    if set(QUICK_TRIALS) <= names:
        return list(QUICK_TRIALS)
    return [l[0] for l in sorted(lines, key=lambda l: int(l[2]))[:2]]


def script_argv(s: Script, o: Options, trials: list[str] | None) -> list[str]:
    if s.kind in APPLICATIONS:  # the dev walks and the synthetic walk; --quick: one walk
        argv = [sys.executable, str(C.REPO / s.path), "--db", str(o.db), "--results-dir", str(o.results)]
        return argv + (QUICK_APPLICATION_ARGS[s.kind] if o.quick else FULL_APPLICATION_ARGS.get(s.kind, []))
    argv = [sys.executable, str(C.REPO / s.path), "--db", str(o.db), "--out", str(s.out_dir(o.results, o.labels))]
    if s.kind == "heavy":
        return argv
    if s.kind == "sensitivity":  # beside the headline of this results folder
        argv += ["--headline", str(BY_NAME["leave_subject_out"].json_path(o.results, o.labels))]
        return argv + (["--trials", ",".join(trials), "--variants", "untuned"] if trials else [])
    argv += ["--labels", o.labels]
    if o.methods:
        argv += ["--methods", o.methods]
    if trials:
        argv += ["--trials", ",".join(trials)]
    if s.reuse_from is not None:
        src = BY_NAME[s.reuse_from].json_path(o.results, o.labels)
        if src.is_file():
            argv += ["--reuse-json", str(src)]
    return argv


# ------------------------------------------------------------------------------------------------
# Running one subprocess
# ------------------------------------------------------------------------------------------------
def run_process(name: str, argv: list[str], log: Path, timeout_s: float, echo: bool = True) -> Run:
    """Runs ``argv`` (in this process's working folder, so relative paths mean the same to both);
    output to ``log`` (and the console), the tail kept."""
    log.parent.mkdir(parents=True, exist_ok=True)
    tail: collections.deque[str] = collections.deque(maxlen=TAIL_LINES)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    started = time.time()
    t0 = time.perf_counter()
    timed_out = threading.Event()
    with open(log, "w") as fh:
        fh.write(f"$ {shlex.join(argv)}\n")
        fh.flush()
        try:
            proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                    bufsize=1, env=env, start_new_session=True)
        except OSError as exc:
            return Run(name, "failed", argv, None, 0.0, f"could not start: {exc}", str(log), started=started)

        def stop() -> None:  # this run's own process group only
            timed_out.set()
            _kill_group(proc)

        timer = threading.Timer(timeout_s, stop)
        timer.daemon = True
        timer.start()
        try:
            assert proc.stdout is not None
            for line in proc.stdout:
                fh.write(line)
                fh.flush()
                tail.append(line.rstrip("\n"))
                if echo:
                    print(f"  {name} | {line}", end="", flush=True)
            rc = proc.wait()
        except KeyboardInterrupt:
            _kill_group(proc)
            proc.wait()
            return Run(name, "interrupted", argv, None, time.perf_counter() - t0, "\n".join(tail), str(log),
                       "interrupted by the user", started=started)
        finally:
            timer.cancel()
    wall = time.perf_counter() - t0
    run = Run(name, "ok" if rc == 0 else "failed", argv, rc, wall, "\n".join(tail), str(log), started=started)
    if timed_out.is_set():
        run.status, run.note = "failed", f"stopped after the {timeout_s / 60:.0f} min time-out"
    elif rc != 0:
        run.note = f"exit status {rc}"
    return run


def _kill_group(proc: subprocess.Popen) -> None:
    """SIGTERM, then SIGKILL after 10 s, to the process group of ``proc`` (started in its own session)."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except (ProcessLookupError, PermissionError):
        return
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass


def check_outputs(s: Script, run: Run, o: Options) -> Run:
    """A zero exit status is not enough: the script's JSON must be there (and complete)."""
    if run.status != "ok":
        return run
    doc = C.load_json(s.json_path(o.results, o.labels))
    if doc is None:
        run.status, run.note = "failed", f"exited 0 but {s.json_path(o.results, o.labels)} is missing or unreadable"
    elif s.kind == "evaluation" and not doc.get("complete"):
        run.status, run.note = "failed", "exited 0 but its evaluation JSON is incomplete"
    elif run.started is not None and s.json_path(o.results, o.labels).stat().st_mtime < run.started - 1:
        run.status, run.note = "failed", "exited 0 but did not rewrite its JSON"
    return run


# ------------------------------------------------------------------------------------------------
# State (for --resume)
# ------------------------------------------------------------------------------------------------
def state_path(results: Path) -> Path:
    return results / "logs" / "run_all_state.json"


def load_state(results: Path) -> dict:
    doc = C.load_json(state_path(results))
    return doc if isinstance(doc, dict) and isinstance(doc.get("scripts"), dict) else {"scripts": {}}


def save_state(results: Path, state: dict) -> None:
    C.write_text_atomic(state_path(results), json.dumps(state, indent=1))


def _argv_key(argv: Sequence[str]) -> list[str]:
    """The arguments that decide a script's result (--reuse-json only saves time)."""
    out, skip = [], False
    for a in argv[1:]:
        if skip:
            skip = False
            continue
        if a == "--reuse-json":
            skip = True
            continue
        out.append(a)
    return out


# ------------------------------------------------------------------------------------------------
# REPORT.md
# ------------------------------------------------------------------------------------------------
def _rel(path: Path, start: Path) -> str:
    return os.path.relpath(Path(path).resolve(), Path(start).resolve())


def _figures(s: Script, doc: dict, results: Path, labels: str) -> list[tuple[str, Path]]:
    if s.kind == "heavy":
        p = results / "heavy_object.png"
        return [("heavy object, coronal moments (Fig. 9)", p)] if p.exists() else []
    from ddid_jax.evaluation.report import figure_name

    out = []
    for t in doc.get("trials", []):
        p = s.out_dir(results, labels) / figure_name(t)
        if p.exists():
            out.append((t, p))
            continue
        # a trial whose records were all reused has its figure in the folder they came from
        srcs = {d.get("per_trial", {}).get(t, {}).get("reused_from") for d in doc.get("methods", {}).values()}
        for src in sorted(x for x in srcs if x):
            q = Path(src).parent / figure_name(t)
            if q.exists():
                out.append((f"{t} (reused: {Path(src).parent.name})", q))
                break
    return out


def heavy_tables(doc: dict) -> list[str]:
    L = ["| method | model | R stance | L stance | R - L |", "|---|---|---|---|---|"]
    for m, rec in doc.get("methods", {}).items():
        for label in ("unloaded", "loaded"):
            r = rec.get(label, {})
            L.append(f"| {m} | {label} | {C.fmt(r.get('stance_r_n_m_per_kg'))} | {C.fmt(r.get('stance_l_n_m_per_kg'))} | "
                     f"{C.fmt(r.get('asymmetry_r_minus_l'))} |")
    L += ["", "Change with the load (loaded - unloaded), N m/kg:", "", "| | R stance | L stance | R - L |", "|---|---|---|---|"]
    for m, rec in doc.get("methods", {}).items():
        L.append(f"| {m} | {C.fmt(rec.get('change_r'))} | {C.fmt(rec.get('change_l'))} | {C.fmt(rec.get('change_asymmetry'))} |")
    e = doc.get("quasi_static_change")
    if e:
        L.append(f"| quasi-static mechanics | {C.fmt(e.get('stance_r_n_m_per_kg'))} | {C.fmt(e.get('stance_l_n_m_per_kg'))} | "
                 f"{C.fmt(e.get('asymmetry_r_minus_l'))} |")
    return L


def write_report(path: Path, results: Path, runs: dict[str, Run], meta: dict, labels: str = "ground-truth") -> Path:
    """REPORT.md from the scripts' JSON under ``results`` and this invocation's ``runs``.

    ``meta``: ``command``, ``commit``, ``db``, ``quick``, ``budget_s``, ``started`` (time.time()),
    ``build`` (list of Run: database import / preprocess, may be empty), ``complete`` (bool).
    """
    here = path.parent
    docs = {s.name: C.load_json(s.json_path(results, labels)) for s in SCRIPTS}
    lso, lto, lco, heavy = (docs[n] for n in ("leave_subject_out", "leave_trial_out", "leave_category_out", "heavy_object"))
    started = meta.get("started") or 0.0
    L = ["# Section 7 experiments (run_all)", "", f"Command: `{meta.get('command', '')}`", "",
         f"- code: git commit {meta.get('commit', 'unknown')}",
         f"- database: `{meta.get('db')}`; results folder: `{results}`; contact labels: {labels}",
         f"- written {_dt.datetime.now().isoformat(timespec='seconds')}"
         + ("" if meta.get("complete", True) else " — **partial: run_all has not finished**")]
    if meta.get("quick"):
        L.append("- **quick run** (a few short trials per script, for tests): the numbers below are not the evaluation "
                 "of the whole database")
    failed = [r for r in runs.values() if r.status in ("failed", "interrupted")]
    if failed:
        L.append(f"- **failed: {', '.join(r.name for r in failed)}** (error tails at the end)")
    L.append("")

    # headline
    L += ["## Headline: leave-subject-out, walking and running", ""]
    if lso is None:
        L += ["leave-subject-out not run (no JSON): no headline numbers.", ""]
    else:
        common = lso.get("common_trials")
        L += [f"Mean over trials (in brackets: the mean of each trial's median over its frames), from "
              f"`{_rel(BY_NAME['leave_subject_out'].json_path(results, labels), here)}`"
              f" ({len(lso.get('trials', []))} trial(s)"
              + (f"; every method averaged over the {len(common)} that all of them solved" if common is not None else "")
              + f"). Torque reference: {C.reference_text(lso.get('reference_torques', 'fitted'))}.", ""]
        L += C.headline_table(lso) + [""]
        L += ["All frames (sensitivity): the same means on every measured frame, none left out for off-plate support:", ""]
        L += C.all_frames_table(lso) + [""]
        ex = C.exclusion_lines(lso)
        if ex:
            L += ["Frames left out of the headline's scoring, per trial and reason:", ""] + ex + [""]
        sens = C.load_json(BY_NAME["sensitivity"].json_path(results, labels))
        untuned = C.load_json(sens["variants"]["untuned"]) if sens and "untuned" in sens.get("variants", {}) else None
        L += ["Tuning: `sigma_physics` = 0.002 (the physical term's sigma in units of m g) is the one setting chosen on "
              "the dev trials (`experiments/sweep_solver.py`, leave-subject-out); every other setting is the paper's. "
              "The headline's ddid rows with the untuned 0.01 instead "
              + ("(`experiments/eval_sensitivity.py`):" if untuned else "are not in this folder (run "
                 "`experiments/eval_sensitivity.py`)."), ""]
        if untuned:
            m = sens["methods"]["untuned"]
            L += C.table([(f"{C.GROUP_NAMES.get(g, g)}, ddid tuned", C.method_group(lso, "ddid", g)) for g in C.NEAR_CATEGORIES]
                         + [(f"{C.GROUP_NAMES.get(g, g)}, ddid untuned", C.method_group(untuned, m, g)) for g in C.NEAR_CATEGORIES],
                         "run", C.HEADLINE_METRICS) + [""]

    # claims
    lso_claims = C.claims_leave_subject_out(lso)
    claims = C.claims_leave_trial_out(lto) + lso_claims[:1]
    claims.append(C.claim_ratio("7.3.1 vs 7.2.1", "how much ddid loses with a prior of other people only: "
                                "leave-subject-out over leave-trial-out", lso, lto, "leave-subject-out",
                                "leave-trial-out", C.NEAR_CATEGORIES, C.CONTACT_METRICS))
    claims += C.claims_leave_category_out(lco)
    claims.append(C.claim_ratio("7.3.2 vs 7.3.1", "how much ddid loses without the trial's own category in the prior: "
                                "leave-category-out over leave-subject-out", lco, lso, "leave-category-out",
                                "leave-subject-out", C.NEAR_CATEGORIES + C.FAR_CATEGORIES, C.CONTACT_METRICS))
    claims += lso_claims[1:] + C.claims_heavy_object(heavy)
    L += ["## Claims of the paper, checked against the measured numbers", "",
          "Each line compares means over the trials of one kind of motion; 'not run' means the numbers are not in "
          "the JSON of this folder.", ""]
    L += C.claims_markdown(claims) + [""]

    # time
    L += ["## Time", "", "| step | status | wall time | notes |", "|---|---|---|---|"]
    total_now = 0.0
    total_all = 0.0
    for r in list(meta.get("build", [])) + [runs[s.name] for s in SCRIPTS if s.name in runs]:
        w = r.wall_s if C.finite(r.wall_s) else None
        if w is not None:
            total_all += w
            if r.status != "resumed":
                total_now += w
        L.append(f"| {r.name} | {r.status} | {C.fmt_s(w)} | {r.note} |")
    budget = float(meta.get("budget_s") or BUDGET_MIN * 60)
    L += ["", f"Total: {C.fmt_s(total_all)}" + (f" ({C.fmt_s(total_now)} in this invocation)" if total_now != total_all else "")
          + f"; budget {C.fmt_s(budget)}: " + ("within it." if total_all <= budget else f"**over it by {C.fmt_s(total_all - budget)}**."), ""]

    # per script
    for s in SCRIPTS:
        doc, run = docs[s.name], runs.get(s.name)
        L += [f"## {s.name} (`{s.path}`)", ""]
        st = run.status if run else "not run in this invocation"
        L.append(f"- status: {st}" + (f" ({run.note})" if run and run.note else ""))
        jp = s.json_path(results, labels)
        if doc is None:
            L += [f"- no JSON at `{_rel(jp, here)}`", ""]
            continue
        if jp.stat().st_mtime < started - 1:
            L.append(f"- the JSON below is from an earlier run (written "
                     f"{_dt.datetime.fromtimestamp(jp.stat().st_mtime).isoformat(timespec='seconds')})")
        if doc.get("command"):
            L.append(f"- its command: `{doc['command']}`")
        if s.kind == "evaluation":
            out = s.out_dir(results, labels)
            L.append(f"- [summary.md]({_rel(out / 'summary.md', here)}), [report.md]({_rel(out / 'report.md', here)}) "
                     f"(per trial), [evaluation.json]({_rel(jp, here)}); {len(doc.get('trials', []))} trial(s)"
                     + ("" if doc.get("complete") else ", **incomplete**"))
            for line in C.reuse_lines(doc):
                L.append(f"- reuse: {line}")
            for m in doc.get("dropped_methods", []):
                L.append(f"- {m} not run (not in METHODS)")
            L.append("")
            L += C.metric_tables(doc, heading="###")
        elif s.kind == "sensitivity":
            md = s.out_dir(results, labels) / "summary.md"
            L += [f"- [summary.md]({_rel(md, here)}), [{jp.name}]({_rel(jp, here)}); variants "
                  f"{', '.join(doc.get('variants', {})) or 'none'}", ""]
            if md.is_file():
                body = md.read_text(encoding="utf-8").splitlines()
                L += ["#" + line if line.startswith("#") else line for line in body[1:]] + [""]
        elif s.kind in APPLICATIONS:
            md = results / f"{s.kind}.md"
            n = len(doc.get("results", [])) if isinstance(doc, dict) else 0
            bad = [r for r in doc.get("results", []) if "error" in r] if isinstance(doc, dict) else []
            L += [f"- [{md.name}]({_rel(md, here)}), [{jp.name}]({_rel(jp, here)}); {n} run(s)"
                  + (f", {len(bad)} failed: " + "; ".join(f"{r.get('trial')} {r.get('edit_name', '')}: {r['error']}" for r in bad)
                     if bad else ""), ""]
            if md.is_file():  # its tables, one heading level down
                body = md.read_text(encoding="utf-8").splitlines()
                L += ["#" + line if line.startswith("#") else line for line in body[1:]] + [""]
        else:
            L += [f"- [heavy_object.md]({_rel(results / 'heavy_object.md', here)}), [heavy_object.json]({_rel(jp, here)}); "
                  f"trial `{doc.get('trial')}`, {C.fmt(doc.get('load_kg'))} kg at `{doc.get('body')}`; coronal external "
                  "moment, mean over single support, N m/kg", ""]
            L += heavy_tables(doc) + [""]
        figs = _figures(s, doc, results, labels)
        if figs:
            L += ["Figures: " + ", ".join(f"[{t}]({_rel(p, here)})" for t, p in figs), ""]

    # failures
    if failed:
        L += ["## Failures", ""]
        for r in failed:
            L += [f"### {r.name}: {r.note or r.status}", "", f"log: `{r.log}`", "", "```", r.tail or "(no output)", "```", ""]
    return C.write_text_atomic(path, "\n".join(L) + "\n")


# ------------------------------------------------------------------------------------------------
# Main
# ------------------------------------------------------------------------------------------------
def build_database(o: Options) -> list[Run]:
    if o.db.is_file():
        return []
    if o.data is None:
        raise C.UsageError(f"no database at {o.db}; give --data DIR to build it (ddid import + ddid preprocess)")
    if not o.data.is_dir():
        raise C.UsageError(f"--data {o.data}: not a folder")
    logs = o.results / "logs"
    steps = [
        ("ddid import", [sys.executable, "-m", "ddid_jax.cli", "import", str(o.data), "--db", str(o.db)]),
        ("ddid preprocess", [sys.executable, "-m", "ddid_jax.cli", "preprocess", "--db", str(o.db), "--json",
                             str(logs / "preprocess.json")]),
    ]
    out = []
    for name, argv in steps:
        C.say(f"== {name}")
        r = run_process(name, argv, logs / f"{name.replace(' ', '_')}.log", o.timeout_s)
        out.append(r)
        if r.status != "ok":
            break
    return out


def main(argv: list[str] | None = None) -> int:
    try:
        o = parse_options(argv)
    except C.UsageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    t_start = time.time()
    o.results.mkdir(parents=True, exist_ok=True)
    meta = {"command": o.command, "commit": C.git_commit(), "db": str(o.db), "quick": o.quick,
            "budget_s": o.budget_s, "started": t_start, "build": [], "complete": False}
    runs: dict[str, Run] = {}
    state = load_state(o.results)

    def report() -> None:
        write_report(o.report, o.results, runs, meta, o.labels)

    if o.report_only:
        for n, rec in state["scripts"].items():
            if n in BY_NAME:
                runs[n] = Run(n, rec.get("status", "?"), rec.get("argv", []), rec.get("rc"), rec.get("wall_s"),
                              note="from the last run_all (--report-only)")
        meta["complete"] = True
        meta["started"] = 0.0
        report()
        C.say(f"wrote {o.report}")
        return 0
    try:
        meta["build"] = build_database(o)
    except C.UsageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if any(r.status != "ok" for r in meta["build"]):
        meta["complete"] = True
        runs.update({r.name: r for r in meta["build"] if r.status != "ok"})  # reported with their tails
        report()
        print(f"error: building {o.db} failed; see {o.report}", file=sys.stderr)
        return 1
    trials = o.trials
    if o.quick and trials is None:
        trials = quick_trials(o.db)
    C.say(f"run_all: {', '.join(o.selected) or '(nothing)'} on {o.db} -> {o.results}"
          + (f" (quick: {', '.join(trials)})" if o.quick else ""))
    for s in SCRIPTS:
        if s.name not in o.selected:
            runs[s.name] = Run(s.name, "skipped", note="--only / --skip")
            continue
        argv_s = script_argv(s, o, trials)
        prev = state["scripts"].get(s.name, {})
        doc = C.load_json(s.json_path(o.results, o.labels))
        if (o.resume and prev.get("status") == "ok" and _argv_key(prev.get("argv", [])) == _argv_key(argv_s)
                and doc is not None and (s.kind != "evaluation" or doc.get("complete"))):
            runs[s.name] = Run(s.name, "resumed", argv_s, 0, prev.get("wall_s"), note="finished in an earlier run (--resume)")
            C.say(f"== {s.name}: finished in an earlier run with the same arguments; not rerun (--resume)")
            continue
        C.say(f"== {s.name}: {shlex.join(argv_s[1:])}")
        runs[s.name] = Run(s.name, "running", argv_s, note="started " + _dt.datetime.now().isoformat(timespec="seconds"))
        report()
        r = run_process(s.name, argv_s, o.results / "logs" / f"{s.name}.log", o.timeout_s)
        r = check_outputs(s, r, o)
        runs[s.name] = r
        C.say(f"== {s.name}: {r.status} in {C.fmt_s(r.wall_s)}" + (f" ({r.note})" if r.note else ""))
        state["scripts"][s.name] = {"status": r.status, "rc": r.rc, "wall_s": r.wall_s, "argv": argv_s,
                                    "finished": time.time(), "note": r.note}
        save_state(o.results, state)
        if r.status == "interrupted":
            meta["complete"] = True
            report()
            print(f"run_all: interrupted; wrote {o.report}", file=sys.stderr)
            return 130
        report()
    meta["complete"] = True
    report()
    bad = [r.name for r in runs.values() if r.status == "failed"]
    total = sum(r.wall_s or 0.0 for r in list(meta["build"]) + list(runs.values()) if r.status != "resumed")
    C.say(f"run_all: {len(o.selected) - len(bad)} of {len(o.selected)} script(s) ok in {C.fmt_s(total)}"
          + (f"; failed: {', '.join(bad)}" if bad else "") + f"; wrote {o.report}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
