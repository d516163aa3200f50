"""Gaussian mixture models on PCA subspace coefficients, fitted by EM, batched over frames.

The paper models the prior density of each local subspace's coefficients ``u`` by a GMM whose
parameters come from Expectation–Maximisation (Bishop 1995). Choices the paper leaves open:

* **Number of components**: 1..``max_components`` (default 3), chosen per local model by the
  Bayesian information criterion ``BIC = -2 log L + p ln N`` with full covariances. With K = 200
  examples the neighbours come from a few trials and lie along their trajectories, so they
  form clusters: BIC picks three components for most frames of the dev walks.
* **Initialisation**: deterministic: component means at equally spaced quantiles of the first
  principal coefficient (one component: the sample mean), covariances the pooled covariance;
  ``EM_ITERATIONS`` (20) iterations, for speed (on a 200-frame dev walk, 256 padded frames,
  BIC chose three components for 249 frames after 20 iterations and for 242 after 50).
* **Regularisation**: ``REG`` x (mean variance) added to each covariance diagonal.
* Dropped subspace directions (the PCA mask) are held at zero with unit variance, so they add
  nothing; :func:`log_density` counts kept directions only.

For Levenberg–Marquardt the negative log density is written as a residual whose squared norm has
the exact gradient of ``-log p``: ``r = [sqrt(gamma_c) L_c^{-1} (u - mu_c)]_c`` with the
responsibilities ``gamma_c`` held constant (the EM majoriser; :func:`majorizer_residual`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

MAX_COMPONENTS = 3
EM_ITERATIONS = 20
REG = 1e-3
_LOG2PI = float(jnp.log(2.0 * jnp.pi))


class GMM(NamedTuple):
    """``log_weight (C,)`` (-inf for unused components), ``mean (C, d)``, ``chol (C, d, d)``
    lower Cholesky factors of the covariances, ``mask (d,)`` kept directions."""

    log_weight: Float[Array, " C"]
    mean: Float[Array, "C d"]
    chol: Float[Array, "C d d"]
    mask: Bool[Array, " d"]

    @property
    def n_components(self) -> Float[Array, ""]:
        return jnp.isfinite(self.log_weight).sum()


def _component_logpdf(u, mean, chol, mask):
    diff = jnp.where(mask, u - mean, 0.0)
    sol = jax.scipy.linalg.solve_triangular(chol, diff, lower=True)
    logdet = 2.0 * jnp.where(mask, jnp.log(jnp.diagonal(chol)), 0.0).sum()
    return -0.5 * (sol @ sol + logdet + mask.sum() * _LOG2PI)


def component_logpdf(g: GMM, u: Float[Array, " d"]) -> Float[Array, " C"]:
    """``log w_c + log N(u; mu_c, Sigma_c)`` per component (-inf for unused ones)."""
    lp = jax.vmap(_component_logpdf, in_axes=(None, 0, 0, None))(u, g.mean, g.chol, g.mask)
    return jnp.where(jnp.isfinite(g.log_weight), g.log_weight + lp, -jnp.inf)


def log_density(g: GMM, u: Float[Array, " d"]) -> Float[Array, ""]:
    """``log p(u)`` over the kept directions."""
    return jax.scipy.special.logsumexp(component_logpdf(g, u))


def majorizer_residual(g: GMM, u: Float[Array, " d"]) -> Float[Array, " Cd"]:
    """Residual ``r`` with ``grad(0.5 |r|^2) = -grad log p(u)`` (responsibilities held fixed)."""
    lp = component_logpdf(g, u)
    resp = jax.lax.stop_gradient(jnp.exp(lp - jax.scipy.special.logsumexp(lp)))
    resp = jnp.where(jnp.isfinite(lp), resp, 0.0)

    def one(mean, chol, r):
        diff = jnp.where(g.mask, u - mean, 0.0)
        return jnp.sqrt(r) * jax.scipy.linalg.solve_triangular(chol, diff, lower=True)

    return jax.vmap(one)(g.mean, g.chol, resp).reshape(-1)


def _masked_cov(cov, mask, reg):
    mm = mask[:, None] & mask[None, :]
    cov = jnp.where(mm, cov, 0.0) + jnp.diag(jnp.where(mask, reg, 1.0))
    return 0.5 * (cov + cov.T)


def _fit_fixed(u, weight, mask, n_active, n_max: int, iterations: int):
    """EM with the first ``n_active`` (traced) of ``n_max`` components; (GMM, log likelihood).

    Inactive components have weight zero throughout, so every component count shares one
    computation (vmapped over ``n_active``), with no concurrently scheduled solver loops.
    """
    u = jnp.where(mask, u, 0.0)
    k, d = u.shape
    active = jnp.arange(n_max) < n_active
    wsum = jnp.maximum(weight.sum(), 1e-12)
    mean0 = weight @ u / wsum
    cov0 = ((u - mean0) * weight[:, None]).T @ (u - mean0) / wsum
    mm = mask[:, None] & mask[None, :]
    reg = REG * jnp.maximum(jnp.trace(jnp.where(mm, cov0, 0.0)) / jnp.maximum(mask.sum(), 1), 1e-12)
    cov0 = _masked_cov(cov0, mask, reg)
    # means at equally spaced weighted quantiles of the first coefficient
    order = jnp.argsort(jnp.where(weight > 0, u[:, 0], jnp.inf))
    cumw = jnp.cumsum(weight[order]) / wsum
    targets = (jnp.arange(n_max) + 0.5) / n_active
    pick = order[jnp.clip(jnp.searchsorted(cumw, targets), 0, k - 1)]
    # one component starts at the sample mean (with the pooled covariance: EM's fixed point)
    means = jnp.where(n_active == 1, mean0[None, :], u[pick])
    covs = jnp.tile(cov0[None], (n_max, 1, 1))
    logw = jnp.where(active, -jnp.log(n_active), -jnp.inf)
    eye = jnp.eye(d, dtype=u.dtype)

    def estep(logw, means, covs):
        chols = jnp.linalg.cholesky(covs)  # (C, d, d)
        linv = jax.vmap(lambda c: jax.scipy.linalg.solve_triangular(c, eye, lower=True))(chols)
        diff = jnp.where(mask, u[None, :, :] - means[:, None, :], 0.0)  # (C, K, d)
        sol = jnp.einsum("cij,ckj->cki", linv, diff)
        logdet = 2.0 * jnp.where(mask, jnp.log(jnp.diagonal(chols, axis1=1, axis2=2)), 0.0).sum(-1)
        lp = -0.5 * ((sol * sol).sum(-1) + logdet[:, None] + mask.sum() * _LOG2PI)  # (C, K)
        lp = jnp.where(active[:, None], lp + logw[:, None], -jnp.inf).T  # (K, C)
        norm = jax.scipy.special.logsumexp(lp, axis=1)
        return jnp.exp(lp - norm[:, None]), (weight * norm).sum(), chols

    def body(carry, _):
        logw, means, covs = carry
        resp, _, _ = estep(logw, means, covs)
        r = resp * weight[:, None]
        nk = jnp.maximum(r.sum(0), 1e-10)
        means = (r.T @ u) / nk[:, None]
        diff = u[None, :, :] - means[:, None, :]
        covs = jnp.einsum("cki,ckj->cij", diff * r.T[:, :, None], diff) / nk[:, None, None]
        covs = jax.vmap(lambda c: _masked_cov(c, mask, reg))(covs)
        covs = jnp.where(active[:, None, None], covs, cov0[None])
        logw = jnp.where(active, jnp.log(nk / jnp.where(active, nk, 0.0).sum()), -jnp.inf)
        return (logw, means, covs), None

    (logw, means, covs), _ = jax.lax.scan(body, (logw, means, covs), None, length=iterations)
    _, loglik, chols = estep(logw, means, covs)
    return GMM(log_weight=logw, mean=jnp.where(active[:, None], means, 0.0), chol=chols, mask=mask), loglik


def n_parameters(n_components, dim: Float[Array, ""]) -> Float[Array, ""]:
    """Free parameters of a full-covariance mixture in ``dim`` dimensions."""
    return (n_components - 1) + n_components * (dim + dim * (dim + 1) / 2)


def fit_gmm(
    u: Float[Array, "K d"],
    weight: Float[Array, " K"],
    mask: Bool[Array, " d"],
    max_components: int = MAX_COMPONENTS,
    iterations: int = EM_ITERATIONS,
) -> GMM:
    """EM fits with 1..``max_components`` components; the one with the lowest BIC.

    All counts run in one vmapped computation (separately scheduled EM loops have wedged XLA's
    CPU runtime here). One component starts at the weighted sample Gaussian, EM's fixed point,
    so it is that Gaussian exactly.
    """
    n = jnp.maximum(weight.sum(), 1.0)
    dim = mask.sum()
    counts = jnp.arange(1, max_components + 1)
    fits, loglik = jax.vmap(lambda c: _fit_fixed(u, weight, mask, c, max_components, iterations))(counts)
    bic = -2 * loglik + n_parameters(counts, dim) * jnp.log(n)
    best = jnp.argmin(bic)
    return jax.tree_util.tree_map(lambda x: x[best], fits)


fit_gmm_batch = jax.vmap(fit_gmm, in_axes=(0, 0, 0, None, None))

__all__ = [
    "EM_ITERATIONS", "GMM", "MAX_COMPONENTS", "component_logpdf", "fit_gmm", "fit_gmm_batch",
    "log_density", "majorizer_residual", "n_parameters",
]
