"""Physically valid motion: a kinematic motion corrected by the spacetime optimiser
(:func:`make_valid`).

The kinematic generators plant the feet without sliding and make flight ballistic, but
kinematics alone cannot place the centre of pressure the motion requires under the stance foot
(in single support it is often several centimetres off the heel-toe segment, and unbounded near
touch-down and lift-off of runs and hops, where the vertical force vanishes), nor regulate the
frontal and transverse angular momentum or the walking COM's height. :func:`make_valid` hands
that to :func:`ddid_jax.baselines.spacetime.solve_spacetime`, which moves the motion by a few
degrees at most until the root rows of Eq. 3 vanish with every contact force in its friction
cone and every centre of pressure on its foot (:mod:`ddid_jax.synth.validity`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ddid_jax.errors import InputError
from ddid_jax.kinematics import finite_differences
from ddid_jax.model.build import BodyModel
from ddid_jax.synth.validity import is_valid, physical_validity

VALID_ROUNDS = 3
"""Rounds of :func:`make_valid`: a round whose result is not yet valid is followed by another
spacetime solve started from it."""


PATTERN_LAMBDA_TORQUE = 0.01
"""The torque term's weight when the contact follows measured patterns (:func:`make_valid` with
``pattern``): small, so that the patterns decide the contact among the valid ones and the torques
only regularise what they leave free."""


def _valid_config(pattern: bool = False):
    from ddid_jax.baselines.spacetime import SpacetimeConfig

    if pattern:
        return SpacetimeConfig(outer_iterations=4, inner_steps=10, lambda_torque=PATTERN_LAMBDA_TORQUE)
    return SpacetimeConfig(outer_iterations=4, inner_steps=10)


class ValidMotion(NamedTuple):
    """A physically valid motion of a body model and its contact (one database trial's worth).

    ``q_ext`` (T + 2, nc) holds one extra frame before and after the clip: ``qd`` and ``qdd`` of
    the clip are the paper's finite differences of it (backward velocity, central acceleration),
    with which the root rows of Eq. 3 vanish for ``chi``. ``chi`` (T, 2, 6) is per foot
    ``(fx, fy, fz, cop_x, cop_z, tau_y)`` on the floor ``y = 0``; ``schedule`` (T, 2) the stance
    schedule the kinematic motion was built from (a foot may carry force only there).
    """

    name: str
    category: str
    fps: float
    q_ext: np.ndarray
    chi: np.ndarray
    schedule: np.ndarray

    @property
    def q(self) -> np.ndarray:
        return self.q_ext[1:-1]

    def derivatives(self) -> tuple[np.ndarray, np.ndarray]:
        """``(qd, qdd)`` of the clip: backward and central differences of ``q_ext``."""
        h = 1.0 / self.fps
        qd = (self.q_ext[1:-1] - self.q_ext[:-2]) / h
        qdd = (self.q_ext[2:] - 2.0 * self.q_ext[1:-1] + self.q_ext[:-2]) / (h * h)
        return qd, qdd


def make_valid(model: BodyModel, motion, config=None, *, pattern=None, mass_kg: float | None = None) -> ValidMotion:
    """Corrects a kinematic ``motion`` (:class:`ddid_jax.synth.body.Motion`) until it is physically
    valid, with the spacetime optimiser (:func:`ddid_jax.baselines.spacetime.solve_spacetime`).

    The optimiser keeps the motion as close to the input as it can (1 degree / 5 mm deviation
    scales, the stance feet where the input plants them) while the root rows of Eq. 3 hold to
    ~1e-4 of body weight with contact forces in the friction cones (mu = 0.8) and centres of
    pressure on the feet's support polygons; among such contacts it picks the one with the
    smallest joint torques. The whole clip is one window. The first and last frame become the
    margins of :attr:`ValidMotion.q_ext`.

    With ``pattern`` (a :class:`ddid_jax.synth.patterns.ContactPattern`, e.g. a measured one of
    :data:`~ddid_jax.synth.patterns.MEASURED_PATTERNS`) the contact is instead the valid one
    closest to the pattern's targets for this motion's schedule
    (:func:`~ddid_jax.synth.patterns.pattern_targets`: heel-to-toe COP progression, the
    double-support load transfer and the free moment of real gait, for a body of ``mass_kg``,
    default the model's mass), with the torques weighted :data:`PATTERN_LAMBDA_TORQUE`.
    """
    from ddid_jax.baselines.spacetime import solve_spacetime

    q = np.asarray(motion.q, float)
    contact = np.asarray(motion.contact, bool)
    if q.shape[0] < 5:
        raise InputError(f"make_valid: {motion.name}: need at least 5 frames, got {q.shape[0]}")
    targets = None
    if pattern is not None:
        from ddid_jax.synth.patterns import pattern_targets

        targets = pattern_targets(model, q, contact, pattern, float(mass_kg if mass_kg is not None else model.mass))
    check = None
    for _ in range(VALID_ROUNDS):
        qd, qdd = finite_differences(q, 1.0 / motion.fps)
        res = solve_spacetime(
            model, q, qd, qdd, motion.fps, contact, np.zeros(2), config=config or _valid_config(pattern is not None),
            window=0, targets=targets,
        )
        q = np.asarray(res.q)
        chi = np.asarray(res.chi)[1:-1].copy()
        chi[~contact[1:-1]] = 0.0
        v = ValidMotion(name=motion.name, category=motion.category, fps=float(motion.fps), q_ext=q, chi=chi,
                        schedule=contact[1:-1])
        vqd, vqdd = v.derivatives()
        check = physical_validity(model, v.q, vqd, vqdd, v.chi, v.schedule)
        if is_valid(check):
            return v
    raise InputError(f"make_valid: {motion.name} is not physically valid after {VALID_ROUNDS} rounds: {check}")


__all__ = ["PATTERN_LAMBDA_TORQUE", "VALID_ROUNDS", "ValidMotion", "make_valid"]
