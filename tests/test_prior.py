"""The data-driven prior (ddid_jax.prior) against direct references.

kNN against Eq. 13 written out per query in numpy; PCA against ``numpy.linalg.svd`` of the
selected rows; the GMM density against ``scipy.stats.multivariate_normal``; EM on data whose
answer is known; the batched (vmapped) builders against a loop over frames; the Eq. 14-17
features against their formulas; and the bad-input errors of the prior.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import multivariate_normal

from ddid_jax.contact import PRIMITIVES
from ddid_jax.errors import InputError
from ddid_jax.prior import features as ft
from ddid_jax.prior import gmm as gmm_mod
from ddid_jax.prior import knn
from ddid_jax.prior import local
from ddid_jax.prior import pca as pca_mod
from ddid_jax.prior.database import PriorData, PriorDatabase, TrialRows

pytestmark = pytest.mark.xdist_group(name="prior")

#: Closed-form statistics (means, covariances, eigenvalues, densities) in float64 on O(1) data.
TOL = 1e-10
#: vmapped against looped fits: the same arithmetic in another order, through 10 EM iterations.
BATCH_TOL = 1e-8

# Jitted once per shape (eager dispatch of these small kernels costs more than compiling them).
nearest = jax.jit(knn.nearest, static_argnums=(5,))
fit_pca = jax.jit(pca_mod.fit_pca, static_argnums=(2, 3))
fit_gmm = jax.jit(gmm_mod.fit_gmm, static_argnums=(3, 4))


# ------------------------------------------------------------------------------------------------
# kNN (Eq. 13)
# ------------------------------------------------------------------------------------------------
def eq13_reference(query, query_prim, examples, example_prim, n_per_order, k, abg, mask=None):
    """Per query: ``alpha |dq|^2 + beta |dqd|^2 + gamma |dqdd|^2`` over the same-primitive
    examples, sorted; (indices, distances) of the first ``k`` (shorter when fewer exist)."""
    alpha, beta, gamma = abg
    n = n_per_order
    mask = np.ones(len(examples), bool) if mask is None else mask
    out = []
    for x, p in zip(query, query_prim):
        diff = examples - x
        d = (
            alpha * (diff[:, :n] ** 2).sum(1)
            + beta * (diff[:, n : 2 * n] ** 2).sum(1)
            + gamma * (diff[:, 2 * n :] ** 2).sum(1)
        )
        cand = np.flatnonzero((example_prim == p) & mask)
        order = cand[np.argsort(d[cand])][:k]
        out.append((order, d[order]))
    return out


def knn_data(seed=0, n_examples=80, n_query=6):
    layout = ft.FeatureLayout(joints=("hip_flexion_r", "knee_angle_r", "ankle_angle_r"))
    rng = np.random.default_rng(seed)
    scale = np.r_[np.full(layout.n_kin // 3, 1.0), np.full(layout.n_kin // 3, 3.0), np.full(layout.n_kin // 3, 20.0)]
    examples = rng.normal(size=(n_examples, layout.n_kin)) * scale
    query = rng.normal(size=(n_query, layout.n_kin)) * scale
    example_prim = rng.integers(0, 3, n_examples)
    example_prim[:3] = 3  # primitive 3 ("double") has only 3 examples
    query_prim = np.array([0, 1, 2, 3, 1, 0])[:n_query]
    return layout, query, query_prim, examples, example_prim


def test_knn_is_eq13_within_the_primitive():
    layout, query, qp, ex, ep = knn_data()
    k = 7
    weights = layout.kin_weights()  # the paper's alpha, beta, gamma = 1, 0.1, 0.01
    nb = nearest(jnp.asarray(query), jnp.asarray(qp), jnp.asarray(ex), jnp.asarray(ep), jnp.asarray(weights), k)
    ref = eq13_reference(query, qp, ex, ep, layout.n_kin // 3, k, (knn.ALPHA, knn.BETA, knn.GAMMA))
    for t, (idx, dist) in enumerate(ref):
        n = len(idx)
        np.testing.assert_array_equal(np.asarray(nb.index[t, :n]), idx)
        np.testing.assert_allclose(np.asarray(nb.distance[t, :n]), dist, rtol=TOL, atol=TOL)
        np.testing.assert_array_equal(np.asarray(nb.valid[t]), np.arange(k) < n)
        assert np.all(ep[np.asarray(nb.index[t, :n])] == qp[t])
    assert len(ref[3][0]) == 3  # the "double" query really had fewer than k candidates
    assert not np.isfinite(np.asarray(nb.distance[3, 3:])).any()


def test_knn_mask_and_other_weights():
    layout, query, qp, ex, ep = knn_data(seed=1)
    mask = np.random.default_rng(5).uniform(size=len(ex)) > 0.3
    abg = (0.5, 2.0, 0.3)
    nb = nearest(
        jnp.asarray(query), jnp.asarray(qp), jnp.asarray(ex), jnp.asarray(ep),
        jnp.asarray(layout.kin_weights(*abg)), 5, example_mask=jnp.asarray(mask),
    )
    for t, (idx, dist) in enumerate(eq13_reference(query, qp, ex, ep, layout.n_kin // 3, 5, abg, mask)):
        np.testing.assert_array_equal(np.asarray(nb.index[t, : len(idx)]), idx)
        np.testing.assert_allclose(np.asarray(nb.distance[t, : len(idx)]), dist, rtol=TOL, atol=TOL)


# ------------------------------------------------------------------------------------------------
# PCA
# ------------------------------------------------------------------------------------------------
def anisotropic(rng, n, spectrum):
    """Rows with covariance ``Q diag(spectrum^2) Q^T`` for a random rotation Q, offset mean."""
    d = len(spectrum)
    rot, _ = np.linalg.qr(rng.normal(size=(d, d)))
    return rng.normal(size=(n, d)) * spectrum @ rot.T + rng.normal(size=d) * 3.0


def pca_reference(x, energy, max_dim):
    mean = x.mean(0)
    _, s, vt = np.linalg.svd(x - mean, full_matrices=False)
    evals = s**2 / len(x)
    cum = np.cumsum(evals) / evals.sum()
    n_keep = min(int(np.argmax(cum >= energy)) + 1, max_dim)
    resid = evals[n_keep:].sum() / (x.shape[1] - n_keep)
    return mean, vt.T, evals, n_keep, resid, evals[:n_keep].sum() / evals.sum()


def assert_basis_up_to_sign(basis, ref, n):
    dots = np.abs(np.sum(basis[:, :n] * ref[:, :n], 0))
    np.testing.assert_allclose(dots, 1.0, atol=1e-9)


SPECTRUM = np.array([6.0, 4.0, 3.0, 1.5, 0.8, 0.4, 0.2, 0.1])


def test_pca_matches_svd_with_padding_rows():
    rng = np.random.default_rng(0)
    x = anisotropic(rng, 40, SPECTRUM)
    padded = np.concatenate([x, 1e3 * rng.normal(size=(10, x.shape[1]))])  # weight-0 rows
    weight = np.r_[np.ones(40), np.zeros(10)]
    m = fit_pca(jnp.asarray(padded), jnp.asarray(weight), 0.95, 6)
    mean, vecs, evals, n_keep, resid, energy = pca_reference(x, 0.95, 6)
    assert 2 <= n_keep < 6  # the 95 % rule, not the cap, decides here
    np.testing.assert_allclose(np.asarray(m.mean), mean, rtol=0, atol=TOL)
    np.testing.assert_allclose(np.asarray(m.variance), evals[:6], rtol=TOL)
    assert_basis_up_to_sign(np.asarray(m.basis), vecs, 6)
    np.testing.assert_array_equal(np.asarray(m.mask), np.arange(6) < n_keep)
    np.testing.assert_allclose(float(m.residual_variance), resid, rtol=TOL)
    np.testing.assert_allclose(float(m.energy), energy, rtol=TOL)
    assert float(m.energy) >= 0.95 and evals[: n_keep - 1].sum() / evals.sum() < 0.95


def test_pca_weights_are_row_multiplicities():
    rng = np.random.default_rng(1)
    x = anisotropic(rng, 30, SPECTRUM)
    counts = rng.integers(1, 4, 30)
    m = fit_pca(jnp.asarray(x), jnp.asarray(counts, float), 0.95, 8)
    mean, vecs, evals, n_keep, resid, _ = pca_reference(np.repeat(x, counts, 0), 0.95, 8)
    np.testing.assert_allclose(np.asarray(m.mean), mean, rtol=0, atol=TOL)
    np.testing.assert_allclose(np.asarray(m.variance), np.maximum(evals, pca_mod.MIN_RESIDUAL_VARIANCE), rtol=TOL)
    assert_basis_up_to_sign(np.asarray(m.basis), vecs, 8)
    assert int(m.mask.sum()) == n_keep
    np.testing.assert_allclose(float(m.residual_variance), resid, rtol=TOL)


def test_pca_cap_and_subspace_maps():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(200, 12))  # nearly isotropic: 95 % needs ~11 components, the cap is 4
    m = fit_pca(jnp.asarray(x), jnp.ones(200), 0.95, 4)
    _, _, evals, n_keep, resid, energy = pca_reference(x, 0.95, 4)
    assert n_keep == 4 and bool(m.mask.all())
    np.testing.assert_allclose(float(m.residual_variance), resid, rtol=TOL)  # mean of the 8 dropped
    np.testing.assert_allclose(float(m.energy), energy, rtol=TOL)
    assert float(m.energy) < 0.95
    # project / reconstruct (Eq. 18): exact inside the subspace, orthogonal projection outside
    c = rng.normal(size=4)
    z = np.asarray(m.mean) + np.asarray(m.basis) @ c
    np.testing.assert_allclose(np.asarray(pca_mod.project(m, jnp.asarray(z))), c, atol=TOL)
    off = z + 0.7 * np.linalg.svd(np.asarray(m.basis), full_matrices=True)[0][:, -1]  # a dropped direction
    np.testing.assert_allclose(np.asarray(pca_mod.reconstruct(m, pca_mod.project(m, jnp.asarray(off)))), z, atol=TOL)


def test_pca_dropped_components_are_masked_in_project():
    rng = np.random.default_rng(3)
    m = fit_pca(jnp.asarray(anisotropic(rng, 40, SPECTRUM)), jnp.ones(40), 0.95, 8)
    k = int(m.mask.sum())
    assert k < 8
    z = np.asarray(m.mean) + np.asarray(m.basis) @ np.ones(8)
    u = np.asarray(pca_mod.project(m, jnp.asarray(z)))
    np.testing.assert_allclose(u, np.where(np.arange(8) < k, 1.0, 0.0), atol=TOL)


@pytest.mark.parametrize("n_varying, d", [(20, 8), (5, 8)])
def test_pca_on_the_varying_columns_equals_the_full_decomposition(n_varying, d):
    """Constant features (left out of a database) add only zero eigenvalues: the PCA that skips
    them (the solver's ``columns``) keeps the same subspace, variances and residual variance."""
    from ddid_jax.prior.local import varying_columns

    rng = np.random.default_rng(7)
    x = np.full((60, 30), 0.0)
    cols = np.sort(rng.choice(30, n_varying, replace=False))
    x[:, cols] = rng.standard_normal((60, n_varying)) * np.linspace(3.0, 0.1, n_varying)
    x[:, [c for c in range(30) if c not in cols][:2]] = 0.7  # constant but not zero
    w = (rng.uniform(size=60) > 0.2).astype(float)
    np.testing.assert_array_equal(varying_columns(x), cols)
    fit = jax.jit(pca_mod.fit_pca, static_argnums=(2, 3))
    full = fit(jnp.asarray(x), jnp.asarray(w), 0.95, d)
    part = fit(jnp.asarray(x), jnp.asarray(w), 0.95, d, jnp.asarray(cols))
    keep = np.asarray(full.mask)
    np.testing.assert_array_equal(np.asarray(part.mask), keep)
    np.testing.assert_allclose(np.asarray(part.basis)[:, keep], np.asarray(full.basis)[:, keep], atol=1e-12)
    np.testing.assert_allclose(np.asarray(part.variance)[keep], np.asarray(full.variance)[keep], rtol=1e-12)
    for f in ("mean", "residual_variance", "energy"):
        np.testing.assert_allclose(np.asarray(getattr(part, f)), np.asarray(getattr(full, f)), rtol=1e-12, atol=1e-14)


def test_fit_pca_batch_equals_a_loop():
    rng = np.random.default_rng(4)
    xs = np.stack([anisotropic(rng, 30, SPECTRUM * s) for s in (1.0, 0.5, 2.0)])
    ws = (rng.uniform(size=(3, 30)) > 0.2).astype(float)
    batch = jax.jit(pca_mod.fit_pca_batch, static_argnums=(2, 3))(jnp.asarray(xs), jnp.asarray(ws), 0.95, 6)
    for i in range(3):
        one = fit_pca(jnp.asarray(xs[i]), jnp.asarray(ws[i]), 0.95, 6)
        for a, b in zip(jax.tree_util.tree_leaves(batch), jax.tree_util.tree_leaves(one)):
            np.testing.assert_allclose(np.asarray(a)[i], np.asarray(b), rtol=BATCH_TOL, atol=BATCH_TOL)


# ------------------------------------------------------------------------------------------------
# GMM
# ------------------------------------------------------------------------------------------------
def hand_gmm(seed=0, mask=(True, True, True, False)):
    """Two active components and an unused third on 3 kept of 4 directions, with covariances."""
    rng = np.random.default_rng(seed)
    mask = np.asarray(mask)
    d, kept = len(mask), np.flatnonzero(mask)
    covs, chol = [], np.tile(np.eye(d), (3, 1, 1))
    for c in range(3):
        a = rng.normal(size=(len(kept), len(kept)))
        cov = a @ a.T + 0.5 * np.eye(len(kept))
        covs.append(cov)
        chol[c][np.ix_(kept, kept)] = np.linalg.cholesky(cov)
    weights = np.array([0.7, 0.3, 0.0])
    means = rng.normal(size=(3, d)) * 2.0
    g = gmm_mod.GMM(
        log_weight=jnp.asarray(np.where(weights > 0, np.log(np.maximum(weights, 1e-300)), -np.inf)),
        mean=jnp.asarray(means), chol=jnp.asarray(chol), mask=jnp.asarray(mask),
    )
    return g, weights, means[:, kept], covs, kept


def test_gmm_log_density_is_the_mixture_density():
    g, w, means, covs, kept = hand_gmm()
    u = np.random.default_rng(1).normal(size=(6, 4)) * 3.0
    moved = u.copy()
    moved[:, 3] += 10.0  # a dropped direction adds nothing
    comp_fn = jax.jit(jax.vmap(lambda x: gmm_mod.component_logpdf(g, x)))
    dens_fn = jax.jit(jax.vmap(lambda x: gmm_mod.log_density(g, x)))
    comp = np.asarray(comp_fn(jnp.asarray(u)))
    ref_comp = np.stack([np.log(w[c]) + multivariate_normal(means[c], covs[c]).logpdf(u[:, kept]) for c in range(2)], 1)
    np.testing.assert_allclose(comp[:, :2], ref_comp, rtol=TOL)
    assert np.all(comp[:, 2] == -np.inf)
    ref = np.log(sum(w[c] * multivariate_normal(means[c], covs[c]).pdf(u[:, kept]) for c in range(2)))
    np.testing.assert_allclose(np.asarray(dens_fn(jnp.asarray(u))), ref, rtol=TOL)
    np.testing.assert_allclose(np.asarray(dens_fn(jnp.asarray(moved))), ref, rtol=TOL)


def test_majorizer_gradient_is_minus_grad_log_density():
    g, *_ = hand_gmm(seed=2)
    half_sq = lambda u: 0.5 * jnp.sum(gmm_mod.majorizer_residual(g, u) ** 2)  # noqa: E731
    grads = jax.jit(jax.vmap(lambda u: (jax.grad(half_sq)(u), -jax.grad(lambda x: gmm_mod.log_density(g, x))(u))))
    share = jax.jit(jax.vmap(lambda u: jax.nn.softmax(gmm_mod.component_logpdf(g, u)[:2])))
    means = np.asarray(g.mean)
    lam = np.array([0.0, 0.3, 0.5, 0.7, 1.0])[:, None]  # along the segment between the two active components
    u = jnp.asarray((1 - lam) * means[0] + lam * means[1] + 0.3 * np.random.default_rng(3).normal(size=(5, 4)))
    got, ref = grads(u)
    np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=1e-9, atol=1e-12)
    assert np.asarray(share(u)).min(1).max() > 0.05  # somewhere both components carry weight
    assert np.abs(np.asarray(got)).min(0)[:3].max() > 1e-3  # and the gradients are not trivially zero


