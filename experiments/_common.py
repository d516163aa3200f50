"""Shared code of the Section 7 evaluation scripts and of ``run_all.py``.

* :func:`eval_main` is the whole of an evaluation script (``eval_leave_*.py``): argument parsing
  (``--db --out --methods --trials --labels --reuse-json``), the method defaults checked against
  :data:`ddid_jax.evaluation.protocols.METHODS` (a default that is not registered yet is dropped
  with a warning; an unknown method given on the command line is an error), a progress line per
  solve, :func:`~ddid_jax.evaluation.protocols.evaluate` with ``json_path=OUT/evaluation.json``
  and ``report_dir=OUT``, the reuse of prior-free methods' records from another evaluation's
  JSON, and ``OUT/summary.md`` (the paper's claim, the measured tables, whether the claim holds).
* :func:`metric_tables` formats methods x categories x the DESIGN.md metrics from an evaluation
  JSON; :class:`Claim` and the ``claims_*`` functions check the paper's claims against measured
  numbers (never typed-in ones) and say plainly when a claim does not hold or was not measured.

Prior-free methods (``METHODS[m].needs_prior is False``: ``ko-badler``, ``spacetime``) see only
the test trial's own kinematics and labels, so they give the same answer under every protocol;
``--reuse-json PATH`` takes their per-trial records from an earlier evaluation of the same
database (same file size and modification time when that JSON recorded them, same commit when
it recorded one, same contact labels) instead of solving them again. A method that needs a prior
is reused for a trial only when the trial's prior learns from exactly the same database trials
under both protocols (leave-trial-out and leave-subject-out for a subject with one trial): the
solve is then the same deterministic computation (bit-identical records, checked on the dev
data). Uncommitted code changes between the two runs are not detected.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import ddid_jax

ddid_jax.configure()  # XLA flags, worker pinning, compilation cache

from ddid_jax.evaluation.metrics import MEDIAN_KEYS, METRIC_KEYS
from ddid_jax.evaluation.protocols import CATEGORY_GROUPS
from ddid_jax.evaluation.report import TITLES

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "experiments" / "results"

#: Categories the dev data has, and the two groups the Section 7 claims talk about.
NEAR_CATEGORIES = ("walk", "run")
FAR_CATEGORIES = ("sprint", "jump")
"""Motions far from the rest of the database (7.3.2): the one sprint and the drop jumps."""
GROUP_ORDER = ("walk", "run", "walk+run", "jump", "sprint")
HEADLINE_METRICS = ("grf_err_n_per_kg", "cop_err_cm", "tau_hka_rmse_n_m_per_kg", "root_residual_pct_bw")
CONTACT_METRICS = ("grf_err_n_per_kg", "cop_err_cm")
BASELINES = ("ko-badler", "spacetime")
ABLATIONS = ("physics-only", "prior-only", "global-pca")
GROUP_NAMES = {"walk": "walking", "run": "running", "walk+run": "walking and running", "jump": "drop jumps",
               "sprint": "sprint", "overall": "all trials"}


def say(msg: str) -> None:
    print(msg, flush=True)


def warn(msg: str) -> None:
    print(f"warning: {msg}", file=sys.stderr, flush=True)


# ------------------------------------------------------------------------------------------------
# Small utilities
# ------------------------------------------------------------------------------------------------
def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """``text`` into ``path`` atomically (:func:`ddid_jax.evaluation.protocols.write_text_atomic`),
    creating its folder."""
    from ddid_jax.evaluation.protocols import write_text_atomic as write

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    return write(p, text)


def git_commit(repo: Path = REPO) -> str:
    """``<hash>`` of HEAD, with ``(+ uncommitted changes)`` when the tree is dirty outside
    ``experiments/results`` (what the experiments write there is not code); read only."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return "unknown (not a git checkout)"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                                ":(exclude)experiments/results"], cwd=repo,
                               capture_output=True, text=True, timeout=10)
        return head.stdout.strip() + (" (+ uncommitted changes)" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown (git not available)"


def command_line(script: str, argv: Sequence[str] | None) -> str:
    args = sys.argv[1:] if argv is None else list(argv)
    return f"python {script} " + " ".join(shlex.quote(a) for a in args)


def db_stat(db: str | os.PathLike) -> dict[str, int]:
    st = Path(db).stat()
    return {"size": int(st.st_size), "mtime_ns": int(st.st_mtime_ns)}


def load_json(path: str | os.PathLike) -> dict | None:
    """The JSON at ``path``; None when it is missing or unreadable."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def split_list(s: str | None) -> list[str] | None:
    if s is None:
        return None
    return [x.strip() for x in s.split(",") if x.strip()]


def finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def fmt(v: Any, digits: int = 3) -> str:
    """A table cell: 3 significant digits (one decimal from 100 up), ``–`` when undefined."""
    if not finite(v):
        return "–"
    if isinstance(v, int):
        return str(v)
    return f"{v:.{digits}g}" if abs(v) < 100 else f"{v:.1f}"


def fmt_s(seconds: float | None) -> str:
    if not finite(seconds):
        return "–"
    s = float(seconds)
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.1f} min"


def _hms(seconds: float) -> str:
    s = int(max(seconds, 0))
    return f"{s // 3600:d}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60:02d}:{s % 60:02d}"


# ------------------------------------------------------------------------------------------------
# Methods
# ------------------------------------------------------------------------------------------------
class UsageError(Exception):
    """A bad command line: one line on stderr, exit status 2."""


def resolve_methods(requested: str | None, defaults: Sequence[str], registry: dict | None = None) -> tuple[list[str], list[str]]:
    """(methods to evaluate, defaults dropped because they are not registered).

    With ``requested`` (the ``--methods`` string) every name must be in the registry; without it
    the defaults are used, less those not registered yet (each one warned about).
    """
    if registry is None:
        from ddid_jax.evaluation.protocols import METHODS as registry
    known = ", ".join(registry)
    if requested is not None:
        names = list(dict.fromkeys(split_list(requested) or []))
        if not names:
            raise UsageError(f"--methods is empty; known methods: {known}")
        unknown = [m for m in names if m not in registry]
        if unknown:
            raise UsageError(f"unknown method(s) {', '.join(unknown)}; known methods: {known}")
        return names, []
    names = [m for m in defaults if m in registry]
    dropped = [m for m in defaults if m not in registry]
    for m in dropped:
        warn(f"method {m!r} is not in ddid_jax.evaluation.protocols.METHODS yet (known: {known}); "
             f"dropped from the defaults: {m} not run")
    if not names:
        raise UsageError(f"none of the default methods {', '.join(defaults)} is registered; known methods: {known}")
    return names, dropped


# ------------------------------------------------------------------------------------------------
# Progress
# ------------------------------------------------------------------------------------------------
class Progress:
    """``on_event`` for :func:`evaluate`: a line per finished solve with count, elapsed and ETA.

    On a terminal a rich progress bar runs under the lines (as ``ddid evaluate`` does); in a log
    (``run_all.py`` captures the output) the lines alone.
    """

    def __init__(self, n_methods: int, stream=None):
        self.n_methods = max(int(n_methods), 1)
        self.stream = stream or sys.stdout
        self.done = 0
        self.total = 0
        self.t0 = time.perf_counter()
        self._bar = None
        self._task = None

    def __enter__(self) -> "Progress":
        if self.stream.isatty():
            try:
                from rich.console import Console
                from rich.progress import BarColumn, MofNCompleteColumn, Progress as RichProgress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

                self._console = Console(file=self.stream, highlight=False, soft_wrap=True)
                self._bar = RichProgress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                         TimeElapsedColumn(), TimeRemainingColumn(), console=self._console, transient=True)
                self._bar.__enter__()
                self._task = self._bar.add_task("evaluating", total=None)
            except ImportError:
                self._bar = None
        return self

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)
            self._bar = None

    def _print(self, line: str) -> None:
        if self._bar is not None:
            self._console.print(line, markup=False)
        else:
            print(line, file=self.stream, flush=True)

    def line(self, message: str) -> str:
        el = time.perf_counter() - self.t0
        pct = 100.0 * self.done / self.total if self.total else 0.0
        eta = el / self.done * (self.total - self.done) if self.done else float("nan")
        eta_s = _hms(eta) if finite(eta) else "?"
        return f"[{self.done:>{len(str(self.total))}d}/{self.total} {pct:3.0f}% {_hms(el)} elapsed, ~{eta_s} left] {message}"

    def __call__(self, e) -> None:
        if e.kind == "start":
            self.total = e.total * self.n_methods
            if self._bar is not None:
                self._bar.update(self._task, total=self.total, description=f"{e.trial} {e.method}")
        elif e.kind == "done":
            self.done += 1
            if self._bar is not None:
                self._bar.advance(self._task)
            self._print(self.line(e.message))
        elif e.kind == "prior":
            if self._bar is not None:
                self._bar.update(self._task, description=e.message)
            self._print(e.message)


# ------------------------------------------------------------------------------------------------
# Reuse of records from another evaluation
# ------------------------------------------------------------------------------------------------
def training_sets(trial_meta: dict[str, tuple[str, str]], protocol: str, tests: Sequence[str]) -> dict[str, frozenset]:
    """{test trial: the database trials its prior learns from under ``protocol``}.

    ``trial_meta``: {trial: (subject, category)} of the whole database. The rule is
    :meth:`ddid_jax.evaluation.protocols.Evaluation.keep`'s.
    """
    from types import SimpleNamespace

    from ddid_jax.evaluation.protocols import Evaluation

    rows = [SimpleNamespace(name=n, subject=s, category=c) for n, (s, c) in trial_meta.items()]
    judge = SimpleNamespace(protocol=protocol)
    out = {}
    for t in tests:
        s, c = trial_meta[t]
        keep = Evaluation.keep(judge, SimpleNamespace(name=t, subject=s, category=c))
        out[t] = frozenset(r.name for r in rows if keep(r))
    return out


def database_trials(db: str | os.PathLike) -> dict[str, tuple[str, str]]:
    """{trial: (subject, category)} of a motion database (attributes only, no arrays)."""
    from ddid_jax.io.database import MotionDatabase

    with MotionDatabase(db) as d:
        return {l.split()[0]: (l.split()[0].rsplit("/", 1)[0], l.split()[1]) for l in d.summary_lines()}


def reusable_records(reuse: dict | None, protocol: str, methods: Sequence[str], trials: Sequence[str],
                     db: str | os.PathLike, labels: str, registry: dict | None = None,
                     trial_meta: dict[str, tuple[str, str]] | None = None,
                     reference: str = "same-model") -> tuple[dict[str, dict], list[str]]:
    """({method: {trial: record}} that can be taken from ``reuse``, [notes on what was not]).

    A record is reused when ``reuse`` evaluated the same database file (same size and
    modification time, when it recorded them) with the same contact labels and no test database,
    and either the method needs no prior (its answer does not depend on the protocol), or the
    trial's prior learns from exactly the same database trials under both protocols (e.g.
    leave-trial-out and leave-subject-out for a subject with a single trial): then the solve is
    the same computation.
    """
    if registry is None:
        from ddid_jax.evaluation.protocols import METHODS as registry
    if reuse is None:
        return {}, []
    if reuse.get("labels") != labels:
        return {}, [f"not reused: that JSON has contact labels {reuse.get('labels')!r}, this run {labels!r}"]
    if reuse.get("reference_torques", "fitted") != reference:
        return {}, [f"not reused: that JSON's torque reference is {reuse.get('reference_torques', 'fitted')!r}, "
                    f"this run's {reference!r}"]
    if reuse.get("test_db") or reuse.get("protocol") == "test-db":
        return {}, ["not reused: that JSON evaluated a separate --test-db"]
    if Path(str(reuse.get("db", ""))).resolve() != Path(db).resolve():
        return {}, [f"not reused: that JSON evaluated {reuse.get('db')!r}, this run {str(db)!r}"]
    if "db_stat" in reuse and reuse["db_stat"] != db_stat(db):
        return {}, [f"not reused: {db} changed (size or modification time) since that JSON was written"]
    theirs, ours = str(reuse.get("git_commit") or "").split(" ")[0], git_commit().split(" ")[0]
    if theirs and ours and len(theirs) == len(ours) == 40 and theirs != ours:
        return {}, [f"not reused: that JSON was written by commit {theirs[:10]}, this is {ours[:10]}"]
    same: set[str] | None = None
    out: dict[str, dict] = {}
    notes: list[str] = []
    for m in methods:
        if m not in registry:
            continue
        per = reuse.get("methods", {}).get(m, {}).get("per_trial", {})
        have = [t for t in trials if t in per]
        if registry[m].needs_prior:
            if same is None:
                other = reuse.get("protocol")
                if other == protocol:
                    same = set(trials)
                elif other not in ("leave-trial-out", "leave-subject-out", "leave-category-out"):
                    same = set()
                else:
                    meta = trial_meta if trial_meta is not None else database_trials(db)
                    if not set(trials) <= set(meta):
                        same = set()
                    else:
                        a, b = training_sets(meta, protocol, trials), training_sets(meta, other, trials)
                        same = {t for t in trials if a[t] == b[t]}
            have = [t for t in have if t in same]
        if have:
            out[m] = {t: per[t] for t in have}
        if len(have) < len(trials) and per and not registry[m].needs_prior:
            notes.append(f"{m}: that JSON has no record of {len(trials) - len(have)} of the {len(trials)} trial(s); "
                         "those are solved")
    return out, notes


# ------------------------------------------------------------------------------------------------
# Tables
# ------------------------------------------------------------------------------------------------
def method_group(result: dict, method: str, group: str) -> dict | None:
    """The summary dict of ``method`` over ``group`` (a category, ``walk+run`` or ``overall``)."""
    d = result.get("methods", {}).get(method)
    if d is None:
        return None
    if group == "overall" or group in CATEGORY_GROUPS:
        g = d.get(group)
    else:
        g = d.get("per_category", {}).get(group)
    return g if isinstance(g, dict) else None


def groups_of(result: dict) -> list[str]:
    """The groups with at least one trial, in report order: walk, run, walk+run, others, overall."""
    cats: set[str] = set()
    for d in result.get("methods", {}).values():
        cats |= {c for c, g in d.get("per_category", {}).items() if (g.get("trials") or 0) + (g.get("failed") or 0) > 0}
    # walk+run only when it differs from a single category's table
    out = [g for g in GROUP_ORDER if g in cats or (g == "walk+run" and set(NEAR_CATEGORIES) <= cats)]
    out += sorted(cats - set(out))
    return out + ["overall"]


def table(rows: Sequence[tuple[str, dict | None]], first: str, metrics: Sequence[str] = METRIC_KEYS,
          extra: Sequence[str] = ("trials",), missing: str = "not run") -> list[str]:
    """Markdown table: one row per (label, summary dict); a None dict is a ``missing`` row."""
    head = [first, *[TITLES.get(k, k) for k in metrics], *extra]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label, d in rows:
        if d is None:
            out.append(f"| {label} | {missing} |" + " |" * (len(head) - 2))
            continue
        cells = [fmt(d.get(k)) for k in metrics] + [fmt(d.get(k)) for k in extra]
        out.append("| " + " | ".join([label, *cells]) + " |")
    return out


def metric_tables(result: dict, metrics: Sequence[str] = METRIC_KEYS, methods: Sequence[str] | None = None,
                  heading: str = "###") -> list[str]:
    """One table per category group (rows: methods, columns: metrics), markdown lines."""
    methods = list(methods or result.get("methods", {}))
    lines: list[str] = []
    for g in groups_of(result):
        n = max([(method_group(result, m, g) or {}).get("trials") or 0 for m in methods] or [0])
        lines += [f"{heading} {GROUP_NAMES.get(g, g)} ({g}; {n} trial(s))", ""]
        lines += table([(m, method_group(result, m, g)) for m in methods], "method", metrics, extra=("trials", "failed"))
        lines.append("")
        med = [f"{k}_median" for k in metrics if f"{k}_median" in MEDIAN_KEYS]
        rows = [(m, method_group(result, m, g)) for m in methods]
        if med and any(d is not None and d.get(med[0]) is not None for _, d in rows):
            lines += ["Medians over each trial's frames (mean over trials):", ""]
            lines += table(rows, "method", med, extra=())
            lines.append("")
    return lines


def headline_table(result: dict | None, groups: Sequence[str] = NEAR_CATEGORIES,
                   methods: Sequence[str] = ("ddid",) + BASELINES, metrics: Sequence[str] = HEADLINE_METRICS) -> list[str]:
    """Rows (category, method); a method absent from ``result`` is a 'not run' row. Each cell is
    the mean over trials, with the mean of the trials' medians over frames in brackets where the
    results have them (:data:`ddid_jax.evaluation.metrics.MEDIAN_KEYS`)."""
    head = ["motion", "method", *[TITLES.get(k, k) + (" (median)" if f"{k}_median" in MEDIAN_KEYS else "") for k in metrics],
            "trials"]

    def cell(d: dict, k: str) -> str:
        med = d.get(f"{k}_median")
        return fmt(d.get(k)) + (f" ({fmt(med)})" if med is not None else "")

    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for g in groups:
        for m in methods:
            d = None if result is None else method_group(result, m, g)
            label = GROUP_NAMES.get(g, g)
            if d is None:
                why = "not run" if result is None or m not in result.get("methods", {}) else f"no {label} trial"
                out.append(f"| {label} | {m} | {why} |" + " |" * (len(head) - 3))
                continue
            out.append("| " + " | ".join([label, m, *[cell(d, k) for k in metrics], fmt(d.get("trials"))]) + " |")
    return out


def all_frames_table(result: dict | None, groups: Sequence[str] = NEAR_CATEGORIES,
                     methods: Sequence[str] = ("ddid",) + BASELINES, metrics: Sequence[str] = HEADLINE_METRICS) -> list[str]:
    """The headline on every measured frame (``<key>_all_frames``: no frame left out for off-plate
    support), a sensitivity table beside the headline; rows as :func:`headline_table`."""
    head = ["motion", "method", *[TITLES.get(k, k) + ", all frames" for k in metrics], "trials"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for g in groups:
        for m in methods:
            d = None if result is None else method_group(result, m, g)
            if d is None:
                continue
            out.append("| " + " | ".join([GROUP_NAMES.get(g, g), m, *[fmt(d.get(f"{k}_all_frames")) for k in metrics],
                                          fmt(d.get("trials"))]) + " |")
    return out


def exclusion_lines(result: dict | None) -> list[str]:
    """Markdown: per trial, the frames left out of scoring and why (the records' ``excluded_frames``,
    :data:`ddid_jax.evaluation.protocols.EXCLUSION_REASONS`), and the trials left out of the means
    because a compared method failed them."""
    from ddid_jax.evaluation.protocols import EXCLUSION_REASONS

    if result is None:
        return []
    rows = []
    for t in result.get("trials", []):
        rec = next((d["per_trial"][t] for d in result.get("methods", {}).values()
                    if t in d.get("per_trial", {}) and "excluded_frames" in d["per_trial"][t]), None)
        if rec is None:
            continue
        ex = rec.get("excluded_frames") or {}
        why = "; ".join(f"{v['frames']} {EXCLUSION_REASONS.get(k, k)} (frames {v['ranges']})" for k, v in ex.items())
        rows.append(f"| {t} | {rec.get('frames')} | {rec.get('scored_frames')} | {why or 'none'} |")
    out = ["| trial | frames | scored frames | left out of scoring, and why |", "|---|---|---|---|", *rows] if rows else []
    left = sorted({t for d in result.get("methods", {}).values() for t in d.get("left_out_of_means") or []})
    failed = {m: sorted(d.get("failed") or {}) for m, d in result.get("methods", {}).items() if d.get("failed")}
    if failed:
        out += ["", "Failed: " + "; ".join(f"{m}: {', '.join(ts)}" for m, ts in failed.items())
                + (f". Left out of every method's means (not solved by all): {', '.join(left)}." if left else ".")]
    return out


# ------------------------------------------------------------------------------------------------
# Claims
# ------------------------------------------------------------------------------------------------
HOLDS, FAILS, NOT_RUN = "holds", "does not hold", "not run"


@dataclasses.dataclass
class Claim:
    """One claim of the paper checked against measured numbers."""

    section: str
    statement: str
    checks: list[tuple[str, str]]  # (status, detail) per comparison
    note: str = ""
    informational: bool = False  # numbers only, no pass / fail

    @property
    def status(self) -> str:
        if self.informational:
            return "measured (no pass/fail)"
        measured = [s for s, _ in self.checks if s in (HOLDS, FAILS)]
        if not measured:
            return NOT_RUN
        fails = sum(s == FAILS for s in measured)
        missing = len(self.checks) - len(measured)
        if fails:
            return f"{FAILS} ({fails} of {len(measured)} measured comparisons fail)"
        if missing:
            return f"{HOLDS} where measured ({missing} comparison(s) not run)"
        return HOLDS

    def markdown(self) -> list[str]:
        tag = self.status
        lines = [f"- **{self.section}: {self.statement}** — {('**' + tag + '**') if tag.startswith(FAILS) else tag}."]
        order = {FAILS: 0, NOT_RUN: 2}
        for s, d in sorted(self.checks, key=lambda c: order.get(c[0], 1)):
            mark = {HOLDS: " — holds", FAILS: " — **does not hold**", NOT_RUN: ""}.get(s, "")
            lines.append(f"  - {d}{mark}")
        if self.note:
            lines.append(f"  - note: {self.note}")
        return lines


def _metric_unit(metric: str) -> str:
    t = TITLES.get(metric, metric)
    return t.split(" (")[0], (t.split(" (")[1].rstrip(")") if " (" in t else "")


def compare_lower(result: dict | None, a: str, b: str, group: str, metric: str,
                  result_b: dict | None = None) -> tuple[str, str]:
    """(status, detail) of 'method ``a``'s ``metric`` is lower than ``b``'s on ``group``'."""
    rb = result if result_b is None else result_b
    name, unit = _metric_unit(metric)
    label = f"{GROUP_NAMES.get(group, group)}, {name}"
    for m, r in ((a, result), (b, rb)):
        if r is None or m not in r.get("methods", {}):
            return NOT_RUN, f"{label}: {m} not run"
    ga, gb = method_group(result, a, group), method_group(rb, b, group)
    for m, g in ((a, ga), (b, gb)):
        if g is None or not (g.get("trials") or 0):
            failed = (g or {}).get("failed") or 0
            why = f"{m} failed on every {GROUP_NAMES.get(group, group)} trial" if failed else f"no {GROUP_NAMES.get(group, group)} trial evaluated"
            return NOT_RUN, f"{label}: {why}"
    va, vb = ga.get(metric), gb.get(metric)
    if not finite(va) or not finite(vb):
        return NOT_RUN, f"{label}: undefined ({a} {fmt(va)}, {b} {fmt(vb)})"
    rel = (vb - va) / abs(vb) * 100 if vb else float("nan")
    how = f"{a} {abs(rel):.0f} % {'lower' if rel >= 0 else 'higher'}" if finite(rel) else ""
    sign = "<" if va < vb else "≥"
    return (HOLDS if va < vb else FAILS), f"{label}: {a} {fmt(va)} {sign} {b} {fmt(vb)} {unit} ({how})"


def claim_lower(section: str, statement: str, result: dict | None, a: str, others: Sequence[str],
                groups: Sequence[str], metrics: Sequence[str], note: str = "") -> Claim:
    checks = [compare_lower(result, a, b, g, k) for b in others for g in groups for k in metrics]
    return Claim(section, statement, checks, note)


def claims_leave_trial_out(result: dict | None) -> list[Claim]:
    """7.2.1-7.2.3: against the plates, ddid beats single-frame ID and spacetime on every motion."""
    groups = [g for g in groups_of(result or {}) if g not in ("overall", "walk+run")] or list(NEAR_CATEGORIES)
    metrics = CONTACT_METRICS + ("tau_hka_rmse_n_m_per_kg",)
    out = [
        claim_lower("7.2.2", "ddid's contact and hip/knee/ankle torque errors are lower than single-frame inverse "
                    "dynamics with the Ko & Badler split, on every kind of motion (leave-trial-out)",
                    result, "ddid", ["ko-badler"], groups, metrics),
        claim_lower("7.2.3", "ddid's contact and hip/knee/ankle torque errors are lower than spacetime optimisation's, "
                    "on every kind of motion (leave-trial-out)", result, "ddid", ["spacetime"], groups, metrics),
    ]
    info = []
    for g in groups:
        d = None if result is None else method_group(result, "ddid", g)
        if d and d.get("trials"):
            info.append(("info", f"{GROUP_NAMES.get(g, g)}: GRF {fmt(d.get('grf_err_n_per_kg'))} N/kg, COP "
                                 f"{fmt(d.get('cop_err_cm'))} cm, tau hip/knee/ankle {fmt(d.get('tau_hka_rmse_n_m_per_kg'))} N m/kg "
                                 f"({d.get('trials')} trial(s))"))
    out.insert(0, Claim("7.2.1", "ddid's errors against the measured plates, cross-validated (the paper gives them in its "
                        "supplementary material, not as a number to meet)", info or [(NOT_RUN, "ddid not run")],
                        informational=bool(info)))
    return out


def claims_leave_subject_out(result: dict | None) -> list[Claim]:
    """7.3.1 (new people, the headline) and 7.4 (components)."""
    return [
        claim_lower("7.3.1", "with a prior of other people only, ddid's GRF and COP errors are lower than both Ko & "
                    "Badler's and spacetime's, on walking and on running (leave-subject-out)",
                    result, "ddid", BASELINES, NEAR_CATEGORIES, CONTACT_METRICS),
        claim_lower("7.4 prior term", "the prior term improves the contact force and COP: ddid's GRF and COP errors "
                    "are lower than physics-only's on walking and on running", result, "ddid", ["physics-only"],
                    NEAR_CATEGORIES, CONTACT_METRICS),
        claim_lower("7.4 physical term", "the physical term matters: ddid's GRF error and root residual are lower than "
                    "prior-only's on walking and on running", result, "ddid", ["prior-only"], NEAR_CATEGORIES,
                    ("grf_err_n_per_kg", "root_residual_pct_bw")),
        claim_lower("7.4 prior model", "local PCA per frame beats one global PCA per contact primitive: ddid's GRF and "
                    "COP errors are lower than global-pca's on walking and on running", result, "ddid", ["global-pca"],
                    NEAR_CATEGORIES, CONTACT_METRICS),
    ]


def claims_leave_category_out(result: dict | None) -> list[Claim]:
    """7.3.2: new motions; near (walk, run) and far (sprint, drop jumps) reported apart."""
    return [
        claim_lower("7.3.2 near", "with no example of the trial's own category in the prior, ddid's GRF and COP errors "
                    "are still lower than Ko & Badler's on walking and on running (leave-category-out)",
                    result, "ddid", ["ko-badler"], NEAR_CATEGORIES, CONTACT_METRICS),
        claim_lower("7.3.2 far", "on motions far from the database (the sprint, the drop jumps) ddid's GRF and COP "
                    "errors are lower than Ko & Badler's (leave-category-out)", result, "ddid", ["ko-badler"],
                    FAR_CATEGORIES, CONTACT_METRICS,
                    note="the paper itself reports that a motion far from its database (walking upstairs) was "
                         "'not satisfactory', better without the prior term"),
    ]


def claim_ratio(section: str, statement: str, a: dict | None, b: dict | None, a_name: str, b_name: str,
                groups: Sequence[str], metrics: Sequence[str], method: str = "ddid") -> Claim:
    """Informational: ``method``'s metric under evaluation ``a`` over that under ``b``."""
    checks = []
    for g in groups:
        for k in metrics:
            name, unit = _metric_unit(k)
            label = f"{GROUP_NAMES.get(g, g)}, {name}"
            ga = None if a is None else method_group(a, method, g)
            gb = None if b is None else method_group(b, method, g)
            if not ga or not gb or not finite(ga.get(k)) or not finite(gb.get(k)) or not (ga.get("trials") and gb.get("trials")):
                missing = a_name if not ga or not ga.get("trials") else b_name
                checks.append((NOT_RUN, f"{label}: {method} {missing} not measured"))
                continue
            ratio = ga[k] / gb[k] if gb[k] else float("nan")
            checks.append(("info", f"{label}: {a_name} {fmt(ga[k])} vs {b_name} {fmt(gb[k])} {unit} "
                                   f"(x{fmt(ratio)})"))
    has = any(s == "info" for s, _ in checks)
    notes = []
    for doc, name in ((a, a_name), (b, b_name)):
        ts = ((doc or {}).get("methods", {}).get(method) or {}).get("reused_trials") or []
        if ts:
            notes.append(f"{len(ts)} of the {name} {method} records are the other evaluation's (the trial's prior is the "
                         "same under both protocols), so those trials count the same on both sides")
    return Claim(section, statement, checks, informational=has, note="; ".join(notes))


