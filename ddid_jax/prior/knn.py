"""Nearest database examples under the query metric of Eq. 13, batched over query frames.

``d(query, example) = sum_i w_i (alpha |q_i - q~_i|^2 + beta |qd_i - qd~_i|^2 + gamma |qdd_i - qdd~_i|^2)``
with the paper's ``alpha, beta, gamma = 1.0, 0.1, 0.01``. The per-feature weight vector passed in
already folds in ``w_i`` and alpha/beta/gamma (see :func:`ddid_jax.prior.features.query_weights`).
Only examples of the query's contact primitive are candidates (the paper's segmentation into
contact-consistent motion primitives); the search is one ``(Q, N)`` distance matrix and
``lax.top_k``, no Python loop over frames.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

#: The paper's Eq. 13 weights (pose, velocity, acceleration).
ALPHA, BETA, GAMMA = 1.0, 0.1, 0.01
#: The paper's number of nearest examples per local model.
K_NEAREST = 200


class Neighbours(NamedTuple):
    """``index (Q, K)`` into the database rows, ``distance (Q, K)`` (Eq. 13, ascending) and
    ``valid (Q, K)``: False where the primitive had fewer than K candidates; ``exact (Q,)``."""

    index: Int[Array, "Q K"]
    distance: Float[Array, "Q K"]
    valid: Bool[Array, "Q K"]
    exact: Bool[Array, " Q"] | None = None  # the fast search's answer is lax.top_k's (see smallest)


def query_distances(
    query: Float[Array, "Q D"], examples: Float[Array, "N D"], weights: Float[Array, " D"]
) -> Float[Array, "Q N"]:
    """Eq. 13 between every query and every example (weighted squared distance)."""
    qw = query * weights
    d = (
        (qw * query).sum(-1)[:, None]
        - 2.0 * qw @ examples.T
        + ((examples * examples) * weights).sum(-1)[None, :]
    )
    return jnp.maximum(d, 0.0)


def nearest(
    query: Float[Array, "Q D"],
    query_primitive: Int[Array, " Q"],
    examples: Float[Array, "N D"],
    example_primitive: Int[Array, " N"],
    weights: Float[Array, " D"],
    k: int = K_NEAREST,
    example_mask: Bool[Array, " N"] | None = None,
    fast: bool = False,
) -> Neighbours:
    """The ``k`` examples nearest each query among those of the same contact primitive.

    ``fast``: by :func:`smallest`; rows it cannot answer exactly have ``exact`` False (search
    those again with ``fast=False``)."""
    k = min(k, examples.shape[0])
    d = query_distances(query, examples, weights)
    same = query_primitive[:, None] == example_primitive[None, :]
    if example_mask is not None:
        same = same & example_mask[None, :]
    d = jnp.where(same, d, jnp.inf)
    if fast:
        neg, idx, exact = smallest(d, k)
    else:
        neg, idx = jax.lax.top_k(-d, k)
        exact = jnp.ones(d.shape[0], bool)
    return Neighbours(index=idx, distance=-neg, valid=jnp.isfinite(neg), exact=exact)


CANDIDATES = 2
"""The fast search (:func:`smallest`) first takes ``CANDIDATES * k`` candidates per row in float32."""


def smallest(d: Float[Array, "Q N"], k: int) -> tuple[Float[Array, "Q k"], Int[Array, "Q k"], Bool[Array, " Q"]]:
    """``lax.top_k(-d, k)`` by a float32 pre-selection, and per row whether it is exactly that.

    XLA's CPU backend has a fast top-k for float32 only (float64 goes through a full sort: 0.36 s
    for 200 queries against 5,152 examples, against 0.05 s here). So: the ``CANDIDATES * k``
    smallest of ``d`` rounded to float32 (rounding keeps the order: ``x <= y`` implies
    ``fl(x) <= fl(y)``), put in index order, then the float64 top-k among them. That is exactly
    ``lax.top_k``'s answer (values, indices and the order of ties) whenever the row's k-th
    float64 value, rounded, lies below ``tau``, the largest float32 value among its candidates:
    every example left out has ``fl(d) >= tau > fl(s_k)``, hence ``d > s_k``. Rows where that
    fails (ties across the cut, fewer finite values than k) come back flagged ``False``; the
    caller answers them with the full top-k (:func:`nearest` with ``fast=False``). The flag is
    returned rather than acted on with ``lax.cond``: inside a conditional XLA no longer uses
    its fast float32 top-k.
    """
    n = d.shape[1]
    m = min(n, CANDIDATES * k)
    if m <= k or m >= n:
        neg, idx = jax.lax.top_k(-d, k)
        return neg, idx, jnp.ones(d.shape[0], bool)
    neg32, cand = jax.lax.top_k(-d.astype(jnp.float32), m)
    # the k-th value as the row's minimum, not neg32[:, -1]: a slice of the last column alone
    # makes XLA lower the top-k as a full sort (0.24 s for 200 x 5,152) instead of its fast TopK
    tau = -jnp.min(neg32, axis=1)
    cand = jnp.sort(cand, axis=1)  # index order: top_k below breaks ties by the lower index
    neg, pos = jax.lax.top_k(-jnp.take_along_axis(d, cand, axis=1), k)
    exact = (-neg[:, -1]).astype(jnp.float32) < tau
    return neg, jnp.take_along_axis(cand, pos, axis=1), exact


# ------------------------------------------------------------------------------------------------
# Large databases: the search in blocks of rows (no (Q, N) matrix)
# ------------------------------------------------------------------------------------------------
BLOCK_ROWS = 32768
"""Database rows per block of :func:`nearest_blocked` (a (Q, B) float64 block: 52 MB for Q = 200)."""


def _block_candidates(best_neg, best_idx, query, query_primitive, block, block_primitive, offset, weights):
    """The running best's distances and indices followed by one block's (database rows from
    ``offset``; other primitives' rows at infinity): ``(Q, k + B)`` each."""
    d = query_distances(query, block, weights)
    d = jnp.where(query_primitive[:, None] == block_primitive[None, :], d, jnp.inf)
    rows = jnp.broadcast_to(offset + jnp.arange(block.shape[0], dtype=best_idx.dtype), d.shape)
    return jnp.concatenate([-best_neg, d], axis=1), jnp.concatenate([best_idx, rows], axis=1)


@jax.jit
def _merge_block(best_neg, best_idx, query, query_primitive, block, block_primitive, offset, weights):
    """The running ``k`` best (``best_neg = -distance``, ascending distance; ``best_idx``) merged
    with one block of examples whose first row is database row ``offset``, by :func:`smallest`:
    ``(neg, idx, exact)``, ``exact`` False for rows the fast search could not answer."""
    cand_d, cand_i = _block_candidates(best_neg, best_idx, query, query_primitive, block, block_primitive, offset, weights)
    neg, pos, exact = smallest(cand_d, best_neg.shape[1])
    return neg, jnp.take_along_axis(cand_i, pos, axis=1), exact


@jax.jit
def _merge_block_exact(best_neg, best_idx, query, query_primitive, block, block_primitive, offset, weights):
    """:func:`_merge_block` by a full ``lax.top_k`` (the rows the fast search could not answer)."""
    cand_d, cand_i = _block_candidates(best_neg, best_idx, query, query_primitive, block, block_primitive, offset, weights)
    neg, pos = jax.lax.top_k(-cand_d, best_neg.shape[1])
    return neg, jnp.take_along_axis(cand_i, pos, axis=1)


def array_blocks(examples, example_primitive, block_rows: int = BLOCK_ROWS):
    """``(examples (B, D), primitive (B,))`` blocks of in-memory arrays (numpy, JAX or anything
    sliceable, such as an ``h5py.Dataset``: then each block is read from the file as it is
    needed, in order, and only one block is in memory at a time)."""
    n = int(example_primitive.shape[0])
    if int(examples.shape[0]) != n:
        raise ValueError(f"examples have {examples.shape[0]} rows, their primitives {n}")
    for a in range(0, n, int(block_rows)):
        b = min(n, a + int(block_rows))
        yield np.asarray(examples[a:b], dtype=np.float64), np.asarray(example_primitive[a:b], dtype=np.int32)


def nearest_blocked(
    query: Float[Array, "Q D"],
    query_primitive: Int[Array, " Q"],
    blocks,
    weights: Float[Array, " D"],
    k: int = K_NEAREST,
    block_rows: int = BLOCK_ROWS,
    offset: int = 0,
    trim: bool = True,
) -> Neighbours:
    """:func:`nearest` over a database given as ``blocks`` (an iterable of ``(examples (B, D),
    primitive (B,))`` in row order, e.g. :func:`array_blocks` of an HDF5 dataset), without its
    ``(Q, N)`` distance matrix: the ``k`` best so far are merged with each block in turn (one
    compiled step, every block padded to ``block_rows``), so memory is ``O(Q (k + block_rows))``
    whatever ``N``. Equal to ``nearest(..., fast=False)`` on the whole database (indices and the
    order of ties: a block's rows come after every earlier row, and the running best sit before
    them in each merge; the distances to the rounding of the two matrix products, ~1e-15
    relative): each merge takes the float32 pre-selection of
    :func:`smallest` and, for a block where it could not answer a row exactly, the full
    ``lax.top_k``. ``exact`` is all True. Host loop over blocks; ``blocks`` larger than
    ``block_rows`` are an error. ``offset``: the database row of the first block's first row;
    ``trim=False`` keeps ``k`` columns when the blocks hold fewer rows (``valid`` False there)."""
    query = jnp.asarray(query, jnp.float64)
    query_primitive = jnp.asarray(query_primitive, jnp.int32)
    weights = jnp.asarray(weights, jnp.float64)
    nq, dim = query.shape
    best_neg = jnp.full((nq, k), -jnp.inf)
    best_idx = jnp.zeros((nq, k), jnp.int64)
    offset, n_rows = int(offset), 0
    for block, prim in blocks:
        rows = int(block.shape[0])
        if rows > block_rows:
            raise ValueError(f"a block of {rows} rows is larger than block_rows={block_rows}")
        if block.shape[1:] != (dim,):
            raise ValueError(f"a block of shape {block.shape} does not have the queries' {dim} features")
        if rows < block_rows:  # pad: never a candidate (primitive -1), so one compiled shape
            block = np.concatenate([np.asarray(block, np.float64), np.zeros((block_rows - rows, dim))], 0)
            prim = np.concatenate([np.asarray(prim, np.int32), np.full(block_rows - rows, -1, np.int32)], 0)
        args = (best_neg, best_idx, query, query_primitive, jnp.asarray(block, jnp.float64),
                jnp.asarray(prim, jnp.int32), jnp.int64(offset), weights)
        neg, idx, exact = _merge_block(*args)
        if not bool(jnp.all(exact)):
            neg, idx = _merge_block_exact(*args)
        best_neg, best_idx = neg, idx
        offset += rows
        n_rows += rows
    k_eff = min(k, n_rows) if trim else k
    neg, idx = best_neg[:, :k_eff], best_idx[:, :k_eff]
    return Neighbours(index=idx, distance=-neg, valid=jnp.isfinite(neg), exact=jnp.ones(nq, bool))


def h5_rows(dataset):
    """``rows_of(sorted indices) -> (n, D)`` for a 2-D ``h5py.Dataset`` (what
    :func:`ddid_jax.prior.local.local_models_blocked` gathers the neighbours' rows with): a
    read-only memory map of the file's bytes when the dataset is stored contiguously and
    uncompressed (then only the pages of those rows are read, in one numpy gather), h5py's own
    selection otherwise (correct for any layout; slow for tens of thousands of scattered rows:
    on a chunked file of a million 182-wide float64 rows, reading the ~40,000 neighbours of 200
    frames and fitting their models took 2.45 s, the fits alone 0.9-1.3 s; by the memory map the
    read takes 0.03 s, ``experiments/bench_prior.py``)."""
    offset = dataset.id.get_offset() if dataset.chunks is None and dataset.compression is None else None
    if offset is None:
        return lambda idx: dataset[np.asarray(idx)]
    mm = np.memmap(dataset.file.filename, mode="r", dtype=dataset.dtype, offset=offset, shape=dataset.shape)
    return lambda idx: np.asarray(mm[np.asarray(idx)])


def primitive_ranges(primitive: np.ndarray) -> dict[int, tuple[int, int]]:
    """``{code: (first row, end row)}`` of a database whose rows are sorted by contact primitive
    (the index :func:`nearest_sorted` needs, built once per database); an error if they are not."""
    p = np.asarray(primitive)
    if p.size and np.any(np.diff(p) < 0):
        raise ValueError("the database rows are not sorted by contact primitive")
    codes, first = np.unique(p, return_index=True)
    ends = np.r_[first[1:], p.size]
    return {int(c): (int(a), int(b)) for c, a, b in zip(codes, first, ends)}


def _bucket(n: int) -> int:
    """Query rows padded to a power of two (at least 8): a few compiled shapes for any clip."""
    return max(8, 1 << (int(n) - 1).bit_length())


def nearest_sorted(
    query: Float[Array, "Q D"],
    query_primitive: Int[Array, " Q"],
    examples,
    ranges: dict[int, tuple[int, int]],
    weights: Float[Array, " D"],
    k: int = K_NEAREST,
    block_rows: int = BLOCK_ROWS,
) -> Neighbours:
    """:func:`nearest_blocked` on a database sorted by primitive (``ranges`` from
    :func:`primitive_ranges`; ``examples`` sliceable, e.g. an ``h5py.Dataset``): each primitive's
    queries (padded to a power of two) scan only that primitive's rows, so the work is
    ``sum_p Q_p N_p`` instead of ``Q N`` (a quarter of it when the four primitives are about as
    common). The same answer as :func:`nearest` with ``fast=False`` on the whole database, ``k``
    columns (``valid`` False past a primitive's examples)."""
    query = np.asarray(query, np.float64)
    qp = np.asarray(query_primitive, np.int64)
    nq, dim = query.shape
    neg = np.full((nq, k), -np.inf)
    idx = np.zeros((nq, k), np.int64)
    for code in np.unique(qp):
        sel = np.flatnonzero(qp == code)
        a, b = ranges.get(int(code), (0, 0))
        if b <= a:
            continue
        pad = _bucket(sel.size)
        rows = np.r_[sel, np.full(pad - sel.size, sel[0])]
        blocks = ((np.asarray(examples[s:min(b, s + block_rows)], np.float64), np.full(min(b, s + block_rows) - s, code, np.int32))
                  for s in range(a, b, block_rows))
        nb = nearest_blocked(query[rows], np.full(pad, code, np.int32), blocks, weights, k, block_rows, offset=a, trim=False)
        neg[sel] = -np.asarray(nb.distance)[: sel.size]
        idx[sel] = np.asarray(nb.index)[: sel.size]
    return Neighbours(index=jnp.asarray(idx), distance=jnp.asarray(-neg), valid=jnp.isfinite(jnp.asarray(neg)),
                      exact=jnp.ones(nq, bool))
