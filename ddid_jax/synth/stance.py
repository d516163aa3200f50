"""Stances and the realisation of a reference motion: planted feet that do not slide, swing
legs that join them C2, and a pelvis that carries the centre of mass along a design.

* **Planted feet**: each :class:`Stance` plants one foot on a footprint for ``[t_on, t_off]``
  and rolls it (heel strike, flat, heel rise) along a quintic pitch curve; the lowest contact
  point stays on the floor (y = 0) and the pivot where it is. The leg coordinates are the
  body's inverse kinematics for that pose (:meth:`ddid_jax.synth.body.Body.solve_legs`).
* **Swing legs** follow the reference curves plus an offset ``Delta = q_IK - q_ref`` carried
  over from the planted leg: across a swing a straight line between the lift-off and
  touch-down values plus, in a window after lift-off and before touch-down, the planted
  offset's value, velocity and acceleration at the event, each faded by a smootherstep
  (:func:`_blend`; the jets come from IK at four sub-frame samples at each event). So position,
  velocity and acceleration are continuous at every contact event. Where the blend would let a
  swing foot graze the floor, a C2 bump on hip, knee or ankle flexion lifts it clear
  (:data:`SWING_CLEARANCE_M`).
* **Centre of mass**: with a COM design, the pelvis translation is
  ``com_design - (com - pelvis)`` of the current posture, iterated with the leg IK to a fixed
  point (the COM depends on the legs, the stance legs on the pelvis) (:func:`realise`).
* **Contact labels** are the stance schedule (:func:`stance_contact`): a foot is in contact
  exactly while it is planted. Swing feet approach and leave the floor tangentially, so a height
  threshold would label a few swing frames near the floor as contact; the schedule does not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np

from ddid_jax.errors import InputError
from ddid_jax.synth.body import Body, rot_y
from ddid_jax.synth.curves import hermite_path, smootherstep

IK_TOLERANCE_M = 1e-4
"""A stance foot whose IK misses its pose by more than this [m] makes the motion unreachable
(:class:`InputError`)."""
COM_TOLERANCE_M = 5e-5
"""The pelvis-COM fixed point stops when the COM is this close to its design [m]."""
BLEND_WINDOW_S = 0.12
"""Longest window after lift-off / before touch-down over which a swing leg's offset from its
reference fades from the planted value to the straight line across the swing (at most 45 % of
the swing)."""
BLEND_VELOCITY = 0.6
BLEND_ACCELERATION = 0.3
"""The offset's velocity and acceleration terms at lift-off / touch-down fade over these
fractions of the blend window (each term ``x tau^k / k!`` times ``1 - smootherstep``: the jet
is kept to second order at the event, and a large planted acceleration cannot throw the swing
leg far)."""


@dataclass
class Stance:
    """One planted foot over ``[t_on, t_off]``.

    Pitch (toes up positive): ``pitch_on`` at touch-down (with rate and acceleration
    ``rate_on``, ``acc_on``) rolling to flat over ``d_on`` (quintic Hermite), flat, then from the
    last ``d_off`` to ``pitch_off`` (``rate_off``, ``acc_off``) at lift-off. Rates that would make
    a roll overshoot through flat are scaled down until it does not (the pivot may only change
    while the foot is flat). Footprint: heel (x, z) and yaw, estimated from the reference when
    ``None``."""

    foot: int
    t_on: float
    t_off: float
    pitch_on: float = 0.0
    pitch_off: float = 0.0
    d_on: float = 0.1
    d_off: float = 0.1
    heel_xz: np.ndarray | None = None
    yaw: float | None = None
    rate_on: float = 0.0
    acc_on: float = 0.0
    rate_off: float = 0.0
    acc_off: float = 0.0

    def _rolls(self):
        if getattr(self, "_cache", None) is None:
            def roll(t0, jet0, t1, jet1, value):
                for scale in (1.0, 0.7, 0.5, 0.3, 0.15, 0.0):
                    j0 = (jet0[0], jet0[1] * scale, jet0[2] * scale)
                    j1 = (jet1[0], jet1[1] * scale, jet1[2] * scale)
                    f = hermite_path([(t0, *j0), (t1, *j1)])
                    x = f(np.linspace(t0, t1, 101))
                    if np.all(x * value >= -1e-12):
                        return f
                return f

            on = roll(self.t_on, (self.pitch_on, self.rate_on, self.acc_on), self.t_on + self.d_on, (0, 0, 0),
                      self.pitch_on) if self.d_on > 0 and self.pitch_on else None
            off = roll(self.t_off - self.d_off, (0, 0, 0), self.t_off, (self.pitch_off, self.rate_off, self.acc_off),
                       self.pitch_off) if self.d_off > 0 and self.pitch_off else None
            object.__setattr__(self, "_cache", (on, off))
        return self._cache

    def pitch(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, float)
        on, off = self._rolls()
        out = np.zeros_like(t)
        if on is not None:
            m = t < self.t_on + self.d_on
            out[m] += on(t[m])
        if off is not None:
            m = t > self.t_off - self.d_off
            out[m] += off(t[m])
        return out

    def flat_window(self) -> tuple[float, float]:
        a, b = self.t_on + self.d_on, self.t_off - self.d_off
        if b <= a:
            mid = 0.5 * (self.t_on + self.t_off)
            return mid, mid
        return a, b


DERIVATIVE_STEP_S = 5e-4
"""Step of the one-sided differences that give the IK offset's velocity and acceleration at a
stance's ends (4 samples, errors O(h^3) and O(h^2))."""


