"""Pressure-insole simulation and insole / force-plate synchronisation (paper Section 4, Eq. 1-2).

The paper records 99-sensor pressure insoles (Novel pedar, 100 fps, linear within +-3 % of full
scale) next to hardware-synchronised force plates, and recovers the insoles' unknown clock
offset ``delta_t`` and per-sensor scale ``k_m`` from the plates. We have no insole data, so this
module *simulates* insoles faithfully from real force-plate data and then recovers the
unknowns from the simulated readings alone, with Eq. 2.

Insole model (:func:`simulate_insoles`)
---------------------------------------
* Layout (:func:`insole_layout`): ``n_sensors`` (99) sensors on a sole outline in the *foot
  frame*: ``u`` along the foot from the heel (0) to the toe tip (``foot_length_m``), ``v``
  across it, positive towards the foot's lateral side (so one layout serves both feet; the
  ground frame's lateral axis is mirrored for the left foot). Rows across the foot get a
  number of sensors proportional to the local width; every sensor has the area of its cell.
* Foot pose (:func:`foot_track_from_cop`): the outline is oriented along the direction of
  travel and, for each loaded bout of a foot, positioned from the bout's plate COP track (its
  reliable part, ``F_z`` above ``core_force_frac`` of the bout's peak) so that the track lies
  along the foot axis, centred on the sole. A foot on a treadmill belt moves with the belt: when
  the track is longer than ``cop_span_frac`` of the foot, the foot is given the smallest uniform
  velocity along the direction of travel that brings the track within that span, heel to toe.
  Between bouts the pose of the nearest bout is held. The pose is a function of plate (= motion
  capture) time, as it would be from the kinematics.
* Pressure: at each insole frame the plate wrench (force and moment, linearly interpolated at
  the plate time of the frame) gives ``F_z`` and the COP in the foot frame. The COP is clipped
  into the sensor area (plate COPs of the first and last few newtons may lie off the foot), and
  the sensor forces are a Gaussian blob (``blob_sigma_m``) whose centre is solved (Newton) so that
  the force-weighted mean sensor position equals that COP; the blob is scaled so that the
  sensor forces sum to ``F_z``. The sensor force ``P_m`` is in newtons (pressure times area).
* Readings (Eq. 1): ``R_m = k_m / P_m`` with unknown ``k_m`` drawn lognormal around 1
  (``k_log_sigma``), an unknown clock offset (``shift_frames``, uniform in
  ``+-max_true_shift_frames`` by default), sampled at ``fps`` (100) on the insole clock. Noise:
  uniform in +-``noise_fs`` (3 %) of the sensor's full-scale force (``full_scale_kpa`` times its
  area), added to every loaded sensor; readings saturate at full scale. A sensor that carries no
  force, or whose noisy value is not positive, is not read: ``R = inf`` (``P = 0``).

Time convention: the insole frame stamped ``t`` on the insole clock was taken at plate time
``t + delta_t``.

Recovery (:func:`synchronise`), Eq. 2 made dimensionally consistent
-------------------------------------------------------------------
The paper's COP term ``|| cop - sum_m Pos_m k_m / R_m ||^2`` compares a position with a moment
(it omits the division by the total force), and dividing by ``sum_m k_m / R_m`` would make the
problem nonlinear in ``k``. We use the moment form, exact for noise-free data::

    E(delta_t, k) = sum_t || F_z(t + delta_t) - sum_m k_m g_m(t) ||^2
                  + w1 sum_t || cop(t + delta_t) F_z(t + delta_t) - sum_m Pos_m k_m g_m(t) ||^2

with conductances ``g_m = 1 / R_m`` (0 where not read), positions and COP in the foot frame
(lever arms from the heel, so the two terms do not depend on where the ground origin is) and
``w1 = 100`` m^-2 (the paper's value; with metres it weighs a moment error of 0.1 N m like a force
error of 1 N). For a fixed ``delta_t`` this is linear least squares in ``k`` (per foot, ``3 T``
equations in ``n_sensors`` unknowns), and the design matrix does not depend on ``delta_t``
(only the plate side is shifted): one QR factorisation per foot serves the whole scan. The
shift is scanned on a grid of plate samples (``step_s``: the plate interval, at most
``max_step_frames`` of an insole frame, the plate signal being linearly interpolated between
its samples), and the minimum is refined by a parabola through its neighbours.

A weak ridge pull of ``k`` towards the nominal 1 (``ridge``, relative to the mean diagonal of the
normal matrix) keeps the problem well posed where it is not: a foot with fewer loaded insole
frames than ``n_sensors / 3`` (a sprint's two 0.11 s stances), or sensors that are never loaded.
:class:`SyncResult` reports the rank and the sensors seen, so such cases are visible.

Everything here is host-side numpy: it runs once per recording, before anything is traced.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np
from jaxtyping import Bool, Float

from ddid_jax.errors import InputError
from ddid_jax.io import grf as grf_io
from ddid_jax.io.records import FEET, TrialRecord

__all__ = [
    "W1",
    "INSOLE_FPS",
    "N_SENSORS",
    "NOISE_FS",
    "InsoleLayout",
    "FootTrack",
    "InsoleRecording",
    "SyncResult",
    "SyncReport",
    "insole_layout",
    "foot_track_from_cop",
    "simulate_insoles",
    "synchronise",
    "raw_foot_loads",
    "plate_at",
    "tilted_weights",
    "sync_trial",
    "IDENT_LOAD_FS",
    "IDENT_MIN_FRAMES",
    "k_crlb",
    "identifiable_k_error",
]

W1 = 100.0
"""Eq. 2 weight of the COP (moment) term, m^-2 (paper: 100)."""
INSOLE_FPS = 100.0
"""Insole frame rate, Hz (paper: 100 fps over Bluetooth)."""
N_SENSORS = 99
"""Sensors per insole (paper: 99, Novel pedar)."""
NOISE_FS = 0.03
"""Reading accuracy, fraction of full scale (paper: linear within +-3 % of full scale)."""
IDENT_LOAD_FS = 0.1
"""A sensor counts as identifiable when its calibrated load exceeds this fraction of full scale ..."""
IDENT_MIN_FRAMES = 50
"""... in at least this many insole frames (:func:`identifiable_k_error`)."""


# --------------------------------------------------------------------------------------------
# Containers
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class InsoleLayout:
    """Sensor positions of one insole in the foot frame.

    Attributes:
        positions: (M, 2) sensor centres ``(u, v)``, m: ``u`` from the heel towards the toes,
            ``v`` across the foot, positive lateral.
        area_m2: (M,) sensor (cell) areas, m^2.
        outline: (K, 2) closed sole outline ``(u, v)``, m (for plots and the COP clip).
        foot_length_m: heel-to-toe length, m.
        row_u: (n_rows,) row positions along the foot, m.
        row_v_range: (n_rows, 2) lowest and highest sensor ``v`` of each row, m.
    """

    positions: Float[np.ndarray, "M 2"]
    area_m2: Float[np.ndarray, " M"]
    outline: Float[np.ndarray, "K 2"]
    foot_length_m: float
    row_u: Float[np.ndarray, " n_rows"]
    row_v_range: Float[np.ndarray, "n_rows 2"]

    @property
    def n_sensors(self) -> int:
        return int(self.positions.shape[0])


@dataclasses.dataclass(frozen=True, eq=False)
class FootTrack:
    """Pose of each foot's insole over plate (motion-capture) time, ground frame.

    Attributes:
        time: (T,) plate time, s.
        origin: (T, 2, 2) heel point ``(x, z)`` per foot (``FEET`` order), m.
        heading: (T, 2, 2) unit vector ``(x, z)`` from heel to toe per foot.
        lateral: (T, 2, 2) unit vector ``(x, z)`` towards the foot's lateral side.
    """

    time: Float[np.ndarray, " T"]
    origin: Float[np.ndarray, "T 2 2"]
    heading: Float[np.ndarray, "T 2 2"]
    lateral: Float[np.ndarray, "T 2 2"]

    def to_foot_frame(self, point_xz: np.ndarray) -> np.ndarray:
        """(T, 2, 2) foot-frame ``(u, v)`` of ground points ``(x, z)`` given as (T, 2, 2)."""
        d = point_xz - self.origin
        return np.stack([(d * self.heading).sum(-1), (d * self.lateral).sum(-1)], axis=-1)


@dataclasses.dataclass(frozen=True, eq=False)
class InsoleRecording:
    """What a pair of insoles delivers, plus the simulation's ground truth.

    Attributes:
        time: (N,) insole clock, s (``fps`` apart).
        resistance: (N, 2, M) readings ``R_m`` (arbitrary units, ``inf`` = not read).
        layout: the sensor layout (both feet).
        fps: frame rate, Hz.
        full_scale_n: (M,) full-scale force of each sensor, N.
        k_true: (2, M) the scale of each sensor (Eq. 1), ground truth.
        shift_true_s: clock offset, s: insole time ``t`` is plate time ``t + shift_true_s``.
        pressure_true: (N, 2, M) noise-free sensor forces ``P_m``, N.
        cop_clipped: (N, 2) frames whose plate COP had to be moved onto the sensor area.
        saturated: (N, 2, M) readings clipped at full scale.
    """

    time: Float[np.ndarray, " N"]
    resistance: Float[np.ndarray, "N 2 M"]
    layout: InsoleLayout
    fps: float
    full_scale_n: Float[np.ndarray, " M"]
    k_true: Float[np.ndarray, "2 M"]
    shift_true_s: float
    pressure_true: Float[np.ndarray, "N 2 M"]
    cop_clipped: Bool[np.ndarray, "N 2"]
    saturated: Bool[np.ndarray, "N 2 M"]

    @property
    def conductance(self) -> np.ndarray:
        """(N, 2, M) ``1 / R`` (0 where not read)."""
        return 1.0 / self.resistance


@dataclasses.dataclass(frozen=True, eq=False)
class SyncResult:
    """Eq. 2 solution.

    Attributes:
        shift_s: recovered clock offset, s (insole time ``t`` is plate time ``t + shift_s``).
        shift_frames: the same in insole frames.
        k: (2, M) recovered sensor scales.
        shifts_s: (S,) scanned offsets, s.
        cost: (S,) Eq. 2 minimum over ``k`` at each scanned offset.
        rank: (2,) numerical rank of each foot's design matrix (``M`` = fully determined).
        sensors_seen: (2, M) sensor read at least once in the fitted frames.
        n_frames: insole frames in the fit.
        loaded_frames: (2,) insole frames with at least one sensor read.
        fz_rmse_n: (2,) RMS of ``F_z`` minus the calibrated insole total at the optimum, N.
        cop_rmse_m: (2,) RMS COP difference (foot frame) at the optimum over frames with
            plate ``F_z`` above 10 % of the foot's peak, m.
        w1, step_s: the weight and the scan step used.
    """

    shift_s: float
    shift_frames: float
    k: Float[np.ndarray, "2 M"]
    shifts_s: Float[np.ndarray, " S"]
    cost: Float[np.ndarray, " S"]
    rank: tuple[int, int]
    sensors_seen: Bool[np.ndarray, "2 M"]
    n_frames: int
    loaded_frames: tuple[int, int]
    fz_rmse_n: tuple[float, float]
    cop_rmse_m: tuple[float, float]
    w1: float
    step_s: float


@dataclasses.dataclass(frozen=True, eq=False)
class SyncReport:
    """Simulation + recovery of one recording, and the errors against the simulation's truth.

    Attributes:
        name: trial name (or the GRF file).
        plate_rate_hz: median plate sample rate, Hz.
        recording: the simulated insoles (with their truth).
        result: the recovery.
        shift_error_frames: ``|shift - shift_true|`` in insole frames.
        k_rms_rel_error: RMS over both feet and all sensors of ``(k - k_true) / k_true``.
        k_rms_rel_error_per_foot: (2,) the same per foot.
        k_rms_rel_error_seen: the same over sensors read at least once.
        identifiable: each foot's design matrix has full rank.
    """

    name: str
    plate_rate_hz: float
    recording: InsoleRecording
    result: SyncResult
    shift_error_frames: float
    k_rms_rel_error: float
    k_rms_rel_error_per_foot: tuple[float, float]
    k_rms_rel_error_seen: float
    identifiable: tuple[bool, bool]

    def row(self) -> dict[str, Any]:
        """A flat dict for tables and JSON."""
        rec, res = self.recording, self.result
        return {
            "trial": self.name,
            "plate_hz": round(self.plate_rate_hz, 1),
            "shift_true_frames": rec.shift_true_s * rec.fps,
            "shift_frames": res.shift_frames,
            "shift_error_frames": self.shift_error_frames,
            "k_rms_rel_error": self.k_rms_rel_error,
            "k_rms_rel_error_r": self.k_rms_rel_error_per_foot[0],
            "k_rms_rel_error_l": self.k_rms_rel_error_per_foot[1],
            "k_rms_rel_error_seen": self.k_rms_rel_error_seen,
            "loaded_frames_r": res.loaded_frames[0],
            "loaded_frames_l": res.loaded_frames[1],
            "rank_r": res.rank[0],
            "rank_l": res.rank[1],
            "identifiable": bool(all(self.identifiable)),
            "cop_clipped_frac": float(rec.cop_clipped.sum() / max(1, (rec.pressure_true.sum(-1) > 0).sum())),
            "saturated_frac": float(rec.saturated.sum() / max(1, np.isfinite(rec.resistance).sum())),
        }


# --------------------------------------------------------------------------------------------
# Layout
# --------------------------------------------------------------------------------------------

# Sole outline of a right foot as fractions of foot length L, from the heel (s = 0) to the toe
# tip (s = 1): lateral and medial edge distance from the heel-to-second-toe axis. Widths follow
# a shod adult foot: heel ~0.25 L, midfoot (arch side narrow) ~0.28 L, ball ~0.37 L.
_S = np.array([0.0, 0.03, 0.10, 0.20, 0.35, 0.50, 0.62, 0.72, 0.82, 0.90, 0.96, 1.0])
_LAT = np.array([0.035, 0.105, 0.125, 0.13, 0.14, 0.155, 0.17, 0.175, 0.16, 0.13, 0.08, 0.02])
_MED = np.array([0.035, 0.105, 0.125, 0.12, 0.10, 0.11, 0.16, 0.195, 0.19, 0.17, 0.12, 0.04])


def _edges(u: np.ndarray, L: float) -> tuple[np.ndarray, np.ndarray]:
    s = np.clip(np.asarray(u) / L, 0.0, 1.0)
    return np.interp(s, _S, _LAT) * L, np.interp(s, _S, _MED) * L


def insole_layout(
    n_sensors: int = N_SENSORS, foot_length_m: float = 0.26, n_rows: int = 15
) -> InsoleLayout:
    """A sole outline with ``n_sensors`` sensors in ``n_rows`` rows across the foot.

    Each row gets a number of sensors proportional to its width (largest remainder, at least
    2), evenly spaced inside the outline; a sensor's area is its cell (row pitch times spacing).
    """
    if n_sensors < 2 * n_rows:
        raise InputError(f"n_sensors={n_sensors} is too few for {n_rows} rows (need >= {2 * n_rows})")
    if not foot_length_m > 0:
        raise InputError(f"foot_length_m must be positive, got {foot_length_m}")
    L = float(foot_length_m)
    pitch = L / n_rows
    row_u = (np.arange(n_rows) + 0.5) * pitch
    lat, med = _edges(row_u, L)
    width = lat + med
    share = width / width.sum() * n_sensors
    counts = np.maximum(np.floor(share).astype(int), 2)
    while counts.sum() < n_sensors:
        counts[np.argmax(share - counts)] += 1
    while counts.sum() > n_sensors:
        counts[np.argmax(np.where(counts > 2, counts - share, -np.inf))] -= 1
    pos, area, vr = [], [], []
    for u, lo, hi, n in zip(row_u, -med, lat, counts):
        sp = (hi - lo) / n
        v = lo + (np.arange(n) + 0.5) * sp
        pos += [(u, vv) for vv in v]
        area += [pitch * sp] * n
        vr.append((v[0], v[-1]))
    uu = np.linspace(0.0, L, 60)
    la, me = _edges(uu, L)
    outline = np.concatenate([np.stack([uu, la], 1), np.stack([uu[::-1], -me[::-1]], 1), [[0.0, la[0]]]])
    return InsoleLayout(np.asarray(pos), np.asarray(area), outline, L, row_u, np.asarray(vr))


def _clip_to_sensors(layout: InsoleLayout, uv: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Move foot-frame points (..., 2) inside the sensor area (``margin`` inside its hull)."""
    u0, u1 = layout.row_u[0] + margin, layout.row_u[-1] - margin
    u = np.clip(uv[..., 0], u0, u1)
    lo = np.interp(u, layout.row_u, layout.row_v_range[:, 0]) + margin
    hi = np.interp(u, layout.row_u, layout.row_v_range[:, 1]) - margin
    v = np.clip(uv[..., 1], lo, hi)
    out = np.stack([u, v], -1)
    moved = np.abs(out - uv).max(-1) > 1e-12
    return out, moved


