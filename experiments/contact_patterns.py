"""The measured contact patterns of real gait (:mod:`ddid_jax.synth.patterns`), from a
preprocessed database of force-plate recordings:

    python experiments/contact_patterns.py --db dev.h5 [--json experiments/results/contact_patterns.json]

Prints, per category, the COP progression along the foot, its lateral offset, the free moment
(N m/kg) over the stance, and the trailing foot's share of the vertical force over double
support, each on 11 normalised times, as the Python literal that
:data:`ddid_jax.synth.patterns.MEASURED_PATTERNS` holds, and writes them as JSON. The synthetic
library (``ddid synthesize``) makes its contact follow these patterns.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from ddid_jax.synth.patterns import measure_patterns, patterns_to_json

HERE = Path(__file__).resolve().parent


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--db", required=True, help="a preprocessed database (`ddid import` + `ddid preprocess`)")
    p.add_argument("--json", default=str(HERE / "results" / "contact_patterns.json"))
    a = p.parse_args(argv)
    patterns = measure_patterns(a.db)
    if not patterns:
        print(f"error: {a.db} has no preprocessed walking or running trials with measured stances", file=sys.stderr)
        return 2
    for cat, pat in patterns.items():
        print(f"{cat!r}: {pat!r},")
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=HERE).stdout.strip()
    out = {"command": "python experiments/contact_patterns.py " + " ".join(argv or sys.argv[1:]),
           "git_commit": commit, "db": str(a.db), "patterns": patterns_to_json(patterns)}
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
