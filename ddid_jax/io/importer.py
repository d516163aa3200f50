"""Import folders of trials (dataset/subject/files, like ``../shared/data``) into a motion database.

A trial is a body model (``.osim``), kinematics (an IK ``.mot``/``.sto``), ground reaction
forces (a GRF ``.mot``, per foot or per plate, with or without an ExternalLoads ``.xml``) and,
optionally, OpenSim's own inverse-dynamics output. The folder's ``trials.csv`` manifest names
them (columns ``trial, category, model, kinematics, grf, external_loads, reference_id,
mass_kg, height_m``); without a manifest, files are paired by name inside each subject folder.
A manifest row whose ``grf`` is empty is a kinematics-only trial: it is stored as
:func:`kinematics_record` builds it (no measured frame), so it can be solved but not scored, and
the prior does not learn from it (steps 4-5 below do not apply).

Processing of one trial (every choice is a field of :class:`ImportOptions`):

1. the model is imported (:func:`ddid_jax.model.osim.load_osim`), once per model file;
2. kinematics are read in radians; coupled coordinates (``knee_angle_r_beta``) are dropped
   (they follow their constraint), model coordinates missing from the file are held at their
   default value (Rajagopal's ``mtp_angle``), columns the model lacks are an error;
3. coordinates are low-pass filtered zero-lag the way OpenSim's ID tool does (cutoff from the
   trial's ID setup file when one is shipped, else a per-category default), fitted with an
   interpolating quintic spline and sampled at ``fps`` (100 Hz, the paper's rate) with their
   first and second derivatives (``derivatives="spline"``) or the paper's finite differences;
4. force groups are assigned to feet: by the ExternalLoads file when there is one, else each
   loaded bout of each plate goes to the foot whose heel-MTP segment is nearest its COP
   (forward kinematics of the model); plates of one foot are combined exactly;
5. foot loads are resampled to the kinematic time base, interpolating force and moment (not
   the COP), and frames outside the GRF recording are marked unmeasured.

The unfiltered coordinates and the foot loads at the kinematics' own rate are kept under
``derived/`` (``time_raw``, ``q_raw``, ``chi_raw``, ``contact_raw``) so that ``ddid compare-id``
can reproduce OpenSim's own pipeline.
"""

from __future__ import annotations

import csv
import dataclasses
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Callable, Iterable, Literal

import jax
import jax.numpy as jnp
import numpy as np

from ddid_jax import dynamics, kinematics
from ddid_jax.dynamics.wrench import wrench_to_chi
from ddid_jax.errors import InputError, ModelError
from ddid_jax.io import grf as grf_io
from ddid_jax.io import tables
from ddid_jax.io.records import ReferenceID, SubjectRecord, TrialRecord
from ddid_jax.model.build import BodyModel
from ddid_jax.model.osim import load_osim
from ddid_jax.model.spec import spec_to_json

#: Default low-pass cutoffs per category (Hz): about 6 Hz for walking, 8-12 Hz for running and
#: jumps (the values biomechanics labs use; see ../shared/data/README.md).
DEFAULT_CUTOFF_HZ = {"walk": 6.0, "run": 10.0, "sprint": 12.0, "jump": 10.0, "hop": 10.0}
#: Vertical force below which a foot counts as unloaded in the raw-rate copy of the loads.
RAW_LOAD_THRESHOLD_N = 1e-3
CATEGORY_WORDS = {
    "walk": "walk",
    "gait": "walk",
    "run": "run",
    "sprint": "sprint",
    "jump": "jump",
    "dj": "jump",
    "hop": "hop",
    "turn": "walk",
}


@dataclasses.dataclass(frozen=True)
class TrialFiles:
    """The files of one trial (absolute paths; optional ones may be None)."""

    name: str
    folder: Path
    category: str
    model: Path
    kinematics: Path
    grf: Path | None  # None: a kinematics-only trial (no force plates)
    external_loads: Path | None = None
    reference_id: Path | None = None
    id_setup: Path | None = None
    mass_kg: float | None = None
    height_m: float | None = None

    @property
    def subject(self) -> str:
        return "/".join(self.name.split("/")[:2])


@dataclasses.dataclass(frozen=True)
class ImportOptions:
    """How kinematics and forces are processed on import (module docstring, steps 3-5)."""

    fps: float = 100.0
    cutoff_hz: float | None | Literal["auto"] = "auto"
    derivatives: Literal["spline", "paper"] = "spline"
    load_threshold_n: float = 20.0

    def cutoff_for(self, category: str) -> float | None:
        """The low-pass cutoff [Hz] for a trial of ``category`` (``"auto"``: the category's
        default of :data:`DEFAULT_CUTOFF_HZ`, else 8 Hz; None: no filter)."""
        return DEFAULT_CUTOFF_HZ.get(category, 8.0) if self.cutoff_hz == "auto" else self.cutoff_hz