def tilted_weights(
    positions: np.ndarray, base: np.ndarray, cop_uv: np.ndarray, iters: int = 60
) -> np.ndarray:
    """(..., M) weights ``w_m ~ base_m exp(lam . (x_m - cop))`` summing to 1 with mean ``cop``.

    The tilt ``lam`` is solved by Newton's method: the weighted mean is the gradient of the
    convex log-partition ``log sum_m base_m exp(lam . x_m)``, so for a COP strictly inside the
    hull of the sensors with positive base weight the solution is unique. For a Gaussian base
    centred at the COP the tilt just moves the Gaussian's centre.
    """
    x = np.asarray(positions, dtype=np.float64)
    target = np.asarray(cop_uv, dtype=np.float64)
    logb = np.log(np.maximum(np.asarray(base, dtype=np.float64), 1e-300))
    lam = np.zeros_like(target)
    dx0 = x - target[..., None, :]  # (..., M, 2)
    for _ in range(iters):
        z = logb + (dx0 * lam[..., None, :]).sum(-1)
        w = np.exp(z - z.max(-1, keepdims=True))
        w /= w.sum(-1, keepdims=True)
        r = (w[..., None] * dx0).sum(-2)  # mean - cop
        if np.abs(r).max(initial=0.0) < 1e-13:
            break
        dx = dx0 - r[..., None, :]
        cov = (w[..., None, None] * dx[..., :, None] * dx[..., None, :]).sum(-3) + 1e-14 * np.eye(2)
        step = np.linalg.solve(cov, r[..., None])[..., 0]
        # damp steps that would be huge (COP near the hull): keep the exponent change bounded
        size = np.abs((dx0 * step[..., None, :]).sum(-1)).max(-1, keepdims=True)
        lam = lam - step * np.minimum(1.0, 5.0 / np.maximum(size, 1e-300))
    return np.where(np.asarray(base) > 0, w, 0.0)


