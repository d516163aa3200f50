"""Benchmark (not a test): the local prior of 200 query frames over a database of a million frames.

    python experiments/bench_prior.py [--rows 1000000] [--queries 200] [--block-rows 32768]
        [--workdir DIR] [--json experiments/results/bench_prior.json]

The database is one the project makes: the embedded synthetic library's prior rows (the 44-DOF
body's walks, runs, turns and jumps, :func:`ddid_jax.default_prior`), repeated to ``--rows``
rows, every copy varied by Gaussian noise of 5 % of each feature's spread over the library
(seeded), written to an HDF5 file in ``--workdir`` (default: a temporary folder, removed after):
the raw kinematic features ``kin`` (N, 132, the Eq. 13 space), the standardised rows ``z``
(N, 182) and the contact primitive of each row. The queries are ``--queries`` library rows,
varied the same way with another seed.

The rows are written sorted by contact primitive (the index built once per database:
:func:`ddid_jax.prior.knn.primitive_ranges`), contiguous and uncompressed.

Timed, after a first untimed call of the same size (compilation): the whole local prior. The
neighbours by :func:`ddid_jax.prior.knn.nearest_sorted`: each primitive's queries scan that
primitive's rows of ``kin``, read from the file a block of ``--block-rows`` rows at a time (no
(Q, N) distance matrix; memory bounded by the block); then only the neighbours' rows of ``z``
(:func:`ddid_jax.prior.knn.h5_rows`: a memory map of the file), then the PCA and GMM of every
query frame (:func:`ddid_jax.prior.local.local_models_of`). Printed and written:
``database_frames``, ``query_frames``, ``seconds`` (the median of ``--repeats``), ``knn_s``,
``gather_s`` and ``fit_s`` (its three parts), ``peak_rss_mb`` (the process's peak resident memory
before the reference search, the database generation included: a bound, not the search alone;
``peak_rss_mb_with_reference`` after it; and, after the timed runs, ``rss_anon_mb`` (the
process's own memory) and ``rss_file_mb`` (pages of the memory-mapped database: the kernel maps
the pages around each row read, so they count in the peak, but they are the file's cache, not
the process's arrays)) and ``equal_to_exact``: the neighbour
indices equal those of an independent exact search in numpy (float64 distances of every row,
``argsort`` per block, merged; ties broken by the lower index). The issue's bar: ``seconds <= 1``
on this 2-core CPU.
"""

from __future__ import annotations

import argparse
import platform
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

import ddid_jax

ddid_jax.configure()  # XLA flags, worker pinning, compilation cache

import h5py  # noqa: E402
import jax  # noqa: E402
import numpy as np  # noqa: E402

from ddid_jax.evaluation.protocols import write_json_atomic  # noqa: E402
from ddid_jax.model.skeleton import skeleton44  # noqa: E402
from ddid_jax.prior import knn  # noqa: E402
from ddid_jax.prior.local import PriorConfig, local_models_of, varying_columns  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
NOISE = 0.05
"""Each generated row is a library row plus Gaussian noise of this fraction of each feature's spread."""


def make_database(path: Path, rows: int, seed: int = 0, chunk: int = 65536) -> dict:
    """Write the generated database to ``path``; returns the library pieces the queries need."""
    data = ddid_jax.default_prior().data(skeleton44())
    kin0 = np.asarray(data.kin, np.float64)
    dyn0 = np.asarray(data.dyn, np.float64)
    prim0 = np.asarray(data.primitive, np.int8)
    raw0 = np.concatenate([kin0, dyn0], 1)
    spread = np.std(raw0, axis=0)
    mean, std = np.asarray(data.mean), np.asarray(data.std)
    rng = np.random.default_rng(seed)
    n0, nk = kin0.shape[0], kin0.shape[1]
    # the index built once per database: rows sorted by contact primitive (a stable sort)
    order = np.arange(rows) % n0
    order = order[np.argsort(prim0[order], kind="stable")]
    with h5py.File(path, "w") as f:
        # contiguous and uncompressed: blocks are slices, the neighbours' rows a memory map
        dk = f.create_dataset("kin", (rows, nk), np.float64)
        dz = f.create_dataset("z", (rows, raw0.shape[1]), np.float64)
        dp = f.create_dataset("primitive", (rows,), np.int8)
        for a in range(0, rows, chunk):
            b = min(rows, a + chunk)
            src = order[a:b]
            raw = raw0[src] + NOISE * spread * rng.standard_normal((b - a, raw0.shape[1]))
            dk[a:b] = raw[:, :nk]
            dz[a:b] = np.where(np.isfinite(std), (raw - mean) / std, 0.0)
            dp[a:b] = prim0[src]
    return {"raw0": raw0, "prim0": prim0, "spread": spread, "n_kin": nk, "layout": data.layout}


def exact_reference(f: h5py.File, query: np.ndarray, qprim: np.ndarray, w: np.ndarray, k: int, block: int) -> np.ndarray:
    """The exact k nearest (Eq. 13, same primitive) by numpy, block by block, ties by lower index."""
    nq = query.shape[0]
    best_d = np.full((nq, 0), np.inf)
    best_i = np.zeros((nq, 0), np.int64)
    n = f["primitive"].shape[0]
    for a in range(0, n, block):
        b = min(n, a + block)
        ex = f["kin"][a:b]
        pr = f["primitive"][a:b]
        diff = query[:, None, :] - ex[None, :, :] if ex.shape[0] * nq * ex.shape[1] < 5e7 else None
        if diff is not None:
            d = np.einsum("qnd,qnd,d->qn", diff, diff, w)
        else:  # a row of queries at a time keeps the temporary small
            d = np.stack([(((q - ex) ** 2) * w).sum(1) for q in query])
        d[qprim[:, None] != pr[None, :]] = np.inf
        cand_d = np.concatenate([best_d, d], 1)
        cand_i = np.concatenate([best_i, np.broadcast_to(np.arange(a, b), (nq, b - a))], 1)
        order = np.lexsort((cand_i, cand_d), axis=1)[:, :k]
        best_d = np.take_along_axis(cand_d, order, 1)
        best_i = np.take_along_axis(cand_i, order, 1)
    return best_i


