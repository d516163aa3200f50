"""A two-footed countermovement jump of the 44-DOF body (:func:`jump`).

Sources: the phases after Linthorne (2001) "Analysis of standing vertical jumps using a force
platform", Am. J. Phys. 69:1198 (unweighting, braking, propulsion, flight ~0.45 s, landing);
countermovement depth ~0.25 m and arm swing after Lees, Vanrenterghem & De Clercq (2004).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from ddid_jax.constants import STANDARD_GRAVITY as G
from ddid_jax.errors import InputError
from ddid_jax.model.build import BodyModel
from ddid_jax.synth.body import Body, Motion, check_finite, check_positive, frame_count, model_height, rot_y
from ddid_jax.synth.com import conserving_flight
from ddid_jax.synth.curves import hermite_path
from ddid_jax.synth.stance import Stance, reach_height, realise, stance_contact

def _knot_curves(model: BodyModel, curves: dict[str, Sequence[tuple[float, float]]]):
    """``angles(t) -> q``: the default pose with every named coordinate following a C2 curve
    through its ``(time, degrees)`` knots, at rest at every knot (extremes and holds)."""
    ix = {n: i for i, n in enumerate(model.coordinate_names)}
    paths = {ix[c]: hermite_path([(tk, math.radians(v), 0.0, 0.0) for tk, v in pts])
             for c, pts in curves.items() if c in ix}
    q0 = model.default_q()

    def angles(tt):
        q = np.tile(q0, (np.size(tt), 1))
        for i, f in paths.items():
            q[:, i] = f(tt)
        return q

    return angles


JUMP_DEPTH_PER_HEIGHT = 0.15
"""Countermovement depth of the COM / body height (0.26 m at 1.75 m; Linthorne 2001: 0.2-0.4 m)."""
JUMP_TAKEOFF_PITCH_DEG = -35.0
JUMP_LANDING_PITCH_DEG = -20.0
JUMP_FOOT_RATE = 8.0
"""Foot pitch rate at take-off (plantarflexing) and landing (heel coming down), rad/s: the feet
rolling on their toes give the COM much of its take-off / landing velocity, so the knees need
not extend / flex at singular rates near full extension."""
JUMP_STANCE_DEG = (3.0, 6.0, 3.0)
"""Hip flexion, knee flexion and ankle dorsiflexion of the quiet stance before and after the jump
(soft knees, as people stand; with straight knees the standing legs would sit on the IK's
singularity and any millimetre of COM adjustment would put the feet out of reach)."""
JUMP_REACH_MARGIN_M = 0.015
"""Take-off and landing COM heights this far below the legs' reach (room for the IK'd legs'
own COM shift and the flight's tilt correction)."""
JUMP_BOTTOM_ACCEL = 1.0
"""COM acceleration at the bottom of the countermovement, g (force 2 BW)."""


