"""HDF5 motion database: measured kinematics + contact per trial, body model per subject.

One file holds every trial the prior learns from (or that a solver is tested on). It is plain
HDF5, readable with ``h5py`` alone, and it is always written atomically: a temporary file is
written in the same folder, flushed to disk (``fsync``) and moved over the target with
``os.replace``, so a crash or an exception mid-write leaves the previous file untouched.

The records are :mod:`ddid_jax.io.records` (names, feet, the contact vector ``chi``); they are
checked by :mod:`ddid_jax.io.validation` before anything touches the disk. This module owns the
HDF5 file: its layout, the atomic writer (:func:`atomic_write`, used by every file the package
writes in HDF5), :func:`write_database`, :func:`update_database` and the reader
:class:`MotionDatabase`.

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
        chi                 (T, 2, 6)   float64, measured contact (:mod:`ddid_jax.io.records`)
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

import json
import os
import stat
import uuid
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

import h5py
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
from ddid_jax.io.validation import Checker, check_derived, check_unique, validate_subject, validate_trial

__all__ = [
    "COMPRESS_MIN_BYTES",
    "FORMAT",
    "GROUND_FRAME",
    "VERSION",
    "MotionDatabase",
    "atomic_write",
    "update_database",
    "write_database",
]

FORMAT = "ddid_jax.motiondb"
"""Value of the root attribute ``format`` that marks a motion database."""

VERSION = 1
"""Layout version written by this module (root attribute ``version``)."""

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

_GZIP_LEVEL = 4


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


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True


def temporary_sibling(path: Path) -> Path:
    """A new temporary name beside ``path`` (``.NAME.PID-RANDOM.tmp``) for an atomic write.

    A process killed mid-write (``kill -9``, a power cut) leaves its temporary file behind; the
    ones beside ``path`` whose writing process is gone are removed here, so they do not pile up.
    """
    path = Path(path)
    prefix = f".{path.name}."
    try:
        for old in path.parent.glob(f"{glob_escape(prefix)}*.tmp"):
            pid = old.name[len(prefix):-len(".tmp")].partition("-")[0]
            if pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid)):
                old.unlink(missing_ok=True)
    except OSError:
        pass
    return path.with_name(f"{prefix}{os.getpid()}-{uuid.uuid4().hex[:12]}.tmp")


def write_bytes_atomic(path: Path, data: bytes) -> Path:
    """``data`` into ``path``: a temporary sibling (:func:`temporary_sibling`), fsync, rename;
    on any exception the temporary file is removed and ``path`` is left as it was."""
    path = Path(path)
    tmp = temporary_sibling(path)
    try:
        with open(tmp, "xb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_path(path.parent, directory=True)
    return path


def glob_escape(text: str) -> str:
    """``text`` with glob's special characters escaped."""
    import glob

    return glob.escape(text)


def atomic_write(path: Path, fill: Callable[[h5py.File], None]) -> None:
    """Writes a new HDF5 file with ``fill`` into a temporary sibling, then replaces ``path``.

    On any exception the temporary file is removed and ``path`` is left as it was.
    """
    tmp = temporary_sibling(path)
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
    check_unique(subs, lambda s: s.key, "subject", p)
    check_unique(trs, lambda t: t.name, "trial", p)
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

    atomic_write(p, fill)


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
    check_unique(subs, lambda s: s.key, "subject", p)
    check_unique(trs, lambda t: t.name, "trial", p)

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
            checked = check_derived(Checker(f"trial '{tname}'", p), arrays)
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
            attrs_checked[key] = Checker(f"subject '{key}'", p).attrs(
                "attrs", attrs, SUBJECT_FIXED_ATTRS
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

        atomic_write(p, fill)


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
                attrs=_extra_attrs(g, SUBJECT_FIXED_ATTRS),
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
                attrs=_extra_attrs(g, TRIAL_FIXED_ATTRS),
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