def _texture(rng: np.random.Generator, n: int, m: int, sd: float, corr_frames: float) -> np.ndarray:
    """(n, 2, m) zero-mean Gaussian log-multipliers with standard deviation ``sd``, correlated
    over ``corr_frames`` frames (first-order autoregressive), independent per sensor."""
    if sd <= 0:
        return np.zeros((n, 2, m))
    a = float(np.exp(-1.0 / max(corr_frames, 1e-9)))
    e = rng.normal(0.0, sd * np.sqrt(1 - a * a), (n, 2, m))
    out = np.empty_like(e)
    out[0] = rng.normal(0.0, sd, (2, m))
    for i in range(1, n):
        out[i] = a * out[i - 1] + e[i]
    return out


# --------------------------------------------------------------------------------------------
# Foot pose from the COP track
# --------------------------------------------------------------------------------------------


def _travel_direction(loads: grf_io.FootLoads) -> np.ndarray:
    """Unit (x, z) from the first to the last bout's COP when they are > 0.5 m apart, else +X."""
    means = []
    for f in range(2):
        for a, b in grf_io.loaded_bouts(loads.force[:, f, 1], loads.threshold):
            w = loads.force[a:b, f, 1]
            means.append((loads.time[a], (w[:, None] * loads.cop[a:b, f][:, [0, 2]]).sum(0) / w.sum()))
    if len(means) >= 2:
        means.sort(key=lambda m: m[0])
        d = means[-1][1] - means[0][1]
        if np.hypot(*d) > 0.5:
            return d / np.hypot(*d)
    return np.array([1.0, 0.0])


