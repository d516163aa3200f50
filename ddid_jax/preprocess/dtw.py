"""Gait-cycle patterns by dynamic time warping (paper Section 4, Figure 4).

The paper registers 120 walking sequences with dynamic time warping [Myers and Rabiner 1981]
and averages joint angles, joint torques, contact forces and the foot-aligned centre of
pressure. Here:

1. :func:`segment_cycles`: gait cycles are right heel strike to the next right heel strike,
   heel strikes being the onsets of ``contact[:, 0]`` (debounced: at least ``min_on`` frames
   loaded after at least ``min_off`` frames unloaded); cycles whose duration is far from the
   median are dropped.
2. Each cycle is resampled to ``n_points`` samples (linear time normalisation) and registered to
   a reference with :func:`dtw` on z-scored joint angles (hip, knee, ankle flexion): a
   derivative-free dynamic programme with the symmetric slope constraint of Myers & Rabiner
   (local steps (1,1), (1,2), (2,1): the warp's slope stays within [1/2, 2]) and fixed end
   points. The reference starts as the cycle nearest to all others (medoid) and is replaced by
   the mean of the registered cycles for ``n_iter`` rounds.
3. Registered cycles are averaged point by point (mean and standard deviation).

Channels (:data:`CHANNELS`): hip, knee and ankle flexion (degrees; knee flexion positive
whatever the model's sign convention), vertical and fore-aft ground force of the right foot
(% body weight; fore-aft positive along the direction of travel), the right foot's COP along
the foot from the heel (stance only), and, when inverse-dynamics
torques are given, hip, knee and ankle flexion torques (N m / kg). Values that were not
measured (foot loaded off the plates, swing-phase COP) are NaN and left out of the averages.

Foot-aligned COP: with the foot's heel and toe points from the kinematics (``foot_points``,
e.g. :func:`ddid_jax.preprocess.checks.body_kinematics` or :func:`ddid_jax.dynamics.foot_segments`),
the COP is projected on the floor onto the heel-to-toe line of the foot at that frame, in % of
the heel-to-toe distance (0 = heel point, 100 = toe point). Without kinematics the foot is placed
from its COP track (:func:`ddid_jax.preprocess.sync.foot_track_from_cop`), in % of a nominal
``foot_length_m``; that placement assumes the COP track is centred on the sole, so it cannot show
where on the foot the load really is.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np
from jaxtyping import Float

from ddid_jax.dynamics.wrench import chi_to_wrench
from ddid_jax.errors import InputError
from ddid_jax.io import grf as grf_io
from ddid_jax.io.records import TrialRecord
from ddid_jax.constants import STANDARD_GRAVITY

__all__ = [
    "CHANNELS",
    "N_POINTS",
    "Patterns",
    "dtw",
    "warp_to_reference",
    "segment_cycles",
    "average_cycles",
    "register_cycles",
    "cycle_channels",
    "patterns",
    "plot_patterns",
]

GRAVITY = STANDARD_GRAVITY
N_POINTS = 101
"""Samples per normalised gait cycle (0, 1, ..., 100 %)."""

CHANNELS: dict[str, str] = {
    "knee_flexion": "deg",
    "hip_flexion": "deg",
    "ankle_dorsiflexion": "deg",
    "vgrf": "% BW",
    "ap_grf": "% BW",
    "cop_progression": "% heel-to-toe",
    "hip_torque": "N m/kg",
    "knee_torque": "N m/kg",
    "ankle_torque": "N m/kg",
}
"""Pattern channels and units (torques only when torques are given)."""

_ANGLES = {"hip_flexion": "hip_flexion_r", "knee_flexion": "knee_angle_r", "ankle_dorsiflexion": "ankle_angle_r"}
_TORQUES = {"hip_torque": "hip_flexion_r", "knee_torque": "knee_angle_r", "ankle_torque": "ankle_angle_r"}
_REGISTER_ON = ("hip_flexion", "knee_flexion", "ankle_dorsiflexion")


# --------------------------------------------------------------------------------------------
# DTW
# --------------------------------------------------------------------------------------------


def dtw(x: np.ndarray, y: np.ndarray, window: int | None = None) -> tuple[np.ndarray, float]:
    """Dynamic time warping of ``x`` (n, d) onto ``y`` (m, d) with a slope constraint.

    Local distance: squared Euclidean. Local steps into ``(i, j)``: from ``(i-1, j-1)``
    (weight 2 d(i, j)), ``(i-1, j-2)`` and ``(i-2, j-1)`` (weight ``2 d(i, j) + d`` of the skipped
    intermediate point, the symmetric form of Myers & Rabiner), so every path has slope in
    [1/2, 2]; the path runs from (0, 0) to (n-1, m-1). ``window`` optionally bounds
    ``|i - j m/n|`` (Sakoe-Chiba band).

    Returns:
        ``(path, cost)``: (L, 2) int index pairs ``(i, j)``, and the accumulated cost divided by
        ``n + m``.

    Raises:
        InputError: empty inputs, mismatched feature sizes, or lengths more than a factor 2
            apart (no path satisfies the slope constraint).
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    x = x[:, None] if x.ndim == 1 else x
    y = y[:, None] if y.ndim == 1 else y
    n, m = x.shape[0], y.shape[0]
    if n < 2 or m < 2 or x.shape[1] != y.shape[1]:
        raise InputError(f"dtw needs two sequences of >= 2 samples with one feature size, got {x.shape} and {y.shape}")
    if not (m - 1 <= 2 * (n - 1) and n - 1 <= 2 * (m - 1)):
        raise InputError(f"dtw slope constraint [1/2, 2] cannot join lengths {n} and {m}")
    d = ((x[:, None, :] - y[None, :, :]) ** 2).sum(-1)
    if window is not None:
        jj = np.arange(m)[None, :]
        ii = np.arange(n)[:, None] * (m - 1) / (n - 1)
        d = np.where(np.abs(jj - ii) <= window, d, np.inf)
    D = np.full((n, m), np.inf)
    move = np.zeros((n, m), dtype=np.int8)  # 0: diagonal, 1: (i-1, j-2), 2: (i-2, j-1)
    D[0, 0] = 2 * d[0, 0]
    for i in range(1, n):
        c0 = np.full(m, np.inf)
        c0[1:] = D[i - 1, :-1] + 2 * d[i, 1:]
        c1 = np.full(m, np.inf)
        c1[2:] = D[i - 1, :-2] + d[i, 1:-1] + 2 * d[i, 2:]
        c2 = np.full(m, np.inf)
        if i >= 2:
            c2[1:] = D[i - 2, :-1] + d[i - 1, 1:] + 2 * d[i, 1:]
        c = np.stack([c0, c1, c2])
        move[i] = np.argmin(c, axis=0)
        D[i] = c[move[i], np.arange(m)]
    if not np.isfinite(D[-1, -1]):
        raise InputError("dtw found no path within the window")
    path = [(n - 1, m - 1)]
    i, j = n - 1, m - 1
    while (i, j) != (0, 0):
        mv = move[i, j]
        if mv == 0:
            i, j = i - 1, j - 1
            path.append((i, j))
        elif mv == 1:
            path.append((i, j - 1))
            i, j = i - 1, j - 2
            path.append((i, j))
        else:
            path.append((i - 1, j))
            i, j = i - 2, j - 1
            path.append((i, j))
    return np.asarray(path[::-1], dtype=int), float(D[-1, -1] / (n + m))