def _check_stances(stances: list[Stance]) -> None:
    for k in range(2):
        ss = sorted([s for s in stances if s.foot == k], key=lambda s: s.t_on)
        for s in ss:
            if s.t_off - s.t_on < 4 * DERIVATIVE_STEP_S:
                raise InputError(f"internal: stance too short {s}")
            if s.pitch_on > 0 and s.pitch_off < 0 and s.d_on + s.d_off > s.t_off - s.t_on:
                raise InputError("stance too short for its heel-strike and push-off roll; lower the speed or the cadence")
        for a, b in zip(ss[:-1], ss[1:]):
            if b.t_on <= a.t_off:
                raise InputError("internal: overlapping stances of one foot")


def fill_footprints(body: Body, reference: Callable[[np.ndarray], np.ndarray], stances: list[Stance]) -> None:
    """Fills the missing footprints from the reference foot poses in the stance's flat window
    (yaw: circular mean; heel: least-squares flat placement of all contact points)."""
    need = [s for s in stances if s.heel_xz is None or s.yaw is None]
    if not need:
        return
    times = np.concatenate([np.linspace(*s.flat_window(), 9) for s in need])
    P, R, _ = body.feet(reference(times))
    att = body.attitude(R)
    for i, s in enumerate(need):
        sel = slice(9 * i, 9 * i + 9)
        k = s.foot
        if s.yaw is None:
            yaw = att[sel, k, 0]
            s.yaw = float(math.atan2(np.sin(yaw).mean(), np.cos(yaw).mean()))
        if s.heel_xz is None:
            F = (P[sel, k] - (body.u[k] @ rot_y(s.yaw).T)[None]).reshape(-1, 3)
            s.heel_xz = np.array([F[:, 0].mean(), F[:, 2].mean()])


def stance_contact(t: np.ndarray, stances: list[Stance]) -> np.ndarray:
    """``(T, 2)`` contact labels of the frames ``t``: a foot is in contact while it is planted."""
    c = np.zeros((t.size, 2), bool)
    for s in stances:
        c[(t >= s.t_on) & (t <= s.t_off), s.foot] = True
    return c


class StanceSamples(NamedTuple):
    """The frames plus, per stance, 4 samples at each end (for the offset's derivatives)."""

    t: np.ndarray  # all sample times
    frames: np.ndarray  # indices of the output frames in t
    ends: dict  # id(stance) -> (indices at t_on + i h, indices at t_off - i h), i = 0..3


