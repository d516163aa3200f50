"""The MAP solver (ddid_jax.solver): banded normal equations, gradients of the objective, and
recovery of a known contact on a synthetic clip of the 44-DOF skeleton.

References: dense ``jax.jacfwd`` Jacobians and ``numpy.linalg.solve`` for the banded solver,
optimistix's dense Levenberg-Marquardt for the banded one, central differences
(``jax.test_util.check_grads``) for the gradients, and MuJoCo's C engine (``mj_inverse``,
``mj_jac``, ``mj_fullM``) for the synthetic ground truth, independently of the MJX code that the
solver precomputes per clip.
"""

from __future__ import annotations

import dataclasses
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import mujoco
import numpy as np
import optimistix as optx
import pytest
from jax.flatten_util import ravel_pytree
from jax.test_util import check_grads

from ddid_jax.contact import friction_basis
from ddid_jax.errors import InputError
from ddid_jax.prior import features as ft
from ddid_jax.prior import gmm as gmm_mod
from ddid_jax.prior import pca as pca_mod
from ddid_jax.prior.database import PriorData
from ddid_jax.prior.local import PriorConfig
from ddid_jax.solver import solve as solve_mod
from ddid_jax.solver import terms
from ddid_jax.solver.banded import BandedLeastSquares, banded_cholesky_solve, normal_blocks, schur_banded_solve
from ddid_jax.solver.terms import Clip, Frame, FrameUnknowns, SolverConfig

#: Banded against dense linear algebra on O(1) entries (float64; measured ~1e-14).
LINALG_TOL = 1e-10
#: Banded against dense Levenberg-Marquardt, same start and tolerances (measured ~1e-12).
LM_TOL = 1e-8


# ------------------------------------------------------------------------------------------------
# The banded solver
# ------------------------------------------------------------------------------------------------
def banded_problem(n_frames: int, n: int, bandwidth: int, seed: int = 0):
    """Residuals ``(per-frame, window bandwidth+1)`` of a ``(T, n)`` unknown, and a start."""
    rng = np.random.default_rng(seed)
    a = jnp.asarray(rng.normal(size=(n_frames, 4, n)))
    c = jnp.asarray(rng.normal(size=(3, n)))
    stencil = {1: [1.0, -1.0], 2: [1.0, -2.0, 1.0], 3: [1.0, -3.0, 3.0, -1.0]}[bandwidth]
    length = n_frames - bandwidth

    def res(y, args):
        del args
        per = jnp.einsum("tri,ti->tr", a, y) + jnp.sin(y[:, :1])
        diff = sum(s * y[k : k + length] for k, s in enumerate(stencil))
        return per, diff @ c.T

    return res, jnp.asarray(rng.normal(size=(n_frames, n)))


def dense_normal(res, y):
    flat = lambda x: jnp.concatenate([leaf.ravel() for leaf in res(x, None)])  # noqa: E731
    jac = jax.jacfwd(flat)(y).reshape(-1, y.size)
    return jac.T @ jac, jac.T @ flat(y)


@functools.lru_cache(maxsize=None)
def banded_case(n_frames: int, n: int, bandwidth: int):
    """Banded and dense normal equations of :func:`banded_problem` at its start (numpy)."""
    res, y0 = banded_problem(n_frames, n, bandwidth)

    @jax.jit
    def both(y):
        op = lx.JacobianLinearOperator(res, y, None)
        return normal_blocks(op, res(y, None), n_frames, bandwidth), dense_normal(res, y)

    (blocks, rhs), (dense_n, dense_rhs) = both(y0)
    return tuple(np.asarray(x) for x in (blocks, rhs, dense_n, dense_rhs))


def banded_to_dense(blocks: np.ndarray) -> np.ndarray:
    n_frames, period, n, _ = blocks.shape
    out = np.zeros((n_frames * n, n_frames * n))
    for t in range(n_frames):
        for d in range(period):
            if t + d < n_frames:
                out[t * n : (t + 1) * n, (t + d) * n : (t + d + 1) * n] = blocks[t, d]
                out[(t + d) * n : (t + d + 1) * n, t * n : (t + 1) * n] = blocks[t, d].T
    return out


BANDED_CASES = [(7, 3, 2), (6, 2, 1), (8, 2, 3)]


@pytest.mark.parametrize("n_frames,n,bandwidth", BANDED_CASES)
def test_normal_blocks_equal_dense_jacobian(n_frames, n, bandwidth):
    blocks, rhs, dense_n, dense_rhs = banded_case(n_frames, n, bandwidth)
    np.testing.assert_allclose(banded_to_dense(blocks), dense_n, rtol=0, atol=LINALG_TOL)
    np.testing.assert_allclose(rhs.ravel(), dense_rhs, rtol=0, atol=LINALG_TOL)


@pytest.mark.parametrize("n_frames,n,bandwidth", BANDED_CASES)
def test_banded_cholesky_equals_dense_solve(n_frames, n, bandwidth):
    blocks, rhs, dense_n, dense_rhs = banded_case(n_frames, n, bandwidth)
    damping = 0.1
    blocks = blocks.copy()
    blocks[:, 0] += damping * np.eye(n)
    # entries past the end of the band (t + d >= T) are documented as ignored: fill them with junk
    rng = np.random.default_rng(1)
    for t in range(n_frames):
        for d in range(bandwidth + 1):
            if t + d >= n_frames:
                blocks[t, d] = 1e3 * rng.normal(size=(n, n))
    x = np.asarray(jax.jit(banded_cholesky_solve)(jnp.asarray(blocks), jnp.asarray(rhs)))
    ref = np.linalg.solve(dense_n + damping * np.eye(n_frames * n), dense_rhs)
    np.testing.assert_allclose(x.ravel(), ref, rtol=0, atol=LINALG_TOL * max(1.0, np.abs(ref).max()))