def warp_to_reference(values: np.ndarray, path: np.ndarray, m: int) -> np.ndarray:
    """Values (n, C) of a sequence put on the reference's ``m`` samples along a DTW path.

    Each reference sample gets the NaN-aware mean of the sequence samples the path joins to it.
    """
    v = np.asarray(values, float)
    v = v[:, None] if v.ndim == 1 else v
    out = np.zeros((m, v.shape[1]))
    cnt = np.zeros((m, v.shape[1]))
    vi = v[path[:, 0]]
    ok = np.isfinite(vi)
    np.add.at(out, path[:, 1], np.where(ok, vi, 0.0))
    np.add.at(cnt, path[:, 1], ok)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(cnt > 0, out / cnt, np.nan)


# --------------------------------------------------------------------------------------------
# Cycles
# --------------------------------------------------------------------------------------------


def segment_cycles(
    contact: np.ndarray, *, min_on: int = 3, min_off: int = 3, duration_tol: float = 0.4
) -> list[tuple[int, int]]:
    """Gait cycles ``[start, stop)`` from heel strike to the next heel strike of one foot.

    Args:
        contact: (T,) bool, the foot loaded.
        min_on: an onset counts when at least this many loaded frames follow it ...
        min_off: ... and at least this many unloaded frames precede it.
        duration_tol: cycles whose length differs from the median by more than this fraction
            are dropped (a missed or spurious heel strike).
    """
    c = np.asarray(contact, dtype=bool).reshape(-1)
    onsets = []
    for i in np.flatnonzero(c[1:] & ~c[:-1]) + 1:
        if i >= min_off and not c[i - min_off : i].any() and i + min_on <= c.size and c[i : i + min_on].all():
            onsets.append(int(i))
    cycles = [(a, b) for a, b in zip(onsets[:-1], onsets[1:])]
    if not cycles:
        return []
    med = np.median([b - a for a, b in cycles])
    return [(a, b) for a, b in cycles if abs((b - a) - med) <= duration_tol * med]


