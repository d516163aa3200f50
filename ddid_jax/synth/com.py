"""Centre-of-mass designs: ballistic flight, spring-mass stances and a sagittal angular momentum
held through every flight.

For run, jump and hop the whole-body centre of mass is *designed* with exactly ``-g`` vertical
and zero horizontal acceleration whenever no foot is on the floor; in stance its acceleration is
a ground-reaction-force shape per unit mass (:func:`stance_bump`: the spring-mass half-sine,
braking then propulsion), integrated twice (:func:`periodic_integral`). The pelvis then carries
the COM along the design (:func:`com_driven`, :func:`ddid_jax.synth.stance.realise`). In the
flights of jump and hop the pelvis tilt is also corrected so that the sagittal angular momentum
about the COM stays at its take-off value (:func:`conserving_flight`); the correction returns to
zero within the landing stance.
"""

from __future__ import annotations

import math
from typing import Callable

import mujoco
import numpy as np
from scipy.interpolate import CubicSpline

from ddid_jax.errors import InputError
from ddid_jax.kinematics import derivatives, true_runs
from ddid_jax.synth.body import Body
from ddid_jax.synth.curves import smootherstep
from ddid_jax.synth.stance import Stance, Unreachable, fill_footprints, reach_height, realise, stance_contact, stance_samples


# ------------------------------------------------------------------------------------------------
# Centre-of-mass designs from ground-reaction-force shapes
# ------------------------------------------------------------------------------------------------
def periodic_integral(accel: Callable[[np.ndarray], np.ndarray], period: float, n: int = 4096):
    """``x(t)``: the zero-mean periodic double integral of the zero-mean periodic acceleration
    ``accel`` (numerically on ``n`` samples per period, then a periodic cubic spline)."""
    tau = np.arange(n + 1) * (period / n)
    a = accel(tau[:-1])
    a = np.append(a - a.mean(), 0.0)
    a[-1] = a[0]
    v = np.concatenate([[0.0], np.cumsum(0.5 * (a[1:] + a[:-1]) * (period / n))])
    v -= np.trapezoid(v, tau) / period
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * (period / n))])
    x -= np.trapezoid(x, tau) / period
    x[-1] = x[0]
    spline = CubicSpline(tau, x, bc_type="periodic")
    return lambda t: spline(np.mod(np.asarray(t, float), period))


def stance_bump(tau: np.ndarray, t_on: float, tc: float, period: float, shape: str) -> np.ndarray:
    """A unit force shape on the periodic stance ``[t_on, t_on + tc)`` (mod ``period``):
    ``"half_sine"`` sin(pi u); ``"brake_push"`` sin(pi u) sin(2 pi u) (braking then propulsion,
    zero net impulse, never more than the half-sine)."""
    u = np.mod(tau - t_on, period) / tc
    on = u < 1.0
    out = np.zeros_like(u)
    if shape == "half_sine":
        out[on] = np.sin(np.pi * u[on])
    else:
        out[on] = -np.sin(np.pi * u[on]) * np.sin(2 * np.pi * u[on])
    return out


# ------------------------------------------------------------------------------------------------
# Sagittal angular momentum in flight
# ------------------------------------------------------------------------------------------------
FLIGHT_MOMENTUM_PASSES = 2
"""Passes of the flight angular-momentum correction (:func:`_flight_tilt_correction`)."""
MOMENTUM_FADE_S = 0.15
"""Longest window after landing over which the correction's tilt rate fades."""
MOMENTUM_RETURN_S = 0.4
"""Longest time after landing over which the accumulated tilt correction returns to zero."""
MOMENTUM_ONSET_S = 0.04
"""The correction's tilt rate is switched on over this much of each flight's start."""


