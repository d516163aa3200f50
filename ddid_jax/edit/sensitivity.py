"""Sensitivities of an edit's solution to its physical parameters (beyond the paper).

How much does the peak knee torque of an edited walk rise per kilogram of shoe, or the peak
required friction fall per unit of ``mu``? The edited motion ``y*(theta)`` is the minimiser of
the editing objective ``E(y, theta)`` (Eq. 23, :func:`ddid_jax.edit.editor.edit_residuals`) with
``theta`` the edit's physics: the friction coefficient, gravity and the added loads' masses
(:class:`EditParameters`). A scalar ``s(y*, theta)`` of the solution (a peak torque, a friction
ratio, a mean force: :func:`peak_torque`, :func:`peak_friction_ratio`,
:func:`mean_vertical_grf`, or any differentiable function of a
:class:`~ddid_jax.edit.editor.WindowOutput`) then has, by the implicit function theorem at the
stationary point ``grad_y E = 0``,

    ds/dtheta = d_theta s - (d_theta grad_y E)^T lambda,     (H + eps I) lambda = grad_y s,

with ``H`` the Hessian of ``E`` in ``y``. Nothing is differenced and the solve is not unrolled:
``H lambda`` is a Hessian-vector product (``jax.jvp`` of ``jax.grad``), solved by MINRES
(``H`` need not be definite) preconditioned with the Gauss-Newton matrix's banded Cholesky
(:func:`ddid_jax.solver.banded.normal_blocks`, the editor's own linear algebra); the mixed term
and the scalar's own dependence on ``theta`` are exact, forward mode over the few parameters
(``jax.jacfwd`` of the ``jax.jvp`` of ``E`` along ``lambda``, through the MJX dynamics).
``eps`` (the editor's anchor squared) keeps the directions no term reaches (an unloaded foot's
contact unknowns, padded frames) out of the solve.

Choices, where the paper is silent (it has no sensitivities):

* ``E`` is the editor's objective with the GMM prior as ``-log p(u)`` itself: the editor
  minimises it through its majoriser (:func:`ddid_jax.prior.gmm.majorizer_residual`, whose
  gradient is the same), so the editor's fixed points are its stationary points, and its Hessian
  includes the responsibilities' change.
* The prior is held: the local PCA models, the GMM and the input's own distance from its
  subspace are those the edit built (they come from the input motion and the database, not from
  the physics); the Eq. 14-17 body-weight scales follow ``theta`` (a heavier body or a stronger
  gravity scales the prior's forces and torques, as a re-run edit would).
* An added load's mass is varied as a point mass at the load's centre (its own inertia held):
  exactly the derivative in ``kg`` of a point-mass load.
* One window at a time (``window``): an earlier window's frames held in it stay held (a long
  clip's windows are chained; their sensitivities are those of each window's problem).
* ``H`` and ``grad_y s`` are those of the objective with the MJX quantities at their first-order
  model about the solution (:func:`ddid_jax.edit.editor.linearize_window`, exact there in value
  and first derivative): exact but for the dynamics' and kinematics' own curvature, which
  multiplies the physical and constraint residuals, small at a valid solution. The exact
  Hessian-vector product (forward over reverse through MJX) did not finish compiling in ten
  minutes on the 44-DOF body; this one compiles no MJX at all.
* ``refine_steps`` Newton steps (the same Hessian solves, each accepted only when the energy
  falls) first bring the editor's solution closer to stationarity; the gradient's norm before
  and after is reported.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
from jaxtyping import Array, Float

from ddid_jax.config import require_x64
from ddid_jax.contact import friction_basis
from ddid_jax.edit import editor as ed
from ddid_jax.errors import InputError
from ddid_jax.model.build import BodyModel
from ddid_jax.prior import gmm as gmm_mod
from ddid_jax.solver.banded import normal_blocks, schur_banded_solve

Scalar = Callable[[ed.WindowOutput, ed.EditData], Array]
"""A scalar of a window's solution: ``scalar(outputs, data) -> ()`` (differentiable)."""


class EditParameters(NamedTuple):
    """The physical parameters of an edit that a sensitivity is taken with respect to: the
    friction coefficient ``mu`` (), the gravity vector ``gravity`` (3,) m/s^2 and the masses
    ``added_kg`` (k,) of the edit's added loads (:attr:`ddid_jax.edit.editor.Edit.added_mass`,
    in order)."""

    mu: Array
    gravity: Array
    added_kg: Array


