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
    ``valid (Q, K)``: False where the primitive had fewer than K candidates."""

    index: Int[Array, "Q K"]
    distance: Float[Array, "Q K"]
    valid: Bool[Array, "Q K"]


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
) -> Neighbours:
    """The ``k`` examples nearest each query among those of the same contact primitive."""
    k = min(k, examples.shape[0])
    d = query_distances(query, examples, weights)
    same = query_primitive[:, None] == example_primitive[None, :]
    if example_mask is not None:
        same = same & example_mask[None, :]
    d = jnp.where(same, d, jnp.inf)
    neg, idx = jax.lax.top_k(-d, k)
    return Neighbours(index=idx, distance=-neg, valid=jnp.isfinite(neg))


__all__ = ["ALPHA", "BETA", "GAMMA", "K_NEAREST", "Neighbours", "nearest", "query_distances"]