def test_em_finds_two_separated_clusters():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(100, 3)) * [1.0, 0.5, 1.0] + [-6.0, 0.0, 0.0]
    b = rng.normal(size=(100, 3)) * [0.7, 1.0, 1.0] + [6.0, 1.0, 0.0]
    u = np.concatenate([a, b, 100.0 + rng.normal(size=(20, 3))])  # 20 padding rows, weight 0
    u[:, 2] = rng.normal(size=len(u)) * 50.0  # a dropped direction: garbage
    weight = np.r_[np.ones(200), np.zeros(20)]
    mask = np.array([True, True, False])
    g = fit_gmm(jnp.asarray(u), jnp.asarray(weight), jnp.asarray(mask), 3, gmm_mod.EM_ITERATIONS)
    assert int(g.n_components) == 2
    used = np.isfinite(np.asarray(g.log_weight))
    w = np.exp(np.asarray(g.log_weight)[used])
    np.testing.assert_allclose(w, [0.5, 0.5], atol=1e-3)
    means = np.asarray(g.mean)[used][np.argsort(np.asarray(g.mean)[used][:, 0])]
    np.testing.assert_allclose(means[:, :2], [a[:, :2].mean(0), b[:, :2].mean(0)], atol=1e-3)


def test_em_one_gaussian_is_the_sample_gaussian():
    rng = np.random.default_rng(1)
    cov = np.array([[2.0, 0.6, 0.0], [0.6, 1.0, -0.3], [0.0, -0.3, 0.5]])
    u = rng.multivariate_normal([1.0, -2.0, 0.5], cov, size=200)
    padded = np.concatenate([u, 100.0 + rng.normal(size=(20, 3))])  # 20 padding rows, weight 0
    weight = np.r_[np.ones(200), np.zeros(20)]
    g = fit_gmm(jnp.asarray(padded), jnp.asarray(weight), jnp.ones(3, bool), 3, gmm_mod.EM_ITERATIONS)
    assert int(g.n_components) == 1  # BIC: a second full-covariance Gaussian does not pay
    c = int(np.flatnonzero(np.isfinite(np.asarray(g.log_weight)))[0])
    sample_cov = np.cov(u.T, bias=True)
    reg = gmm_mod.REG * np.trace(sample_cov) / 3
    np.testing.assert_allclose(np.asarray(g.mean[c]), u.mean(0), atol=TOL)
    chol = np.asarray(g.chol[c])
    np.testing.assert_allclose(chol @ chol.T, sample_cov + reg * np.eye(3), atol=1e-9)