def edit_parameters(edit: ed.Edit, model: BodyModel) -> EditParameters:
    """The :class:`EditParameters` of ``edit`` (``model``: the edited body, for its gravity)."""
    return EditParameters(
        mu=jnp.asarray(float(edit.mu)), gravity=jnp.asarray(np.asarray(model.gravity, float)),
        added_kg=jnp.asarray([float(a.kg) for a in edit.added_mass], float).reshape(-1),
    )


def with_parameters(data: ed.EditData, edit: ed.Edit, params: EditParameters) -> ed.EditData:
    """``data`` (a window of the edit ``edit``) under the physics ``params``: the model's gravity
    and loads, the friction pyramid, and the Eq. 14-17 body-weight scales of the physical rows,
    the contact unknowns and the prior's force features. At ``edit_parameters(edit, data.model)``
    it is ``data`` itself (the loads' change is added to the edited model as point masses at
    their centres). Traceable in ``params``."""
    return _with(data, _loads(edit), params, jnp.asarray([float(a.kg) for a in edit.added_mass], float).reshape(-1))


def _loads(edit: ed.Edit) -> tuple[tuple[str, tuple[float, ...]], ...]:
    """The edit's loads as a static key (body, offset): all the compiled functions read of it."""
    return tuple((a.body, tuple(float(x) for x in a.offset)) for a in edit.added_mass)


def _with(data: ed.EditData, loads, params: EditParameters, kg0) -> ed.EditData:
    model = data.model.with_gravity(params.gravity)
    for (body, offset), kg, k0 in zip(loads, params.added_kg, kg0):
        model = model.with_added_mass(body, kg - k0, offset, None)
    clip = data.clip
    s = clip.scales
    mass = model.total_mass
    g = jnp.linalg.norm(params.gravity)
    ratio = g * mass / (s.gravity * s.mass)
    clip = clip._replace(
        row_scale=clip.row_scale * ratio, weight_scale=clip.weight_scale * ratio,
        scales=s._replace(mass=mass, gravity=g), basis=friction_basis(params.mu),
    )
    return eqx.tree_at(lambda d: (d.model, d.clip), data, (model, clip))


# ------------------------------------------------------------------------------------------------
# The objective and its derivatives
# ------------------------------------------------------------------------------------------------
def edit_energy(y: Float[Array, "T n"], data: ed.EditData, lin: ed.Linearization | None = None) -> Float[Array, ""]:
    """The editing objective of a window as one scalar: ``0.5 |r|^2`` of every term of
    :func:`~ddid_jax.edit.editor.edit_residuals` (the MJX quantities exact, or from their
    first-order model ``lin``) except the GMM prior, which enters as
    ``lambda_prior w_t (-log p(u_t))`` (the editor's majoriser has the same gradient; this has
    the true Hessian)."""
    r = ed.edit_residuals(y, data, lin)
    e = sum(0.5 * jnp.sum(v**2) for k, v in r.items() if k != "prior_gmm")
    _, _, u = ed.split_unknowns(ed.pinned_unknowns(y, data), data.model.nc, data.n_points)
    w = data.cfg.lambda_prior * data.prior_weight * data.valid
    nll = -jax.vmap(gmm_mod.log_density)(data.gmm, u)
    return e + jnp.sum(jnp.where(w > 0, w * nll, 0.0))


@jax.jit
def _gradient(y, data, lin):
    return jax.grad(edit_energy)(y, data, lin)


@jax.jit
def _energy(y, data, lin):
    return edit_energy(y, data, lin)


@jax.jit
def _hvp(y, data, lin, t, eps):
    return jax.jvp(lambda x: jax.grad(edit_energy)(x, data, lin), (y,), (t,))[1] + eps * t


@jax.jit
def _preconditioner(y, data, lin, eps):
    """The banded Gauss-Newton matrix of the residuals at ``y`` (the majoriser's for the GMM
    term), with ``eps`` on its diagonal: the blocks MINRES is preconditioned with."""
    f = lambda x: ed.edit_residuals(x, data, lin)  # noqa: E731
    r, lin_fn = jax.linearize(f, y)
    op = lx.FunctionLinearOperator(lin_fn, jax.ShapeDtypeStruct(y.shape, y.dtype))
    blocks, _ = normal_blocks(op, r, y.shape[0], 2)
    eye = jnp.eye(y.shape[1], dtype=y.dtype)
    return blocks.at[:, 0].add(eps * eye)


