"""The public API: a trial in, contact and joint torques out, scored against the plates.

::

    import ddid_jax

    trial = ddid_jax.load_trial("subject.osim", "walk_ik.mot", "walk_grf.mot", mass_kg=72.6)
    prior = ddid_jax.build_prior(ddid_jax.synthetic_database("walks.h5", ["walk"]))
    estimate = ddid_jax.solve(trial, prior, method="ddid")   # or "ko-badler" (no prior), ...
    print(ddid_jax.score(estimate, trial))
    ddid_jax.plot_forces(estimate, trial, "forces.png")
    icy = ddid_jax.edit_motion(trial, prior, friction=0.2)
    ddid_jax.render_clip(icy.estimate, icy.trial, "icy.mp4")

Every function here is a thin layer over the machinery the command line uses, so that a trial
loaded here and one imported by ``ddid import`` are the same numbers, and a solve here and one of
``ddid evaluate`` are the same solve:

* :func:`load_trial` reads, filters and differentiates kinematics with the importer's own
  functions (:mod:`ddid_jax.io.importer`) and, given a GRF file, time-aligns the measured
  contact exactly as ``ddid import`` does (:func:`~ddid_jax.io.importer.import_trial`). The
  :class:`Trial` wraps the importer's :class:`~ddid_jax.io.database.TrialRecord` with its body
  model, mass and height. Ground reaction forces are optional throughout: a trial without them
  can be solved (contact labels then come from the kinematics), only not scored.
* :class:`Database` is the motion database (:class:`~ddid_jax.io.database.MotionDatabase`)
  plus :meth:`Database.load_trial`, a stored trial as a :class:`Trial`.
* :func:`build_prior` computes the prior's feature rows of a preprocessed database once
  (:class:`~ddid_jax.prior.database.PriorDatabase`), leaving out the trials or subjects named;
  the rows are selected on the coordinates a trial's model shares with the database models when
  a trial is solved (:meth:`Prior.data`).
* :func:`solve` runs one entry of the protocols' method registry
  (:data:`ddid_jax.evaluation.protocols.METHODS`) through the protocols' own runner
  (:func:`~ddid_jax.evaluation.protocols.run_method`); its :class:`Estimate` is the protocols'.
* :func:`score` and :func:`ground_truth` use the protocols' one definition of the ground truth
  (:func:`ddid_jax.evaluation.protocols.ground_truth`) and the DESIGN.md metrics
  (:func:`ddid_jax.evaluation.metrics.score_trial`).
* :func:`plot_forces` draws an estimate with ``ddid estimate``'s figure
  (:func:`ddid_jax.estimate.forces_figure`); :func:`edit_motion` is ``ddid edit``'s editor
  (:func:`ddid_jax.edit.editor.edit_motion`) on a :class:`Trial`, its :class:`Edited` motion a
  :class:`Trial` and an :class:`Estimate` again; :func:`render_clip` is ``ddid render``'s
  renderer (:func:`ddid_jax.render.render_motion`) on a trial and its estimate.

Conventions: the ground frame is OpenSim's (+Y up); feet are ordered ``("r", "l")``; forces in
N, positions in m, moments and torques in N m, rotational coordinates in rad.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from jaxtyping import Bool, Float

from ddid_jax.contact import FloorEstimate
from ddid_jax.errors import InputError
from ddid_jax.evaluation.metrics import COVERAGE_LEVELS, body_weight, coverage_scores, score_trial
from ddid_jax.evaluation.protocols import (
    METHODS,
    STATUS_OK,
    Estimate,
    SolveInput,
    check_methods,
    run_method,
)
from ddid_jax.evaluation.protocols import ground_truth as _ground_truth
from ddid_jax.io.database import MotionDatabase
from ddid_jax.io.records import TrialRecord
from ddid_jax.model.build import BodyModel

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from ddid_jax.edit.editor import AddedMass, EditConfig, EditResult
    from ddid_jax.prior.database import PriorData, PriorDatabase, TrialRows

__all__ = [
    "Database",
    "Edited",
    "Estimate",
    "Prior",
    "Trial",
    "build_prior",
    "default_prior",
    "edit_motion",
    "ground_truth",
    "load_trial",
    "plot_forces",
    "render_clip",
    "score",
    "solve",
    "synthetic_database",
]

PathLike = str | os.PathLike


# ------------------------------------------------------------------------------------------------
# Trials
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True, eq=False)
class Trial:
    """One trial ready to solve: kinematics of a body model, with measured contact when known.

    Attributes:
        model: the body model whose coordinates ``q`` are.
        record: the importer's / database's record of the trial (every array as ``ddid
            import`` stores it).
        mass_kg: body mass, kg.
        height_m: standing height, m, or None when unknown (the prior then estimates it from
            the model).
        floor: for a trial without force plates, how its floor height (``cop_height``) was
            found from the feet (:func:`ddid_jax.contact.floor_height_from_kinematics`); None
            when plates give it.

    The per-frame arrays are properties of ``record``: ``time`` (T,) s, ``q``, ``qd``, ``qdd``
    (T, C) in rad / m and their rates, on :attr:`coordinate_names` (the model's order).
    """

    model: BodyModel
    record: TrialRecord
    mass_kg: float
    height_m: float | None = None
    floor: FloorEstimate | None = None

    @property
    def name(self) -> str:
        return self.record.name

    @property
    def subject(self) -> str:
        """The subject key (the name's first two parts, ``DATASET/SUBJECT``)."""
        return self.record.subject

    @property
    def coordinate_names(self) -> tuple[str, ...]:
        return tuple(self.record.coordinate_names)

    @property
    def fps(self) -> float:
        """Frame rate of ``time``, Hz."""
        return float(self.record.fps)

    @property
    def n_frames(self) -> int:
        return self.record.n_frames

    @property
    def time(self) -> Float[np.ndarray, " T"]:
        return np.asarray(self.record.time)

    @property
    def q(self) -> Float[np.ndarray, "T C"]:
        return np.asarray(self.record.q)

    @property
    def qd(self) -> Float[np.ndarray, "T C"]:
        return np.asarray(self.record.qd)

    @property
    def qdd(self) -> Float[np.ndarray, "T C"]:
        return np.asarray(self.record.qdd)

    @property
    def cop_height(self) -> Float[np.ndarray, " 2"]:
        """(2,) floor height (ground-frame y) under each foot, m: the plates' surface, else 0."""
        return np.asarray(self.record.cop_height, float)

    @property
    def has_measured_contact(self) -> bool:
        """Whether force plates measured any frame of the trial (the record's own test)."""
        return self.record.has_measured_contact

    @property
    def chi(self) -> Float[np.ndarray, "T 2 6"] | None:
        """(T, 2, 6) measured contact, time-aligned (fx, fy, fz, cop_x, cop_z, tau_y), or None
        without force plates. (:func:`ground_truth` gives it as force / COP / free moment.)"""
        if not self.has_measured_contact:
            return None
        return np.asarray(self.record.derived.get("chi_aligned", self.record.chi), float)

    @property
    def contact(self) -> Bool[np.ndarray, "T 2"] | None:
        """(T, 2) contact labels from the plates (vertical force > 20 N), or None without them."""
        if not self.has_measured_contact:
            return None
        from ddid_jax.prior.database import contact_labels

        return np.asarray(contact_labels(self.record), bool)


_OSIM_MODELS: dict[tuple[str, int, int], BodyModel] = {}

MAX_BODY_MASS_KG = 500.0
"""A body mass above this is refused: no person weighs it (grams typed for kilograms?)."""

MIN_MODEL_MASS_KG = 1.0
"""A model whose segments weigh less than this in all has no usable mass (an unscaled or
kinematics-only model): :func:`load_trial` refuses it, whatever ``mass_kg`` says."""


def _file(path: PathLike, role: str) -> Path:
    if not isinstance(path, (str, os.PathLike)):
        raise InputError(f"the {role} file must be a path, got {type(path).__name__}")
    p = Path(path)
    if not p.is_file():
        raise InputError(f"no such {role} file" if not p.exists() else f"the {role} file is not a file", p)
    return p


def _body_model(model: PathLike | BodyModel) -> tuple[BodyModel, Path | None]:
    """The model and its .osim path (None for a built model). One model object per file and
    version in the process: jitted solves key on the model, so a file is never compiled twice."""
    if isinstance(model, BodyModel):
        return model, None
    if not isinstance(model, (str, os.PathLike)):
        raise InputError(f"model must be a path to an OpenSim .osim file or a BodyModel, got {type(model).__name__}")
    path = _file(model, "model")
    if path.suffix.lower() != ".osim":
        raise InputError("is not an OpenSim model (.osim) file", path)
    from ddid_jax.model.osim import load_osim

    st = path.stat()
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size)
    if key not in _OSIM_MODELS:
        _OSIM_MODELS[key] = load_osim(path)
    return _OSIM_MODELS[key], path


def _positive(value: float | None, what: str) -> float | None:
    if value is None:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be a number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise InputError(f"{what} must be finite and > 0, got {value!r}")
    return v


def load_trial(
    model: PathLike | BodyModel,
    kinematics: PathLike,
    grf: PathLike | None = None,
    *,
    external_loads: PathLike | None = None,
    mass_kg: float | None = None,
    height_m: float | None = None,
    name: str | None = None,
    category: str | None = None,
    fps: float | None = 100.0,
    cutoff_hz: float | None | Literal["auto"] = "auto",
    derivatives: Literal["spline", "paper"] = "spline",
    floor_height_m: float | None = None,
) -> Trial:
    """A trial from files, processed exactly as ``ddid import`` processes it.

    Host code (file reading, filtering and splines in NumPy / SciPy).

    Args:
        model: an OpenSim ``.osim`` file, or a built :class:`~ddid_jax.model.build.BodyModel`
            (e.g. ``ddid_jax.skeleton44(height_m=1.75, mass_kg=70.0)``).
        kinematics: a ``.mot``/``.sto`` of the model's coordinates (its header says
            ``inDegrees=yes|no``); coupled coordinates are ignored, a few model coordinates it
            lacks are held at their defaults, a column the model lacks is an error.
        grf: optional ground reaction forces (a GRF ``.mot``, per foot or per plate). Without it
            the trial has no measured contact (``contact``, ``chi`` are None; it can be solved,
            not scored).
        external_loads: optional OpenSim ExternalLoads ``.xml`` saying which foot each force
            group loads (else each loaded bout of a plate goes to the nearest foot).
        mass_kg: body mass, kg (default: the model's mass).
        height_m: standing height, m (default unknown).
        name: the trial's name (default: the kinematics file's stem); ``DATASET/SUBJECT/TRIAL``
            like a database trial, or any name without white space.
        category: motion category (walk, run, sprint, jump, hop, ...; default guessed from
            ``name``): it picks the low-pass cutoff (6 Hz walking, 10 Hz running and jumps,
            12 Hz sprint).
        fps: rate the kinematics are resampled to, Hz (None: the file's own time base).
        cutoff_hz: low-pass cutoff of the coordinates, Hz; ``"auto"`` the category's default,
            None no filter.
        derivatives: ``"spline"`` (one interpolating quintic spline, OpenSim's ID tool) or
            ``"paper"`` (the paper's backward / central differences).
        floor_height_m: without ``grf``, the floor's height (ground-frame y), m, when known;
            default found from where the feet rest in contact
            (:func:`ddid_jax.contact.floor_height_from_kinematics`; :attr:`Trial.floor` says
            how). With ``grf`` the plates' surface is the floor.

    Returns:
        The :class:`Trial`: ``q``, ``qd``, ``qdd`` (T, C) filtered and sampled at ``fps``; with
        ``grf``, the measured contact per foot resampled to that time base.

    Raises:
        InputError: a missing file, a column the model lacks, an unreadable table, a bad mass.
    """
    from ddid_jax.io import importer

    body, model_path = _body_model(model)
    kin = _file(kinematics, "kinematics")
    grf_path = None if grf is None else _file(grf, "GRF")
    loads_path = None if external_loads is None else _file(external_loads, "ExternalLoads")
    if grf_path is not None and floor_height_m is not None:
        raise InputError("floor_height_m goes with a trial without force plates (the plates' surface is the floor)")
    if grf_path is None and loads_path is not None:
        raise InputError("external_loads goes with a GRF file: pass grf= as well", loads_path)
    mass = _positive(mass_kg, "mass_kg")
    if mass is not None and mass > MAX_BODY_MASS_KG:
        raise InputError(f"mass_kg must be a person's mass in kg (at most {MAX_BODY_MASS_KG:g}), got {mass:g}")
    height = _positive(height_m, "height_m")
    if not float(body.mass) >= MIN_MODEL_MASS_KG:
        raise InputError(
            f"the model's segments carry no mass ({float(body.mass):.3g} kg in all): inverse dynamics needs a model with "
            "segment masses and inertias (e.g. a generic OpenSim model scaled to the subject)",
            model_path,
        )
    trial_name = str(name) if name is not None else kin.stem
    if not trial_name.strip() or any(c.isspace() for c in trial_name):
        raise InputError(f"trial name {trial_name!r} must be non-empty without white space")
    cat = category if category is not None else importer.category_from_name(trial_name)
    options = importer.ImportOptions(fps=fps, cutoff_hz=cutoff_hz, derivatives=derivatives)
    if grf_path is not None:
        files = importer.TrialFiles(
            name=trial_name, folder=kin.parent, category=cat, model=model_path or Path(body.name),
            kinematics=kin, grf=grf_path, external_loads=loads_path, mass_kg=mass, height_m=height,
        )
        record, _ = importer.import_trial(files, body, options)
        floor = None
    else:
        record = importer.kinematics_record(
            body, kin, trial_name, cat, options, str(model_path) if model_path else None, floor_height_m=floor_height_m
        )
        floor = FloorEstimate.from_attrs(record.attrs)
    return Trial(
        model=body, record=record, mass_kg=mass if mass is not None else float(body.mass), height_m=height, floor=floor
    )


# ------------------------------------------------------------------------------------------------
# Databases and priors
# ------------------------------------------------------------------------------------------------
class Database(MotionDatabase):
    """A motion database opened for reading (:class:`~ddid_jax.io.database.MotionDatabase`:
    ``trial_names()``, ``trial(name)`` records, ``summary_lines()``, ...), plus
    :meth:`load_trial`. Use it as a context manager, or :meth:`close` it."""

    def __init__(self, path: PathLike):
        super().__init__(path)
        self._models: dict[str, BodyModel] = {}

    def __repr__(self) -> str:
        return f"Database({str(self.path)!r})"

    def model(self, subject: str) -> BodyModel:
        """The body model of ``subject`` (``DATASET/SUBJECT``), built once per database."""
        if subject not in self._models:
            self._models[subject] = self.subject(subject).body_model()
        return self._models[subject]

    def load_trial(self, name: str) -> Trial:
        """The stored trial ``DATASET/SUBJECT/TRIAL`` with its subject's model, mass and height."""
        record = self.trial(name)
        subject = self.subject(record.subject)
        return Trial(
            model=self.model(record.subject), record=record, mass_kg=float(subject.mass_kg), height_m=subject.height_m,
            floor=FloorEstimate.from_attrs(record.attrs),
        )


@dataclasses.dataclass(frozen=True, eq=False)
class Prior:
    """The prior's feature rows of a database, less the excluded trials and subjects.

    Attributes:
        features: per-trial feature rows of the whole database
            (:class:`~ddid_jax.prior.database.PriorDatabase`).
        exclude: trial names and subject keys whose rows the prior does not use.
        source: the database file.
    """

    features: PriorDatabase = dataclasses.field(repr=False)
    exclude: tuple[str, ...]
    source: Path
    _selected: dict[int, tuple[BodyModel, PriorData]] = dataclasses.field(default_factory=dict, init=False, repr=False)

    def keeps(self, rows: TrialRows) -> bool:
        """Whether the prior uses the rows of a database trial (a ``TrialRows``)."""
        return rows.name not in self.exclude and rows.subject not in self.exclude

    def data(self, model: BodyModel) -> PriorData:
        """The :class:`~ddid_jax.prior.database.PriorData` for a trial of ``model``: the kept
        rows on the coordinates ``model`` shares with the database models (cached per model)."""
        hit = self._selected.get(id(model))
        if hit is None or hit[0] is not model:
            from ddid_jax.prior.features import shared_layout

            layout = shared_layout(list(self.features.models.values()) + [model])
            hit = (model, self.features.select(layout, keep=self.keeps))
            self._selected[id(model)] = hit
        return hit[1]


def _database_path(db: Database | MotionDatabase | PathLike) -> Path:
    if isinstance(db, MotionDatabase):
        return db.path
    if isinstance(db, (str, os.PathLike)):
        return Path(db)
    raise InputError(f"db must be a Database or the path of a motion database, got {type(db).__name__}")


def build_prior(
    db: Database | MotionDatabase | PathLike,
    exclude: str | Sequence[str] | None = None,
) -> Prior:
    """The prior data for :func:`solve`, from a preprocessed motion database.

    Host code (NumPy, HDF5): the feature rows are computed once; the prior's local PCA / GMM of
    each frame is computed on device inside :func:`solve`.

    Args:
        db: a :class:`Database` or the path of one, preprocessed (``ddid preprocess``; the
            database :func:`synthetic_database` writes is).
        exclude: a trial name ``DATASET/SUBJECT/TRIAL``, a subject ``DATASET/SUBJECT``, or a
            list of them: their frames are left out of the prior (to solve a trial of the
            database without its own data: leave-trial-out / leave-subject-out).

    Raises:
        InputError: the database cannot be read or is not preprocessed, an excluded name is
            neither a trial nor a subject of it, or nothing is left after the exclusions.
    """
    from ddid_jax.prior.database import PriorDatabase

    path = _database_path(db)
    names = [exclude] if isinstance(exclude, str) else list(exclude or [])
    with MotionDatabase(path) as mdb:
        trials, subjects = mdb.trial_names(), mdb.subject_keys()
    for n in names:
        if not isinstance(n, str) or (n not in trials and n not in subjects):
            raise InputError(
                f"exclude {n!r} is neither a trial (DATASET/SUBJECT/TRIAL) nor a subject (DATASET/SUBJECT) of the database",
                path,
            )
    ex = tuple(dict.fromkeys(names))
    if all(t in ex or t.rsplit("/", 1)[0] in ex for t in trials):
        raise InputError(f"excluding {', '.join(ex)} leaves no trial for the prior", path)
    return Prior(features=PriorDatabase.from_database(path), exclude=ex, source=path.resolve())


def synthetic_database(
    path: PathLike | None = None,
    motions: Sequence[str] | None = None,
    *,
    duration_s: float | None = None,
) -> Path:
    """Writes the package's embedded library of physically valid synthetic motions as a
    preprocessed motion database (4 subjects of the 44-DOF body; walks at two speeds, turns,
    runs, jumps, hops), ready for :func:`build_prior` and :class:`Database`.

    Host code (HDF5).

    Args:
        path: the ``.h5`` file to write (replaced atomically when it exists); default a new
            file in a new temporary folder.
        motions: library trial names (``SyntheticValid/s1/walk_slow``) or categories
            (``walk``, ``run``, ``jump``, ``hop``) to keep; default all.
        duration_s: keep only the first seconds of every motion.

    Returns:
        ``path``.
    """
    from ddid_jax.synth import write_valid_database

    if path is None:
        import tempfile

        path = Path(tempfile.mkdtemp(prefix="ddid_jax_")) / "synthetic_motions.h5"
    p = Path(path)
    if p.is_dir() or not p.parent.is_dir():
        raise InputError("cannot write a database here (a folder, or its folder does not exist)", p)
    write_valid_database(p, None if motions is None else list(motions), duration_s=duration_s)
    return p


def _prior_cache_dir() -> Path:
    """Where :func:`default_prior` keeps its database: ``DDID_JAX_DATA`` if set, else
    ``~/.cache/ddid_jax/priors`` (a temporary folder when the home folder is not writable)."""
    env = os.environ.get("DDID_JAX_DATA")
    folder = Path(env) if env else Path.home() / ".cache" / "ddid_jax" / "priors"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        return folder
    except OSError:
        import tempfile

        return Path(tempfile.gettempdir()) / "ddid_jax_priors"


_DEFAULT_PRIOR: dict[str, Prior] = {}


def default_prior() -> Prior:
    """The prior of the package's embedded library of physically valid synthetic motions
    (4 subjects of the 44-DOF body; walks at two speeds, turns, runs, jumps, hops): the default
    of ``ddid estimate`` for a user who brings no database.

    The library is written once as a preprocessed database (:func:`synthetic_database`, about
    10 s) into ``~/.cache/ddid_jax/priors`` (``DDID_JAX_DATA`` overrides), keyed by the library's
    content and the package version, and reused by every later process; within a process the
    :class:`Prior` itself is reused.

    On real motion of another body and marker set the synthetic motions are far from the query
    (median standardised distances 5-9 on the development walks), and the solver weights the
    prior down accordingly (:func:`ddid_jax.solver.solve.reach_weights`); a database of
    measured motion like the user's (:func:`build_prior`) is the more accurate prior.

    Host code (HDF5 and NumPy).
    """
    import hashlib

    import ddid_jax
    from ddid_jax.synth.library import EMBEDDED_PATH

    lib = Path(EMBEDDED_PATH)
    digest = hashlib.sha256(lib.read_bytes()).hexdigest()[:16]
    key = f"synthetic_{ddid_jax.__version__}_{digest}"
    if key not in _DEFAULT_PRIOR:
        path = _prior_cache_dir() / f"{key}.h5"
        if not path.is_file():
            synthetic_database(path)  # atomic: an interrupted write leaves no file behind
        _DEFAULT_PRIOR[key] = build_prior(path)
    return _DEFAULT_PRIOR[key]


# ------------------------------------------------------------------------------------------------
# Solving and scoring
# ------------------------------------------------------------------------------------------------
def solve(
    trial: Trial,
    prior: Prior | None = None,
    method: str = "ddid",
    *,
    contact: Bool[np.ndarray, "T 2"] | None = None,
) -> Estimate:
    """Contact per foot and joint torques of ``trial`` from its kinematics.

    Host code that runs the jitted solvers: compiled once per model topology and clip length
    (with :func:`ddid_jax.configure`'s cache, once per machine), then each solve runs compiled
    programs.

    Args:
        trial: from :func:`load_trial` or :meth:`Database.load_trial`.
        prior: from :func:`build_prior`; needed by ``ddid`` (the paper's method),
            ``physics-only``, ``prior-only`` and ``global-pca``; ``ko-badler`` (single-frame
            inverse dynamics with the Ko & Badler split) and ``spacetime`` (spacetime
            optimisation) use none and ignore it.
        method: one of :data:`ddid_jax.evaluation.protocols.METHODS`.
        contact: (T, 2) bool contact labels to use. Default: the trial's plate labels
            (vertical force > 20 N) when it has force plates, else labels inferred from the
            kinematics alone (:func:`ddid_jax.contact.labels_from_kinematics`).

    Returns:
        The :class:`Estimate`: ``force`` (T, 2, 3) N, ``cop`` (T, 2, 3) m, ``free_moment``
        (T, 2) N m per foot (right, left), ``torques`` (T, na) on ``coordinate_names``,
        ``root_residual`` (T, nr), ``failed_frames`` / ``status`` per frame, ``timings``.
        The data-driven methods also give posterior standard deviations of each: ``force_std``,
        ``cop_std``, ``free_moment_std``, ``torque_std`` (the Laplace approximation at the MAP,
        calibrated on the dev data: :mod:`ddid_jax.solver.uncertainty`); None for the others.
        The first solve of a model compiles (tens of seconds on a CPU).

    Raises:
        InputError: an unknown method, a method that needs a prior called without one, labels
            of the wrong shape, or input the method cannot solve (e.g. a contact state the
            prior has no example of).
    """
    if not isinstance(trial, Trial):
        raise InputError(f"trial must be a ddid_jax.Trial (from load_trial or Database.load_trial), got {type(trial).__name__}")
    if not isinstance(method, str):
        raise InputError(f"method must be a name, one of {', '.join(METHODS)}; got {method!r}")
    spec = METHODS[check_methods([method])[0]]
    data = None
    if spec.needs_prior:
        if prior is None:
            raise InputError(
                f"method {spec.name!r} needs a prior: pass prior=ddid_jax.build_prior(db) "
                f"(the methods without one: {', '.join(m for m, s in METHODS.items() if not s.needs_prior)})"
            )
        if not isinstance(prior, Prior):
            raise InputError(f"prior must be a ddid_jax.Prior (from build_prior), got {type(prior).__name__}")
        data = prior.data(trial.model)
    if contact is None:
        contact = trial.contact
    if contact is None:
        from ddid_jax.contact import labels_from_kinematics

        contact = labels_from_kinematics(trial.model, trial.q, trial.qd, trial.fps)
    labels = np.asarray(contact)
    if labels.shape != (trial.n_frames, 2) or labels.dtype != bool:
        raise InputError(f"contact labels must be a ({trial.n_frames}, 2) bool array, got {labels.dtype} {labels.shape}")
    x = SolveInput(
        name=trial.name, model=trial.model, q=trial.q, qd=trial.qd, qdd=trial.qdd, fps=trial.fps,
        contact=labels, cop_height=trial.cop_height, mass_kg=float(trial.mass_kg), height_m=trial.height_m,
        prior=data,
    )
    return run_method(spec, x)


def _require_measured(trial: Trial) -> None:
    if not isinstance(trial, Trial):
        raise InputError(f"trial must be a ddid_jax.Trial, got {type(trial).__name__}")
    if not trial.has_measured_contact:
        raise InputError(
            f"trial {trial.name!r} has no measured contact to score against (load it with its GRF file: load_trial(..., grf=...))"
        )


def ground_truth(trial: Trial) -> Estimate:
    """What :func:`score` compares with, as an :class:`Estimate` (``method="ground-truth"``).

    Contact: the measured force plates, time-aligned to the kinematics. Torques: inverse
    dynamics with the reconciled contact for a preprocessed database trial, else with the
    measured contact (:func:`ddid_jax.evaluation.protocols.ground_truth`). ``root_residual``:
    the root rows of Eq. 3 with the measured contact. ``status`` is ``"not measured"`` on the
    frames that scores leave out (a foot off the plates, outside the GRF recording).

    Host code (NumPy and MuJoCo's C inverse dynamics).

    Args:
        trial: a trial with force plates (:func:`load_trial` with ``grf``, or a database trial).

    Returns:
        The :class:`Estimate` of the plates: force (T, 2, 3) N, COP (T, 2, 3) m, free moment
        (T, 2) N m, torques (T, na) N m.

    Raises:
        InputError: the trial has no measured contact.
    """
    from ddid_jax.dynamics import host
    from ddid_jax.dynamics.wrench import chi_to_wrench

    _require_measured(trial)
    truth = _ground_truth(trial.record, trial.model)
    w = chi_to_wrench(truth.chi, trial.cop_height, xp=np)
    gen = host.generalized_forces(trial.model, trial.q, trial.qd, trial.qdd, w.force, w.cop, w.free_moment)
    status = np.where(truth.mask.all(axis=1), STATUS_OK, "not measured").astype(object)
    return Estimate(
        chi=truth.chi,
        tau=truth.tau,
        root_residual=np.asarray(gen)[:, list(trial.model.root_index)],
        stats={"tau_source": truth.tau_source},
        method="ground-truth",
        coordinate_names=tuple(trial.model.coordinate_names[i] for i in trial.model.actuated_index),
        cop_height=trial.cop_height,
        status=status,
    )


def score(estimate: Estimate, trial: Trial) -> dict[str, Any]:
    """The DESIGN.md metrics of ``estimate`` against the trial's measured plates.

    Host code (NumPy).

    Args:
        estimate: the :class:`Estimate` of ``trial`` (from :func:`solve`).
        trial: the trial it estimates, with force plates.

    Returns:
        ``{metric: float}`` with ``grf_err_n_per_kg``, ``vgrf_rmse_pct_bw``, ``cop_err_cm``,
        ``free_moment_rmse_n_m_per_kg``, ``tau_rmse_n_m_per_kg``, ``tau_hka_rmse_n_m_per_kg``,
        ``root_residual_pct_bw``, ``friction_violation_frac``, ``seconds_per_frame`` (NaN where
        no frame qualifies), plus ``root_residual_support_pct_bw``, ``tau_rmse_per_joint``
        ``{coordinate: N m/kg}``, ``frames``, ``scored_frames``, ``scored_foot_frames`` and
        ``compile_s`` (:func:`ddid_jax.evaluation.metrics.score_trial`); for an estimate with
        posterior bands (``ddid``) also ``coverage_68`` and ``coverage_95``, the fraction of
        measured values inside its 68 % and 95 % intervals per kind
        (:func:`ddid_jax.evaluation.metrics.band_coverage`). Scored foot-frames: measured by a
        plate; the torque ground truth is that of :func:`ground_truth`.

    Raises:
        InputError: the trial has no measured contact, or the estimate is of another clip or
            model (frames or coordinates differ).
    """
    _require_measured(trial)
    if not isinstance(estimate, Estimate):
        raise InputError(f"estimate must be a ddid_jax.Estimate (from solve), got {type(estimate).__name__}")
    names = tuple(trial.model.coordinate_names[i] for i in trial.model.actuated_index)
    if estimate.n_frames != trial.n_frames:
        raise InputError(f"the estimate has {estimate.n_frames} frames, trial {trial.name!r} has {trial.n_frames}")
    if estimate.coordinate_names and tuple(estimate.coordinate_names) != names:
        raise InputError(f"the estimate's torques are not on the actuated coordinates of trial {trial.name!r}'s model")
    truth = _ground_truth(trial.record, trial.model)
    out = score_trial(
        estimate.chi, estimate.tau, truth.chi, truth.tau, truth.mask, trial.mass_kg, trial.model,
        estimate.root_residual, float(estimate.timings.get("solve_s", math.nan)),
        compile_seconds=estimate.timings.get("compile_s"),
    )
    if estimate.chi_std is not None:
        scores = coverage_scores(estimate.chi, estimate.chi_std, truth.chi, truth.mask, None,
                                 body_weight(trial.mass_kg, trial.model.gravity),
                                 tau_est=estimate.tau, tau_std=estimate.tau_std, tau_gt=truth.tau)
        out.update({k: scores[k] for k in COVERAGE_LEVELS})
    return out


# ------------------------------------------------------------------------------------------------
# Plots, edits and clips
# ------------------------------------------------------------------------------------------------
def _require_estimate_of(estimate: Estimate, trial: Trial) -> None:
    if not isinstance(trial, Trial):
        raise InputError(f"trial must be a ddid_jax.Trial, got {type(trial).__name__}")
    if not isinstance(estimate, Estimate):
        raise InputError(f"estimate must be a ddid_jax.Estimate (from solve or edit_motion), got {type(estimate).__name__}")
    if estimate.n_frames != trial.n_frames:
        raise InputError(f"the estimate has {estimate.n_frames} frames, trial {trial.name!r} has {trial.n_frames}")


def plot_forces(estimate: Estimate, trial: Trial, path: PathLike | None = None) -> Figure:
    """A figure of an estimate: per foot the vertical and horizontal force (N/kg) with the
    posterior's 95 % interval shaded, the COP path on the foot's outline, and the hip, knee and
    ankle flexion torques (N m/kg); the force plates in black when the trial has them
    (:func:`ddid_jax.estimate.forces_figure`; host code, matplotlib without pyplot).

    Args:
        estimate: from :func:`solve` (or :attr:`Edited.estimate`).
        trial: the trial it estimates (or :attr:`Edited.trial`).
        path: also write the figure there (``.png``, ``.pdf``, ``.svg``: matplotlib's formats).

    Returns:
        The matplotlib ``Figure`` (``fig.savefig(...)``; in a notebook, display ``fig``).

    Raises:
        InputError: an estimate of another clip.
    """
    from ddid_jax.estimate import forces_figure

    _require_estimate_of(estimate, trial)
    fig = forces_figure(trial, estimate, measured=trial if trial.has_measured_contact else None,
                        title=f"{trial.name}: {estimate.method}" + ("; black: force plates" if trial.has_measured_contact else ""))
    if path is not None:
        fig.savefig(Path(path), dpi=90)
    return fig


@dataclasses.dataclass(frozen=True, eq=False)
class Edited:
    """An edited motion (:func:`edit_motion`).

    Attributes:
        trial: the edited motion as a :class:`Trial` of the edited body (gravity and added
            masses in ``trial.model``; no force plates): ``q`` (T, C) the edited coordinates,
            ``qd``, ``qdd`` their central differences, the time base of the input.
        estimate: its contact per foot and joint torques under the edited physics, the package's
            :class:`Estimate` (``force``, ``cop``, ``free_moment``, ``torques``, ``root_residual``).
        input_estimate: the input motion's data-driven solution under the edited physics (the
            editor's start: what the unchanged motion would need; its ``root_residual`` is not
            computed, NaN: ``validity()["input"]`` has the input's, from the host dynamics).
        result: the editor's own :class:`~ddid_jax.edit.editor.EditResult` (point forces,
            contact schedule, planted feet, per-window stats, timings).
    """

    trial: Trial
    estimate: Estimate
    input_estimate: Estimate
    result: EditResult = dataclasses.field(repr=False)

    def validity(self) -> dict[str, Any]:
        """The validity numbers of the input and the output, measured outside the editor by
        the host MuJoCo inverse dynamics under the edited physics (``ddid edit --json``:
        :func:`ddid_jax.edit.run.edit_summary`): ``{"input": {...}, "output": {...}, ...}`` with
        ``root_residual_force_pct_bw_max``, ``peak_friction_ratio`` (per foot), ``joint_change_deg_rms``
        (deg), ``slip_mm_per_frame``, ``mean_vertical_grf_n``, ... (:func:`ddid_jax.edit.validity.motion_validity`).
        """
        from ddid_jax.edit.run import edit_summary

        return edit_summary(self.result, self.trial.name)


def edit_motion(
    trial: Trial,
    prior: Prior,
    *,
    friction: float | None = None,
    gravity: Sequence[float] | None = None,
    added_mass: dict[str, float] | Sequence[AddedMass] | None = None,
    config: EditConfig | None = None,
    on_stage: Any = None,
) -> Edited:
    """The motion closest to ``trial``'s that is physically valid under changed friction,
    gravity or body mass (the paper's Section 6.1, Eq. 23; :func:`ddid_jax.edit.editor.edit_motion`,
    the solver of ``ddid edit``), by gradients through the JAX dynamics.

    The contact schedule is kept: the plates' labels where they measured a foot, the
    kinematics' elsewhere (:func:`ddid_jax.edit.run.edit_contact`); the planted feet stay where
    the input rests them (:func:`ddid_jax.edit.run.resting_floor`); a treadmill's belt velocity
    is estimated from the kinematics.

    Host code that drives the jitted editor: each outer iteration runs compiled JAX (compiled
    once per model and clip length; with :func:`ddid_jax.configure`'s cache, once per machine).

    Args:
        trial: the motion to edit (:func:`load_trial`, :meth:`Database.load_trial`).
        prior: the prior the edit's start and its joint term learn from (:func:`build_prior`).
        friction: the friction coefficient of the edited floor (default the acquisition's,
            :data:`ddid_jax.contact.DEFAULT_MU`).
        gravity: (3,) the edited gravity vector, m/s^2, ground frame (+Y up), e.g.
            ``(0, -1.62, 0)`` for the Moon (default the model's).
        added_mass: rigid loads, ``{body: kg}`` (point masses at each body's origin) or
            :class:`~ddid_jax.edit.editor.AddedMass` entries (offset, inertia).
        config: the editor's weights and iterations (:class:`~ddid_jax.edit.editor.EditConfig`).
        on_stage: called with a short text as each step starts (progress).

    Returns:
        The :class:`Edited` motion: ``.trial``, ``.estimate`` (both accepted by
        :func:`plot_forces` and :func:`render_clip`), ``.validity()``.

    Raises:
        InputError: a malformed edit (non-positive friction, zero gravity, an unknown body, a
            negative mass), no prior, or a contact schedule without support where the motion is
            not ballistic.

    Example::

        icy = ddid_jax.edit_motion(trial, prior, friction=0.2)
        print(icy.validity()["output"]["joint_change_deg_rms"])
    """
    from ddid_jax.contact import DEFAULT_MU
    from ddid_jax.edit import editor as ed
    from ddid_jax.edit.run import edit_accelerations, edit_contact, edit_estimate, edit_loaded
    from ddid_jax.kinematics import finite_differences

    if not isinstance(trial, Trial):
        raise InputError(f"trial must be a ddid_jax.Trial (from load_trial or Database.load_trial), got {type(trial).__name__}")
    if not isinstance(prior, Prior):
        raise InputError(f"prior must be a ddid_jax.Prior (from build_prior): the edit's start and joint term learn from it, "
                         f"got {type(prior).__name__}")
    if added_mass is None:
        loads: tuple = ()
    elif isinstance(added_mass, dict):
        loads = tuple(ed.AddedMass(str(body), kg) for body, kg in added_mass.items())
    elif isinstance(added_mass, (list, tuple)):
        loads = tuple(added_mass)
    else:
        raise InputError(f"added_mass must be {{body: kg}} or a sequence of AddedMass, got {type(added_mass).__name__}")
    change = ed.Edit(mu=DEFAULT_MU if friction is None else friction,
                     gravity=None if gravity is None else tuple(gravity) if isinstance(gravity, (list, tuple, np.ndarray)) else gravity,
                     added_mass=loads)
    change.check(trial.model)
    if config is not None and not isinstance(config, ed.EditConfig):
        raise InputError(f"config must be a ddid_jax.edit.editor.EditConfig, got {type(config).__name__}")
    res = edit_loaded(trial, prior, change, edit_contact(trial), config=ed.EditConfig() if config is None else config,
                      on_stage=on_stage)
    q = np.asarray(res.q, float)
    dt = float(np.mean(np.diff(res.time)))
    qd = finite_differences(q, dt)[0]
    qdd = edit_accelerations(res)
    T = q.shape[0]
    rec = trial.record
    record = TrialRecord(
        name=rec.name, subject=rec.subject, category=rec.category, time=np.asarray(res.time, float), fps=rec.fps,
        coordinate_names=tuple(rec.coordinate_names), q=q, qd=qd, qdd=qdd, chi=np.zeros((T, 2, 6)),
        cop_height=res.cop_height(), contact=np.asarray(res.contact, bool), measured=np.zeros((T, 2), bool),
        sources=dict(rec.sources), attrs={"edit": json.dumps(change.as_dict(trial.model))},
    )
    mass = float(trial.mass_kg) + sum(float(a.kg) for a in loads)
    edited = Trial(model=res.model, record=record, mass_kg=mass, height_m=trial.height_m, floor=None)
    inp = Estimate(chi=np.asarray(res.input_chi), tau=np.asarray(res.input_tau), root_residual=np.full_like(np.asarray(res.root_residual), np.nan),
                   method="edit input", coordinate_names=edit_estimate(res).coordinate_names, cop_height=res.cop_height())
    return Edited(trial=edited, estimate=edit_estimate(res), input_estimate=inp, result=res)


def render_clip(
    estimate: Estimate,
    trial: Trial,
    out: PathLike,
    *,
    gif: bool = False,
    still: float | None = None,
    width: int = 640,
    height: int = 480,
    fps: float | None = None,
) -> Path:
    """Render a clip of the trial's motion with the estimate's force on each foot drawn as an
    arrow at its centre of pressure (``ddid render``'s renderer,
    :func:`ddid_jax.render.render_motion`; host code: MuJoCo's OpenGL, headless through EGL or
    OSMesa where there is no display).

    Args:
        estimate: from :func:`solve` (or :attr:`Edited.estimate`).
        trial: the trial it estimates (or :attr:`Edited.trial`).
        out: an ``.mp4`` (default), a ``.gif`` (``gif=True``) or, with ``still`` (seconds from
            the first frame), one ``.png``; written atomically.
        gif: write a GIF.
        still: write one still image at this time instead.
        width: pixels.
        height: pixels.
        fps: the clip's frame rate (default the trial's; lower skips frames).

    Returns:
        The path written.

    Raises:
        InputError: an estimate of another clip, an output that cannot be written, a ``still``
            time outside the clip, no OpenGL backend on the machine.
    """
    from ddid_jax.render import render_motion

    _require_estimate_of(estimate, trial)
    return render_motion(trial.model, trial.time, trial.q, out, force=estimate.force, cop=estimate.cop,
                         floor_height=float(np.mean(np.asarray(estimate.cop_height, float))), gif=gif, still=still,
                         width=width, height=height, fps=fps)