def claims_heavy_object(heavy: dict | None) -> list[Claim]:
    """Fig. 9: the coronal moment's response to a load the database never saw (two claims)."""
    st = "with the physical term the coronal-plane moments respond to the load in the direction rigid-body " \
         "mechanics expects, and without it they do not"
    st2 = "loaded, with the physical term, the left-stance moment (the load's side) is smaller than the right-stance one"
    if heavy is None or not {"ddid", "prior-only"} <= set(heavy.get("methods", {})) or "quasi_static_change" not in heavy:
        return [Claim("7.4 heavy object (Fig. 9)", st, [(NOT_RUN, "heavy_object.json missing or incomplete")]),
                Claim("7.4 heavy object (Fig. 9), absolute", st2, [(NOT_RUN, "heavy_object.json missing or incomplete")])]
    d, p = heavy["methods"]["ddid"], heavy["methods"]["prior-only"]
    e = heavy["quasi_static_change"]["asymmetry_r_minus_l"]
    dc, pc = d["change_asymmetry"], p["change_asymmetry"]
    load = f"{fmt(heavy.get('load_kg'))} kg at {heavy.get('body')}"
    same = (dc > 0) == (e > 0) and dc != 0
    share = f"{abs(dc / e) * 100:.0f} %" if e else "–"
    response = Claim("7.4 heavy object (Fig. 9)", st + f" ({load}, {heavy.get('trial')})", [
        (HOLDS if same else FAILS,
         f"with the physical term (ddid) the asymmetry R - L changes by {dc:+.3f} N m/kg; quasi-static mechanics "
         f"expects {e:+.3f} (same sign: {'yes' if same else 'no'}; ddid's change is {share} of it)"),
        (HOLDS if abs(dc) > abs(pc) else FAILS,
         f"without it (prior-only) the change is {pc:+.3f} N m/kg, {'smaller' if abs(pc) < abs(dc) else 'not smaller'} "
         f"in size than with it ({abs(pc):.3f} vs {abs(dc):.3f})"),
    ])
    lo, un = d["loaded"], d["unloaded"]
    body = str(heavy.get("body") or "")
    side = "l" if body.endswith("_l") else "r" if body.endswith("_r") else None
    if side is None:
        return [response, Claim("7.4 heavy object (Fig. 9), absolute", st2, [(NOT_RUN, f"the side of body {body!r} is not known")])]
    other = "r" if side == "l" else "l"
    st2 = st2.replace("left-stance moment (the load's side) is smaller than the right-stance one",
                      f"{'left' if side == 'l' else 'right'}-stance moment (the load's side) is smaller than the "
                      f"{'right' if side == 'l' else 'left'}-stance one")
    smaller = lo[f"stance_{side}_n_m_per_kg"] < lo[f"stance_{other}_n_m_per_kg"]
    meas = heavy.get("measured") or {}
    note = ""
    if finite(meas.get("stance_r_n_m_per_kg")) and finite(meas.get("stance_l_n_m_per_kg")):
        note = (f"this subject's own plates (no load) give R {meas['stance_r_n_m_per_kg']:.3f}, L "
                f"{meas['stance_l_n_m_per_kg']:.3f} N m/kg: the walk is asymmetric before any load is added")
    absolute = Claim("7.4 heavy object (Fig. 9), absolute", st2, [
        (HOLDS if smaller else FAILS,
         f"ddid, loaded: {side.upper()} stance {lo[f'stance_{side}_n_m_per_kg']:.3f} {'<' if smaller else '≥'} "
         f"{other.upper()} stance {lo[f'stance_{other}_n_m_per_kg']:.3f} N m/kg (unloaded: L "
         f"{un['stance_l_n_m_per_kg']:.3f}, R {un['stance_r_n_m_per_kg']:.3f})"),
    ], note=note)
    return [response, absolute]


