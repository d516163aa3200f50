"""Consistency checks of a trial's kinematics against its measured contact, before anything
learns from it or is scored on it.

Three checks, all from one quantity: the total external force that the kinematics require,

    F_req(t) = m (a_com(t) - g),

(Newton's second law for the whole body; it equals the root translation rows of inverse
dynamics without contact when the root translations are ground-frame slides, as OpenSim's
``pelvis_tx/ty/tz`` are) against the measured total ground reaction ``sum_feet F(t)``.

1. **Kinematics-to-plate time alignment** (:func:`estimate_offset`), the way AddBiomechanics
   syncs GRF: the measured force is shifted in time over +-``search_frames`` frames of the
   100 Hz base (by interpolating the highest-rate copy of the plate signal the trial holds),
   the shift minimising the RMS of ``F_req - F_meas`` is taken on a fine grid and refined by
   parabolic interpolation. ``offset_s > 0`` means the plates **lag** the kinematics: the
   plate sample at ``t + offset_s`` belongs to the kinematic frame at ``t``
   (:func:`shift_chi` returns ``chi(t + offset_s)``).
2. **Mass check** (:func:`check_mass`): impulse-momentum over the longest stretch of frames
   whose support is all measured, ``integral F_y dt = m (v_y(t_b) - v_y(t_a) + g (t_b - t_a))``,
   solved for ``m``. Over whole gait cycles ``v_y`` returns to its value and this is "mean
   vertical force over m g"; the velocity term makes any window usable (a drop jump). The
   ratio implied/stated is flagged when it is off by more than ``mass_tolerance``.
3. **Off-plate support** (:func:`find_unmeasured_support`): a foot bears load but is not on a
   plate when its measured vertical force is ~0 while either

   * it is *low and slow*: its lower heel/toe point is within ``low_margin_m`` of that foot's
     own height during measured stance, and its slower point moves horizontally slower than
     ``slow_speed_m_s`` (or ``slow_speed_frac`` of the travel speed), for
     ``min_support_frames`` frames, not counting the ``transition_frames`` next to the foot's
     own measured contact (touch-down and lift-off below the load threshold), and the
     kinematics require on average ``support_deficit_bw`` more vertical force over the run
     than the plates measure; or
   * the kinematics require more vertical force than is measured, by more than
     ``deficit_bw`` body weights for ``min_deficit_frames`` frames, and the foot is slow.
     This criterion does not look at the height, so it finds support on a box or a step
     above the floor.

   On a treadmill the stance foot moves with the belt, so the first criterion never fires
   there (every belt is instrumented anyway).

Frames that the estimates use are those where all support is measured: inside the GRF
recording, not within ``guard_frames`` of unmeasured support, and not within ``edge_frames``
of either end (low-pass filter and spline end effects).

Everything here is host-side numpy on data that is already on the host. Forward kinematics
of the body (COM, heel and toe points) run on MuJoCo's C engine (``mj_kinematics``) over the
model's ``qpos``, with velocities and accelerations from a second-order central difference
along the trajectory's own Taylor expansion ``q(t +- h) = q +- h qd + h^2/2 qdd``: exact to
``O(h^2)`` in the trial's own ``qd``, ``qdd`` and free of any JIT compilation (an MJX
``jvp`` of the same quantities costs about a minute of XLA compile per model on CPU).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jaxtyping import Bool, Float

from ddid_jax.dynamics import FootWrench
from ddid_jax.dynamics.wrench import chi_to_wrench, wrench_to_chi
from ddid_jax.errors import InputError
from ddid_jax.io.grf import wrench_to_cop
from ddid_jax.io.records import FEET, TrialRecord
from ddid_jax.kinematics import true_runs
from ddid_jax.model.build import BodyModel
from ddid_jax.constants import STANDARD_GRAVITY

#: Standard gravity, m/s^2 (body weight = m * G).
G = STANDARD_GRAVITY


@dataclasses.dataclass(frozen=True)
class CheckOptions:
    """Every threshold of the checks (module docstring), with the values used on the dev set.

    Attributes:
        search_frames: half-width of the time-offset search, frames of ``base_fps``.
        base_fps: the frame rate ``search_frames`` refers to (the paper's 100 Hz).
        grid_step_s: step of the offset grid, s (refined by parabolic interpolation).
        jackknife_blocks: contiguous blocks of the delete-one-block jackknife of the offset.
        edge_frames: frames at each end left out of every estimate (filter end effects).
        guard_frames: frames next to unmeasured support left out of the estimates.
        load_threshold_n: vertical force below which a foot counts as unloaded, N.
        low_margin_m: how far above its measured-stance height a foot still counts as low, m.
        slow_speed_m_s: horizontal speed below which a foot counts as slow, m/s ...
        slow_speed_frac: ... or this fraction of the median horizontal COM speed, if larger.
        stance_bw: vertical force (body weights) above which a foot is in firm measured
            stance (frames that give the foot's reference height).
        transition_frames: frames next to a foot's own measured contact that the kinematic
            criterion ignores (a foot touching down or lifting off below the load threshold).
        min_support_frames: shortest low-and-slow run that counts as support (frames within
            ``edge_frames`` of the ends do not count towards it).
        support_deficit_bw: mean deficit (required minus measured vertical force, BW) that a
            low-and-slow run must show: a foot that bears load off the plates leaves the
            measured total short of what the motion needs (a treadmill toe that has just
            lifted off, low and momentarily still in the lab frame, does not).
        deficit_bw: required minus measured vertical force that counts as a deficit, BW.
        min_deficit_frames: shortest deficit run that counts as support.
        measured_area_margin_m: a foot counts as off the plates only when both its heel and toe
            lie farther than this (horizontally) from every COP the plates measured in the trial
            (the plates' outline is not in a GRF file; the measured COPs mark where they are):
            the kinematic evidence that off-plate support needs beside a force deficit.
        min_mass_window_s: shortest window the mass check accepts, s.
        mass_tolerance: relative mass disagreement that is flagged.
        max_rms_for_mass_pct_bw: kinematics-to-plate RMS disagreement (% BW) above which the
            mass check is unreliable (e.g. Sprint_JA1Gait35, about 90 % BW).
        glitch_factor, glitch_min_rad, glitch_min_m: a raw coordinate sample is an IK glitch
            when it leaves the mean of its two neighbours by more than ``glitch_factor`` times
            that coordinate's median such departure and by more than ``glitch_min_rad`` (rad)
            or ``glitch_min_m`` (m).
        glitch_window_s: frames this close to a glitch are left out of the offset estimate
            (the low-pass filter spreads a one-sample flip over about 1/cutoff).
        fd_step_s: time step of the Taylor central differences, s.
    """

    search_frames: float = 5.0
    base_fps: float = 100.0
    grid_step_s: float = 0.001
    jackknife_blocks: int = 8
    edge_frames: int = 5
    guard_frames: int = 3
    load_threshold_n: float = 20.0
    low_margin_m: float = 0.03
    slow_speed_m_s: float = 0.5
    slow_speed_frac: float = 0.15
    stance_bw: float = 0.2
    transition_frames: int = 2
    min_support_frames: int = 3
    support_deficit_bw: float = 0.15
    deficit_bw: float = 0.3
    min_deficit_frames: int = 5
    measured_area_margin_m: float = 0.15
    min_mass_window_s: float = 0.5
    mass_tolerance: float = 0.03
    max_rms_for_mass_pct_bw: float = 50.0
    glitch_factor: float = 30.0
    glitch_min_rad: float = 0.3
    glitch_min_m: float = 0.03
    glitch_window_s: float = 0.08
    fd_step_s: float = 1e-3

    @property
    def search_s(self) -> float:
        return self.search_frames / self.base_fps


# ------------------------------------------------------------------------------------------------
# Forward kinematics of the body along a trial
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class BodyKinematics:
    """Whole-body COM and foot points along a trial (world frame, per frame).

    ``foot_points[t, foot, (heel, toe), xyz]`` as :func:`ddid_jax.dynamics.foot_segments`.
    """

    com: Float[np.ndarray, "T 3"]
    com_velocity: Float[np.ndarray, "T 3"]
    com_acceleration: Float[np.ndarray, "T 3"]
    foot_points: Float[np.ndarray, "T 2 2 3"]
    foot_velocity: Float[np.ndarray, "T 2 2 3"]
    mass_kg: float
    gravity: Float[np.ndarray, " 3"]
    up_axis: int

    @property
    def required_force(self) -> Float[np.ndarray, "T 3"]:
        """``m (a_com - g)``: the total external force the motion requires, N."""
        return self.mass_kg * (self.com_acceleration - self.gravity[None, :])


_QPOS_FN: dict[int, tuple[BodyModel, object]] = {}


def _qpos_batch(model: BodyModel, q: np.ndarray) -> np.ndarray:
    key = id(model)
    if key not in _QPOS_FN:
        _QPOS_FN[key] = (model, jax.jit(jax.vmap(model.cmap.qpos)))
    return np.asarray(_QPOS_FN[key][1](jnp.asarray(q, dtype=jnp.float64)))


def body_kinematics(
    model: BodyModel,
    q: Float[np.ndarray, "T C"],
    qd: Float[np.ndarray, "T C"],
    qdd: Float[np.ndarray, "T C"],
    *,
    step_s: float = 1e-3,
) -> BodyKinematics:
    """COM, heel and toe points and their rates for every frame (MuJoCo C, no compile).

    The COM uses the segment masses of ``model.mjx_model`` (so a model from
    ``with_body_masses`` is honoured); velocities and accelerations are central differences
    of step ``step_s`` along ``q +- h qd + h^2/2 qdd``.
    """
    q, qd, qdd = (np.asarray(x, dtype=np.float64) for x in (q, qd, qdd))
    if q.ndim != 2 or q.shape[1] != model.nc or q.shape != qd.shape or q.shape != qdd.shape:
        raise InputError(
            f"q, qd, qdd must all be (T, {model.nc}) for model {model.name!r}; got "
            f"{q.shape}, {qd.shape}, {qdd.shape}"
        )
    h = float(step_s)
    T = q.shape[0]
    states = np.concatenate([q - h * qd + 0.5 * h * h * qdd, q, q + h * qd + 0.5 * h * h * qdd])
    qpos = _qpos_batch(model, states)
    m = model.mj_model
    d = mujoco.MjData(m)
    mass = np.asarray(model.mjx_model.body_mass, dtype=np.float64)
    points = [p for f in model.feet for p in (f.heel, f.toe)]
    pb = np.array([b for b, _ in points])
    pl = np.array([p for _, p in points], dtype=np.float64)
    com = np.empty((3 * T, 3))
    feet = np.empty((3 * T, 4, 3))
    for i in range(3 * T):
        d.qpos[:] = qpos[i]
        mujoco.mj_kinematics(m, d)
        com[i] = mass @ d.xipos / mass.sum()
        feet[i] = d.xpos[pb] + np.einsum("nij,nj->ni", d.xmat[pb].reshape(-1, 3, 3), pl)
    com = com.reshape(3, T, 3)
    feet = feet.reshape(3, T, 2, 2, 3)
    return BodyKinematics(
        com=com[1],
        com_velocity=(com[2] - com[0]) / (2 * h),
        com_acceleration=(com[2] - 2 * com[1] + com[0]) / (h * h),
        foot_points=feet[1],
        foot_velocity=(feet[2] - feet[0]) / (2 * h),
        mass_kg=float(mass.sum()),
        gravity=np.asarray(model.mjx_model.opt.gravity, dtype=np.float64),
        up_axis=int(model.up_axis),
    )


# ------------------------------------------------------------------------------------------------
# The measured plate signal, shifted in time
# ------------------------------------------------------------------------------------------------
class _PlateSource(NamedTuple):
    name: str  # "chi" or "chi_raw"
    time: np.ndarray  # (S,)
    wrench: np.ndarray  # (S, 2, 6): force and moment about the ground origin
    valid: np.ndarray  # (S,) inside the GRF recording


def _wrench_of_chi(chi: np.ndarray, cop_height: np.ndarray) -> np.ndarray:
    """(..., 2, 6): force and moment about the ground origin of the contact ``chi``."""
    w = chi_to_wrench(np.asarray(chi, dtype=np.float64), cop_height, xp=np)
    moment = np.cross(w.cop, w.force)
    moment[..., 1] += w.free_moment
    return np.concatenate([w.force, moment], axis=-1)


def _rate(t: np.ndarray) -> float:
    return float(1.0 / np.median(np.diff(t))) if t.size > 1 else 0.0


def plate_source(trial: TrialRecord) -> _PlateSource:
    """The highest-rate copy of the measured foot loads the trial holds.

    ``derived['chi_raw']`` (the loads at the kinematics' own rate, e.g. 1000 Hz for Rajagopal,
    kept to 1e-3 N) when its rate is at least that of ``chi``, else ``chi`` itself (e.g.
    Gait2354: 100 Hz ``chi`` resampled from 600 Hz plates against 60 Hz ``chi_raw``).
    """
    d = trial.derived
    if "chi_raw" in d and "time_raw" in d and _rate(np.asarray(d["time_raw"])) >= _rate(trial.time) - 1e-6:
        t = np.asarray(d["time_raw"], dtype=np.float64)
        valid = np.asarray(d.get("measured_raw", np.ones(t.size, bool)), dtype=bool).reshape(-1)
        if valid.size != t.size:
            valid = np.ones(t.size, bool)
        return _PlateSource("chi_raw", t, _wrench_of_chi(d["chi_raw"], trial.cop_height), valid)
    valid = np.asarray(trial.measured, dtype=bool).all(axis=1)
    return _PlateSource("chi", np.asarray(trial.time, np.float64), _wrench_of_chi(trial.chi, trial.cop_height), valid)


def _interp_wrench(src: _PlateSource, t_new: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of the (S, 2, 6) wrench at ``t_new``; validity of each sample."""
    S = src.time.size
    W = src.wrench.reshape(S, 12)
    out = np.stack([np.interp(t_new, src.time, W[:, c]) for c in range(12)], axis=1).reshape(-1, 2, 6)
    tol = 1e-6 / max(_rate(src.time), 1.0)
    inside = (t_new >= src.time[0] - tol) & (t_new <= src.time[-1] + tol)
    ok = np.interp(t_new, src.time, src.valid.astype(float)) > 1.0 - 1e-9
    return out, inside & ok


class ShiftedContact(NamedTuple):
    """Measured contact resampled at ``time + offset_s`` (see :func:`shift_chi`)."""

    chi: Float[np.ndarray, "T 2 6"]
    contact: Bool[np.ndarray, "T 2"]
    valid: Bool[np.ndarray, " T"]  # the shifted time lies inside the GRF recording


def shift_chi(trial: TrialRecord, offset_s: float, *, threshold_n: float = 20.0) -> ShiftedContact:
    """The trial's measured contact at ``trial.time + offset_s`` (plates lagging by ``offset_s``).

    Force and moment about the ground origin are interpolated from :func:`plate_source`
    (``chi_raw`` at the raw rate when it is at least as fast as ``chi``), and turned back
    into COP and free moment (:func:`ddid_jax.io.grf.wrench_to_cop`), so the COP is never
    interpolated across touch-down. Feet below ``threshold_n`` are unloaded (force 0), as in
    ``chi``. Frames whose shifted time falls outside the recording get zero force and
    ``valid=False``. ``shift_chi(trial, 0.0).chi`` reproduces ``trial.chi``.
    """
    src = plate_source(trial)
    tq = np.asarray(trial.time, np.float64) + float(offset_s)
    W, valid = _interp_wrench(src, tq)
    W[~valid] = 0.0
    force, cop, free, loaded = wrench_to_cop(
        W[..., :3], W[..., 3:], np.asarray(trial.cop_height)[None, :], threshold_n
    )
    chi = wrench_to_chi(FootWrench(force, cop, free), xp=np)
    return ShiftedContact(chi=chi, contact=loaded & valid[:, None], valid=valid)


# ------------------------------------------------------------------------------------------------
# 1. Time alignment
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Alignment:
    """Kinematics-to-plate time offset of one trial.

    ``offset_s > 0``: the plates lag the kinematics. RMS values are of the 3-D total-force
    difference ``F_req - F_meas`` over the frames used, before (stored ``chi``) and after
    (``shift_chi(trial, offset_s)``); ``shifts_s``/``rms_curve_n_per_kg`` is the search curve.
    ``at_bound`` says the minimum lies at the edge of the search range (not trustworthy).
    ``offset_se_s`` is a delete-one-block jackknife standard error (``jackknife_blocks``
    contiguous blocks of the frames used): an offset within about two of it of zero is no
    evidence of misalignment.
    """

    offset_s: float
    offset_se_s: float
    rms_before_n_per_kg: float
    rms_after_n_per_kg: float
    rms_before_pct_bw: float
    rms_after_pct_bw: float
    frames_used: int
    source: str
    at_bound: bool
    shifts_s: np.ndarray
    rms_curve_n_per_kg: np.ndarray

    @property
    def offset_ms(self) -> float:
        return 1e3 * self.offset_s

    @property
    def offset_se_ms(self) -> float:
        return 1e3 * self.offset_se_s


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(x * x, axis=-1)))) if x.size else float("nan")


