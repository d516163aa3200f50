"""Records of the motion database: a subject (body and model), a trial (kinematics and measured
contact, frame by frame) and OpenSim's own inverse dynamics of a trial, in memory.

Names
-----
A subject is keyed ``DATASET/SUBJECT`` and a trial is named ``DATASET/SUBJECT/TRIAL``
(e.g. ``OpenSimGait2354_Walk/subject01/walk1``), the folder layout of the shared data. Each
part is non-empty, contains no ``/`` and no white space, and is not ``.`` or ``..``
(:mod:`ddid_jax.io.validation` checks it; :mod:`ddid_jax.io.database` stores the records).

Feet and contact vector chi
---------------------------
Feet are indexed ``FEET = ("r", "l")``: index 0 is the right foot, 1 the left. Per foot and
frame, ``chi`` holds ``CHI_FIELDS = ("fx", "fy", "fz", "cop_x", "cop_z", "tau_y")`` in the
OpenSim ground frame (+Y up, +X the direction of travel, +Z to the subject's right):

=========  =====  ==========================================================================
field      unit   meaning
=========  =====  ==========================================================================
fx fy fz   N      force that the ground applies on the foot
cop_x      m      centre of pressure on the floor, fore-aft
cop_z      m      centre of pressure on the floor, lateral (the floor height, the COP's y,
                  is ``cop_height[foot]``, constant per foot and trial)
tau_y      N m    free moment about the vertical axis, at the COP
=========  =====  ==========================================================================

The paper (Lv, Chai & Xia 2016) writes chi = (F_x, F_y, F_z, cop_x, cop_y, tau_z) with z
vertical. Ours are the same quantities with the vertical axis named y:

================================  ============
paper                             ``chi`` here
================================  ============
F_z (vertical force)              fy
F_x, F_y (horizontal force)       fx, fz
cop_x, cop_y (COP on the floor)   cop_x, cop_z
tau_z (free moment, vertical)     tau_y
================================  ============

(The paper does not fix the orientation of its horizontal axes; ours are OpenSim's.) The
stored order is always ``CHI_FIELDS``.

``chi`` is the *measured* force-plate signal, time-aligned (resampled) to the kinematics. It is
finite everywhere; where a foot is unloaded its force is 0 and its COP and free moment carry
no meaning. ``contact[t, foot]`` says the foot is loaded. ``measured[t, foot]`` is False
where the foot is loaded but not on a plate (off-plate step, box, seat) or where the frame is
outside the GRF recording: those foot-frames are left out of every score. A trial imported
without GRF (kinematics only) has ``chi`` 0, ``contact`` and ``measured`` False everywhere
(:attr:`TrialRecord.has_measured_contact` is False).
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
from jaxtyping import Bool, Float

from ddid_jax.errors import InputError

__all__ = [
    "CHI_FIELDS",
    "FEET",
    "SUBJECT_FIXED_ATTRS",
    "TRIAL_FIXED_ATTRS",
    "AttrValue",
    "PathLike",
    "ReferenceID",
    "SubjectRecord",
    "TrialRecord",
]

FEET: tuple[str, str] = ("r", "l")
"""Foot order of every per-foot axis: index 0 right, 1 left."""

CHI_FIELDS: tuple[str, ...] = ("fx", "fy", "fz", "cop_x", "cop_z", "tau_y")
"""Per-foot contact vector chi, OpenSim ground frame (see the module docstring)."""

SUBJECT_FIXED_ATTRS = frozenset({"key", "mass_kg", "height_m", "model_source"})
"""Names a subject's own fields take as HDF5 attributes; its extra ``attrs`` must not use them."""
TRIAL_FIXED_ATTRS = frozenset({"name", "subject", "category", "fps", "sources"})
"""Names a trial's own fields take as HDF5 attributes; its extra ``attrs`` must not use them."""

PathLike = str | os.PathLike[str]
AttrValue = str | int | float | bool


@dataclasses.dataclass(frozen=True, eq=False)
class ReferenceID:
    """OpenSim's own inverse-dynamics output for a trial, as shipped with the data.

    Attributes:
        time: (R,) seconds, strictly increasing (its own rate, not necessarily the trial's).
        names: (K,) column labels as OpenSim writes them (e.g. ``"hip_flexion_r_moment"``).
        values: (R, K) generalised forces, N m (rotational) or N (translational).
    """

    time: Float[np.ndarray, " R"]
    names: tuple[str, ...]
    values: Float[np.ndarray, "R K"]