def foot_track_from_cop(
    loads: grf_io.FootLoads,
    layout: InsoleLayout,
    direction: np.ndarray | None = None,
    *,
    cop_span_frac: float = 0.7,
    core_force_frac: float = 0.2,
) -> FootTrack:
    """Place each foot's insole per loaded bout from the plate COP (see the module docstring).

    Args:
        loads: plate loads per foot (any rate).
        layout: the insole layout (its foot length sets the span).
        direction: unit (x, z) direction of travel; default: the direction from the first to
            the last bout's COP when they are more than 0.5 m apart (overground), else +X (the
            OpenSim convention for treadmill and in-place trials).
        cop_span_frac: longest COP track along the foot, fraction of its length.
        core_force_frac: COP samples with ``F_z`` below this fraction of the bout's peak do not
            position the foot (plate COPs are unreliable at small loads).
    """
    d = _travel_direction(loads) if direction is None else np.asarray(direction, float)
    d = d / np.hypot(*d)
    n_right = np.array([-d[1], d[0]])  # +Z for d = +X: the subject's right
    t = loads.time
    T = t.size
    L = layout.foot_length_m
    span = cop_span_frac * L
    u_mid = 0.5 * (layout.row_u[0] + layout.row_u[-1])
    origin = np.zeros((T, 2, 2))
    heading = np.broadcast_to(d, (T, 2, 2)).copy()
    lateral = np.zeros((T, 2, 2))
    lateral[:, 0] = n_right
    lateral[:, 1] = -n_right
    for f in range(2):
        bouts = grf_io.loaded_bouts(loads.force[:, f, 1], loads.threshold)
        if not bouts:
            continue
        poses = []  # (t0, t1, a0, vel, b0) per bout
        for a, b in bouts:
            fz = loads.force[a:b, f, 1]
            core = fz >= core_force_frac * fz.max()
            tb = t[a:b][core] - t[a]
            xz = loads.cop[a:b, f][:, [0, 2]][core]
            al = xz @ d
            la = xz @ n_right
            vel = _belt_velocity(tb, al, span)
            ua = al - vel * tb
            a0 = 0.5 * (ua.min() + ua.max()) - u_mid
            b0 = float(np.median(la))
            poses.append((t[a], t[b - 1], a0, vel, b0))
        # each plate sample takes the pose of the nearest bout (held between bouts)
        starts = np.array([p[0] for p in poses])
        ends = np.array([p[1] for p in poses])
        dist = np.maximum(starts[None, :] - t[:, None], 0) + np.maximum(t[:, None] - ends[None, :], 0)
        k = np.argmin(dist, axis=1)
        for i, (t0, t1, a0, vel, b0) in enumerate(poses):
            sel = k == i
            tt = np.clip(t[sel], t0, t1) - t0
            along = a0 + vel * tt
            origin[sel, f] = along[:, None] * d[None, :] + b0 * n_right[None, :]
    return FootTrack(t.copy(), origin, heading, lateral)