def _refined_minimum(mse: np.ndarray, shifts: np.ndarray) -> tuple[float, bool]:
    """Grid minimum of a mean-square curve refined by a parabola through its neighbours."""
    i = int(np.argmin(mse))
    if i in (0, mse.size - 1):
        return float(shifts[i]), True
    y0, y1, y2 = mse[i - 1], mse[i], mse[i + 1]
    den = y0 - 2 * y1 + y2
    step = float(shifts[1] - shifts[0])
    return float(shifts[i] + (0.5 * step * (y0 - y2) / den if den > 0 else 0.0)), False


def estimate_offset(
    trial: TrialRecord,
    required_force: Float[np.ndarray, "T 3"],
    usable: Bool[np.ndarray, " T"],
    mass_kg: float,
    options: CheckOptions = CheckOptions(),
) -> Alignment:
    """Time offset minimising the RMS of required minus measured total force (module docstring).

    Args:
        trial: the trial (its ``time``, ``chi`` and ``derived['chi_raw']`` are used).
        required_force: (T, 3) from :attr:`BodyKinematics.required_force`.
        usable: (T,) frames where all support is measured.
        mass_kg: body mass used for N/kg and % BW.
    """
    t = np.asarray(trial.time, np.float64)
    F = np.asarray(required_force, np.float64)
    src = plate_source(trial)
    half = options.search_s
    n = int(round(half / options.grid_step_s))
    shifts = np.arange(-n, n + 1) * options.grid_step_s
    totals = []
    ok = np.asarray(usable, bool).copy()
    for s in shifts:
        W, valid = _interp_wrench(src, t + s)
        totals.append(W[..., :3].sum(axis=1))
        ok &= valid
    nan = float("nan")
    if ok.sum() < 10:
        return Alignment(nan, nan, nan, nan, nan, nan, int(ok.sum()), src.name, False, shifts, np.full(shifts.size, nan))
    sq = np.stack([np.sum((F - tot) ** 2, axis=-1) for tot in totals])[:, ok]  # (shifts, frames)
    curve = np.sqrt(sq.mean(axis=1)) / mass_kg
    offset, at_bound = _refined_minimum(sq.mean(axis=1), shifts)
    # delete-one-block jackknife over contiguous blocks of the frames used
    blocks = np.array_split(np.arange(sq.shape[1]), options.jackknife_blocks)
    loo = np.array([
        _refined_minimum(np.delete(sq, blk, axis=1).mean(axis=1), shifts)[0] for blk in blocks if blk.size
    ])
    nb = loo.size
    se = float(np.sqrt((nb - 1) / nb * np.sum((loo - loo.mean()) ** 2))) if nb > 1 else nan
    bw = mass_kg * G / 100.0
    meas0 = np.asarray(trial.chi, np.float64)[..., :3].sum(axis=1)
    meas1 = shift_chi(trial, offset, threshold_n=options.load_threshold_n).chi[..., :3].sum(axis=1)
    before, after = _rms(F[ok] - meas0[ok]), _rms(F[ok] - meas1[ok])
    return Alignment(
        offset_s=offset,
        offset_se_s=se,
        rms_before_n_per_kg=before / mass_kg,
        rms_after_n_per_kg=after / mass_kg,
        rms_before_pct_bw=before / bw,
        rms_after_pct_bw=after / bw,
        frames_used=int(ok.sum()),
        source=src.name,
        at_bound=at_bound,
        shifts_s=shifts,
        rms_curve_n_per_kg=curve,
    )


