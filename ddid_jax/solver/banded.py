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

Window-1 leaves need no colouring: each unknown probed on all frames at once gives every
frame's own block, so they are read from ``n`` such probes, and only the multi-frame leaves from
the coloured ones (under jit XLA drops the unread part of each batch, so the per-frame residuals
are linearised ``n`` times, not ``(bandwidth + 1) n`` times). When only the first
``banded_columns`` unknowns of a frame reach the multi-frame leaves (the caller's promise), only
those are coloured, and the remaining columns are eliminated frame by frame before the banded
factorisation (:func:`schur_banded_solve`).
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
from jaxtyping import Array, Float, PyTree


def normal_blocks(
    operator: lx.AbstractLinearOperator,
    vector: PyTree[Array],
    n_frames: int,
    bandwidth: int,
    banded_columns: int | None = None,
    diagonal_leaves: tuple[int, ...] = (),
    fixed_leaves: tuple[int, ...] = (),
    fixed_blocks: Float[Array, "T b1 n n"] | None = None,
) -> tuple[Float[Array, "T b1 n n"], Float[Array, "T n"]]:
    """Banded ``J^T J`` (``blocks[t, d] = N[t, t + d]``) and ``J^T r`` of a frame-banded operator.

    ``operator`` maps ``(T, n)`` arrays to a pytree of leaves with the frame axis first.
    ``bandwidth`` is the largest window minus one (2 for second differences).
    ``banded_columns`` (default: all ``n``): the leading unknowns that multi-frame leaves may
    depend on; the others must reach window-1 leaves only.
    ``diagonal_leaves``: positions (in the output's leaves; negative from the end) of ``(T, n)``
    leaves that scale each unknown by itself (``r[t, i] = D[t, i] y[t, i]``, the caller's
    promise), such as Levenberg-Marquardt's damping rows ``sqrt(lambda) y``: their diagonal is
    their response to one all-ones probe and adds ``D^2`` to the diagonal blocks, instead of a
    dense ``n x n`` product per frame.
    ``fixed_leaves``: positions of leaves whose Jacobian does not change between the calls (a
    residual linear in the unknowns with constant coefficients), with ``fixed_blocks`` their
    banded ``J^T J`` computed once (this function on an operator of those leaves alone): the
    probes skip them (under jit XLA drops their part of each batch), and their ``J^T r`` comes
    from one transposed product of the operator.
    """
    struct = operator.in_structure()
    n = struct.shape[1]
    nb = n if banded_columns is None else int(banded_columns)
    if not 0 <= nb <= n:
        raise ValueError(f"banded solve: banded_columns must be in 0..{n}, got {banded_columns}")
    period = bandwidth + 1
    frames = jnp.arange(n_frames)
    eye = jnp.eye(n, dtype=struct.dtype)

    # Two batches of probes. Window-1 leaves (a frame's own residuals) need only each column on
    # all frames at once (n probes); multi-frame leaves need colour c on banded column i for
    # every (c, i). Only the multi-frame leaves are read from the coloured batch, so under jit
    # XLA drops the rest of its computation: the per-frame residuals are linearised n times,
    # not (bandwidth + 1) * nb times.
    colour = (frames[None, :] % period == jnp.arange(period)[:, None]).astype(struct.dtype)  # (P, T)
    coloured_probes = (colour[:, None, :, None] * eye[:nb][None, :, None, :]).reshape(period * nb, n_frames, n)
    all_probes = jnp.broadcast_to(eye[:, None, :], (n, n_frames, n))
    shapes = jax.eval_shape(operator.mv, jax.ShapeDtypeStruct(struct.shape, struct.dtype))
    windows = [n_frames - (x.shape[0] if x.ndim else 0) + 1 for x in jax.tree_util.tree_leaves(shapes)]
    for x, w in zip(jax.tree_util.tree_leaves(shapes), windows):
        if x.ndim == 0 or w < 1:
            raise ValueError(
                f"banded solve: every residual leaf needs the frame axis first (length {n_frames} "
                f"- window + 1); got shape {x.shape}"
            )
    multi = any(w > 1 for w in windows)
    resp_all = jax.tree_util.tree_leaves(jax.vmap(operator.mv)(all_probes))  # leaves (n, L, ...)
    # a diagonal leaf's diagonal is its response to all ones (XLA keeps only those leaves of it)
    resp_ones = jax.tree_util.tree_leaves(operator.mv(jnp.ones(struct.shape, struct.dtype))) if diagonal_leaves else None
    resp_col = jax.tree_util.tree_leaves(jax.vmap(operator.mv)(coloured_probes)) if multi and nb else [None] * len(windows)
    vec_leaves = [v.reshape(v.shape[0], -1) for v in jax.tree_util.tree_leaves(vector)]

    # Window-1 leaves: their rows joined, one product per frame. Multi-frame leaves: one product
    # per pair of offsets, placed on its band by padding (contiguous frame ranges: no scatter,
    # which XLA's CPU backend runs element by element).
    n_leaves = len(windows)
    diagonal = {i % n_leaves for i in diagonal_leaves}
    fixed = {i % n_leaves for i in fixed_leaves}
    if fixed and (fixed_blocks is None or fixed_blocks.shape != (n_frames, period, n, n)):
        raise ValueError(f"banded solve: fixed_leaves need fixed_blocks of shape ({n_frames}, {period}, {n}, {n})")
    local_jac, local_vec = [], []
    band = [jnp.zeros((n_frames, n, n), struct.dtype) for _ in range(period)]
    rhs = jnp.zeros((n_frames, n), struct.dtype)
    for leaf, (window, all_leaf, col_leaf, vec) in enumerate(zip(windows, resp_all, resp_col, vec_leaves)):
        if window > period:
            raise ValueError(f"banded solve: a residual with window {window} > bandwidth + 1 = {period}")
        length = all_leaf.shape[1]
        if leaf in fixed:
            continue
        if leaf in diagonal:
            if all_leaf.shape != (n, n_frames, n):
                raise ValueError(f"banded solve: diagonal leaf {leaf} must have shape ({n_frames}, {n}), got {all_leaf.shape[1:]}")
            d = resp_ones[leaf]
            rhs = rhs + d * vec
            band[0] = band[0] + jax.vmap(jnp.diag)(d * d)
            continue
        if window == 1:
            # d r_k / d y_k, shape (T, n, r)
            local_jac.append(jnp.swapaxes(all_leaf.reshape(n, length, -1), 0, 1))
            local_vec.append(vec)
            continue
        if nb == 0:
            raise ValueError("banded solve: a multi-frame residual needs banded_columns > 0")
        rows = jnp.arange(length)
        resp = col_leaf.reshape(period, nb, length, -1)
        # jac[o][k] = d r_k / d y_{k+o} over the banded columns, zero for the others
        jac = [resp[(rows + o) % period, :, rows, :] for o in range(window)]
        # products over the banded columns only, then placed on frames o.. and padded to n columns
        place = lambda x, o: jnp.pad(x, [(o, n_frames - length - o)] + [(0, n - nb)] * (x.ndim - 1))  # noqa: E731
        for o in range(window):
            rhs = rhs + place(jnp.einsum("lir,lr->li", jac[o], vec), o)
            for o2 in range(o, window):
                band[o2 - o] = band[o2 - o] + place(jnp.einsum("lir,ljr->lij", jac[o], jac[o2]), o)
    if local_jac:
        jac_1 = jnp.concatenate(local_jac, axis=2)
        vec_1 = jnp.concatenate(local_vec, axis=1)
        rhs = rhs + jnp.einsum("tir,tr->ti", jac_1, vec_1)
        band[0] = band[0] + jnp.einsum("tir,tjr->tij", jac_1, jac_1)
    blocks = jnp.stack(band, axis=1)
    if fixed:
        # J^T r of the fixed leaves: the transpose of the operator's map to those leaves alone
        # (the other leaves' parts get no cotangent, so JAX's transpose skips them)
        order = sorted(fixed)
        to_fixed = lambda t: [jax.tree_util.tree_leaves(operator.mv(t))[i] for i in order]  # noqa: E731
        (jtr,) = jax.linear_transpose(to_fixed, jax.ShapeDtypeStruct(struct.shape, struct.dtype))(
            [jax.tree_util.tree_leaves(vector)[i] for i in order])
        rhs = rhs + jtr
        blocks = blocks + fixed_blocks
    return blocks, rhs


def banded_cholesky_factor(
    blocks: Float[Array, "T b1 n n"], rhs: Float[Array, "T n"] | None = None
) -> tuple[Float[Array, "T n n"], Float[Array, "T b n n"], Float[Array, "T n"]]:
    """Block Cholesky ``N = L L^T`` of a symmetric positive-definite block-banded ``N``.

    ``blocks[t, d] = N[t, t + d]`` (upper band, ``d = 0..b``; entries past the end are ignored).
    One forward ``lax.scan``, which also runs the forward substitution ``L y = rhs`` (zeros when
    ``rhs`` is None). Returns ``(inv_diag, rows, y)``: ``inv_diag[t] = L[t, t]^-1``,
    ``rows[t, j - 1] = L[t, t - j]`` (zero before the first frame) and ``y``.
    """
    n_frames, period, n, _ = blocks.shape
    b = period - 1
    dtype = blocks.dtype
    zeros_blk = jnp.zeros((n, n), dtype)
    rhs = jnp.zeros((n_frames, n), dtype) if rhs is None else rhs

    eye = jnp.eye(n, dtype=dtype)

    # Each diagonal factor's inverse is formed once (one triangular solve with n right-hand
    # sides) and every later use is a product: the loop runs one triangular solve a frame
    # instead of three forward and one backward (each a LAPACK call of its own on the CPU).
    def forward(carry, inputs):
        # carry: inverses of the previous b diagonal factors L[t-j, t-j]^-1 (j = 1..b), the
        # sub-diagonal rows L[t-j, t-j-i] needed for the update, and the previous b
        # forward-substitution results.
        prev_inv, prev_rows, prev_y = carry  # (b, n, n), (b, b, n, n), (b, n)
        t, n_cols, g = inputs  # n_cols[j] = N[t - j, t] for j = 0..b (upper-band column)
        # L[t, t-j] for j = b..1, from the farthest to the nearest.
        row = [zeros_blk] * (b + 1)  # row[j] = L[t, t-j]
        for j in range(b, 0, -1):
            valid = t - j >= 0
            acc = n_cols[j].T  # N[t, t-j]
            for i in range(j + 1, b + 1):
                # sum over k < t-j of L[t, k] L[t-j, k]^T, k = t-i
                acc = acc - row[i] @ prev_rows[j - 1, i - j - 1].T
            lj = acc @ prev_inv[j - 1].T  # acc L[t-j, t-j]^-T
            row[j] = jnp.where(valid, lj, zeros_blk)
        diag = n_cols[0]
        for j in range(1, b + 1):
            diag = diag - row[j] @ row[j].T
        ltt = jnp.linalg.cholesky(0.5 * (diag + diag.T))
        inv = jax.scipy.linalg.solve_triangular(ltt, eye, lower=True)
        y_rhs = g
        for j in range(1, b + 1):
            y_rhs = y_rhs - row[j] @ prev_y[j - 1]
        y = inv @ y_rhs
        # shift carries: new "previous 1" is frame t.
        new_inv = jnp.concatenate([inv[None], prev_inv[:-1]], axis=0)
        this_rows = jnp.stack(row[1:], axis=0)  # L[t, t-1..t-b]
        new_rows = jnp.concatenate([this_rows[None], prev_rows[:-1]], axis=0)
        new_y = jnp.concatenate([y[None], prev_y[:-1]], axis=0)
        return (new_inv, new_rows, new_y), (inv, this_rows, y)

    # n_cols[t, j] = N[t-j, t] = blocks[t-j, j]
    idx = jnp.arange(n_frames)[:, None] - jnp.arange(period)[None, :]
    n_cols = blocks[jnp.clip(idx, 0), jnp.arange(period)[None, :]]
    n_cols = jnp.where((idx >= 0)[..., None, None], n_cols, 0.0)
    init = (
        jnp.tile(eye[None], (b, 1, 1)),
        jnp.zeros((b, b, n, n), dtype),
        jnp.zeros((b, n), dtype),
    )
    _, (inv_diag, rows, y) = jax.lax.scan(forward, init, (jnp.arange(n_frames), n_cols, rhs))
    return inv_diag, rows, y


def _below(rows: Float[Array, "T b n n"]) -> Float[Array, "T b n n"]:
    """``below[t, j - 1] = L[t + j, t]`` (j = 1..b) from ``rows[t, j - 1] = L[t, t - j]``;
    blocks past the last frame are garbage, masked by the callers."""
    n_frames, b = rows.shape[:2]
    idx_b = jnp.arange(n_frames)[:, None] + jnp.arange(1, b + 1)[None, :]
    return rows[jnp.clip(idx_b, 0, n_frames - 1), jnp.arange(b)[None, :]]


def banded_cholesky_solve(
    blocks: Float[Array, "T b1 n n"], rhs: Float[Array, "T n"]
) -> Float[Array, "T n"]:
    """Solve ``N x = rhs`` for a symmetric positive-definite block-banded ``N``.

    ``blocks[t, d] = N[t, t + d]`` (upper band, ``d = 0..b``; entries past the end are ignored).
    Block Cholesky ``N = L L^T`` in one forward ``lax.scan`` (with the forward substitution,
    :func:`banded_cholesky_factor`), then one backward scan.
    """
    n_frames, period, n, _ = blocks.shape
    b = period - 1
    inv_diag, rows, y = banded_cholesky_factor(blocks, rhs)

    def backward(carry, inputs):
        next_x = carry  # x[t+1 .. t+b], (b, n)
        t, inv, below, acc = inputs  # below[j-1] = L[t+j, t]; acc starts as y[t]
        for j in range(1, b + 1):
            valid = t + j < n_frames
            acc = acc - jnp.where(valid, below[j - 1].T @ next_x[j - 1], 0.0)
        x = inv.T @ acc  # L[t, t]^-T acc
        return jnp.concatenate([x[None], next_x[:-1]], axis=0), x

    _, x = jax.lax.scan(
        backward, jnp.zeros((b, n), blocks.dtype), (jnp.arange(n_frames), inv_diag, _below(rows), y), reverse=True
    )
    return x


def banded_inverse_blocks(blocks: Float[Array, "T b1 n n"]) -> Float[Array, "T n n"]:
    """The diagonal blocks ``S[t, t]`` of ``S = N^-1`` for a symmetric positive-definite
    block-banded ``N`` (``blocks`` as in :func:`banded_cholesky_solve`), never forming ``S``.

    Selected inversion (Takahashi, Fagan & Chen 1973): with ``N = L L^T`` (band ``b``), ``S L =
    L^-T`` gives, for ``i >= t``,

        S[i, t] = (delta_it L[t, t]^-T - sum_{k = t+1}^{t+b} S[i, k] L[k, t]) L[t, t]^-1,

    which needs only ``S`` inside the band of the frames after ``t``. One backward scan carries
    those ``b x b`` blocks: ``O(T b^2 n^3)``, like the factorisation itself.
    """
    n_frames, period, n, _ = blocks.shape
    b = period - 1
    dtype = blocks.dtype
    inv_diag, rows, _ = banded_cholesky_factor(blocks)
    zeros_blk = jnp.zeros((n, n), dtype)

    def backward(carry, inputs):
        # carry[i, k] = S[t + 1 + i, t + 1 + k] (i, k = 0..b-1), zero past the last frame
        t, inv, below = inputs  # inv = L[t, t]^-1, below[j - 1] = L[t + j, t]
        lk = [jnp.where(t + j < n_frames, below[j - 1], zeros_blk) for j in range(1, b + 1)]
        # S[t + i, t] for i = 1..b: -sum_k S[t + i, t + k] L[t + k, t] L[t, t]^-1
        col = []
        for i in range(1, b + 1):
            acc = zeros_blk
            for k in range(1, b + 1):
                acc = acc + carry[i - 1, k - 1] @ lk[k - 1]
            col.append(-acc @ inv)
        # S[t, t] = (L[t, t]^-T - sum_k S[t, t + k] L[t + k, t]) L[t, t]^-1, S[t, t + k] = S[t + k, t]^T
        acc = inv.T
        for k in range(1, b + 1):
            acc = acc - col[k - 1].T @ lk[k - 1]
        stt = acc @ inv
        stt = 0.5 * (stt + stt.T)
        # the new window: frames t .. t + b - 1
        new = [[None] * b for _ in range(b)]
        new[0][0] = stt
        for i in range(1, b):
            new[i][0] = col[i - 1]
            new[0][i] = col[i - 1].T
            for k in range(1, b):
                new[i][k] = carry[i - 1, k - 1]
        carry = jnp.stack([jnp.stack(r) for r in new])
        return carry, stt

    init = jnp.zeros((b, b, n, n), dtype)
    _, diag = jax.lax.scan(backward, init, (jnp.arange(n_frames), inv_diag, _below(rows)), reverse=True)
    return diag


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
    # D^-1 = L^-T L^-1 from one batched triangular solve; then products only
    linv = jax.scipy.linalg.solve_triangular(chol, jnp.broadcast_to(jnp.eye(n - nb, dtype=dd.dtype), dd.shape), lower=True)
    dinv = jnp.einsum("tki,tkj->tij", linv, linv)
    dinv_bt = jnp.einsum("tij,tkj->tik", dinv, b)  # (T, n - nb, nb)
    dinv_g = jnp.einsum("tij,tj->ti", dinv, rhs[:, nb:])  # (T, n - nb)
    reduced = blocks[:, :, :nb, :nb].at[:, 0].set(a - b @ dinv_bt)
    x_a = banded_cholesky_solve(reduced, rhs[:, :nb] - jnp.einsum("tij,tj->ti", b, dinv_g))
    x_b = dinv_g - jnp.einsum("tij,tj->ti", dinv_bt, x_a)
    return jnp.concatenate([x_a, x_b], axis=1)


def schur_inverse_blocks(blocks: Float[Array, "T b1 n n"], banded_columns: int) -> Float[Array, "T n n"]:
    """The diagonal blocks of ``N^-1`` (:func:`banded_inverse_blocks`) with the frame-local
    columns past ``banded_columns`` eliminated first, as in :func:`schur_banded_solve`.

    With each frame's block ``[[A, B], [B^T, D]]`` and ``S_a`` the diagonal block of the reduced
    (Schur complement) system's inverse: ``S_ab = -S_a B D^-1`` and ``S_bb = D^-1 + D^-1 B^T S_a
    B D^-1`` (the local columns couple nothing but their own frame).
    """
    n = blocks.shape[-1]
    nb = int(banded_columns)
    if nb >= n:
        return banded_inverse_blocks(blocks)
    diag = blocks[:, 0]
    a, b, dd = diag[:, :nb, :nb], diag[:, :nb, nb:], diag[:, nb:, nb:]
    chol = jnp.linalg.cholesky(0.5 * (dd + jnp.swapaxes(dd, 1, 2)))
    linv = jax.scipy.linalg.solve_triangular(chol, jnp.broadcast_to(jnp.eye(n - nb, dtype=dd.dtype), dd.shape), lower=True)
    dinv = jnp.einsum("tki,tkj->tij", linv, linv)
    dinv_bt = jnp.einsum("tij,tkj->tik", dinv, b)  # D^-1 B^T, (T, n - nb, nb)
    reduced = blocks[:, :, :nb, :nb].at[:, 0].set(a - b @ dinv_bt)
    s_a = banded_inverse_blocks(reduced)
    s_ab = -jnp.einsum("tij,tkj->tik", s_a, dinv_bt)  # S_a (D^-1 B^T)^T
    s_bb = dinv + jnp.einsum("tij,tjk,tkl->til", dinv_bt, s_a, jnp.swapaxes(dinv_bt, 1, 2))
    top = jnp.concatenate([s_a, s_ab], axis=2)
    bottom = jnp.concatenate([jnp.swapaxes(s_ab, 1, 2), s_bb], axis=2)
    return jnp.concatenate([top, bottom], axis=1)


class BandedLeastSquares(lx.AbstractLinearSolver):
    """Least-squares solve of a frame-banded operator through its banded normal equations.

    For use as ``optimistix.LevenbergMarquardt(linear_solver=BandedLeastSquares(T, 2))``; the
    unknown must be one ``(T, n)`` array. ``bandwidth`` = the largest residual window minus one;
    ``banded_columns``, ``diagonal_leaves``, ``fixed_leaves`` and ``fixed_blocks`` as in
    :func:`normal_blocks` (optimistix appends the damping rows as the operator's last leaf:
    ``-1`` there).
    """

    n_frames: int = eqx.field(static=True)
    bandwidth: int = eqx.field(static=True, default=2)
    banded_columns: int | None = eqx.field(static=True, default=None)
    diagonal_leaves: tuple[int, ...] = eqx.field(static=True, default=())
    fixed_leaves: tuple[int, ...] = eqx.field(static=True, default=())
    fixed_blocks: Array | None = None

    def init(self, operator: lx.AbstractLinearOperator, options: dict[str, Any]):
        del options
        struct = operator.in_structure()
        if not hasattr(struct, "shape") or len(struct.shape) != 2 or struct.shape[0] != self.n_frames:
            raise ValueError(f"BandedLeastSquares needs a ({self.n_frames}, n) unknown, got {struct}")
        return operator

    def compute(self, state, vector, options):
        del options
        blocks, rhs = normal_blocks(state, vector, self.n_frames, self.bandwidth, self.banded_columns, self.diagonal_leaves,
                                    self.fixed_leaves, self.fixed_blocks)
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


def hessian_blocks(
    matvec, n_frames: int, n: int, bandwidth: int, batch_size: int | None = None, dtype=jnp.float64
) -> Float[Array, "T b1 n n"]:
    """Upper band ``blocks[t, d] = H[t, t + d]`` (``d = 0..bandwidth``) of a symmetric operator
    on ``(T, n)`` arrays that couples frames at most ``bandwidth`` apart (the Hessian of an
    objective whose residuals span ``bandwidth / 2 + 1`` frames: 2 for three-frame stencils).

    Curtis-Powell-Reid colouring: frames of one colour ``t mod (2 bandwidth + 1)`` are further
    apart than the band, so ``(2 bandwidth + 1) n`` products ``matvec(probe)`` recover every
    block; they run ``batch_size`` at a time (``jax.lax.map``; all at once by default).
    """
    period = 2 * bandwidth + 1
    frames = jnp.arange(n_frames)
    colours = jnp.repeat(jnp.arange(period), n)
    cols = jnp.tile(jnp.arange(n), period)

    def probe(ci):
        c, i = ci
        v = jnp.where((frames % period == c)[:, None] & (jnp.arange(n) == i)[None, :], 1.0, 0.0).astype(dtype)
        return matvec(v)  # (T, n): row s holds H[s, t(s)][:, i] for the colour-c frame t(s) near s

    out = jax.lax.map(probe, (colours, cols), batch_size=batch_size).reshape(period, n, n_frames, n)  # [c, i, s, j]
    d = jnp.arange(bandwidth + 1)
    c_of = (frames[:, None] + d[None, :]) % period  # (T, b1): colour of frame t + d
    # blocks[t, d, j, i] = H[t, t + d][j, i] = out[c(t + d), i, t, j]
    blk = out[c_of, :, frames[:, None], :]  # (T, b1, n_i, n_j)
    blk = jnp.swapaxes(blk, -1, -2)
    return jnp.where((frames[:, None] + d[None, :] < n_frames)[..., None, None], blk, 0.0)


class BandedHessian(lx.AbstractLinearSolver):
    """Solve with a symmetric positive-definite operator that is block-banded in time.

    For ``optimistix.ImplicitAdjoint(linear_solver=BandedHessian(T, 2))``: the implicit function
    theorem's solve with the Hessian of a least-squares objective over ``(T, n)`` unknowns whose
    residuals span at most three frames (bandwidth 2). The blocks are read by coloured products
    (:func:`hessian_blocks`, ``(2 bandwidth + 1) n`` Hessian-vector products) and factored by
    :func:`banded_cholesky_solve`; never a dense ``(T n) x (T n)`` matrix. The operator is its own
    transpose, so reverse mode (``jax.grad`` through the solve) uses the same factors' solve.
    A singular or indefinite operator (not at a strict minimum) gives ``RESULTS.singular``.
    """

    n_frames: int = eqx.field(static=True)
    bandwidth: int = eqx.field(static=True, default=2)
    batch_size: int | None = eqx.field(static=True, default=None)

    def init(self, operator: lx.AbstractLinearOperator, options: dict[str, Any]):
        del options
        struct = operator.in_structure()
        if not hasattr(struct, "shape") or len(struct.shape) != 2 or struct.shape[0] != self.n_frames:
            raise ValueError(f"BandedHessian needs a ({self.n_frames}, n) unknown, got {struct}")
        if operator.out_structure() != struct:
            raise ValueError("BandedHessian needs a square operator (a Hessian)")
        n = struct.shape[1]
        return hessian_blocks(operator.mv, self.n_frames, n, self.bandwidth, self.batch_size, struct.dtype)

    def compute(self, state, vector, options):
        del options
        x = banded_cholesky_solve(state, vector)
        ok = jnp.all(jnp.isfinite(x))
        result = lx.RESULTS.where(ok, lx.RESULTS.successful, lx.RESULTS.singular)
        return jnp.where(ok, x, 0.0), result, {}

    def transpose(self, state, options):
        return state, options

    def conj(self, state, options):
        return state, options

    def assume_full_rank(self):
        return True


__all__ = ["BandedHessian", "BandedLeastSquares", "banded_cholesky_factor", "banded_cholesky_solve", "banded_inverse_blocks",
           "schur_inverse_blocks", "hessian_blocks", "normal_blocks", "schur_banded_solve"]
