"""AddBiomechanics B3D subject files (``ddid import-b3d``), read with nimblephysics' own reader.

A ``.b3d`` holds one subject: mass, height, the scaled OpenSim model (its ``.osim`` text), and
trials of coordinates (radians / metres, on the model's coordinate names) with the raw data of
each force plate (force, centre of pressure and torque per plate, ground frame, Y up) and, per
processing pass, nimblephysics' own root residual norms. :func:`read_b3d` reads all of it into
numpy (:class:`B3DSubject`); :func:`write_opensim_folder` writes it as the files ``ddid import``
reads (``model.osim``, one ``<trial>_ik.mot`` of the coordinates and one ``<trial>_grf.mot`` of
the plates per trial, and a ``trials.csv`` manifest), so that a B3D subject goes through the one
import path: the same filtering and derivatives, the same plate-to-foot assignment from the feet's
kinematics, the same database records.

Which pass: the *last* processing pass (AddBiomechanics appends passes: kinematics, then dynamics,
then low-pass). Its ``pos`` are the coordinates and its model is the ``.osim`` (a dynamics pass
adjusts segment masses); plates are always the raw recordings (a kinematics-only pass has no
per-foot forces of its own). The plate torque is the
free moment at the COP (AddBiomechanics' convention; in the test file it is vertical, at most
4.4 N m).

nimblephysics is an optional dependency (``pip install ddid_jax[b3d]``). Its Python package
imports torch for its differentiable-physics layer; the file reader is in its compiled core
(``nimblephysics_libs``), which is used directly when torch is absent. The core prints its own
diagnostics (missing meshes, corrupted files) on the process's standard streams: they are
captured, and a damaged file becomes one :class:`~ddid_jax.errors.InputError`.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import os
import re
import tempfile
from pathlib import Path

import numpy as np

from ddid_jax.errors import InputError

__all__ = ["B3DSubject", "B3DTrial", "read_b3d", "write_opensim_folder"]


def _biomechanics():
    """nimblephysics' biomechanics module (its compiled core when torch is missing)."""
    try:
        from nimblephysics_libs._nimblephysics import biomechanics
    except ImportError:
        try:
            import nimblephysics

            biomechanics = nimblephysics.biomechanics
        except ImportError:
            raise InputError("reading .b3d files needs nimblephysics (pip install 'ddid_jax[b3d]' or "
                             "pip install nimblephysics)") from None
    return biomechanics


@contextlib.contextmanager
def _captured_output():
    """The C++ core's prints on file descriptors 1 and 2, collected instead of shown."""
    import ctypes
    import sys

    def flush_all() -> None:
        sys.stdout.flush()
        sys.stderr.flush()
        try:
            ctypes.CDLL(None).fflush(None)  # the C/C++ runtime's own buffers (std::cout through stdio)
        except (OSError, AttributeError):  # pragma: no cover - no C library to ask
            pass

    box: list[str] = []
    with tempfile.TemporaryFile(mode="w+b") as sink:
        flush_all()
        saved = (os.dup(1), os.dup(2))
        try:
            os.dup2(sink.fileno(), 1)
            os.dup2(sink.fileno(), 2)
            yield box
        finally:
            flush_all()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
            sink.seek(0)
            box.append(sink.read().decode("utf-8", "replace"))


def _diagnosis(text: str) -> str:
    """The core's own words about a damaged file, without colour codes, on one line."""
    lines = [re.sub(r"\x1b\[[0-9;]*m", "", x).strip() for x in text.splitlines()]
    useful = [x for x in lines if "corrupt" in x.lower()] or [x for x in lines if "unable to read" in x.lower()]
    return " ".join(useful[:1])[:300]


