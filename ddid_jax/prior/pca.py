"""Local (and global) PCA of standardised feature vectors, batched over query frames.

One weighted PCA per query: the K nearest examples (weights 1, or 0 for padding) give a mean
``p``, eigenvectors ``B`` and eigenvalues; the subspace keeps the fewest leading components whose
eigenvalues hold ``energy`` (95 %) of the total, capped at ``max_dim``. Subspace dimensions vary
per frame, so every output has ``max_dim`` columns and a mask saying which are kept (vmappable).
The discarded variance, averaged over the discarded directions, is the isotropic off-subspace
variance of probabilistic PCA (Tipping & Bishop 1999), used by the prior's subspace residual.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

#: The paper's energy kept by each local subspace.
ENERGY = 0.95
#: Largest subspace kept (the paper reports 5-15).
MAX_DIM = 15
#: Floor of the off-subspace variance, in standardised units.
MIN_RESIDUAL_VARIANCE = 1e-4


class PCAModel(NamedTuple):
    """``mean (D,)``, ``basis (D, d)`` orthonormal columns, ``variance (d,)`` eigenvalues,
    ``mask (d,)`` kept components, ``residual_variance ()`` mean discarded eigenvalue, and
    ``energy ()`` fraction of the variance the kept components hold."""

    mean: Float[Array, " D"]
    basis: Float[Array, "D d"]
    variance: Float[Array, " d"]
    mask: Bool[Array, " d"]
    residual_variance: Float[Array, ""]
    energy: Float[Array, ""]


def fit_pca(
    x: Float[Array, "K D"],
    weight: Float[Array, " K"],
    energy: float = ENERGY,
    max_dim: int = MAX_DIM,
    columns: Int[Array, " Dv"] | None = None,
) -> PCAModel:
    """Weighted PCA of the rows of ``x`` (rows with weight 0 are ignored).

    ``columns``: the features that vary in the data (the others are constant over every row,
    so they add only zero eigenvalues). The eigendecomposition then runs on those columns alone
    (``(Dv / D)^3`` of the cost) and the basis is embedded back into all ``D``; the result is the
    full decomposition's (the off-subspace variance still averages over all ``D - d``
    directions, the constant ones included).
    """
    w = weight / jnp.maximum(weight.sum(), 1e-12)
    mean = w @ x
    n_total = x.shape[1]
    if columns is not None:
        x = x[:, columns]
    xc = (x - mean[columns] if columns is not None else x - mean) * jnp.sqrt(w)[:, None]
    cov = xc.T @ xc
    evals, evecs = jnp.linalg.eigh(cov)
    evals = jnp.maximum(evals[::-1], 0.0)
    evecs = evecs[:, ::-1]
    total = jnp.maximum(evals.sum(), 1e-12)
    cum = jnp.cumsum(evals) / total
    # keep component j if the components before it hold less than `energy`
    before = jnp.concatenate([jnp.zeros(1), cum[:-1]])
    keep_all = before < energy
    d = min(max_dim, n_total)
    if evals.shape[0] < d:  # fewer varying columns than the subspace: zero eigenvalues after them
        evals = jnp.concatenate([evals, jnp.zeros(d - evals.shape[0], evals.dtype)])
        evecs = jnp.concatenate([evecs, jnp.zeros((evecs.shape[0], d - evecs.shape[1]), evecs.dtype)], 1)
        cum = jnp.concatenate([cum, jnp.ones(d - cum.shape[0], cum.dtype)])
        keep_all = jnp.concatenate([keep_all, jnp.zeros(d - keep_all.shape[0], bool)])
    mask = keep_all[:d]
    n_keep = mask.sum()
    kept_energy = jnp.where(mask, evals[:d], 0.0).sum() / total
    n_rest = n_total - n_keep
    rest = total - jnp.where(mask, evals[:d], 0.0).sum()
    resid = jnp.maximum(rest / jnp.maximum(n_rest, 1), MIN_RESIDUAL_VARIANCE)
    # a deterministic sign per eigenvector (largest |entry| positive)
    basis = evecs[:, :d]
    sign = jnp.sign(basis[jnp.argmax(jnp.abs(basis), axis=0), jnp.arange(d)])
    basis = basis * jnp.where(sign == 0, 1.0, sign)
    if columns is not None:
        basis = jnp.zeros((n_total, d), basis.dtype).at[columns].set(basis)
    return PCAModel(
        mean=mean,
        basis=basis,
        variance=jnp.maximum(evals[:d], MIN_RESIDUAL_VARIANCE),
        mask=mask,
        residual_variance=resid,
        energy=kept_energy,
    )


def project(model: PCAModel, z: Float[Array, " D"]) -> Float[Array, " d"]:
    """Subspace coefficients ``u = B^T (z - p)`` (zero on dropped components)."""
    return jnp.where(model.mask, model.basis.T @ (z - model.mean), 0.0)


def reconstruct(model: PCAModel, u: Float[Array, " d"]) -> Float[Array, " D"]:
    """``p + B u`` over the kept components (Eq. 18)."""
    return model.mean + model.basis @ jnp.where(model.mask, u, 0.0)


fit_pca_batch = jax.vmap(fit_pca, in_axes=(0, 0, None, None))

__all__ = ["ENERGY", "MAX_DIM", "PCAModel", "fit_pca", "fit_pca_batch", "project", "reconstruct"]