# ------------------------------------------------------------------------------------------------
# 2. Mass
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class MassCheck:
    """Body mass implied by the plates over ``window_s`` against the stated mass.

    ``ratio = implied / stated``: > 1 means the stated (model) mass is too low.
    ``delta_v_m_s`` is the COM vertical velocity change over the window (0 over whole cycles).
    ``reliable`` is False when the kinematics disagree with the plates by more than
    ``max_rms_for_mass_pct_bw`` (then the COM velocity that enters is not trusted and nothing
    is flagged).
    """

    ratio: float
    implied_mass_kg: float
    stated_mass_kg: float
    window_s: tuple[float, float]
    frames: int
    delta_v_m_s: float
    flagged: bool
    reliable: bool = True


def _keep_runs(mask: np.ndarray, min_len: int) -> np.ndarray:
    out = np.zeros_like(np.asarray(mask, bool))
    for a, b in true_runs(mask):
        if b - a >= min_len:
            out[a:b] = True
    return out


def _dilate(mask: np.ndarray, k: int) -> np.ndarray:
    mask = np.asarray(mask, bool)
    if k <= 0 or not mask.any():
        return mask.copy()
    out = mask.copy()
    for s in range(1, k + 1):
        out[s:] |= mask[:-s]
        out[:-s] |= mask[s:]
    return out