@dataclasses.dataclass(frozen=True)
class B3DTrial:
    """One trial of a B3D file.

    Attributes:
        name: the trial's name in the file (e.g. ``walking1_segment_0``).
        time: (T,) s from the trial's first frame.
        coordinate_names: (C,) the model's coordinates, the columns of ``q``.
        q: (T, C) coordinates of the last processing pass (rad / m).
        qd, qdd: (T, C) that pass's own velocities and accelerations (nimblephysics' differences).
        com_acc: (T, 3) that pass's centre-of-mass acceleration on nimblephysics' own body (m/s^2).
        plate_force, plate_cop, plate_torque: (T, P, 3) each force plate's raw force (N), centre
            of pressure (m) and free moment at it (N m), ground frame.
        linear_residual, angular_residual: (T,) nimblephysics' root residual norms of that pass
            (N, N m).
        pass_type: the pass's kind (``KINEMATICS``, ``DYNAMICS``, ``LOW_PASS_FILTER``).
    """

    name: str
    time: np.ndarray
    coordinate_names: tuple[str, ...]
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    com_acc: np.ndarray
    plate_force: np.ndarray
    plate_cop: np.ndarray
    plate_torque: np.ndarray
    linear_residual: np.ndarray
    angular_residual: np.ndarray
    pass_type: str

    @property
    def fps(self) -> float:
        return 1.0 / float(self.time[1] - self.time[0]) if self.time.size > 1 else float("nan")


@dataclasses.dataclass(frozen=True)
class B3DSubject:
    """A B3D file read by :func:`read_b3d`: ``mass_kg``, ``height_m``, the scaled model's
    ``osim_text``, its ``trials``, and the file."""

    path: Path
    mass_kg: float
    height_m: float
    osim_text: str
    trials: tuple[B3DTrial, ...]


