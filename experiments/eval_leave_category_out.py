"""Paper Sec. 7.3.2: generalisation to new motions.

    python experiments/eval_leave_category_out.py --db DB.h5 [--out DIR] [--methods ddid,ko-badler]
        [--trials T1,T2] [--labels ground-truth|kinematic] [--reuse-json LSO/evaluation.json]

Protocol ``leave-category-out``: the prior of each test trial holds no trial of its category (a
walk is solved with a prior of runs, sprints and jumps). Walking and running are reported as
motions near the rest of the database, the sprint and the drop jumps as motions far from it.
Writes ``OUT/evaluation.json``, ``OUT/report.md`` with the per-trial figures, and
``OUT/summary.md``. Default OUT: ``experiments/results/evaluation_leave_category_out/``.
``--reuse-json`` takes Ko & Badler's records (no prior) from another evaluation of the database.
"""

from __future__ import annotations

import sys

from _common import EvalSpec, claims_leave_category_out, eval_main

SPEC = EvalSpec(
    name="leave_category_out",
    protocol="leave-category-out",
    script="experiments/eval_leave_category_out.py",
    title="Sec. 7.3.2 new motions (leave-category-out)",
    paper_claim=(
        "7.3.2: a motion that is not in the database (Tai Chi) is solved with a prior of walking, running, "
        "hopping and jumping; for a motion far from the database (walking upstairs) the paper says the "
        "results 'are not satisfactory. Even without the prior term, we can get a relatively better result "
        "than with the prior term.' Checked here: with no example of the trial's own category in the prior, "
        "ddid's GRF and COP errors are lower than Ko & Badler's, on walking and running (near the rest of the "
        "database) and, reported apart, on the sprint and the drop jumps (far from it)."
    ),
    default_methods=("ddid", "ko-badler"),
    claims=claims_leave_category_out,
    notes=("The prior keeps every trial of the other categories; a trial whose contact primitive (flight, "
           "single or double support) has no example left in it is recorded as failed, with the reason, "
           "rather than solved.",),
)


def main(argv: list[str] | None = None) -> int:
    return eval_main(SPEC, argv)


if __name__ == "__main__":
    sys.exit(main())