def claims_markdown(claims: Iterable[Claim]) -> list[str]:
    out: list[str] = []
    for c in claims:
        out += c.markdown()
    return out


# ------------------------------------------------------------------------------------------------
# One evaluation script
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class EvalSpec:
    """What distinguishes one Section 7 evaluation script from another."""

    name: str  # evaluation name, e.g. "leave_trial_out"; default OUT is results/evaluation_<name>
    protocol: str
    script: str  # path relative to the repository, for the command line
    title: str
    paper_claim: str  # the paper's claim, in words
    default_methods: tuple[str, ...]
    claims: Callable[[dict], list[Claim]]
    notes: tuple[str, ...] = ()

    def default_out(self, labels: str = "ground-truth", results: Path = RESULTS) -> Path:
        return results / (f"evaluation_{self.name}" + ("_kinematic_labels" if labels == "kinematic" else ""))


def eval_parser(spec: EvalSpec) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=spec.script, description=f"{spec.title}.")
    p.add_argument("--db", required=True, type=Path, help="preprocessed motion database (the prior learns from it)")
    p.add_argument("--out", type=Path, help=f"output folder (default experiments/results/evaluation_{spec.name}/, "
                                            "with _kinematic_labels for --labels kinematic)")
    p.add_argument("--methods", help=f"comma-separated methods (default {','.join(spec.default_methods)}; defaults "
                                     "that are not registered yet are dropped with a warning)")
    p.add_argument("--trials", help="comma-separated DATASET/SUBJECT/TRIAL subset (default: every trial)")
    p.add_argument("--labels", choices=["ground-truth", "kinematic"], default="ground-truth",
                   help="contact labels from the plates (the paper's protocol) or from the kinematics alone")
    p.add_argument("--reference-torques", choices=["same-model", "fitted"], default="same-model",
                   help="ground-truth torques on the model the methods solve on (default), or on the subject's "
                        "Eq. 4 fitted model (ddid_jax.evaluation.protocols.REFERENCE_TORQUES)")
    p.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                   help="solve the trials in this many processes, one per CPU core, and merge their results "
                        "(default: 2 on a machine with 2 or more cores)")
    p.add_argument("--reuse-json", type=Path, help="evaluation JSON of the same database whose records are taken "
                                                   "instead of solving again: those of the methods that need no prior "
                                                   "(ko-badler, spacetime), and those of trials whose prior learns "
                                                   "from the same database trials under both protocols")
    return p


