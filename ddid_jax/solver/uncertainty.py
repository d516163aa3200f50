"""Posterior uncertainty of a MAP solve: the Laplace approximation, banded, pushed to outputs.

The MAP objective is ``0.5 |r(y)|^2 = sum_i lambda_i E_i`` (:mod:`ddid_jax.solver.terms`), the
negative log posterior of the paper's Eq. 8 up to a constant. Around the minimiser ``y*`` the
Laplace approximation takes the posterior as Gaussian with covariance ``(J^T J)^-1``, ``J`` the
residual's Jacobian at ``y*`` (the Gauss-Newton Hessian, the matrix of Levenberg-Marquardt's last
step without its damping). That matrix is block-banded in time, so its inverse is never formed:
only its diagonal blocks, one ``(n, n)`` block per frame, by selected inversion of the banded
Cholesky factor (:func:`ddid_jax.solver.banded.schur_inverse_blocks`). Every output of a frame
(its contact ``chi``, its joint torques) depends on that frame's unknowns only, so its variance is
``diag(G_t S_tt G_t^T)`` with ``G_t`` the output's Jacobian (``jax.jacfwd``) at ``y*_t``.

The weights of Eq. 8 set the posterior's scale only up to the paper's unstated noise levels. As in
the textbook covariance of a nonlinear least-squares fit, ``s^2 (J^T J)^-1`` with ``s^2`` the
residual variance at the optimum, the covariance is scaled by the objective's own energy at the
solution, here a local one: the mean energy per frame within :data:`RESIDUAL_SCALE_S` seconds
(:func:`residual_scale`). Where the physics, the prior and the data terms disagree the bands
widen. (Measured on the leave-subject-out dev walks and runs: without this scale one factor per
kind cannot fit both, the walks' 68 % intervals covering 88-95 % when the runs' cover 45-55 %.)
Then the standard deviations are multiplied by one factor per kind of quantity (:data:`BAND_KINDS`),
fitted once on leave-subject-out results of the development data
(``experiments/calibrate_bands.py``) and stored with the package (``ddid_jax/data/
band_calibration.json``, read by :func:`band_calibration`; a factor of 1 for any kind the file
does not name).

Two conventions: a foot the contact labels leave unloaded has standard deviation 0 everywhere
(its force is zero by its label, not by an estimate, and it has no COP); and the posterior is
that of the unknowns given the labels, so it says nothing of a wrong label.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
from jaxtyping import Array, Float

from ddid_jax.solver.banded import normal_blocks, schur_inverse_blocks

BAND_KINDS: tuple[str, ...] = ("vertical_force", "horizontal_force", "cop", "free_moment", "torque")
"""The kinds of quantity whose standard deviations share one calibration factor."""

CHI_KINDS: tuple[str, ...] = ("horizontal_force", "vertical_force", "horizontal_force", "cop", "cop", "free_moment")
"""The kind of each ``chi`` field ``(fx, fy, fz, cop_x, cop_z, tau_y)``."""

RESIDUAL_SCALE_S = 0.2
"""Half-width, in seconds, of the window over which :func:`residual_scale` averages the MAP
energy per frame (a 0.4 s window: measured on the dev walks and runs against 0.1 s, 0.4 s and
0.8 s half-widths, the one whose single factor per kind came closest to nominal on both)."""

CALIBRATION_FILE = Path(__file__).resolve().parent.parent / "data" / "band_calibration.json"
"""Where :func:`band_calibration` reads the package's calibration factors."""


def laplace_blocks(
    fn: Callable,
    y: Float[Array, "T n"],
    args,
    *,
    bandwidth: int,
    banded_columns: int | None = None,
    diagonal_leaves: tuple[int, ...] = (),
) -> tuple[Float[Array, "T n n"], object]:
    """The diagonal blocks of the Laplace covariance ``(J^T J)^-1`` of the residual ``fn(y, args)``
    at ``y`` (frames first, as :func:`ddid_jax.solver.banded.normal_blocks` needs it: every leaf
    of the residual has the frame axis first, ``bandwidth``, ``banded_columns`` and
    ``diagonal_leaves`` as there). One linearisation, the banded normal matrix by coloured
    products, its selected inverse: no dense Jacobian, no dense inverse. Returns the blocks and
    the residual at ``y`` (the linearisation's primal, so a caller needs no second evaluation)."""
    r, lin = jax.linearize(lambda x: fn(x, args), y)
    op = lx.FunctionLinearOperator(lin, jax.ShapeDtypeStruct(y.shape, y.dtype))
    blocks, _ = normal_blocks(op, r, y.shape[0], bandwidth, banded_columns, diagonal_leaves)
    nb = y.shape[1] if banded_columns is None else int(banded_columns)
    return schur_inverse_blocks(blocks, nb), r