def check_mass(
    trial: TrialRecord,
    kin: BodyKinematics,
    usable: Bool[np.ndarray, " T"],
    stated_mass_kg: float,
    options: CheckOptions = CheckOptions(),
    *,
    avoid: Bool[np.ndarray, " T"] | None = None,
    rms_pct_bw: float | None = None,
) -> MassCheck:
    """Impulse-momentum mass over the longest run of usable frames (module docstring).

    ``avoid`` (e.g. frames near IK glitches) may lie inside the window but not at its ends,
    where the COM velocity enters. ``rms_pct_bw`` is the kinematics-to-plate disagreement
    (:class:`Alignment`), which decides ``reliable``.
    """
    t = np.asarray(trial.time, np.float64)
    runs = true_runs(usable)
    nan = float("nan")
    if not runs:
        return MassCheck(nan, nan, stated_mass_kg, (nan, nan), 0, nan, False)
    a, b = max(runs, key=lambda r: r[1] - r[0])
    b -= 1  # inclusive end
    if avoid is not None:
        avoid = np.asarray(avoid, bool)
        while a < b and avoid[a]:
            a += 1
        while b > a and avoid[b]:
            b -= 1
    dur = float(t[b] - t[a])
    if dur < options.min_mass_window_s:
        return MassCheck(nan, nan, stated_mass_kg, (float(t[a]), float(t[b])), b - a + 1, nan, False)
    up = kin.up_axis
    fy = np.asarray(trial.chi, np.float64)[a : b + 1, :, up].sum(axis=1)
    impulse = float(np.trapezoid(fy, t[a : b + 1]))
    dv = float(kin.com_velocity[b, up] - kin.com_velocity[a, up])
    g = float(-kin.gravity[up])
    implied = impulse / (dv + g * dur)
    ratio = implied / stated_mass_kg
    reliable = rms_pct_bw is None or bool(rms_pct_bw <= options.max_rms_for_mass_pct_bw)
    return MassCheck(
        ratio=ratio,
        implied_mass_kg=implied,
        stated_mass_kg=float(stated_mass_kg),
        window_s=(float(t[a]), float(t[b])),
        frames=b - a + 1,
        delta_v_m_s=dv,
        flagged=bool(reliable and abs(ratio - 1.0) > options.mass_tolerance),
        reliable=reliable,
    )