def split_trials(trials: Sequence[str], frames: dict[str, int], n: int, per_trial: int = 300) -> list[list[str]]:
    """``trials`` in ``n`` groups of about equal cost (frames plus ``per_trial`` for each trial's
    compilation and prior), largest first, each group in the original order."""
    load = [0] * n
    groups: list[list[str]] = [[] for _ in range(n)]
    for t in sorted(trials, key=lambda t: -frames.get(t, 0)):
        k = load.index(min(load))
        groups[k].append(t)
        load[k] += frames.get(t, 0) + per_trial
    order = {t: i for i, t in enumerate(trials)}
    return [sorted(g, key=order.get) for g in groups if g]


def evaluate_in_parallel(spec: "EvalSpec", db: Path, methods: Sequence[str], trials: Sequence[str], labels: str,
                         out: Path, command: str, jobs: int, reference: str = "same-model") -> dict:
    """:func:`evaluate` of ``trials`` split over ``jobs`` processes (this script with ``--jobs 1``,
    each pinned to its own core by ``DDID_JAX_PIN``), merged into one result; every method's
    records are independent per trial, so the merge is exact. Figures land in ``out``."""
    import shutil
    import subprocess

    from ddid_jax.evaluation.protocols import Evaluation, summarize_methods

    with Evaluation(db, spec.protocol, labels=labels) as ev:
        frames = {t: int(ev.trial(t)[0].n_frames) for t in trials}
    groups = split_trials(trials, frames, jobs)
    parts = [out / f".part{k}" for k in range(len(groups))]
    procs = []
    for k, (group, part) in enumerate(zip(groups, parts)):
        shutil.rmtree(part, ignore_errors=True)
        cmd = [sys.executable, str(REPO / spec.script), "--db", str(db), "--out", str(part), "--methods",
               ",".join(methods), "--trials", ",".join(group), "--labels", labels, "--jobs", "1",
               "--reference-torques", reference]
        say(f"job {k + 1}/{len(groups)}: {len(group)} trial(s), {sum(frames[t] for t in group)} frames")
        procs.append(subprocess.Popen(cmd, env={**os.environ, "DDID_JAX_PIN": str(k)}))
    codes = [p.wait() for p in procs]
    docs = [load_json(part / "evaluation.json") for part in parts]
    if any(c != 0 for c in codes) or any(d is None for d in docs):
        raise UsageError(f"a parallel job failed (exit codes {codes}); its log is above")
    result = dict(docs[0])
    result.update(command=command, trials=list(trials), complete=all(d.get("complete") for d in docs),
                  prior_build_s=max(float(d.get("prior_build_s") or 0.0) for d in docs), jobs=len(groups))
    result["methods"] = {}
    for m in methods:
        per = {}
        for d in docs:
            per.update(d.get("methods", {}).get(m, {}).get("per_trial", {}))
        per = {t: per[t] for t in trials if t in per}
        result["methods"][m] = {"overall": {}, "per_trial": per}
    result["common_trials"] = summarize_methods(result["methods"])
    for part in parts:
        for png in part.glob("*.png"):
            shutil.move(str(png), str(out / png.name))
        shutil.rmtree(part, ignore_errors=True)
    return result