def jump(
    model: BodyModel,
    flight_s: float = 0.42,
    duration_s: float = 2.5,
    fps: float = 100.0,
    *,
    forward_m: float = 0.0,
    depth_m: float | None = None,
    name: str | None = None,
) -> Motion:
    """A two-footed countermovement jump: quiet stance, countermovement, push-off, flight of
    ``flight_s`` seconds (jump height ``g flight_s^2 / 8``, 0.22 m by default), landing and
    recovery to quiet stance; vertical, or ``forward_m`` forward (landing footprints that far
    ahead).

    Timeline (s): quiet stance 0.3 (soft knees, :data:`JUMP_STANCE_DEG`), countermovement
    (unweighting and braking) 0.45 to the lowest point
    (COM ``depth_m`` below standing, default :data:`JUMP_DEPTH_PER_HEIGHT` x height), propulsion
    0.28, flight, landing absorption 0.25 to 0.6 x depth, recovery 0.5, then quiet stance to
    ``duration_s`` (phases after Linthorne 2001). The COM's vertical path is a C2 chain of quintic
    Hermite pieces through those events (at rest when standing and at the low points, ``-g`` at
    take-off and landing and ballistic in between; the COM height at take-off and landing is the
    highest the legs reach with the feet pitched :data:`JUMP_TAKEOFF_PITCH_DEG` /
    :data:`JUMP_LANDING_PITCH_DEG` on their toes and the knees at 15 / 25 degrees); horizontally it
    stays over the feet (or moves ``forward_m``, 20 % of it before take-off, 60 % in flight,
    20 % after landing). Feet flat until the heels rise over the last 0.15 s of the push-off;
    landing on the toes, heels down in 0.1 s. Trunk lean, arm swing (back in the
    countermovement, up at take-off) and the flight's leg tuck are knot curves
    (:func:`_knot_curves`); the planted legs are IK, the flight legs blended, and in flight the
    pelvis tilt keeps the sagittal angular momentum at its take-off value
    (:func:`ddid_jax.synth.com.conserving_flight`; undone during the landing).
    """
    fn = "jump"
    check_positive(fn, flight_s=flight_s)
    check_finite(fn, forward_m=forward_m)
    if not 0.25 <= flight_s <= 0.45:
        raise InputError(f"{fn}: flight_s = {flight_s} s is outside the 0.25-0.45 s this jump covers")
    if not 0.0 <= forward_m <= 0.3:
        raise InputError(f"{fn}: forward_m = {forward_m} m is outside the 0-0.3 m this jump covers")
    body = Body(model, fn)
    H = model_height(model)
    depth = JUMP_DEPTH_PER_HEIGHT * H if depth_m is None else depth_m
    check_positive(fn, depth_m=depth)
    t_cm, t_bot = 0.3, 0.75
    t_to = t_bot + 0.28
    t_land = t_to + flight_s
    t_lb = t_land + 0.25
    t_st = t_lb + 0.5
    n = frame_count(fn, duration_s, fps, t_st + 0.05)
    ix = body.ix
    heel_r = 0.15
    sh, sk, sa = JUMP_STANCE_DEG  # quiet stance: knees soft, so the planted legs are never straight
    curves = {
        "pelvis_tilt": [(t_cm, 0), (t_bot, -35), (t_to, 3), (t_lb, -25), (t_st, 0)],
        "lumbar_extension": [(t_cm, 0), (t_bot, -10), (t_to, 5), (t_lb, -8), (t_st, 0)],
        "neck_extension": [(t_cm, 0), (t_bot, 20), (t_to, -4), (t_lb, 15), (t_st, 0)],
        "hip_flexion_r": [(t_cm, sh), (t_bot, 80), (t_to, 0), (t_to + 0.5 * flight_s, 30), (t_land, 15), (t_lb, 60),
                          (t_st, sh)],
        "knee_angle_r": [(t_cm, sk), (t_bot, 90), (t_to, 15), (t_to + 0.5 * flight_s, 40), (t_land, 25), (t_lb, 70),
                         (t_st, sk)],
        "ankle_angle_r": [(t_cm, sa), (t_bot, 25), (t_to, -35), (t_to + 0.5 * flight_s, -15), (t_land, -20),
                          (t_lb, 20), (t_st, sa)],
        "arm_flex_r": [(t_cm, 0), (t_bot, -50), (t_to, 140), (t_lb, 25), (t_st, 0)],
        "elbow_flex_r": [(t_cm, 10), (t_bot, 30), (t_to, 20), (t_land, 30), (t_st, 10)],
        "arm_add_r": [(t_cm, -5), (t_to, -15), (t_land, -15), (t_st, -5)],
    }
    for c in list(curves):
        if c.endswith("_r"):
            curves[c[:-2] + "_l"] = curves[c]
    angles = _knot_curves(model, curves)
    # footprints: where the standing pose puts the feet; landing ones forward_m ahead
    q_stand = angles(np.array([0.0]))
    q_stand[:, body.pelvis_t[[0, 2]]] = 0.0
    q_stand[:, ix["pelvis_ty"]] -= body.feet(q_stand)[0][0, :, :, 1].min()  # soles on the floor
    P, R, _ = body.feet(q_stand)
    yaw = body.attitude(R)[0, :, 0]
    rad = math.radians
    stances = []
    for k in range(2):
        F = P[0, k] - body.u[k] @ rot_y(yaw[k]).T
        xz = np.array([F[:, 0].mean(), F[:, 2].mean()])
        stances.append(Stance(k, -10.0, t_to, 0.0, rad(JUMP_TAKEOFF_PITCH_DEG), 0.0, heel_r, xz, float(yaw[k]),
                               rate_off=-JUMP_FOOT_RATE))
        stances.append(Stance(k, t_land, duration_s + 10.0, rad(JUMP_LANDING_PITCH_DEG), 0.0, 0.12, 0.0,
                               xz + np.array([forward_m, 0.0]), float(yaw[k]), rate_on=JUMP_FOOT_RATE))
    # COM heights: standing, and the highest the legs reach at take-off / landing
    com_stand = body.com(q_stand)[0]
    y_s, x_s, z_s = com_stand[1], com_stand[0], com_stand[2]
    ev = np.array([t_to, t_land])
    q_ev = angles(ev)
    q_ev[:, ix["pelvis_tx"]] = x_s - (body.com(q_ev)[:, 0] - q_ev[:, ix["pelvis_tx"]]) + np.array([0.2, 0.8]) * forward_m
    knee = np.radians([[15.0, 15.0], [25.0, 25.0]])
    reach = reach_height(body, ev, q_ev, stances, knee).min(1)
    c_y = body.com(q_ev)[:, 1] - q_ev[:, ix["pelvis_ty"]]
    y_to, y_land = reach + c_y - JUMP_REACH_MARGIN_M
    v_to = (y_land - y_to) / flight_s + 0.5 * G * flight_s
    Y = hermite_path([(0.0, y_s, 0, 0), (t_cm, y_s, 0, 0), (t_bot, y_s - depth, 0, JUMP_BOTTOM_ACCEL * G),
                      (t_to, y_to, v_to, -G), (t_land, y_land, v_to - G * flight_s, -G),
                      (t_lb, y_s - 0.6 * depth, 0, JUMP_BOTTOM_ACCEL * G), (t_st, y_s, 0, 0)])
    vx = 0.6 * forward_m / flight_s
    Xc = hermite_path([(t_cm, x_s, 0, 0), (t_to, x_s + 0.2 * forward_m, vx, 0),
                       (t_land, x_s + 0.8 * forward_m, vx, 0), (t_st, x_s + forward_m, 0, 0)])

    def design(tt):
        return np.stack([Xc(tt), Y(tt), np.full(np.size(tt), z_s)], axis=1)

    tilt = [lambda tt: np.zeros(np.size(tt))]

    def reference(tt):
        q = angles(tt)
        q[:, ix["pelvis_tilt"]] += tilt[0](tt)
        q[:, body.pelvis_t] += design(tt) - body.com(q)
        return q

    def realise_with(tilt_increment):
        tilt[0] = tilt_increment
        return realise(body, t, reference, stances, com_design=design, fn=fn)

    t = np.arange(n) / fps
    q = conserving_flight(body, t, stances, realise_with)
    return Motion(name or "jump", "jump", t, q, stance_contact(t, stances), float(fps))


__all__ = [
    "JUMP_BOTTOM_ACCEL",
    "JUMP_DEPTH_PER_HEIGHT",
    "JUMP_FOOT_RATE",
    "JUMP_LANDING_PITCH_DEG",
    "JUMP_REACH_MARGIN_M",
    "JUMP_STANCE_DEG",
    "JUMP_TAKEOFF_PITCH_DEG",
    "jump",
]