def test_bic_parameter_count():
    """Free parameters of a full-covariance mixture: (C - 1) weights, C means, C covariances."""
    assert float(gmm_mod.n_parameters(1, 3.0)) == 9.0  # 3 means + 6 covariance entries
    assert float(gmm_mod.n_parameters(2, 3.0)) == 19.0


# ------------------------------------------------------------------------------------------------
# Per-frame models (vmap equals a loop) and the global variant
# ------------------------------------------------------------------------------------------------
CFG = local.PriorConfig(k=12, max_dim=4, max_components=2, em_iterations=10)


def local_data(seed=0):
    rng = np.random.default_rng(seed)
    n, dk, dd = 90, 6, 4
    db_kin = rng.normal(size=(n, dk))
    db_z = np.concatenate([db_kin, db_kin[:, :dd] @ rng.normal(size=(dd, dd)) + 0.1 * rng.normal(size=(n, dd))], -1)
    db_prim = np.r_[np.full(45, 1), np.full(45, 2)]
    query = rng.normal(size=(4, dk))
    query_prim = np.array([1, 2, 1, 2])
    weights = np.r_[np.ones(2), np.full(2, 0.1), np.full(2, 0.01)]
    return query, query_prim, db_kin, db_z, db_prim, weights


def test_local_models_equal_a_loop_over_frames():
    query, qp, db_kin, db_z, db_prim, weights = local_data()
    args = [jnp.asarray(x) for x in (query, qp, db_kin, db_z, db_prim, weights)]
    models = local.local_models(*args, CFG)
    for t, (idx, _) in enumerate(eq13_reference(query, qp, db_kin, db_prim, 2, CFG.k, (1.0, 0.1, 0.01))):
        assert int(models.nearest[t]) == idx[0]
        z = jnp.asarray(db_z[idx])
        p = fit_pca(z, jnp.ones(CFG.k), CFG.energy, CFG.max_dim)
        u = jax.vmap(lambda x: pca_mod.project(p, x))(z)
        g = fit_gmm(u, jnp.ones(CFG.k), p.mask, CFG.max_components, CFG.em_iterations)
        for got, ref in zip(jax.tree_util.tree_leaves((models.pca, models.gmm)), jax.tree_util.tree_leaves((p, g))):
            np.testing.assert_allclose(np.asarray(got)[t], np.asarray(ref), rtol=BATCH_TOL, atol=BATCH_TOL)
        # and the PCA is the SVD of those 12 neighbours
        mean, vecs, evals, n_keep, _, _ = pca_reference(db_z[idx], CFG.energy, CFG.max_dim)
        np.testing.assert_allclose(np.asarray(models.pca.mean[t]), mean, atol=TOL)
        assert int(models.pca.mask[t].sum()) == n_keep


