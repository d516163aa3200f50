"""Per-frame prior models, built batched on device: kNN (Eq. 13) -> local PCA -> GMM.

:func:`local_models` builds one model per query frame from its K nearest database examples of
the same contact primitive (the paper's method); :func:`global_models` one model per primitive
from all of its examples (the ``global-pca`` ablation), broadcast to the frames. Both return the
same :class:`PriorModels`, so the solver does not know which it got.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ddid_jax.aot import cached_jit
from ddid_jax.contact import PRIMITIVES
from ddid_jax.errors import InputError
from ddid_jax.prior import gmm as gmm_mod
from ddid_jax.prior import knn as knn_mod
from ddid_jax.prior import pca as pca_mod
from ddid_jax.prior.database import PriorData

#: Fewest database examples a primitive needs before a prior can be built for it.
MIN_EXAMPLES = 20


class PriorConfig(eqx.Module):
    k: int = eqx.field(static=True, default=knn_mod.K_NEAREST)
    energy: float = pca_mod.ENERGY
    max_dim: int = eqx.field(static=True, default=pca_mod.MAX_DIM)
    max_components: int = eqx.field(static=True, default=gmm_mod.MAX_COMPONENTS)
    em_iterations: int = eqx.field(static=True, default=gmm_mod.EM_ITERATIONS)
    alpha: float = knn_mod.ALPHA
    beta: float = knn_mod.BETA
    gamma: float = knn_mod.GAMMA
    fast_knn: bool = eqx.field(static=True, default=True)  # the float32 pre-selection (knn.smallest)


class PriorModels(NamedTuple):
    """One prior per query frame (leading axis T) and the nearest example's row index."""

    pca: pca_mod.PCAModel
    gmm: gmm_mod.GMM
    nearest: Int[Array, " T"]
    knn_exact: Bool[Array, " T"] | None = None  # the neighbours are exactly lax.top_k's (knn.smallest)


def check_primitives(data: PriorData, query_primitive: np.ndarray) -> None:
    """A clear error when a query primitive has (almost) no database examples."""
    counts = np.bincount(data.primitive, minlength=4)
    for code in np.unique(query_primitive):
        if counts[code] < MIN_EXAMPLES:
            frames = np.flatnonzero(query_primitive == code)
            raise InputError(
                f"contact primitive {PRIMITIVES[code]!r} (frames {frames[0]}..{frames[-1]}, "
                f"{frames.size} frames) has {counts[code]} examples in the database "
                f"(need >= {MIN_EXAMPLES}); add motions with that contact or exclude these frames"
            )


def _fit(z_nb, w_nb, cfg: PriorConfig, columns=None):
    pca = pca_mod.fit_pca(z_nb, w_nb, cfg.energy, cfg.max_dim, columns)
    u = jax.vmap(lambda z: pca_mod.project(pca, z))(z_nb)
    g = gmm_mod.fit_gmm(u, w_nb, pca.mask, cfg.max_components, cfg.em_iterations)
    return pca, g


def varying_columns(db_z: np.ndarray) -> np.ndarray:
    """Indices of the columns of ``db_z`` that are not constant over its rows."""
    z = np.asarray(db_z)
    return np.flatnonzero(np.ptp(z, axis=0) > 0) if z.shape[0] else np.arange(z.shape[1])


@cached_jit
def local_models(
    query_kin: Float[Array, "T Dk"],
    query_primitive: Int[Array, " T"],
    db_kin: Float[Array, "N Dk"],
    db_z: Float[Array, "N D"],
    db_primitive: Int[Array, " N"],
    kin_weights: Float[Array, " Dk"],
    cfg: PriorConfig,
    columns: Int[Array, " Dv"] | None = None,
) -> PriorModels:
    """kNN among same-primitive examples, then PCA and GMM per query frame (vmapped).

    ``columns`` (optional): the features of ``db_z`` that vary over the database
    (:func:`varying_columns`); the PCA's eigendecomposition then skips the constant ones, with
    the same result (:func:`ddid_jax.prior.pca.fit_pca`)."""
    nb = knn_mod.nearest(query_kin, query_primitive, db_kin, db_primitive, kin_weights, cfg.k, fast=cfg.fast_knn)
    z_nb = db_z[nb.index]  # (T, K, D)
    w_nb = nb.valid.astype(db_z.dtype)
    pca, g = jax.vmap(lambda z, w: _fit(z, w, cfg, columns))(z_nb, w_nb)
    return PriorModels(pca=pca, gmm=g, nearest=nb.index[:, 0], knn_exact=nb.exact)