def stance_samples(t_frames: np.ndarray, stances: list[Stance]) -> StanceSamples:
    """The frames ``t_frames`` followed by 4 samples :data:`DERIVATIVE_STEP_S` apart at each end
    of every stance."""
    h = DERIVATIVE_STEP_S
    extra, keys = [], []
    for s in stances:
        extra += [s.t_on + i * h for i in range(4)] + [s.t_off - i * h for i in range(4)]
        keys.append(id(s))
    t_all = np.concatenate([t_frames, np.asarray(extra, float)])
    n = t_frames.size
    ends = {}
    for j, key in enumerate(keys):
        base = n + 8 * j
        ends[key] = (np.arange(base, base + 4), np.arange(base + 4, base + 8))
    return StanceSamples(t_all, np.arange(n), ends)


def _ik_targets(body: Body, t: np.ndarray, stances: list[Stance]) -> list[dict[int, np.ndarray]]:
    targets: list[dict[int, np.ndarray]] = [dict() for _ in t]
    for s in stances:
        sel = np.flatnonzero((t >= s.t_on - 1e-12) & (t <= s.t_off + 1e-12))
        if sel.size == 0:
            continue
        pts = body.pose_points(s.foot, s.heel_xz, s.yaw, s.pitch(t[sel]))
        for i, p in zip(sel, pts):
            targets[i][s.foot] = p
    return targets


def _end_jet(delta: np.ndarray, idx: np.ndarray, sign: float) -> np.ndarray:
    """(value, velocity, acceleration) of ``delta`` at a stance end from 4 one-sided samples
    ``idx`` at ``end + sign * i * h`` (sign +1 at touch-down, -1 at lift-off)."""
    h = DERIVATIVE_STEP_S
    d0, d1, d2, d3 = delta[idx]
    v = (-11 * d0 + 18 * d1 - 9 * d2 + 2 * d3) / (6 * h) * sign
    a = (2 * d0 - 5 * d1 + 4 * d2 - d3) / h**2
    return np.stack([d0, v, a])


def _blend(smp: StanceSamples, q_ik: np.ndarray, q_ref: np.ndarray, body: Body, stances: list[Stance],
           window_s: float) -> np.ndarray:
    """``q_ref`` with the leg offsets ``q_ik - q_ref`` of the planted legs; across every swing
    the offset is a straight line ``M`` between its lift-off and touch-down values plus, in a
    window of up to ``window_s`` after lift-off (before touch-down), the planted offset's
    second-order jet there with each term faded by a smootherstep:
    ``M + (1 - S_0)(d0 - M) + (1 - S_1) d1 tau + (1 - S_2) d2 tau^2 / 2``. Since ``S`` has zero
    first and second derivatives at 0, value, velocity and acceleration are continuous (C2)."""
    t = smp.t
    q = q_ref.copy()
    for k in range(2):
        cols = body.legs[k]
        delta = q_ik[:, cols] - q_ref[:, cols]
        ss = sorted([s for s in stances if s.foot == k], key=lambda s: s.t_on)
        out = np.zeros_like(delta)
        on = np.zeros(t.size, bool)
        jets = {id(s): (_end_jet(delta, smp.ends[id(s)][0], 1.0), _end_jet(delta, smp.ends[id(s)][1], -1.0))
                for s in ss}
        for s in ss:
            m = (t >= s.t_on - 1e-12) & (t <= s.t_off + 1e-12)
            out[m] = delta[m]
            on |= m
        # swings: before the first stance, between stances, after the last
        bounds = [None] + ss + [None]
        for a, b in zip(bounds[:-1], bounds[1:]):
            lo = -np.inf if a is None else a.t_off
            hi = np.inf if b is None else b.t_on
            m = (t > lo) & (t < hi) & ~on
            if not m.any():
                continue
            tt = t[m]
            ja = jets[id(a)][1] if a is not None else None
            jb = jets[id(b)][0] if b is not None else None
            if ja is not None and jb is not None:
                u = ((tt - lo) / (hi - lo))[:, None]
                M = (1 - u) * ja[0] + u * jb[0]
                w = min(window_s, 0.45 * (hi - lo))
            elif ja is not None:
                M = np.broadcast_to(ja[0], (tt.size, cols.size)).copy()
                w = window_s
            elif jb is not None:
                M = np.broadcast_to(jb[0], (tt.size, cols.size)).copy()
                w = window_s
            else:
                continue
            D = M.copy()
            for jet, tau in ((ja, tt - lo), (jb, hi - tt)):
                if jet is None:
                    continue
                tau = tau[:, None]
                sgn = 1.0 if jet is ja else -1.0
                D += (1.0 - smootherstep(tau / w)) * (jet[0] - M)
                D += (1.0 - smootherstep(tau / (w * BLEND_VELOCITY))) * jet[1] * sgn * tau
                D += (1.0 - smootherstep(tau / (w * BLEND_ACCELERATION))) * 0.5 * jet[2] * tau**2
            out[m] = D
        q[:, cols] = q_ref[:, cols] + out
    return q