@pytest.mark.parametrize("source", ["arrays", "hdf5"])
def test_blocked_knn_equals_the_full_search(tmp_path, source):
    """``nearest_blocked`` over blocks (a ragged last one; an HDF5 file read a block at a time)
    gives the full search's indices in its order, ties across blocks included (a duplicated row
    in a later block comes after its twin), and its distances to rounding."""
    import h5py

    rng = np.random.default_rng(3)
    n, d, nq, k = 2500, 9, 12, 30
    ex = rng.normal(size=(n, d))
    prim = rng.integers(0, 3, n)
    ex[2100], prim[2100] = ex[40], prim[40]  # a tie across blocks
    query = rng.normal(size=(nq, d))
    qprim = rng.integers(0, 3, nq)
    query[0], qprim[0] = ex[40], prim[40]
    w = rng.uniform(0.05, 1.0, d)
    ref = knn.nearest(*map(jnp.asarray, (query, qprim, ex, prim, w)), k=k, fast=False)
    if source == "hdf5":
        with h5py.File(tmp_path / "db.h5", "w") as f:
            f["kin"], f["primitive"] = ex, prim
        f = h5py.File(tmp_path / "db.h5", "r")
        blocks = knn.array_blocks(f["kin"], f["primitive"], 512)
    else:
        blocks = knn.array_blocks(ex, prim, 512)
    got = knn.nearest_blocked(query, qprim, blocks, w, k=k, block_rows=512)
    np.testing.assert_array_equal(np.asarray(got.index), np.asarray(ref.index))
    np.testing.assert_allclose(np.asarray(got.distance), np.asarray(ref.distance), rtol=1e-12, atol=1e-12)
    assert list(np.asarray(got.index)[0, :2]) == [40, 2100]
    with pytest.raises(ValueError, match="larger than block_rows"):
        knn.nearest_blocked(query, qprim, knn.array_blocks(ex, prim, 600), w, k=k, block_rows=512)