def schur_blocks(n_frames: int, n: int, nb: int, bandwidth: int, rng) -> np.ndarray:
    """A random SPD block-banded matrix whose columns past ``nb`` couple no frames."""
    blocks = np.zeros((n_frames, bandwidth + 1, n, n))
    for t in range(n_frames):
        for d in range(bandwidth + 1):
            if t + d < n_frames:
                m = rng.normal(size=(n, n))
                if d == 0:
                    blocks[t, 0] = m @ m.T + n * np.eye(n)
                else:
                    blocks[t, d, :nb, :nb] = 0.3 * m[:nb, :nb]  # local columns couple no frames
    return blocks


@pytest.mark.parametrize("n_frames,n,nb,bandwidth", [(7, 5, 2, 2), (6, 4, 1, 1), (5, 3, 3, 2)])
def test_schur_banded_solve_equals_dense_solve(n_frames, n, nb, bandwidth):
    """Frame-local columns (past nb) eliminated first: the same solution as the dense solve."""
    rng = np.random.default_rng(n_frames + n + nb)
    blocks = schur_blocks(n_frames, n, nb, bandwidth, rng)
    dense = banded_to_dense(blocks)
    rhs = rng.normal(size=(n_frames, n))
    x = np.asarray(jax.jit(schur_banded_solve, static_argnums=2)(jnp.asarray(blocks), jnp.asarray(rhs), nb))
    ref = np.linalg.solve(dense, rhs.ravel())
    np.testing.assert_allclose(x.ravel(), ref, rtol=0, atol=LINALG_TOL * max(1.0, np.abs(ref).max()))


def test_banded_lm_equals_dense_lm():
    n_frames = 7
    res, y0 = banded_problem(n_frames, 3, 2)
    banded = optx.LevenbergMarquardt(1e-10, 1e-10, linear_solver=BandedLeastSquares(n_frames, 2))
    dense = optx.LevenbergMarquardt(1e-10, 1e-10)
    solve = eqx.filter_jit(lambda solver, y: optx.least_squares(res, solver, y, max_steps=100))
    sol_b, sol_d = solve(banded, y0), solve(dense, y0)
    assert sol_b.result == optx.RESULTS.successful
    np.testing.assert_allclose(np.asarray(sol_b.value), np.asarray(sol_d.value), rtol=0, atol=LM_TOL)
    # and it moved: the start is far from the answer
    assert float(jnp.abs(sol_b.value - y0).max()) > 0.1


def test_normal_blocks_with_frame_local_columns():
    """``banded_columns``: the trailing unknowns reach per-frame residuals only and are probed on
    all frames at once; the blocks still equal the dense normal equations."""
    n_frames, n, nb = 7, 4, 2
    rng = np.random.default_rng(5)
    a = jnp.asarray(rng.normal(size=(n_frames, 5, n)))
    c = jnp.asarray(rng.normal(size=(3, nb)))

    def res(y, args):
        del args
        per = jnp.einsum("tri,ti->tr", a, y) + jnp.sin(y[:, :1]) * y[:, -1:]
        diff = y[2:, :nb] - 2.0 * y[1:-1, :nb] + y[:-2, :nb]
        return per, jnp.cos(diff) @ c.T

    y0 = jnp.asarray(rng.normal(size=(n_frames, n)))

    @jax.jit
    def both(y):
        op = lx.JacobianLinearOperator(res, y, None)
        return normal_blocks(op, res(y, None), n_frames, 2, banded_columns=nb), dense_normal(res, y)

    (blocks, rhs), (dense_n, dense_rhs) = both(y0)
    np.testing.assert_allclose(banded_to_dense(np.asarray(blocks)), np.asarray(dense_n), rtol=0, atol=LINALG_TOL)
    np.testing.assert_allclose(np.asarray(rhs).ravel(), np.asarray(dense_rhs), rtol=0, atol=LINALG_TOL)
    with pytest.raises(ValueError, match="banded_columns must be in 0..4"):
        jax.eval_shape(lambda: normal_blocks(lx.JacobianLinearOperator(res, y0, None), res(y0, None), n_frames, 2, 5))


def test_normal_blocks_with_diagonal_leaves():
    """``diagonal_leaves``: leaves that scale each unknown by itself (LM's damping rows, an
    anchor) are read from one probe, and the blocks still equal the dense normal equations;
    a leaf of the wrong shape is refused."""
    n_frames, n = 7, 3
    res0, y0 = banded_problem(n_frames, n, 2)
    scale = jnp.asarray(np.random.default_rng(9).uniform(0.5, 2.0, (n_frames, n)))

    def res(y, args):
        per, diff = res0(y, args)
        return per, diff, scale * (y - 0.3), 0.7 * y

    @jax.jit
    def both(y):
        op = lx.JacobianLinearOperator(res, y, None)
        return normal_blocks(op, res(y, None), n_frames, 2, diagonal_leaves=(-2, -1)), dense_normal(res, y)

    (blocks, rhs), (dense_n, dense_rhs) = both(y0)
    np.testing.assert_allclose(banded_to_dense(np.asarray(blocks)), np.asarray(dense_n), rtol=0, atol=LINALG_TOL)
    np.testing.assert_allclose(np.asarray(rhs).ravel(), np.asarray(dense_rhs), rtol=0, atol=LINALG_TOL)
    op = lx.JacobianLinearOperator(res0, y0, None)
    with pytest.raises(ValueError, match="diagonal leaf 0 must have shape"):
        jax.eval_shape(lambda: normal_blocks(op, res0(y0, None), n_frames, 2, diagonal_leaves=(0,)))