def read_b3d(path: str | Path) -> B3DSubject:
    """Read every trial of an AddBiomechanics ``.b3d`` file (module docstring).

    Raises:
        InputError: nimblephysics missing, not a file, a file that is truncated or not a B3D
            (nimblephysics' own diagnosis in the message), a trial without frames.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError("no such B3D file" if not p.exists() else "the B3D path is not a file", p)
    bio = _biomechanics()
    with _captured_output() as out:
        try:
            s = bio.SubjectOnDisk(str(p.resolve()))
            n_trials = int(s.getNumTrials())
            last_pass = int(s.getNumProcessingPasses()) - 1  # the model the last pass's coordinates are of
            osim_text = str(s.getOpensimFileText(last_pass))
            with tempfile.TemporaryDirectory() as geometry:  # no meshes wanted: only the names
                skel = s.readSkel(last_pass, geometry + os.sep)
            names = tuple(skel.getDofByIndex(i).getName() for i in range(skel.getNumDofs()))
            trials = []
            for t in range(n_trials):
                length = int(s.getTrialLength(t))
                passes = int(s.getTrialNumProcessingPasses(t))
                if length < 2 or passes < 1:
                    raise InputError(f"trial {s.getTrialName(t)!r} has {length} frames and {passes} processing passes", p)
                last = passes - 1
                frames = s.readFrames(t, 0, length, True, True)
                if len(frames) != length:
                    raise RuntimeError(f"read {len(frames)} of {length} frames")
                dt = float(s.getTrialTimestep(t))
                pp = [f.processingPasses[last] for f in frames]
                n_plates = int(s.getNumForcePlates(t))

                def plates(attr):
                    return np.array([[np.asarray(x, float) for x in getattr(f, attr)] for f in frames]).reshape(
                        length, n_plates, 3)

                trials.append(B3DTrial(
                    name=str(s.getTrialName(t)), time=np.arange(length) * dt, coordinate_names=names,
                    q=np.array([np.asarray(x.pos, float) for x in pp]),
                    qd=np.array([np.asarray(x.vel, float) for x in pp]),
                    qdd=np.array([np.asarray(x.acc, float) for x in pp]),
                    com_acc=np.array([np.asarray(x.comAcc, float).ravel() for x in pp]),
                    plate_force=plates("rawForcePlateForces"), plate_cop=plates("rawForcePlateCenterOfPressures"),
                    plate_torque=plates("rawForcePlateTorques"),
                    linear_residual=np.asarray(s.getTrialLinearResidualNorms(t, last), float),
                    angular_residual=np.asarray(s.getTrialAngularResidualNorms(t, last), float),
                    pass_type=str(s.getProcessingPassType(last)).split(".")[-1],
                ))
            mass, height = float(s.getMassKg()), float(s.getHeightM())
        except InputError:
            raise
        except (RuntimeError, MemoryError, ValueError, IndexError, TypeError) as exc:
            damaged = exc
        else:
            damaged = None
    if damaged is not None:
        why = _diagnosis(out[0] if out else "") or f"{type(damaged).__name__}: {damaged}"
        raise InputError(f"not a readable B3D file (truncated or damaged): {why}", p)
    for tr in trials:
        if tr.q.shape != (tr.time.size, len(names)) or not np.isfinite(tr.q).all():
            raise InputError(f"trial {tr.name!r}: coordinates of shape {tr.q.shape} are not finite (T, {len(names)})", p)
    if not trials:
        raise InputError("the B3D file holds no trials", p)
    return B3DSubject(path=p, mass_kg=mass, height_m=height, osim_text=osim_text, trials=tuple(trials))


_MARKER = ".ddid_import_b3d"
"""The file that marks a folder of :func:`write_opensim_folder` (which may write into it again)."""


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "trial"


def write_opensim_folder(
    subject: B3DSubject,
    root: str | Path,
    dataset: str = "AddBiomechanics",
    subject_name: str | None = None,
) -> Path:
    """The subject as the files ``ddid import`` reads (module docstring), under
    ``root/DATASET/SUBJECT/``, with ``root/trials.csv``; returns ``root``. Trials are named
    ``DATASET/SUBJECT/<trial>``; the category is guessed from the trial's name
    (:func:`ddid_jax.io.importer.category_from_name`; ``walking1`` is a walk)."""
    from ddid_jax.io.importer import category_from_name
    from ddid_jax.io.tables import write_table

    root = Path(root)
    if root.exists() and any(root.iterdir()) and not (root / _MARKER).is_file():
        raise InputError("is not empty: the B3D's OpenSim files go into an empty folder (or one an earlier "
                         "import-b3d wrote), so that nothing of yours is overwritten", root)
    root.mkdir(parents=True, exist_ok=True)
    (root / _MARKER).write_text("written by ddid import-b3d\n", encoding="utf-8")
    subj = _safe(subject_name or subject.path.stem)
    folder = root / _safe(dataset) / subj
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "model.osim").write_text(subject.osim_text, encoding="utf-8")
    rows = []
    for tr in subject.trials:
        stem = _safe(tr.name)
        write_table(folder / f"{stem}_ik.mot", time=tr.time, columns=list(tr.coordinate_names), data=tr.q,
                    in_degrees=False, name=f"{stem} coordinates (AddBiomechanics {tr.pass_type} pass)")
        cols, data = [], []
        for k in range(tr.plate_force.shape[1]):
            for what, arr in (("ground_force_v", tr.plate_force), ("ground_force_p", tr.plate_cop),
                              ("ground_torque_", tr.plate_torque)):
                cols += [f"{k + 1}_{what}{a}" for a in "xyz"]
                data.append(arr[:, k])
        grf = ""
        if cols:
            write_table(folder / f"{stem}_grf.mot", time=tr.time, columns=cols, data=np.concatenate(data, axis=1),
                        name=f"{stem} force plates")
            grf = f"{stem}_grf.mot"
        rows.append({"trial": f"{_safe(dataset)}/{subj}/{stem}", "category": category_from_name(tr.name),
                     "model": "model.osim", "kinematics": f"{stem}_ik.mot", "grf": grf, "external_loads": "",
                     "reference_id": "", "mass_kg": f"{subject.mass_kg:.6g}", "height_m": f"{subject.height_m:.6g}"})
    with open(root / "trials.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return root