def merge_reused(result: dict, reused: dict[str, dict], methods: Sequence[str], trials: Sequence[str],
                 source: str | os.PathLike | None) -> dict:
    """``result`` (what was solved) with the reused records, re-summarised on the trials every
    method solved, in ``methods`` order."""
    from ddid_jax.evaluation.protocols import summarize_methods

    merged = dict(result)
    merged["trials"] = list(trials)
    merged["methods"] = {}
    ran = result.get("methods", {})
    for m in methods:
        got = reused.get(m, {})
        solved = ran.get(m, {}).get("per_trial", {})
        per = {}
        for t in trials:
            if t in solved:
                per[t] = solved[t]
            elif t in got:
                per[t] = dict(got[t], reused_from=str(source))
        if not per:
            continue
        d = dict(ran.get(m, {}))
        d.update(overall={}, per_trial=per)
        reused_here = [t for t in trials if t in got and t not in solved]
        if reused_here:
            d["reused_trials"] = reused_here
            d["reused_from"] = str(source)
        merged["methods"][m] = d
    merged["common_trials"] = summarize_methods(merged["methods"])
    return merged


def _empty_result(spec: EvalSpec, db: Path, trials: list[str], labels: str, command: str,
                  reference: str = "same-model") -> dict:
    return {"protocol": spec.protocol, "command": command, "labels": labels, "reference_torques": reference,
            "db": str(db), "test_db": None, "trials": trials, "complete": True, "methods": {}, "prior_build_s": 0.0}


