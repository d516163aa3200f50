"""The foot's support polygon: the importer's four points against an anthropometric sole outline.

    python experiments/foot_outline.py --db DB.h5 [--out experiments/results/foot_outline]
        [--methods ddid,ko-badler,physics-only] [--protocols leave-subject-out,leave-category-out]

Each choice of foot runs in its own process (``--foot points`` or ``--foot outline``): every
subject's model as stored in ``--db`` (the importer's heel, MTP +-3 cm and toe tip), or with each
foot's contact points replaced by :func:`ddid_jax.model.feet.with_sole_outline` (heel and ball
breadths from foot length). Both solve every trial of ``--db`` with ``--methods`` under each
protocol (``ddid evaluate``'s records, ``OUT/<protocol>_<foot>.json``) and run the heavy-object
experiment (``experiments/heavy_object.py``: 5 kg in the left hand, ``OUT/heavy_<foot>/``). The
driver then writes ``OUT/summary.md`` and ``OUT/summary.json``: per protocol, trial and method
the GRF, COP and hip/knee/ankle torque errors before and after, the means per category, and the
heavy-object R - L response of the coronal moment against its quasi-static expectation.

The database's preprocessing (the reconciled contact behind the reference torques) is the
stored one in both runs; only the solvers' feet differ.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

FEET = ("points", "outline")
KEYS = ("grf_err_n_per_kg", "cop_err_cm", "tau_hka_rmse_n_m_per_kg", "root_residual_pct_bw")


def run_one(db: Path, out: Path, foot: str, methods: str, protocols: list[str]) -> int:
    import ddid_jax

    ddid_jax.configure()
    from ddid_jax.evaluation.protocols import evaluate
    from ddid_jax.io.records import SubjectRecord
    from ddid_jax.model.feet import with_sole_outline

    if foot == "outline":
        from ddid_jax.model.build import build_model
        from ddid_jax.model.spec import spec_from_json

        def body_model(self):
            return build_model(with_sole_outline(spec_from_json(self.model_spec)))

        SubjectRecord.body_model = body_model
    for protocol in protocols:
        js = out / f"{protocol}_{foot}.json"
        evaluate(db, protocol, methods, json_path=js,
                 on_event=lambda e: print(e.message, flush=True) if e.kind == "trial" else None)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import heavy_object

    return heavy_object.main(["--db", str(db), "--out", str(out / f"heavy_{foot}")])


def summarize(out: Path, protocols: list[str]) -> dict:
    res: dict = {"protocols": {}, "heavy_object": {}}
    lines = ["# The foot's support polygon: four points against the anthropometric outline", "",
             "`python experiments/foot_outline.py` (commands in the module docstring). Each cell: points -> outline.", ""]
    for protocol in protocols:
        docs = {f: json.loads((out / f"{protocol}_{f}.json").read_text()) for f in FEET}
        methods = list(docs["points"]["methods"])
        res["protocols"][protocol] = {}
        lines += [f"## {protocol}", "", "| trial | method | " + " | ".join(KEYS) + " |", "|---" * (len(KEYS) + 2) + "|"]
        for m in methods:
            per = {f: docs[f]["methods"][m]["per_trial"] for f in FEET}
            res["protocols"][protocol][m] = {t: {k: [per[f][t].get(k) for f in FEET] for k in KEYS}
                                             for t in per["points"] if t in per["outline"]}
            for t, v in res["protocols"][protocol][m].items():
                cells = [" -> ".join("-" if x is None else f"{x:.3g}" for x in v[k]) for k in KEYS]
                lines.append(f"| {t} | {m} | " + " | ".join(cells) + " |")
        lines += ["", f"Means per category ({protocol}):", "", "| category | method | " + " | ".join(KEYS) + " |", "|---" * (len(KEYS) + 2) + "|"]
        for m in methods:
            for cat in sorted(docs["points"]["methods"][m]["per_category"]):
                v = [docs[f]["methods"][m]["per_category"].get(cat, {}) for f in FEET]
                cells = [" -> ".join("-" if x.get(k) is None else f"{x[k]:.3g}" for x in v) for k in KEYS]
                lines.append(f"| {cat} | {m} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["## Heavy object (5 kg in the left hand): change of the coronal moment's R - L asymmetry, N m/kg", "",
              "| foot | ddid | prior-only | quasi-static expectation |", "|---|---|---|---|"]
    for f in FEET:
        p = out / f"heavy_{f}" / "heavy_object.json"
        if p.exists():
            h = json.loads(p.read_text())
            res["heavy_object"][f] = h
            m = h["methods"]
            lines.append(f"| {f} | {m['ddid']['change_asymmetry']:+.3f} | {m['prior-only']['change_asymmetry']:+.3f} | "
                         f"{h['quasi_static_change']['asymmetry_r_minus_l']:+.3f} |")
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    (out / "summary.json").write_text(json.dumps(res, indent=1))
    print("\n".join(lines))
    return res


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--db", type=Path, required=True)
    p.add_argument("--out", type=Path, default=Path("experiments/results/foot_outline"))
    p.add_argument("--methods", default="ddid,ko-badler,physics-only")
    p.add_argument("--protocols", default="leave-subject-out,leave-category-out")
    p.add_argument("--foot", choices=FEET, default=None, help="run one choice (the driver runs both, each in a child)")
    a = p.parse_args(argv)
    protocols = [x for x in a.protocols.split(",") if x]
    a.out.mkdir(parents=True, exist_ok=True)
    if a.foot:
        return run_one(a.db, a.out, a.foot, a.methods, protocols)
    for foot in FEET:
        rc = subprocess.call([sys.executable, __file__, "--db", str(a.db), "--out", str(a.out), "--methods", a.methods,
                              "--protocols", a.protocols, "--foot", foot])
        if rc != 0:
            return rc
    summarize(a.out, protocols)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
