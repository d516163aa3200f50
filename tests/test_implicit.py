"""Implicit differentiation of banded least-squares solves (optimistix's ImplicitAdjoint with the
package's BandedHessian), and the spline-matched samples of the OpenSim export.

References: ``jax.hessian`` (dense) for the coloured Hessian blocks, central differences of
re-solves for the implicit derivatives, and the natural quintic spline itself
(``kinematics.spline_derivatives``, OpenSim's GCVSplineSet) for the matched samples.
"""

from __future__ import annotations

import ddid_jax

ddid_jax.configure()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optimistix as optx  # noqa: E402
import pytest  # noqa: E402

from ddid_jax import kinematics  # noqa: E402
from ddid_jax.errors import InputError  # noqa: E402
from ddid_jax.solver.banded import BandedHessian, BandedLeastSquares, hessian_blocks  # noqa: E402

T, N = 23, 3
_A = jnp.asarray(np.random.default_rng(0).normal(size=(N, N)))
_W = jnp.asarray(np.random.default_rng(1).normal(size=(T, N)))


def _residuals(y, theta):
    """Nonlinear residuals over one, two and three frames (a three-frame stencil: Hessian
    bandwidth 2), the parameters entering every kind."""
    acc = y[2:] - 2.0 * y[1:-1] + y[:-2]
    return {
        "a": jnp.sin(y) * theta[0] - _W * theta[2] + 0.1 * y**3,
        "b": acc @ _A * theta[1] + 0.05 * acc**2,
        "c": (y[1:] - y[:-1]) * 0.5 + 0.2 * theta[2] * jnp.cos(y[1:]),
    }


def _solve(theta, y0=jnp.zeros((T, N))):
    lm = optx.LevenbergMarquardt(rtol=1e-13, atol=1e-13, linear_solver=BandedLeastSquares(T, 2))
    sol = optx.least_squares(_residuals, lm, y0, args=theta, max_steps=200,
                             adjoint=optx.ImplicitAdjoint(linear_solver=BandedHessian(T, 2, batch_size=4)))
    return sol.value


def _scalar(theta):
    y = _solve(theta)
    return jnp.sum(jnp.arange(T)[:, None] * y**2) + jnp.max(y[:, 0])


THETA = jnp.asarray([1.3, 0.7, 0.4])


def test_hessian_blocks_are_the_dense_hessian():
    y = _solve(THETA)
    energy = lambda x: 0.5 * sum(jnp.sum(v**2) for v in _residuals(x, THETA).values())  # noqa: E731
    dense = np.asarray(jax.hessian(energy)(y)).reshape(T * N, T * N)
    blocks = np.asarray(hessian_blocks(lambda v: jax.jvp(jax.grad(energy), (y,), (v,))[1], T, N, 2, batch_size=5))
    for t in range(T):
        for d in range(3):
            if t + d < T:
                np.testing.assert_allclose(blocks[t, d], dense[t * N:(t + 1) * N, (t + d) * N:(t + d + 1) * N], atol=1e-12)
    # beyond the band the dense Hessian is zero (what the colouring relies on)
    assert np.abs(dense[:N, 3 * N:]).max() == 0.0


def test_implicit_gradient_equals_finite_differences_of_re_solves():
    grad = np.asarray(jax.grad(_scalar)(THETA))
    h = 1e-5
    fd = np.array([(_scalar(THETA.at[k].add(h)) - _scalar(THETA.at[k].add(-h))) / (2 * h) for k in range(3)])
    assert np.all(np.abs(fd) > 1e-3), fd  # every parameter matters
    np.testing.assert_allclose(grad, fd, rtol=1e-4)  # central differences of re-solves: ~2e-5
    # forward mode (one banded solve per parameter) agrees with reverse mode
    np.testing.assert_allclose(np.asarray(jax.jacfwd(_scalar)(THETA)), grad, rtol=1e-9)


def test_banded_hessian_refuses_what_it_cannot_solve():
    import lineax as lx

    op = lx.MatrixLinearOperator(jnp.eye(6))
    with pytest.raises(ValueError, match=r"\(4, n\) unknown"):
        BandedHessian(4).init(op, {})


def _smooth_motion(n, dt=0.01):
    t = np.arange(n) * dt
    # heel-strike-like kinks: accelerations that change within a frame or two
    q = np.stack([np.sin(3 * t), 0.3 * np.abs(np.sin(5 * t)), 0.01 * t**2], 1)
    return t, q


def test_spline_matched_samples_give_the_spline_the_accelerations():
    t, q = _smooth_motion(300)
    _, qdd = kinematics.finite_differences(q, 0.01)
    _, before = kinematics.spline_derivatives(t, q)
    assert np.abs(before - qdd)[1:-1].max() > 10.0  # the two schemes differ at the kinks
    out = kinematics.spline_matched_samples(t, q, qdd)
    _, after = kinematics.spline_derivatives(t, out)
    np.testing.assert_allclose(after[1:-1], qdd[1:-1], atol=1e-6 * np.abs(qdd).max())
    assert np.abs(out - q).max() < 5e-3  # a small change of the samples
    # a motion whose spline already has them is left alone
    _, spl = kinematics.spline_derivatives(t, q)
    np.testing.assert_allclose(kinematics.spline_matched_samples(t, q, spl), q, atol=1e-12)


def test_spline_matched_samples_in_windows_match_the_whole(monkeypatch):
    t, q = _smooth_motion(700)
    _, qdd = kinematics.finite_differences(q, 0.01)
    whole = kinematics.spline_matched_samples(t, q, qdd)
    monkeypatch.setattr(kinematics, "SPLINE_MATCH_CHUNK", 300)
    monkeypatch.setattr(kinematics, "SPLINE_MATCH_MARGIN", 60)
    windows = kinematics.spline_matched_samples(t, q, qdd)
    _, after = kinematics.spline_derivatives(t, windows)
    np.testing.assert_allclose(after[1:-1], qdd[1:-1], atol=1e-4 * np.abs(qdd).max())
    assert np.abs(windows - whole).max() < 1e-4


@pytest.mark.parametrize("kwargs, message", [
    (dict(qdd=np.zeros((10, 3))), "matching frames"),
    (dict(q=np.full((300, 3), np.nan)), "finite"),
])
def test_spline_matched_samples_refuse_bad_input(kwargs, message):
    t, q = _smooth_motion(300)
    args = dict(t=t, q=q, qdd=np.zeros_like(q))
    args.update(kwargs)
    with pytest.raises(InputError, match=message):
        kinematics.spline_matched_samples(**args)