def test_normal_blocks_with_fixed_leaves():
    """``fixed_leaves``: a leaf whose Jacobian is constant (linear, here a difference stencil
    across three frames) enters through its blocks computed once, and ``J^T r`` through the
    transposed operator; blocks and right-hand side still equal the dense normal equations,
    and missing blocks are refused."""
    n_frames, n = 7, 3
    res0, y0 = banded_problem(n_frames, n, 2)
    c = jnp.asarray(np.random.default_rng(4).normal(size=(5, n)))

    def stencil(y):
        return (y[2:] - 2.0 * y[1:-1] + 0.5 * y[:-2]) @ c.T + 0.1

    def res(y, args):
        per, diff = res0(y, args)
        return per, stencil(y), diff

    fixed = jax.jit(lambda y: normal_blocks(lx.JacobianLinearOperator(lambda x, a: (stencil(x),), y, None),
                                            (stencil(y),), n_frames, 2)[0])(y0 + 1.0)

    @jax.jit
    def both(y, fixed):
        op = lx.JacobianLinearOperator(res, y, None)
        return normal_blocks(op, res(y, None), n_frames, 2, fixed_leaves=(1,), fixed_blocks=fixed), dense_normal(res, y)

    (blocks, rhs), (dense_n, dense_rhs) = both(y0, fixed)
    np.testing.assert_allclose(banded_to_dense(np.asarray(blocks)), np.asarray(dense_n), rtol=0, atol=LINALG_TOL)
    np.testing.assert_allclose(np.asarray(rhs).ravel(), np.asarray(dense_rhs), rtol=0, atol=LINALG_TOL)
    op = lx.JacobianLinearOperator(res, y0, None)
    with pytest.raises(ValueError, match="fixed_leaves need fixed_blocks"):
        jax.eval_shape(lambda: normal_blocks(op, res(y0, None), n_frames, 2, fixed_leaves=(1,)))


def test_banded_rejects_what_it_cannot_solve():
    res, y0 = banded_problem(7, 3, 2)
    op = lx.JacobianLinearOperator(res, y0, None)
    with pytest.raises(ValueError, match="window 3 > bandwidth"):
        jax.eval_shape(lambda: normal_blocks(op, res(y0, None), 7, 1))
    with pytest.raises(ValueError, match=r"needs a \(5, n\) unknown"):
        BandedLeastSquares(5, 2).init(op, {})


# ------------------------------------------------------------------------------------------------
# Gradients of the objective (a hand-made frame of the right shapes)
# ------------------------------------------------------------------------------------------------
NC, NA, M_PTS, D_KIN, TAU_FEATURES, D_SUB = 9, 5, 3, 6, (0, 2, 4), 4
# jitted once: every check below differentiates these with frames of one shape
frame_residuals = eqx.filter_jit(terms.frame_residuals)
stage2_fn = eqx.filter_jit(solve_mod._stage2_fn)


@functools.lru_cache(maxsize=None)
def small_clip(seed: int = 0) -> Clip:
    rng = np.random.default_rng(seed)
    d_dyn = len(TAU_FEATURES) + 2 * ft.N_CONTACT
    mass, height, leg, g = 70.0, 1.75, 0.93, 9.81
    return Clip(
        row_scale=jnp.asarray(np.r_[[mass * g * height] * 3, [mass * g] * 3, [mass * g * height] * (NC - 6)]),
        actuated=jnp.arange(NC - NA, NC),
        unactuated=jnp.arange(NC - NA),
        tau_features=jnp.asarray(TAU_FEATURES),
        cop_height=jnp.asarray([0.01, 0.02]),
        scales=ft.BodyScales(*(jnp.asarray(v) for v in (mass, height, leg, g))),
        basis=friction_basis(0.8),
        dyn_mean=jnp.asarray(0.1 * rng.normal(size=d_dyn)),
        dyn_std=jnp.asarray(rng.uniform(0.5, 2.0, d_dyn)),
        weight_scale=jnp.asarray(mass * g / (4 * M_PTS)),
    )


@functools.lru_cache(maxsize=None)
def small_frame(seed: int, contact=(1.0, 0.0), components: int = 1) -> Frame:
    """One frame with a PCA fitted to random data and a hand-made GMM of ``components``."""
    rng = np.random.default_rng(100 + seed)
    d_all = D_KIN + len(TAU_FEATURES) + 2 * ft.N_CONTACT
    x = rng.normal(size=(40, d_all)) * np.geomspace(3.0, 0.1, d_all)
    pca = jax.jit(pca_mod.fit_pca, static_argnums=(2, 3))(jnp.asarray(x), jnp.ones(40), 0.95, D_SUB)
    mask = np.asarray(pca.mask)
    chol = np.tile(np.eye(D_SUB), (2, 1, 1))
    keep = np.outer(mask, mask)
    for c in range(2):
        lower = np.tril(0.3 * rng.normal(size=(D_SUB, D_SUB)), -1) + np.diag(rng.uniform(0.5, 2.0, D_SUB))
        chol[c] = np.where(keep, lower, chol[c])
    log_weight = np.log([0.6, 0.4]) if components == 2 else np.array([0.0, -np.inf])
    gmm = gmm_mod.GMM(jnp.asarray(log_weight), jnp.asarray(rng.normal(size=(2, D_SUB))), jnp.asarray(chol), pca.mask)
    origin = rng.normal(size=(2, 3)) * [0.3, 0.05, 0.3] + [0.0, 0.08, 0.0]
    psi = rng.uniform(-np.pi, np.pi)
    return Frame(
        bias=jnp.asarray(rng.normal(0.0, 300.0, NC)),
        origin=jnp.asarray(origin),
        jac=jnp.asarray(rng.normal(size=(2, NC, 6))),
        points=jnp.asarray(origin[:, None, :] + 0.08 * rng.normal(size=(2, M_PTS, 3))),
        contact=jnp.asarray(contact, float),
        heading=jnp.asarray([np.cos(psi), np.sin(psi)]),
        hip=jnp.asarray(origin + [0.0, 0.85, 0.0]),
        kin=jnp.asarray(rng.normal(size=D_KIN)),
        pca=pca,
        gmm=gmm,
    )


