"""Running of the 44-DOF body (:func:`run`): a flight phase in every step, the centre of mass
ballistic in flight and a spring-mass bounce in stance.

Sources: hip, knee and ankle after Novacheck (1998) "The biomechanics of running", Gait Posture
7:77-95, Fig. 6-8 (about 3.2 m/s: hip -10..+40 deg, knee 15-40 in stance and up to ~95 in swing,
ankle -20..+20); stride frequency and duty factor after Cavanagh & Kram (1989) and Novacheck
(1998) (stride frequency ~1.4 Hz at 3 m/s, contact ~35 % of the stride); vertical
ground-reaction force a half-sine (the spring-mass model, Blickhan 1989), horizontal a
braking/propulsion pair (:mod:`ddid_jax.synth.com`).
"""

from __future__ import annotations

import math

import numpy as np

from ddid_jax.constants import STANDARD_GRAVITY as G
from ddid_jax.errors import InputError
from ddid_jax.model.build import BodyModel
from ddid_jax.synth.body import Body, Motion, check_finite, check_positive, frame_count, model_height
from ddid_jax.synth.com import com_driven, periodic_integral, stance_bump
from ddid_jax.synth.curves import periodic_curve
from ddid_jax.synth.stance import Stance, reference_rolls, stance_contact

RUN_TOE_OFF = 0.365
"""Toe-off in the key points below, fraction of the cycle (Novacheck 1998, ~3.2 m/s)."""
RUN_HIP_FLEXION_DEG = ((0, 32), (10, 26), (25, 8), (36.5, -8), (45, -6), (60, 16), (75, 36), (87, 40), (100, 32))
RUN_KNEE_FLEXION_DEG = ((0, 20), (12, 38), (24, 30), (36.5, 18), (48, 45), (60, 80), (70, 95), (82, 70), (93, 28),
                        (100, 20))
RUN_ANKLE_DORSIFLEXION_DEG = ((0, 4), (10, 16), (20, 18), (30, 5), (36.5, -16), (46, -14), (58, 2), (72, 8), (88, 8),
                              (100, 4))
"""Sagittal running curves (percent of the cycle from right foot strike, degrees), read off
Novacheck (1998) Fig. 6-8 at jogging/running speed: hip -8..+40, knee 18-38 in stance and 95
in swing, ankle -16..+18 (rear-foot strike)."""
RUN_HARMONICS = 8
RUN_PELVIS_TILT_DEG = (-8.0, 3.0)  # mean (anterior), amplitude twice per stride
RUN_PELVIS_LIST_DEG = 5.0
RUN_PELVIS_ROTATION_DEG = 6.0
RUN_LUMBAR_EXTENSION_DEG = 3.0  # trunk 5 deg forward overall
RUN_HIP_ADDUCTION_DEG = (3.0, 4.0)  # mean (narrow base), amplitude
RUN_ARM_SWING_DEG = (-5.0, 30.0)  # mean, amplitude of arm_flex
RUN_ELBOW_FLEXION_DEG = (85.0, 15.0)
RUN_ARM_ABDUCTION_DEG = 10.0
RUN_BRAKING = 0.15
"""Peak horizontal / vertical force of the braking-propulsion shape (Cavanagh & Lafortune 1980:
~0.3-0.5 BW braking peaks under ~2.5 BW)."""
RUN_LATERAL = 0.03
"""Peak lateral / vertical force (towards the other side, alternating)."""
RUN_FOOT_UNDER_COM = None
"""``None``: footprints where the reference curves put the feet in mid-stance. A fraction
``x``: each footprint moved so that the COM at mid-stance is over ``x`` of the heel-toe length
instead (the spring-mass symmetric stance); with the 0.25 s contact that puts the foot ~0.3 m
ahead at touch-down and asks for a much more crouched stance, so it is off."""
RUN_CONSERVE_FLIGHT = False
"""Whether to hold the sagittal angular momentum constant in the running flights as for hop and
jump. Off: the correction (a few degrees of pelvis tilt per flight) would have to be undone
within the short stance, which moves the centre of pressure the stance asks for far off the
foot; left uncorrected, the flight's change of angular momentum is removed by the spacetime
optimiser with a few degrees of trunk motion."""
RUN_FOOT_FLAT = 0.2
RUN_HEEL_RISE = 0.5
"""Foot flat and heel rise, fractions of the stance (rear-foot strike)."""
RUN_FOOT_SLAP = 2.0
"""As :data:`WALK_FOOT_SLAP`, for the foot strike."""
RUN_PUSH_OFF = 2.0
"""The foot's pitch rate at toe-off, in units of the reference curves' (the foot plantarflexing
fast as it leaves gives the leg the length the rising, advancing COM asks for, so the stance
knee has stopped extending at toe-off as in Novacheck's curves)."""


