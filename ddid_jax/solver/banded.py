"""A lineax least-squares solver for residuals that are banded in time.

Stage 2 of the paper's solver optimises a whole clip at once: T frames of n unknowns each. Every
residual of the objective depends on one frame (physics, prior, data, friction) or on a short
window of neighbouring frames (the second differences of Eq. 22). The Gauss–Newton matrix
``J^T J`` is then block-banded in time, and the damped step of Levenberg–Marquardt,

    (J^T J + lambda I) delta = J^T r,

is solved here by a block-banded Cholesky factorisation in ``O(T n^3)``, never forming the dense
``(sum of residuals) x (T n)`` Jacobian.

How the blocks are found without knowing the residual function: optimistix hands the solver a
linear operator (the linearised residual, with the damping rows appended). With window ``w``
(a residual row at index ``k`` touches frames ``k .. k + w - 1``), frames of the same colour
``t mod w`` never share a row, so ``w * n`` Jacobian-vector products with "colour ``c``, unknown
``i``" probes recover every non-zero block (Curtis–Powell–Reid colouring). Each output leaf must
carry the frame index on its leading axis; a leaf of length ``T - w + 1`` has window ``w``. The
optimistix damping leaf (shape ``(T, n)``) is window 1 and contributes ``lambda I`` by itself.

When only the first ``banded_columns`` unknowns of a frame reach the multi-frame leaves (the
caller's promise), the remaining columns are probed once on all frames at the same time, so a
solve costs ``(bandwidth + 1) * banded_columns + (n - banded_columns)`` products, and those
columns are eliminated frame by frame before the banded factorisation
(:func:`schur_banded_solve`).
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
from jaxtyping import Array, Float, PyTree


def _leaves_with_windows(tree: PyTree, n_frames: int) -> list[tuple[Array, int]]:
    out = []
    for leaf in jax.tree_util.tree_leaves(tree):
        length = leaf.shape[0] if leaf.ndim else 0
        window = n_frames - length + 1
        if leaf.ndim == 0 or window < 1:
            raise ValueError(
                f"banded solve: every residual leaf needs the frame axis first (length {n_frames} "
                f"- window + 1); got shape {leaf.shape}"
            )
        out.append((leaf.reshape(length, -1), window))
    return out


def normal_blocks(
    operator: lx.AbstractLinearOperator,
    vector: PyTree[Array],
    n_frames: int,
    bandwidth: int,
    banded_columns: int | None = None,
) -> tuple[Float[Array, "T b1 n n"], Float[Array, "T n"]]:
    """Banded ``J^T J`` (``blocks[t, d] = N[t, t + d]``) and ``J^T r`` of a frame-banded operator.

    ``operator`` maps ``(T, n)`` arrays to a pytree of leaves with the frame axis first.
    ``bandwidth`` is the largest window minus one (2 for second differences).
    ``banded_columns`` (default: all ``n``): the leading unknowns that multi-frame leaves may
    depend on; the others must reach window-1 leaves only.
    """
    struct = operator.in_structure()
    n = struct.shape[1]
    nb = n if banded_columns is None else int(banded_columns)
    if not 0 <= nb <= n:
        raise ValueError(f"banded solve: banded_columns must be in 0..{n}, got {banded_columns}")
    period = bandwidth + 1
    frames = jnp.arange(n_frames)
    eye = jnp.eye(n, dtype=struct.dtype)

    # one batch of probes (one computation: XLA's CPU runtime can wedge on separately scheduled
    # ones): colour c on banded column i for every (c, i), then each other column on all frames
    colour = (frames[None, :] % period == jnp.arange(period)[:, None]).astype(struct.dtype)  # (P, T)
    coloured_probes = colour[:, None, :, None] * eye[:nb][None, :, None, :]  # (P, nb, T, n)
    local_probes = jnp.broadcast_to(eye[nb:][:, None, :], (n - nb, n_frames, n))
    probes = jnp.concatenate([coloured_probes.reshape(period * nb, n_frames, n), local_probes], 0)
    responses = jax.vmap(operator.mv)(probes)  # leaves (P nb + n - nb, L, ...)
    leaves = jax.tree_util.tree_leaves(responses)
    resp_leaves = _leaves_with_windows(jax.tree_util.tree_map(lambda x: x[0], responses), n_frames)
    flat_col = [x[: period * nb].reshape(period, nb, x.shape[1], -1) for x in leaves]
    flat_loc = [x[period * nb :].reshape(n - nb, x.shape[1], -1) if nb < n else None for x in leaves]
    vec_leaves = [v.reshape(v.shape[0], -1) for v in jax.tree_util.tree_leaves(vector)]

    blocks = jnp.zeros((n_frames, period, n, n), struct.dtype)
    rhs = jnp.zeros((n_frames, n), struct.dtype)
    for (_, window), resp, loc, vec in zip(resp_leaves, flat_col, flat_loc, vec_leaves):
        if window > period:
            raise ValueError(f"banded solve: a residual with window {window} > bandwidth + 1 = {period}")
        length = resp.shape[2]
        rows = jnp.arange(length)
        # jac[o][k] = d r_k / d y_{k+o}, shape (L, n, r)
        jac = [resp[(rows + o) % period, :, rows, :] for o in range(window)]
        if nb == n:
            pass
        elif window == 1:
            jac = [jnp.concatenate([jac[0], jnp.swapaxes(loc, 0, 1)], axis=1)]
        else:
            pad = jnp.zeros((length, n - nb, resp.shape[3]), resp.dtype)
            jac = [jnp.concatenate([j, pad], axis=1) for j in jac]
        for o in range(window):
            rhs = rhs.at[rows + o].add(jnp.einsum("lir,lr->li", jac[o], vec))
            for o2 in range(o, window):
                blk = jnp.einsum("lir,ljr->lij", jac[o], jac[o2])
                blocks = blocks.at[rows + o, o2 - o].add(blk)
    return blocks, rhs


def banded_cholesky_solve(
    blocks: Float[Array, "T b1 n n"], rhs: Float[Array, "T n"]
) -> Float[Array, "T n"]:
    """Solve ``N x = rhs`` for a symmetric positive-definite block-banded ``N``.

    ``blocks[t, d] = N[t, t + d]`` (upper band, ``d = 0..b``; entries past the end are ignored).
    Block Cholesky ``N = L L^T`` in one forward ``lax.scan`` (with the forward substitution),
    then one backward scan.
    """
    n_frames, period, n, _ = blocks.shape
    b = period - 1
    dtype = blocks.dtype
    zeros_blk = jnp.zeros((n, n), dtype)

    def forward(carry, inputs):
        # carry: previous b diagonal factors L[t-j, t-j] (j = 1..b), the sub-diagonal rows
        # L[t-j, t-j-i] needed for the update, and the previous b forward-substitution results.
        prev_diag, prev_rows, prev_y = carry  # (b, n, n), (b, b, n, n), (b, n)
        t, n_cols, g = inputs  # n_cols[j] = N[t - j, t] for j = 0..b (upper-band column)
        # L[t, t-j] for j = b..1, from the farthest to the nearest.
        row = [zeros_blk] * (b + 1)  # row[j] = L[t, t-j]
        for j in range(b, 0, -1):
            valid = t - j >= 0
            acc = n_cols[j].T  # N[t, t-j]
            for i in range(j + 1, b + 1):
                # sum over k < t-j of L[t, k] L[t-j, k]^T, k = t-i
                acc = acc - row[i] @ prev_rows[j - 1, i - j - 1].T
            lj = jax.scipy.linalg.solve_triangular(prev_diag[j - 1], acc.T, lower=True).T
            row[j] = jnp.where(valid, lj, zeros_blk)
        diag = n_cols[0]
        for j in range(1, b + 1):
            diag = diag - row[j] @ row[j].T
        ltt = jnp.linalg.cholesky(0.5 * (diag + diag.T))
        y_rhs = g
        for j in range(1, b + 1):
            y_rhs = y_rhs - row[j] @ prev_y[j - 1]
        y = jax.scipy.linalg.solve_triangular(ltt, y_rhs, lower=True)
        # shift carries: new "previous 1" is frame t.
        new_diag = jnp.concatenate([ltt[None], prev_diag[:-1]], axis=0)
        this_rows = jnp.stack(row[1:], axis=0)  # L[t, t-1..t-b]
        new_rows = jnp.concatenate([this_rows[None], prev_rows[:-1]], axis=0)
        new_y = jnp.concatenate([y[None], prev_y[:-1]], axis=0)
        return (new_diag, new_rows, new_y), (ltt, this_rows, y)

    # n_cols[t, j] = N[t-j, t] = blocks[t-j, j]
    idx = jnp.arange(n_frames)[:, None] - jnp.arange(period)[None, :]
    n_cols = blocks[jnp.clip(idx, 0), jnp.arange(period)[None, :]]
    n_cols = jnp.where((idx >= 0)[..., None, None], n_cols, 0.0)
    init = (
        jnp.tile(jnp.eye(n, dtype=dtype)[None], (b, 1, 1)),
        jnp.zeros((b, b, n, n), dtype),
        jnp.zeros((b, n), dtype),
    )
    _, (diag, rows, y) = jax.lax.scan(forward, init, (jnp.arange(n_frames), n_cols, rhs))

    def backward(carry, inputs):
        next_x = carry  # x[t+1 .. t+b], (b, n)
        t, ltt, below, acc = inputs  # below[j-1] = L[t+j, t]; acc starts as y[t]
        for j in range(1, b + 1):
            valid = t + j < n_frames
            acc = acc - jnp.where(valid, below[j - 1].T @ next_x[j - 1], 0.0)
        x = jax.scipy.linalg.solve_triangular(ltt.T, acc, lower=False)
        return jnp.concatenate([x[None], next_x[:-1]], axis=0), x

    # below[t, j-1] = L[t+j, t] = rows[t+j, j-1]
    idx_b = jnp.arange(n_frames)[:, None] + jnp.arange(1, b + 1)[None, :]
    below = rows[jnp.clip(idx_b, 0, n_frames - 1), jnp.arange(b)[None, :]]
    _, x = jax.lax.scan(
        backward, jnp.zeros((b, n), dtype), (jnp.arange(n_frames), diag, below, y), reverse=True
    )
    return x


def schur_banded_solve(
    blocks: Float[Array, "T b1 n n"], rhs: Float[Array, "T n"], banded_columns: int
) -> Float[Array, "T n"]:
    """:func:`banded_cholesky_solve` with the frame-local columns eliminated first.

    The columns past ``banded_columns`` reach window-1 residuals only, so they couple nothing
    but their own frame: each frame's block is ``[[A, B], [B^T, D]]`` and the off-diagonal
    blocks are zero outside ``A``'s rows and columns. Eliminating them frame by frame (the
    Schur complement ``A - B D^-1 B^T``, vmapped) leaves a banded system in the banded columns
    alone, whose sequential factorisation costs ``(nb / n)^3`` of the full one.
    """
    n = blocks.shape[-1]
    nb = int(banded_columns)
    if nb >= n:
        return banded_cholesky_solve(blocks, rhs)
    diag = blocks[:, 0]
    a, b, dd = diag[:, :nb, :nb], diag[:, :nb, nb:], diag[:, nb:, nb:]
    chol = jnp.linalg.cholesky(0.5 * (dd + jnp.swapaxes(dd, 1, 2)))
    solve_d = jax.vmap(lambda c, m: jax.scipy.linalg.cho_solve((c, True), m))
    dinv_bt = solve_d(chol, jnp.swapaxes(b, 1, 2))  # (T, n - nb, nb)
    dinv_g = solve_d(chol, rhs[:, nb:, None])[..., 0]  # (T, n - nb)
    reduced = blocks[:, :, :nb, :nb].at[:, 0].set(a - b @ dinv_bt)
    x_a = banded_cholesky_solve(reduced, rhs[:, :nb] - jnp.einsum("tij,tj->ti", b, dinv_g))
    x_b = dinv_g - jnp.einsum("tij,tj->ti", dinv_bt, x_a)
    return jnp.concatenate([x_a, x_b], axis=1)


class BandedLeastSquares(lx.AbstractLinearSolver):
    """Least-squares solve of a frame-banded operator through its banded normal equations.

    For use as ``optimistix.LevenbergMarquardt(linear_solver=BandedLeastSquares(T, 2))``; the
    unknown must be one ``(T, n)`` array. ``bandwidth`` = the largest residual window minus one;
    ``banded_columns`` as in :func:`normal_blocks`.
    """

    n_frames: int = eqx.field(static=True)
    bandwidth: int = eqx.field(static=True, default=2)
    banded_columns: int | None = eqx.field(static=True, default=None)

    def init(self, operator: lx.AbstractLinearOperator, options: dict[str, Any]):
        del options
        struct = operator.in_structure()
        if not hasattr(struct, "shape") or len(struct.shape) != 2 or struct.shape[0] != self.n_frames:
            raise ValueError(f"BandedLeastSquares needs a ({self.n_frames}, n) unknown, got {struct}")
        return operator

    def compute(self, state, vector, options):
        del options
        blocks, rhs = normal_blocks(state, vector, self.n_frames, self.bandwidth, self.banded_columns)
        nb = blocks.shape[-1] if self.banded_columns is None else int(self.banded_columns)
        x = schur_banded_solve(blocks, rhs, nb)
        ok = jnp.all(jnp.isfinite(x))
        result = lx.RESULTS.where(ok, lx.RESULTS.successful, lx.RESULTS.singular)
        return jnp.where(ok, x, 0.0), result, {}

    def transpose(self, state, options):
        # Transposed solves arise only when differentiating through a linear solve; the LM step
        # never is, and the transposed operator (residual -> (T, n)) has no frame-banded input.
        raise ValueError(
            "BandedLeastSquares solves LM steps only; differentiating through it (a transposed "
            "solve) is not supported: use lineax.QR() for that"
        )

    def conj(self, state, options):
        return state, options

    def assume_full_rank(self):
        return True


__all__ = ["BandedLeastSquares", "banded_cholesky_solve", "normal_blocks", "schur_banded_solve"]