def small_unknowns(seed: int, frame: Frame) -> FrameUnknowns:
    rng = np.random.default_rng(200 + seed)
    return FrameUnknowns(v=jnp.asarray(rng.normal(size=(2, M_PTS, 4))), u=jnp.asarray(rng.normal(size=D_SUB)))


@pytest.mark.parametrize("contact", [(1.0, 0.0), (1.0, 1.0)], ids=["single", "double"])
@pytest.mark.parametrize("term", ["physical", "prior", "data"])
def test_frame_terms_gradients(term, contact):
    """Every named per-frame term, differentiated with respect to all unknowns.

    The GMM has one active component: with several, ``majorizer_residual`` holds the
    responsibilities fixed (``stop_gradient``) on purpose, so its Jacobian is the majoriser's
    and not the residual's (its gradient property is tested in test_prior.py).
    """
    clip, frame = small_clip(), small_frame(0, contact)
    y = small_unknowns(0, frame)
    cfg = SolverConfig()
    fn = lambda yy: frame_residuals(yy, frame, clip, cfg)[term]  # noqa: E731
    assert np.all(np.isfinite(np.asarray(fn(y))))
    check_grads(fn, (y,), order=1, modes=("fwd", "rev"))


def test_short_data_term_has_the_energy_gradient_and_gauss_newton_matrix_of_eq19():
    """The solver's :class:`DataTerm` (``d + 1`` rows from a QR of the local basis) against the
    direct ``Dk`` rows of Eq. 19: the same energy, gradient and ``J^T J`` at any unknowns."""
    clip, frame = small_clip(), small_frame(1, (1.0, 1.0))
    short = frame._replace(data=terms.data_term(frame.pca, frame.kin))
    cfg = SolverConfig()
    for seed in range(3):
        y = small_unknowns(seed, frame)
        direct = lambda u: terms.data_residual(y._replace(u=u), frame, clip, cfg)  # noqa: E731
        compact = lambda u: terms.data_residual(y._replace(u=u), short, clip, cfg)  # noqa: E731
        assert compact(y.u).shape == (D_SUB + 1,) and direct(y.u).shape == (D_KIN,)
        np.testing.assert_allclose(float(jnp.sum(compact(y.u) ** 2)), float(jnp.sum(direct(y.u) ** 2)), rtol=1e-12)
        jd, jc = jax.jacfwd(direct)(y.u), jax.jacfwd(compact)(y.u)
        np.testing.assert_allclose(np.asarray(jc.T @ compact(y.u)), np.asarray(jd.T @ direct(y.u)), rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.asarray(jc.T @ jc), np.asarray(jd.T @ jd), rtol=0, atol=1e-9)
    # and it is what the solver's frames carry
    assert solve_mod.data_terms(jax.tree_util.tree_map(lambda x: x[None], frame.pca), frame.kin[None]).r.shape == (1, D_SUB, D_SUB)


def test_physical_term_is_eq3_by_hand():
    """Contact, torques and the root rows of Eq. 3 against numpy written out for the same unknowns:
    the COP is where the point forces' horizontal moment vanishes, the free moment their vertical
    moment about it, the torques the actuated rows, the physical residual the root rows."""
    clip, frame = small_clip(), small_frame(2, (1.0, 1.0))
    y = small_unknowns(2, frame)
    w = np.asarray(clip.weight_scale) * np.log1p(np.exp(np.asarray(y.v)))  # softplus
    f_pts = np.einsum("fmk,kx->fmx", w, np.asarray(clip.basis))
    gen = np.asarray(frame.bias).copy()
    chi = np.zeros((2, 6))
    for k in range(2):
        pts = np.asarray(frame.points[k]).copy()
        pts[:, 1] = float(clip.cop_height[k])
        force = f_pts[k].sum(0)
        cop = (f_pts[k][:, 1:2] * pts).sum(0) / f_pts[k][:, 1].sum()
        lever = np.cross(pts - cop, f_pts[k]).sum(0)
        np.testing.assert_allclose(lever[[0, 2]], 0.0, atol=1e-9)  # cop is the centre of pressure
        moment = np.cross(cop - np.asarray(frame.origin[k]), force) + np.array([0.0, lever[1], 0.0])
        gen -= np.asarray(frame.jac[k]) @ np.r_[force, moment]
        chi[k] = np.r_[force, cop[[0, 2]], lever[1]]
    act, root = np.asarray(clip.actuated), np.asarray(clip.unactuated)
    np.testing.assert_allclose(np.asarray(terms.chi_of(y, frame, clip)), chi, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(np.asarray(terms.joint_torques(y, frame, clip)), gen[act], rtol=1e-12, atol=1e-9)
    got = np.asarray(terms.generalized_residual(y, frame, clip))
    np.testing.assert_allclose(got[root], gen[root], rtol=1e-12, atol=1e-9)
    assert np.all(got[act] == 0.0)
    cfg = SolverConfig()
    phys = np.asarray(terms.physical_residual(y, frame, clip, cfg))
    scale = np.sqrt(cfg.lambda_physical) / cfg.sigma_physics / np.asarray(clip.row_scale)[root]
    np.testing.assert_allclose(phys, gen[root] * scale, rtol=1e-12)
    # every estimated force lies in the friction pyramid (hence the cone) by construction, and
    # Eq. 21 holds exactly: the friction term is zero on the unknowns' own contact ...
    assert np.all(np.hypot(chi[:, 0], chi[:, 2]) <= 0.8 * chi[:, 1] + 1e-9)
    f_m, _, cop3, tz = terms.contact_state(y, frame, clip)
    assert np.abs(np.asarray(terms.friction_residual(f_m, cop3, tz, frame, clip))).max() < 1e-12
    # ... and not on a contact that breaks it (a shifted COP, a wrong free moment, a pulling point)
    shifted = np.asarray(terms.friction_residual(f_m, cop3 + jnp.asarray([0.05, 0.0, 0.0]), tz + 5.0, frame, clip))
    assert np.abs(shifted).max() > 1e-3
    pulling = np.asarray(terms.friction_residual(f_m.at[0, 0, 1].set(-10.0), cop3, tz, frame, clip))
    assert pulling.max() > 1e-3


def test_whole_sequence_objective_gradients():
    """Stage 2's objective (all frames, smoothness, a padded last frame) by central differences."""
    n_frames = 5
    clip = small_clip()
    frames = [small_frame(t, (1.0, float(t >= 2)), components=1) for t in range(n_frames)]
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *frames)
    ys = [small_unknowns(t, f) for t, f in enumerate(frames)]
    _, unravel = ravel_pytree(ys[0])
    yflat = jnp.stack([ravel_pytree(y)[0] for y in ys])
    valid = jnp.asarray([1.0, 1.0, 1.0, 1.0, 0.0])
    args = solve_mod._StageTwoArgs(
        frames=stacked, clip=clip, cfg=SolverConfig(), valid=valid, anchor=yflat + 0.1, unravel=unravel
    )
    fn = lambda yf: stage2_fn(yf, args)  # noqa: E731
    per, smooth, anchor = fn(yflat)
    smooth = np.asarray(smooth)
    assert smooth.shape[0] == n_frames - 2 and np.any(smooth[:2] != 0)
    assert np.all(smooth[-1] == 0)  # its window reaches the padded frame: not part of the clip
    assert np.all(np.asarray(per["physical"])[-1] == 0)
    check_grads(fn, (yflat,), order=1, modes=("fwd", "rev"))


