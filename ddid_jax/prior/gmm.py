"""Gaussian mixture models on PCA subspace coefficients, fitted by EM, batched over frames.

The paper models the prior density of each local subspace's coefficients ``u`` by a GMM whose
parameters come from Expectation–Maximisation (Bishop 1995). Choices the paper leaves open:

* **Number of components**: 1..``max_components`` (default 3), chosen per local model by the
  Bayesian information criterion ``BIC = -2 log L + p ln N`` with full covariances. With K = 200
  examples the neighbours come from a few trials and lie along their trajectories, so they
  form clusters that one Gaussian describes poorly.
* **Initialisation**: one component is the weighted sample Gaussian in closed form (EM's fixed
  point); for two or more, deterministic: component means at equally spaced quantiles of the
  first principal coefficient, covariances the pooled covariance;
  ``EM_ITERATIONS`` (20) iterations, for speed: more hardly change the component count BIC
  picks.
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
#: Precision of the EM iterations (the returned mixture and its likelihood are float64).
EM_DTYPE = jnp.float32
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
        # L^-1 as a matrix (it does not depend on u): the residual's derivatives are then one
        # product, not a triangular solve per tangent (the solver's Jacobians take 55 of them)
        linv = jax.scipy.linalg.solve_triangular(chol, jnp.eye(chol.shape[0], dtype=chol.dtype), lower=True)
        return jnp.sqrt(r) * (linv @ diff)

    return jax.vmap(one)(g.mean, g.chol, resp).reshape(-1)


def _masked_cov(cov, mask, reg):
    mm = mask[:, None] & mask[None, :]
    cov = jnp.where(mm, cov, 0.0) + jnp.diag(jnp.where(mask, reg, 1.0))
    return 0.5 * (cov + cov.T)


def _sample_gaussian(u, weight, mask):
    """Masked coefficients, the weighted sample mean and (regularised) covariance, and ``reg``."""
    u = jnp.where(mask, u, 0.0)
    wsum = jnp.maximum(weight.sum(), 1e-12)
    mean = weight @ u / wsum
    cov = ((u - mean) * weight[:, None]).T @ (u - mean) / wsum
    mm = mask[:, None] & mask[None, :]
    reg = REG * jnp.maximum(jnp.trace(jnp.where(mm, cov, 0.0)) / jnp.maximum(mask.sum(), 1), 1e-12)
    return u, mean, _masked_cov(cov, mask, reg), reg


def _estep(logw, means, covs, u, weight, mask):
    """Responsibilities (K, C), weighted log likelihood and Cholesky factors of one mixture."""
    d = u.shape[1]
    eye = jnp.eye(d, dtype=u.dtype)
    chols = jnp.linalg.cholesky(covs)  # (C, d, d)
    linv = jax.vmap(lambda c: jax.scipy.linalg.solve_triangular(c, eye, lower=True))(chols)
    diff = jnp.where(mask, u[None, :, :] - means[:, None, :], 0.0)  # (C, K, d)
    sol = jnp.einsum("cij,ckj->cki", linv, diff)
    logdet = 2.0 * jnp.where(mask, jnp.log(jnp.diagonal(chols, axis1=1, axis2=2)), 0.0).sum(-1)
    lp = -0.5 * ((sol * sol).sum(-1) + logdet[:, None] + mask.sum().astype(u.dtype) * _LOG2PI)  # (C, K)
    lp = jnp.where(jnp.isfinite(logw)[:, None], lp + logw[:, None], -jnp.inf).T  # (K, C)
    norm = jax.scipy.special.logsumexp(lp, axis=1)
    return jnp.exp(lp - norm[:, None]), (weight * norm).sum(), chols


def _em(u, weight, mask, cov0, reg, n_active, n_max: int, iterations: int, em_dtype):
    """EM iterations with the first ``n_active`` (traced) of ``n_max`` components, from means at
    equally spaced weighted quantiles of the first coefficient and the pooled covariance
    ``cov0``; returns (log weights, means, covariances) in the input's precision."""
    dtype = u.dtype
    k = u.shape[0]
    active = jnp.arange(n_max) < n_active
    wsum = jnp.maximum(weight.sum(), 1e-12)
    order = jnp.argsort(jnp.where(weight > 0, u[:, 0], jnp.inf))
    cumw = jnp.cumsum(weight[order]) / wsum
    targets = (jnp.arange(n_max) + 0.5) / n_active
    pick = order[jnp.clip(jnp.searchsorted(cumw, targets), 0, k - 1)]
    means = u[pick]
    covs = jnp.tile(cov0[None], (n_max, 1, 1))
    logw = jnp.where(active, -jnp.log(n_active.astype(dtype)), -jnp.inf)
    ue, we, reg_e, cov0_e = (x.astype(em_dtype) for x in (u, weight, reg, cov0))

    def body(carry, _):
        logw, means, covs = carry
        resp, _, _ = _estep(logw, means, covs, ue, we, mask)
        r = resp * we[:, None]
        nk = jnp.maximum(r.sum(0), 1e-10)
        means = (r.T @ ue) / nk[:, None]
        diff = ue[None, :, :] - means[:, None, :]
        covs = jnp.einsum("cki,ckj->cij", diff * r.T[:, :, None], diff) / nk[:, None, None]
        covs = jax.vmap(lambda c: _masked_cov(c, mask, reg_e))(covs)
        covs = jnp.where(active[:, None, None], covs, cov0_e[None])
        logw = jnp.where(active, jnp.log(nk / jnp.where(active, nk, 0.0).sum()), -jnp.inf)
        return (logw, means, covs), None

    carry = tuple(x.astype(em_dtype) for x in (logw, means, covs))
    (logw, means, covs), _ = jax.lax.scan(body, carry, None, length=iterations)
    covs = jax.vmap(lambda c: _masked_cov(c, mask, 0.0))(covs.astype(dtype))  # re-symmetrised
    return logw.astype(dtype), jnp.where(active[:, None], means.astype(dtype), 0.0), covs