# ------------------------------------------------------------------------------------------------
# 3. Off-plate support
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class SupportCheck:
    """Foot-frames loaded but not measured.

    ``unmeasured_support = by_kinematics | by_deficit`` (inside the GRF recording only);
    ``deficit_bw`` is required minus measured vertical force per frame, in BW;
    ``unexplained_deficit`` marks sustained deficit frames that no unloaded slow foot explains
    (dynamically inconsistent kinematics, or support by something other than a foot).
    ``off_measured_area`` marks foot-frames whose heel and toe both lie beyond
    ``measured_area_margin_m`` of every measured COP: both criteria need it (a foot where the
    plates measure cannot bear load unmeasured; a deficit there is the kinematics').
    ``foot_height_m`` / ``foot_speed_m_s`` are the lower heel/toe height above the plate
    and the slower point's horizontal speed; ``stance_height_m`` each foot's reference height.
    """

    unmeasured_support: Bool[np.ndarray, "T 2"]
    by_kinematics: Bool[np.ndarray, "T 2"]
    by_deficit: Bool[np.ndarray, "T 2"]
    unexplained_deficit: Bool[np.ndarray, " T"]
    off_measured_area: Bool[np.ndarray, "T 2"]
    deficit_bw: Float[np.ndarray, " T"]
    foot_height_m: Float[np.ndarray, "T 2"]
    foot_speed_m_s: Float[np.ndarray, "T 2"]
    stance_height_m: Float[np.ndarray, " 2"]
    slow_speed_m_s: float

    @property
    def counts(self) -> tuple[int, int]:
        """Unmeasured-support frames per foot (r, l)."""
        c = self.unmeasured_support.sum(axis=0)
        return int(c[0]), int(c[1])