# ------------------------------------------------------------------------------------------------
# Recovery of a known single-support contact (the 44-DOF skeleton, synthetic walk)
# ------------------------------------------------------------------------------------------------
#: Recovered contact against the truth that Eq. 3 holds with exactly: force (N, of ~700 N), COP
#: (m), free moment and joint torques (N m). Measured: 2e-9 N, 1e-11 m, 1e-9 N m, 8e-9 N m.
FORCE_TOL_N = 1e-6
COP_TOL_M = 1e-8
MOMENT_TOL_N_M = 1e-6
TORQUE_TOL_N_M = 1e-6
#: Root rows of Eq. 3 with the estimate, N and N m (measured ~6e-9).
ROOT_TOL = 1e-6

FPS = 100.0
FIRST, N_FRAMES = 25, 6  # right mid-stance of synthesize_walk at 1.2 m/s
BUCKET = 8  # pad the 6 frames to 8 (the padding path), not to 128 (cost)
COPIES = 24  # database rows per clip frame; PriorConfig(k=20) takes 20 of them
COP_HEIGHT = 0.0


@dataclasses.dataclass
class Stance:
    model: object
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    chi: np.ndarray  # (T, 2, 6) truth
    tau: np.ndarray  # (T, na) truth
    dyn: np.ndarray  # (T, n_dyn) the truth's prior features
    kin: np.ndarray  # (T, n_kin)
    layout: ft.FeatureLayout
    contact: np.ndarray


def _host_generalized(model, q, qd, qdd, chi):
    """Coordinate-level ``M qdd + C + G - J_F^T F - J_tz^T tau_z`` by MuJoCo C, and the root block
    of the coordinate mass matrix (the coordinate map lifts q to MuJoCo's qpos, qvel, qacc)."""
    mj = model.mj_model
    d = mujoco.MjData(mj)
    qpos, qvel, qacc, jac = (np.asarray(a) for a in _lift(model.cmap, *(jnp.asarray(x) for x in (q, qd, qdd))))
    d.qpos[:], d.qvel[:], d.qacc[:] = qpos, qvel, qacc
    mujoco.mj_inverse(mj, d)
    qfrc = d.qfrc_inverse.copy()
    for k, foot in enumerate(model.feet):
        jacp, jacr = np.zeros((3, mj.nv)), np.zeros((3, mj.nv))
        mujoco.mj_jac(mj, d, jacp, jacr, np.array([chi[k, 3], COP_HEIGHT, chi[k, 4]]), foot.body_id)
        qfrc -= jacp.T @ chi[k, :3] + jacr.T @ np.array([0.0, chi[k, 5], 0.0])
    mass = np.zeros((mj.nv, mj.nv))
    mujoco.mj_fullM(mj, d, mass)
    root = list(model.root_index)
    return jac.T @ qfrc, (jac.T @ mass @ jac[:, root])[root]


@eqx.filter_jit
def _lift(cmap, q, qd, qdd):
    return (*cmap.lift(q, qd, qdd), cmap.jacobian(q))


_qpos = eqx.filter_jit(lambda cmap, q: cmap.qpos(q))


def _right_points(model, q):
    mj = model.mj_model
    d = mujoco.MjData(mj)
    d.qpos[:] = np.asarray(_qpos(model.cmap, jnp.asarray(q)))
    mujoco.mj_kinematics(mj, d)
    return np.array([d.xpos[b] + d.xmat[b].reshape(3, 3) @ np.asarray(p) for b, p in model.feet[0].contact_points])


