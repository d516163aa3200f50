"""The sole of an OpenSim foot: the contact points the friction cones act at.

OpenSim models carry no sole geometry that dynamics can use. The importer's foot
(:func:`osim_contact_points`, ``outline=False``) is the calcaneus origin (heel), the MTP joint
centre at +-3 cm and a toe tip: a support polygon 6 cm wide at the ball and a point at the heel,
narrower than the centre of pressure of turning, side steps and single-leg balance needs (the
heavy-object experiment of Sec. 7.4 found the same limit).

The anthropometric outline (``outline=True``) spans each foot's measured proportions, scaled by
its length ``F`` (heel to toe tip, ``TOE_EXTENSION`` beyond the MTP joint centre): the heel's
breadth :data:`HEEL_BREADTH` ``F`` and the forefoot's (ball) breadth :data:`BALL_BREADTH` ``F``,
the middle of adult foot surveys (ball breadth 0.37-0.40 and heel breadth 0.24-0.27 of foot
length in e.g. Hawes & Sovak, *Quantitative morphology of the human foot in a North American
population*, Ergonomics 37(7), 1994). Five points: heel medial and lateral (the heel's breadth,
:data:`HEEL_FORWARD` ``F`` ahead of the calcaneus origin, where the heel pad is widest), MTP medial
and lateral (the ball's breadth about the MTP joint centre) and the toe tip. Both sit in the
calcaneus frame at the heights of the points they replace, so the sole's plane is unchanged.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ddid_jax.model.spec import ModelSpec

TOE_EXTENSION = 0.3
"""Toe tip beyond the MTP joint as a fraction of the heel-MTP distance (adult feet: toes are
about a quarter to a third of the rear- and midfoot length)."""

BALL_BREADTH = 0.39
"""Forefoot (ball) breadth as a fraction of foot length (module docstring)."""

HEEL_BREADTH = 0.26
"""Heel breadth as a fraction of foot length (module docstring)."""

HEEL_FORWARD = 0.06
"""Where the heel's breadth is taken, ahead of the calcaneus origin, as a fraction of foot length."""

POINT_NAMES = ("heel", "mtp_medial", "mtp_lateral", "toe")
"""The contact points of the importer's foot (``outline=False``)."""

OUTLINE_NAMES = ("heel_medial", "heel_lateral", "mtp_medial", "mtp_lateral", "toe")
"""The contact points of the anthropometric outline."""


def osim_contact_points(
    body: str, heel: tuple[float, float, float], mtp: tuple[float, float, float], side: str, outline: bool = False
) -> tuple[tuple[str, tuple[float, float, float]], tuple[tuple[str, str, tuple[float, float, float]], ...]]:
    """``(toe tip, contact points)`` of an OpenSim foot in its calcaneus frame ``body``.

    ``heel``: the calcaneus origin; ``mtp``: the MTP joint centre; ``side``: ``"r"`` or ``"l"``
    (the calcaneus frame's +z points laterally on the right foot, medially on the left).
    ``outline``: the anthropometric sole (module docstring) instead of the importer's four points.
    """
    h, m = np.asarray(heel, float), np.asarray(mtp, float)
    tip = m + TOE_EXTENSION * (m - h)
    lateral = 1.0 if side == "r" else -1.0
    z = np.array([0.0, 0.0, 1.0])
    t = tuple(float(v) for v in tip)
    if not outline:
        pts = (("heel", h), ("mtp_medial", m - 0.03 * lateral * z), ("mtp_lateral", m + 0.03 * lateral * z), ("toe", tip))
    else:
        length = float(np.linalg.norm((tip - h)[[0, 2]]))
        axis = (tip - h) / max(float(np.linalg.norm(tip - h)), 1e-9)
        hc = h + HEEL_FORWARD * length * axis
        hc[1] = h[1]  # the heel points at the calcaneus origin's height
        half_heel, half_ball = 0.5 * HEEL_BREADTH * length, 0.5 * BALL_BREADTH * length
        pts = (
            ("heel_medial", hc - half_heel * lateral * z), ("heel_lateral", hc + half_heel * lateral * z),
            ("mtp_medial", m - half_ball * lateral * z), ("mtp_lateral", m + half_ball * lateral * z), ("toe", tip),
        )
    return (body, t), tuple((name, body, tuple(float(v) for v in p)) for name, p in pts)


def with_sole_outline(spec: ModelSpec) -> ModelSpec:
    """``spec`` with every foot of the importer's four points (:data:`POINT_NAMES`) given the
    anthropometric outline (the same heel, MTP centre and toe tip); other feet are kept."""
    feet = []
    for f in spec.feet:
        names = tuple(n for n, _, _ in f.contact_points)
        if names != POINT_NAMES:
            feet.append(f)
            continue
        pts = {n: np.asarray(p, float) for n, _, p in f.contact_points}
        body = f.contact_points[0][1]
        mtp = 0.5 * (pts["mtp_medial"] + pts["mtp_lateral"])
        toe, contact = osim_contact_points(body, tuple(pts["heel"]), tuple(mtp), f.side, outline=True)
        feet.append(dataclasses.replace(f, contact_points=contact))
    return dataclasses.replace(spec, feet=tuple(feet))


__all__ = ["BALL_BREADTH", "HEEL_BREADTH", "HEEL_FORWARD", "OUTLINE_NAMES", "POINT_NAMES", "TOE_EXTENSION",
           "osim_contact_points", "with_sole_outline"]