SWING_CLEARANCE_M = 0.01
"""Lowest contact point of a swing foot at least this high in mid-swing (rising from 0 at lift-off
and to 0 at touch-down over :data:`SWING_CLEARANCE_RAMP` of the swing)."""
SWING_CLEARANCE_RAMP = 0.3


def _swing_bump(u: np.ndarray) -> np.ndarray:
    r = SWING_CLEARANCE_RAMP
    return smootherstep(u / r) * smootherstep((1.0 - u) / r)


def _clear_swings(body: Body, t: np.ndarray, q: np.ndarray, stances: list[Stance]) -> np.ndarray:
    """Lifts swing feet that dip under the clearance profile by a C2 bump (zero with its first
    two derivatives at lift-off and touch-down) on hip flexion, knee flexion or ankle
    dorsiflexion of that leg, whichever needs the smallest amplitude."""
    q = q.copy()
    for k in range(2):
        s_ = "rl"[k]
        ss = sorted([s for s in stances if s.foot == k], key=lambda s: s.t_on)
        for a, b in zip(ss[:-1], ss[1:]):
            m = np.flatnonzero((t > a.t_off) & (t < b.t_on))
            if m.size < 3:
                continue
            u = (t[m] - a.t_off) / (b.t_on - a.t_off)
            bump = _swing_bump(u)
            need = SWING_CLEARANCE_M * bump
            for _ in range(3):
                h = body.feet(q[m])[0][:, k, :, 1].min(-1)
                short = need - h
                if short.max() <= 1e-4:
                    break
                best = None
                dirs = {"hip": {f"hip_flexion_{s_}": 1.0}, "knee": {f"knee_angle_{s_}": 1.0},
                        "ankle": {f"ankle_angle_{s_}": 1.0},
                        "hip+knee": {f"hip_flexion_{s_}": 0.5, f"knee_angle_{s_}": 1.0}}
                for d in dirs.values():
                    trial = q[m].copy()
                    for c, w in d.items():
                        trial[:, body.ix[c]] += 0.05 * w * bump
                    sens = (body.feet(trial)[0][:, k, :, 1].min(-1) - h) / 0.05
                    bad = short > 1e-4
                    if np.any(sens[bad] <= 1e-4):
                        continue
                    amp = float(np.max(short[bad] / sens[bad]))
                    if best is None or amp < best[0]:
                        best = (amp, d)
                if best is None:
                    break
                amp = min(best[0] * 1.1, 0.5)
                for c, w in best[1].items():
                    q[m, body.ix[c]] += amp * w * bump
    return q


def realise(
    body: Body,
    t_frames: np.ndarray,
    reference: Callable[[np.ndarray], np.ndarray],
    stances: list[Stance],
    com_design: Callable[[np.ndarray], np.ndarray] | None = None,
    iterations: int = 8,
    fn: str = "motion",
    free_offset: bool = False,
) -> np.ndarray:
    """The motion at ``t_frames``: leg IK on the stances, C2 swing blends, and (with
    ``com_design(t) -> (T, 3)``, NaN on axes left free) the pelvis translation that puts the
    whole-body COM on the design (fixed-point iteration with the IK; with ``free_offset`` up to
    a constant offset, i.e. only the design's motion is imposed). Footprints must be set."""
    _check_stances(stances)
    smp = stance_samples(t_frames, stances)
    q_ref = reference(smp.t)
    C = None
    if com_design is not None:  # first guess of the pelvis from the reference posture
        C = com_design(smp.t)
        q_ref[:, body.pelvis_t] += np.nan_to_num(C - body.com(q_ref))
    targets = _ik_targets(body, smp.t, stances)
    q_ik = q_ref.copy()
    for _ in range(iterations if C is not None else 1):
        q_ik[:, body.pelvis_t] = q_ref[:, body.pelvis_t]
        q_ik, resid = body.solve_legs(q_ik, q_ref, targets)
        q = _clear_swings(body, smp.t, _blend(smp, q_ik, q_ref, body, stances, BLEND_WINDOW_S), stances)
        if C is None:
            break
        err = np.nan_to_num(C - body.com(q))  # NaN: an axis the design leaves free
        if free_offset:
            err -= err[smp.frames].mean(0)
        q_ref[:, body.pelvis_t] += err
        if np.abs(err).max() < COM_TOLERANCE_M:
            break
    if C is not None:
        q[:, body.pelvis_t] += err
    stance_resid = max((resid[i, k] for i in range(smp.t.size) for k in targets[i]), default=0.0)
    if stance_resid > IK_TOLERANCE_M:
        raise Unreachable(
            f"{fn}: the legs cannot reach the planted feet (IK misses by {stance_resid * 1000:.1f} mm); "
            "use a lower speed / stride_scale or a shorter jump", stance_resid
        )
    return q[smp.frames]