def output_std(
    out: Callable, y: Float[Array, "T n"], frames, cov: Float[Array, "T n n"]
) -> Float[Array, "T k"]:
    """Standard deviations ``sqrt(diag(G_t S_tt G_t^T))`` of a per-frame output ``out(y_t,
    frame_t)`` (a ``(k,)`` vector), ``G_t = d out / d y_t`` by ``jax.jacfwd``; ``cov`` the
    frames' covariance blocks (:func:`laplace_blocks`)."""

    def one(yt, frame, s):
        g = jax.jacfwd(out)(yt, frame)
        return jnp.sqrt(jnp.maximum(jnp.einsum("oi,ij,oj->o", g, s, g), 0.0))

    return jax.vmap(one)(y, frames, cov)


@functools.lru_cache(maxsize=None)
def _read_calibration(path: str) -> tuple[tuple[str, float], ...]:
    p = Path(path)
    if not p.exists():
        return ()
    data = json.loads(p.read_text())
    factors = data.get("factors", {})
    return tuple((k, float(factors[k])) for k in BAND_KINDS if k in factors)


def band_calibration(path: str | Path | None = None) -> dict[str, float]:
    """The calibration factor of each kind (:data:`BAND_KINDS`), from ``path`` (default
    :data:`CALIBRATION_FILE`); 1.0 for any kind it does not name (or when it is absent)."""
    got = dict(_read_calibration(str(CALIBRATION_FILE if path is None else path)))
    return {k: got.get(k, 1.0) for k in BAND_KINDS}


def residual_scale(energy: Float[np.ndarray, " T"], fps: float, half_width_s: float = RESIDUAL_SCALE_S) -> np.ndarray:
    """``s_t = sqrt(mean energy per frame over t +- half_width_s)`` (edges: the window shrinks),
    the local residual scale of the Laplace covariance (module docstring)."""
    e = np.maximum(np.asarray(energy, np.float64), 0.0)
    k = max(0, int(round(half_width_s * float(fps))))
    c = np.concatenate([[0.0], np.cumsum(e)])
    t = np.arange(e.size)
    lo, hi = np.maximum(0, t - k), np.minimum(e.size, t + k + 1)
    return np.sqrt((c[hi] - c[lo]) / (hi - lo))


def clip_bands(
    chi_std: Float[np.ndarray, "T 2 6"], tau_std: Float[np.ndarray, "T na"], energy: Float[np.ndarray, " T"],
    fps: float, factors: dict[str, float] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """A clip's bands from the Laplace standard deviations (:func:`laplace_blocks`,
    :func:`output_std`) and its MAP energy per frame: scaled by :func:`residual_scale` and the
    kinds' calibration factors (:func:`calibrate`)."""
    s = residual_scale(energy, fps)
    return calibrate(np.asarray(chi_std) * s[:, None, None], np.asarray(tau_std) * s[:, None], factors)


def calibrate(
    chi_std: Float[np.ndarray, "T 2 6"], tau_std: Float[np.ndarray, "T na"], factors: dict[str, float] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``(chi_std, tau_std)`` times their kinds' factors (:func:`band_calibration` by default)."""
    f = band_calibration() if factors is None else {**{k: 1.0 for k in BAND_KINDS}, **factors}
    col = np.asarray([f[k] for k in CHI_KINDS])
    return np.asarray(chi_std) * col, np.asarray(tau_std) * f["torque"]


__all__ = ["BAND_KINDS", "CALIBRATION_FILE", "CHI_KINDS", "RESIDUAL_SCALE_S", "band_calibration", "calibrate", "clip_bands",
           "laplace_blocks", "output_std", "residual_scale"]
