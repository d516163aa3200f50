"""Issue 20's check: ``ddid estimate`` on the model and IK motion alone of every dev trial.

    python experiments/estimate_dev.py --data ../shared/data --db dev.h5 [--out DIR] [--trials T1,T2]
        [--variants synthetic,others,ko-badler]

For each trial of ``DATA/trials.csv`` it runs, in this process (one compilation per model),

* ``synthetic``: ``ddid estimate --model M --kinematics K --mass KG [--height M] --category C
  --grf G [--external-loads X] --json ...`` (the default prior: the embedded synthetic library);
* ``others``: the same with ``--prior DB --prior-exclude DATASET/SUBJECT`` (the other dev
  subjects; ``DB`` = ``ddid import DATA --db DB`` then ``ddid preprocess --db DB``);
* ``ko-badler``: the same with ``--method ko-badler`` (no prior);

each scored afterwards against its plates (``--grf``; the plates never enter the solve), and
writes ``OUT/summary.json`` (every run's JSON and the exact command) and ``OUT/summary.md``.
Default OUT: ``experiments/results/estimate_dev/``. The category and mass come from the manifest,
as a user knows what they recorded and who.
"""

from __future__ import annotations

import argparse
import csv
import json
import shlex
import sys
import tempfile
import time
from pathlib import Path

import ddid_jax

ddid_jax.configure()

from ddid_jax import cli  # noqa: E402
from ddid_jax.evaluation.protocols import write_json_atomic, write_text_atomic  # noqa: E402

VARIANTS = ("synthetic", "others", "ko-badler")
KEYS = ("grf_err_n_per_kg", "cop_err_cm", "tau_hka_rmse_n_m_per_kg", "root_residual_pct_bw",
        "floor_height_error_m", "contact_agreement")


def rows(data: Path) -> list[dict]:
    with open(data / "trials.csv", newline="") as f:
        return [r for r in csv.DictReader(f) if r.get("trial")]


def command(row: dict, data: Path, variant: str, db: Path | None, out: Path, h5: Path) -> list[str]:
    ds, subj, name = row["trial"].split("/")
    folder = data / ds / subj
    argv = ["estimate", "--model", str(folder / row["model"]), "--kinematics", str(folder / row["kinematics"]),
            "--mass", row["mass_kg"], "--category", row["category"], "--name", row["trial"]]
    if row.get("height_m"):
        argv += ["--height", row["height_m"]]
    if row.get("grf"):
        argv += ["--grf", str(folder / row["grf"])]
    if row.get("external_loads"):
        argv += ["--external-loads", str(folder / row["external_loads"])]
    if variant == "others":
        argv += ["--prior", str(db), "--prior-exclude", f"{ds}/{subj}"]
    elif variant == "ko-badler":
        argv += ["--method", "ko-badler"]
    stem = row["trial"].replace("/", "__") + f"__{variant}"
    argv += ["--out", str(h5 / f"{stem}.h5"), "--json", str(out / f"{stem}.json")]
    return argv


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="../shared/data")
    p.add_argument("--db", help="preprocessed database of DATA (for the 'others' variant)")
    p.add_argument("--out", default="experiments/results/estimate_dev")
    p.add_argument("--trials", help="comma-separated DATASET/SUBJECT/TRIAL (default all)")
    p.add_argument("--variants", default=",".join(VARIANTS))
    a = p.parse_args(argv)
    data, out = Path(a.data), Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = out / "runs"
    runs.mkdir(exist_ok=True)
    h5 = Path(tempfile.mkdtemp(prefix="estimate_dev_"))  # the result files are not kept
    variants = a.variants.split(",")
    if "others" in variants and not a.db:
        p.error("the 'others' variant needs --db")
    wanted = set(a.trials.split(",")) if a.trials else None
    summary_path = out / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {"runs": {}}
    for row in rows(data):
        if wanted and row["trial"] not in wanted:
            continue
        for v in variants:
            args = command(row, data, v, Path(a.db) if a.db else None, runs, h5)
            t0 = time.perf_counter()
            rc = cli.main(args)
            wall = time.perf_counter() - t0
            js = Path(args[args.index("--json") + 1])
            rec = json.loads(js.read_text()) if rc == 0 and js.is_file() else {"error": f"exit {rc}"}
            rec.update({"command": "ddid " + " ".join(shlex.quote(x) for x in args), "wall_s": wall,
                        "category": row["category"]})
            summary["runs"][f"{row['trial']}|{v}"] = rec
            write_json_atomic(summary_path, summary)
    write_text_atomic(out / "summary.md", markdown(summary))
    print(markdown(summary))
    return 0


def markdown(summary: dict) -> str:
    lines = ["# `ddid estimate` on the dev trials' model and motion alone (scored with --grf afterwards)", "",
             "Command per run in `summary.json`. Columns: " + ", ".join(KEYS) + ".", ""]
    lines += ["| trial | variant | " + " | ".join(KEYS) + " | floor (m) | wall s |",
              "|---|---|" + "---|" * (len(KEYS) + 2)]
    by_cat: dict[tuple[str, str], list[dict]] = {}
    for key, r in sorted(summary["runs"].items()):
        trial, v = key.split("|")
        if "error" in r:
            lines.append(f"| {trial} | {v} | failed: {r['error']} |")
            continue
        by_cat.setdefault((r["category"], v), []).append(r)
        vals = " | ".join("n/a" if r.get(k) is None else f"{r[k]:.3f}" for k in KEYS)
        lines.append(f"| {trial} | {v} | {vals} | {r['floor_height_m']:.3f} | {r['wall_s']:.1f} |")
    lines += ["", "Means per category:", "", "| category | variant | trials | " + " | ".join(KEYS) + " |",
              "|---|---|---|" + "---|" * len(KEYS)]
    for (c, v), rs in sorted(by_cat.items()):
        means = " | ".join(f"{sum(r[k] for r in rs if r.get(k) is not None) / max(1, sum(r.get(k) is not None for r in rs)):.3f}" for k in KEYS)
        lines.append(f"| {c} | {v} | {len(rs)} | {means} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