def _resample(values: np.ndarray, n: int) -> np.ndarray:
    """(L, C) -> (n, C) by linear interpolation on normalised time (NaN kept local)."""
    L = values.shape[0]
    s = np.linspace(0.0, L - 1, n)
    i0 = np.clip(np.floor(s).astype(int), 0, L - 2)
    f = (s - i0)[:, None]
    a, b = values[i0], values[i0 + 1]
    out = (1 - f) * a + f * b
    # where one neighbour is NaN, take the nearer sample
    near = np.where(f < 0.5, a, b)
    return np.where(np.isnan(out), near, out)


def cycle_channels(
    trial: TrialRecord,
    *,
    body_mass_kg: float | None = None,
    torques: np.ndarray | None = None,
    foot_length_m: float = 0.26,
    foot_points: np.ndarray | None = None,
) -> tuple[dict[str, np.ndarray], float]:
    """(T,) per-frame channels of the right side of one trial (see the module docstring).

    ``foot_points``: optional (T, 2, 2, 3) heel and toe points of each foot (world frame,
    ``dynamics.foot_segments`` layout); when given, the COP channel is foot-aligned with them.

    Returns:
        ``(channels, body_weight_n)``; body weight from ``body_mass_kg`` or, when not given, the
        mean total vertical force over the trial's complete right gait cycles.
    """
    from ddid_jax.preprocess.sync import foot_track_from_cop, insole_layout

    names = list(trial.coordinate_names)
    out: dict[str, np.ndarray] = {}
    for ch, coord in _ANGLES.items():
        if coord not in names:
            raise InputError(f"trial '{trial.name}' has no coordinate '{coord}'")
        v = np.degrees(trial.q[:, names.index(coord)])
        if ch == "knee_flexion" and np.nanmedian(v) < 0:  # gait2354 style: flexion negative
            v = -v
        out[ch] = v
    cycles = segment_cycles(trial.contact[:, 0])
    if body_mass_kg is not None:
        bw = float(body_mass_kg) * GRAVITY
    else:
        if not cycles:
            raise InputError(f"trial '{trial.name}': no complete gait cycle to estimate body weight; give body_mass_kg")
        fy = trial.chi[:, :, 1].sum(1)
        bw = float(np.mean(np.concatenate([fy[a:b] for a, b in cycles])))
    meas = trial.measured[:, 0]
    chi = trial.chi[:, 0]
    w = chi_to_wrench(trial.chi, trial.cop_height, xp=np)
    loads = grf_io.FootLoads(
        time=trial.time, force=w.force, cop=w.cop, free_moment=w.free_moment,
        loaded=trial.contact.copy(), measured=trial.measured.all(1),
        plate_height=np.asarray(trial.cop_height, float), source=trial.name,
    )
    layout = insole_layout(foot_length_m=foot_length_m)
    track = foot_track_from_cop(loads, layout)
    d = track.heading[:, 0]
    out["vgrf"] = np.where(meas, 100.0 * chi[:, 1] / bw, np.nan)
    out["ap_grf"] = np.where(meas, 100.0 * (chi[:, 0] * d[:, 0] + chi[:, 2] * d[:, 1]) / bw, np.nan)
    reliable = meas & (chi[:, 1] > 0.05 * bw)
    if foot_points is not None:
        fp = np.asarray(foot_points, float)
        if fp.shape != (trial.n_frames, 2, 2, 3):
            raise InputError(f"foot_points for '{trial.name}' must have shape {(trial.n_frames, 2, 2, 3)}, got {fp.shape}")
        heel, toe = fp[:, 0, 0][:, [0, 2]], fp[:, 0, 1][:, [0, 2]]
        axis = toe - heel
        s = ((chi[:, 3:5] - heel) * axis).sum(-1) / np.maximum((axis * axis).sum(-1), 1e-12)
        out["cop_progression"] = np.where(reliable, 100.0 * s, np.nan)
    else:
        uv = track.to_foot_frame(loads.cop[..., [0, 2]])[:, 0]
        out["cop_progression"] = np.where(reliable, 100.0 * uv[:, 0] / foot_length_m, np.nan)
    if torques is not None:
        tau = np.asarray(torques, float)
        if tau.shape != trial.q.shape:
            raise InputError(f"torques for '{trial.name}' must have shape {trial.q.shape}, got {tau.shape}")
        mass = bw / GRAVITY
        for ch, coord in _TORQUES.items():
            v = tau[:, names.index(coord)] / mass
            if ch == "knee_torque" and np.nanmedian(np.degrees(trial.q[:, names.index(coord)])) < 0:
                v = -v
            out[ch] = v
    return out, bw


