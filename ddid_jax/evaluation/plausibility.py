"""Is an estimate physically plausible? One check for the output of every method.

A solver can converge to nonsense (a prior from a database that never moved a coordinate the
query moves gave 30 x body weight and said "successful"). :func:`check_estimate` looks at what
came out, per frame, against bounds no human motion reaches, and returns the frames that fail
and why. The bounds are deliberately loose (they flag absurd output, not a poor fit):

* **root residual**: in frames where the estimate supports the body (some foot carries
  > 1 % BW), the force the contact fails to supply on the root rows of Eq. 3 is above
  :data:`ROOT_FORCE_MAX_BW` of body weight. (Flight frames are not judged: no contact can act.)
* **vertical force**: the feet together push more than :data:`VERTICAL_FORCE_MAX_BW` body
  weights (sprinting and drop landings peak near 3-5 BW), or a foot pulls on the ground
  (vertical force below -1 % BW).
* **joint torques**: an actuated rotational coordinate's torque exceeds
  :data:`TORQUE_MAX_N_M_PER_KG` per kg of body mass (measured peaks: about 3-5 N m/kg at the hip,
  knee and ankle in sprinting and jumping), or a translational one exceeds
  :data:`JOINT_FORCE_MAX_N_PER_KG`.
* **non-finite** numbers anywhere.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

ROOT_FORCE_MAX_BW = 0.5
VERTICAL_FORCE_MAX_BW = 6.0
PULL_MAX_BW = 0.01
TORQUE_MAX_N_M_PER_KG = 8.0
JOINT_FORCE_MAX_N_PER_KG = 30.0
SUPPORT_MIN_BW = 0.01


class Plausibility(NamedTuple):
    """``failed (T,)`` frames that fail any check; ``reasons`` one sentence per failed check."""

    failed: np.ndarray
    reasons: tuple[str, ...]

    @property
    def n_failed(self) -> int:
        return int(np.sum(self.failed))


def _frames_text(mask: np.ndarray) -> str:
    idx = np.flatnonzero(mask)
    runs, start = [], idx[0]
    for a, b in zip(idx[:-1], idx[1:]):
        if b != a + 1:
            runs.append((start, a))
            start = b
    runs.append((start, idx[-1]))
    text = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs[:4])
    return text + (", ..." if len(runs) > 4 else "")


def check_estimate(
    force: np.ndarray,
    torques: np.ndarray,
    root_residual: np.ndarray,
    *,
    mass_kg: float,
    gravity: float,
    coordinate_kinds: Sequence[str],
    root_force_rows: Sequence[int] = (),
    up_axis: int = 1,
) -> Plausibility:
    """Per-frame plausibility of an estimate (see the module docstring for the checks).

    ``force (T, 2, 3)`` N per foot; ``torques (T, na)`` on the actuated coordinates, whose kinds
    (``"rotational"`` / ``"translational"``) are ``coordinate_kinds``; ``root_residual (T, 6)``
    whose force rows are ``root_force_rows`` (e.g. :func:`ddid_jax.evaluation.metrics.root_force_rows`;
    none given: the root check is skipped).
    """
    force = np.asarray(force, float)
    torques = np.asarray(torques, float)
    root = np.asarray(root_residual, float)
    T = force.shape[0]
    bw = float(mass_kg) * float(gravity)
    failed = np.zeros(T, bool)
    reasons: list[str] = []

    def flag(mask: np.ndarray, text: str) -> None:
        nonlocal failed
        mask = np.asarray(mask, bool)
        if mask.any():
            failed |= mask
            reasons.append(f"{text} in {int(mask.sum())} frame(s) ({_frames_text(mask)})")

    finite = np.isfinite(force).all((1, 2)) & np.isfinite(torques).all(1) & np.isfinite(root).all(1)
    flag(~finite, "non-finite output")
    f = np.nan_to_num(force)
    fz = f[..., up_axis]
    support = (fz > SUPPORT_MIN_BW * bw).any(1)
    if len(root_force_rows):
        rf = np.linalg.norm(np.nan_to_num(root)[:, list(root_force_rows)], axis=1) / bw
        flag(support & (rf > ROOT_FORCE_MAX_BW),
             f"root residual above {100 * ROOT_FORCE_MAX_BW:.0f} % of body weight with the feet loaded")
    flag(fz.sum(1) > VERTICAL_FORCE_MAX_BW * bw, f"total vertical force above {VERTICAL_FORCE_MAX_BW:g} body weights")
    flag((fz < -PULL_MAX_BW * bw).any(1), "a foot pulls on the ground")
    kinds = np.asarray(coordinate_kinds)
    if torques.shape[1] != kinds.shape[0]:
        raise ValueError(f"{torques.shape[1]} torques but {kinds.shape[0]} coordinate kinds")
    per_kg = np.abs(np.nan_to_num(torques)) / float(mass_kg)
    rot = kinds != "translational"
    if rot.any():
        flag((per_kg[:, rot] > TORQUE_MAX_N_M_PER_KG).any(1), f"a joint torque above {TORQUE_MAX_N_M_PER_KG:g} N m/kg")
    if (~rot).any():
        flag((per_kg[:, ~rot] > JOINT_FORCE_MAX_N_PER_KG).any(1),
             f"a joint force above {JOINT_FORCE_MAX_N_PER_KG:g} N/kg")
    return Plausibility(failed=failed, reasons=tuple(reasons))


__all__ = [
    "JOINT_FORCE_MAX_N_PER_KG", "PULL_MAX_BW", "Plausibility", "ROOT_FORCE_MAX_BW", "SUPPORT_MIN_BW",
    "TORQUE_MAX_N_M_PER_KG", "VERTICAL_FORCE_MAX_BW", "check_estimate",
]
