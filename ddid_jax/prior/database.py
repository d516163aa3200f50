"""The prior's view of a motion database: one row of features per usable frame.

Rows come from the preprocessed database (``ddid preprocess``): kinematics as imported, the
reconciled contact ``chi_reconciled`` and the ground-truth joint torques ``tau`` (inverse
dynamics with it) as the dynamic part, contact labels from the time-aligned measured plates
(``chi_aligned``, vertical force > 20 N). A frame is usable when it was reconciled (or is a flight
frame), no foot bears load off the plates there, and both feet are measured. Features are computed once per trial with
its own model; trials without force plates (kinematics only: no contact ground truth) are left
out and listed in :attr:`PriorDatabase.skipped`. :meth:`PriorDatabase.select` picks the columns
of a layout and the rows a protocol allows (leave trial / subject / category out), so
cross-validation never recomputes them.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable, Iterable

import jax
import jax.numpy as jnp
import numpy as np

from ddid_jax.contact import labels_from_forces, primitive_codes
from ddid_jax.errors import InputError
from ddid_jax.io.database import MotionDatabase
from ddid_jax.io.records import TrialRecord
from ddid_jax.model.build import BodyModel
from ddid_jax.prior import features as ft


@dataclasses.dataclass(frozen=True)
class TrialRows:
    """Everything the prior needs from one database trial (host arrays)."""

    name: str
    subject: str
    category: str
    coordinate_names: tuple[str, ...]
    actuated_names: tuple[str, ...]
    features: ft.TrialFeatures
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray  # (T, C) on all coordinates
    chi: np.ndarray  # (T, 2, 6) reconciled, zero where not in contact
    contact: np.ndarray  # (T, 2) labels from the measured plates
    usable: np.ndarray  # (T,)


def contact_labels(trial: TrialRecord) -> np.ndarray:
    """Ground-truth labels: time-aligned measured vertical force > 20 N."""
    chi = trial.derived.get("chi_aligned", trial.chi)
    return np.asarray(labels_from_forces(np.nan_to_num(chi)))


def scored_mask(trial: TrialRecord) -> np.ndarray:
    """``(T, 2)`` frames/feet that scores use: measured, checked, no unmeasured support."""
    m = np.asarray(trial.derived.get("measured_checked", trial.measured), bool)
    if "unmeasured_support" in trial.derived:
        m = m & ~np.asarray(trial.derived["unmeasured_support"], bool)[:, None]
    return m


def trial_rows(
    trial: TrialRecord, model: BodyModel, height_m: float | None, scales: ft.BodyScales | None = None
) -> TrialRows:
    """A trial's database rows; ``scales``: the subject's :func:`~ddid_jax.prior.features.body_scales`
    when the caller has them (they depend on the model and height only)."""
    if "chi_reconciled" not in trial.derived or "tau" not in trial.derived:
        raise InputError(
            f"trial {trial.name}: no reconciled ground truth in the database; run `ddid preprocess` first"
        )
    scales = ft.body_scales(model, height_m) if scales is None else scales
    tf = ft.trial_features(model, trial.q, trial.qd, trial.qdd, trial.fps, scales)
    contact = contact_labels(trial)
    chi = np.asarray(trial.derived["chi_reconciled"], float) * contact[..., None]
    # reconciled frames, and flight frames (no contact, nothing to reconcile)
    usable = np.asarray(trial.derived.get("reconciled", np.ones(trial.n_frames, bool)), bool)
    usable = (usable | ~contact.any(1)) & scored_mask(trial).all(1) & np.isfinite(chi).all((1, 2))
    return TrialRows(
        name=trial.name,
        subject=trial.subject,
        category=trial.category,
        coordinate_names=tuple(trial.coordinate_names),
        actuated_names=tuple(model.coordinate_names[i] for i in model.actuated_index),
        features=tf,
        q=np.asarray(trial.q), qd=np.asarray(trial.qd), qdd=np.asarray(trial.qdd),
        tau=np.asarray(trial.derived["tau"], float),
        chi=np.nan_to_num(chi),
        contact=contact,
        usable=usable,
    )


@dataclasses.dataclass(frozen=True)
class PriorData:
    """Feature rows of the frames a prior may learn from (one layout, one selection)."""

    layout: ft.FeatureLayout
    kin: np.ndarray  # (N, n_kin) raw kinematic features (Eq. 13 space)
    dyn: np.ndarray  # (N, n_dyn) scaled dynamic features (Eq. 14-17)
    primitive: np.ndarray  # (N,) int
    trial: tuple[str, ...]  # (N,) trial name per row
    mean: np.ndarray  # (n_kin + n_dyn,) standardisation
    std: np.ndarray  # inf for the features left out (the database does not vary them)
    feature_names: tuple[str, ...] = ()

    @property
    def n_rows(self) -> int:
        return self.kin.shape[0]

    @property
    def active(self) -> np.ndarray:
        """``(n_kin + n_dyn,)`` bool: the features the prior uses."""
        return np.isfinite(self.std)

    @property
    def left_out(self) -> tuple[str, ...]:
        """Names of the features the database does not vary (standardised to 0, unused)."""
        names = self.feature_names or tuple(f"feature_{i}" for i in range(self.std.shape[0]))
        return tuple(n for n, a in zip(names, self.active) if not a)

    def standardized(self) -> np.ndarray:
        z = np.concatenate([self.kin, self.dyn], -1)
        return (z - self.mean) / self.std

    def standardize_kinematics(self, kin: np.ndarray) -> np.ndarray:
        """A query's kinematic features in the prior's standardised units (left-out ones 0)."""
        n = self.layout.n_kin
        return (np.asarray(kin) - self.mean[:n]) / self.std[:n]

    def counts(self) -> dict[str, int]:
        from ddid_jax.contact import PRIMITIVES

        return {p: int((self.primitive == i).sum()) for i, p in enumerate(PRIMITIVES)}


@dataclasses.dataclass(frozen=True)
class PriorDatabase:
    """Per-trial feature rows of a whole preprocessed database.

    ``skipped``: (trial, reason) of the trials left out, those without measured contact (the
    prior learns contact from the plates; a kinematics-only trial has none)."""

    trials: tuple[TrialRows, ...]
    models: dict[str, BodyModel]
    skipped: tuple[tuple[str, str], ...] = ()

    @classmethod
    def from_database(
        cls,
        path: str | Path,
        trials: Iterable[str] | None = None,
        on_trial: Callable[[str], None] | None = None,
    ) -> "PriorDatabase":
        rows, models, scales, skipped = [], {}, {}, []
        with MotionDatabase(path) as db:
            names = list(trials) if trials is not None else db.trial_names()
            for name in names:
                tr = db.trial(name)
                if not tr.has_measured_contact:
                    skipped.append((name, "no force plates: no measured contact to learn from"))
                    continue
                subj = db.subject(tr.subject)
                if tr.subject not in models:
                    models[tr.subject] = subj.body_model()
                    scales[tr.subject] = ft.body_scales(models[tr.subject], subj.height_m)
                if on_trial:
                    on_trial(name)
                rows.append(trial_rows(tr, models[tr.subject], subj.height_m, scales[tr.subject]))
        if not rows:
            without = f" ({len(skipped)} trial(s) without force plates left out)" if skipped else ""
            raise InputError(f"{path}: no trials with measured contact to build a prior from{without}")
        return cls(trials=tuple(rows), models=models, skipped=tuple(skipped))

    def select(
        self,
        layout: ft.FeatureLayout,
        keep: Callable[[TrialRows], bool] = lambda r: True,
    ) -> PriorData:
        """Rows of the trials ``keep`` accepts, with the joint columns of ``layout``."""
        kin, tau, chi, heading, hip, scales, prim, names = [], [], [], [], [], [], [], []
        for r in self.trials:
            if not keep(r):
                continue
            u = r.usable
            if not u.any():
                continue
            kin.append(ft.kinematic_features(r.features, layout, r.q, r.qd, r.qdd)[u])
            tidx = [r.coordinate_names.index(n) for n in layout.joints]
            tau.append(np.asarray(r.tau)[:, tidx][u])
            g = r.features.geometry
            chi.append(np.asarray(r.chi)[u])
            heading.append(np.asarray(g.heading)[u])
            hip.append(np.asarray(g.hip)[u])
            scales.append(np.tile(np.asarray(r.features.scales, float), (int(u.sum()), 1)))
            prim.append(np.asarray(primitive_codes(r.contact[u])))
            names += [r.name] * int(u.sum())
        if not kin:
            raise InputError("the prior has no database frames left after the protocol's exclusions")
        # every trial's dynamic features at once (one compiled program, not one per trial length)
        dyn = [np.asarray(_dynamic_rows(*(np.concatenate(x) for x in (tau, chi, heading, hip, scales))))]
        kin, dyn = np.concatenate(kin), np.concatenate(dyn)
        z = np.concatenate([kin, dyn], -1)
        mean = z.mean(0)
        kinds = self.joint_kinds(layout)
        floor = ft.feature_floors(layout, kinds)
        raw = z.std(0)
        # a feature the database varies less than its physical floor is left out (std = inf:
        # standardised to 0 for database and query alike), never amplified
        std = np.where(raw >= floor, raw, np.inf)
        return PriorData(
            layout=layout, kin=kin, dyn=dyn, primitive=np.concatenate(prim), trial=tuple(names),
            mean=mean, std=std, feature_names=tuple(n for n, _ in ft.feature_kinds(layout, kinds)),
        )

    def joint_kinds(self, layout: ft.FeatureLayout) -> tuple[str, ...]:
        """"rotational" / "translational" of each layout joint, from the database's models."""
        out = []
        for j in layout.joints:
            kind = next((m.coordinate_kinds[m.coordinate_names.index(j)] for m in self.models.values()
                         if j in m.coordinate_names), "rotational")
            out.append(kind)
        return tuple(out)

    def trial(self, name: str) -> TrialRows:
        for r in self.trials:
            if r.name == name:
                return r
        raise InputError(f"trial {name!r} is not in the prior database")



@jax.jit
def _dynamic_rows(tau, chi, heading, hip, scales):
    """Eq. 14-17 features ``[tau, chi]`` of database rows, each with its subject's scales (N, 4)."""
    s = ft.BodyScales(*(scales[:, i] for i in range(scales.shape[1])))
    tau_f = jax.vmap(ft.torque_features)(tau, s)
    chi_f = jax.vmap(ft.contact_features)(chi, heading, hip, s)
    return jnp.concatenate([tau_f, chi_f], -1)

__all__ = ["PriorData", "PriorDatabase", "TrialRows", "contact_labels", "scored_mask", "trial_rows"]