def _centroidal_momentum(body: Body, t: np.ndarray, q: np.ndarray):
    """Whole-body angular momentum about the COM ``L`` (T, 3) of the uniformly sampled motion
    ``q`` (spline velocities), and ``I`` (T,): the z angular momentum per unit pelvis-tilt rate."""
    qd, _ = derivatives(t, q, method="spline")
    lifted = body.qpos(q)
    m, d = body.m, body.d
    it = body.ix["pelvis_tilt"]
    L = np.empty((t.size, 3))
    I = np.empty(t.size)
    for i in range(t.size):
        d.qpos[:] = lifted.qpos[i]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        for vel, store in ((lifted.jac[i] @ qd[i], "L"), (lifted.jac[i][:, it], "I")):
            d.qvel[:] = vel
            mujoco.mj_comVel(m, d)
            mujoco.mj_subtreeVel(m, d)
            if store == "L":
                L[i] = d.subtree_angmom[0]
            else:
                I[i] = d.subtree_angmom[0][2]
    return L, I


def _flight_tilt_correction(body: Body, t: np.ndarray, q: np.ndarray, contact: np.ndarray) -> np.ndarray:
    """Pelvis-tilt increment (T,) that keeps the sagittal (z) angular momentum about the COM at
    its take-off value through every flight: in flight the tilt rate is raised by
    ``(L_z(take-off) - L_z) / I`` (switched on by a smootherstep over the first
    :data:`MOMENTUM_ONSET_S`, so the take-off is untouched and C2); after landing the rate's jet
    fades (like the swing blends of :mod:`ddid_jax.synth.stance`) and the accumulated tilt returns to zero by a smootherstep, both
    within the landing stance (the ground may exert moments there). Exact only to first order
    (the motion's other parts respond to the tilt), hence :data:`FLIGHT_MOMENTUM_PASSES`."""
    flight = ~contact.any(1)
    runs = [(a, b) for a, b in true_runs(flight) if a > 1 and b < t.size - 2 and b - a >= 3]
    if not runs:
        return np.zeros(t.size)
    L, I = _centroidal_momentum(body, t, q)
    dt = t[1] - t[0]
    total = np.zeros(t.size)
    starts = [a for a, _ in runs[1:]] + [t.size]
    for (a, b), nxt in zip(runs, starts):
        r = np.zeros(t.size)
        on = smootherstep((t[a:b] - t[a - 1]) / MOMENTUM_ONSET_S)
        target = L[a - 1, 2]
        r[a:b] = on * (target - L[a:b, 2]) / I[a:b]
        stop = next((i for i in range(b, t.size) if not contact[i].any()), t.size)  # end of landing stance
        stop = min(stop, nxt)
        room = (stop - b) * dt
        v0, v1 = r[b - 1], (r[b - 1] - r[b - 2]) / dt
        w = min(MOMENTUM_FADE_S, 0.4 * room)
        idx = np.arange(b, stop)
        tau = t[idx] - t[b - 1]
        if w > 0:
            r[idx] = (1 - smootherstep(tau / w)) * v0 + (1 - smootherstep(tau / (0.6 * w))) * v1 * tau
        delta = np.concatenate([[0.0], np.cumsum(0.5 * (r[1:] + r[:-1]) * dt)])
        span = min(0.9 * room, MOMENTUM_RETURN_S)
        if span > 0:
            delta -= delta[-1] * smootherstep((t - t[b - 1]) / span)
        else:
            delta -= delta[-1] * (t > t[b - 1])
        total += delta
    return total


def conserving_flight(body: Body, t: np.ndarray, stances: list[Stance], realise_with) -> np.ndarray:
    """``realise_with(tilt_increment(t))`` repeated with the flight angular-momentum correction
    (:func:`_flight_tilt_correction`) accumulated :data:`FLIGHT_MOMENTUM_PASSES` times. A pass
    whose correction puts a planted foot out of reach (the tilt moves the hips at landing) is
    retried at half and a quarter of its size, then dropped: the motion is never worse than
    without."""
    contact = stance_contact(t, stances)
    corr = np.zeros(t.size)
    q = realise_with(lambda tt: np.zeros(np.size(tt)))
    for _ in range(FLIGHT_MOMENTUM_PASSES):
        step = _flight_tilt_correction(body, t, q, contact)
        if not np.any(step):
            break
        for scale in (1.0, 0.5, 0.25):
            trial = corr + scale * step
            spline = CubicSpline(t, trial, bc_type="natural")  # held constant outside the grid
            try:
                q = realise_with(lambda tt, f=spline: f(np.clip(np.asarray(tt, float), t[0], t[-1])))
            except Unreachable:
                continue
            corr = trial
            break
        else:
            spline = CubicSpline(t, corr, bc_type="natural")
            q = realise_with(lambda tt, f=spline: f(np.clip(np.asarray(tt, float), t[0], t[-1])))
            break
    return q


