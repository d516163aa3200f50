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