def test_primitive_sorted_search_and_h5_rows(tmp_path):
    """On a database sorted by primitive, ``nearest_sorted`` (each primitive's queries scan its
    rows only, in blocks, from HDF5) equals the full search, a query of a primitive with fewer
    examples than k gets them all then invalid columns, and ``h5_rows`` reads the same rows by a
    memory map (contiguous dataset) and by h5py (chunked); unsorted rows are an error."""
    import h5py

    rng = np.random.default_rng(5)
    n, d, k = 1500, 7, 25
    prim = np.sort(np.r_[rng.integers(0, 3, n - 10), np.full(10, 3)])
    ex = rng.normal(size=(n, d))
    query = rng.normal(size=(20, d))
    qprim = np.r_[rng.integers(0, 3, 19), 3]
    w = rng.uniform(0.05, 1.0, d)
    with h5py.File(tmp_path / "db.h5", "w") as f:
        f["kin"], f["primitive"] = ex, prim
        f.create_dataset("z_chunked", data=ex, chunks=(100, d))
    with h5py.File(tmp_path / "db.h5", "r") as f:
        ranges = knn.primitive_ranges(f["primitive"][:])
        got = knn.nearest_sorted(query, qprim, f["kin"], ranges, w, k=k, block_rows=256)
        idx = np.array([3, 17, 400, 1499])
        np.testing.assert_array_equal(knn.h5_rows(f["kin"])(idx), ex[idx])
        np.testing.assert_array_equal(knn.h5_rows(f["z_chunked"])(idx), ex[idx])
    ref = knn.nearest(*map(jnp.asarray, (query, qprim, ex, prim, w)), k=k, fast=False)
    ok = np.asarray(ref.valid)
    np.testing.assert_array_equal(np.asarray(got.valid), ok)
    np.testing.assert_array_equal(np.asarray(got.index)[ok], np.asarray(ref.index)[ok])
    assert int(np.asarray(got.valid)[-1].sum()) == 10
    with pytest.raises(ValueError, match="not sorted"):
        knn.primitive_ranges(np.array([0, 2, 1]))


