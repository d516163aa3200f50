"""Paper Sec. 7.3.1 (generalisation to new people) and Sec. 7.4 (component evaluation).

    python experiments/eval_leave_subject_out.py --db DB.h5 [--out DIR]
        [--methods ddid,ko-badler,spacetime,physics-only,prior-only,global-pca]
        [--trials T1,T2] [--labels ground-truth|kinematic] [--reuse-json OTHER/evaluation.json]

Protocol ``leave-subject-out``: the prior of each test trial learns only from the other
subjects' trials. Besides the two baselines, the ablations of Sec. 7.4 run on the same trials:
``physics-only`` (no prior term), ``prior-only`` (no physical term) and ``global-pca`` (one PCA
per contact primitive instead of the local models). The heavy-object part of Sec. 7.4 (Fig. 9)
is ``experiments/heavy_object.py``. Writes ``OUT/evaluation.json``, ``OUT/report.md`` with the
per-trial figures, and ``OUT/summary.md``. Default OUT:
``experiments/results/evaluation_leave_subject_out/``.

``run_all.py`` runs this script first: the leave-trial-out and leave-category-out scripts reuse
its records of the methods that need no prior.
"""

from __future__ import annotations

import sys

from _common import EvalSpec, claims_leave_subject_out, eval_main

SPEC = EvalSpec(
    name="leave_subject_out",
    protocol="leave-subject-out",
    script="experiments/eval_leave_subject_out.py",
    title="Sec. 7.3.1 new people and Sec. 7.4 components (leave-subject-out)",
    paper_claim=(
        "7.3.1: priors learnt from the motion of one subject solve the inverse dynamics of another subject with "
        "different body segment parameters (results in the paper's supplementary material). Checked here: with a "
        "prior of other people only, ddid's GRF and COP errors stay lower than both Ko & Badler's and "
        "spacetime's, on walking and on running. 7.4: dropping the prior term ('the use of the prior term "
        "greatly improves the accuracy of estimation of contact force and center of pressure'), dropping the "
        "physical term, and replacing the per-frame local PCA by one global PCA per contact primitive ('the "
        "online local PCA model avoids the problem of finding an appropriate structure for a global model') "
        "each make the estimate worse."
    ),
    default_methods=("ddid", "ko-badler", "spacetime", "physics-only", "prior-only", "global-pca"),
    claims=claims_leave_subject_out,
)


def main(argv: list[str] | None = None) -> int:
    return eval_main(SPEC, argv)


if __name__ == "__main__":
    sys.exit(main())