@jax.jit
def _precondition(blocks, x):
    return schur_banded_solve(blocks, x, blocks.shape[-1])


def hessian_solve(y, data: ed.EditData, lin: ed.Linearization, b, *, eps: float, tol: float = 1e-10,
                  max_iter: int = 200) -> tuple[np.ndarray, dict[str, Any]]:
    """``(H + eps I)^-1 b``, ``H`` the Hessian at ``y`` of :func:`edit_energy` with the MJX
    quantities at their first-order model ``lin`` (taken at ``y``): exact but for the curvature
    of the dynamics and kinematics themselves, which multiplies the physical and constraint
    residuals (small at a valid solution); compiling the exact one (forward over reverse
    through MJX) took over ten minutes on the 44-DOF body.

    By preconditioned MINRES (``scipy.sparse.linalg.minres``; the preconditioner the banded
    Gauss-Newton matrix's Cholesky solve), on Hessian-vector products (``jax.jvp`` of
    ``jax.grad``): ``H`` need not be positive definite (the GMM prior is not convex, and the
    first conjugate-gradient version met negative curvature within 20 iterations on the
    library walk with a 10 kg shoe, stalling at a 1.3 % residual). Stops at a relative residual
    ``tol`` or after ``max_iter`` iterations. Returns the solution and ``{"iterations",
    "relative_residual", "minres_flag"}``."""
    from scipy.sparse.linalg import LinearOperator, minres

    y = jnp.asarray(y)
    b = np.asarray(b, float)
    shape = b.shape
    blocks = _preconditioner(y, data, lin, eps)
    n = b.size
    hvp = lambda v: np.asarray(_hvp(y, data, lin, jnp.asarray(v.reshape(shape)), eps)).ravel()  # noqa: E731
    pre = lambda v: np.asarray(_precondition(blocks, jnp.asarray(v.reshape(shape)))).ravel()  # noqa: E731
    count = [0]

    def tick(_):
        count[0] += 1

    x, flag = minres(LinearOperator((n, n), matvec=hvp, dtype=float), b.ravel(), rtol=tol, maxiter=max_iter,
                     M=LinearOperator((n, n), matvec=pre, dtype=float), callback=tick)
    bnorm = max(float(np.linalg.norm(b)), 1e-300)
    rel = float(np.linalg.norm(b.ravel() - hvp(x))) / bnorm
    return x.reshape(shape), {"iterations": count[0], "relative_residual": rel, "minres_flag": int(flag)}


def refine(y, data: ed.EditData, *, steps: int, eps: float, tol: float = 1e-10) -> tuple[np.ndarray, list[dict[str, float]]]:
    """Up to ``steps`` Newton steps on :func:`edit_energy` from ``y`` (each the solve of
    :func:`hessian_solve` with the model re-taken at the current unknowns, or the Gauss-Newton
    step where that is not a descent direction; halved until the exact energy falls, at most 8
    times); stops when the gradient's norm is below ``tol``
    times its first value. Returns the unknowns and a log (energy and gradient norm after each
    step)."""
    y = jnp.asarray(y)
    lin = ed.linearize_window(y, data)
    e = float(_energy(y, data, lin))
    g = _gradient(y, data, lin)
    g0 = float(jnp.linalg.norm(g))
    log = [{"energy": e, "gradient_norm": g0}]
    for _ in range(steps):
        if float(jnp.linalg.norm(g)) <= tol * max(g0, 1e-300):
            break
        dy, info = hessian_solve(y, data, lin, g, eps=eps, max_iter=50)
        if not float(jnp.vdot(jnp.asarray(dy), g)) > 0:  # not a descent direction: Gauss-Newton's
            dy = np.asarray(_precondition(_preconditioner(y, data, lin, eps), g))
        step = 1.0
        for _ in range(9):
            y_new = y - step * jnp.asarray(dy)
            lin_new = ed.linearize_window(y_new, data)
            e_new = float(_energy(y_new, data, lin_new))
            if np.isfinite(e_new) and e_new <= e:
                break
            step *= 0.5
        else:
            break
        y, e, lin = y_new, e_new, lin_new
        g = _gradient(y, data, lin)
        log.append({"energy": e, "gradient_norm": float(jnp.linalg.norm(g)), "step": step, "hessian_iterations": info["iterations"]})
    return np.asarray(y), log