def n_parameters(n_components, dim: Float[Array, ""]) -> Float[Array, ""]:
    """Free parameters of a full-covariance mixture in ``dim`` dimensions."""
    return (n_components - 1) + n_components * (dim + dim * (dim + 1) / 2)


def fit_gmm(
    u: Float[Array, "K d"],
    weight: Float[Array, " K"],
    mask: Bool[Array, " d"],
    max_components: int = MAX_COMPONENTS,
    iterations: int = EM_ITERATIONS,
    em_dtype=EM_DTYPE,
) -> GMM:
    """EM fits with 1..``max_components`` components; the one with the lowest BIC.

    One component is the weighted sample Gaussian (EM's fixed point) in closed form. The counts
    2..``max_components`` run their EM iterations in ``em_dtype`` in one vmapped loop. All counts
    are then scored in the input's precision by one batched E-step. The computation is one
    chain (statistics -> loop -> scoring): XLA's CPU runtime can wedge on a graph in which an EM
    loop runs beside independent work.
    """
    n = jnp.maximum(weight.sum(), 1.0)
    dim = mask.sum()
    u, mean0, cov0, reg = _sample_gaussian(u, weight, mask)
    d = u.shape[1]
    c = max_components
    first = jnp.arange(c) == 0
    single = (
        jnp.where(first, 0.0, -jnp.inf),
        jnp.where(first[:, None], mean0[None, :], 0.0),
        jnp.where(first[:, None, None], cov0[None], jnp.eye(d, dtype=u.dtype)[None]),
    )
    if c > 1:
        fits = jax.vmap(lambda k: _em(u, weight, mask, cov0, reg, k, c, iterations, em_dtype))(
            jnp.arange(2, c + 1)
        )
        logw, means, covs = (jnp.concatenate([a[None], b]) for a, b in zip(single, fits))
    else:
        logw, means, covs = (a[None] for a in single)
    _, loglik, chols = jax.vmap(lambda lw, m, cv: _estep(lw, m, cv, u, weight, mask))(logw, means, covs)
    counts = jnp.arange(1, c + 1)
    bic = -2 * loglik + n_parameters(counts, dim) * jnp.log(n)
    best = jnp.argmin(bic)
    return GMM(log_weight=logw[best], mean=means[best], chol=chols[best], mask=mask)


fit_gmm_batch = jax.vmap(fit_gmm, in_axes=(0, 0, 0, None, None))

__all__ = [
    "EM_ITERATIONS", "GMM", "MAX_COMPONENTS", "component_logpdf", "fit_gmm", "fit_gmm_batch",
    "log_density", "majorizer_residual", "n_parameters",
]