def com_driven(body: Body, angles: Callable[[np.ndarray], np.ndarray], com_osc: Callable[[np.ndarray], np.ndarray],
               stances: list[Stance], t: np.ndarray, knee_ref: Callable[[np.ndarray], np.ndarray], fn: str,
               margin: float = 3e-3, under_com: float | None = None, conserve_flight: bool = True) -> np.ndarray:
    """Realises a motion whose COM is ``com_osc(t) + (0, y_mean, 0)``: the pelvis follows the
    COM design; ``y_mean`` is the highest that keeps every planted knee flexed at least as
    much as ``knee_ref(t) (T, 2)`` (minus ``margin`` [m]). Footprints missing are taken from
    the reference; with ``under_com`` each is then moved along its heading so that the COM at
    mid-stance is over that fraction of the heel-toe length (the spring-mass leg is symmetric
    about mid-stance, where the force points at the COM). With ``conserve_flight`` the
    sagittal angular momentum is held constant through every flight
    (:func:`conserving_flight`)."""
    ix = body.ix
    y_mean = [0.0]
    tilt = [lambda tt: np.zeros(np.size(tt))]

    def design(tt):
        c = com_osc(tt)
        c[:, 1] += y_mean[0]
        return c

    def reference(tt):
        q = angles(tt)
        q[:, ix["pelvis_tilt"]] += tilt[0](tt)
        q[:, body.pelvis_t] += design(tt) - body.com(q)
        return q

    fill_footprints(body, reference, stances)
    if under_com is not None:  # put the foot under the COM at mid-stance, along the footprint's yaw
        for s in stances:
            c = design(np.array([0.5 * (s.t_on + s.t_off)]))[0]
            d = np.array([math.cos(s.yaw), -math.sin(s.yaw)])
            along = float((np.array([c[0], c[2]]) - s.heel_xz) @ d) - under_com * body.foot_length
            s.heel_xz = s.heel_xz + along * d
    ts = stance_samples(t, stances).t  # frames and the stance-end samples
    q0 = reference(ts)
    env = reach_height(body, ts, q0, stances, knee_ref(ts))
    env = np.nanmin(np.where(np.isnan(env), np.inf, env), axis=1)
    ok = np.isfinite(env)
    if not ok.any():
        raise InputError(f"{fn}: no planted foot in the clip (internal)")
    y_mean[0] = float((env[ok] - q0[ok, ix["pelvis_ty"]]).min()) - margin

    def realise_with(tilt_increment):
        tilt[0] = tilt_increment
        for attempt in range(4):  # the IK'd legs move the COM a little: lower the design if they miss
            try:
                return realise(body, t, reference, stances, com_design=design, fn=fn)
            except Unreachable as e:
                if attempt == 3:
                    raise
                y_mean[0] -= 1.5 * e.miss_m + 2e-3
        raise AssertionError("unreachable")

    if not conserve_flight:
        return realise_with(lambda tt: np.zeros(np.size(tt)))
    return conserving_flight(body, t, stances, realise_with)



__all__ = [
    "FLIGHT_MOMENTUM_PASSES",
    "MOMENTUM_FADE_S",
    "MOMENTUM_ONSET_S",
    "MOMENTUM_RETURN_S",
    "com_driven",
    "conserving_flight",
    "periodic_integral",
    "stance_bump",
]