def category_from_name(name: str) -> str:
    """Guess a motion category from a trial name (``walk1`` -> walk, ``DJ2`` -> jump)."""
    low = name.lower()
    for word, cat in CATEGORY_WORDS.items():
        if word in low:
            return cat
    return "other"


MANIFEST_MASS_KG = (1.0, 500.0)
"""A manifest's ``mass_kg`` outside this range is refused (grams for kilograms, a typo)."""
MANIFEST_HEIGHT_M = (0.5, 2.5)
"""A manifest's ``height_m`` outside this range is refused (centimetres for metres)."""


def _opt_float(text: str | None, column: str = "", bounds: tuple[float, float] | None = None) -> float | None:
    """The number in a manifest cell (None when empty), checked against ``bounds``.

    Raises:
        ValueError: not a number, not finite, or outside ``bounds`` (the caller adds the file
            and row).
    """
    text = (text or "").strip()
    if not text:
        return None
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"column {column!r} is {text!r}, not a number") from None
    if bounds is not None and not (np.isfinite(v) and bounds[0] <= v <= bounds[1]):
        unit = column.rpartition("_")[2]
        raise ValueError(f"column {column!r} is {text}, not a person's {column.partition('_')[0]} "
                         f"({bounds[0]:g} to {bounds[1]:g} {unit})")
    return v


def discover_trials(root: str | Path) -> tuple[list[TrialFiles], list[tuple[str, str]]]:
    """Trials under ``root`` (manifest ``trials.csv`` when present) and (name, reason) skipped."""
    root = Path(root)
    if not root.is_dir():
        raise InputError("is not a folder", str(root))
    manifest = root / "trials.csv"
    found: list[TrialFiles] = []
    skipped: list[tuple[str, str]] = []
    if manifest.is_file():
        try:
            with open(manifest, newline="", encoding="utf-8-sig") as fh:
                reader = csv.DictReader(fh)
                rows = list(reader)
                columns = [c.strip() for c in reader.fieldnames or []]
        except (UnicodeDecodeError, csv.Error) as exc:
            raise InputError(f"is not a CSV manifest ({exc})", str(manifest)) from None
        if not columns:
            raise InputError("is empty; it needs a header line (trial,category,model,kinematics,grf,...) and a row "
                             "per trial", str(manifest))
        rows = [{(k or "").strip(): v for k, v in r.items()} for r in rows]
        need = {"trial", "model", "kinematics"}
        if not need <= set(columns):
            raise InputError(f"manifest lacks the column(s) {sorted(need - set(columns))}", str(manifest))
        if not rows:
            raise InputError("has a header and no trial rows", str(manifest))
        seen: dict[str, int] = {}
        for i, row in enumerate(rows, start=2):
            name = (row.get("trial") or "").strip().strip("/")
            if name.count("/") != 2 or not all(name.split("/")):
                skipped.append((name or f"row {i}", f"{manifest}: row {i}: trial {name!r} must be DATASET/SUBJECT/TRIAL"))
                continue
            if name in seen:
                raise InputError(f"row {i}: trial {name!r} is given twice (rows {seen[name]} and {i})", str(manifest))
            seen[name] = i
            folder = root / "/".join(name.split("/")[:2])

            def path_of(col: str, required: bool):
                val = (row.get(col) or "").strip()
                if not val:
                    if required:
                        raise InputError(f"row {i} ({name}): column {col!r} is empty", str(manifest))
                    return None
                return folder / val

            try:
                tf = TrialFiles(
                    name=name,
                    folder=folder,
                    category=(row.get("category") or "").strip() or category_from_name(name),
                    model=path_of("model", True),
                    kinematics=path_of("kinematics", True),
                    grf=path_of("grf", False),
                    external_loads=path_of("external_loads", False),
                    reference_id=path_of("reference_id", False),
                    id_setup=_find_id_setup(folder),
                    mass_kg=_opt_float(row.get("mass_kg"), "mass_kg", MANIFEST_MASS_KG),
                    height_m=_opt_float(row.get("height_m"), "height_m", MANIFEST_HEIGHT_M),
                )
            except InputError as exc:
                skipped.append((name, str(exc)))
                continue
            except ValueError as exc:
                skipped.append((name, f"{manifest}: row {i}: {exc}"))
                continue
            if tf.grf is None:
                orphans = [c for c in ("external_loads", "reference_id") if getattr(tf, c) is not None]
                if orphans:
                    skipped.append((name, f"{manifest}: row {i}: column(s) {', '.join(map(repr, orphans))} "
                                          "need the forces but 'grf' is empty; give the GRF file or leave them empty"))
                    continue
            missing = [str(p) for p in (tf.model, tf.kinematics, tf.grf, tf.external_loads, tf.reference_id) if p is not None and not p.is_file()]
            if missing:
                skipped.append((name, f"missing file(s): {', '.join(missing)}"))
                continue
            found.append(tf)
        return found, skipped
    for subject_dir in sorted(p for p in root.glob("*/*") if p.is_dir()):
        found_here, skipped_here = _pair_by_name(root, subject_dir)
        found += found_here
        skipped += skipped_here
    return found, skipped


