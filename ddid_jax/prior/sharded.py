"""The prior's neighbour search with the database sharded across devices (``jax.sharding``).

The Eq. 13 kNN of :func:`ddid_jax.prior.knn.nearest` compares every query frame with every
database row. Here the rows are split over the devices of a one-axis mesh (``"rows"``): each
device holds ``N / D`` rows, computes their distances to all the (replicated) queries and its own
``k`` best (``jax.shard_map``; by the float32 pre-selection of
:func:`ddid_jax.prior.knn.smallest`, and, when a shard could not answer a row exactly, all again
by the full float64 ``lax.top_k``), and one ``lax.top_k`` over the ``D k`` candidates gives the
answer. Only ``(Q, D k)`` candidates leave the devices, never a ``(Q, N)`` matrix.

The answer equals ``nearest(..., fast=False)`` on one device: the same indices in the same
order, ties included (the candidates come shard by shard, each in the order ``lax.top_k`` gives,
so an equal distance keeps the lower row index), and distances equal to the rounding of the two
matrix products (each shard multiplies its own rows). Padding rows (to a multiple of the device
count) carry primitive ``-1`` and are never a candidate.

On the CPU several devices are simulated with ``XLA_FLAGS=--xla_force_host_platform_device_count=N``
(set before JAX starts); on a machine with accelerators the mesh spans them
(``experiments/bench_prior.py --devices``).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
from jaxtyping import Array, Float, Int

from ddid_jax.prior.knn import K_NEAREST, Neighbours, query_distances, smallest

AXIS = "rows"
"""The mesh axis the database rows are split over."""


def row_mesh(devices=None) -> Mesh:
    """A one-axis mesh (:data:`AXIS`) over ``devices`` (default: every device of the default
    backend)."""
    devs = np.asarray(jax.devices() if devices is None else list(devices))
    return Mesh(devs, (AXIS,))


def shard_database(
    examples: Float[np.ndarray, "N D"], example_primitive: Int[np.ndarray, " N"], mesh: Mesh
) -> tuple[jax.Array, jax.Array]:
    """The database rows padded to a multiple of the mesh's size (padding: zeros with primitive
    ``-1``) and placed row-sharded on its devices; do this once per database."""
    x = np.asarray(examples, np.float64)
    p = np.asarray(example_primitive, np.int32)
    if x.ndim != 2 or p.shape != (x.shape[0],):
        raise ValueError(f"examples must be (N, D) with (N,) primitives, got {x.shape} and {p.shape}")
    n_dev = mesh.devices.size
    pad = (-x.shape[0]) % n_dev
    if pad:
        x = np.concatenate([x, np.zeros((pad, x.shape[1]))], 0)
        p = np.concatenate([p, np.full(pad, -1, np.int32)], 0)
    return (jax.device_put(x, NamedSharding(mesh, P(AXIS, None))),
            jax.device_put(p, NamedSharding(mesh, P(AXIS))))


@functools.partial(jax.jit, static_argnames=("k", "mesh", "fast"))
def _search(query, query_primitive, examples, example_primitive, weights, k: int, mesh: Mesh, fast: bool):
    rows = examples.shape[0] // mesh.devices.size

    def local(q, qp, ex, ep, w):
        d = query_distances(q, ex, w)
        d = jnp.where(qp[:, None] == ep[None, :], d, jnp.inf)
        if fast:
            neg, idx, exact = smallest(d, min(k, rows))
        else:
            neg, idx = jax.lax.top_k(-d, min(k, rows))
            exact = jnp.ones(d.shape[0], bool)
        start = jax.lax.axis_index(AXIS) * rows
        return neg, idx + start, exact[:, None]

    neg, idx, exact = jax.shard_map(
        local, mesh=mesh,
        in_specs=(P(), P(), P(AXIS, None), P(AXIS), P()),
        out_specs=(P(None, AXIS), P(None, AXIS), P(None, AXIS)),
    )(query, query_primitive, examples, example_primitive, weights)
    best, pos = jax.lax.top_k(neg, k)
    return best, jnp.take_along_axis(idx, pos, axis=1), jnp.all(exact)


def nearest_sharded(
    query: Float[Array, "Q D"],
    query_primitive: Int[Array, " Q"],
    examples: jax.Array,
    example_primitive: jax.Array,
    weights: Float[Array, " D"],
    k: int = K_NEAREST,
    mesh: Mesh | None = None,
    n_rows: int | None = None,
) -> Neighbours:
    """:func:`ddid_jax.prior.knn.nearest` (``fast=False``) with the database row-sharded over
    ``mesh`` (default :func:`row_mesh`). ``examples`` / ``example_primitive``: from
    :func:`shard_database` (or host arrays, sharded here on each call). ``n_rows``: the real
    database rows before padding (default: every row not padded, inferred from primitive
    ``-1``), which bounds ``k``."""
    mesh = row_mesh() if mesh is None else mesh
    if not (isinstance(examples, jax.Array) and examples.sharding.is_equivalent_to(
            NamedSharding(mesh, P(AXIS, None)), examples.ndim)):
        examples, example_primitive = shard_database(np.asarray(examples), np.asarray(example_primitive), mesh)
    if n_rows is None:
        n_rows = int(jnp.sum(example_primitive >= 0))
    k = min(int(k), int(n_rows))
    args = (jnp.asarray(query, jnp.float64), jnp.asarray(query_primitive, jnp.int32), examples, example_primitive,
            jnp.asarray(weights, jnp.float64))
    neg, idx, exact = _search(*args, k=k, mesh=mesh, fast=True)
    if not bool(exact):  # a shard's float32 pre-selection could not answer a row: all again, exactly
        neg, idx, _ = _search(*args, k=k, mesh=mesh, fast=False)
    return Neighbours(index=idx, distance=-neg, valid=jnp.isfinite(neg), exact=jnp.ones(neg.shape[0], bool))


__all__ = ["AXIS", "nearest_sharded", "row_mesh", "shard_database"]