def _off_measured_area(chi: np.ndarray, inside: np.ndarray, pts: np.ndarray, up: int, horiz: list[int],
                       options: CheckOptions) -> Bool[np.ndarray, "T 2"]:
    """(T, 2): both heel and toe of the foot farther than ``measured_area_margin_m`` from every
    COP the plates measured (either foot, measured loaded frames) in the floor plane."""
    loaded = (chi[..., up] > options.load_threshold_n) & inside & np.isfinite(chi).all(axis=-1)
    cops = chi[..., [3, 4]][loaded]  # (N, 2) measured COPs (x, z)
    T = chi.shape[0]
    if cops.shape[0] == 0:
        return np.ones((T, 2), bool)
    if cops.shape[0] > 2000:  # the COP path is smooth: a subsample marks the same area
        cops = cops[np.linspace(0, cops.shape[0] - 1, 2000).astype(int)]
    feet = pts[..., horiz].reshape(-1, 2)  # (T * 2 * 2, 2)
    near = np.zeros(feet.shape[0], bool)
    for a in range(0, feet.shape[0], 4096):
        d2 = ((feet[a:a + 4096, None, :] - cops[None, :, :]) ** 2).sum(-1)
        near[a:a + 4096] = d2.min(axis=1) <= options.measured_area_margin_m ** 2
    return ~near.reshape(T, 2, -1).any(axis=2)


