"""Sensitivities of an edit's solution to the physics (beyond the paper): implicit differentiation.

How much does the peak knee torque rise per kilogram of shoe? How much friction does a walk need
per unit of the floor's ``mu``? The edited motion is the minimiser ``y*(theta)`` of the editing
objective ``E(y, theta)`` (:func:`ddid_jax.edit.editor.edit_residuals`, the exact MJX dynamics),
so by the implicit function theorem at ``grad_y E(y*, theta) = 0``

    dy*/dtheta = -H^-1 d(grad_y E)/dtheta,      H = d^2 E / dy^2,

and any scalar of the solution has ``ds/dtheta = ds/dy dy*/dtheta + ds/dtheta|_y`` without
differentiating through the optimiser's iterations.

Here that is optimistix's own implicit adjoint (``optimistix.ImplicitAdjoint``) with a banded
linear solve: the Hessian ``H`` of the objective is block-banded in time (every residual spans at
most three frames), and :class:`~ddid_jax.solver.banded.BandedHessian` reads its blocks by
``5 n`` coloured Hessian-vector products and factors it by a banded Cholesky: no dense matrix,
no finite difference. :func:`implicit_solution` is the
solution as a function of the window's physics (:func:`with_physics`: friction coefficient,
gravity vector, added masses, all traceable), so ``jax.grad`` / ``jax.jacfwd`` of any function of
it (:func:`exact_outputs`: torques, forces, COP) are the implicit sensitivities.
:func:`newton_polish` first takes the editor's solution to the exact objective's minimiser by
Newton's method with the same banded Hessian (the editor stops at a relative energy change of
1e-4, and the theorem holds at a stationary point); it is also the re-solve that checks the
derivatives by finite differences (``experiments/edit_sensitivity.py``).

Choices written down:

* The Hessian is that of the objective on the first-order model of the MJX quantities at the
  solution (the editor's :func:`~ddid_jax.edit.editor.linearize_window`: exact Jacobians by
  ``jax.jacfwd``): exact in everything but the MJX quantities' own second derivatives times
  their residuals. Those are small where the physics is met (the physics residual is weighted by
  ``1 / sigma``, sigma 0.2 % BW: the dropped term is that fraction of the kept one), and
  differentiating the whole objective twice through MJX (forward over reverse, 5 n products)
  made XLA compile for over ten minutes in 9 GB on this CPU, where the model's Hessian compiles
  like the editor's own steps. The dependence on the physics (gravity, masses: the generalized
  forces at the fixed motion) is exact, through MJX (:func:`physics_linearization`).
* The objective is the editor's exact one on one window (the windows of a long clip are solved
  one after the other, each held to the previous: a window's sensitivity holds the frames an
  earlier window owns, so take it on the window of interest, or edit the clip as one window).
* A small Tikhonov term ``anchor * (y - y_ref)`` (the editor's ``EditConfig.anchor``, 1e-4, about
  ``y_ref`` = the solution handed in) is part of the objective: unknowns that reach no residual
  (a swing foot's contact unknowns, padded and held frames) would leave ``H`` singular; the term
  moves the solution by ``O(anchor^2)`` and gives those unknowns a sensitivity of exactly zero.
* The prior's local models (the k nearest examples of the *input* frames) are a discrete
  choice made once per edit; they do not change with the physics, and the sensitivities hold
  them (as a re-run of the edit does: the input does not change).
* ``with_physics`` applies gravity and the added masses to the *unedited* model, and rescales
  every body-weight unit of the objective (Eq. 14-17's scales, the physics rows, the contact
  unknowns' force unit) with the edited mass and gravity, exactly as :func:`edit_motion` builds
  them; so ``with_physics(problem.data, model, edit)`` at the edit's own values reproduces the
  window's objective.

The derivative is that of the objective's minimiser: it is as good as the solution is converged
(:class:`Polished` reports the gradient and the last Newton step).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float

from ddid_jax.contact import friction_basis
from ddid_jax.edit import editor as ed
from ddid_jax.model.build import BodyModel
from ddid_jax.prior import features as ft
from ddid_jax.solver.banded import BandedHessian, banded_cholesky_solve, hessian_blocks
from ddid_jax.solver.solve import row_scales

__all__ = ["SHIFT_MARGIN", "ExactOutputs", "Polished", "editing_energy", "exact_outputs", "implicit_solution", "newton_polish",
           "contact_shift", "physics_linearization", "with_physics"]


def with_physics(
    data: ed.EditData,
    model: BodyModel,
    *,
    mu: float | Float[Array, ""] | None = None,
    gravity: Sequence[float] | Float[Array, " 3"] | None = None,
    added_mass: Sequence[ed.AddedMass] = (),
) -> ed.EditData:
    """``data`` (a window of an edit of ``model``) under other physics; traceable in every value.

    ``model`` is the *unedited* body; ``gravity`` (m/s^2; None: the model's own) and
    ``added_mass`` (whose ``kg``, ``offset`` and ``inertia`` may be traced) are applied to it as
    :meth:`ddid_jax.edit.editor.Edit.apply` does, ``mu`` (None: keep the window's) becomes the
    friction pyramid, and the body-weight units of the objective follow the edited mass and
    gravity. No checks (this is the differentiable path): :meth:`Edit.check` the values first.
    """
    edited = model if gravity is None else model.with_gravity(gravity)
    for a in added_mass:
        edited = edited.with_added_mass(a.body, a.kg, a.offset, a.inertia)
    g = jnp.linalg.norm(edited.mjx_model.opt.gravity)
    mass = edited.total_mass
    clip = data.clip
    old = clip.scales
    scales = ft.BodyScales(mass=mass, height=old.height, leg_length=old.leg_length, gravity=g)
    clip = clip._replace(
        scales=scales, row_scale=row_scales(model, scales), weight_scale=g * mass / (4.0 * data.n_points),
        basis=clip.basis if mu is None else friction_basis(mu),
    )
    return eqx.tree_at(lambda d: (d.model, d.clip), data, (edited, clip))


def editing_energy(
    y: Float[Array, "T n"], data: ed.EditData, y_ref: Float[Array, "T n"], lin: ed.Linearization | None = None,
) -> Float[Array, ""]:
    """The window's editing objective (:func:`~ddid_jax.edit.editor.edit_residuals`: exact with
    ``lin=None``, else on the first-order model ``lin`` of the MJX quantities) plus the Tikhonov
    term ``0.5 (anchor |y - y_ref|)^2`` (module docstring)."""
    r = ed.edit_residuals(y, data, lin)
    a = data.ecfg.anchor
    return 0.5 * sum(jnp.sum(v**2) for v in r.values()) + 0.5 * jnp.sum((a * (y - y_ref)) ** 2)


def _model_grad(y, data, y_ref, lin):
    return jax.grad(editing_energy)(y, data, y_ref, lin)


@eqx.filter_jit
def _newton_parts(y, data, y_ref, lin, batch_size: int | None = None):
    """Energy, gradient (exact: ``lin`` is taken at ``y``) and the Hessian's banded blocks."""
    e, g = jax.value_and_grad(editing_energy)(y, data, y_ref, lin)
    blocks = hessian_blocks(lambda v: jax.jvp(lambda x: _model_grad(x, data, y_ref, lin), (y,), (v,))[1],
                            y.shape[0], y.shape[1], 2, batch_size, y.dtype)
    return e, g, blocks


@eqx.filter_jit
def _shifted_step(blocks, g, kappa, cols):
    """``(H + kappa P_v)^-1 g`` with ``P_v`` the contact unknowns' diagonal (``cols``)."""
    return banded_cholesky_solve(blocks.at[:, 0].add(jax.vmap(jnp.diag)(jnp.broadcast_to(kappa * cols, g.shape))), g)


SHIFT_MARGIN = 1.5
""":func:`contact_shift` returns this multiple of the least curvature that makes the Hessian
positive definite (bisected)."""


def _least_shift(blocks, g, cols, *, low: float = 1e-6, high: float = 1e4, rounds: int = 14) -> float:
    """The least ``kappa`` (to a factor ``(high/low)^(1/2^rounds)``) with a finite
    :func:`_shifted_step`, 0 when none is needed; ``inf`` when even ``high`` fails."""
    ok = lambda k: bool(jnp.all(jnp.isfinite(_shifted_step(blocks, g, k, cols))))  # noqa: E731
    if ok(0.0):
        return 0.0
    if not ok(high):
        return float("inf")
    lo, hi = np.log(low), np.log(high)
    if ok(low):
        return low
    for _ in range(rounds):
        mid = 0.5 * (lo + hi)
        if ok(float(np.exp(mid))):
            hi = mid
        else:
            lo = mid
    return float(np.exp(hi))


@eqx.filter_jit
def _exact_energy(y, data, y_ref):
    lin = ed.linearize_window(y, data)
    return editing_energy(y, data, y_ref, lin), lin


class Polished(NamedTuple):
    """:func:`newton_polish`'s result: the unknowns ``y``, the objective's ``energy`` and
    largest gradient entry ``grad_max`` at them, the Newton ``steps`` taken and the last step's
    largest change ``step_max`` (rad or m for the coordinates); ``history`` per step (energy,
    damping, largest change)."""

    y: np.ndarray
    energy: float
    grad_max: float
    steps: int
    step_max: float
    history: tuple[tuple[float, float, float, float], ...] = ()


def newton_polish(
    y0: Float[np.ndarray, "T n"], data: ed.EditData, *, steps: int = 8, tol: float = 1e-9, hessian_batch: int | None = None,
) -> Polished:
    """Newton's method on the window's exact objective (:func:`editing_energy`, ``y_ref`` = the
    start) from a near-minimiser ``y0`` (the editor's solution). Each step takes the MJX
    quantities' first-order model at the current unknowns (the editor's
    :func:`~ddid_jax.edit.editor.linearize_window`, exact Jacobians), where the objective's
    gradient is exact and its Hessian is exact up to the MJX quantities' own curvature times
    their residuals (module docstring); the Hessian's banded blocks
    (:func:`~ddid_jax.solver.banded.hessian_blocks`) give a banded Cholesky step; where the
    Hessian is not positive definite (the nearly unloaded pyramid edges, :func:`contact_shift`)
    the contact unknowns get the least curvature that makes it so, and the step is halved until
    the exact energy falls (the shift grows tenfold when eight halvings do not do it). Stops when the Newton decrement ``g . dy`` (twice the energy the
    step's quadratic model loses) is at most ``tol`` (energy units; the objective is
    O(1e3-1e4)). The minimiser the implicit derivatives (:func:`implicit_solution`) need, and
    the re-solve that checks them."""
    y_ref = jnp.asarray(y0)
    y = jnp.asarray(y0)
    cols = _contact_columns(data, y.shape[1])
    e, lin = _exact_energy(y, data, y_ref)
    _, g, blocks = _newton_parts(y, data, y_ref, lin, hessian_batch)
    step_max, k = float("inf"), 0
    history = []
    for k in range(1, steps + 1):
        kappa = SHIFT_MARGIN * _least_shift(blocks, g, cols)
        if not np.isfinite(kappa):
            break
        accepted = False
        for _ in range(4):  # a larger shift on the contact unknowns when halving the step fails
            dy = _shifted_step(blocks, g, kappa, cols)
            for _ in range(8):  # backtracking
                y_new = y - dy
                e_new, lin_new = _exact_energy(y_new, data, y_ref)
                if bool(e_new <= e):
                    accepted = True
                    break
                dy = 0.5 * dy
            if accepted:
                break
            kappa = 10.0 * max(kappa, 1e-3)
        if not accepted:
            break
        step_max = float(jnp.max(jnp.abs(dy)))
        history.append((float(e_new), kappa, step_max, float(jnp.vdot(g, dy))))
        y, e, lin = y_new, e_new, lin_new
        _, g, blocks = _newton_parts(y, data, y_ref, lin, hessian_batch)
        if history[-1][3] <= tol:
            break
    return Polished(y=np.asarray(y), energy=float(e), grad_max=float(jnp.max(jnp.abs(g))), steps=k, step_max=step_max,
                    history=tuple(history))


def physics_linearization(y: Float[Array, "T n"], data: ed.EditData, lin: ed.Linearization) -> ed.Linearization:
    """``lin`` (taken at ``y`` under ``data``) with its values (the MJX quantities themselves:
    generalized forces, foot origins and wrench maps, contact points, hips, forward axis, pins)
    recomputed from ``y``'s motion under ``data``'s physics, differentiably, and its derivatives
    held: how the first-order model moves with the physics at a fixed motion (the derivatives'
    own change with the physics is second order, dropped as in :func:`newton_polish`)."""
    q, _, _ = ed.split_unknowns(ed.pinned_unknowns(y, data), data.model.nc, data.n_points)
    qd, qdd = ed.differences(q, data.dt, data.ecfg.velocity, data.valid)
    dyn = ed.exact_dynamics(q, qd, qdd, data)
    held = jax.tree_util.tree_map(jax.lax.stop_gradient, lin)
    return held._replace(gen=dyn.generalized, origin=dyn.origin, jac=dyn.jac, points=dyn.points, hip=dyn.hip,
                         fwd=dyn.fwd, pins=dyn.pins)


def _contact_columns(data: ed.EditData, n: int) -> Array:
    """(n,) 1 at the contact unknowns ``v`` of a frame's ``[q | v | u]``."""
    nc = data.model.nc
    return jnp.zeros(n).at[nc:nc + 8 * data.n_points].set(1.0)


def contact_shift(y_star: Float[np.ndarray, "T n"], data: ed.EditData, *, hessian_batch: int | None = None) -> float:
    """:data:`SHIFT_MARGIN` times the least curvature that, added to the contact unknowns ``v``,
    makes the objective's Hessian at ``y_star`` positive definite (its banded Cholesky succeeds;
    bisected), 0 when it already is.

    Why: the contact forces are ``softplus(v)`` along the pyramid's edges, and along an edge that
    carries (almost) nothing the objective curves slightly down (its residual times
    ``softplus''``): on the 44-DOF walk with a 10 kg shoe, after Newton's method had converged,
    685 of the Hessian's 10,000 eigenvalues were negative, all in such directions, the most
    negative -1.04 against a largest 3e12. Such an edge has no stationary point (its force
    tends to zero) and no derivative; the shift holds those edges where they are, as an active
    set would, while moving the sensitivities of the loaded edges (curvatures many orders
    larger) negligibly. The shift used is reported, and the derivatives are checked against
    finite differences of re-solves (``experiments/edit_sensitivity.py``).
    """
    y = jnp.asarray(y_star)
    _, lin = _exact_energy(y, data, y)
    _, g, blocks = _newton_parts(y, data, y, lin, hessian_batch)
    kappa = _least_shift(blocks, g, _contact_columns(data, y.shape[1]))
    if not np.isfinite(kappa):
        raise ValueError("the Hessian at this solution is not positive definite even with a contact shift of 1e4: "
                         "polish the solution first (newton_polish)")
    return SHIFT_MARGIN * kappa


def _primal(inputs):
    y = inputs[0]  # (optimistix appends its while-loop to the inputs)
    return jax.lax.stop_gradient(y), None


def _rewrite(root, _, inputs):
    y_star, data, y_ref, lin, kappa = inputs[:5]
    shift = kappa * _contact_columns(data, root.shape[1]) * (root - y_star)  # zero at the solution
    return _model_grad(root, data, y_ref, lin) + shift


def implicit_solution(
    y_star: Float[Array, "T n"], data: ed.EditData, *, contact_shift: float = 0.0, y_ref: Float[Array, "T n"] | None = None,
    hessian_batch: int | None = None,
) -> Float[Array, "T n"]:
    """``y_star`` (the minimiser of :func:`editing_energy` under ``data``: :func:`newton_polish`'s
    result) as a function of ``data`` by the implicit function theorem. Its value is ``y_star``;
    its derivatives with respect to any leaf of ``data`` (the physics of :func:`with_physics`,
    traced) solve one banded system per direction (forward mode) or cotangent (reverse mode)
    with the objective's Hessian (``optimistix.ImplicitAdjoint`` with
    :class:`~ddid_jax.solver.banded.BandedHessian`), the gradient's dependence on the physics
    through :func:`physics_linearization`. ``contact_shift``: the curvature added to the contact
    unknowns (:func:`contact_shift` finds the smallest that makes the system positive definite).
    ``y_ref``: the Tikhonov centre the minimiser was found with (default ``y_star``, where that
    term's gradient is zero)."""
    y_star = jax.lax.stop_gradient(jnp.asarray(y_star))
    y_ref = y_star if y_ref is None else jax.lax.stop_gradient(jnp.asarray(y_ref))
    held = jax.tree_util.tree_map(lambda x: jax.lax.stop_gradient(x) if eqx.is_inexact_array(x) else x, data)
    lin = physics_linearization(y_star, data, ed.linearize_window(y_star, held))
    adjoint = optx.ImplicitAdjoint(linear_solver=BandedHessian(n_frames=y_star.shape[0], bandwidth=2, batch_size=hessian_batch))
    kappa = jax.lax.stop_gradient(jnp.asarray(contact_shift, y_star.dtype))
    root, _ = adjoint.apply(_primal, _rewrite, (y_star, data, y_ref, lin, kappa), frozenset())
    return root


class ExactOutputs(NamedTuple):
    """The physical quantities of a window's unknowns (frames first), the exact dynamics'."""

    q: Array  # (T, nc)
    point_forces: Array  # (T, 2, M, 3) N
    chi: Array  # (T, 2, 6) per foot (fx, fy, fz, cop_x, cop_z, tau_y)
    generalized: Array  # (T, nc) M qdd + C + G - contact: torques on the actuated rows, residual on the root's


def exact_outputs(y: Float[Array, "T n"], data: ed.EditData) -> ExactOutputs:
    """Motion, point forces, per-foot wrench and generalized forces of the unknowns ``y`` under
    ``data``'s physics (MJX at ``y``'s motion; differentiable). The end frames' velocities and
    accelerations are the editor's one-sided copies: read the interior frames."""
    q, f_pts, chi, gen = ed.window_quantities(y, data)
    return ExactOutputs(q=q, point_forces=f_pts, chi=chi, generalized=gen)
