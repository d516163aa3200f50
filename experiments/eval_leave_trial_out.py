"""Paper Sec. 7.2: cross-validation against the measured plates (7.2.1), with single-frame
inverse dynamics (Ko & Badler, 7.2.2) and spacetime optimisation (7.2.3) on the same trials.

    python experiments/eval_leave_trial_out.py --db DB.h5 [--out DIR] [--methods ddid,ko-badler,spacetime]
        [--trials T1,T2] [--labels ground-truth|kinematic] [--reuse-json LSO/evaluation.json]

Protocol ``leave-trial-out``: the prior of each test trial learns from every other trial of the
database; each trial's own measured contact labels (vertical force > 20 N) are given to every
method. Writes ``OUT/evaluation.json`` (``ddid evaluate``'s shape), ``OUT/report.md`` with the
per-trial figures, and ``OUT/summary.md`` (claim, tables, whether it holds). Default OUT:
``experiments/results/evaluation_leave_trial_out/``.

Ko & Badler and spacetime need no prior, so their answers do not depend on the protocol:
``--reuse-json`` takes their per-trial records from the leave-subject-out JSON of the same
database instead of solving them again (``run_all.py`` does this); the summary says so. The same
holds for ddid on a trial whose subject has no other trial: leaving the trial out and leaving
its subject out then give its prior the same database trials, so that record is reused too
(on the dev data 6 of the 10 trials).
"""

from __future__ import annotations

import sys

from _common import EvalSpec, claims_leave_trial_out, eval_main

SPEC = EvalSpec(
    name="leave_trial_out",
    protocol="leave-trial-out",
    script="experiments/eval_leave_trial_out.py",
    title="Sec. 7.2: cross-validation against ground truth, Ko & Badler and spacetime (leave-trial-out)",
    paper_claim=(
        "7.2.1: one whole motion is pulled out of the database, its contact labels are extracted, and "
        "data-driven inverse dynamics generates contact information that matches them; Fig. 7 compares the "
        "left knee torque and the centre of pressure with the ground truth. 7.2.2 / 7.2.3: on the same "
        "motions ddid is compared with single-frame inverse dynamics (Ko & Badler's double-support split) "
        "and with spacetime optimisation; the paper concludes (Sec. 8) that it 'achieve[s] state-of-the-art "
        "accuracy in our comparison against alternative methods'. Checked here: ddid's GRF, COP and "
        "hip/knee/ankle torque errors are lower than each baseline's on every kind of motion evaluated."
    ),
    default_methods=("ddid", "ko-badler", "spacetime"),
    claims=claims_leave_trial_out,
)


def main(argv: list[str] | None = None) -> int:
    return eval_main(SPEC, argv)


if __name__ == "__main__":
    sys.exit(main())