def find_unmeasured_support(
    trial: TrialRecord,
    kin: BodyKinematics,
    mass_kg: float,
    options: CheckOptions = CheckOptions(),
) -> SupportCheck:
    """The ``(T, 2)`` mask of feet bearing load off the plates (module docstring, check 3)."""
    up = kin.up_axis
    horiz = [k for k in range(3) if k != up]
    chi = np.asarray(trial.chi, np.float64)
    inside = np.asarray(trial.measured, bool)
    fy = chi[..., up]
    W = mass_kg * G
    unloaded = fy < options.load_threshold_n
    pts = kin.foot_points
    height = pts[..., up].min(axis=2) - np.asarray(trial.cop_height, np.float64)[None, :]
    speed = np.linalg.norm(kin.foot_velocity[..., horiz], axis=-1).min(axis=2)
    travel = float(np.median(np.linalg.norm(kin.com_velocity[:, horiz], axis=-1)))
    slow_thr = max(options.slow_speed_m_s, options.slow_speed_frac * travel)
    slow = speed < slow_thr

    stance = (fy > options.stance_bw * W) & inside
    ref = np.full(2, np.nan)
    for f in range(2):
        if stance[:, f].sum() >= 3:
            ref[f] = float(np.median(height[stance[:, f], f]))
    if np.isnan(ref).all():
        ref[:] = 0.05
    ref = np.where(np.isnan(ref), np.nanmean(ref), ref)
    low = height < ref[None, :] + options.low_margin_m
    off_area = _off_measured_area(chi, inside, pts, up, horiz, options)

    deficit = (kin.required_force[:, up] - fy.sum(axis=1)) / W
    T = deficit.shape[0]
    interior = np.zeros(T, bool)
    e = min(options.edge_frames, T // 2)
    interior[e : T - e] = True

    by_kin = np.zeros_like(unloaded)
    for f in range(2):
        near = _dilate(~unloaded[:, f], options.transition_frames)
        cand = unloaded[:, f] & low[:, f] & slow[:, f] & ~near & inside[:, f] & off_area[:, f]
        for a, b in true_runs(cand):
            core = interior[a:b]  # end frames alone carry filter end effects: never enough
            if core.sum() >= options.min_support_frames and (
                deficit[a:b][core].mean() > options.support_deficit_bw
            ):
                by_kin[a:b, f] = True

    sustained = _keep_runs((deficit > options.deficit_bw) & inside.all(axis=1), options.min_deficit_frames)
    by_def = sustained[:, None] & unloaded & slow & inside & off_area
    explained = by_def.any(axis=1) | (by_kin.any(axis=1))
    return SupportCheck(
        unmeasured_support=(by_kin | by_def) & inside,
        by_kinematics=by_kin,
        by_deficit=by_def,
        unexplained_deficit=sustained & ~explained,
        off_measured_area=off_area,
        deficit_bw=deficit,
        foot_height_m=height,
        foot_speed_m_s=speed,
        stance_height_m=ref,
        slow_speed_m_s=slow_thr,
    )


# ------------------------------------------------------------------------------------------------
# All three
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class TrialChecks:
    """The three checks of one trial (:func:`check_trial`).

    ``usable`` (T,) marks the frames the mass check may use (all support measured, away from
    the ends); the offset estimate also leaves out ``glitches`` (T,), frames near IK glitches
    (``glitch_list``: time and coordinate of each); ``measured`` (T, 2) is the trial's ``measured`` with the unmeasured support removed,
    the mask every score should use.
    """

    trial: str
    subject: str
    frames: int
    alignment: Alignment
    mass: MassCheck
    support: SupportCheck
    usable: Bool[np.ndarray, " T"]
    glitches: Bool[np.ndarray, " T"]
    glitch_list: tuple[tuple[float, str], ...]
    measured: Bool[np.ndarray, "T 2"]

    @property
    def unmeasured_support(self) -> Bool[np.ndarray, "T 2"]:
        return self.support.unmeasured_support


def kinematic_glitches(
    trial: TrialRecord, kinds: Sequence[str] | None = None, options: CheckOptions = CheckOptions()
) -> tuple[Bool[np.ndarray, " T"], list[tuple[float, str]]]:
    """Frames near single-sample IK glitches (flips) of the raw coordinates.

    Uses ``derived['q_raw']`` at ``derived['time_raw']`` (the unfiltered IK); a sample is a
    glitch when it departs from the mean of its neighbours by ``glitch_factor`` times the
    coordinate's median departure and by an absolute minimum (``kinds[i] ==
    "translational"``: ``glitch_min_m``, else ``glitch_min_rad``). Returns the (T,) mask of
    trial frames within ``glitch_window_s`` of one, and the (time, coordinate) of each.
    """
    T = trial.n_frames
    d = trial.derived
    if "q_raw" not in d or "time_raw" not in d or np.shape(d["q_raw"])[0] < 3:
        return np.zeros(T, bool), []
    qr = np.asarray(d["q_raw"], np.float64)
    tr = np.asarray(d["time_raw"], np.float64)
    dep = np.abs(qr[1:-1] - 0.5 * (qr[2:] + qr[:-2]))
    scale = np.median(dep, axis=0)
    names = tuple(trial.coordinate_names)
    kinds = tuple(kinds) if kinds is not None else ("rotational",) * len(names)
    floor = np.array([options.glitch_min_m if k == "translational" else options.glitch_min_rad for k in kinds])
    hit = (dep > options.glitch_factor * scale[None, :]) & (dep > floor[None, :])
    found = [(float(tr[i + 1]), names[j]) for i, j in zip(*np.nonzero(hit))]
    mask = np.zeros(T, bool)
    t = np.asarray(trial.time, np.float64)
    for tg, _ in found:
        mask |= np.abs(t - tg) <= options.glitch_window_s + 1e-9
    return mask, found


def usable_frames(
    trial: TrialRecord, support: SupportCheck, options: CheckOptions = CheckOptions()
) -> Bool[np.ndarray, " T"]:
    """Frames whose support is all measured, away from the ends and from unmeasured support."""
    T = trial.n_frames
    ok = np.asarray(trial.measured, bool).all(axis=1)
    ok &= ~_dilate(support.unmeasured_support.any(axis=1), options.guard_frames)
    e = min(options.edge_frames, T // 2)
    ok[:e] = False
    ok[T - e :] = False
    return ok


def check_trial(
    model: BodyModel,
    trial: TrialRecord,
    options: CheckOptions = CheckOptions(),
    *,
    mass_kg: float | None = None,
) -> TrialChecks:
    """Time alignment, mass and off-plate support of one trial.

    Args:
        model: the subject's body model (its coordinates must be the trial's).
        trial: the trial as stored in the motion database.
        options: thresholds.
        mass_kg: the stated body mass; default the model's mass (sum of segment masses).

    Raises:
        InputError: the trial's coordinates are not the model's.
    """
    if tuple(trial.coordinate_names) != tuple(model.coordinate_names):
        raise InputError(
            f"trial '{trial.name}' has coordinates {len(trial.coordinate_names)} that are not the "
            f"{model.nc} coordinates of model {model.name!r}; check the subject"
        )
    kin = body_kinematics(model, trial.q, trial.qd, trial.qdd, step_s=options.fd_step_s)
    stated = float(mass_kg) if mass_kg is not None else kin.mass_kg
    support = find_unmeasured_support(trial, kin, stated, options)
    usable = usable_frames(trial, support, options)
    glitches, glitch_list = kinematic_glitches(trial, model.coordinate_kinds, options)
    alignment = estimate_offset(trial, kin.required_force, usable & ~glitches, stated, options)
    mass = check_mass(
        trial, kin, usable, stated, options, avoid=glitches, rms_pct_bw=alignment.rms_after_pct_bw
    )
    return TrialChecks(
        trial=trial.name,
        subject=trial.subject,
        frames=trial.n_frames,
        alignment=alignment,
        mass=mass,
        support=support,
        usable=usable,
        glitches=glitches,
        glitch_list=tuple(glitch_list),
        measured=np.asarray(trial.measured, bool) & ~support.unmeasured_support,
    )


def format_report(checks: TrialChecks | Sequence[TrialChecks], options: CheckOptions = CheckOptions()) -> list[str]:
    """One line per trial, then one line per subject whose stated mass is flagged."""
    items = [checks] if isinstance(checks, TrialChecks) else list(checks)
    lines = [
        f"{'trial':<45} {'offset_ms':>14} {'%BW_before':>10} {'%BW_after':>9} {'N/kg_before':>11} "
        f"{'N/kg_after':>10} {'mass_ratio':>10} {'unmeas_r':>8} {'unmeas_l':>8} {'frames_used':>11}"
    ]
    for c in items:
        a, m = c.alignment, c.mass
        r, l = c.support.counts
        flag = "!" if a.at_bound else " "
        lines.append(
            f"{c.trial:<45} {a.offset_ms:>6.1f} +-{a.offset_se_ms:>4.1f}{flag} {a.rms_before_pct_bw:>10.2f} {a.rms_after_pct_bw:>9.2f} "
            f"{a.rms_before_n_per_kg:>11.3f} {a.rms_after_n_per_kg:>10.3f} {m.ratio:>9.3f}{' ' if m.reliable else '?'} "
            f"{r:>8d} {l:>8d} "
            f"{a.frames_used:>11d}"
        )
    by_subject: dict[str, list[MassCheck]] = {}
    for c in items:
        if not c.mass.reliable and np.isfinite(c.mass.ratio):
            lines.append(
                f"mass: {c.trial}: ratio {c.mass.ratio:.3f} not trusted (kinematics disagree with the "
                f"plates by {c.alignment.rms_after_pct_bw:.0f} % BW)"
            )
        if np.isfinite(c.mass.ratio) and c.mass.reliable:
            by_subject.setdefault(c.subject, []).append(c.mass)
    for subject, ms in sorted(by_subject.items()):
        ratio = float(np.mean([m.ratio for m in ms]))
        if abs(ratio - 1.0) > options.mass_tolerance:
            word = "low" if ratio > 1 else "high"
            lines.append(
                f"mass: {subject}: stated {ms[0].stated_mass_kg:.2f} kg is {100 * abs(ratio - 1):.1f} % {word}; "
                f"the plates imply {ratio * ms[0].stated_mass_kg:.2f} kg (mean of {len(ms)} trial(s))"
            )
    return lines


__all__ = [
    "Alignment",
    "BodyKinematics",
    "CheckOptions",
    "FEET",
    "G",
    "MassCheck",
    "ShiftedContact",
    "SupportCheck",
    "TrialChecks",
    "body_kinematics",
    "check_mass",
    "check_trial",
    "estimate_offset",
    "find_unmeasured_support",
    "format_report",
    "kinematic_glitches",
    "plate_source",
    "shift_chi",
    "usable_frames",
]