def test_blocked_local_models_equal_local_models():
    query, qp, db_kin, db_z, db_prim, weights = local_data(2)
    cfg = dataclasses.replace(CFG, fast_knn=False)
    ref = local.local_models(*[jnp.asarray(x) for x in (query, qp, db_kin, db_z, db_prim, weights)], cfg)
    got = local.local_models_blocked(query, qp, knn.array_blocks(db_kin, db_prim, 32), lambda i: db_z[i], weights, cfg,
                                     block_rows=32)
    np.testing.assert_array_equal(np.asarray(got.nearest), np.asarray(ref.nearest))
    for a, b in zip(jax.tree_util.tree_leaves((got.pca, got.gmm)), jax.tree_util.tree_leaves((ref.pca, ref.gmm))):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=BATCH_TOL, atol=BATCH_TOL)


def test_global_models_one_per_primitive():
    query, qp, db_kin, db_z, db_prim, weights = local_data(1)
    models = local.global_models(*[jnp.asarray(x) for x in (query, qp, db_kin, db_z, db_prim, weights)], CFG)
    for t, p in enumerate(qp):
        rows = db_z[db_prim == p]
        mean, vecs, evals, n_keep, resid, _ = pca_reference(rows, CFG.energy, CFG.max_dim)
        np.testing.assert_allclose(np.asarray(models.pca.mean[t]), mean, atol=TOL)
        np.testing.assert_allclose(np.asarray(models.pca.variance[t]), evals[: CFG.max_dim], rtol=TOL)
        assert_basis_up_to_sign(np.asarray(models.pca.basis[t]), vecs, CFG.max_dim)
        np.testing.assert_allclose(float(models.pca.residual_variance[t]), resid, rtol=TOL)
        idx, _ = eq13_reference(query[t : t + 1], qp[t : t + 1], db_kin, db_prim, 2, 1, (1.0, 0.1, 0.01))[0]
        assert int(models.nearest[t]) == idx[0]


def tiny_prior(counts: dict[str, int]) -> PriorData:
    prim = np.concatenate([np.full(n, PRIMITIVES.index(p)) for p, n in counts.items()])
    layout = ft.FeatureLayout(joints=ft.REQUIRED_JOINTS)
    n = len(prim)
    return PriorData(
        layout=layout, kin=np.zeros((n, layout.n_kin)), dyn=np.zeros((n, layout.n_dyn)), primitive=prim,
        trial=("t",) * n, mean=np.zeros(layout.n_kin + layout.n_dyn), std=np.ones(layout.n_kin + layout.n_dyn),
    )


def test_check_primitives_names_the_missing_primitive():
    data = tiny_prior({"right": 30, "left": 5, "double": 25})
    assert data.counts() == {"flight": 0, "right": 30, "left": 5, "double": 25}
    local.check_primitives(data, np.array([1, 1, 3, 3, 1]))  # enough examples: no error
    with pytest.raises(InputError, match=r"'left' \(frames 2\.\.4, 2 frames\) has 5 examples .*need >= 20"):
        local.check_primitives(data, np.array([1, 1, 2, 3, 2]))
    with pytest.raises(InputError, match=r"'flight' \(frames 0\.\.0, 1 frames\) has 0 examples"):
        local.check_primitives(data, np.array([0, 1]))


