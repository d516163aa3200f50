"""Sweep (not a test): ddid with other solver settings, leave-subject-out, on chosen trials.

    python experiments/sweep_solver.py --db DB.h5 --trials T1,T2 \\
        --configs "sigma_physics=0.002;sigma_physics=0.001,lambda_prior=4" [--json OUT.json]

Each ``;``-separated config is a set of :class:`ddid_jax.solver.terms.SolverConfig` fields;
every config is solved and scored (DESIGN.md metrics, plus ``root_residual_support_pct_bw``)
on every trial with :class:`ddid_jax.evaluation.protocols.Evaluation`, so the protocol, the
contact labels and the scores are those of ``ddid evaluate``. The weights are arrays, so the
configs share one compilation per model.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import ddid_jax

ddid_jax.configure()  # XLA flags, worker pinning, compilation cache

from ddid_jax.evaluation import protocols as P
from ddid_jax.solver.solve import solve_clip
from ddid_jax.solver.terms import SolverConfig

KEYS = ("grf_err_n_per_kg", "cop_err_cm", "tau_hka_rmse_n_m_per_kg", "root_residual_pct_bw", "root_residual_support_pct_bw")


def parse_config(spec: str) -> SolverConfig:
    kw = {}
    for item in filter(None, spec.split(",")):
        key, value = item.split("=")
        kw[key.strip()] = int(value) if key.strip().endswith("steps") else float(value)
    return SolverConfig(**kw)


def method_for(name: str, cfg: SolverConfig) -> P.Method:
    def run(x: P.SolveInput) -> P.Estimate:
        res = solve_clip(
            x.model, x.q, x.qd, x.qdd, x.fps, x.contact, x.cop_height, x.prior,
            height_m=x.height_m, method="ddid", config=cfg,
        )
        return P.Estimate(
            chi=np.asarray(res.chi), tau=np.asarray(res.tau), root_residual=np.asarray(res.root_residual),
            stage1_failed=np.asarray(res.stage1_failed, bool), stats={},
        )

    return P.Method(name, True, run, f"ddid with {name}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--db", type=Path, required=True)
    p.add_argument("--trials", required=True, help="comma-separated DATASET/SUBJECT/TRIAL")
    p.add_argument("--configs", required=True, help='";"-separated SolverConfig fields, e.g. "sigma_physics=0.002"')
    p.add_argument("--protocol", default="leave-subject-out")
    p.add_argument("--json", type=Path)
    a = p.parse_args(argv)
    names = []
    for spec in a.configs.split(";"):
        name = f"ddid[{spec}]"
        P.METHODS[name] = method_for(name, parse_config(spec))
        names.append(name)
    out: dict = {}
    with P.Evaluation(a.db, a.protocol) as ev:
        for trial in a.trials.split(","):
            for name in names:
                rec = ev.run(trial, name).record
                out.setdefault(name, {})[trial] = {k: rec.get(k) for k in KEYS}
                print(trial, name, " ".join(f"{k} {rec[k]:.3f}" for k in KEYS if rec.get(k) is not None), flush=True)
                if a.json:
                    a.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
