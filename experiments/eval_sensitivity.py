"""Sensitivity of the leave-subject-out headline (issue 14): the settings chosen on the dev trials,
the time alignment, and the spacetime baseline's iteration budget.

    python experiments/eval_sensitivity.py --db dev.h5 [--out experiments/results/sensitivity]
        [--variants untuned,spacetime_4x,no_offset] [--trials T1,T2] [--resume]

Every variant is ``ddid evaluate``'s leave-subject-out protocol on the same database and
trials as the headline (`experiments/eval_leave_subject_out.py`), scored the same way:

* ``untuned``: ddid with ``sigma_physics`` at 0.01 instead of the 0.002 chosen on the dev
  trials (``experiments/sweep_solver.py``; the paper gives no value for its units, and 0.01,
  one per cent of body weight, is the plain choice before any sweep). Every other setting of
  the solver is the paper's (weights 2, 2, 100, 1 and its smoothness; the prior's k, energy).
* ``spacetime_4x``: the spacetime baseline with four times its subproblem step budget
  (``inner_steps`` 8 -> 32): it stops at its step limit on every trial with the default.
* ``no_offset``: the database preprocessed without the kinematics-to-plate time alignment
  (``PreprocessConfig(align=False)``, a copy of ``--db`` beside the output), then ddid, Ko &
  Badler and spacetime on it: how much the headline owes to the offsets of
  ``ddid preprocess``.

Writes ``OUT/<variant>/evaluation.json`` and ``report.md`` per variant, ``OUT/sensitivity.json``
(where they are) and ``OUT/summary.md``
(each variant's means beside the headline's, from
``experiments/results/evaluation_leave_subject_out/evaluation.json`` when it is there).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common as C  # noqa: E402

VARIANTS = ("untuned", "spacetime_4x", "no_offset")
UNTUNED_SIGMA = 0.01
SPACETIME_INNER_STEPS = 32


def _register() -> dict[str, tuple[str, str]]:
    """Variant methods added to the registry: {name: (base method, what differs)}."""
    from ddid_jax.baselines.spacetime import SpacetimeConfig
    from ddid_jax.evaluation import protocols as P
    from ddid_jax.solver.terms import SolverConfig

    added = {
        f"ddid-sigma{UNTUNED_SIGMA:g}": ("ddid", f"sigma_physics {UNTUNED_SIGMA:g} (tuned: {SolverConfig().sigma_physics:g})"),
        f"spacetime-steps{SPACETIME_INNER_STEPS}": ("spacetime", f"inner_steps {SPACETIME_INNER_STEPS} "
                                                                 f"(default {SpacetimeConfig().inner_steps})"),
    }
    P.METHODS[f"ddid-sigma{UNTUNED_SIGMA:g}"] = P.configured_method("ddid", f"ddid-sigma{UNTUNED_SIGMA:g}",
                                                                    SolverConfig(sigma_physics=UNTUNED_SIGMA))
    P.METHODS[f"spacetime-steps{SPACETIME_INNER_STEPS}"] = P.configured_method(
        "spacetime", f"spacetime-steps{SPACETIME_INNER_STEPS}", SpacetimeConfig(inner_steps=SPACETIME_INNER_STEPS))
    return added


def _evaluate(db: Path, methods: list[str], trials: list[str] | None, out: Path, command: str, resume: bool) -> dict:
    from ddid_jax.evaluation.protocols import evaluate

    out.mkdir(parents=True, exist_ok=True)
    with C.Progress(len(methods)) as prog:
        return evaluate(db, "leave-subject-out", methods, trials=trials, on_event=prog, json_path=out / "evaluation.json",
                        report_dir=out, command=command, resume=resume)


def _rows(doc: dict | None, method: str, label: str) -> list[tuple[str, dict | None]]:
    return [(f"{label}, {C.GROUP_NAMES.get(g, g)}", None if doc is None else C.method_group(doc, method, g))
            for g in C.NEAR_CATEGORIES]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--db", type=Path, required=True)
    p.add_argument("--out", type=Path, default=C.RESULTS / "sensitivity")
    p.add_argument("--variants", default=",".join(VARIANTS))
    p.add_argument("--trials", help="comma-separated subset (default: every trial)")
    p.add_argument("--resume", action="store_true", help="continue interrupted variants from their JSON")
    p.add_argument("--headline", type=Path, default=C.RESULTS / "evaluation_leave_subject_out" / "evaluation.json")
    a = p.parse_args(argv)
    t0 = time.perf_counter()
    command = C.command_line("experiments/eval_sensitivity.py", argv)
    variants = [v for v in a.variants.split(",") if v]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        print(f"error: unknown variant(s) {unknown}; known: {', '.join(VARIANTS)}", file=sys.stderr)
        return 2
    if not a.db.is_file():
        print(f"error: no database at {a.db}", file=sys.stderr)
        return 2
    import ddid_jax

    ddid_jax.configure()
    added = _register()
    trials = C.split_list(a.trials)
    docs: dict[str, dict] = {}
    names = list(added)
    if "untuned" in variants:
        docs["untuned"] = _evaluate(a.db, [names[0]], trials, a.out / "untuned", command, a.resume)
    if "spacetime_4x" in variants:
        docs["spacetime_4x"] = _evaluate(a.db, [names[1]], trials, a.out / "spacetime_4x", command, a.resume)
    if "no_offset" in variants:
        from ddid_jax.preprocess.pipeline import PreprocessConfig, preprocess_database

        copy = a.out / "no_offset" / "db_no_offset.h5"
        copy.parent.mkdir(parents=True, exist_ok=True)
        if not copy.exists() or copy.stat().st_mtime < a.db.stat().st_mtime:
            shutil.copyfile(a.db, copy)
            preprocess_database(copy, PreprocessConfig(align=False), on_event=C.say)
        docs["no_offset"] = _evaluate(copy, ["ddid", "ko-badler", "spacetime"], trials, a.out / "no_offset", command,
                                      a.resume)
    head = C.load_json(a.headline)
    metrics = C.HEADLINE_METRICS
    L = ["# Sensitivity of the leave-subject-out headline", "", f"Command: `{command}`", "",
         f"- code: git commit {C.git_commit()}; database `{a.db}`; wall time {C.fmt_s(time.perf_counter() - t0)}",
         f"- headline: `{a.headline}`" + ("" if head is not None else " (not there: no headline rows)"),
         "- each row: mean over trials (leave-subject-out, plate contact labels, same-model torque reference)", ""]
    if "untuned" in docs:
        L += ["## Settings chosen on the dev trials", "",
              f"`sigma_physics` (the physical term's sigma, in units of m g) is the one setting chosen on the dev "
              f"trials: 0.002, by `experiments/sweep_solver.py` on leave-subject-out runs. Untuned: {UNTUNED_SIGMA:g}.", ""]
        L += C.table(_rows(head, "ddid", "ddid, tuned (0.002)") + _rows(docs["untuned"], names[0], f"ddid, untuned ({UNTUNED_SIGMA:g})"),
                     "run", metrics) + [""]
    if "spacetime_4x" in docs:
        L += ["## Spacetime with four times its step budget", ""]
        L += C.table(_rows(head, "spacetime", "spacetime, 8 steps") + _rows(docs["spacetime_4x"], names[1],
                     f"spacetime, {SPACETIME_INNER_STEPS} steps"), "run", metrics) + [""]
        res = {t: r.get("subproblem_results") for t, r in docs["spacetime_4x"]["methods"][names[1]]["per_trial"].items()}
        L += ["Subproblem results with the larger budget: " + "; ".join(f"{t}: {v}" for t, v in res.items()), ""]
    if "no_offset" in docs:
        L += ["## Without the time alignment", ""]
        rows = []
        for m in ("ddid", "ko-badler", "spacetime"):
            rows += _rows(head, m, f"{m}, aligned") + _rows(docs["no_offset"], m, f"{m}, no offset")
        L += C.table(rows, "run", metrics) + [""]
    C.write_text_atomic(a.out / "summary.md", "\n".join(L) + "\n")
    from ddid_jax.evaluation.protocols import write_json_atomic

    write_json_atomic(a.out / "sensitivity.json", {
        "command": command, "git_commit": C.git_commit(), "db": str(a.db), "headline": str(a.headline),
        "variants": {v: str(a.out / v / "evaluation.json") for v in docs},
        "methods": {"untuned": names[0], "spacetime_4x": names[1], "no_offset": "ddid"},
        "untuned_sigma_physics": UNTUNED_SIGMA, "spacetime_inner_steps": SPACETIME_INNER_STEPS,
        "complete": all(d.get("complete") for d in docs.values()),
    })
    C.say(f"wrote {a.out / 'summary.md'} in {C.fmt_s(time.perf_counter() - t0)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