def _insert_note(report_md: Path, note: str) -> None:
    if not report_md.exists():
        return
    lines = report_md.read_text().splitlines()
    at = next((i + 1 for i, l in enumerate(lines) if l.startswith("Command:")), 1)
    lines[at:at] = ["", note]
    write_text_atomic(report_md, "\n".join(lines) + "\n")


def reuse_lines(result: dict, registry: dict | None = None) -> list[str]:
    """One sentence per method whose records were (partly) reused, saying why that is exact."""
    if registry is None:
        from ddid_jax.evaluation.protocols import METHODS as registry
    src_doc_protocol = result.get("reused_protocol") or "the other evaluation"
    out = []
    n = len(result.get("trials", []))
    for m, d in result.get("methods", {}).items():
        ts = d.get("reused_trials") or []
        if not ts:
            continue
        which = f"all {n} trial(s)" if len(ts) == n else f"{len(ts)} of {n} trial(s) ({', '.join(ts)})"
        if m in registry and not registry[m].needs_prior:
            why = "it needs no prior, so its answer is the same under every protocol"
        else:
            why = (f"under {src_doc_protocol} the prior of each of these trials learns from exactly the same "
                   "database trials as here (the same computation)")
        out.append(f"{m}: the records of {which} are reused from `{d.get('reused_from')}`: {why}; their timings "
                   f"are that run's, and their curves are in that folder's figures (`{Path(str(d.get('reused_from'))).parent}`), "
                   "not in this folder's")
    return out


