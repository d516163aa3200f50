"""Validation of database records on the host, before anything is written.

Every check raises one :class:`~ddid_jax.errors.InputError` that names the database file, the
record and the field at fault (:class:`Checker`); :func:`validate_subject` and
:func:`validate_trial` return the record normalised (float64 / bool arrays, tuples of names).
"""

from __future__ import annotations

import dataclasses
import os
import re
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from ddid_jax.errors import InputError
from ddid_jax.io.records import (
    CHI_FIELDS,
    FEET,
    SUBJECT_FIXED_ATTRS,
    TRIAL_FIXED_ATTRS,
    AttrValue,
    PathLike,
    ReferenceID,
    SubjectRecord,
    TrialRecord,
)

__all__ = [
    "FPS_REL_TOL",
    "Checker",
    "check_derived",
    "check_unique",
    "validate_subject",
    "validate_trial",
]

FPS_REL_TOL = 0.01
"""Largest relative difference allowed between ``fps`` and 1 / (mean frame interval of time)."""

_WHITESPACE = re.compile(r"\s")


class Checker:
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


def _dataset_name(checker: Checker, field: str, key: object) -> str:
    if not isinstance(key, str) or not key or "/" in key or key in (".", ".."):
        raise checker.fail(field, f"has an invalid array name {key!r} (non-empty, no '/')")
    return key


def check_derived(checker: Checker, value: object) -> dict[str, np.ndarray]:
    """``derived`` arrays by name: a mapping of valid array names to numeric or bool arrays."""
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
    c = Checker(f"subject {key!r}", path)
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
        attrs=c.attrs("attrs", subject.attrs, SUBJECT_FIXED_ATTRS),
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
    c = Checker(f"trial {name!r}", path)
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
        derived=check_derived(c, trial.derived),
        attrs=c.attrs("attrs", trial.attrs, TRIAL_FIXED_ATTRS),
    )


def check_unique(records: list[Any], key: Callable[[Any], str], what: str, path: PathLike) -> None:
    """Raises if two ``records`` have the same ``key`` (a subject or trial given twice)."""
    seen: set[str] = set()
    for r in records:
        k = key(r)
        if k in seen:
            raise InputError(f"{what} '{k}' is given twice", path)
        seen.add(k)

