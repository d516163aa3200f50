"""The evaluation metrics of DESIGN.md ("Ground truth and metrics"), one function each.

Every score compares an estimate with the **measured** force plates, time-aligned to the
kinematics (``derived['chi_aligned']``), never with the reconciled values; the ground-truth joint
torques are inverse dynamics with the reconciled contact (``derived['tau']`` on the actuated
coordinates). Arrays are host-side numpy, ``chi`` is ``(T, 2, 6)`` per foot ``("r", "l")`` in
``CHI_FIELDS = (fx, fy, fz, cop_x, cop_z, tau_y)``, ground frame +Y up.

Which frames count
------------------
``mask`` (T, 2) marks the scored foot-frames: measured by a plate and not unmeasured support
(e.g. ``measured_checked & ~unmeasured_support[:, None]``). Per-foot metrics (force, COP, free
moment, friction) average over the True entries of ``mask``. Per-frame metrics (joint torques,
root residual) use the frames where *both* feet are scored, ``mask.all(axis=1)``: the torques
and the root residual depend on the contact of both feet, and DESIGN.md leaves frames with
unmeasured support out of every score. A metric over an empty set of frames is NaN.

Choices the definitions leave open (stated once, used everywhere)
-----------------------------------------------------------------
* Body weight ``BW = m |g|`` with ``g`` the model's gravity; ``m`` the body mass in kg.
* ``grf_err_n_per_kg``: mean over scored foot-frames of ``||F_est - F_gt||_2`` (3-D), / m.
  Unloaded feet count: estimating zero force on a swing foot is part of the task.
* ``vgrf_rmse_pct_bw``: root mean square over all scored foot-frames (both feet pooled) of
  ``fy_est - fy_gt``, in % BW.
* ``cop_err_cm``: mean ``||cop_est - cop_gt||_2`` over the floor-plane coordinates
  ``(cop_x, cop_z)``, over scored foot-frames whose measured vertical force exceeds 5 % BW, cm.
* ``free_moment_rmse_n_m_per_kg``: RMS over scored foot-frames of ``tau_y_est - tau_y_gt``, / m
  (the measured free moment is 0 on an unloaded foot).
* ``tau_rmse_n_m_per_kg``: RMS over scored frames and every actuated coordinate of
  ``tau_est - tau_gt``, / m; ``tau_hka_rmse_n_m_per_kg`` the same over the actuated coordinates
  whose names contain ``hip``, ``knee`` or ``ankle``; per joint in ``tau_rmse_per_joint``.
  (Every actuated coordinate of the dev models is rotational, so these are N m / kg.)
* ``root_residual_pct_bw``: ``sqrt(mean_t ||r_F(t)||^2) / BW`` in %, ``r_F`` the root rows of
  Eq. 3 that belong to translational root coordinates (``model.coordinate_kinds``), i.e. the
  residual *force* of the root (the root rotations carry moments).
* ``root_residual_support_pct_bw`` (beyond DESIGN.md): the same over the frames where the
  estimate loads a foot, i.e. without the flight frames whose residual no contact can remove.
* ``friction_violation_frac``: among scored foot-frames whose estimated force is nonzero
  (``||F_est|| > contact_eps_n``), the fraction with ``|F_horizontal| > mu F_vertical + tol_n``
  or ``F_vertical < -tol_n`` (mu = 0.8, ``tol_n`` = 1e-6 N for round-off).
* ``seconds_per_frame``: solve wall time / number of frames solved (T); compile time apart.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
from jaxtyping import Bool, Float

from ddid_jax.dynamics.wrench import chi_to_wrench
from ddid_jax.errors import InputError
from ddid_jax.constants import STANDARD_GRAVITY

__all__ = [
    "COVERAGE_KINDS",
    "COVERAGE_LEVELS",
    "band_coverage",
    "band_errors",
    "coverage_scores",
    "external_coronal_moment",
    "COP_MIN_LOAD_BW",
    "FRICTION_MU",
    "FRICTION_TOL_N",
    "CONTACT_EPS_N",
    "MEDIAN_KEYS",
    "MEDIAN_LOAD_N",
    "METRIC_KEYS",
    "HKA_KEYWORDS",
    "body_weight",
    "cop_err_cm",
    "frame_medians",
    "free_moment_rmse_n_m_per_kg",
    "friction_violation_frac",
    "grf_err_n_per_kg",
    "hka_columns",
    "root_force_rows",
    "root_residual_pct_bw",
    "score_trial",
    "seconds_per_frame",
    "tau_rmse_n_m_per_kg",
    "tau_rmse_per_joint",
    "vgrf_rmse_pct_bw",
]

UP = 1  # chi's vertical force is fy (OpenSim ground frame, +Y up)
FORCE = slice(0, 3)
COP = slice(3, 5)
FREE_MOMENT = 5

COP_MIN_LOAD_BW = 0.05
"""COP errors count only where the measured foot carries more than this many body weights."""
FRICTION_MU = 0.8
"""Friction coefficient of the data acquisition environment (paper Sec. 5.4)."""
FRICTION_TOL_N = 1e-6
"""Round-off tolerance of the friction-cone test, N."""
CONTACT_EPS_N = 1e-6
"""An estimated force with norm above this counts as contact (friction test), N."""
HKA_KEYWORDS = ("hip", "knee", "ankle")

METRIC_KEYS = (
    "grf_err_n_per_kg",
    "vgrf_rmse_pct_bw",
    "cop_err_cm",
    "free_moment_rmse_n_m_per_kg",
    "tau_rmse_n_m_per_kg",
    "tau_hka_rmse_n_m_per_kg",
    "root_residual_pct_bw",
    "friction_violation_frac",
    "seconds_per_frame",
)
"""The metric keys of DESIGN.md, in its order."""

MEDIAN_KEYS = tuple(f"{k}_median" for k in METRIC_KEYS if k not in ("friction_violation_frac", "seconds_per_frame"))
"""Beside each error metric of :data:`METRIC_KEYS` (a mean or an RMS over scored frames), the
median over the same frames of the same per-frame error, so that a few wild frames cannot carry
a comparison unseen (issue 14): ``grf_err_n_per_kg_median`` is the median of
``||F_est - F_gt|| / m``, ``vgrf_rmse_pct_bw_median`` of the vertical force's ``|error|`` (% BW)
and ``free_moment_rmse_n_m_per_kg_median`` of ``|error| / m``, each over the scored foot-frames
that carry load in the plates or in the estimate (vertical force above
:data:`MEDIAN_LOAD_N`: a foot in the air in both is an exact zero that would make the median of
a running trial 0), ``cop_err_cm_median`` of the COP distance (loaded feet, as the mean),
``tau_rmse_n_m_per_kg_median`` and
``tau_hka_rmse_n_m_per_kg_median`` of a frame's RMS over the joints (/ m), and
``root_residual_pct_bw_median`` of a frame's ``||r_F|| / BW`` (%)."""