def _belt_velocity(tb: np.ndarray, along: np.ndarray, span: float) -> float:
    """Smallest-magnitude foot velocity bringing the track within ``span`` with heel-to-toe
    progression (0 when it already fits; see the module docstring)."""
    if tb.size < 2 or np.ptp(along) <= span:
        return 0.0
    grid = np.linspace(-8.0, 8.0, 3201)
    ua = along[None, :] - grid[:, None] * tb[None, :]
    spans = np.ptp(ua, axis=1)
    ok = spans <= span
    if not ok.any():
        return float(grid[np.argmin(spans)])
    trend = np.polyfit(tb, ua[ok].T, 1)[0]  # slope of the foot-frame COP per candidate
    cand = grid[ok]
    fwd = trend > 0
    pool = cand[fwd] if fwd.any() else cand
    return float(pool[np.argmin(np.abs(pool))])


# --------------------------------------------------------------------------------------------
# Plate signals in the foot frame
# --------------------------------------------------------------------------------------------


def _plate_foot_signals(loads: grf_io.FootLoads, track: FootTrack) -> np.ndarray:
    """(T, 2, 3) ``(F_z, F_z u_cop, F_z v_cop)`` per foot on the plate time base (foot frame)."""
    fz = loads.force[..., 1]
    uv = track.to_foot_frame(loads.cop[..., [0, 2]])
    return np.concatenate([fz[..., None], fz[..., None] * uv], axis=-1)


def _interp_signals(t_plate: np.ndarray, sig: np.ndarray, tq: np.ndarray) -> np.ndarray:
    """Linear interpolation of (T, ...) signals at times ``tq`` (any shape) -> tq.shape + (...)."""
    flat = sig.reshape(sig.shape[0], -1)
    out = np.stack([np.interp(tq.ravel(), t_plate, flat[:, c]) for c in range(flat.shape[1])], -1)
    return out.reshape(tq.shape + sig.shape[1:])


COP_MARGIN_M = 0.005
"""The COP is kept this far inside the sensor area (see :func:`plate_at`)."""