def run_cadence(model: BodyModel, speed: float) -> tuple[float, float]:
    """``(stride frequency [Hz], duty factor)`` at ``speed`` [m/s]: stride frequency
    ``(1.27 + 0.05 v) sqrt(1.75 / height)`` (1.42 Hz, 170 steps/min, at 3 m/s; Cavanagh & Kram
    1989, Weyand et al. 2000), duty factor ``0.35 - 0.04 (v - 3)`` clipped to [0.25, 0.45]
    (contact ~0.25 s at 3 m/s, ~0.21 s at 4 m/s)."""
    f = (1.27 + 0.05 * speed) * math.sqrt(1.75 / model_height(model))
    duty = float(np.clip(0.35 - 0.04 * (speed - 3.0), 0.25, 0.45))
    return f, duty


def _warp(phase: np.ndarray, duty: float) -> np.ndarray:
    """Smooth monotone phase warp mapping ``duty`` onto the curves' toe-off ``RUN_TOE_OFF``."""
    k = (RUN_TOE_OFF - duty) * 2 * np.pi / math.sin(2 * np.pi * duty)
    k = float(np.clip(k, -0.8, 0.8))
    return phase + k * np.sin(2 * np.pi * phase) / (2 * np.pi)


def _run_angles(model: BodyModel, phase: np.ndarray, duty: float) -> np.ndarray:
    rad = np.deg2rad
    hip, knee, ankle = (periodic_curve(p, RUN_HARMONICS) for p in
                        (RUN_HIP_FLEXION_DEG, RUN_KNEE_FLEXION_DEG, RUN_ANKLE_DORSIFLEXION_DEG))
    q = np.tile(model.default_q(), (phase.size, 1))
    ix = {n: i for i, n in enumerate(model.coordinate_names)}
    c, s = np.cos(2 * np.pi * phase), np.sin(2 * np.pi * phase)
    vals = {}
    for side, off, sign in (("r", 0.0, 1.0), ("l", 0.5, -1.0)):
        w = _warp((phase + off) % 1.0, duty)
        vals[f"hip_flexion_{side}"] = rad(hip(w))
        vals[f"knee_angle_{side}"] = rad(knee(w))
        vals[f"ankle_angle_{side}"] = rad(ankle(w))
        vals[f"hip_adduction_{side}"] = rad(RUN_HIP_ADDUCTION_DEG[0]) + rad(RUN_HIP_ADDUCTION_DEG[1]) * sign * s
        vals[f"arm_flex_{side}"] = rad(RUN_ARM_SWING_DEG[0]) - rad(RUN_ARM_SWING_DEG[1]) * sign * c
        vals[f"arm_add_{side}"] = np.full_like(phase, -rad(RUN_ARM_ABDUCTION_DEG))
        vals[f"elbow_flex_{side}"] = rad(RUN_ELBOW_FLEXION_DEG[0]) - rad(RUN_ELBOW_FLEXION_DEG[1]) * sign * c
    vals["pelvis_tilt"] = rad(RUN_PELVIS_TILT_DEG[0]) + rad(RUN_PELVIS_TILT_DEG[1]) * np.cos(4 * np.pi * phase)
    vals["pelvis_list"] = -rad(RUN_PELVIS_LIST_DEG) * s
    vals["pelvis_rotation"] = rad(RUN_PELVIS_ROTATION_DEG) * c
    vals["lumbar_extension"] = np.full_like(phase, rad(RUN_LUMBAR_EXTENSION_DEG))
    vals["lumbar_rotation"] = -0.8 * vals["pelvis_rotation"]
    vals["lumbar_bending"] = -0.7 * vals["pelvis_list"]
    for name, v in vals.items():
        if name in ix:
            q[:, ix[name]] = v
    return q


