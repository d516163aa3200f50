"""Measured contact patterns of real gait: what the synthetic library's contact is made to follow.

The spacetime optimiser alone would give every synthetic motion the *torque-minimal* valid
contact, which is the spacetime baseline's own objective (so the demo would measure how close a
method comes to spacetime, not to a human). Real feet do something else: the centre of pressure
runs from the heel to the toes over a stance, the load passes from the trailing to the leading
foot over double support along a characteristic curve, and the free moment has a measured
magnitude and shape. :func:`measure_patterns` measures these three patterns from a preprocessed
database of force-plate recordings (per category, on normalised time), and
:data:`MEASURED_PATTERNS` holds the values it measured on the real recordings of
``../shared/data`` (``python experiments/contact_patterns.py --db dev.h5``, which prints this
table and writes ``experiments/results/contact_patterns.json``). :func:`pattern_targets` turns a
pattern into per-frame targets for a motion's stance schedule; the library generator
(:func:`ddid_jax.synth.correction.make_valid`) asks the spacetime optimiser for the valid
motion whose contact is closest to them (:class:`ddid_jax.baselines.spacetime.ContactTargets`).

Definitions (per foot and stance, a run of frames with the foot loaded and measured):

* **COP progression** ``p``: the COP's position along the floor projection of the segment from
  the model's heel point to its toe point (0 at the heel, 1 at the toe), and ``lateral``: its
  signed distance from that line, in foot lengths, positive towards the foot's lateral side.
* **Load transfer** ``share``: over a double support (both feet loaded and measured), the
  trailing foot's share of the two feet's vertical force, on the double support's normalised
  time.
* **Free moment** ``tau_y / m`` in N m/kg, mirrored for the left foot (positive = the sign the
  right foot has), on the stance's normalised time.

Only stances of at least :data:`MIN_STANCE_FRAMES` frames that are wholly measured and begin
and end inside the recording count, and only frames whose vertical force exceeds
:data:`MIN_LOAD_BW` of body weight enter the COP and free-moment means (the COP of a nearly
unloaded foot is noise).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Mapping

import numpy as np

from ddid_jax.errors import InputError
from ddid_jax.kinematics import true_runs

KNOTS = 11
"""Samples of each pattern on normalised time, 0, 0.1, ..., 1."""
MIN_STANCE_FRAMES = 10
MIN_LOAD_BW = 0.05


@dataclasses.dataclass(frozen=True)
class ContactPattern:
    """One category's measured contact pattern, each curve on :data:`KNOTS` normalised times.

    ``progression`` and ``lateral``: the COP along and across the foot (module docstring);
    ``free_moment``: tau_y / m [N m/kg] over the stance (right-foot sign); ``share``: the trailing
    foot's share of the vertical force over a double support (``None`` where the category has
    none, e.g. running); ``stances`` and ``transfers``: how many stances and double supports
    entered the medians (the curves are knot-wise medians over stances: a
    few stances with a poorly placed heel point or a noisy touch-down do not move them).
    """

    progression: tuple[float, ...]
    lateral: tuple[float, ...]
    free_moment: tuple[float, ...]
    share: tuple[float, ...] | None
    stances: int
    transfers: int

    def curve(self, name: str, s: np.ndarray) -> np.ndarray:
        """The pattern ``name`` at normalised times ``s`` (piecewise linear between knots)."""
        values = getattr(self, name)
        if values is None:
            raise InputError(f"contact pattern has no {name!r} curve")
        return np.interp(np.clip(s, 0.0, 1.0), np.linspace(0.0, 1.0, len(values)), np.asarray(values, float))


# Measured by `python experiments/contact_patterns.py --db dev.h5` on the preprocessed
# ../shared/data recordings (experiments/results/contact_patterns.json).
MEASURED_PATTERNS: dict[str, ContactPattern] = {
    'walk': ContactPattern(progression=(-0.2425, 0.2613, 0.4627, 0.5149, 0.6207, 0.763, 0.8533, 0.917, 0.9532, 0.8542, 0.6562), lateral=(0.0712, -0.0007, 0.0034, -0.0025, 0.0074, -0.0221, -0.0525, -0.0703, -0.0799, -0.062, 0.0914), free_moment=(-0.023, 0.0173, -0.0164, -0.0104, -0.002, 0.012, 0.0234, 0.0418, 0.0336, 0.006, -0.0149), share=(1.0, 0.9351, 0.8179, 0.698, 0.5773, 0.4671, 0.3444, 0.2207, 0.1204, 0.0538, 0.0), stances=14, transfers=16),  # noqa: E501
    'run': ContactPattern(progression=(-0.0976, 0.0885, 0.2642, 0.4554, 0.5933, 0.6941, 0.7772, 0.8102, 0.8507, 0.7962, 0.8732), lateral=(0.074, 0.0413, 0.0433, 0.0572, 0.0505, 0.0468, 0.0399, 0.0357, 0.0412, 0.0693, 0.1054), free_moment=(0.0154, 0.0215, 0.0232, 0.0023, 0.0085, -0.0073, -0.029, -0.0345, -0.0269, -0.0101, -0.001), share=None, stances=40, transfers=0),  # noqa: E501
}
"""Per category (``"walk"``, ``"run"``), the patterns measured on the real recordings."""

CATEGORY_PATTERN = {"walk": "walk", "turn": "walk", "run": "run", "jump": "run", "hop": "run"}
"""Which measured pattern each synthetic category follows (jumps and hops land and push off on
the forefoot, as runs do here)."""


def _resample(s: np.ndarray, y: np.ndarray) -> np.ndarray | None:
    """``y`` at the :data:`KNOTS` normalised times from its finite samples (held constant beyond
    the first and last: the ends of a stance, below :data:`MIN_LOAD_BW`, take the nearest loaded
    frame's value), or None with fewer than 4."""
    ok = np.isfinite(y)
    if ok.sum() < 4:
        return None
    return np.interp(np.linspace(0.0, 1.0, KNOTS), s[ok], y[ok])


def heel_toe(model, q: np.ndarray) -> np.ndarray:
    """World heel and toe points of both feet per frame, (T, 2, 2, 3): the model's own
    ``FootIndex.heel`` / ``toe`` (host kinematics, :func:`ddid_jax.dynamics.host.frame_dynamics`)."""
    from ddid_jax.dynamics import host

    q = np.asarray(q, float)
    return host.frame_dynamics(model, q, np.zeros_like(q), np.zeros_like(q)).feet


def foot_geometry(heel_toe_pts: np.ndarray, side: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Heel point, unit heel-to-toe axis, unit lateral axis (all on the floor, x-z) per frame and
    the median foot length, from one foot's heel and toe points ``heel_toe_pts`` (T, 2, 3)."""
    heel = heel_toe_pts[:, 0, [0, 2]]
    axis = heel_toe_pts[:, 1, [0, 2]] - heel
    length = np.linalg.norm(axis, axis=1, keepdims=True)
    axis = axis / np.maximum(length, 1e-9)
    # y up: the right foot's lateral side is to the right of its forward axis (x forward, z right)
    perp = np.stack([-axis[:, 1], axis[:, 0]], 1)
    lateral = perp if side == 0 else -perp
    return heel, axis, lateral, float(np.median(length))


def _stance_curves(chi, points, side, mass_kg):
    heel, axis, lat, length = foot_geometry(points, side)
    cop = chi[:, [3, 4]]
    rel = cop - heel
    p = np.sum(rel * axis, 1) / length
    lateral = np.sum(rel * lat, 1) / length
    fm = chi[:, 5] / mass_kg * (1.0 if side == 0 else -1.0)
    load = chi[:, 1] / (9.81 * mass_kg)
    bad = load < MIN_LOAD_BW
    p, lateral, fm = (np.where(bad, np.nan, x) for x in (p, lateral, fm))
    return p, lateral, fm


def measure_patterns(db_path: str | Path, categories: tuple[str, ...] = ("walk", "run")) -> dict[str, ContactPattern]:
    """The contact patterns (module docstring) of every preprocessed trial of ``categories`` in
    the database ``db_path``, one :class:`ContactPattern` per category that has stances.

    The contact is the database's aligned measured contact (``chi_aligned``), the frames those
    ``measured_checked`` keeps, on each subject's own model."""
    from ddid_jax.api import Database

    acc: dict[str, dict[str, list]] = {}
    with Database(db_path) as db:
        for name in db.trial_names():
            t = db.trial(name)
            if t.category not in categories or "chi_aligned" not in t.derived:
                continue
            subject = db.subject(t.subject)
            model = db.model(t.subject)  # the subject's model, as the solver and the references use it
            chi = np.asarray(t.derived["chi_aligned"], float)
            measured = np.asarray(t.derived.get("measured_checked", t.measured), bool)
            contact = np.asarray(t.contact, bool)
            q = np.asarray(t.q, float)
            pts = heel_toe(model, q)
            mass = float(subject.mass_kg)
            a = acc.setdefault(t.category, {k: [] for k in ("p", "lat", "fm", "share")})
            loaded = contact & measured
            for side in (0, 1):
                for s0, s1 in true_runs(contact[:, side]):
                    if s1 - s0 < MIN_STANCE_FRAMES or s0 == 0 or s1 == len(q) or not measured[s0:s1, side].all():
                        continue
                    s = (np.arange(s0, s1) - s0) / (s1 - 1 - s0)
                    p, lat, fm = _stance_curves(chi[s0:s1, side], pts[s0:s1, side], side, mass)
                    for key, y in (("p", p), ("lat", lat), ("fm", fm)):
                        r = _resample(s, y)
                        if r is not None:
                            a[key].append(r)
            both = loaded[:, 0] & loaded[:, 1]
            for s0, s1 in true_runs(both):
                if s1 - s0 < 3 or s0 == 0 or s1 == len(q):
                    continue
                # the trailing foot is the one whose stance ends at the double support's end
                trailing = [f for f in (0, 1) if not contact[s1, f]]
                leading = [f for f in (0, 1) if not contact[s0 - 1, f]]
                if len(trailing) != 1 or len(leading) != 1 or trailing == leading:
                    continue
                fy = chi[s0 - 1 : s1 + 1, :, 1]
                share = fy[:, trailing[0]] / np.maximum(fy.sum(1), 1e-9)
                share[0], share[-1] = 1.0, 0.0  # the frames before and after: single support
                s = np.linspace(0.0, 1.0, len(share))
                a["share"].append(np.interp(np.linspace(0, 1, KNOTS), s, share))
    out = {}
    for cat, a in acc.items():
        if not a["p"]:
            continue
        mean = lambda xs: tuple(round(float(v), 4) for v in np.median(np.stack(xs), 0))  # noqa: E731
        out[cat] = ContactPattern(
            progression=mean(a["p"]), lateral=mean(a["lat"]), free_moment=mean(a["fm"]),
            share=mean(a["share"]) if len(a["share"]) >= 2 else None,
            stances=len(a["p"]), transfers=len(a["share"]),
        )
    return out


def patterns_to_json(patterns: Mapping[str, ContactPattern]) -> dict:
    """The patterns as JSON-safe dicts (category -> the pattern's fields)."""
    return {k: dataclasses.asdict(v) for k, v in patterns.items()}


__all__ = [
    "CATEGORY_PATTERN", "ContactPattern", "KNOTS", "MEASURED_PATTERNS", "foot_geometry", "measure_patterns",
    "heel_toe", "patterns_to_json",
]


def pattern_targets(model, q: np.ndarray, schedule: np.ndarray, pattern: ContactPattern, mass_kg: float):
    """Per-frame :class:`ddid_jax.baselines.spacetime.ContactTargets` of ``pattern`` for the motion
    ``q`` (T, nc) of ``model`` with the stance schedule ``schedule`` (T, 2).

    Per stance (a run of frames with the foot scheduled), the COP target follows the pattern's
    progression and lateral offset along the foot's heel-to-toe segment on the floor (of the
    input motion: planted feet hardly move), and the free moment target its N m/kg curve times
    ``mass_kg`` (mirrored for the left foot). Over a double support that hands the load from one
    foot to the other (the trailing foot's stance ends first), the trailing foot's share of the
    vertical force follows the pattern's transfer curve; double supports that are not such a
    hand-over (both feet down through a jump's take-off and landing) and patterns without a
    transfer curve leave the share free (weight 0)."""
    from ddid_jax.baselines.spacetime import ContactTargets

    q = np.asarray(q, float)
    schedule = np.asarray(schedule, bool)
    n = q.shape[0]
    pts = heel_toe(model, q)
    cop = np.zeros((n, 2, 2))
    free = np.zeros((n, 2))
    share = np.zeros((n, 2))
    weight = np.zeros((n, 2, 3))
    for side in (0, 1):
        heel, axis, lat, length = foot_geometry(pts[:, side], side)
        for s0, s1 in true_runs(schedule[:, side]):
            s = (np.arange(s0, s1) - s0) / max(s1 - 1 - s0, 1)
            sl = slice(s0, s1)
            p = pattern.curve("progression", s)[:, None]
            lt = pattern.curve("lateral", s)[:, None]
            cop[sl, side] = heel[sl] + length * (p * axis[sl] + lt * lat[sl])
            free[sl, side] = pattern.curve("free_moment", s) * mass_kg * (1.0 if side == 0 else -1.0)
            weight[sl, side, 0] = 1.0
            weight[sl, side, 2] = 1.0
    if pattern.share is not None:
        both = schedule[:, 0] & schedule[:, 1]
        for s0, s1 in true_runs(both):
            trailing = [f for f in (0, 1) if s1 < n and not schedule[s1, f]]
            leading = [f for f in (0, 1) if s0 > 0 and not schedule[s0 - 1, f]]
            if len(trailing) != 1 or len(leading) != 1 or trailing == leading:
                continue
            s = (np.arange(s0, s1) - (s0 - 1)) / (s1 - (s0 - 1))  # as measured: s0 - 1 -> 0, s1 -> 1
            sh = pattern.curve("share", s)
            share[s0:s1, trailing[0]] = sh
            share[s0:s1, leading[0]] = 1.0 - sh
            weight[s0:s1, :, 1] = 1.0
    return ContactTargets(cop=cop, share=share, free_moment=free, weight=weight)


__all__ += ["pattern_targets"]