_NAN = float("nan")


# ------------------------------------------------------------------------------------------------
# Validation helpers
# ------------------------------------------------------------------------------------------------
def _chi(x: Any, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 3 or a.shape[1:] != (2, 6):
        raise InputError(f"{name} must be (T, 2, 6), got shape {a.shape}")
    if not np.isfinite(a).all():
        raise InputError(f"{name} has non-finite values")
    return a


def _mask(x: Any, T: int, name: str = "mask") -> np.ndarray:
    m = np.asarray(x)
    if m.shape != (T, 2) or m.dtype != bool:
        raise InputError(f"{name} must be a (T, 2) = ({T}, 2) bool array, got {m.dtype} {m.shape}")
    return m


def _frame_mask(x: Any, T: int) -> np.ndarray:
    m = np.asarray(x)
    if m.dtype != bool or m.shape not in ((T,), (T, 2)):
        raise InputError(f"frame mask must be (T,) or (T, 2) bool with T = {T}, got {m.dtype} {m.shape}")
    return m.all(axis=1) if m.ndim == 2 else m


def _positive(x: float, name: str) -> float:
    v = float(x)
    if not (v > 0 and math.isfinite(v)):
        raise InputError(f"{name} must be a positive number, got {x}")
    return v


def _pair(a: Any, b: Any, names: tuple[str, str]) -> tuple[np.ndarray, np.ndarray]:
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if x.shape != y.shape:
        raise InputError(f"{names[0]} {x.shape} and {names[1]} {y.shape} differ in shape")
    return x, y


def _mean(x: np.ndarray) -> float:
    return float(np.mean(x)) if x.size else _NAN


MEDIAN_LOAD_N = 20.0
"""A foot-frame enters the contact medians when the plates or the estimate load it above this
(the contact labels' threshold)."""


def _median(x: np.ndarray) -> float:
    return float(np.median(x)) if x.size else _NAN


def frame_medians(
    chi_est: Float[np.ndarray, "T 2 6"],
    tau_est: Float[np.ndarray, "T na"],
    chi_gt: Float[np.ndarray, "T 2 6"],
    tau_gt: Float[np.ndarray, "T na"],
    mask: Bool[np.ndarray, "T 2"],
    mass_kg: float,
    body_weight_n: float,
    root_residual: Float[np.ndarray, "T nr"],
    force_rows: Sequence[int],
    hka: Sequence[int],
    cop_min_load_bw: float = COP_MIN_LOAD_BW,
) -> dict[str, float]:
    """The :data:`MEDIAN_KEYS` of one trial: medians over its scored frames of the per-frame
    errors whose mean or RMS the :data:`METRIC_KEYS` are."""
    e, g = _chi(chi_est, "chi_est"), _chi(chi_gt, "chi_gt")
    _pair(e, g, ("chi_est", "chi_gt"))
    m = _mask(mask, e.shape[0])
    fm = m.all(axis=1)
    mass, bw = _positive(mass_kg, "mass_kg"), _positive(body_weight_n, "body_weight_n")
    te, tg = _pair(tau_est, tau_gt, ("tau_est", "tau_gt"))
    loaded = m & (g[..., UP] > cop_min_load_bw * bw)
    active = m & ((g[..., UP] > MEDIAN_LOAD_N) | (e[..., UP] > MEDIAN_LOAD_N))
    dt = (te - tg)[fm]
    hka = np.asarray(hka, dtype=int)
    r = np.asarray(root_residual, dtype=np.float64)[fm][:, np.asarray(force_rows, dtype=int)]
    return {
        "grf_err_n_per_kg_median": _median(np.linalg.norm(e[..., FORCE] - g[..., FORCE], axis=-1)[active]) / mass,
        "vgrf_rmse_pct_bw_median": 100.0 * _median(np.abs(e[..., UP] - g[..., UP])[active]) / bw,
        "cop_err_cm_median": 100.0 * _median(np.linalg.norm(e[..., COP] - g[..., COP], axis=-1)[loaded]),
        "free_moment_rmse_n_m_per_kg_median": _median(np.abs(e[..., FREE_MOMENT] - g[..., FREE_MOMENT])[active]) / mass,
        "tau_rmse_n_m_per_kg_median": _median(np.sqrt(np.mean(dt**2, axis=1))) / mass if dt.shape[1] else _NAN,
        "tau_hka_rmse_n_m_per_kg_median": (_median(np.sqrt(np.mean(dt[:, hka] ** 2, axis=1))) / mass
                                           if hka.size else _NAN),
        "root_residual_pct_bw_median": 100.0 * _median(np.linalg.norm(r, axis=-1)) / bw,
    }


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else _NAN


def body_weight(mass_kg: float, gravity: float | Sequence[float] = STANDARD_GRAVITY) -> float:
    """``m |g|`` in N (``gravity`` a magnitude or a vector)."""
    return _positive(mass_kg, "mass_kg") * float(np.linalg.norm(np.atleast_1d(gravity)))


# ------------------------------------------------------------------------------------------------
# Contact metrics (per foot-frame)
# ------------------------------------------------------------------------------------------------
def grf_err_n_per_kg(
    chi_est: Float[np.ndarray, "T 2 6"],
    chi_gt: Float[np.ndarray, "T 2 6"],
    mask: Bool[np.ndarray, "T 2"],
    mass_kg: float,
) -> float:
    """Mean over scored foot-frames of ``||F_est - F_gt||_2``, divided by body mass (N/kg)."""
    e, g = _chi(chi_est, "chi_est"), _chi(chi_gt, "chi_gt")
    _pair(e, g, ("chi_est", "chi_gt"))
    m = _mask(mask, e.shape[0])
    err = np.linalg.norm(e[..., FORCE] - g[..., FORCE], axis=-1)
    return _mean(err[m]) / _positive(mass_kg, "mass_kg")


def vgrf_rmse_pct_bw(
    chi_est: Float[np.ndarray, "T 2 6"],
    chi_gt: Float[np.ndarray, "T 2 6"],
    mask: Bool[np.ndarray, "T 2"],
    body_weight_n: float,
) -> float:
    """RMSE of the vertical force over scored foot-frames (feet pooled), % of body weight."""
    e, g = _chi(chi_est, "chi_est"), _chi(chi_gt, "chi_gt")
    _pair(e, g, ("chi_est", "chi_gt"))
    m = _mask(mask, e.shape[0])
    return 100.0 * _rms((e[..., UP] - g[..., UP])[m]) / _positive(body_weight_n, "body_weight_n")


def cop_err_cm(
    chi_est: Float[np.ndarray, "T 2 6"],
    chi_gt: Float[np.ndarray, "T 2 6"],
    mask: Bool[np.ndarray, "T 2"],
    body_weight_n: float,
    min_load_bw: float = COP_MIN_LOAD_BW,
) -> float:
    """Mean floor-plane COP distance (cm) where the measured foot carries > ``min_load_bw`` BW."""
    e, g = _chi(chi_est, "chi_est"), _chi(chi_gt, "chi_gt")
    _pair(e, g, ("chi_est", "chi_gt"))
    m = _mask(mask, e.shape[0]) & (g[..., UP] > min_load_bw * _positive(body_weight_n, "body_weight_n"))
    d = np.linalg.norm(e[..., COP] - g[..., COP], axis=-1)
    return 100.0 * _mean(d[m])


def free_moment_rmse_n_m_per_kg(
    chi_est: Float[np.ndarray, "T 2 6"],
    chi_gt: Float[np.ndarray, "T 2 6"],
    mask: Bool[np.ndarray, "T 2"],
    mass_kg: float,
) -> float:
    """RMSE of the free moment about the vertical over scored foot-frames, / body mass."""
    e, g = _chi(chi_est, "chi_est"), _chi(chi_gt, "chi_gt")
    _pair(e, g, ("chi_est", "chi_gt"))
    m = _mask(mask, e.shape[0])
    return _rms((e[..., FREE_MOMENT] - g[..., FREE_MOMENT])[m]) / _positive(mass_kg, "mass_kg")


def friction_violation_frac(
    chi_est: Float[np.ndarray, "T 2 6"],
    mask: Bool[np.ndarray, "T 2"],
    mu: float = FRICTION_MU,
    tol_n: float = FRICTION_TOL_N,
    contact_eps_n: float = CONTACT_EPS_N,
) -> float:
    """Fraction of scored estimated-contact foot-frames whose force leaves the friction cone.

    Contact frames: ``||F_est|| > contact_eps_n``. Violation: ``|F_h| > mu F_v + tol_n`` or
    ``F_v < -tol_n``.
    """
    e = _chi(chi_est, "chi_est")
    m = _mask(mask, e.shape[0])
    f = e[..., FORCE]
    fv = f[..., UP]
    fh = np.linalg.norm(np.delete(f, UP, axis=-1), axis=-1)
    active = m & (np.linalg.norm(f, axis=-1) > contact_eps_n)
    bad = (fh > mu * fv + tol_n) | (fv < -tol_n)
    return _mean(bad[active].astype(np.float64))


# ------------------------------------------------------------------------------------------------
# Per-frame metrics
# ------------------------------------------------------------------------------------------------
def tau_rmse_n_m_per_kg(
    tau_est: Float[np.ndarray, "T na"],
    tau_gt: Float[np.ndarray, "T na"],
    frame_mask: Bool[np.ndarray, " T"],
    mass_kg: float,
    columns: Sequence[int] | None = None,
) -> float:
    """RMSE over scored frames and the given columns (default all) of ``tau_est - tau_gt``, / m.

    ``frame_mask`` is (T,), or (T, 2) reduced with ``all(axis=1)``.
    """
    e, g = _pair(tau_est, tau_gt, ("tau_est", "tau_gt"))
    if e.ndim != 2:
        raise InputError(f"tau must be (T, na), got shape {e.shape}")
    fm = _frame_mask(frame_mask, e.shape[0])
    cols = np.arange(e.shape[1]) if columns is None else np.asarray(columns, dtype=int)
    if cols.size == 0:
        return _NAN
    return _rms((e - g)[fm][:, cols]) / _positive(mass_kg, "mass_kg")


def tau_rmse_per_joint(
    tau_est: Float[np.ndarray, "T na"],
    tau_gt: Float[np.ndarray, "T na"],
    frame_mask: Bool[np.ndarray, " T"],
    mass_kg: float,
    names: Sequence[str],
) -> dict[str, float]:
    """``{coordinate: RMSE / m}`` for each column of tau (names in column order)."""
    e, _ = _pair(tau_est, tau_gt, ("tau_est", "tau_gt"))
    if e.ndim != 2 or len(names) != e.shape[1]:
        raise InputError(f"tau has {e.shape[-1]} columns but {len(names)} names were given")
    return {
        str(n): tau_rmse_n_m_per_kg(tau_est, tau_gt, frame_mask, mass_kg, [j]) for j, n in enumerate(names)
    }


def hka_columns(names: Sequence[str], keywords: Sequence[str] = HKA_KEYWORDS) -> list[int]:
    """Indices of the names that contain one of ``keywords`` (hip, knee, ankle)."""
    return [j for j, n in enumerate(names) if any(k in n for k in keywords)]


def root_force_rows(model: Any) -> list[int]:
    """Rows of ``root_residual`` (ordered as ``model.root_index``) that are root *translations*."""
    return [k for k, i in enumerate(model.root_index) if model.coordinate_kinds[i] == "translational"]


def root_residual_pct_bw(
    root_residual: Float[np.ndarray, "T nr"],
    frame_mask: Bool[np.ndarray, " T"],
    force_rows: Sequence[int],
    body_weight_n: float,
) -> float:
    """``sqrt(mean_t ||r_F(t)||^2) / BW`` in %, ``r_F`` = ``root_residual[:, force_rows]``."""
    r = np.asarray(root_residual, dtype=np.float64)
    if r.ndim != 2:
        raise InputError(f"root_residual must be (T, nr), got shape {r.shape}")
    rows = np.asarray(force_rows, dtype=int)
    if rows.size == 0:
        raise InputError("no translational root coordinate: the root force residual is undefined")
    fm = _frame_mask(frame_mask, r.shape[0])
    sq = np.sum(np.square(r[fm][:, rows]), axis=-1)
    return 100.0 * (float(np.sqrt(np.mean(sq))) if sq.size else _NAN) / _positive(body_weight_n, "body_weight_n")


def seconds_per_frame(solve_seconds: float, n_frames: int) -> float:
    """Solve wall time per frame (s)."""
    if int(n_frames) <= 0:
        raise InputError(f"n_frames must be positive, got {n_frames}")
    return float(solve_seconds) / int(n_frames)


COVERAGE_LEVELS: dict[str, float] = {"coverage_68": 0.9944578832097535, "coverage_95": 1.959963984540054}
"""The central intervals scored by :func:`band_coverage`: ``mean +- z std``, with ``z`` the
standard normal quantiles of a 68.27 % and a 95 % two-sided interval."""

COVERAGE_KINDS: tuple[str, ...] = ("vertical_force", "horizontal_force", "cop", "free_moment", "torque")
"""The kinds :func:`band_coverage` scores (``torque`` only with the torques' bands)."""


def band_errors(
    chi_est: Float[np.ndarray, "T 2 6"],
    chi_std: Float[np.ndarray, "T 2 6"],
    chi_gt: Float[np.ndarray, "T 2 6"],
    mask: Bool[np.ndarray, "T 2"],
    loaded: Bool[np.ndarray, "T 2"] | None,
    body_weight_n: float,
    *,
    tau_est: Float[np.ndarray, "T na"] | None = None,
    tau_std: Float[np.ndarray, "T na"] | None = None,
    tau_gt: Float[np.ndarray, "T na"] | None = None,
    cop_min_load_bw: float = COP_MIN_LOAD_BW,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{kind: (|estimate - measured|, std)}`` over the values the band scores count (the one
    definition of which values those are, for :func:`band_coverage` and the bands' calibration).

    The scored foot-frames (``mask``) that the estimate loads (``loaded``: its contact labels; an
    unloaded foot's zero force is a label, not an estimate with a spread; None: the feet whose
    force bands are above 0; a foot-frame without a band, NaN, is left out), each component on
    its own: ``vertical_force`` fy; ``horizontal_force`` fx and fz; ``cop`` cop_x and cop_z where
    the plate also carries more than ``cop_min_load_bw`` BW (as :func:`cop_err_cm`);
    ``free_moment`` tau_y; and, given the torques and their bands, ``torque`` every joint torque
    the contact reaches (its band above 0) on the frames where both feet are scored.
    """
    e, g = _chi(chi_est, "chi_est"), _chi(chi_gt, "chi_gt")
    sd = np.asarray(chi_std, np.float64)  # NaN allowed: frames without a band
    if not (e.shape == g.shape == sd.shape):
        raise InputError(f"chi_est {e.shape}, chi_std {sd.shape} and chi_gt {g.shape} differ in shape")
    T = e.shape[0]
    if loaded is None:
        loaded = (sd[..., FORCE] > 0).any(axis=-1)
    m = _mask(mask, T) & _mask(loaded, T, "loaded") & np.isfinite(sd).all(axis=-1)  # NaN: no band there
    cop_m = m & (g[..., UP] > cop_min_load_bw * _positive(body_weight_n, "body_weight_n"))
    err = np.abs(e - g)
    pick = lambda cols, where: (err[..., cols][where].ravel(), sd[..., cols][where].ravel())  # noqa: E731
    out = {
        "vertical_force": pick(UP, m),
        "horizontal_force": pick([0, 2], m),
        "cop": pick([3, 4], cop_m),
        "free_moment": pick(FREE_MOMENT, m),
    }
    if tau_est is not None and tau_std is not None and tau_gt is not None:
        te, tg = _pair(tau_est, tau_gt, ("tau_est", "tau_gt"))
        ts = np.asarray(tau_std, np.float64)
        # torques the contact reaches (a band above 0; the others follow from the kinematics alone)
        where = _mask(mask, T).all(axis=1)[:, None] & (ts > 0)
        out["torque"] = (np.abs(te - tg)[where], ts[where])
    return out


def band_coverage(
    chi_est: Float[np.ndarray, "T 2 6"],
    chi_std: Float[np.ndarray, "T 2 6"],
    chi_gt: Float[np.ndarray, "T 2 6"],
    mask: Bool[np.ndarray, "T 2"],
    loaded: Bool[np.ndarray, "T 2"] | None,
    body_weight_n: float,
    z: float,
    *,
    counts: bool = False,
    **kw,
) -> dict[str, float] | dict[str, int]:
    """Fraction of measured values inside the estimate's interval ``est +- z std``, per kind,
    over the values of :func:`band_errors` (its arguments; with ``counts``: how many values each
    fraction is over, for pooling over trials). NaN for a kind with nothing to count."""
    out = {}
    for kind, (err, sd) in band_errors(chi_est, chi_std, chi_gt, mask, loaded, body_weight_n, **kw).items():
        out[kind] = int(err.size) if counts else (float(np.mean(err <= z * sd)) if err.size else _NAN)
    return out


def coverage_scores(
    chi_est: Float[np.ndarray, "T 2 6"],
    chi_std: Float[np.ndarray, "T 2 6"],
    chi_gt: Float[np.ndarray, "T 2 6"],
    mask: Bool[np.ndarray, "T 2"],
    loaded: Bool[np.ndarray, "T 2"] | None,
    body_weight_n: float,
    **kw,
) -> dict[str, dict]:
    """The band scores of one estimate: ``coverage_68`` and ``coverage_95`` (:func:`band_coverage`
    at :data:`COVERAGE_LEVELS`) and ``coverage_values`` (how many values each is over)."""
    args = (chi_est, chi_std, chi_gt, mask, loaded, body_weight_n)
    out = {key: band_coverage(*args, z, **kw) for key, z in COVERAGE_LEVELS.items()}
    out["coverage_values"] = band_coverage(*args, 1.0, counts=True, **kw)
    return out


# ------------------------------------------------------------------------------------------------
# One trial
# ------------------------------------------------------------------------------------------------
def score_trial(
    chi_est: Float[np.ndarray, "T 2 6"],
    tau_est: Float[np.ndarray, "T na"],
    chi_gt: Float[np.ndarray, "T 2 6"],
    tau_gt: Float[np.ndarray, "T na"],
    mask: Bool[np.ndarray, "T 2"],
    mass_kg: float,
    model: Any,
    root_residual: Float[np.ndarray, "T nr"],
    solve_seconds: float,
    *,
    compile_seconds: float | None = None,
    mu: float = FRICTION_MU,
    cop_min_load_bw: float = COP_MIN_LOAD_BW,
) -> dict[str, Any]:
    """Every DESIGN.md metric of one solved trial.

    Args:
        chi_est: (T, 2, 6) estimated contact.
        tau_est: (T, na) estimated joint torques on ``model.actuated_index``.
        chi_gt: (T, 2, 6) measured contact, time-aligned (``derived['chi_aligned']``).
        tau_gt: (T, na) ground-truth torques on the actuated coordinates
            (``derived['tau'][:, model.actuated_index]``).
        mask: (T, 2) scored foot-frames (measured, not unmeasured support).
        mass_kg: body mass.
        model: the :class:`~ddid_jax.model.build.BodyModel` (names, kinds, root and actuated
            indices, gravity are read).
        root_residual: (T, nr) root rows of Eq. 3 with the estimated contact, ordered as
            ``model.root_index``.
        solve_seconds: wall time of the solve (compile excluded).
        compile_seconds: reported as ``compile_s`` when given.

    Returns:
        ``{metric: float}`` with :data:`METRIC_KEYS` and :data:`MEDIAN_KEYS`, plus ``tau_rmse_per_joint`` (a dict
        ``{coordinate: N m / kg}``), ``frames``, ``scored_frames``, ``scored_foot_frames`` and
        ``compile_s`` (when given).
    """
    e, g = _chi(chi_est, "chi_est"), _chi(chi_gt, "chi_gt")
    if e.shape != g.shape:
        raise InputError(f"chi_est {e.shape} and chi_gt {g.shape} differ in shape")
    T = e.shape[0]
    m = _mask(mask, T)
    names = [model.coordinate_names[i] for i in model.actuated_index]
    te, tg = _pair(tau_est, tau_gt, ("tau_est", "tau_gt"))
    if te.shape != (T, len(names)):
        raise InputError(
            f"tau must be (T, na) = ({T}, {len(names)}) on the model's actuated coordinates, got {te.shape}"
        )
    r = np.asarray(root_residual, dtype=np.float64)
    if r.shape != (T, len(model.root_index)):
        raise InputError(f"root_residual must be ({T}, {len(model.root_index)}), got {r.shape}")
    mass = _positive(mass_kg, "mass_kg")
    bw = body_weight(mass, model.gravity)
    fm = m.all(axis=1)
    # frames where the estimate puts weight on a foot: in flight no contact can act, so the root
    # residual there is the kinematics' own disagreement with free fall, whatever the method
    support = (np.linalg.norm(e[..., FORCE], axis=-1) > 1e-6).any(axis=1)
    out: dict[str, Any] = {
        "grf_err_n_per_kg": grf_err_n_per_kg(e, g, m, mass),
        "vgrf_rmse_pct_bw": vgrf_rmse_pct_bw(e, g, m, bw),
        "cop_err_cm": cop_err_cm(e, g, m, bw, cop_min_load_bw),
        "free_moment_rmse_n_m_per_kg": free_moment_rmse_n_m_per_kg(e, g, m, mass),
        "tau_rmse_n_m_per_kg": tau_rmse_n_m_per_kg(te, tg, fm, mass),
        "tau_hka_rmse_n_m_per_kg": tau_rmse_n_m_per_kg(te, tg, fm, mass, hka_columns(names)),
        "root_residual_pct_bw": root_residual_pct_bw(r, fm, root_force_rows(model), bw),
        "root_residual_support_pct_bw": root_residual_pct_bw(r, fm & support, root_force_rows(model), bw),
        "friction_violation_frac": friction_violation_frac(e, m, mu),
        "seconds_per_frame": seconds_per_frame(solve_seconds, T),
        **frame_medians(e, te, g, tg, m, mass, bw, r, root_force_rows(model), hka_columns(names), cop_min_load_bw),
        "tau_rmse_per_joint": tau_rmse_per_joint(te, tg, fm, mass, names),
        "frames": T,
        "scored_frames": int(fm.sum()),
        "scored_foot_frames": int(m.sum()),
    }
    if compile_seconds is not None:
        out["compile_s"] = float(compile_seconds)
    return out


def external_coronal_moment(
    chi: Float[np.ndarray, "T 2 6"],
    hip: Float[np.ndarray, "T 2 3"],
    heading: Float[np.ndarray, "T 2"],
    cop_height: Float[np.ndarray, " 2"],
) -> Float[np.ndarray, "T 2"]:
    """External coronal-plane (frontal) moment of each foot's ground reaction about its hip, N m.

    The moment of the force at the COP about the same side's hip joint centre ``hip`` (T, 2, 3),
    component along the walking direction (``heading`` (cos psi, sin psi): forward
    ``(cos psi, 0, -sin psi)``, as :func:`ddid_jax.prior.features.heading_rotation`), signed so
    that an *adduction* moment (the force passing medial to the hip) is positive on both sides
    (right foot first). The free moment is vertical and adds nothing. The quantity of the
    paper's Fig. 9 (heavy object).
    """
    w = chi_to_wrench(np.asarray(chi, float), np.asarray(cop_height, float), xp=np)
    heading = np.asarray(heading, float)
    forward = np.stack([heading[:, 0], np.zeros(len(heading)), -heading[:, 1]], -1)
    m = np.cross(w.cop - np.asarray(hip, float), w.force)
    return np.einsum("tfi,ti->tf", m, forward) * np.array([1.0, -1.0])[None, :]