def reference_text(reference: str) -> str:
    """What a JSON's ``reference_torques`` means, in words."""
    return {"same-model": "same-model (inverse dynamics with the reconciled contact on the imported model that every "
                          "method solves on)",
            "fitted": "fitted (the torques of `ddid preprocess`: the reconciled contact on the subject's Eq. 4 fitted, "
                      "for flagged subjects mass-corrected, model; every method carries that model difference)"
            }.get(reference, str(reference))


def summary_markdown(spec: EvalSpec, result: dict, command: str, commit: str, wall_s: float,
                     dropped: Sequence[str], reuse_notes: Sequence[str]) -> str:
    methods = list(result.get("methods", {}))
    L = [f"# {spec.title}", "", f"Command: `{command}`", "", f"- code: git commit {commit}",
         f"- protocol: {spec.protocol}; database `{result.get('db')}`; contact labels: {result.get('labels')}; "
         f"scored against the measured plates (DESIGN.md)",
         f"- torque reference: {reference_text(result.get('reference_torques', 'fitted'))}",
         f"- trials: {len(result.get('trials', []))}" + ("" if result.get("complete") else " (partial: the run did not finish)"),
         f"- methods: {', '.join(methods)}"]
    for m in dropped:
        L.append(f"- {m} not run: it is not in `METHODS` yet")
    L += [f"- reuse: {x}" for x in reuse_lines(result)]
    L += [f"- reuse: {x}" for x in reuse_notes]
    L += [f"- wall time of this script: {fmt_s(wall_s)}"
          + (f" (prior features {fmt_s(result.get('prior_build_s'))})" if result.get("prior_build_s") else ""), ""]
    for n in spec.notes:
        L += [n, ""]
    L += ["## The paper's claim", "", spec.paper_claim, "", "## Measured (mean over trials)", ""]
    common = result.get("common_trials")
    if common is not None:
        L += [f"Every method is averaged over the {len(common)} trial(s) that all of them solved.", ""]
    L += metric_tables(result, heading="###")
    L += ["## All frames (sensitivity)", "",
          "The same means scored on every measured frame, nothing left out for off-plate support:", ""]
    L += all_frames_table(result, groups=[g for g in groups_of(result) if g != "overall"], methods=methods) + [""]
    ex = exclusion_lines(result)
    if ex:
        L += ["## Frames left out of scoring", ""] + ex + [""]
    L += ["## Does the claim hold?", ""]
    L += claims_markdown(spec.claims(result))
    L += ["", "Per-trial numbers and the per-trial figures (Fig. 7 style): [report.md](report.md); "
          "machine-readable: [evaluation.json](evaluation.json)."]
    return "\n".join(L) + "\n"