def _rss_parts() -> dict[str, float]:
    """The process's resident memory now, MB: anonymous (its own arrays) and file-backed (pages of
    the memory-mapped database, which the kernel maps in around each row read and can drop)."""
    out = {}
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(("RssAnon:", "RssFile:")):
                key, value = line.split(":")
                out["rss_anon_mb" if key == "RssAnon" else "rss_file_mb"] = float(value.split()[0]) / 1024.0
    except OSError:
        pass
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rows", type=int, default=1_000_000)
    p.add_argument("--queries", type=int, default=200)
    p.add_argument("--block-rows", type=int, default=knn.BLOCK_ROWS)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--workdir", type=Path, default=None)
    p.add_argument("--no-reference", action="store_true", help="skip the exact numpy search (equal_to_exact: null)")
    p.add_argument("--json", type=Path, default=REPO / "experiments" / "results" / "bench_prior.json")
    a = p.parse_args(argv)
    if a.rows < 1 or a.queries < 1 or a.block_rows < 1 or a.repeats < 1:
        p.error("--rows, --queries, --block-rows and --repeats must be positive")
    cfg = PriorConfig(fast_knn=False)
    with tempfile.TemporaryDirectory(dir=a.workdir) as tmp:
        path = Path(tmp) / "database.h5"
        t0 = time.perf_counter()
        lib = make_database(path, a.rows)
        gen_s = time.perf_counter() - t0
        print(f"generated {a.rows} rows in {gen_s:.1f} s ({path.stat().st_size / 2**30:.2f} GiB)", flush=True)
        rng = np.random.default_rng(1)
        pick = rng.choice(lib["raw0"].shape[0], a.queries, replace=False)
        query = (lib["raw0"][pick] + NOISE * lib["spread"] * rng.standard_normal((a.queries, lib["raw0"].shape[1])))
        query = query[:, :lib["n_kin"]]
        qprim = lib["prim0"][pick].astype(np.int32)
        w = np.asarray(lib["layout"].kin_weights(cfg.alpha, cfg.beta, cfg.gamma))
        with h5py.File(path, "r") as f:
            z_ds = f["z"]
            columns = np.asarray(varying_columns(z_ds[: min(a.rows, 65536)]))

            ranges = knn.primitive_ranges(f["primitive"][:])
            rows_of = knn.h5_rows(z_ds)

            def run():
                t = time.perf_counter()
                nb = knn.nearest_sorted(query, qprim, f["kin"], ranges, w, cfg.k, a.block_rows)
                jax.block_until_ready(nb.index)
                t_knn = time.perf_counter() - t
                t = time.perf_counter()
                rows_of(np.unique(np.asarray(nb.index)))
                t_gather = time.perf_counter() - t
                out = local_models_of(nb, rows_of, cfg, columns)
                jax.block_until_ready(jax.tree_util.tree_leaves(out.pca))
                return t_knn, time.perf_counter() - t + t_knn - t_gather, nb, t_gather

            t0 = time.perf_counter()
            run()
            first_s = time.perf_counter() - t0
            runs = [run() for _ in range(a.repeats)]
            knn_s = statistics.median(r[0] for r in runs)
            gather_s = statistics.median(r[3] for r in runs)
            total_s = statistics.median(r[1] for r in runs)
            nb = runs[-1][2]
            peak_prior = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
            rss = _rss_parts()
            equal = None
            if not a.no_reference:
                t0 = time.perf_counter()
                ref = exact_reference(f, query, qprim, w, cfg.k, 8192)
                equal = bool(np.array_equal(ref, np.asarray(nb.index)))
                print(f"exact numpy reference in {time.perf_counter() - t0:.1f} s: equal {equal}", flush=True)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    report = {
        "command": "python " + " ".join(["experiments/bench_prior.py", *sys.argv[1:]]),
        "database_frames": a.rows, "query_frames": a.queries, "k": cfg.k, "block_rows": a.block_rows,
        "seconds": total_s, "knn_s": knn_s, "gather_s": gather_s, "fit_s": total_s - knn_s - gather_s, "first_call_s": first_s,
        "repeats": a.repeats, "generate_s": gen_s, "peak_rss_mb": peak_prior, "peak_rss_mb_with_reference": peak, **rss,
        "equal_to_exact": equal,
        "machine": {"platform": platform.platform(), "jax": jax.__version__, "devices": [str(d) for d in jax.devices()]},
    }
    print(f"prior of {a.queries} frames over {a.rows} rows: {total_s:.2f} s (neighbours {knn_s:.2f} s, their rows "
          f"{gather_s:.2f} s, fits {total_s - knn_s - gather_s:.2f} s); peak RSS {peak_prior:.0f} MB (with the numpy "
          f"reference {peak:.0f} MB; now {rss}); equal to exact: {equal}")
    a.json.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(a.json, report)
    print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