def register_cycles(
    cycles: np.ndarray, register_on: Sequence[int], *, n_iter: int = 2, window: int | None = None
) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """DTW-register time-normalised cycles (K, N, C) on the channels ``register_on``.

    Returns:
        ``(registered, reference, paths)``: (K, N, C) cycles on the reference's samples, the
        (N, len(register_on)) final reference (z-scored features) and the K DTW paths.
    """
    K, N, C = cycles.shape
    feat = cycles[:, :, list(register_on)]
    mu = np.nanmean(feat, axis=(0, 1))
    sd = np.nanstd(feat, axis=(0, 1)) + 1e-12
    z = np.nan_to_num((feat - mu) / sd)
    if K == 1:
        path = np.stack([np.arange(N), np.arange(N)], 1)
        return cycles.copy(), z[0], [path]
    dist = np.array([[np.mean((z[a] - z[b]) ** 2) for b in range(K)] for a in range(K)])
    ref = z[int(np.argmin(dist.sum(1)))]
    for _ in range(max(1, n_iter)):
        paths = [dtw(z[k], ref, window)[0] for k in range(K)]
        warped = np.stack([warp_to_reference(z[k], paths[k], N) for k in range(K)])
        ref = np.nanmean(warped, axis=0)
    registered = np.stack([warp_to_reference(cycles[k], paths[k], N) for k in range(K)])
    return registered, ref, paths