@cached_jit
def fit_neighbours(
    z_nb: Float[Array, "T K D"], valid: Bool[Array, "T K"], cfg: PriorConfig, columns: Int[Array, " Dv"] | None = None
) -> tuple:
    """The local PCA and GMM of every query frame from its neighbours' standardised rows ``z_nb``
    (``valid`` False for the padding of a primitive with fewer than K examples): the second half
    of :func:`local_models`, for neighbours found elsewhere (:func:`local_models_blocked`)."""
    return jax.vmap(lambda z, w: _fit(z, w, cfg, columns))(z_nb, valid.astype(z_nb.dtype))


def local_models_blocked(
    query_kin: Float[np.ndarray, "T Dk"],
    query_primitive: Int[np.ndarray, " T"],
    kin_blocks,
    rows_of,
    kin_weights: Float[np.ndarray, " Dk"],
    cfg: PriorConfig,
    columns: np.ndarray | None = None,
    block_rows: int = knn_mod.BLOCK_ROWS,
) -> PriorModels:
    """:func:`local_models` for a database too large for one ``(T, N)`` distance matrix or for
    memory: the neighbours by :func:`ddid_jax.prior.knn.nearest_blocked` over ``kin_blocks``
    (``(kin (B, Dk), primitive (B,))`` in row order, e.g. :func:`~ddid_jax.prior.knn.array_blocks`
    of HDF5 datasets, read a block at a time), then only the neighbours' standardised rows,
    ``rows_of(sorted unique indices) -> (n, D)`` (an HDF5 dataset's fancy indexing reads just
    those), then :func:`fit_neighbours`. The same models as :func:`local_models` with
    ``fast_knn=False`` (the neighbour search is exact)."""
    nb = knn_mod.nearest_blocked(query_kin, query_primitive, kin_blocks, kin_weights, cfg.k, block_rows)
    return local_models_of(nb, rows_of, cfg, columns)


def local_models_of(nb: knn_mod.Neighbours, rows_of, cfg: PriorConfig, columns: np.ndarray | None = None) -> PriorModels:
    """The local models of the queries whose neighbours ``nb`` were found by any exact search
    (:func:`ddid_jax.prior.knn.nearest_blocked`, :func:`~ddid_jax.prior.knn.nearest_sorted`):
    the neighbours' standardised rows by ``rows_of(sorted unique indices)`` (e.g.
    :func:`ddid_jax.prior.knn.h5_rows`), then :func:`fit_neighbours`."""
    index = np.asarray(nb.index)
    uniq, inverse = np.unique(index.reshape(-1), return_inverse=True)
    z_nb = np.asarray(rows_of(uniq), np.float64)[inverse].reshape(*index.shape, -1)
    pca, g = fit_neighbours(z_nb, np.asarray(nb.valid), cfg, columns)
    return PriorModels(pca=pca, gmm=g, nearest=nb.index[:, 0], knn_exact=nb.exact)


@cached_jit
def global_models(
    query_kin: Float[Array, "T Dk"],
    query_primitive: Int[Array, " T"],
    db_kin: Float[Array, "N Dk"],
    db_z: Float[Array, "N D"],
    db_primitive: Int[Array, " N"],
    kin_weights: Float[Array, " Dk"],
    cfg: PriorConfig,
    columns: Int[Array, " Dv"] | None = None,
) -> PriorModels:
    """One PCA + GMM per primitive over all of its examples; the nearest example as in kNN."""
    nb = knn_mod.nearest(query_kin, query_primitive, db_kin, db_primitive, kin_weights, 1, fast=cfg.fast_knn)
    weights = (db_primitive[None, :] == jnp.arange(4)[:, None]).astype(db_z.dtype)  # (4, N)
    pca, g = jax.vmap(lambda w: _fit(db_z, w, cfg, columns))(weights)
    pick = lambda x: x[query_primitive]  # noqa: E731
    return PriorModels(
        pca=jax.tree_util.tree_map(pick, pca), gmm=jax.tree_util.tree_map(pick, g), nearest=nb.index[:, 0],
        knn_exact=nb.exact,
    )


__all__ = ["MIN_EXAMPLES", "PriorConfig", "PriorModels", "check_primitives", "fit_neighbours", "global_models", "local_models",
           "local_models_blocked", "local_models_of", "varying_columns"]
