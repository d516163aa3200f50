"""Walking and turning of the 44-DOF body (:func:`walk`, :func:`turn`).

The gait curves, pelvis rotations, trunk and arms, lateral sway and stride length are those of
:mod:`ddid_jax.synth.gait` (Winter 1991, Perry 1992); on top of them each foot is planted from
heel strike to toe-off (stance timing after Perry 1992: toe-off at 61 %, foot flat at 10 %), the
pelvis is placed low enough for the planted legs to reach their feet, and the whole-body COM
moves along the path at the walking speed plus its fluctuation (~+-6 %, fastest in double
support: the inverted pendulum), which keeps the fore-aft forces walking-sized. The COM's height
is not regulated: the spacetime optimiser corrects it (:mod:`ddid_jax.synth.correction`).
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from ddid_jax.constants import STANDARD_GRAVITY as G
from ddid_jax.errors import InputError
from ddid_jax.model.build import BodyModel
from ddid_jax.synth.body import Body, Motion, check_finite, check_positive, frame_count
from ddid_jax.synth.gait import PELVIS_SWAY_M, gait_pose, stride_length
from ddid_jax.synth.stance import (
    Stance,
    Unreachable,
    fill_footprints,
    reach_height,
    realise,
    reference_rolls,
    stance_contact,
    stance_samples,
)

WALK_TOE_OFF = 0.61
"""Toe-off of each foot, fraction of the gait cycle from its heel strike (Perry 1992: 60-62 %)."""
WALK_FOOT_FLAT = 0.10
"""Heel strike to foot flat, fraction of the cycle (Perry 1992: loading response, 0-10 %)."""
WALK_FOOT_SLAP = 2.0
"""Pitch rate right after heel strike, in units of the mean rate ``pitch_on / foot-flat time``
(at least; the reference's if faster):
the foot rolling down about the heel lowers and advances the ankle, which keeps the nearly
straight leading leg from having to flex at singular rates."""
WALK_HEEL_RISE = 0.22
"""Heel rise to toe-off, fraction of the cycle (Perry 1992: heel rise at ~ 35-40 %)."""
WALK_SPEED_FLUCTUATION = 0.06
"""Amplitude of the COM's forward speed fluctuation, fraction of the mean speed: fastest at the
middle of double support, slowest at mid-stance (the inverted pendulum), twice per stride;
peak fore-aft force ``0.06 v 4 pi f m`` (0.1 BW at 1.2 m/s)."""
WALK_DOUBLE_SUPPORT_CENTRE = 0.5 * (WALK_TOE_OFF - 0.5)
WALK_KNEE_MIN_DEG = 10.0
"""Stance knees are kept at least this flexed when the pelvis height is chosen (Winter's curve
has 4-5 deg at heel strike and in terminal stance, where the leg is then so close to straight
that the few millimetres the COM design moves the pelvis would put the foot out of reach)."""


def _walk_schedule(body: Body, reference, t: np.ndarray, phase0: float, f: float) -> list[Stance]:
    """Stances of both feet (right heel strike at integer phase, left at half) covering ``t``;
    pitch at heel strike and toe-off from the reference."""
    stances = []
    p_lo, p_hi = phase0 + f * t[0], phase0 + f * t[-1]
    for k, off in ((0, 0.0), (1, 0.5)):
        for n in range(math.floor(p_lo) - 2, math.ceil(p_hi) + 2):
            p_on, p_off = n + off, n + off + WALK_TOE_OFF
            if p_off < p_lo or p_on > p_hi:
                continue
            stances.append(Stance(foot=k, t_on=(p_on - phase0) / f, t_off=(p_off - phase0) / f,
                                   d_on=WALK_FOOT_FLAT / f, d_off=WALK_HEEL_RISE / f))
    reference_rolls(body, reference, stances)
    for s in stances:  # foot slap: roll down at least 1.5 x the mean rate right after heel strike
        s.rate_on = min(s.rate_on, -WALK_FOOT_SLAP * s.pitch_on / s.d_on)
        s.acc_on = 0.0
    return stances



WALK_GRID = 256
"""Samples per stride of the walking geometry analysis (pelvis height, footprint offset)."""
WALK_ENVELOPE_WINDOW = 0.05
"""Half-width (fraction of the stride) of the running minimum under the legs' reach envelope;
the pelvis height is that minimum smoothed by a Gaussian of a third of it."""


def _periodic_lower(y: np.ndarray, window: float, harmonics: int = 16) -> Callable[[np.ndarray], np.ndarray]:
    """A smooth 1-periodic function below the periodic samples ``y`` (uniform phase grid):
    running minimum over +-``window``, Gaussian smoothing (sigma = window / 3), truncated
    Fourier series, lowered by its largest excess over ``y``."""
    n = y.size
    w = max(1, int(round(window * n)))
    ero = np.min(np.stack([np.roll(y, s) for s in range(-w, w + 1)]), axis=0)
    sig = w / 3.0
    kern = np.exp(-0.5 * (np.arange(-3 * w, 3 * w + 1) / sig) ** 2)
    kern /= kern.sum()
    sm = np.sum(np.stack([kern[i] * np.roll(ero, s) for i, s in enumerate(range(-3 * w, 3 * w + 1))]), axis=0)
    coef = np.fft.rfft(sm) / n
    coef[harmonics + 1:] = 0.0

    def f(p):
        p = np.asarray(p, float)
        k = np.arange(harmonics + 1)
        arg = 2 * np.pi * np.multiply.outer(p, k)
        wk = np.where(k == 0, 1.0, 2.0)
        return (np.cos(arg) * (wk * coef[: harmonics + 1].real) - np.sin(arg) * (wk * coef[: harmonics + 1].imag)).sum(-1)

    drop = max(0.0, float((f(np.arange(n) / n) - y).max()))
    return lambda p: f(p) - drop


def _walk_functions(body: Body, speed: float, stride_scale: float, phase0: float, f: float, height, turn=None,
                    along_mean: float | None = None):
    """``(reference(t) -> q, design(t) -> COM, along_mean)`` of a walk.

    The reference is the gait curves (:func:`ddid_jax.synth.gait.gait_pose`), the pelvis height
    ``height(phase)``, lateral sway, forward at ``speed`` (bent onto the arc by ``turn``), with
    the pelvis moved along the path so that the COM's along-path motion is the design's: a
    constant speed plus :data:`WALK_SPEED_FLUCTUATION` (fastest in double support, slowest at
    mid-stance, as the inverted pendulum), at the mean offset ``along_mean`` from the pelvis
    path (that of the uncorrected reference over one stride when ``None``). The design leaves the
    COM's height free (NaN) and keeps the reference's lateral motion."""
    model = body.model
    ix = body.ix
    omega = turn.omega if turn is not None else 0.0
    dv = WALK_SPEED_FLUCTUATION * speed

    def base(tt):
        phase = phase0 + f * tt
        q = gait_pose(model, phase, stride_scale)
        q[:, ix["pelvis_tx"]] = speed * tt
        q[:, ix["pelvis_ty"]] = height(phase % 1.0)
        q[:, ix["pelvis_tz"]] = PELVIS_SWAY_M * np.sin(2 * np.pi * phase)
        return q if turn is None else turn(tt, q)

    def along(tt, C):
        psi = omega * tt
        if omega:
            arc = np.stack([speed / omega * np.sin(psi), -speed / omega * (1.0 - np.cos(psi))], 1)
        else:
            arc = np.stack([speed * tt, 0.0 * tt], 1)
        d = np.stack([np.cos(psi), -np.sin(psi)], 1)
        return ((C[:, [0, 2]] - arc) * d).sum(1), d

    if along_mean is None:
        tt = (np.arange(WALK_GRID) / WALK_GRID) / f
        along_mean = float(along(tt, body.com(base(tt)))[0].mean())

    def design_from(tt, q):
        C = body.com(q)
        a, d = along(tt, C)
        s_osc = dv / (4 * np.pi * f) * np.sin(4 * np.pi * (phase0 + f * tt - WALK_DOUBLE_SUPPORT_CENTRE))
        C[:, [0, 2]] -= d * (a - along_mean - s_osc)[:, None]
        C[:, 1] = np.nan
        return C, body.com(q)

    def reference(tt):
        q = base(tt)
        C, C0 = design_from(tt, q)
        q[:, body.pelvis_t] += np.nan_to_num(C - C0)
        return q

    def design(tt):
        return design_from(tt, base(tt))[0]

    return reference, design, along_mean


def _walk_geometry(body: Body, speed: float, stride_scale: float):
    """Footprint shift along the heading, pelvis height (a function of the gait phase) and the
    COM's mean offset along the path of a straight walk: the shift maximises the lowest pelvis
    height at which the planted legs reach their feet with the reference knee flexion; the
    height is a smooth periodic curve just under that reach envelope (:func:`_periodic_lower`)."""
    model = body.model
    f = speed / stride_length(model, speed, stride_scale)
    ix = body.ix
    t = (np.arange(WALK_GRID) / WALK_GRID) / f
    stand = model.default_q()[ix["pelvis_ty"]]
    reference, _, along_mean = _walk_functions(body, speed, stride_scale, 0.0, f, lambda p: np.full(np.shape(p), stand))
    stances = _walk_schedule(body, reference, t, 0.0, f)
    fill_footprints(body, reference, stances)
    q_ref = reference(t)
    knee = np.maximum(q_ref[:, [ix["knee_angle_r"], ix["knee_angle_l"]]], math.radians(WALK_KNEE_MIN_DEG))
    base = [s.heel_xz.copy() for s in stances]
    q0 = q_ref.copy()
    q0[:, ix["pelvis_ty"]] = 0.0
    hip0 = body.anchors(q0)[:, :, 0]

    def envelope(shift):
        for s, h in zip(stances, base):
            s.heel_xz = h + np.array([shift, 0.0])
        r = reach_height(body, t, q_ref, stances, knee, hip0)
        return np.nanmin(np.where(np.isnan(r), np.inf, r), axis=1)

    grid = np.linspace(-0.25, 0.1, 36)
    lows = [envelope(x).min() for x in grid]
    i = int(np.argmax(lows))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    for _ in range(20):  # golden-section refinement of the best shift
        m1, m2 = lo + 0.382 * (hi - lo), lo + 0.618 * (hi - lo)
        if envelope(m1).min() > envelope(m2).min():
            hi = m2
        else:
            lo = m1
    shift = 0.5 * (lo + hi)
    env = envelope(shift)
    if not np.all(np.isfinite(env)):
        raise InputError("walk: the schedule leaves frames without a planted foot (internal)")
    return shift, _periodic_lower(env, WALK_ENVELOPE_WINDOW), along_mean


def walk(
    model: BodyModel,
    speed: float = 1.2,
    stride_scale: float = 1.0,
    duration_s: float = 2.0,
    fps: float = 100.0,
    phase0: float = 0.0,
    *,
    name: str | None = None,
) -> Motion:
    """Straight walking along +X at ``speed`` [m/s].

    Joint curves, pelvis rotations, trunk and arms, lateral sway, stride length
    (``STRIDE_LENGTH_PER_HEIGHT * height * sqrt(speed / 1.2) * stride_scale``; ``stride_scale``
    also scales the sagittal swing amplitudes) and the starting phase ``phase0`` (0 = right heel
    strike) are those of :func:`ddid_jax.synth.gait.synthesize_walk` (Winter 1991, Perry 1992;
    the curves come from :func:`~ddid_jax.synth.gait.gait_pose`). On top of them:

    * stances: each foot from heel strike to toe-off at :data:`WALK_TOE_OFF` of the cycle (double
      support 2 x 11 %); the foot rolls down about the heel over :data:`WALK_FOOT_FLAT` (starting
      at :data:`WALK_FOOT_SLAP` x its mean rate), lies flat, and rolls up about the toe over the
      last :data:`WALK_HEEL_RISE`, with the reference curves' foot pitch (and pitch rate at
      toe-off) at both events; footprints where the reference puts the foot in its flat phase,
      all shifted along the path by the amount that lets the pelvis be highest;
    * pelvis height: not the reference's (Winter's curves put it too high for the leading foot at
      heel strike by ~10 cm on this skeleton) but a smooth periodic curve just under the height
      at which the planted legs reach their feet with the knees at least as flexed as the
      reference curve and :data:`WALK_KNEE_MIN_DEG` (:func:`_walk_geometry`);
    * pelvis along the path: such that the whole-body COM moves at ``speed`` plus the walking
      fluctuation :data:`WALK_SPEED_FLUCTUATION` (iterated with the IK; fore-aft forces stay
      within 0.1-0.15 body weight instead of the ~1 body weight a constant-speed pelvis would
      ask for); its height and lateral motion are not regulated;
    * planted legs by IK (no sliding, lowest point on the floor), swing legs blended, swing feet
      lifted clear of the floor where the blend would graze it (:mod:`ddid_jax.synth.stance`).
    """
    fn = "walk"
    n = frame_count(fn, duration_s, fps, 0.5)
    check_positive(fn, speed=speed, stride_scale=stride_scale)
    check_finite(fn, phase0=phase0)
    if speed > 2.5:
        raise InputError(f"{fn}: speed = {speed} m/s is a run, not a walk (at most 2.5 m/s)")
    body = Body(model, fn)
    return _walk_like(body, fn, "walk", name or f"walk_{speed:g}ms", n, fps, speed, stride_scale, phase0, 0.0)


def _walk_like(body: Body, fn, category, name, n, fps, speed, stride_scale, phase0, turn_rad) -> Motion:
    model = body.model
    ix = body.ix
    f = speed / stride_length(model, speed, stride_scale)
    pad = int(math.ceil((0.45 / f + 0.05) * fps))
    t = (np.arange(n + 2 * pad) - pad) / fps
    shift, height0, along_mean = _walk_geometry(body, speed, stride_scale)
    turn = _turn_path(body, speed, turn_rad, phase0, f, stride_scale, (n - 1) / fps) if turn_rad else None
    drop = [0.0]  # lowered below the clip's own envelope where it is lower (turning, leaning)

    def height(p):
        return height0(p) - drop[0]

    reference, design, _ = _walk_functions(body, speed, stride_scale, phase0, f, height, turn, along_mean)
    stances = _walk_schedule(body, reference, t, phase0, f)
    fill_footprints(body, reference, stances)
    for s in stances:  # the footprint shift along the heading at the stance
        s.heel_xz = s.heel_xz + shift * np.array([math.cos(s.yaw), -math.sin(s.yaw)])
    ts = stance_samples(t, stances).t
    q0 = reference(ts)
    knee = np.maximum(q0[:, [ix["knee_angle_r"], ix["knee_angle_l"]]], math.radians(WALK_KNEE_MIN_DEG))
    env = np.nanmin(np.where(np.isnan(r := reach_height(body, ts, q0, stances, knee)), np.inf, r), axis=1)
    ok = np.isfinite(env)
    drop[0] = max(0.0, float((q0[ok, ix["pelvis_ty"]] - env[ok]).max()))
    for attempt in range(4):  # the IK'd legs move the COM a little: lower the pelvis if they miss
        try:
            # the COM follows the design's motion up to a constant offset (the IK'd legs carry
            # it ~1 cm from the reference posture's; the pelvis keeps that offset, so the nearly
            # straight leading leg at heel strike keeps its reach)
            q = realise(body, t, reference, stances, com_design=design, fn=fn, free_offset=True)
            break
        except Unreachable as e:
            if attempt == 3:
                raise
            drop[0] += 1.5 * e.miss_m + 2e-3
    clip = slice(pad, pad + n)
    return Motion(name, category, t[clip] - t[pad], q[clip], stance_contact(t, stances)[clip], float(fps))


# ------------------------------------------------------------------------------------------------
# Turning
# ------------------------------------------------------------------------------------------------
TURN_MAX_RATE_DEG_S = 120.0
"""Fastest heading change accepted [deg/s] (a 90-degree turn in 0.75 s)."""


def _turn_path(body: Body, speed: float, turn_rad: float, phase0: float, f: float, stride_scale: float,
               clip_s: float):
    """``turn(t, q_straight) -> q``: the straight walk bent onto a circular arc.

    Heading ``psi(t) = omega t`` (constant rate: the path is a circle of radius
    ``speed / omega``); the pelvis follows the arc with its lateral sway along the path normal,
    the whole body leans into the turn by ``atan(speed * omega / g)`` (the lean that points the
    resultant of gravity and the centripetal acceleration along the body), and the pelvis
    rotations are ``Ry(psi) Rx(lean) R_straight`` written back as OpenSim's Z-X-Y
    (tilt, list, rotation). ``omega`` is set so that ``pelvis_rotation`` changes by exactly
    ``turn_rad`` between the clip's first and last frames.
    """
    ix = body.ix
    it, il, ir = ix["pelvis_tilt"], ix["pelvis_list"], ix["pelvis_rotation"]
    tx, tz = ix["pelvis_tx"], ix["pelvis_tz"]

    def bend(tt, q, omega):
        q = q.copy()
        psi = omega * tt
        lean = -math.atan(speed * omega / G)
        R_loc = Rotation.from_euler("ZXY", q[:, [it, il, ir]])
        R = Rotation.from_euler("YX", np.stack([psi, np.full_like(psi, lean)], 1)) * R_loc
        e = R.as_euler("ZXY")
        q[:, it], q[:, il] = e[:, 0], e[:, 1]
        rot = e[:, 2]
        # unwrap continuously around the intended heading
        q[:, ir] = rot + 2 * np.pi * np.round((psi + q[:, ir] * 0 - rot) / (2 * np.pi))
        sway = q[:, tz]
        if abs(omega) > 1e-12:
            ax = speed / omega * np.sin(psi)
            az = -speed / omega * (1.0 - np.cos(psi))
        else:
            ax, az = speed * tt, 0.0 * tt
        q[:, tx] = ax + sway * np.sin(psi)
        q[:, tz] = az + sway * np.cos(psi)
        return q

    model = body.model
    ends = np.array([0.0, clip_s])

    def straight(tt):
        q = gait_pose(model, phase0 + f * tt, stride_scale)
        q[:, tz] = PELVIS_SWAY_M * np.sin(2 * np.pi * (phase0 + f * tt))
        return q

    q_ends = straight(ends)
    omega = turn_rad / clip_s
    for _ in range(4):
        qe = bend(ends, q_ends, omega)
        err = turn_rad - (qe[1, ir] - qe[0, ir])
        omega += err / clip_s
    if abs(math.degrees(omega)) > TURN_MAX_RATE_DEG_S:
        raise InputError(
            f"turn: {math.degrees(turn_rad):g} deg in {clip_s:g} s is faster than {TURN_MAX_RATE_DEG_S:g} deg/s; "
            "use a longer duration_s or a smaller turn_deg")
    fn = lambda tt, q: bend(tt, q, omega)  # noqa: E731
    fn.omega = omega
    return fn


def turn(
    model: BodyModel,
    speed: float = 1.2,
    turn_deg: float = 90.0,
    duration_s: float = 2.5,
    fps: float = 100.0,
    phase0: float = 0.0,
    *,
    stride_scale: float = 1.0,
    name: str | None = None,
) -> Motion:
    """Walking along a circular arc: the heading (``pelvis_rotation``; positive turns left,
    from +X towards -Z) changes by ``turn_deg`` over the clip at a constant rate, the path
    curves accordingly (radius ``speed / rate``), the body leans into the turn, and the legs keep
    walking with the gait of :func:`walk` (same curves, stances, COM speed along the path;
    footprints where the turning reference puts each foot, so the outer steps are longer, and
    each planted foot keeps its yaw while the body turns over it: hip rotation, subtalar and foot
    rotation take it up). The pelvis is lowered below :func:`walk`'s height by whatever this
    clip's leaning, turning legs need to reach their feet. See :func:`_turn_path`."""
    fn = "turn"
    n = frame_count(fn, duration_s, fps, 0.5)
    check_positive(fn, speed=speed, stride_scale=stride_scale)
    check_finite(fn, turn_deg=turn_deg, phase0=phase0)
    if speed > 2.5:
        raise InputError(f"{fn}: speed = {speed} m/s is a run, not a walk (at most 2.5 m/s)")
    if turn_deg == 0:
        raise InputError(f"{fn}: turn_deg must not be 0 (use walk)")
    body = Body(model, fn)
    return _walk_like(body, fn, "turn", name or f"turn_{turn_deg:g}deg", n, fps, speed, stride_scale, phase0,
                      math.radians(turn_deg))



__all__ = [
    "TURN_MAX_RATE_DEG_S",
    "WALK_FOOT_FLAT",
    "WALK_FOOT_SLAP",
    "WALK_HEEL_RISE",
    "WALK_KNEE_MIN_DEG",
    "WALK_SPEED_FLUCTUATION",
    "WALK_TOE_OFF",
    "turn",
    "walk",
]
