"""Single-leg hopping of the 44-DOF body (:func:`hop`).

Sources: hopping at ~2.2 Hz with ~0.2 s flight after Farley et al. (1991) and Hobara et al.
(2009); the spring-mass half-sine force as for running (:mod:`ddid_jax.synth.running`).
"""

from __future__ import annotations

import math

import numpy as np

from ddid_jax.constants import STANDARD_GRAVITY as G
from ddid_jax.errors import InputError
from ddid_jax.model.build import BodyModel
from ddid_jax.synth.body import Body, Motion, check_finite, check_positive, frame_count
from ddid_jax.synth.com import com_driven, periodic_integral, stance_bump
from ddid_jax.synth.curves import periodic_curve
from ddid_jax.synth.running import RUN_BRAKING
from ddid_jax.synth.stance import Stance, stance_contact

HOP_HIP_FLEXION_DEG = ((0, 18), (25, 28), (50, 22), (60, 12), (80, 14), (100, 18))
HOP_KNEE_FLEXION_DEG = ((0, 18), (28, 45), (55, 15), (70, 12), (88, 14), (100, 18))
HOP_ANKLE_DORSIFLEXION_DEG = ((0, -18), (28, 15), (55, -28), (75, -25), (100, -18))
"""Hopping leg (percent of the hop cycle from touch-down, degrees), after Farley et al. (1991)
and Hobara et al. (2009): landing on the forefoot with the knee ~20 deg, mid-stance knee ~45 deg
and ankle ~15 deg dorsiflexion, push-off into ~30 deg plantarflexion."""
HOP_HARMONICS = 5
HOP_FREE_LEG_DEG = (45.0, 95.0, 5.0)
"""Held leg: hip flexion, knee flexion, ankle (foot off the floor behind the standing one)."""
HOP_ARM_ABDUCTION_DEG = 25.0
HOP_TRUNK_LEAN_DEG = 5.0
"""Trunk bending towards the stance leg (lumbar_bending)."""
HOP_FOOT_UNDER_COM = 0.45
"""The COM is over this fraction of the heel-toe length from the heel at mid-stance."""
HOP_FOOT_LATERAL_M = 0.04
"""Stance foot centre line to the right of the clip's mid-plane (the COM is over it)."""