def _stance_case() -> Stance:
    """A right single-support clip whose contact is consistent with Eq. 3.

    The contact is chosen (force, COP and free moment linear in time, so Eq. 22's second
    differences vanish; the COP inside the foot and realisable by non-negative friction-pyramid
    weights at the contact points) and the root accelerations are then changed so that the root
    rows of Eq. 3 vanish (MuJoCo C); the joint torques are the remaining rows.
    """
    from ddid_jax.demo import synthesize_walk
    from ddid_jax.model.skeleton import skeleton44

    model = skeleton44(1.75, 70.0)
    _, q_all = synthesize_walk(model, duration_s=0.6, fps=FPS)
    qd_all = np.gradient(q_all, 1.0 / FPS, axis=0)
    qdd_all = np.gradient(qd_all, 1.0 / FPS, axis=0)
    sl = slice(FIRST, FIRST + N_FRAMES)
    q, qd, qdd = q_all[sl].copy(), qd_all[sl].copy(), qdd_all[sl].copy()

    s = np.linspace(0.0, 1.0, N_FRAMES)
    pts = np.stack([_right_points(model, x) for x in q])  # (T, M, 3)
    centre = pts[:, :, [0, 2]].mean(1)
    mg = model.mass * float(np.linalg.norm(model.gravity))
    chi = np.zeros((N_FRAMES, 2, 6))
    chi[:, 0, 0:3] = np.stack([0.05 + 0.05 * s, 1.0 + 0.1 * s, -0.03 + 0.02 * s], -1) * mg
    chi[:, 0, 3:5] = centre[0] + np.outer(s, centre[-1] - centre[0]) + [0.02, 0.005]
    chi[:, 0, 5] = 1.0 + 2.0 * s
    basis = np.asarray(friction_basis(0.8))
    for t in range(N_FRAMES):  # the truth is reachable: positive pyramid weights reproduce it
        flat = pts[t].copy()
        flat[:, 1] = COP_HEIGHT
        cop3 = np.array([chi[t, 0, 3], COP_HEIGHT, chi[t, 0, 4]])

        def wrench(w, flat=flat, cop3=cop3):
            f = w.reshape(-1, 4) @ basis
            return np.r_[f.sum(0), np.cross(flat - cop3, f).sum(0)]

        a = np.stack([wrench(e) for e in np.eye(flat.shape[0] * 4)], 1)
        b = np.r_[chi[t, 0, :3], 0.0, chi[t, 0, 5], 0.0]
        w0 = np.full(a.shape[1], chi[t, 0, 1] / (a.shape[1] * basis[0, 1]))
        w = w0 + np.linalg.lstsq(a, b - a @ w0, rcond=None)[0]
        assert w.min() > 0.3 * w.mean() and np.abs(a @ w - b).max() < 1e-9

    root, act = list(model.root_index), list(model.actuated_index)
    tau = np.zeros((N_FRAMES, len(act)))
    for t in range(N_FRAMES):
        gen, a_root = _host_generalized(model, q[t], qd[t], qdd[t], chi[t])
        qdd[t, root] += np.linalg.solve(a_root, -gen[root])
        gen, _ = _host_generalized(model, q[t], qd[t], qdd[t], chi[t])
        assert np.abs(gen[root]).max() < 1e-9
        tau[t] = gen[act]

    layout = ft.shared_layout([model])
    scales = ft.body_scales(model, None)
    tf = ft.trial_features(model, q, qd, qdd, FPS, scales)
    kin = ft.kinematic_features(tf, layout, q, qd, qdd)
    tidx = [[model.coordinate_names[i] for i in act].index(n) for n in layout.joints]
    contact_f = jax.vmap(ft.contact_features, in_axes=(0, 0, 0, None))(
        jnp.asarray(chi), jnp.asarray(tf.geometry.heading), jnp.asarray(tf.geometry.hip), scales
    )
    dyn = np.concatenate([np.asarray(ft.torque_features(jnp.asarray(tau[:, tidx]), scales)), np.asarray(contact_f)], -1)
    contact = np.zeros((N_FRAMES, 2), bool)
    contact[:, 0] = True
    return Stance(model, q, qd, qdd, chi, tau, dyn, kin, layout, contact)


def stance_prior(case: Stance, dyn: np.ndarray, seed: int = 0) -> PriorData:
    """``COPIES`` right-stance rows per clip frame (kinematics jittered, dynamics ``dyn``), plus
    left-stance decoys with the clip's exact kinematics and wrong dynamics (kNN must skip them)."""
    rng = np.random.default_rng(seed)
    scale = case.kin.std(0) + 1e-3
    kin = np.repeat(case.kin, COPIES, 0) + 1e-3 * scale * rng.normal(size=(N_FRAMES * COPIES, case.kin.shape[1]))
    kin = np.concatenate([kin, case.kin])
    dyn = np.concatenate([np.repeat(dyn, COPIES, 0), 3.0 * dyn[::-1] + 1.0])
    prim = np.r_[np.full(N_FRAMES * COPIES, 1), np.full(N_FRAMES, 2)]  # right, left
    z = np.concatenate([kin, dyn], -1)
    mean, std = z.mean(0), z.std(0)
    std = np.where(std > 1e-6 * np.maximum(np.abs(mean), 1.0), std, 1.0)
    return PriorData(
        layout=case.layout, kin=kin, dyn=dyn, primitive=prim, trial=("synthetic",) * len(prim), mean=mean, std=std
    )


def perturbed(case: Stance) -> np.ndarray:
    """The truth's features with the contact and torques wrong by 20-30 %, COP by ~5 cm."""
    nt = len(case.layout.joints)
    out = case.dyn.copy()
    out[:, :nt] *= 0.7
    out[:, nt : nt + 3] *= 0.8
    out[:, nt + 3 : nt + 5] += 0.05
    out[:, nt + 5] += 0.01
    return out


@pytest.fixture(scope="module")
def stance():
    return _stance_case()