def average_cycles(cycles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """NaN-aware mean, standard deviation and count over cycles (K, N, C) -> (N, C) each."""
    c = np.asarray(cycles, float)
    n = np.isfinite(c).sum(0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n > 0, np.nansum(c, 0) / np.maximum(n, 1), np.nan)
        var = np.where(n > 0, np.nansum((c - mean) ** 2, 0) / np.maximum(n, 1), np.nan)
    return mean, np.sqrt(var), n


@dataclasses.dataclass(frozen=True, eq=False)
class Patterns:
    """Averaged, DTW-registered gait-cycle patterns.

    Attributes:
        phase: (N,) gait cycle, % (0-100).
        channels: channel names (:data:`CHANNELS` keys present).
        units: unit per channel.
        mean, sd: (N, C) mean and standard deviation of the registered cycles.
        count: (N, C) cycles contributing at each point (NaNs left out).
        cycles: (K, N, C) registered cycles.
        cycles_linear: (K, N, C) cycles with linear time normalisation only.
        sources: (K,) ``(trial name, start frame, stop frame)`` of each cycle.
        label: a title (e.g. the category).
    """

    phase: Float[np.ndarray, " N"]
    channels: tuple[str, ...]
    units: tuple[str, ...]
    mean: Float[np.ndarray, "N C"]
    sd: Float[np.ndarray, "N C"]
    count: np.ndarray
    cycles: Float[np.ndarray, "K N C"]
    cycles_linear: Float[np.ndarray, "K N C"]
    sources: tuple[tuple[str, int, int], ...]
    label: str = ""

    @property
    def n_cycles(self) -> int:
        return int(self.cycles.shape[0])

    def channel(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """``(mean, sd)`` of one channel, (N,) each."""
        i = self.channels.index(name)
        return self.mean[:, i], self.sd[:, i]


def patterns(
    trials: Sequence[TrialRecord],
    *,
    body_mass_kg: Mapping[str, float] | None = None,
    torques: Mapping[str, np.ndarray] | None = None,
    foot_points: Mapping[str, np.ndarray] | None = None,
    n_points: int = N_POINTS,
    n_iter: int = 2,
    window: int | None = None,
    label: str = "",
) -> Patterns:
    """Segment, DTW-register and average the right-foot gait cycles of ``trials``.

    Args:
        trials: database trials (walking or running).
        body_mass_kg: ``{trial name or subject key: kg}``; otherwise body weight is the mean
            total vertical force over the trial's complete cycles.
        torques: ``{trial name: (T, C) joint torques}`` (e.g. inverse dynamics); torque channels
            appear only when every trial has one.
        foot_points: ``{trial name: (T, 2, 2, 3)}`` heel and toe points from the kinematics; the
            COP of those trials is foot-aligned with them (:func:`cycle_channels`).
        n_points: samples per cycle.
        n_iter: reference refinement rounds.
        window: optional DTW band half-width, samples.
    """
    with_tau = bool(torques) and all(t.name in torques for t in trials)
    names = [c for c in CHANNELS if with_tau or not c.endswith("_torque")]
    lin, srcs = [], []
    for tr in trials:
        mass = None
        if body_mass_kg:
            mass = body_mass_kg.get(tr.name, body_mass_kg.get(tr.subject))
        cyc = segment_cycles(tr.contact[:, 0])
        if not cyc:
            continue
        fp = None if not foot_points else foot_points.get(tr.name)
        ch, _ = cycle_channels(tr, body_mass_kg=mass, torques=torques[tr.name] if with_tau else None, foot_points=fp)
        arr = np.stack([ch[c] for c in names], -1)
        for a, b in cyc:
            lin.append(_resample(arr[a : b + 1], n_points))
            srcs.append((tr.name, int(a), int(b)))
    if not lin:
        raise InputError("no complete right gait cycle (heel strike to heel strike) in the given trials")
    lin_arr = np.stack(lin)
    reg, _, _ = register_cycles(lin_arr, [names.index(c) for c in _REGISTER_ON], n_iter=n_iter, window=window)
    mean, sd, n = average_cycles(reg)
    return Patterns(
        phase=np.linspace(0.0, 100.0, n_points), channels=tuple(names), units=tuple(CHANNELS[c] for c in names),
        mean=mean, sd=sd, count=n, cycles=reg, cycles_linear=lin_arr, sources=tuple(srcs), label=label,
    )


_TITLES = {
    "knee_flexion": "Knee flexion", "hip_flexion": "Hip flexion", "ankle_dorsiflexion": "Ankle dorsiflexion",
    "vgrf": "Vertical GRF", "ap_grf": "Fore-aft GRF", "cop_progression": "COP along foot (from heel)",
    "hip_torque": "Hip flexion torque", "knee_torque": "Knee flexion torque", "ankle_torque": "Ankle dorsiflexion torque",
}


def plot_patterns(pats: Patterns, path: str, *, show_cycles: bool = True) -> None:
    """Figure-4-style grid: one panel per channel, mean (red) with a +-1 sd band, over 0-100 %."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    C = len(pats.channels)
    ncol = 3
    nrow = int(np.ceil(C / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.0 * nrow), squeeze=False)
    for k, (name, unit) in enumerate(zip(pats.channels, pats.units)):
        ax = axes[k // ncol, k % ncol]
        if show_cycles:
            for c in pats.cycles[:, :, k]:
                ax.plot(pats.phase, c, color="0.75", lw=0.6)
        m, s = pats.mean[:, k], pats.sd[:, k]
        ax.fill_between(pats.phase, m - s, m + s, color="tab:red", alpha=0.25, lw=0)
        ax.plot(pats.phase, m, color="tab:red", lw=2)
        ax.set_title(_TITLES.get(name, name))
        ax.set_ylabel(unit)
        ax.set_xlim(0, 100)
        ax.grid(alpha=0.3)
        if k // ncol == nrow - 1 or k + ncol >= C:
            ax.set_xlabel("gait cycle (%)")
    for k in range(C, nrow * ncol):
        axes[k // ncol, k % ncol].axis("off")
    trials = sorted({s[0] for s in pats.sources})
    fig.suptitle(f"{pats.label} patterns: {pats.n_cycles} DTW-registered right gait cycles from {len(trials)} trials "
                 "(mean, +-1 sd, cycles in grey)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