# ------------------------------------------------------------------------------------------------
# Features on real models: shared layouts, Eq. 14-17, the database selection
# ------------------------------------------------------------------------------------------------
def renamed(spec, names: dict[str, str]):
    """A model spec whose coordinates ``names`` are called something else (another convention)."""
    ax = lambda a: dataclasses.replace(a, coordinate=names.get(a.coordinate, a.coordinate))  # noqa: E731
    bodies = tuple(
        dataclasses.replace(b, translations=tuple(map(ax, b.translations)), rotations=tuple(map(ax, b.rotations)))
        for b in spec.bodies
    )
    coords = tuple(dataclasses.replace(c, name=names.get(c.name, c.name)) for c in spec.coordinates)
    return dataclasses.replace(spec, name=spec.name + "_renamed", bodies=bodies, coordinates=coords)


@pytest.fixture(scope="module")
def skeleton():
    from ddid_jax.model.skeleton import skeleton44

    return skeleton44(1.75, 70.0)


ARM_COORDS = tuple(
    f"{j}_{s}"
    for s in "rl"
    for j in ("arm_flex", "arm_add", "arm_rot", "elbow_flex", "pro_sup", "wrist_flex", "wrist_dev")
)


def test_shared_layout_intersection_and_too_few(skeleton):
    from ddid_jax.model.build import build_model
    from ddid_jax.model.skeleton import skeleton44_spec

    own = ft.shared_layout([skeleton]).joints
    assert own == tuple(skeleton.coordinate_names[i] for i in skeleton.actuated_index)
    no_arms = build_model(renamed(skeleton44_spec(), {n: "other_" + n for n in ARM_COORDS}))
    joint = ft.shared_layout([skeleton, no_arms]).joints
    assert joint == tuple(n for n in own if n not in ARM_COORDS)  # first model's order, arms gone
    assert ft.shared_layout([no_arms, skeleton]).joints == joint
    no_knee = build_model(renamed(skeleton44_spec(), {"knee_angle_l": "knee_l"}))
    with pytest.raises(InputError, match=r"share too few coordinates .*missing \['knee_angle_l'\]"):
        ft.shared_layout([skeleton, no_arms, no_knee])


def _walk(model, seconds=0.3, fps=100.0):
    from ddid_jax.demo import synthesize_walk

    _, q = synthesize_walk(model, duration_s=seconds, fps=fps)
    qd = np.gradient(q, 1 / fps, axis=0)
    return q, qd, np.gradient(qd, 1 / fps, axis=0)


def test_root_features_ignore_where_the_walk_is(skeleton):
    q, qd, qdd = _walk(skeleton)
    scales = ft.body_scales(skeleton, 1.75)
    assert scales.height == 1.75 and 0.7 < scales.leg_length < 1.1
    a = ft.trial_features(skeleton, q, qd, qdd, 100.0, scales)
    moved = q.copy()
    moved[:, skeleton.coordinate_names.index("pelvis_tx")] += 3.0
    moved[:, skeleton.coordinate_names.index("pelvis_tz")] -= 1.5
    b = ft.trial_features(skeleton, moved, qd, qdd, 100.0, scales)
    np.testing.assert_allclose(b.root, a.root, atol=1e-9)
    # the horizontal displacement per frame is the walking speed (1.2 m/s) times dt
    fwd = a.root[1:-1, 0, 4]
    assert np.all(np.abs(fwd / 0.01 - 1.2) < 0.15), fwd / 0.01


def contact_features_reference(chi, heading, hip, s):
    """Eq. 15-17 in the heading frame (forward = (c, 0, -s), lateral = (s, 0, c))."""
    c, sn = heading[:, 0], heading[:, 1]
    fwd = np.stack([c, np.zeros_like(c), -sn], -1)[:, None, :]
    lat = np.stack([sn, np.zeros_like(c), c], -1)[:, None, :]
    f = chi[..., 0:3]
    force = np.stack([(f * fwd).sum(-1), f[..., 1], (f * lat).sum(-1)], -1) / (s.gravity * s.mass)
    rel = np.stack([chi[..., 3] - hip[..., 0], np.zeros(chi.shape[:2]), chi[..., 4] - hip[..., 2]], -1)
    loaded = (np.abs(f[..., 1]) > 0)[..., None]
    cop = np.stack([(rel * fwd).sum(-1), (rel * lat).sum(-1)], -1) / s.leg_length * loaded
    tz = chi[..., 5:6] / (s.gravity * s.height * s.mass)
    return np.concatenate([force, cop, tz], -1).reshape(len(chi), -1)