@pytest.fixture(scope="module")
def solved(stance):
    """The full solve twice, one compilation.

    (a) The paper's method with a prior whose examples hold the true contact: each frame's 20
    neighbours share its true dynamic features, so the local subspace has no dynamic directions,
    its mean is the truth, and the prior term vanishes there whatever u is; the truth is then the
    exact MAP estimate (every other term is zero at it too). (b) The physics alone
    (lambda_prior = 0) started from a database whose nearest examples are wrong by 20-30 %, so
    the solver has to move. The weights are passed as arrays, so (b) reuses (a)'s compilation.
    """
    out = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(solve_mod, "FRAME_BUCKET", BUCKET)
        for name, dyn, lam in (("prior_consistent", stance.dyn, 2.0), ("wrong_start", perturbed(stance), 0.0)):
            out[name] = solve_mod.solve_clip(
                stance.model, stance.q, stance.qd, stance.qdd, FPS, stance.contact,
                np.full(2, COP_HEIGHT), stance_prior(stance, dyn),
                config=SolverConfig(lambda_prior=jnp.asarray(lam)), prior_config=PriorConfig(k=20),
            )
    return out


#: every test that needs the synthetic clip runs on one xdist worker (one compilation)
synthetic = pytest.mark.xdist_group(name="solver_synthetic")


@synthetic
@pytest.mark.parametrize("case", ["prior_consistent", "wrong_start"])
def test_solve_clip_recovers_single_support(stance, solved, case):
    res = solved[case]
    err = np.abs(res.chi - stance.chi)
    assert err[:, 0, 0:3].max() < FORCE_TOL_N, err[:, 0, 0:3].max(0)
    assert err[:, 0, 3:5].max() < COP_TOL_M, err[:, 0, 3:5].max(0)
    assert err[:, 0, 5].max() < MOMENT_TOL_N_M
    assert np.abs(res.chi[:, 1, [0, 1, 2, 5]]).max() == 0.0  # the swing foot carries nothing
    assert np.abs(res.tau - stance.tau).max() < TORQUE_TOL_N_M
    assert np.abs(res.root_residual).max() < ROOT_TOL
    assert res.stage2_result == "successful"
    assert not res.stage1_failed.any() and not res.nonfinite_frames.any()
    assert np.all(np.isfinite(res.chi)) and np.all(np.isfinite(res.tau))


# ------------------------------------------------------------------------------------------------
# Bad input: clear errors before anything is traced
# ------------------------------------------------------------------------------------------------
def _solve(stance, **kw):
    args = dict(
        q=stance.q, qd=stance.qd, qdd=stance.qdd, contact=stance.contact, prior=stance_prior(stance, stance.dyn)
    )
    args.update(kw)
    return solve_mod.solve_clip(
        stance.model, args["q"], args["qd"], args["qdd"], FPS, args["contact"], np.full(2, COP_HEIGHT), args["prior"]
    )


@synthetic
def test_primitive_without_examples(stance):
    contact = stance.contact.copy()
    contact[3:] = [False, True]  # left stance: only 6 decoy rows in the database
    with pytest.raises(InputError, match=r"'left' \(frames 3\.\.5, 3 frames\) has 6 examples"):
        _solve(stance, contact=contact)
    contact[3:] = True  # double support: none at all
    with pytest.raises(InputError, match=r"'double' .* has 0 examples"):
        _solve(stance, contact=contact)


@synthetic
@pytest.mark.parametrize("which", ["q", "qd", "qdd"])
def test_nan_frames_are_named(stance, which):
    bad = getattr(stance, which).copy()
    bad[[1, 4], 7] = np.nan
    with pytest.raises(InputError, match=rf"kinematics {which} are not finite at 2 frame\(s\) \(first \[1, 4\]\)"):
        _solve(stance, **{which: bad})


@synthetic
def test_prior_coordinates_missing_from_model(stance):
    prior = stance_prior(stance, stance.dyn)
    prior = dataclasses.replace(prior, layout=ft.FeatureLayout(prior.layout.joints + ("mtp_angle_r",)))
    with pytest.raises(InputError, match=r"lacks the prior's coordinates \['mtp_angle_r'\]"):
        _solve(stance, prior=prior)


# ------------------------------------------------------------------------------------------------
# Long clips: overlapping windows, each frame from the window where it is most interior
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [1, 150, 200, 201, 377, 566, 997])
def test_windows_cover_the_clip(n):
    starts = solve_mod.window_starts(n)
    w = solve_mod.WINDOW_FRAMES
    if n <= w:
        assert starts == [0]
        return
    assert starts[0] == 0 and starts[-1] == n - w
    assert all(b - a <= w - solve_mod.WINDOW_OVERLAP for a, b in zip(starts, starts[1:]))
    assert all(b > a for a, b in zip(starts, starts[1:]))