def hop(
    model: BodyModel,
    speed: float = 0.0,
    hop_hz: float = 2.2,
    contact_s: float = 0.25,
    duration_s: float = 2.0,
    fps: float = 100.0,
    phase0: float = 0.0,
    *,
    name: str | None = None,
) -> Motion:
    """Repeated hopping on the right leg, in place (``speed`` 0) or forward, the left leg held
    flexed off the floor; ``hop_hz`` hops per second with ``contact_s`` of contact each (defaults:
    2.2 Hz, 0.25 s contact, 0.2 s flight; Farley et al. 1991, Hobara et al. 2009).

    * Stance: landing on the forefoot (pitch -15 deg, heel down over 30 % of the contact), flat,
      heel rise over the last 45 % to -30 deg at take-off; the footprint is placed so that the
      COM is over :data:`HOP_FOOT_UNDER_COM` of the foot at mid-contact and laterally over the
      foot's centre line.
    * COM: vertical a half-sine force per contact (spring-mass; peak ``pi / 2 / duty`` BW,
      2.8 BW by default), horizontal (forward hopping) braking then propulsion
      (:data:`RUN_BRAKING`), none laterally; ballistic in flight; mean height the highest that
      keeps the stance knee at least as flexed as :data:`HOP_KNEE_FLEXION_DEG`.
    * Reference curves: :data:`HOP_HIP_FLEXION_DEG` etc. for the hopping leg, the free leg
      held at :data:`HOP_FREE_LEG_DEG`, arms abducted :data:`HOP_ARM_ABDUCTION_DEG` with a small
      swing, trunk bent towards the stance leg; in flight the pelvis tilt keeps the sagittal
      angular momentum constant (:func:`ddid_jax.synth.com.conserving_flight`).
    """
    fn = "hop"
    n = frame_count(fn, duration_s, fps, 0.5)
    check_positive(fn, hop_hz=hop_hz, contact_s=contact_s)
    check_finite(fn, speed=speed, phase0=phase0)
    if not 0.0 <= speed <= 3.0:
        raise InputError(f"{fn}: speed = {speed} m/s is outside 0-3 m/s")
    T = 1.0 / hop_hz
    if not 0.3 * T <= contact_s <= 0.8 * T:
        raise InputError(f"{fn}: contact_s = {contact_s} s must be 30-80 % of the hop period {T:.3f} s")
    if not 1.2 <= hop_hz <= 4.0:
        raise InputError(f"{fn}: hop_hz = {hop_hz} is outside 1.2-4 Hz")
    body = Body(model, fn)
    ix = body.ix
    tc = contact_s
    pad = int(math.ceil((T - tc + 0.05) * fps))
    t = (np.arange(n + 2 * pad) - pad) / fps
    t_r = -phase0 * T
    peak = G * T * math.pi / (2.0 * tc)
    Y = periodic_integral(lambda tau: peak * stance_bump(tau, t_r, tc, T, "half_sine") - G, T)
    X = periodic_integral(lambda tau: RUN_BRAKING * peak * stance_bump(tau, t_r, tc, T, "brake_push"), T)

    def com_osc(tt):
        tt = np.asarray(tt, float)
        return np.stack([speed * tt + X(tt), Y(tt), np.full(tt.size, HOP_FOOT_LATERAL_M)], axis=1)

    hip, knee, ankle = (periodic_curve(p, HOP_HARMONICS) for p in
                        (HOP_HIP_FLEXION_DEG, HOP_KNEE_FLEXION_DEG, HOP_ANKLE_DORSIFLEXION_DEG))
    q0 = model.default_q()
    rad = np.deg2rad

    def angles(tt):
        ph = phase0 + np.asarray(tt, float) / T
        q = np.tile(q0, (ph.size, 1))
        c = np.cos(2 * np.pi * ph)
        vals = {
            "hip_flexion_r": rad(hip(ph)), "knee_angle_r": rad(knee(ph)), "ankle_angle_r": rad(ankle(ph)),
            "hip_flexion_l": rad(HOP_FREE_LEG_DEG[0]) + rad(3.0) * c,
            "knee_angle_l": rad(HOP_FREE_LEG_DEG[1]) + rad(4.0) * c,
            "ankle_angle_l": np.full(ph.size, rad(HOP_FREE_LEG_DEG[2])),
            "pelvis_tilt": np.full(ph.size, rad(-5.0)),
            "lumbar_bending": np.full(ph.size, rad(HOP_TRUNK_LEAN_DEG)),
            "lumbar_extension": rad(-3.0) + rad(2.0) * c,
        }
        for sd in "rl":
            vals[f"arm_add_{sd}"] = np.full(ph.size, -rad(HOP_ARM_ABDUCTION_DEG))
            vals[f"arm_flex_{sd}"] = rad(10.0) + rad(10.0) * c
            vals[f"elbow_flex_{sd}"] = rad(30.0) + rad(5.0) * c
        for nm, v in vals.items():
            if nm in ix:
                q[:, ix[nm]] = v
        return q

    rad1 = math.radians
    L = body.foot_length
    stances = []
    for j in range(math.floor(t[0] / T + phase0) - 2, math.ceil(t[-1] / T + phase0) + 2):
        t_on = (j - phase0) * T
        if t_on + tc < t[0] or t_on > t[-1]:
            continue
        mid = t_on + 0.5 * tc
        cx = com_osc(np.array([mid]))[0, 0]
        stances.append(Stance(0, t_on, t_on + tc, rad1(-15.0), rad1(-30.0), 0.3 * tc, 0.45 * tc,
                               np.array([cx - HOP_FOOT_UNDER_COM * L, HOP_FOOT_LATERAL_M]), 0.0,
                               rate_on=4.0, rate_off=-5.0))
    kr = body.ix["knee_angle_r"]

    def knee_ref(tt):
        k = angles(tt)[:, [kr, kr]]
        return k

    q = com_driven(body, angles, com_osc, stances, t, knee_ref, fn)
    clip = slice(pad, pad + n)
    return Motion(name or (f"hop_{speed:g}ms" if speed else "hop"), "hop", t[clip] - t[pad], q[clip],
                  stance_contact(t, stances)[clip], float(fps))


__all__ = [
    "HOP_ANKLE_DORSIFLEXION_DEG",
    "HOP_FOOT_LATERAL_M",
    "HOP_FOOT_UNDER_COM",
    "HOP_FREE_LEG_DEG",
    "HOP_HIP_FLEXION_DEG",
    "HOP_KNEE_FLEXION_DEG",
    "hop",
]