def _find_id_setup(folder: Path) -> Path | None:
    for p in sorted(folder.glob("*.xml")):
        try:
            if "<InverseDynamicsTool" in p.read_text(errors="ignore")[:4000]:
                return p
        except OSError:
            continue
    return None


def _pair_by_name(root: Path, folder: Path) -> tuple[list[TrialFiles], list[tuple[str, str]]]:
    """Pair files without a manifest: ``X_ik.mot``/``X.mot`` with ``X_grf.mot``/``X_forces.mot``."""
    rel = folder.relative_to(root).as_posix()
    models = sorted(folder.glob("*.osim"))
    motions = sorted(list(folder.glob("*.mot")) + list(folder.glob("*.sto")))
    if not models:
        return [], [(rel, "no .osim model in the folder")] if motions else []
    if len(models) > 1:
        return [], [(rel, f"several .osim models ({', '.join(m.name for m in models)}); write a trials.csv manifest")]
    grf_words = ("grf", "force", "ground_reaction")
    kin_words = ("_ik", "ik_", "coordinates", "kinematics")
    grfs = [m for m in motions if any(w in m.stem.lower() for w in grf_words)]
    kins = [m for m in motions if m not in grfs and "inverse_dynamics" not in m.stem.lower() and "_id" not in m.stem.lower()]
    found, skipped = [], []
    for k in kins:
        stem = k.stem
        for w in kin_words:
            stem = stem.replace(w, "")
        stem = stem.strip("_-")
        cands = [g for g in grfs if g.stem.lower().startswith(stem.lower())] if stem else []
        if len(cands) != 1 and len(grfs) == 1 and len(kins) == 1:
            cands = grfs
        name = f"{rel}/{stem or k.stem}"
        if len(cands) != 1:
            skipped.append((name, f"no unique GRF file pairs with {k.name}"))
            continue
        xmls = [x for x in folder.glob("*.xml") if x.stem.lower().startswith(cands[0].stem.lower()) or "load" in x.stem.lower()]
        found.append(
            TrialFiles(
                name=name,
                folder=folder,
                category=category_from_name(stem or k.stem),
                model=models[0],
                kinematics=k,
                grf=cands[0],
                external_loads=xmls[0] if len(xmls) == 1 else None,
                id_setup=_find_id_setup(folder),
            )
        )
    return found, skipped


def id_setup_cutoff(path: Path | None) -> float | None | Literal["absent"]:
    """``lowpass_cutoff_frequency_for_coordinates`` of an OpenSim ID setup (None: no filter)."""
    if path is None:
        return "absent"
    try:
        el = ET.parse(path).getroot().find(".//lowpass_cutoff_frequency_for_coordinates")
    except ET.ParseError as exc:
        raise InputError(f"not a valid XML file ({exc})", str(path)) from None
    if el is None or not (el.text or "").strip():
        return None
    v = float(el.text)
    return v if v > 0 else None


@dataclasses.dataclass(frozen=True)
class RawKinematics:
    """Coordinates of a trial at the file's own rate, radians/metres, model order."""

    time: np.ndarray
    q: np.ndarray
    names: tuple[str, ...]
    filled: tuple[str, ...]  # model coordinates missing from the file, held at their default
    dropped: tuple[str, ...]  # coupled coordinates present in the file and ignored
    resampled_from_s: float | None = None  # jittered time stamps: the file's mean step before resampling