def trial(model, name, subject, seed):
    q, qd, qdd = _walk(model)
    rng = np.random.default_rng(seed)
    n = len(q)
    contact = np.zeros((n, 2), bool)
    contact[: 2 * n // 3, 0] = True
    contact[n // 2 :, 1] = True
    chi = rng.normal(size=(n, 2, 6)) * [50, 300, 50, 0.1, 0.1, 3] + [0, 400, 0, 0.5, 0.1, 0]
    chi = chi * contact[..., None]
    scales = ft.body_scales(model, 1.75)
    usable = rng.uniform(size=n) > 0.2
    return TrialRows(
        name=name, subject=subject, category="walk", coordinate_names=tuple(model.coordinate_names),
        actuated_names=tuple(model.coordinate_names[i] for i in model.actuated_index),
        features=ft.trial_features(model, q, qd, qdd, 100.0, scales), q=q, qd=qd, qdd=qdd,
        tau=rng.normal(size=q.shape) * 30.0, chi=chi, contact=contact, usable=usable,
    )


def test_select_rows_features_and_exclusion(skeleton):
    rows = (trial(skeleton, "w1", "s1", 0), trial(skeleton, "w2", "s2", 1))
    db = PriorDatabase(trials=rows, models={"s1": skeleton, "s2": skeleton})
    layout = ft.FeatureLayout(joints=ft.REQUIRED_JOINTS + ("lumbar_extension",))
    data = db.select(layout, keep=lambda r: r.subject != "s2")
    r = rows[0]
    u = r.usable
    s = r.features.scales
    assert data.trial == ("w1",) * int(u.sum()) and data.n_rows == int(u.sum())
    np.testing.assert_array_equal(data.kin, ft.kinematic_features(r.features, layout, r.q, r.qd, r.qdd)[u])
    idx = [r.coordinate_names.index(n) for n in layout.joints]
    tau_ref = r.tau[u][:, idx] / (s.gravity * s.height * s.mass)  # Eq. 14
    np.testing.assert_allclose(data.dyn[:, : len(idx)], tau_ref, rtol=TOL)
    g = r.features.geometry
    chi_ref = contact_features_reference(r.chi[u], g.heading[u], g.hip[u], s)
    np.testing.assert_allclose(data.dyn[:, len(idx) :], chi_ref, rtol=TOL, atol=TOL)
    np.testing.assert_array_equal(data.primitive, r.contact[u, 0] + 2 * r.contact[u, 1])
    z = data.standardized()
    np.testing.assert_allclose(z.mean(0), 0.0, atol=1e-9)
    # features the database varies are unit-scaled; those it varies less than their physical
    # floor are left out (0 for every row), never amplified
    active = data.active
    np.testing.assert_allclose(z.std(0)[active], 1.0, rtol=1e-9)
    assert (z[:, ~active] == 0.0).all()
    raw = np.concatenate([data.kin, data.dyn], -1).std(0)
    joint_kinds = db.joint_kinds(layout)
    np.testing.assert_array_equal(active, raw >= ft.feature_floors(layout, joint_kinds))
    assert len(data.feature_names) == z.shape[1] and set(data.left_out) == {
        n for n, a in zip(data.feature_names, active) if not a}
    assert db.select(layout).n_rows == int(rows[0].usable.sum() + rows[1].usable.sum())
    with pytest.raises(InputError, match="no database frames left"):
        db.select(layout, keep=lambda r: False)
    with pytest.raises(InputError, match="'w3' is not in the prior database"):
        db.trial("w3")


def test_fast_neighbour_search_compiles_to_xlas_top_k():
    """The float32 pre-selection of knn.smallest is XLA's TopK on the CPU, not a full sort of
    every row (which reading only the k-th value by a slice of the last column used to cause:
    0.19 s instead of 0.06 s per 200 queries against 5,152 examples)."""
    from ddid_jax.prior import knn

    if jax.default_backend() != "cpu":
        pytest.skip("the TopK rewrite checked here is XLA's CPU backend's")
    d = jax.ShapeDtypeStruct((8, 2000), jnp.float64)
    hlo = jax.jit(knn.smallest, static_argnums=1).lower(d, 100).compile().as_text()
    sorts = [line for line in hlo.splitlines() if " sort(" in line and "f32[8,2000]" in line]
    assert "topk" in hlo.lower() and not sorts, sorts[:1]


@pytest.mark.parametrize("case", ["distinct", "ties", "few_finite", "fewer_than_k"])
def test_fast_neighbour_search_is_exactly_top_k_or_says_so(case):
    """knn.smallest: where it flags a row exact, values, indices and the order of ties are
    lax.top_k's; ties across its float32 cut and rows with fewer finite values than k are
    flagged, and nearest(fast=True) with the fallback is nearest(fast=False)."""
    from ddid_jax.prior import knn

    rng = np.random.default_rng(3)
    d = rng.uniform(size=(30, 500))
    if case == "ties":
        d = np.round(d * 2) / 2  # ~125 zeros a row: the k-th and the last candidate tie
    elif case == "few_finite":
        d[:, 60:] = np.inf  # fewer finite values than the candidates, more than k
    elif case == "fewer_than_k":
        d[:, 30:] = np.inf
    d = jnp.asarray(d)
    k = 40
    neg, idx, exact = jax.jit(knn.smallest, static_argnums=1)(d, k)
    ref_neg, ref_idx = jax.jit(jax.lax.top_k, static_argnums=1)(-d, k)
    exact = np.asarray(exact)
    if case in ("distinct", "few_finite"):
        assert exact.all()
    if case == "ties":
        assert not exact.all()
    np.testing.assert_array_equal(np.asarray(idx)[exact], np.asarray(ref_idx)[exact])
    np.testing.assert_array_equal(np.asarray(neg)[exact], np.asarray(ref_neg)[exact])