# ------------------------------------------------------------------------------------------------
# Scalars of a solution
# ------------------------------------------------------------------------------------------------
def _frames(data: ed.EditData) -> Array:
    """Real interior frames (those with a physics residual) as a (T,) bool."""
    return jnp.concatenate([jnp.zeros(1), data.interior, jnp.zeros(1)]) > 0


@dataclasses.dataclass(frozen=True)
class PeakTorque:
    """The largest ``sign * torque`` (N m, or N for a translational coordinate) of
    ``coordinate`` over the window's real interior frames (its derivative: the peak frame's)."""

    coordinate: str
    sign: float = 1.0

    def __call__(self, out: ed.WindowOutput, data: ed.EditData) -> Array:
        names = data.model.coordinate_names
        if self.coordinate not in names:
            raise InputError(f"unknown coordinate {self.coordinate!r}; the model's: {', '.join(names)}")
        i = names.index(self.coordinate)
        return jnp.max(jnp.where(_frames(data), self.sign * out.generalized[:, i], -jnp.inf))


@dataclasses.dataclass(frozen=True)
class PeakFrictionRatio:
    """The largest ``|F_horizontal| / F_vertical`` of foot ``foot`` (0 right, 1 left) over the
    frames it carries more than ``load_threshold_n`` (N)."""

    foot: int
    load_threshold_n: float = 20.0

    def __call__(self, out: ed.WindowOutput, data: ed.EditData) -> Array:
        f = out.chi[:, self.foot, :3]
        up = f[:, 1]
        horiz = jnp.sqrt(f[:, 0] ** 2 + f[:, 2] ** 2 + 1e-24)
        loaded = _frames(data) & (up > self.load_threshold_n)
        return jnp.max(jnp.where(loaded, horiz / jnp.where(loaded, up, 1.0), -jnp.inf))


@dataclasses.dataclass(frozen=True)
class MeanVerticalGRF:
    """The mean over the window's real interior frames of both feet's vertical force (N)."""

    def __call__(self, out: ed.WindowOutput, data: ed.EditData) -> Array:
        m = _frames(data)
        return jnp.sum(jnp.where(m, out.chi[:, :, 1].sum(1), 0.0)) / jnp.sum(m)


def peak_torque(coordinate: str, sign: float = 1.0) -> PeakTorque:
    """:class:`PeakTorque` of ``coordinate``."""
    return PeakTorque(coordinate, float(sign))


def peak_friction_ratio(foot: int, load_threshold_n: float = 20.0) -> PeakFrictionRatio:
    """:class:`PeakFrictionRatio` of foot ``foot``."""
    return PeakFrictionRatio(int(foot), float(load_threshold_n))


def mean_vertical_grf() -> MeanVerticalGRF:
    """:class:`MeanVerticalGRF`."""
    return MeanVerticalGRF()


# ------------------------------------------------------------------------------------------------
# The sensitivity
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Sensitivity:
    """``value`` of the scalar at the solution and its ``gradient`` (an :class:`EditParameters`
    of derivatives: per unit of mu, per m/s^2 of each gravity component, per kg of each load);
    ``solve`` the MINRES record, ``refine`` the Newton log, ``y`` the unknowns the
    sensitivity was taken at."""

    value: float
    gradient: EditParameters
    solve: dict[str, Any]
    refine: list[dict[str, float]]
    y: np.ndarray


def scalar_at(y, data: ed.EditData, scalar: Scalar, lin: ed.Linearization | None = None) -> Array:
    """``scalar`` of the window's solution ``y`` (exact MJX outputs, or those of the model ``lin``)."""
    return scalar(ed.window_solution(y, data, lin), data)


@functools.partial(jax.jit, static_argnames="scalar")
def _scalar_and_gradient(y, data, lin, scalar):
    """The scalar and its gradient in ``y`` (through the first-order model ``lin`` taken at
    ``y``: exact there, with no reverse pass through MJX)."""
    return jax.value_and_grad(scalar_at)(y, data, scalar, lin)