MIN_RAW_FRAMES = 6
"""Fewest rows a motion file may have (the quintic spline of the derivatives needs 6)."""
MAX_TRANSLATION_M = 1.0e4
"""A translational coordinate farther than this from the origin is not a body's recording."""
MAX_TRANSLATION_SPEED_M_S = 50.0
"""A translational coordinate faster than this between two rows is a spike or millimetres."""
MAX_MEDIAN_ANGULAR_SPEED_RAD_S = 30.0
"""A rotational coordinate whose median speed exceeds this (1700 deg/s; a sprinter's hip stays
below 10 rad/s) holds degrees in a file that says radians."""
MIN_MOVING_TRANSLATION_M = 0.02
"""A motion whose root moves this far (the 4 cm bounce of a treadmill walk; quiet standing
sways about 1 cm) while every angle stays within pi degrees holds radians in a file that says
degrees."""
MAX_TIME_GAP_STEPS = 2.5
"""A time step this many times the file's median step is a gap (missing rows): refused."""


def _checked_time(path: Path, time: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, float | None]:
    """The rows on a uniform time base: as they are when the steps agree within 1 %, else
    (jittered stamps, e.g. video frames) resampled at the mean step by the interpolating quintic
    spline; a gap of missing rows is refused rather than bridged."""
    d = np.diff(time)
    mean = float((time[-1] - time[0]) / (time.size - 1))
    if np.all(np.abs(d - mean) <= 1e-2 * mean):
        return time, q, None
    med = float(np.median(d))
    i = int(np.argmax(d))
    if d[i] > MAX_TIME_GAP_STEPS * med:
        raise InputError(
            f"has a gap in time of {d[i]:.6g} s after time {time[i]:.6g} (the file's step is {med:.6g} s); "
            "rows are missing and are not filled in",
            str(path),
        )
    n = int(np.floor((time[-1] - time[0]) / mean + 1e-9)) + 1
    tn = time[0] + np.arange(n) * mean
    tn[-1] = min(tn[-1], time[-1])
    return tn, kinematics.natural_quintic_spline(time, q)(tn), mean


def _check_angle_units(path: Path, model: BodyModel, cols: list[str], time: np.ndarray, q: np.ndarray,
                       in_degrees: bool | None) -> None:
    """Refuses angles whose unit contradicts the file's ``inDegrees`` flag.

    Degrees read as radians turn at 57 times a body's speed (median speed above
    :data:`MAX_MEDIAN_ANGULAR_SPEED_RAD_S`); radians read as degrees keep every joint within
    +-3.2 deg while the root moves (:data:`MIN_MOVING_TRANSLATION_M`), which no moving body
    does. Both are detected on the file's own rows, before any filter.
    """
    rot = [i for i, (n, k) in enumerate(zip(model.coordinate_names, model.coordinate_kinds))
           if k == "rotational" and n in cols]
    trans = [i for i, (n, k) in enumerate(zip(model.coordinate_names, model.coordinate_kinds))
             if k != "rotational" and n in cols]
    if not rot or time.size < 3:
        return
    dt = np.diff(time)
    speed = np.median(np.abs(np.diff(q[:, rot], axis=0)) / dt[:, None], axis=0)
    j = int(np.argmax(speed))
    flag = {True: "inDegrees=yes", False: "inDegrees=no", None: "no inDegrees flag"}[in_degrees]
    if speed[j] > MAX_MEDIAN_ANGULAR_SPEED_RAD_S:
        raise InputError(
            f"column '{model.coordinate_names[rot[j]]}' turns at a median {speed[j]:.0f} rad/s, faster than any body "
            f"({MAX_MEDIAN_ANGULAR_SPEED_RAD_S:g} rad/s): its angles look like degrees, but the header says {flag}",
            str(path),
        )
    travel = float(np.max(np.ptp(q[:, trans], axis=0))) if trans else 0.0
    largest = float(np.max(np.abs(q[:, rot])))
    if travel >= MIN_MOVING_TRANSLATION_M and largest <= np.radians(np.pi) + 1e-9:
        raise InputError(
            f"every angle stays within {np.degrees(largest):.2f} deg while the root moves {100 * travel:.1f} cm: "
            f"the angles look like radians, but the header says {flag}",
            str(path),
        )


def write_trial_kinematics(path: str | Path, model: BodyModel, time: np.ndarray, q: np.ndarray, name: str | None = None) -> Path:
    """``q`` (T, nc) of ``model``'s coordinates (rad, m) as a ``.mot`` in degrees that
    :func:`read_trial_kinematics` reads back (a user's IK file, for ``ddid estimate``)."""
    rotational = [n for n, k in zip(model.coordinate_names, model.coordinate_kinds) if k == "rotational"]
    return tables.write_kinematics(path, time, model.coordinate_names, q, rotational, name=name)