@dataclasses.dataclass(frozen=True, eq=False)
class SubjectRecord:
    """One subject: body mass and height, and the body model the trials' coordinates refer to.

    Attributes:
        key: ``"DATASET/SUBJECT"``.
        mass_kg: body mass, kg.
        height_m: standing height, m, or None when unknown (stored as NaN).
        model_mjcf: the body model as MJCF XML text.
        model_source: path of the ``.osim`` the model was imported from, or ``"skeleton44"``.
        coordinate_names: the model's independent coordinates.
        attrs: extra scalars or strings, stored as HDF5 attributes.
        model_spec: the model as :func:`ddid_jax.model.spec.spec_to_json` text (the coordinate
            map cannot be recovered from MJCF alone); empty when not stored.
    """

    key: str
    mass_kg: float
    height_m: float | None
    model_mjcf: str
    model_source: str
    coordinate_names: tuple[str, ...]
    attrs: dict[str, AttrValue] = dataclasses.field(default_factory=dict)
    model_spec: str = ""

    def body_model(self):
        """The subject's :class:`~ddid_jax.model.build.BodyModel`, rebuilt from ``model_spec``."""
        from ddid_jax.model.build import build_model
        from ddid_jax.model.spec import spec_from_json

        if not self.model_spec:
            raise InputError(f"subject '{self.key}' has no stored model spec; re-import it")
        return build_model(spec_from_json(self.model_spec))

    @property
    def dataset(self) -> str:
        """The DATASET part of the key."""
        return self.key.split("/")[0]


@dataclasses.dataclass(frozen=True, eq=False)
class TrialRecord:
    """One trial: kinematics and measured contact, frame by frame.

    Attributes:
        name: ``"DATASET/SUBJECT/TRIAL"``.
        subject: the subject key ``"DATASET/SUBJECT"`` (the name's first two parts).
        category: motion category (``"walk"``, ``"run"``, ...), no white space.
        time: (T,) seconds, strictly increasing.
        fps: frame rate of ``time``, Hz.
        coordinate_names: (C,) names of the columns of q, qd, qdd.
        q, qd, qdd: (T, C) coordinates and their first and second time derivatives
            (rad, m; rad/s, m/s; rad/s^2, m/s^2).
        chi: (T, 2, 6) measured contact per foot (``FEET``) in ``CHI_FIELDS`` order.
        cop_height: (2,) floor height (ground-frame y) under each foot, m.
        contact: (T, 2) foot loaded.
        measured: (T, 2) False where the foot is loaded off the plates or the frame lies outside
            the GRF recording; such foot-frames are left out of every score.
        sources: provenance, role -> original file path (e.g. ``{"kinematics": "...mot"}``).
        reference_id: OpenSim's inverse-dynamics output when the data ships one.
        derived: arrays written by later pipeline stages (``"chi_reconciled"``, ``"tau"``, ...).
        attrs: extra scalars or strings, stored as HDF5 attributes.
    """

    name: str
    subject: str
    category: str
    time: Float[np.ndarray, " T"]
    fps: float
    coordinate_names: tuple[str, ...]
    q: Float[np.ndarray, "T C"]
    qd: Float[np.ndarray, "T C"]
    qdd: Float[np.ndarray, "T C"]
    chi: Float[np.ndarray, "T 2 6"]
    cop_height: Float[np.ndarray, " 2"]
    contact: Bool[np.ndarray, "T 2"]
    measured: Bool[np.ndarray, "T 2"]
    sources: dict[str, str] = dataclasses.field(default_factory=dict)
    reference_id: ReferenceID | None = None
    derived: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    attrs: dict[str, AttrValue] = dataclasses.field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        """Number of frames T."""
        return int(np.shape(self.time)[0])

    @property
    def dataset(self) -> str:
        """The DATASET part of the name."""
        return self.name.split("/")[0]

    @property
    def has_measured_contact(self) -> bool:
        """Whether force plates measured any foot-frame (False for a kinematics-only trial,
        imported without GRF: it can be solved, not scored, and the prior does not learn from it)."""
        return bool(np.asarray(self.measured).any())
