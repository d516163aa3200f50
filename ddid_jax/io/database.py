"""HDF5 motion database: measured kinematics + contact per trial, body model per subject.

One file holds every trial the prior learns from (or that a solver is tested on). It is plain
HDF5, readable with ``h5py`` alone, and it is always written atomically: a temporary file is
written in the same folder, flushed to disk (``fsync``) and moved over the target with
``os.replace``, so a crash or an exception mid-write leaves the previous file untouched.

Names
-----
A subject is keyed ``DATASET/SUBJECT`` and a trial is named ``DATASET/SUBJECT/TRIAL``
(e.g. ``OpenSimGait2354_Walk/subject01/walk1``), the folder layout of the shared data. Each
part is non-empty, contains no ``/`` and no white space, and is not ``.`` or ``..``.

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
outside the GRF recording: those foot-frames are left out of every score.

Layout (version 1)
------------------
::

    /                                   attrs: format = "ddid_jax.motiondb", version = 1,
                                               ground_frame (text), chi_fields (6 str),
                                               feet (2 str), writer ("ddid_jax <version>")
    /subjects/<DATASET>/<SUBJECT>/      attrs: key, mass_kg (kg), height_m (m, NaN = unknown),
                                               model_source (.osim path or "skeleton44"),
                                               + extra scalar/string attrs
        model_mjcf                      scalar, variable-length UTF-8 string: MJCF XML
        model_spec_json                 scalar UTF-8 string: the model spec (coordinate map), JSON
        coordinate_names    (C_s,)      UTF-8 strings: the model's independent coordinates
    /trials/<DATASET>/<SUBJECT>/<TRIAL>/
                                        attrs: name, subject, category, fps (Hz),
                                               sources (JSON object: role -> original file path),
                                               + extra scalar/string attrs
        time                (T,)        float64, s, strictly increasing
        coordinate_names    (C,)        UTF-8 strings, unique
        q, qd, qdd          (T, C)      float64: rad or m, rad/s or m/s, rad/s^2 or m/s^2
        chi                 (T, 2, 6)   float64, measured contact (see above)
        cop_height          (2,)        float64, m, floor height (ground-frame y) per foot
        contact             (T, 2)      bool, foot loaded
        measured            (T, 2)      bool, foot-frame scored
        reference_id/                   optional: OpenSim's own inverse-dynamics output
            time            (R,)        float64, s, strictly increasing
            names           (K,)        UTF-8 strings (OpenSim column labels), unique
            values          (R, K)      float64, N m or N
        derived/                        optional: arrays written by later pipeline stages,
            <name>          any shape   e.g. "chi_reconciled" (T, 2, 6), "tau" (T, C)

Strings are UTF-8 (``h5py.string_dtype()``); arrays over ``COMPRESS_MIN_BYTES`` are stored
gzip-compressed (transparent to any HDF5 reader). Extra attributes are stored as HDF5
attributes of the subject or trial group next to the fixed ones; their names must not collide
with the fixed names.

Reading with plain h5py::

    import h5py
    with h5py.File("db.h5", "r") as f:
        g = f["trials/OpenSimGait2354_Walk/subject01/walk1"]
        q = g["q"][()]                                  # (T, C) float64
        names = g["coordinate_names"].asstr()[()]       # (C,) str
        mjcf = f["subjects/OpenSimGait2354_Walk/subject01/model_mjcf"].asstr()[()]
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import stat
import uuid
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

import h5py
import numpy as np
from jaxtyping import Bool, Float

from ddid_jax.errors import InputError

__all__ = [
    "CHI_FIELDS",
    "COMPRESS_MIN_BYTES",
    "FEET",
    "FORMAT",
    "FPS_REL_TOL",
    "GROUND_FRAME",
    "VERSION",
    "MotionDatabase",
    "ReferenceID",
    "SubjectRecord",
    "TrialRecord",
    "update_database",
    "validate_subject",
    "validate_trial",
    "write_database",
]

FORMAT = "ddid_jax.motiondb"
"""Value of the root attribute ``format`` that marks a motion database."""

VERSION = 1
"""Layout version written by this module (root attribute ``version``)."""

FEET: tuple[str, str] = ("r", "l")
"""Foot order of every per-foot axis: index 0 right, 1 left."""

CHI_FIELDS: tuple[str, ...] = ("fx", "fy", "fz", "cop_x", "cop_z", "tau_y")
"""Per-foot contact vector chi, OpenSim ground frame (see the module docstring)."""

GROUND_FRAME = (
    "OpenSim ground frame: +Y up, +X direction of travel, +Z to the subject's right. "
    "chi per foot = (fx, fy, fz) force of the ground on the foot [N], (cop_x, cop_z) centre of "
    "pressure on the floor [m] at height cop_height [m], tau_y free moment about +Y [N m]. "
    "Paper chi (F_x, F_y, F_z, cop_x, cop_y, tau_z) has z vertical: same quantities, "
    "vertical axis named y here."
)
"""Text of the root attribute ``ground_frame``."""

COMPRESS_MIN_BYTES = 4096
"""Arrays larger than this many bytes are stored gzip-compressed."""

FPS_REL_TOL = 0.01
"""Largest relative difference allowed between ``fps`` and 1 / (mean frame interval of time)."""

_GZIP_LEVEL = 4
_SUBJECT_FIXED_ATTRS = frozenset({"key", "mass_kg", "height_m", "model_source"})
_TRIAL_FIXED_ATTRS = frozenset({"name", "subject", "category", "fps", "sources"})
_WHITESPACE = re.compile(r"\s")

PathLike = str | os.PathLike[str]
AttrValue = str | int | float | bool


# --------------------------------------------------------------------------------------------
# Records
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# Validation (host side, before anything is written)
# --------------------------------------------------------------------------------------------


class _Checker:
    """Builds InputErrors that name the database file, the record and the field."""

    def __init__(self, what: str, path: PathLike | None):
        self.what = what
        self.path = None if path is None else os.fspath(path)

    def fail(self, field: str, problem: str) -> InputError:
        return InputError(f"{self.what}: field '{field}' {problem}", self.path)

    def name(self, field: str, value: object, parts: int) -> str:
        if not isinstance(value, str):
            raise self.fail(field, f"must be a str, got {type(value).__name__}")
        pieces = value.split("/")
        layout = "/".join(("DATASET", "SUBJECT", "TRIAL")[:parts])
        if len(pieces) != parts or any(
            not p or p in (".", "..") or _WHITESPACE.search(p) for p in pieces
        ):
            raise self.fail(
                field, f"is {value!r}; expected {layout} (non-empty parts, no white space)"
            )
        return value

    def text(self, field: str, value: object, *, empty_ok: bool = False) -> str:
        if not isinstance(value, str):
            raise self.fail(field, f"must be a str, got {type(value).__name__}")
        if not empty_ok and not value.strip():
            raise self.fail(field, "is empty")
        return value

    def positive(self, field: str, value: object) -> float:
        try:
            x = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise self.fail(field, f"must be a number, got {value!r}") from None
        if not np.isfinite(x) or x <= 0.0:
            raise self.fail(field, f"must be finite and > 0, got {x!r}")
        return x

    def names(self, field: str, value: object, *, length: int | None = None) -> tuple[str, ...]:
        if isinstance(value, str):
            raise self.fail(field, "must be a sequence of str, got a single str")
        try:
            names = tuple(value)  # type: ignore[arg-type]
        except TypeError:
            raise self.fail(field, f"must be a sequence of str, got {value!r}") from None
        bad = [n for n in names if not isinstance(n, str) or not n.strip()]
        if bad:
            raise self.fail(field, f"holds non-string or empty names: {bad[:5]!r}")
        seen: set[str] = set()
        dups: set[str] = set()
        for n in names:
            (dups if n in seen else seen).add(n)
        if dups:
            raise self.fail(field, f"holds duplicate names: {', '.join(sorted(dups))}")
        if length is not None and len(names) != length:
            raise self.fail(field, f"has {len(names)} names, expected {length}")
        return names

    def array(
        self,
        field: str,
        value: object,
        shape: tuple[int | None, ...],
        *,
        dims: str,
        dtype: type = np.float64,
        finite: bool = True,
    ) -> np.ndarray:
        """Converts to ``dtype`` and checks the shape (None = any size)."""
        if value is None:
            raise self.fail(field, "is missing")
        raw = np.asarray(value)
        if dtype is np.bool_:
            if raw.dtype != np.bool_:
                raise self.fail(field, f"must be a bool array, got dtype {raw.dtype}")
            arr = raw
        else:
            if raw.dtype.kind not in "biuf":
                raise self.fail(field, f"must be a real numeric array, got dtype {raw.dtype}")
            arr = raw.astype(dtype)
        if arr.ndim != len(shape) or any(
            want is not None and got != want for got, want in zip(arr.shape, shape)
        ):
            want_txt = ", ".join("?" if s is None else str(s) for s in shape)
            raise self.fail(
                field, f"has shape {arr.shape}, expected ({dims}) = ({want_txt})"
            )
        if finite and dtype is not np.bool_ and not np.all(np.isfinite(arr)):
            idx = np.argwhere(~np.isfinite(arr))[0]
            raise self.fail(field, f"is not finite at index {tuple(int(i) for i in idx)}")
        return arr

    def time(self, field: str, value: object) -> np.ndarray:
        t = self.array(field, value, (None,), dims="T")
        if t.shape[0] == 0:
            raise self.fail(field, "is empty")
        steps = np.diff(t)
        if np.any(steps <= 0.0):
            i = int(np.argmax(steps <= 0.0))
            raise self.fail(
                field,
                f"is not strictly increasing at frame {i + 1} ({t[i]!r} -> {t[i + 1]!r})",
            )
        return t

    def attrs(self, field: str, value: object, reserved: frozenset[str]) -> dict[str, AttrValue]:
        if not isinstance(value, Mapping):
            raise self.fail(field, f"must be a mapping, got {type(value).__name__}")
        out: dict[str, AttrValue] = {}
        for k, v in value.items():
            if not isinstance(k, str) or not k or "/" in k:
                raise self.fail(field, f"has an invalid key {k!r}")
            if k in reserved:
                raise self.fail(field, f"key {k!r} clashes with a fixed attribute")
            if isinstance(v, np.generic):
                v = v.item()
            if isinstance(v, (str, bool, int, float)):
                out[k] = v
            else:
                raise self.fail(
                    field, f"value of {k!r} must be str, int, float or bool, got {type(v).__name__}"
                )
        return out


def _dataset_name(checker: _Checker, field: str, key: object) -> str:
    if not isinstance(key, str) or not key or "/" in key or key in (".", ".."):
        raise checker.fail(field, f"has an invalid array name {key!r} (non-empty, no '/')")
    return key


def _check_derived(checker: _Checker, value: object) -> dict[str, np.ndarray]:
    if not isinstance(value, Mapping):
        raise checker.fail("derived", f"must be a mapping, got {type(value).__name__}")
    out: dict[str, np.ndarray] = {}
    for key, arr in value.items():
        key = _dataset_name(checker, "derived", key)
        a = np.asarray(arr)
        if a.dtype.kind not in "biuf":
            raise checker.fail(f"derived/{key}", f"must be a numeric or bool array, got {a.dtype}")
        out[key] = a
    return out


def validate_subject(subject: SubjectRecord, path: PathLike | None = None) -> SubjectRecord:
    """Checks a subject and returns it normalised (float mass/height, tuple of names).

    Raises:
        InputError: naming ``path``, the subject and the field at fault.
    """
    if not isinstance(subject, SubjectRecord):
        raise InputError(f"expected a SubjectRecord, got {type(subject).__name__}", path)
    key = getattr(subject, "key", None)
    c = _Checker(f"subject {key!r}", path)
    key = c.name("key", key, 2)
    c.what = f"subject '{key}'"
    height = None if subject.height_m is None else c.positive("height_m", subject.height_m)
    return dataclasses.replace(
        subject,
        mass_kg=c.positive("mass_kg", subject.mass_kg),
        height_m=height,
        model_mjcf=c.text("model_mjcf", subject.model_mjcf),
        model_source=c.text("model_source", subject.model_source),
        coordinate_names=c.names("coordinate_names", subject.coordinate_names),
        attrs=c.attrs("attrs", subject.attrs, _SUBJECT_FIXED_ATTRS),
    )


def validate_trial(trial: TrialRecord, path: PathLike | None = None) -> TrialRecord:
    """Checks a trial and returns it normalised (float64 / bool arrays, tuples of names).

    Checks: the name is ``DATASET/SUBJECT/TRIAL`` and starts with ``subject``; the category is a
    word; ``time`` is finite and strictly increasing and agrees with ``fps`` within
    ``FPS_REL_TOL``; every array has the shape its field documents, with T = len(time) and
    C = len(coordinate_names); the float arrays are finite; names are unique.

    Raises:
        InputError: naming ``path``, the trial and the field at fault.
    """
    if not isinstance(trial, TrialRecord):
        raise InputError(f"expected a TrialRecord, got {type(trial).__name__}", path)
    name = getattr(trial, "name", None)
    c = _Checker(f"trial {name!r}", path)
    name = c.name("name", name, 3)
    c.what = f"trial '{name}'"
    subject = c.name("subject", trial.subject, 2)
    if name.rsplit("/", 1)[0] != subject:
        expected = name.rsplit("/", 1)[0]
        raise c.fail("subject", f"is {subject!r}, but the trial name says {expected!r}")
    category = c.text("category", trial.category)
    if _WHITESPACE.search(category):
        raise c.fail("category", f"is {category!r}; it must not contain white space")

    time = c.time("time", trial.time)
    n_frames = time.shape[0]
    fps = c.positive("fps", trial.fps)
    if n_frames >= 2:
        fps_time = (n_frames - 1) / (time[-1] - time[0])
        if abs(fps_time - fps) > FPS_REL_TOL * fps:
            raise c.fail("fps", f"is {fps:g} Hz but the time column has {fps_time:.6g} Hz")

    names = c.names("coordinate_names", trial.coordinate_names)
    n_coords = len(names)
    q, qd, qdd = (
        c.array(f, getattr(trial, f), (n_frames, n_coords), dims="T, C") for f in ("q", "qd", "qdd")
    )
    chi = c.array("chi", trial.chi, (n_frames, len(FEET), len(CHI_FIELDS)), dims="T, feet, chi")
    cop_height = c.array("cop_height", trial.cop_height, (len(FEET),), dims="feet")
    contact = c.array(
        "contact", trial.contact, (n_frames, len(FEET)), dims="T, feet", dtype=np.bool_
    )
    measured = c.array(
        "measured", trial.measured, (n_frames, len(FEET)), dims="T, feet", dtype=np.bool_
    )

    if not isinstance(trial.sources, Mapping) or not all(
        isinstance(k, str) and isinstance(v, str) for k, v in trial.sources.items()
    ):
        raise c.fail("sources", "must be a mapping of str -> str (role -> file path)")

    reference = trial.reference_id
    if reference is not None:
        if not isinstance(reference, ReferenceID):
            raise c.fail("reference_id", f"must be a ReferenceID, got {type(reference).__name__}")
        ref_time = c.time("reference_id.time", reference.time)
        ref_names = c.names("reference_id.names", reference.names)
        ref_values = c.array(
            "reference_id.values",
            reference.values,
            (ref_time.shape[0], len(ref_names)),
            dims="R, K",
        )
        reference = ReferenceID(time=ref_time, names=ref_names, values=ref_values)

    return dataclasses.replace(
        trial,
        name=name,
        subject=subject,
        category=category,
        time=time,
        fps=fps,
        coordinate_names=names,
        q=q,
        qd=qd,
        qdd=qdd,
        chi=chi,
        cop_height=cop_height,
        contact=contact,
        measured=measured,
        sources=dict(trial.sources),
        reference_id=reference,
        derived=_check_derived(c, trial.derived),
        attrs=c.attrs("attrs", trial.attrs, _TRIAL_FIXED_ATTRS),
    )


def _unique_by(records: list[Any], key: Callable[[Any], str], what: str, path: PathLike) -> None:
    seen: set[str] = set()
    for r in records:
        k = key(r)
        if k in seen:
            raise InputError(f"{what} '{k}' is given twice", path)
        seen.add(k)


# --------------------------------------------------------------------------------------------
# Low-level HDF5 writing
# --------------------------------------------------------------------------------------------

_STR = h5py.string_dtype(encoding="utf-8")


def _put_array(group: h5py.Group, name: str, arr: np.ndarray) -> None:
    arr = np.ascontiguousarray(arr)
    if arr.nbytes > COMPRESS_MIN_BYTES:
        group.create_dataset(
            name, data=arr, compression="gzip", compression_opts=_GZIP_LEVEL, shuffle=True
        )
    else:
        group.create_dataset(name, data=arr)


def _put_strings(group: h5py.Group, name: str, strings: Iterable[str]) -> None:
    group.create_dataset(name, data=np.array(list(strings), dtype=object), dtype=_STR)


def _put_attrs(group: h5py.Group, attrs: Mapping[str, AttrValue]) -> None:
    for k, v in attrs.items():
        group.attrs[k] = v  # str -> variable-length UTF-8; numbers -> 64-bit scalars


def _write_root_attrs(f: h5py.File) -> None:
    f.attrs["format"] = FORMAT
    f.attrs["version"] = np.int64(VERSION)
    f.attrs["ground_frame"] = GROUND_FRAME
    f.attrs.create("chi_fields", list(CHI_FIELDS), dtype=_STR)
    f.attrs.create("feet", list(FEET), dtype=_STR)
    import ddid_jax  # late: this module may be imported while ddid_jax/__init__ runs

    f.attrs["writer"] = f"ddid_jax {ddid_jax.__version__}"
    f.require_group("subjects")
    f.require_group("trials")


def _write_subject(f: h5py.File, s: SubjectRecord) -> None:
    g = f.create_group(f"subjects/{s.key}")
    g.attrs["key"] = s.key
    g.attrs["mass_kg"] = float(s.mass_kg)
    g.attrs["height_m"] = float("nan") if s.height_m is None else float(s.height_m)
    g.attrs["model_source"] = s.model_source
    _put_attrs(g, s.attrs)
    g.create_dataset("model_mjcf", data=s.model_mjcf, dtype=_STR)
    if s.model_spec:
        g.create_dataset("model_spec_json", data=s.model_spec, dtype=_STR)
    _put_strings(g, "coordinate_names", s.coordinate_names)


def _write_trial(f: h5py.File, t: TrialRecord) -> None:
    g = f.create_group(f"trials/{t.name}")
    g.attrs["name"] = t.name
    g.attrs["subject"] = t.subject
    g.attrs["category"] = t.category
    g.attrs["fps"] = float(t.fps)
    g.attrs["sources"] = json.dumps(t.sources, sort_keys=True)
    _put_attrs(g, t.attrs)
    _put_array(g, "time", t.time)
    _put_strings(g, "coordinate_names", t.coordinate_names)
    for field in ("q", "qd", "qdd", "chi", "cop_height", "contact", "measured"):
        _put_array(g, field, getattr(t, field))
    if t.reference_id is not None:
        r = g.create_group("reference_id")
        _put_array(r, "time", t.reference_id.time)
        _put_strings(r, "names", t.reference_id.names)
        _put_array(r, "values", t.reference_id.values)
    if t.derived:
        d = g.create_group("derived")
        for k, v in t.derived.items():
            _put_array(d, k, v)


def _fsync_path(path: Path, *, directory: bool = False) -> None:
    flags = os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0)
    try:
        fd = os.open(path, flags)
    except OSError:
        if directory:  # some platforms cannot open directories; the data itself was synced
            return
        raise
    try:
        os.fsync(fd)
    except OSError:
        if not directory:
            raise
    finally:
        os.close(fd)


def _atomic_write(path: Path, fill: Callable[[h5py.File], None]) -> None:
    """Writes a new HDF5 file with ``fill`` into a temporary sibling, then replaces ``path``.

    On any exception the temporary file is removed and ``path`` is left as it was.
    """
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:12]}.tmp")
    try:
        with h5py.File(tmp, "x") as f:
            fill(f)
        _fsync_path(tmp)
        if path.exists():
            os.chmod(tmp, stat.S_IMODE(path.stat().st_mode))
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
        raise
    _fsync_path(path.parent, directory=True)


def _target_path(path: PathLike) -> Path:
    p = Path(os.fspath(path))
    if p.is_dir():
        raise InputError("is a directory, expected a database file path", p)
    if not p.parent.is_dir():
        raise InputError(f"folder {str(p.parent)!r} does not exist", p)
    return p


# --------------------------------------------------------------------------------------------
# Public writers
# --------------------------------------------------------------------------------------------


def write_database(
    path: PathLike,
    subjects: Iterable[SubjectRecord],
    trials: Iterable[TrialRecord],
    *,
    overwrite: bool = False,
) -> None:
    """Writes a new motion database atomically.

    Every record is validated before anything touches the disk. Each trial's subject must be
    among ``subjects``.

    Args:
        path: the database file to create.
        subjects: the subjects, unique keys.
        trials: the trials, unique names.
        overwrite: replace ``path`` if it exists (otherwise that is an error).

    Raises:
        InputError: ``path`` exists (and not ``overwrite``) or its folder does not; a record
            is invalid (the message names the trial or subject and the field).
    """
    p = _target_path(path)
    if p.exists() and not overwrite:
        raise InputError("already exists (pass overwrite=True to replace it)", p)
    subs = [validate_subject(s, p) for s in subjects]
    trs = [validate_trial(t, p) for t in trials]
    _unique_by(subs, lambda s: s.key, "subject", p)
    _unique_by(trs, lambda t: t.name, "trial", p)
    keys = {s.key for s in subs}
    for t in trs:
        if t.subject not in keys:
            raise InputError(
                f"trial '{t.name}': subject '{t.subject}' is not among the subjects written", p
            )

    def fill(f: h5py.File) -> None:
        _write_root_attrs(f)
        for s in subs:
            _write_subject(f, s)
        for t in trs:
            _write_trial(f, t)

    _atomic_write(p, fill)


def update_database(
    path: PathLike,
    *,
    subjects: Iterable[SubjectRecord] = (),
    trials: Iterable[TrialRecord] = (),
    derived: Mapping[str, Mapping[str, np.ndarray]] | None = None,
    subject_attrs: Mapping[str, Mapping[str, AttrValue]] | None = None,
    replace: bool = True,
) -> None:
    """Adds or replaces subjects, trials, derived arrays and subject attributes, atomically.

    The database is copied object by object into a temporary file (so replaced data does not
    leave dead space behind), modified there, and moved over ``path``.

    Args:
        path: an existing motion database.
        subjects: subjects to add, or to replace when their key exists.
        trials: trials to add, or to replace when their name exists (a replaced trial loses its
            old derived arrays unless the new record carries them).
        derived: trial name -> {array name -> array}: stored under the trial's ``derived/``
            (the trial may be one of ``trials``). Arrays are stored as given (NaN allowed).
        subject_attrs: subject key -> {attribute -> str/int/float/bool} extra attributes to set.
        replace: when False, a subject, trial or derived array that already exists is an error
            instead of being replaced.

    Raises:
        InputError: the file is missing or not a motion database; a record is invalid; a trial
            refers to a subject that is neither in the file nor given; ``derived`` or
            ``subject_attrs`` name an unknown trial or subject; something exists and not
            ``replace``.
    """
    p = Path(os.fspath(path))
    derived = {} if derived is None else derived
    subject_attrs = {} if subject_attrs is None else subject_attrs
    subs = [validate_subject(s, p) for s in subjects]
    trs = [validate_trial(t, p) for t in trials]
    _unique_by(subs, lambda s: s.key, "subject", p)
    _unique_by(trs, lambda t: t.name, "trial", p)

    with MotionDatabase(p) as db:
        old_subjects = set(db.subject_keys())
        old_trials = set(db.trial_names())
        src = db._file

        new_subjects = {s.key for s in subs}
        new_trials = {t.name: t for t in trs}
        all_subjects = old_subjects | new_subjects
        all_trials = old_trials | set(new_trials)

        if not replace:
            clash = sorted(new_subjects & old_subjects) + sorted(set(new_trials) & old_trials)
            if clash:
                raise InputError(f"already holds {', '.join(clash)} (replace=False)", p)
        for t in trs:
            if t.subject not in all_subjects:
                raise InputError(
                    f"trial '{t.name}': subject '{t.subject}' is neither in the database nor given",
                    p,
                )

        derived_checked: dict[str, dict[str, np.ndarray]] = {}
        for tname, arrays in derived.items():
            if tname not in all_trials:
                raise InputError(
                    f"derived: unknown trial {tname!r}; available: {', '.join(sorted(all_trials))}",
                    p,
                )
            checked = _check_derived(_Checker(f"trial '{tname}'", p), arrays)
            if not replace:
                existing = set(new_trials[tname].derived) if tname in new_trials else set(
                    src[f"trials/{tname}"].get("derived", {})
                )
                clash = sorted(existing & set(checked))
                if clash:
                    raise InputError(
                        f"trial '{tname}': derived arrays {', '.join(clash)} exist (replace=False)",
                        p,
                    )
            derived_checked[tname] = checked

        attrs_checked: dict[str, dict[str, AttrValue]] = {}
        for key, attrs in subject_attrs.items():
            if key not in all_subjects:
                raise InputError(
                    f"subject_attrs: unknown subject {key!r}; "
                    f"available: {', '.join(sorted(all_subjects))}",
                    p,
                )
            attrs_checked[key] = _Checker(f"subject '{key}'", p).attrs(
                "attrs", attrs, _SUBJECT_FIXED_ATTRS
            )

        def fill(f: h5py.File) -> None:
            _write_root_attrs(f)
            for key in sorted(old_subjects - new_subjects):
                f.require_group(f"subjects/{key.split('/')[0]}")
                src.copy(src[f"subjects/{key}"], f, name=f"subjects/{key}")
            for s in subs:
                _write_subject(f, s)
            for name in sorted(old_trials - set(new_trials)):
                f.require_group(f"trials/{name.rsplit('/', 1)[0]}")
                src.copy(src[f"trials/{name}"], f, name=f"trials/{name}")
            for t in trs:
                _write_trial(f, t)
            for tname, arrays in derived_checked.items():
                d = f[f"trials/{tname}"].require_group("derived")
                for k, v in arrays.items():
                    if k in d:
                        del d[k]
                    _put_array(d, k, v)
            for key, attrs in attrs_checked.items():
                _put_attrs(f[f"subjects/{key}"], attrs)

        _atomic_write(p, fill)


# --------------------------------------------------------------------------------------------
# Reader
# --------------------------------------------------------------------------------------------


def _format_fps(fps: float) -> str:
    """``100.0 -> "100"``, ``59.9 -> "59.9"``, ``59.94006 -> "59.94"``."""
    return np.format_float_positional(round(float(fps), 3), trim="-")


def _attr_value(v: Any) -> AttrValue:
    if isinstance(v, bytes):
        return v.decode("utf-8")
    if isinstance(v, np.generic):
        return v.item()
    return v


def _extra_attrs(g: h5py.Group, reserved: frozenset[str]) -> dict[str, AttrValue]:
    return {k: _attr_value(v) for k, v in g.attrs.items() if k not in reserved}


def _is_key(name: object, parts: int) -> bool:
    if not isinstance(name, str):
        return False
    pieces = name.split("/")
    return len(pieces) == parts and all(p not in ("", ".", "..") for p in pieces)


def _strings(ds: h5py.Dataset) -> tuple[str, ...]:
    return tuple(str(s) for s in ds.asstr()[()])


class MotionDatabase:
    """A motion database opened read-only; use as a context manager.

    ::

        with MotionDatabase("db.h5") as db:
            for name in db.trial_names():
                trial = db.trial(name)

    Raises:
        InputError: on open, when the file is missing, is not HDF5, is not a ddid_jax motion
            database, or has a newer layout version.
    """

    def __init__(self, path: PathLike):
        self.path: Path = Path(os.fspath(path))
        if not self.path.exists():
            raise InputError("no such file", self.path)
        if self.path.is_dir():
            raise InputError("is a directory, not a ddid_jax motion database", self.path)
        try:
            self._file = h5py.File(self.path, "r")
        except OSError:
            raise InputError(
                "is not a ddid_jax motion database (not an HDF5 file)", self.path
            ) from None
        try:
            fmt = _attr_value(self._file.attrs.get("format", ""))
            if fmt != FORMAT:
                raise InputError("is not a ddid_jax motion database", self.path)
            version = _attr_value(self._file.attrs.get("version", -1))
            if not isinstance(version, int) or not 1 <= version <= VERSION:
                raise InputError(
                    f"has motion database version {version!r}; this ddid_jax reads 1..{VERSION}",
                    self.path,
                )
        except BaseException:
            self._file.close()
            raise

    # -- lifetime -------------------------------------------------------------------------

    def close(self) -> None:
        """Closes the file (idempotent)."""
        self._file.close()

    def __enter__(self) -> MotionDatabase:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"MotionDatabase({str(self.path)!r})"

    # -- listing --------------------------------------------------------------------------

    def _leaves(self, root: str, depth: int) -> Iterator[str]:
        def walk(g: h5py.Group, prefix: str, level: int) -> Iterator[str]:
            for k in g:
                if level == depth:
                    yield prefix + k
                else:
                    yield from walk(g[k], f"{prefix}{k}/", level + 1)

        if root in self._file:
            yield from walk(self._file[root], "", 1)

    def subject_keys(self) -> list[str]:
        """All subject keys ``DATASET/SUBJECT``, sorted."""
        return sorted(self._leaves("subjects", 2))

    def trial_names(self) -> list[str]:
        """All trial names ``DATASET/SUBJECT/TRIAL``, sorted."""
        return sorted(self._leaves("trials", 3))

    def categories(self) -> list[str]:
        """The distinct trial categories, sorted."""
        trials = self._file["trials"] if "trials" in self._file else {}
        return sorted({str(trials[n].attrs["category"]) for n in self.trial_names()})

    def _trial_group(self, name: str) -> h5py.Group:
        if _is_key(name, 3) and f"trials/{name}" in self._file:
            return self._file[f"trials/{name}"]
        names = self.trial_names()
        if name not in names:
            raise InputError(
                f"no trial {name!r}; available: {', '.join(names) or '(none)'}", self.path
            )
        return self._file[f"trials/{name}"]

    def _subject_group(self, key: str) -> h5py.Group:
        if _is_key(key, 2) and f"subjects/{key}" in self._file:
            return self._file[f"subjects/{key}"]
        keys = self.subject_keys()
        if key not in keys:
            raise InputError(
                f"no subject {key!r}; available: {', '.join(keys) or '(none)'}", self.path
            )
        return self._file[f"subjects/{key}"]

    # -- records --------------------------------------------------------------------------

    def subject(self, key: str) -> SubjectRecord:
        """The subject ``DATASET/SUBJECT``.

        Raises:
            InputError: unknown key (the message lists the available ones).
        """
        g = self._subject_group(key)
        try:
            height = float(g.attrs["height_m"])
            return SubjectRecord(
                key=key,
                mass_kg=float(g.attrs["mass_kg"]),
                height_m=None if np.isnan(height) else height,
                model_mjcf=str(g["model_mjcf"].asstr()[()]),
                model_source=str(_attr_value(g.attrs["model_source"])),
                coordinate_names=_strings(g["coordinate_names"]),
                attrs=_extra_attrs(g, _SUBJECT_FIXED_ATTRS),
                model_spec=str(g["model_spec_json"].asstr()[()]) if "model_spec_json" in g else "",
            )
        except KeyError as e:
            raise InputError(f"subject '{key}' is incomplete: {e}", self.path) from None

    def trial(self, name: str) -> TrialRecord:
        """The trial ``DATASET/SUBJECT/TRIAL``, every array loaded.

        Raises:
            InputError: unknown name (the message lists the available ones).
        """
        g = self._trial_group(name)
        try:
            reference = None
            if "reference_id" in g:
                r = g["reference_id"]
                reference = ReferenceID(
                    time=r["time"][()], names=_strings(r["names"]), values=r["values"][()]
                )
            derived = {k: v[()] for k, v in g["derived"].items()} if "derived" in g else {}
            return TrialRecord(
                name=name,
                subject=str(_attr_value(g.attrs["subject"])),
                category=str(_attr_value(g.attrs["category"])),
                time=g["time"][()],
                fps=float(g.attrs["fps"]),
                coordinate_names=_strings(g["coordinate_names"]),
                q=g["q"][()],
                qd=g["qd"][()],
                qdd=g["qdd"][()],
                chi=g["chi"][()],
                cop_height=g["cop_height"][()],
                contact=g["contact"][()],
                measured=g["measured"][()],
                sources=json.loads(_attr_value(g.attrs["sources"])),  # type: ignore[arg-type]
                reference_id=reference,
                derived=derived,
                attrs=_extra_attrs(g, _TRIAL_FIXED_ATTRS),
            )
        except KeyError as e:
            raise InputError(f"trial '{name}' is incomplete: {e}", self.path) from None

    def _select(self, category: str | None, subject: str | None) -> list[str]:
        names = self.trial_names()
        if subject is not None:
            keys = self.subject_keys()
            if subject not in keys:
                raise InputError(
                    f"no subject {subject!r}; available: {', '.join(keys) or '(none)'}", self.path
                )
            names = [n for n in names if n.rsplit("/", 1)[0] == subject]
        if category is not None:
            cats = self.categories()
            if category not in cats:
                raise InputError(
                    f"no trial of category {category!r}; available: {', '.join(cats) or '(none)'}",
                    self.path,
                )
            names = [n for n in names if self._file[f"trials/{n}"].attrs["category"] == category]
        return names

    def trials(self, category: str | None = None, subject: str | None = None) -> list[TrialRecord]:
        """The trials, sorted by name, optionally only one category and/or one subject.

        Raises:
            InputError: ``category`` occurs in no trial, or ``subject`` is not in the database.
        """
        return [self.trial(n) for n in self._select(category, subject)]

    def summary_lines(self) -> list[str]:
        """One line per trial, sorted: ``DATASET/SUBJECT/TRIAL category frames fps``."""
        lines = []
        for name in self.trial_names():
            g = self._file[f"trials/{name}"]
            lines.append(
                f"{name} {g.attrs['category']} {g['time'].shape[0]} {_format_fps(g.attrs['fps'])}"
            )
        return lines