def eval_main(spec: EvalSpec, argv: Sequence[str] | None = None) -> int:
    """The whole of an evaluation script; returns the exit status."""
    t0 = time.perf_counter()
    args = eval_parser(spec).parse_args(argv)
    command = command_line(spec.script, argv)
    try:
        from ddid_jax.errors import DDIDError
    except ImportError as exc:  # pragma: no cover - broken environment
        print(f"error: cannot import ddid_jax: {exc}", file=sys.stderr)
        return 2
    try:
        methods, dropped = resolve_methods(args.methods, spec.default_methods)
        if not args.db.is_file():
            raise UsageError(f"no database at {args.db} (build one with `ddid import DIR --db DB` and `ddid preprocess --db DB`)")
        trials_req = split_list(args.trials)
        if args.trials is not None and not trials_req:
            raise UsageError("--trials is empty")
        out = args.out or spec.default_out(args.labels)
        from ddid_jax.evaluation.protocols import Evaluation, evaluate, write_json_atomic

        with Evaluation(args.db, spec.protocol, labels=args.labels) as ev:
            trials = ev.test_trials(trials_req)
        out.mkdir(parents=True, exist_ok=True)
        reuse_doc = None
        if args.reuse_json is not None:
            reuse_doc = load_json(args.reuse_json)
            if reuse_doc is None:
                warn(f"--reuse-json {args.reuse_json}: missing or not JSON; every method is solved")
        reused, reuse_notes = reusable_records(reuse_doc, spec.protocol, methods, trials, args.db, args.labels,
                                               reference=args.reference_torques)
        for n in reuse_notes:
            warn(n)
        need = {m: [t for t in trials if t not in reused.get(m, {})] for m in methods}
        to_run = [m for m in methods if need[m]]
        solve = [t for t in trials if any(t in need[m] for m in to_run)]
        for m, recs in reused.items():
            say(f"{m}: reusing the records of {len(recs)} of {len(trials)} trial(s) from {args.reuse_json}")
        say(f"{spec.title}: protocol {spec.protocol}, {len(trials)} trial(s); solving {', '.join(to_run) or 'nothing'}"
            + (f" on {len(solve)} trial(s)" if to_run else "") + f"; writing {out}")
        json_path = out / "evaluation.json"
        from ddid_jax.evaluation.report import figure_name

        for t in trials:  # an earlier run's figure of a trial not solved now would be mistaken for this run's
            if t not in solve:
                (out / figure_name(t)).unlink(missing_ok=True)
        if to_run and args.jobs > 1 and len(solve) > 1:
            result = evaluate_in_parallel(spec, args.db, to_run, solve, args.labels, out, command, args.jobs,
                                          args.reference_torques)
        elif to_run:
            with Progress(len(to_run)) as prog:
                result = evaluate(args.db, spec.protocol, to_run, trials=solve, labels=args.labels, on_event=prog,
                                  json_path=json_path, report_dir=out, command=command,
                                  reference=args.reference_torques)
        else:
            result = _empty_result(spec, args.db, trials, args.labels, command, args.reference_torques)
        result = merge_reused(result, reused, methods, trials, args.reuse_json)
        if reused:
            result["reused_protocol"] = reuse_doc.get("protocol")
        result["db_stat"] = db_stat(args.db)
        result["dropped_methods"] = list(dropped)
        result["git_commit"] = commit = git_commit()
        result["script_wall_s"] = time.perf_counter() - t0
        write_json_atomic(json_path, result)
        from ddid_jax.evaluation.report import write_markdown

        write_markdown(result, out)
        lines = reuse_lines(result)
        if lines:
            _insert_note(out / "report.md", "Reused records: " + " ".join(f"{x}." for x in lines))
        text = summary_markdown(spec, result, command, commit, result["script_wall_s"], dropped, reuse_notes)
        write_text_atomic(out / "summary.md", text)
    except (UsageError, DDIDError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; the JSON keeps the trials that finished (\"complete\": false)", file=sys.stderr)
        return 130
    for m, d in result["methods"].items():
        o = d.get("overall", {})
        r = len(d.get("reused_trials") or [])
        say(f"{m} overall ({o.get('trials')} trial(s), {o.get('failed')} failed): grf {fmt(o.get('grf_err_n_per_kg'))} N/kg, "
            f"cop {fmt(o.get('cop_err_cm'))} cm, tau_hka {fmt(o.get('tau_hka_rmse_n_m_per_kg'))} N m/kg, "
            f"root {fmt(o.get('root_residual_pct_bw'))} %BW" + (f" ({r} trial(s) reused)" if r else ""))
    for c in spec.claims(result):
        say(f"claim {c.section}: {c.status}")
    say(f"wrote {json_path}, {out / 'report.md'} and {out / 'summary.md'} in {fmt_s(time.perf_counter() - t0)}")
    return 0