def plate_at(
    loads: grf_io.FootLoads, track: FootTrack, layout: InsoleLayout, tq: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plate ``F_z`` and COP in the foot frame at plate times ``tq`` (any shape).

    Force and moment are interpolated linearly between plate samples and the COP is their
    ratio, moved into the sensor area where it falls outside (plate COPs at a few newtons lie
    anywhere). Both the simulation and Eq. 2 see the plate through this function.

    Returns:
        ``fz`` (tq.shape + (2,)), ``cop_uv`` (tq.shape + (2, 2)), ``moved`` (tq.shape + (2,)).
    """
    sig = _interp_signals(loads.time, _plate_foot_signals(loads, track), np.asarray(tq, float))
    fz = sig[..., 0]
    loaded = fz > 1e-9
    cop = sig[..., 1:] / np.where(loaded, fz, 1.0)[..., None]
    cop = np.where(loaded[..., None], cop, 0.5 * (layout.row_u[0] + layout.row_u[-1]))
    cop_in, moved = _clip_to_sensors(layout, cop, margin=COP_MARGIN_M)
    return np.where(loaded, fz, 0.0), cop_in, moved & loaded


def _plate_moments(loads, track, layout, tq) -> np.ndarray:
    fz, cop, _ = plate_at(loads, track, layout, tq)
    return np.concatenate([fz[..., None], fz[..., None] * cop], axis=-1)


def _plate_rate(loads: grf_io.FootLoads) -> float:
    return float(1.0 / np.median(np.diff(loads.time)))


# --------------------------------------------------------------------------------------------
# Simulation
# --------------------------------------------------------------------------------------------


def simulate_insoles(
    loads: grf_io.FootLoads,
    track: FootTrack | None = None,
    *,
    seed: int = 0,
    layout: InsoleLayout | None = None,
    fps: float = INSOLE_FPS,
    shift_frames: float | None = None,
    max_true_shift_frames: float = 5.0,
    margin_s: float = 0.1,
    k_log_sigma: float = 0.2,
    noise_fs: float = NOISE_FS,
    full_scale_kpa: float = 600.0,
    blob_sigma_m: float = 0.035,
    texture_sd: float = 0.3,
    texture_corr_s: float = 0.05,
    patch_radius_sigma: float = 2.5,
    floor_fs: float = 0.005,
) -> InsoleRecording:
    """Simulate a pair of insoles worn during the plate recording ``loads`` (module docstring).

    Args:
        loads: plate loads per foot at the plate rate (:func:`raw_foot_loads`).
        track: foot poses (default :func:`foot_track_from_cop`).
        seed: seeds ``k_m``, the shift (when not given) and the noise.
        layout: sensor layout (default :func:`insole_layout`).
        fps: insole frame rate, Hz.
        shift_frames: the insole clock offset in insole frames (default: uniform in
            ``+-max_true_shift_frames``).
        margin_s: the insole recording starts and ends this long inside the plate recording
            (so that any offset up to it keeps every frame on the plate's time range).
        k_log_sigma: standard deviation of ``log k_m``.
        noise_fs: reading noise, uniform in +-``noise_fs`` of each sensor's full scale.
        full_scale_kpa: sensor full scale, kPa (pedar: 600 kPa).
        blob_sigma_m: width of the Gaussian pressure blob, m.
        texture_sd: standard deviation of the per-sensor log-multiplier of the blob (the local
            contact texture); 0 gives a smooth blob, whose sensor scales are not identifiable.
        texture_corr_s: correlation time of the texture, s.
    """
    layout = insole_layout() if layout is None else layout
    track = foot_track_from_cop(loads, layout) if track is None else track
    if track.time.shape != loads.time.shape or not np.array_equal(track.time, loads.time):
        raise InputError("foot track and plate loads must share one time base")
    rng = np.random.default_rng(seed)
    M = layout.n_sensors
    k_true = np.exp(rng.normal(0.0, k_log_sigma, (2, M)))
    if shift_frames is None:
        shift_frames = float(rng.uniform(-max_true_shift_frames, max_true_shift_frames))
    shift = float(shift_frames) / fps
    if abs(shift) >= margin_s:
        raise InputError(f"shift {shift:.3f} s must be smaller than margin_s={margin_s} s")
    t0, t1 = loads.time[0] + margin_s, loads.time[-1] - margin_s
    if t1 - t0 < 10.0 / fps:
        raise InputError(f"plate recording {loads.time[0]:.3f}-{loads.time[-1]:.3f} s is too short", loads.source)
    t_ins = t0 + np.arange(int(np.floor((t1 - t0) * fps)) + 1) / fps
    fz, cop_in, moved = plate_at(loads, track, layout, t_ins + shift)
    loaded = fz > 0
    d2 = ((layout.positions - cop_in[..., None, :]) ** 2).sum(-1)
    log_base = -d2 / (2 * blob_sigma_m**2) + _texture(rng, t_ins.size, M, texture_sd, texture_corr_s * fps)
    base = np.where(d2 <= (patch_radius_sigma * blob_sigma_m) ** 2, np.exp(log_base), 0.0)
    # the patch always holds the sensors nearest the COP (a COP next to the outline's edge)
    near = np.argsort(d2, axis=-1)[..., :6]
    np.put_along_axis(base, near, np.maximum(np.take_along_axis(base, near, -1), np.take_along_axis(np.exp(log_base), near, -1)), -1)
    w = tilted_weights(layout.positions, base, cop_in)
    p_true = np.where(loaded[..., None], fz[..., None] * w, 0.0)
    fs = full_scale_kpa * 1e3 * layout.area_m2  # (M,) N
    noise = rng.uniform(-noise_fs, noise_fs, p_true.shape) * fs
    p_obs = np.where(p_true > 0, np.maximum(p_true + noise, floor_fs * fs), 0.0)
    saturated = p_obs > fs
    p_obs = np.minimum(p_obs, fs)
    with np.errstate(divide="ignore", over="ignore"):
        resistance = np.where(p_obs > 0, k_true[None] / np.where(p_obs > 0, p_obs, 1.0), np.inf)
    return InsoleRecording(
        time=t_ins, resistance=resistance, layout=layout, fps=float(fps), full_scale_n=fs,
        k_true=k_true, shift_true_s=shift, pressure_true=p_true, cop_clipped=moved & loaded,
        saturated=saturated,
    )


# --------------------------------------------------------------------------------------------
# Recovery (Eq. 2)
# --------------------------------------------------------------------------------------------


def synchronise(
    insoles: InsoleRecording,
    loads: grf_io.FootLoads,
    track: FootTrack,
    *,
    w1: float = W1,
    max_shift_s: float = 0.1,
    step_s: float | None = None,
    max_step_frames: float = 0.1,
    ridge: float = 1e-6,
    refine: bool = True,
) -> SyncResult:
    """Recover the clock offset and the sensor scales from insole readings and plate data (Eq. 2).

    Only ``insoles.time`` and ``insoles.resistance`` (and the layout) are used, never the
    simulation's truth.

    Args:
        insoles: the readings.
        loads: the plate loads per foot at the plate rate.
        track: foot poses on the plate time base (from the kinematics, or
            :func:`foot_track_from_cop`).
        w1: Eq. 2 weight of the moment term, m^-2.
        max_shift_s: offsets in ``+-max_shift_s`` are scanned.
        step_s: scan step; default the plate interval, at most ``max_step_frames`` insole frames.
        ridge: weight of the pull of ``k`` towards 1, relative to the mean diagonal of each
            foot's normal matrix.
        refine: refine the best grid offset by a parabola through its neighbours' costs.
    """
    t = np.asarray(insoles.time, float)
    g = 1.0 / np.asarray(insoles.resistance, float)  # (N, 2, M), 0 where not read
    if g.ndim != 3 or g.shape[:2] != (t.size, 2):
        raise InputError(f"insole readings must have shape (N, 2, M) with N = {t.size}, got {g.shape}")
    if not np.all(np.isfinite(g)) or np.any(g < 0):
        raise InputError("insole readings must be positive resistances or inf (not read)")
    pos = insoles.layout.positions
    rate = _plate_rate(loads)
    if step_s is None:
        step_s = min(1.0 / rate, max_step_frames / insoles.fps)
    n_half = int(np.ceil(max_shift_s / step_s))
    shifts = np.arange(-n_half, n_half + 1) * step_s
    # frames whose shifted time stays on the plate recording for every candidate offset
    keep = (t + shifts[0] >= loads.time[0]) & (t + shifts[-1] <= loads.time[-1])
    if keep.sum() < 10:
        raise InputError(
            f"insole frames {t[0]:.3f}-{t[-1]:.3f} s and plate recording {loads.time[0]:.3f}-"
            f"{loads.time[-1]:.3f} s overlap by too little for a +-{max_shift_s} s scan", loads.source
        )
    t, g = t[keep], g[keep]
    N, _, M = g.shape
    sw = np.sqrt(w1)
    # plate side at every candidate offset: (S, N, 2, 3) = (F_z, F_z u, F_z v)
    sig = _plate_moments(loads, track, insoles.layout, t[None, :] + shifts[:, None])
    cost = np.zeros(shifts.size)
    factors = []
    ranks = []
    for f in range(2):
        gf = g[:, f]  # (N, M)
        A = np.concatenate([gf, sw * gf * pos[None, :, 0], sw * gf * pos[None, :, 1]], axis=0)  # (3N, M)
        diag = (A * A).sum(0)
        lam = ridge * max(diag.mean(), 1e-300)
        A_aug = np.concatenate([A, np.sqrt(lam) * np.eye(M)], axis=0)
        Q, R = np.linalg.qr(A_aug)
        sv = np.linalg.svd(A, compute_uv=False)
        ranks.append(int((sv > sv[0] * 1e-8).sum()) if sv.size and sv[0] > 0 else 0)
        B = np.concatenate(
            [sig[:, :, f, 0], sw * sig[:, :, f, 1], sw * sig[:, :, f, 2], np.broadcast_to(np.sqrt(lam), (shifts.size, M))],
            axis=1,
        )  # (S, 3N + M)
        proj = B @ Q
        cost += (B * B).sum(1) - (proj * proj).sum(1)
        factors.append((Q, R, A, lam))
    i = int(np.argmin(cost))
    shift = float(shifts[i])
    if refine and 0 < i < shifts.size - 1:
        c0, c1, c2 = cost[i - 1], cost[i], cost[i + 1]
        den = c0 - 2 * c1 + c2
        if den > 0:
            shift += float(np.clip(0.5 * (c0 - c2) / den, -0.5, 0.5)) * step_s
    sig_best = _plate_moments(loads, track, insoles.layout, t + shift)  # (N, 2, 3)
    k = np.zeros((2, M))
    fz_rmse, cop_rmse = [], []
    for f, (Q, R, A, lam) in enumerate(factors):
        b = np.concatenate([sig_best[:, f, 0], sw * sig_best[:, f, 1], sw * sig_best[:, f, 2], np.full(M, np.sqrt(lam))])
        k[f] = np.linalg.solve(R, Q.T @ b)
        fz_ins = g[:, f] @ k[f]
        fz_pl = sig_best[:, f, 0]
        fz_rmse.append(float(np.sqrt(np.mean((fz_ins - fz_pl) ** 2))))
        big = fz_pl > 0.1 * max(fz_pl.max(), 1e-9)
        if big.any() and np.all(fz_ins[big] > 0):
            cop_ins = (g[big, f] * k[f]) @ pos / fz_ins[big, None]
            cop_pl = sig_best[big, f, 1:] / fz_pl[big, None]
            cop_rmse.append(float(np.sqrt(np.mean(((cop_ins - cop_pl) ** 2).sum(-1)))))
        else:
            cop_rmse.append(float("nan"))
    return SyncResult(
        shift_s=shift, shift_frames=shift * insoles.fps, k=k, shifts_s=shifts, cost=cost,
        rank=(ranks[0], ranks[1]), sensors_seen=(g > 0).any(0), n_frames=int(N),
        loaded_frames=tuple(int(x) for x in (g > 0).any(-1).sum(0)),
        fz_rmse_n=(fz_rmse[0], fz_rmse[1]), cop_rmse_m=(cop_rmse[0], cop_rmse[1]),
        w1=float(w1), step_s=float(step_s),
    )


# --------------------------------------------------------------------------------------------
# Trials
# --------------------------------------------------------------------------------------------


def _resolve(path: str) -> Path:
    """A source path as stored (relative to the repository, ``../shared/data/...``) made absolute."""
    p = Path(path)
    if p.is_file():
        return p
    repo = Path(__file__).resolve().parents[2]
    for base in (repo, repo.parent / "shared" / "data"):
        q = base / path
        if q.is_file():
            return q
    parts = p.parts
    if "data" in parts:  # ../shared/data/DATASET/...: re-root on the shared data folder
        q = repo.parent / "shared" / "data" / Path(*parts[parts.index("data") + 1 :])
        if q.is_file():
            return q
    raise InputError(f"source file not found: {path}")


def raw_foot_loads(trial: TrialRecord, threshold: float = grf_io.DEFAULT_THRESHOLD_N) -> grf_io.FootLoads:
    """The trial's plate loads per foot at the plate rate, read again from its GRF file.

    Groups go to feet by the ExternalLoads file or the group names; per-plate files without
    either (treadmill belts) give each loaded bout to the foot whose database contact
    (``derived['contact_raw']``, else ``contact``) overlaps it most.
    """
    src = trial.sources
    if "grf" not in src:
        raise InputError(f"trial '{trial.name}' has no 'grf' source file")
    xml = src.get("external_loads")
    rec = grf_io.read_grf(_resolve(src["grf"]), _resolve(xml) if xml else None)
    named = all(g.body is not None or grf_io.foot_from_name(g.name) is not None for g in rec.groups
                if grf_io.loaded_bouts(g.force[:, 1], threshold))
    if named:
        return grf_io.build_foot_loads(rec, None, threshold=threshold)
    tk = np.asarray(trial.derived.get("time_raw", trial.time))
    ck = np.asarray(trial.derived.get("contact_raw", trial.contact), dtype=bool)
    if ck.shape[0] != tk.shape[0]:
        tk, ck = trial.time, trial.contact
    out = []
    for g in rec.groups:
        for a, b in grf_io.loaded_bouts(g.force[:, 1], threshold):
            idx = np.clip(np.searchsorted(tk, rec.time[a:b]), 0, tk.size - 1)
            overlap = ck[idx].mean(0)
            f = int(np.argmax(overlap))
            out.append(grf_io.BoutAssignment(g.name, FEET[f], a, b, float(rec.time[a]), float(rec.time[b - 1]),
                                             "trial_contact", float(overlap[f]), float(overlap[1 - f])))
    return grf_io.build_foot_loads(rec, out, threshold=threshold)


def sync_trial(
    trial_or_raw_loads: TrialRecord | grf_io.FootLoads,
    seed: int = 0,
    *,
    name: str | None = None,
    simulate: dict[str, Any] | None = None,
    recover: dict[str, Any] | None = None,
) -> SyncReport:
    """Simulate insoles for one trial's plate data, recover Eq. 2's unknowns, score the recovery.

    Args:
        trial_or_raw_loads: a database trial (its GRF file is read again at the plate rate) or
            plate loads per foot (:class:`ddid_jax.io.grf.FootLoads`).
        seed: seeds the simulation.
        name: label of the report (default the trial name or the GRF file).
        simulate: extra keyword arguments of :func:`simulate_insoles`.
        recover: extra keyword arguments of :func:`synchronise`.
    """
    if isinstance(trial_or_raw_loads, TrialRecord):
        loads = raw_foot_loads(trial_or_raw_loads)
        name = name or trial_or_raw_loads.name
    elif isinstance(trial_or_raw_loads, grf_io.FootLoads):
        loads = trial_or_raw_loads
        name = name or os.path.basename(loads.source)
    else:
        raise InputError(f"sync_trial needs a TrialRecord or FootLoads, got {type(trial_or_raw_loads).__name__}")
    simulate = dict(simulate or {})
    layout = simulate.pop("layout", None) or insole_layout()
    track = foot_track_from_cop(loads, layout)
    rec = simulate_insoles(loads, track, seed=seed, layout=layout, **simulate)
    res = synchronise(rec, loads, track, **(recover or {}))
    rel = (res.k - rec.k_true) / rec.k_true
    seen = res.sensors_seen
    return SyncReport(
        name=name,
        plate_rate_hz=_plate_rate(loads),
        recording=rec,
        result=res,
        shift_error_frames=abs(res.shift_s - rec.shift_true_s) * rec.fps,
        k_rms_rel_error=float(np.sqrt(np.mean(rel**2))),
        k_rms_rel_error_per_foot=(float(np.sqrt(np.mean(rel[0] ** 2))), float(np.sqrt(np.mean(rel[1] ** 2)))),
        k_rms_rel_error_seen=float(np.sqrt(np.mean(rel[seen] ** 2))) if seen.any() else float("nan"),
        identifiable=(res.rank[0] == rel.shape[1], res.rank[1] == rel.shape[1]),
    )


# --------------------------------------------------------------------------------------------
# How well k can be known at all (Cramer-Rao) and the identifiable sensors
# --------------------------------------------------------------------------------------------


def k_crlb(rec: InsoleRecording, w1: float = W1, noise_fs: float = NOISE_FS) -> Float[np.ndarray, "2 M"]:
    """Cramer-Rao lower bound on the relative standard deviation of each ``k_m``, per foot.

    The Eq. 2 data of one insole frame are three numbers (``F_z`` and the two COP moments, the
    moments weighted by ``sqrt(w1)``); with the *true* conductances ``g_m = P_m / k_m`` they are
    ``W diag(g) k + e`` with ``W = [1; sqrt(w1) u; sqrt(w1) v]`` and ``e = -W n``, where ``n`` is the
    reading noise of the loaded sensors (uniform in +-``noise_fs`` full scale: variance
    ``(noise_fs FS)^2 / 3``, independent per sensor and frame). The Fisher information of ``k`` is
    ``sum_t (W diag g_t)^T C_t^-1 (W diag g_t)`` with ``C_t = W diag(var n_t) W^T``; no unbiased
    estimator of ``k`` from these data has a smaller variance than the diagonal of its inverse.
    It is optimistic for the real problem (the regressors are known exactly here; in Eq. 2 they
    carry the same noise, and the plate side is interpolated). Uses the simulation's truth
    (``pressure_true``, ``k_true``): it is a property of the recording, not an estimate.
    """
    pos = rec.layout.positions
    M = pos.shape[0]
    W = np.stack([np.ones(M), np.sqrt(w1) * pos[:, 0], np.sqrt(w1) * pos[:, 1]])  # (3, M)
    var = (noise_fs * rec.full_scale_n) ** 2 / 3.0
    out = np.full((2, M), np.inf)
    for f in range(2):
        P = rec.pressure_true[:, f]
        on = P > 0
        frames = np.flatnonzero(on.any(1))
        if frames.size == 0:
            continue
        fisher = np.zeros((M, M))
        for t in frames:
            A = W * (P[t] / rec.k_true[f])[None, :]
            C = (W[:, on[t]] * var[on[t]]) @ W[:, on[t]].T
            C += 1e-12 * np.trace(C) * np.eye(3)
            fisher += A.T @ np.linalg.solve(C, A)
        cov = np.linalg.pinv(fisher, rcond=1e-13, hermitian=True)
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        seen = on.any(0)
        out[f] = np.where(seen, sd / rec.k_true[f], np.inf)
    return out


def identifiable_k_error(
    rep: SyncReport, load_fs: float = IDENT_LOAD_FS, min_frames: int = IDENT_MIN_FRAMES
) -> dict[str, float | int]:
    """k_m errors over the sensors the data can identify, and the Cramer-Rao bound.

    A sensor is *identifiable* when its calibrated load ``k_m / R_m`` (recovered ``k``, observed
    readings only) exceeds ``load_fs`` of its full scale in at least ``min_frames`` insole frames.
    Returns the count, the RMS relative error over those sensors and over all, the RMS and median
    of :func:`k_crlb` (all sensors read at least once; unread sensors count as 100 %, the prior
    spread being ~20 %), and ``frames_needed_3pct``: loaded insole frames per foot for the
    median sensor's bound to reach 3 % (the bound falls as 1 / sqrt(frames)).
    """
    rec, res = rep.recording, rep.result
    g = np.where(np.isfinite(rec.resistance), 1.0 / rec.resistance, 0.0)
    load = g * res.k[None]
    sel = (load > load_fs * rec.full_scale_n[None, None, :]).sum(0) >= min_frames  # (2, M)
    rel = (res.k - rec.k_true) / rec.k_true
    bound = k_crlb(rec, w1=res.w1)
    b = np.minimum(bound, 1.0)
    med = float(np.median(b))
    loaded = max(1, int(np.mean(res.loaded_frames)))
    return {
        "k_ident_count": int(sel.sum()),
        "k_rms_rel_error_identifiable": float(np.sqrt(np.mean(rel[sel] ** 2))) if sel.any() else float("nan"),
        "k_crlb_rms_rel": float(np.sqrt(np.mean(b**2))),
        "k_crlb_median_rel": med,
        "k_crlb_rms_identifiable": float(np.sqrt(np.mean(b[sel] ** 2))) if sel.any() else float("nan"),
        "k_crlb_below_3pct": int((bound < 0.03).sum()),
        "frames_needed_3pct": float(loaded * (med / 0.03) ** 2),
    }