def test_stitch_takes_each_frame_from_its_most_interior_window():
    n, w = 566, solve_mod.WINDOW_FRAMES
    starts = solve_mod.window_starts(n)

    def part(k, s):
        frames = np.arange(s, s + w, dtype=float)
        chi = np.zeros((w, 2, 6))
        chi[:, 0, 0] = frames  # the frame index, so that a wrong pick shows
        chi[:, 0, 1] = k  # which window it came from
        z = np.zeros(w, bool)
        return solve_mod.SolveResult(
            chi=chi, tau=frames[:, None], root_residual=np.zeros((w, 6)), contact=np.zeros((w, 2), bool),
            stage1_failed=z, stage1_converged=~z, stage2_result="successful" if k else "nonlinear_max_steps_reached",
            stage1_steps=np.full(w, 3), stage2_steps=4 + k, nonfinite_frames=z, subspace_dim=np.full(w, 5),
            gmm_components=np.ones(w, int), seconds={"prior_s": 1.0, "solve_s": 2.0}, method="ddid",
        )

    res = solve_mod._stitch([part(k, s) for k, s in enumerate(starts)], starts, n)
    np.testing.assert_array_equal(res.chi[:, 0, 0], np.arange(n))
    np.testing.assert_array_equal(res.tau[:, 0], np.arange(n))
    window = res.chi[:, 0, 1].astype(int)
    margin = np.array([min(t - starts[k], starts[k] + w - 1 - t) for t, k in enumerate(window)])
    for t in range(n):  # no other window holds frame t farther from its edges
        others = [min(t - s, s + w - 1 - t) for s in starts if s <= t < s + w]
        assert margin[t] == max(others)
    assert margin[solve_mod.WINDOW_OVERLAP // 2 : n - solve_mod.WINDOW_OVERLAP // 2].min() >= solve_mod.WINDOW_OVERLAP // 2 - 1
    assert res.stage2_result == "nonlinear_max_steps_reached" and res.stage2_steps == 4 + len(starts) - 1
    assert res.seconds == {"prior_s": float(len(starts)), "solve_s": 2.0 * len(starts)}


# ------------------------------------------------------------------------------------------------
# Posterior bands: selected inversion and the Laplace approximation against dense algebra
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n_frames,n,bandwidth", BANDED_CASES)
def test_banded_inverse_blocks_equal_the_dense_inverse(n_frames, n, bandwidth):
    from ddid_jax.solver.banded import banded_inverse_blocks

    blocks, _, dense_n, _ = banded_case(n_frames, n, bandwidth)
    blocks = blocks.copy()
    blocks[:, 0] += 0.1 * np.eye(n)
    inv = np.linalg.inv(dense_n + 0.1 * np.eye(n_frames * n))
    got = np.asarray(jax.jit(banded_inverse_blocks)(jnp.asarray(blocks)))
    for t in range(n_frames):
        np.testing.assert_allclose(got[t], inv[t * n:(t + 1) * n, t * n:(t + 1) * n], rtol=0,
                                   atol=LINALG_TOL * max(1.0, np.abs(inv).max()))


@pytest.mark.parametrize("n_frames,n,nb,bandwidth", [(7, 5, 2, 2), (6, 4, 1, 1), (5, 3, 3, 2)])
def test_schur_inverse_blocks_equal_the_dense_inverse(n_frames, n, nb, bandwidth):
    """Frame-local columns eliminated first: every entry of each diagonal block, the local
    columns' rows and the coupling between the two included."""
    from ddid_jax.solver.banded import schur_inverse_blocks

    blocks = schur_blocks(n_frames, n, nb, bandwidth, np.random.default_rng(10 + n_frames + n + nb))
    inv = np.linalg.inv(banded_to_dense(blocks))
    got = np.asarray(jax.jit(schur_inverse_blocks, static_argnums=1)(jnp.asarray(blocks), nb))
    for t in range(n_frames):
        np.testing.assert_allclose(got[t], inv[t * n:(t + 1) * n, t * n:(t + 1) * n], rtol=0, atol=LINALG_TOL)


def test_laplace_bands_equal_the_dense_laplace_approximation():
    """``laplace_blocks`` + ``output_std`` on a banded residual against the dense
    ``(J^T J)^-1`` pushed through a nonlinear per-frame output by its dense Jacobian."""
    from ddid_jax.solver.uncertainty import laplace_blocks, output_std

    n_frames, n, bandwidth = 7, 3, 2
    res, y0 = banded_problem(n_frames, n, bandwidth)
    weights = jnp.asarray(np.random.default_rng(3).normal(size=(n_frames, n)))

    def out(yt, w):
        return jnp.stack([jnp.sin(yt).sum(), (yt ** 2) @ w, yt[0] * yt[1]])

    cov, r = jax.jit(lambda y: laplace_blocks(res, y, None, bandwidth=bandwidth))(y0)
    for got, ref in zip(r, res(y0, None)):  # the residual at y comes back with the blocks
        np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=1e-12)
    std = np.asarray(output_std(out, y0, weights, cov))
    jac, _ = dense_normal(res, y0)
    full = np.linalg.inv(np.asarray(jac))
    g = np.zeros((n_frames * 3, n_frames * n))
    for t in range(n_frames):
        g[3 * t:3 * t + 3, n * t:n * t + n] = np.asarray(jax.jacfwd(out)(y0[t], weights[t]))
    ref = np.sqrt(np.diag(g @ full @ g.T)).reshape(n_frames, 3)
    np.testing.assert_allclose(std, ref, rtol=1e-9, atol=0)


def test_residual_scale_and_calibration():
    from ddid_jax.solver.uncertainty import BAND_KINDS, band_calibration, calibrate, residual_scale

    e = np.r_[np.zeros(10), np.full(10, 4.0)]
    s = residual_scale(e, fps=10.0, half_width_s=0.2)  # +-2 frames
    np.testing.assert_allclose(s[[0, 5, 15, 19]], [0.0, 0.0, 2.0, 2.0])
    np.testing.assert_allclose(s[10], np.sqrt(3 * 4.0 / 5))
    factors = band_calibration()
    assert set(factors) == set(BAND_KINDS) and all(f > 0 for f in factors.values())
    chi, tau = calibrate(np.ones((2, 2, 6)), np.ones((2, 3)), {"vertical_force": 2.0, "cop": 3.0})
    np.testing.assert_array_equal(chi[0, 0], [1, 2, 1, 3, 3, 1])
    np.testing.assert_array_equal(tau, 1.0)


@synthetic
def test_solve_clip_bands_are_finite_and_zero_on_the_swing_foot(stance, solved):
    res = solved["prior_consistent"]
    assert res.chi_std.shape == res.chi.shape and res.tau_std.shape == res.tau.shape
    assert np.all(np.isfinite(res.chi_std)) and np.all(np.isfinite(res.tau_std))
    assert np.all(res.chi_std >= 0) and np.all(res.tau_std >= 0)
    assert np.all(res.chi_std[:, 1] == 0.0)  # the labels leave the left foot unloaded
    assert res.frame_energy.shape == (res.chi.shape[0],) and np.all(res.frame_energy >= 0)
    assert "bands_s" in res.seconds and set(res.band_calibration) >= {"vertical_force", "cop"}