def read_trial_kinematics(path: Path, model: BodyModel) -> RawKinematics:
    """Kinematics of ``model`` from an IK file (see module docstring, step 2)."""
    rotational = [n for n, k in zip(model.coordinate_names, model.coordinate_kinds) if k == "rotational"]
    rotational += list(model.dependent_names)
    table = tables.read_kinematics(path, rotational)
    cols = list(table.columns)
    unknown = [c for c in cols if c not in model.coordinate_names and c not in model.dependent_names]
    if unknown:
        raise InputError(
            f"has column(s) {unknown[:5]} that are not coordinates of the model {model.name!r}", str(path)
        )
    q = np.empty((table.n_frames, model.nc))
    filled = []
    for i, n in enumerate(model.coordinate_names):
        if n in cols:
            q[:, i] = table.column(n)
        else:
            q[:, i] = model.spec.coordinate(n).default
            filled.append(n)
    if len(filled) > max(2, model.nc // 4):
        raise InputError(
            f"lacks {len(filled)} of the model's {model.nc} coordinates ({filled[:5]}...); is it the right model?",
            str(path),
        )
    dropped = tuple(c for c in cols if c in model.dependent_names)
    time = table.time.copy()
    if time.size < MIN_RAW_FRAMES:
        raise InputError(f"has {time.size} data row(s); at least {MIN_RAW_FRAMES} are needed", str(path))
    for i, (n, kind) in enumerate(zip(model.coordinate_names, model.coordinate_kinds)):
        if kind == "rotational" or n not in cols:
            continue
        x = q[:, i]
        far = np.abs(x) > MAX_TRANSLATION_M
        speed = np.abs(np.diff(x)) / np.diff(time)
        if far.any() or (speed > MAX_TRANSLATION_SPEED_M_S).any():
            r = int(np.argmax(far)) if far.any() else int(np.argmax(speed > MAX_TRANSLATION_SPEED_M_S)) + 1
            raise InputError(
                f"column '{n}' is {x[r]:.6g} m at time {time[r]:.6g}, "
                + (f"farther than {MAX_TRANSLATION_M:g} m from the origin" if far.any()
                   else f"moving faster than {MAX_TRANSLATION_SPEED_M_S:g} m/s")
                + ": not a body's translation in metres (a spike, or millimetres?)",
                str(path),
            )
    _check_angle_units(path, model, cols, time, q, table.in_degrees)
    time, q, resampled = _checked_time(path, time, q)
    return RawKinematics(time, q, model.coordinate_names, tuple(filled), dropped, resampled)


def process_kinematics(
    raw: RawKinematics, cutoff_hz: float | None, fps: float | None, method: str = "spline"
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Filter, resample and differentiate raw coordinates -> (time, q, qd, qdd).

    ``fps=None`` keeps the file's own time base. With ``method="spline"`` q, qd and qdd come
    from one interpolating quintic spline through the filtered samples (OpenSim's ID tool);
    with ``"paper"`` q is resampled and differentiated by the paper's finite differences.
    """
    t = raw.time
    q = raw.q
    fs = 1.0 / kinematics.check_uniform(t, rtol=1e-2)
    if cutoff_hz is not None:
        q = kinematics.lowpass_filtfilt(q, fs, cutoff_hz)
    if fps is None:
        tn = t
    else:
        n = int(np.floor((t[-1] - t[0]) * fps + 1e-9)) + 1
        tn = t[0] + np.arange(n) / fps
    if method == "spline":
        spl = kinematics.natural_quintic_spline(t, q)
        return tn, spl(tn), spl(tn, 1), spl(tn, 2)
    if method == "paper":
        if fps is not None:
            _, q = kinematics.resample_uniform(t, q, fps)
            q = q[: tn.size]
        qd, qdd = kinematics.finite_differences(q, float(tn[1] - tn[0]))
        return tn, q, qd, qdd
    raise InputError(f"unknown derivative method {method!r}; use 'spline' or 'paper'")


_FOOT_SEGMENTS_CACHE: dict[int, Callable] = {}


def foot_segments_sequence(model: BodyModel, q: np.ndarray) -> np.ndarray:
    """(T, 2, 2, 3) heel and MTP points of both feet for every frame (jitted, vmapped)."""
    fn = _FOOT_SEGMENTS_CACHE.get(id(model))
    if fn is None:
        fn = jax.jit(jax.vmap(lambda qq: dynamics.foot_segments(model, qq)))
        _FOOT_SEGMENTS_CACHE[id(model)] = fn
    return np.asarray(fn(jnp.asarray(q)))


def measured_foot_loads(
    files: TrialFiles, model: BodyModel, raw: RawKinematics, threshold: float
) -> grf_io.FootLoads:
    """Foot loads at the GRF file's rate (steps 4 of the module docstring)."""
    rec = grf_io.read_grf(files.grf, files.external_loads)
    if files.external_loads is not None:
        return grf_io.build_foot_loads(rec, None, threshold=threshold)
    segs = foot_segments_sequence(model, raw.q)
    # foot segments on the GRF time base (clamped at the ends of the kinematics)
    tg = rec.time
    flat = segs.reshape(segs.shape[0], -1)
    seg_g = np.stack([np.interp(tg, raw.time, flat[:, k]) for k in range(flat.shape[1])], axis=1)
    seg_g = seg_g.reshape(tg.size, 2, 2, 3)
    assignment = grf_io.assign_plates_to_feet(rec.groups, tg, seg_g, threshold=threshold)
    return grf_io.build_foot_loads(rec, assignment, threshold=threshold)


MAX_MEDIAN_COP_TO_FOOT_M = 0.5
"""The measured COP of a loaded foot lies, over its loaded frames, a median of at most this from
the foot's heel-MTP segment (real recordings: a few cm; ``test_pipeline``'s bound is 4 cm)."""


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def _check_cop_near_feet(path: Path, model: BodyModel, q: np.ndarray, loads: grf_io.FootLoads) -> None:
    """Refuses forces whose COP is not under the feet of the kinematics: COP in millimetres, a
    GRF file of another trial, another lab frame (:data:`MAX_MEDIAN_COP_TO_FOOT_M`)."""
    loaded = loads.loaded & loads.measured[:, None]
    if loaded.sum() < 3:
        return
    segs = foot_segments_sequence(model, q)  # (T, 2, 2, 3): heel, MTP per foot
    cop = np.nan_to_num(loads.cop)
    d = _segment_distance(cop, segs[:, :, 0], segs[:, :, 1])[loaded]
    med = float(np.median(d))
    if med <= MAX_MEDIAN_COP_TO_FOOT_M:
        return
    in_m = float(np.median(_segment_distance(cop / 1000.0, segs[:, :, 0], segs[:, :, 1])[loaded]))
    hint = ("in millimetres? (divided by 1000 it lies a median "
            f"{100 * in_m:.1f} cm from the foot)") if in_m <= MAX_MEDIAN_COP_TO_FOOT_M else (
            "from another trial, or in another lab frame than the kinematics?")
    raise InputError(
        f"the centre of pressure lies a median {med:.3g} m from the loaded foot over {int(loaded.sum())} "
        f"foot-frames (at most {MAX_MEDIAN_COP_TO_FOOT_M:g} m in a real recording): COP {hint}",
        str(path),
    )


def chi_from_loads(loads: grf_io.FootLoads) -> np.ndarray:
    """(T, 2, 6) chi = (fx, fy, fz, cop_x, cop_z, tau_y) from foot loads."""
    return wrench_to_chi(dynamics.FootWrench(loads.force, loads.cop, loads.free_moment), xp=np)


def kinematics_record(
    model: BodyModel, kinematics_path: Path, name: str, category: str,
    options: ImportOptions = ImportOptions(), model_source: str | None = None,
    floor_height_m: float | None = None,
) -> TrialRecord:
    """The record of a trial with kinematics and no force plates: the reading, filter and
    derivatives of :func:`import_trial`; no measured frame; the floor (``cop_height``) where the
    feet rest in contact (:func:`ddid_jax.contact.floor_height_from_kinematics`, or
    ``floor_height_m`` when given), said in ``attrs`` (``floor_source``, ``floor_feet_height_m``,
    ``floor_contact_frames``; :meth:`ddid_jax.contact.FloorEstimate.from_attrs` reads them).

    Raises:
        InputError: besides the reading's errors, a motion in which no foot is ever in contact
            (and no ``floor_height_m``): nothing says where the floor is.
    """
    from ddid_jax.contact import floor_height_from_kinematics

    raw = read_trial_kinematics(kinematics_path, model)
    cutoff = options.cutoff_for(category)
    time, q, qd, qdd = process_kinematics(raw, cutoff, options.fps, options.derivatives)
    T = time.size
    fps = float(options.fps) if options.fps else float(1.0 / np.median(np.diff(time)))
    try:
        floor = floor_height_from_kinematics(model, q, qd, fps, given=floor_height_m)
    except InputError as e:  # the motion's fault: say which file
        raise (InputError(str(e), str(kinematics_path)) if e.path is None else e) from None
    return TrialRecord(
        name=name,
        subject="/".join(name.split("/")[:2]),
        category=category,
        time=time,
        fps=fps,
        coordinate_names=model.coordinate_names,
        q=q,
        qd=qd,
        qdd=qdd,
        chi=np.zeros((T, 2, 6)),
        cop_height=np.full(2, floor.height_m),
        contact=np.zeros((T, 2), bool),
        measured=np.zeros((T, 2), bool),
        sources={"model": str(model_source or model.name), "kinematics": str(kinematics_path)},
        derived={"time_raw": raw.time, "q_raw": raw.q},
        attrs={
            **floor.to_attrs(),
            "lowpass_cutoff_hz": float(cutoff) if cutoff is not None else -1.0,
            "derivatives": options.derivatives,
            "raw_fps": float(1.0 / np.median(np.diff(raw.time))),
            "filled_coordinates": ",".join(raw.filled),
            "ignored_coupled_columns": ",".join(raw.dropped),
            "raw_time_resampled_from_s": -1.0 if raw.resampled_from_s is None else float(raw.resampled_from_s),
        },
    )


def import_trial(
    files: TrialFiles, model: BodyModel, options: ImportOptions = ImportOptions()
) -> tuple[TrialRecord, dict]:
    """Build the database record of one trial; returns it and a report dict.

    Without a GRF file (``files.grf`` None) the record is :func:`kinematics_record`'s and the
    report says ``force_plates: False``.
    """
    if files.grf is None:
        trial = kinematics_record(model, files.kinematics, files.name, files.category, options, str(files.model))
        return trial, {
            "frames": trial.n_frames,
            "fps": trial.fps,
            "raw_fps": trial.attrs["raw_fps"],
            "cutoff_hz": options.cutoff_for(files.category),
            "filled": [n for n in str(trial.attrs["filled_coordinates"]).split(",") if n],
            "force_plates": False,
            "plate_assignment": [],
            "flagged_bouts": 0,
            "unmeasured_frames": trial.n_frames,
        }
    raw = read_trial_kinematics(files.kinematics, model)
    setup_cut = id_setup_cutoff(files.id_setup)
    cutoff = options.cutoff_for(files.category)
    time, q, qd, qdd = process_kinematics(raw, cutoff, options.fps, options.derivatives)
    loads = measured_foot_loads(files, model, raw, options.load_threshold_n)
    at_kin = grf_io.resample_loads(loads, time)
    # The raw-rate copy keeps every newton (OpenSim applies the whole recorded wrench, also
    # below the contact threshold), so compare-id sees exactly what OpenSim's ID tool sees.
    exact = measured_foot_loads(files, model, raw, RAW_LOAD_THRESHOLD_N)
    at_raw = grf_io.resample_loads(exact, raw.time)
    _check_cop_near_feet(files.grf, model, q, at_kin)
    chi = chi_from_loads(at_kin)
    contact = at_kin.loaded.copy()
    measured = np.repeat(at_kin.measured[:, None], 2, axis=1)
    reference = None
    if files.reference_id is not None:
        ref = tables.read_table(files.reference_id)
        reference = ReferenceID(ref.time.copy(), tuple(ref.columns), ref.data.copy())
    sources = {"model": str(files.model), "kinematics": str(files.kinematics), "grf": str(files.grf)}
    for key in ("external_loads", "reference_id", "id_setup"):
        p = getattr(files, key)
        if p is not None:
            sources[key] = str(p)
    trial = TrialRecord(
        name=files.name,
        subject=files.subject,
        category=files.category,
        time=time,
        fps=float(options.fps) if options.fps else float(1.0 / np.median(np.diff(time))),
        coordinate_names=model.coordinate_names,
        q=q,
        qd=qd,
        qdd=qdd,
        chi=chi,
        cop_height=at_kin.plate_height.astype(float),
        contact=contact,
        measured=measured,
        sources=sources,
        reference_id=reference,
        derived={
            "time_raw": raw.time,
            "q_raw": raw.q,
            "chi_raw": chi_from_loads(at_raw),
            "contact_raw": at_raw.loaded.copy(),
            "measured_raw": at_raw.measured.copy(),
        },
        attrs={
            "lowpass_cutoff_hz": float(cutoff) if cutoff is not None else -1.0,
            "id_setup_cutoff_hz": (-2.0 if setup_cut == "absent" else (-1.0 if setup_cut is None else float(setup_cut))),
            "derivatives": options.derivatives,
            "raw_fps": float(1.0 / np.median(np.diff(raw.time))),
            "filled_coordinates": ",".join(raw.filled),
            "ignored_coupled_columns": ",".join(raw.dropped),
        },
    )
    flagged = [a for a in loads.assignment if getattr(a, "flagged", False)]
    report = {
        "frames": int(time.size),
        "fps": trial.fps,
        "raw_fps": trial.attrs["raw_fps"],
        "cutoff_hz": cutoff,
        "filled": list(raw.filled),
        "force_plates": True,
        "plate_assignment": [
            {"plate": a.plate, "foot": a.foot, "start_s": float(a.start_time), "end_s": float(a.end_time),
             "distance_m": float(a.distance_m) if a.distance_m is not None else None, "flagged": bool(a.flagged)}
            for a in loads.assignment
        ],
        "flagged_bouts": len(flagged),
        "unmeasured_frames": int((~at_kin.measured).sum()),
    }
    return trial, report


def subject_record(files: TrialFiles, model: BodyModel) -> SubjectRecord:
    """The database subject of a trial's model (mass from the manifest, else the model)."""
    mass = files.mass_kg if files.mass_kg is not None else model.mass
    return SubjectRecord(
        key=files.subject,
        mass_kg=float(mass),
        height_m=files.height_m,
        model_mjcf=model.mjcf,
        model_source=str(files.model),
        coordinate_names=model.coordinate_names,
        attrs={"model_mass_kg": float(model.mass), "model_notes": " | ".join(model.notes)},
        model_spec=spec_to_json(model.spec),
    )


class ModelCache:
    """Models imported once per file for a whole import run."""

    def __init__(self) -> None:
        self._models: dict[str, BodyModel] = {}

    def get(self, path: Path) -> BodyModel:
        key = str(Path(path).resolve())
        if key not in self._models:
            self._models[key] = load_osim(path)
        return self._models[key]


def _trial_files_identity(tf: TrialFiles) -> list:
    from ddid_jax.io.journal import file_identity

    return [file_identity(p) for p in (tf.model, tf.kinematics, tf.grf, tf.external_loads, tf.reference_id, tf.id_setup)]


def import_trials(
    trials: Iterable[TrialFiles],
    options: ImportOptions = ImportOptions(),
    on_result: Callable[[TrialFiles, TrialRecord | None, dict | None, str | None], None] | None = None,
    journal=None,
) -> tuple[list[SubjectRecord], list[TrialRecord], list[tuple[str, str]]]:
    """Import trials; a trial that fails is skipped with its one-line reason (never half-written).

    With a :class:`ddid_jax.io.journal.Journal`, each imported trial is kept there as it
    finishes, and a trial the journal already holds (from an interrupted run, made from the same
    files) is taken from it instead of being imported again (its report says ``resumed``)."""
    cache = ModelCache()
    subjects: dict[str, SubjectRecord] = {}
    records: list[TrialRecord] = []
    failed: list[tuple[str, str]] = []
    for tf in trials:
        ident = _trial_files_identity(tf)
        if journal is not None and tf.name in journal and journal.get(tf.name)[0] == ident:
            _, rec, subject, rep = journal.get(tf.name)
            subjects.setdefault(tf.subject, subject)
            records.append(rec)
            if on_result:
                on_result(tf, rec, {**rep, "resumed": True}, None)
            continue
        try:
            model = cache.get(tf.model)
            rec, rep = import_trial(tf, model, options)
            subject = subject_record(tf, model)
            subjects.setdefault(tf.subject, subject)
            if journal is not None:
                journal.save(tf.name, (ident, rec, subject, rep))
        except (InputError, ModelError) as exc:
            failed.append((tf.name, str(exc)))
            if on_result:
                on_result(tf, None, None, str(exc))
            continue
        records.append(rec)
        if on_result:
            on_result(tf, rec, rep, None)
    return list(subjects.values()), records, failed


__all__ = [
    "DEFAULT_CUTOFF_HZ",
    "ImportOptions",
    "ModelCache",
    "RawKinematics",
    "TrialFiles",
    "category_from_name",
    "chi_from_loads",
    "discover_trials",
    "id_setup_cutoff",
    "kinematics_record",
    "write_trial_kinematics",
    "import_trial",
    "import_trials",
    "measured_foot_loads",
    "process_kinematics",
    "read_trial_kinematics",
    "subject_record",
]