@functools.partial(jax.jit, static_argnames="loads")
def _mixed_gradient(params, y, lam, data, loads, kg0):
    """``d_theta (lam . grad_y E(y, theta))`` at fixed ``y`` and ``lam``: exact, forward mode
    over the few parameters (``jax.jacfwd`` of the ``jax.jvp`` along ``lam`` through the MJX
    dynamics). It does not depend on the scalar (only through ``lam``), so one compilation
    serves every scalar of an edit's kind."""

    def mixed(p):
        d = _with(data, loads, p, kg0)
        return jax.jvp(lambda x: edit_energy(x, d), (y,), (lam,))[1]

    return jax.jacfwd(mixed)(params)


@functools.partial(jax.jit, static_argnames=("loads", "scalar"))
def _direct_gradient(params, y, data, loads, kg0, scalar):
    """``d_theta s(y, theta)`` at fixed ``y`` (forward mode, first order through MJX)."""
    return jax.jacfwd(lambda p: scalar_at(y, _with(data, loads, p, kg0), scalar))(params)


def _check(window: ed.EditWindow | None, scalar) -> None:
    if window is None:
        raise InputError("the edit result has no window to differentiate (run edit_motion of this version)")
    if not callable(scalar):
        raise InputError(f"scalar must be a function (outputs, data) -> scalar, got {scalar!r}")


def window_sensitivity(y, data: ed.EditData, edit: ed.Edit, scalar: Scalar, *, params: EditParameters | None = None,
                       refine_steps: int = 2, tol: float = 1e-10, max_iter: int = 200) -> Sensitivity:
    """:class:`Sensitivity` of ``scalar`` at the solution ``y`` of one window's problem ``data``
    of the edit ``edit`` (the module's docstring says how)."""
    require_x64("window_sensitivity")
    loads = _loads(edit)
    kg0 = jnp.asarray([float(a.kg) for a in edit.added_mass], float).reshape(-1)
    params = edit_parameters(edit, data.model) if params is None else params
    base = data
    data = _with(base, loads, params, kg0)
    eps = float(data.ecfg.anchor) ** 2
    y, log = refine(y, data, steps=refine_steps, eps=eps) if refine_steps else (np.asarray(y), [])
    y = jnp.asarray(y)
    lin = ed.linearize_window(y, data)
    value, grad_y = _scalar_and_gradient(y, data, lin, scalar)
    lam, info = hessian_solve(y, data, lin, grad_y, eps=eps, tol=tol, max_iter=max_iter)
    mixed = _mixed_gradient(params, y, jnp.asarray(lam), base, loads, kg0)
    direct = _direct_gradient(params, y, base, loads, kg0, scalar)
    gradient = jax.tree_util.tree_map(lambda a, b: a - b, direct, mixed)
    if not np.isfinite(float(value)):
        raise InputError("the scalar is not finite at the solution (no frame qualifies: a foot never loaded?)")
    return Sensitivity(value=float(value), gradient=jax.tree_util.tree_map(np.asarray, gradient), solve=info,
                       refine=log, y=np.asarray(y))


def edit_sensitivities(result: ed.EditResult, scalar: Scalar, *, window: int = 0, refine_steps: int = 2,
                       tol: float = 1e-10, max_iter: int = 200) -> Sensitivity:
    """The sensitivity of ``scalar`` of an edit's solution (``result`` of
    :func:`ddid_jax.edit.editor.edit_motion`, window ``window``) to the edit's physics
    (:class:`EditParameters`: ``mu``, ``gravity``, each added load's ``kg``), by implicit
    differentiation of the editing objective's stationarity (module docstring).

    Example: ``edit_sensitivities(r, peak_torque("knee_angle_r")).gradient.added_kg[0]`` is the
    peak right knee torque's rise per kg of the edit's first load (N m / kg).
    """
    win = result.windows[window] if 0 <= window < len(result.windows) else None
    _check(win, scalar)
    return window_sensitivity(win.y, win.data, result.edit, scalar, refine_steps=refine_steps, tol=tol, max_iter=max_iter)


__all__ = [
    "EditParameters", "Sensitivity", "edit_energy", "edit_parameters", "edit_sensitivities", "hessian_solve",
    "MeanVerticalGRF", "PeakFrictionRatio", "PeakTorque", "mean_vertical_grf", "peak_friction_ratio", "peak_torque", "refine",
    "scalar_at", "window_sensitivity", "with_parameters",
]