def run(
    model: BodyModel,
    speed: float = 3.0,
    duration_s: float = 2.0,
    fps: float = 100.0,
    phase0: float = 0.0,
    *,
    name: str | None = None,
) -> Motion:
    """Running along +X at ``speed`` [m/s] with a flight phase in every step.

    * Cadence and duty factor from :func:`run_cadence`; stances: each foot from its strike
      (phase 0 right, 0.5 left) for ``duty`` of the cycle (rear-foot strike, flat after
      :data:`RUN_FOOT_FLAT` and heel rise over the last :data:`RUN_HEEL_RISE` of the stance,
      pitch at strike and toe-off from the reference curves); flight ``0.5 - duty`` per step.
    * Reference curves after Novacheck (1998) (:data:`RUN_HIP_FLEXION_DEG` etc., smoothly
      warped so their toe-off falls at ``duty``), pelvis, trunk and arm patterns as listed in
      the module constants.
    * COM designed from ground-reaction-force shapes (:func:`stance_bump`): vertical a
      half-sine per stance (impulse = body weight x step time; peak ``pi / (4 duty)`` BW,
      2.2 BW at 3 m/s), horizontal braking then propulsion (:data:`RUN_BRAKING`), lateral
      towards the other side (:data:`RUN_LATERAL`); ballistic (-g, constant horizontal velocity)
      in flight. Its mean height is the highest that keeps the stance knees at least as flexed
      as the reference curve; the pelvis follows from the COM.
    * The flight's angular momentum is not corrected (:data:`RUN_CONSERVE_FLIGHT`).
    """
    fn = "run"
    n = frame_count(fn, duration_s, fps, 0.5)
    check_positive(fn, speed=speed)
    check_finite(fn, phase0=phase0)
    if not 1.8 <= speed <= 6.0:
        raise InputError(f"{fn}: speed = {speed} m/s is outside the 1.8-6 m/s this running model covers")
    body = Body(model, fn)
    f, duty = run_cadence(model, speed)
    T, tc = 1.0 / f, duty / f
    pad = int(math.ceil((T * (1 - duty) + 0.05) * fps))
    t = (np.arange(n + 2 * pad) - pad) / fps
    m, g = body.mass, G
    peak = g * (0.5 * T) * math.pi / (2.0 * tc)  # half-sine vertical acceleration peak (per kg)
    t_r = -phase0 * T  # a right-foot strike
    ay = lambda tau: peak * (stance_bump(tau, t_r, tc, T, "half_sine")
                             + stance_bump(tau, t_r + 0.5 * T, tc, T, "half_sine")) - g
    ax = lambda tau: RUN_BRAKING * peak * (stance_bump(tau, t_r, tc, T, "brake_push")
                                           + stance_bump(tau, t_r + 0.5 * T, tc, T, "brake_push"))
    az = lambda tau: RUN_LATERAL * peak * (-stance_bump(tau, t_r, tc, T, "half_sine")
                                           + stance_bump(tau, t_r + 0.5 * T, tc, T, "half_sine"))
    X, Y, Z = (periodic_integral(a, T) for a in (ax, ay, az))
    del m

    def com_osc(tt):
        return np.stack([speed * tt + X(tt), Y(tt), Z(tt)], axis=1)

    def angles(tt):
        return _run_angles(model, phase0 + f * tt, duty)

    stances = []
    p_lo, p_hi = phase0 + f * t[0], phase0 + f * t[-1]
    for k, off in ((0, 0.0), (1, 0.5)):
        for j in range(math.floor(p_lo) - 2, math.ceil(p_hi) + 2):
            p_on, p_off = j + off, j + off + duty
            if p_off < p_lo or p_on > p_hi:
                continue
            stances.append(Stance(foot=k, t_on=(p_on - phase0) / f, t_off=(p_off - phase0) / f,
                                   d_on=RUN_FOOT_FLAT * tc, d_off=RUN_HEEL_RISE * tc))
    reference_rolls(body, angles, stances)
    for s in stances:
        if s.pitch_on > 0:  # foot slap as for walking
            s.rate_on = min(s.rate_on, -RUN_FOOT_SLAP * s.pitch_on / s.d_on)
            s.acc_on = 0.0
        s.rate_off *= RUN_PUSH_OFF
        s.acc_off = 0.0
    kr, kl = body.ix["knee_angle_r"], body.ix["knee_angle_l"]
    q = com_driven(body, angles, com_osc, stances, t, lambda tt: angles(tt)[:, [kr, kl]], fn,
                    under_com=RUN_FOOT_UNDER_COM, conserve_flight=RUN_CONSERVE_FLIGHT)
    clip = slice(pad, pad + n)
    return Motion(name or f"run_{speed:g}ms", "run", t[clip] - t[pad], q[clip], stance_contact(t, stances)[clip], float(fps))


__all__ = [
    "RUN_ANKLE_DORSIFLEXION_DEG",
    "RUN_BRAKING",
    "RUN_CONSERVE_FLIGHT",
    "RUN_HIP_FLEXION_DEG",
    "RUN_KNEE_FLEXION_DEG",
    "RUN_LATERAL",
    "run",
    "run_cadence",
]
