"""Benchmark (not a test): the prior's neighbour search with the database sharded over devices.

    python experiments/bench_sharding.py [--rows 200000] [--queries 200] [--devices 1,2]
        [--json experiments/results/bench_sharding.json]

For each device count the script runs itself in a child process with
``XLA_FLAGS=--xla_force_host_platform_device_count=D`` on the CPU (or, with ``--platform gpu``,
on the first ``D`` accelerators): the same seeded database (the embedded synthetic library's
kinematic rows of the 44-DOF body repeated to ``--rows`` rows, each copy varied by Gaussian
noise of 5 % of each feature's spread, as ``experiments/bench_prior.py`` makes it), sharded by
rows (:func:`ddid_jax.prior.sharded.shard_database`), and ``--queries`` varied library rows
searched by :func:`ddid_jax.prior.sharded.nearest_sharded` (k = 200, same primitive). Written
per device count: ``seconds`` (median of 3 after an untimed first call) and a digest of the
neighbour indices; ``equal``: every device count found the same neighbours as the first.

On a 2-core CPU the simulated devices share the same two cores, so this checks that sharding
gives the one-device answer and what it costs, not a speed-up; on several accelerators the
search's distance matrix is split between them.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

NOISE = 0.05


def child(rows: int, queries: int, k: int) -> dict:
    import ddid_jax

    ddid_jax.configure()
    import jax
    import numpy as np

    from ddid_jax.model.skeleton import skeleton44
    from ddid_jax.prior.sharded import nearest_sharded, row_mesh, shard_database

    data = ddid_jax.default_prior().data(skeleton44())
    kin0, prim0 = np.asarray(data.kin, np.float64), np.asarray(data.primitive, np.int32)
    spread = np.std(kin0, axis=0)
    rng = np.random.default_rng(0)
    src = np.arange(rows) % kin0.shape[0]
    ex = kin0[src] + NOISE * spread * rng.standard_normal((rows, kin0.shape[1]))
    prim = prim0[src]
    qsrc = np.random.default_rng(1).integers(0, kin0.shape[0], size=queries)
    q = kin0[qsrc] + NOISE * spread * np.random.default_rng(2).standard_normal((queries, kin0.shape[1]))
    w = np.asarray(data.layout.kin_weights())
    mesh = row_mesh()
    t0 = time.perf_counter()
    xs, ps = shard_database(ex, prim, mesh)
    jax.block_until_ready(xs)
    place_s = time.perf_counter() - t0
    nb = nearest_sharded(q, prim0[qsrc], xs, ps, w, k=k, mesh=mesh, n_rows=rows)
    jax.block_until_ready(nb.index)
    times = []
    for _ in range(3):
        t = time.perf_counter()
        nb = nearest_sharded(q, prim0[qsrc], xs, ps, w, k=k, mesh=mesh, n_rows=rows)
        jax.block_until_ready(nb.index)
        times.append(time.perf_counter() - t)
    idx = np.asarray(nb.index)
    return {"devices": len(jax.devices()), "platform": jax.default_backend(), "seconds": statistics.median(times),
            "runs_s": times, "place_s": place_s, "indices_sha1": hashlib.sha1(idx.tobytes()).hexdigest()}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rows", type=int, default=200_000)
    p.add_argument("--queries", type=int, default=200)
    p.add_argument("--k", type=int, default=200)
    p.add_argument("--devices", default="1,2", help="comma-separated device counts")
    p.add_argument("--platform", default="cpu", choices=("cpu", "gpu"))
    p.add_argument("--json", type=Path, default=Path("experiments/results/bench_sharding.json"))
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.child:
        print(json.dumps(child(a.rows, a.queries, a.k)))
        return 0
    runs = {}
    for d in [int(x) for x in a.devices.split(",") if x.strip()]:
        env = dict(os.environ)
        if a.platform == "cpu":
            env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={d}").strip()
            env["JAX_PLATFORMS"] = "cpu"
        else:
            env["CUDA_VISIBLE_DEVICES"] = ",".join(str(i) for i in range(d))
        out = subprocess.run([sys.executable, __file__, "--child", "--rows", str(a.rows), "--queries", str(a.queries),
                              "--k", str(a.k)], env=env, capture_output=True, text=True)
        if out.returncode != 0:
            print(out.stderr[-2000:], file=sys.stderr)
            return 1
        runs[str(d)] = json.loads(out.stdout.strip().splitlines()[-1])
        r = runs[str(d)]
        print(f"{r['devices']} {r['platform']} device(s): {r['seconds']:.3f} s for {a.queries} queries over {a.rows} rows "
              f"(placing the shards {r['place_s']:.2f} s)", flush=True)
    digests = {r["indices_sha1"] for r in runs.values()}
    result = {
        "command": "python experiments/bench_sharding.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "database_frames": a.rows, "query_frames": a.queries, "k": a.k, "runs": runs, "equal": len(digests) == 1,
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
    }
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from ddid_jax.evaluation.protocols import write_json_atomic

    write_json_atomic(a.json, result)
    print(f"equal neighbours on every device count: {result['equal']}; wrote {a.json}")
    return 0 if result["equal"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