class Unreachable(InputError):
    """The legs cannot reach a planted foot; ``miss_m`` says by how much (the generators lower
    the pelvis by about that and try again)."""

    def __init__(self, message: str, miss_m: float):
        super().__init__(message)
        self.miss_m = miss_m


def reach_height(body: Body, t: np.ndarray, q_ref: np.ndarray, stances: list[Stance], knee: np.ndarray,
                 hip0: np.ndarray | None = None) -> np.ndarray:
    """(T, 2): the pelvis height at which each planted leg reaches its ankle centre with knee
    flexion ``knee`` (T, 2) [rad], the other coordinates as in ``q_ref``; NaN where the foot is
    not planted. ``hip0``: the hip centres (T, 2, 3) at pelvis height 0, if known."""
    if hip0 is None:
        q0 = q_ref.copy()
        q0[:, body.ix["pelvis_ty"]] = 0.0
        hip0 = body.anchors(q0)[:, :, 0]
    out = np.full((t.size, 2), np.nan)
    for s in stances:
        sel = np.flatnonzero((t >= s.t_on) & (t <= s.t_off))
        if sel.size == 0:
            continue
        k = s.foot
        ankle = body.pose_points(k, s.heel_xz, s.yaw, s.pitch(t[sel]), u=body.ankle_u[k])[:, 0]
        d = ankle - hip0[sel, k]
        D = body.span(knee[sel, k])
        out[sel, k] = d[:, 1] + np.sqrt(np.maximum(D**2 - d[:, 0] ** 2 - d[:, 2] ** 2, 0.0))
    return out


def reference_rolls(body: Body, reference, stances: list[Stance], h: float = 2e-3) -> None:
    """Pitch, pitch rate and acceleration at touch-down and lift-off from the reference foot."""
    off = np.array([-2, -1, 0, 1, 2]) * h
    times = np.array([x + o for s in stances for x in (s.t_on, s.t_off) for o in off])
    att = body.attitude(body.feet(reference(times))[1])[:, :, 1]
    for i, s in enumerate(stances):
        for j, end in enumerate(("on", "off")):
            p = att[10 * i + 5 * j: 10 * i + 5 * j + 5, s.foot]
            setattr(s, f"pitch_{end}", float(p[2]))
            setattr(s, f"rate_{end}", float((p[0] - 8 * p[1] + 8 * p[3] - p[4]) / (12 * h)))
            setattr(s, f"acc_{end}", float((-p[0] + 16 * p[1] - 30 * p[2] + 16 * p[3] - p[4]) / (12 * h * h)))


__all__ = [
    "BLEND_ACCELERATION",
    "BLEND_VELOCITY",
    "BLEND_WINDOW_S",
    "COM_TOLERANCE_M",
    "DERIVATIVE_STEP_S",
    "IK_TOLERANCE_M",
    "SWING_CLEARANCE_M",
    "SWING_CLEARANCE_RAMP",
    "Stance",
    "StanceSamples",
    "Unreachable",
    "fill_footprints",
    "reach_height",
    "realise",
    "reference_rolls",
    "stance_contact",
    "stance_samples",
]
