"""The main job: forces and torques of a user's own recording, from a model and its kinematics.

::

    ddid estimate --model subject.osim --kinematics walk_ik.mot --out walk.h5 --json walk.json \\
        [--mass 72.6] [--prior DB.h5] [--method ddid] [--report DIR] [--opensim DIR] [--grf walk_grf.mot]

    import ddid_jax
    result = ddid_jax.estimate_kinematics("subject.osim", "walk_ik.mot", mass_kg=72.6)
    result.estimate.force        # (T, 2, 3) N per foot (right, left), ground frame

What happens, in order (:func:`estimate_kinematics`):

1. The kinematics are read, low-pass filtered and differentiated exactly as ``ddid import`` does
   (:func:`ddid_jax.api.load_trial` without a GRF file).
2. Each foot's contact states come from the kinematics alone
   (:func:`ddid_jax.contact.labels_from_kinematics`: a contact point low and at rest).
3. The floor height comes from where the feet rest during those contacts
   (:func:`ddid_jax.contact.floor_height_from_kinematics`: the ground plane y = 0 when the feet
   agree with it within 8 cm, else the feet's own level).
4. The prior: the user's database (``prior=``), or by default the package's embedded library of
   physically valid synthetic motions (:func:`ddid_jax.api.default_prior`), on the coordinates
   the model shares with it; then the solve (:func:`ddid_jax.api.solve`).
5. Given force plates (``grf=``), the result is scored against them afterwards
   (:func:`ddid_jax.api.score`, DESIGN.md's metrics) with the floor height and the contact
   states checked too; the plates never enter the solve.

Outputs (:func:`write_result`, :func:`write_report`, and
:func:`ddid_jax.io.opensim_export.write_opensim`) are written only after everything has
succeeded, each atomically, so a failed or interrupted run leaves nothing behind.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from jaxtyping import Bool

from ddid_jax.api import Prior, Trial, build_prior, default_prior, load_trial, score, solve
from ddid_jax.contact import FloorEstimate, label_agreement, labels_from_kinematics
from ddid_jax.errors import InputError
from ddid_jax.evaluation.protocols import Estimate, check_methods
from ddid_jax.io.records import CHI_FIELDS, FEET

__all__ = ["EstimateResult", "check_output_path", "estimate_figure", "estimate_kinematics", "forces_figure", "write_report", "write_result"]

PathLike = str | os.PathLike


@dataclasses.dataclass(frozen=True, eq=False)
class EstimateResult:
    """Everything :func:`estimate_kinematics` found out about one recording.

    Attributes:
        trial: the solved trial (kinematics only; its ``cop_height`` is the estimated floor).
        estimate: the method's :class:`~ddid_jax.evaluation.protocols.Estimate` (``force``,
            ``cop``, ``free_moment``, ``torques``, ``failed_frames``, ...).
        contact: (T, 2) the contact states used, inferred from the kinematics.
        floor: how the floor height was found.
        prior: what the prior was (``"embedded synthetic library"``, a database path, or
            ``None`` for a method without one).
        model_file: the ``.osim`` file, None for a built model.
        kinematics_file: the motion file.
        scores: with force plates, DESIGN.md's metrics plus ``floor_height_m``,
            ``floor_height_error_m`` (against the plates' surface) and ``contact_agreement``
            (fraction of measured foot-frames whose inferred state matches the plates' 20 N
            labels); else None.
        measured: the trial loaded with its plates (for plots and exports), else None.
        seconds: wall time of each step.
    """

    trial: Trial
    estimate: Estimate
    contact: np.ndarray
    floor: FloorEstimate
    prior: str | None
    model_file: Path | None
    kinematics_file: Path
    scores: dict[str, Any] | None = None
    measured: Trial | None = None
    seconds: dict[str, float] = dataclasses.field(default_factory=dict)

    def physics(self) -> dict[str, float]:
        """Checks that need no plates: ``root_residual_all_frames_pct_bw`` (DESIGN.md's root
        residual over every frame: the force no contact explains), ``root_residual_max_pct_bw`` and
        ``vertical_force_mean_bw`` (total vertical force over the clip, body weights; about 1 for
        a clip that starts and ends at the same height and speed)."""
        from ddid_jax.evaluation.metrics import root_force_rows, root_residual_pct_bw

        model, est = self.trial.model, self.estimate
        bw = float(self.trial.mass_kg) * float(model.gravity_magnitude)
        rows = root_force_rows(model)
        every = np.ones(est.n_frames, bool)
        res = np.linalg.norm(np.asarray(est.root_residual)[:, rows], axis=-1) / bw * 100.0
        return {
            "root_residual_all_frames_pct_bw": root_residual_pct_bw(est.root_residual, every, rows, bw),
            "root_residual_max_pct_bw": float(np.max(res)),
            "vertical_force_mean_bw": float(np.asarray(est.force)[..., 1].sum(axis=1).mean() / bw),
        }

    def summary(self) -> dict[str, Any]:
        """The JSON of ``ddid estimate --json``: what was solved, how, and (with plates) the scores."""
        from ddid_jax.evaluation.protocols import _json_safe

        est = self.estimate
        out: dict[str, Any] = {
            "trial": self.trial.name,
            "model": None if self.model_file is None else str(self.model_file),
            "kinematics": str(self.kinematics_file),
            "method": est.method,
            "prior": self.prior,
            "frames": self.trial.n_frames,
            "fps": self.trial.fps,
            "mass_kg": float(self.trial.mass_kg),
            "floor_height_m": self.floor.height_m,
            "floor_source": self.floor.source,
            "floor": self.floor.describe(),
            "feet_floor_height_m": self.floor.feet_height_m,
            "contact_frames": {f: int(self.contact[:, k].sum()) for k, f in enumerate(FEET)},
            "failed_frames": int(est.failed_frames.sum()),
            "failure_reasons": list(est.failure_reasons),
            "stats": dict(est.stats),
            "timings": dict(est.timings),
            "seconds": dict(self.seconds),
            "scored": self.scores is not None,
            **self.physics(),
        }
        if self.scores is not None:
            out.update(self.scores)
        return _json_safe(out)


def _checked_plates(trial: Trial) -> Trial:
    """The trial with its plates checked as ``ddid preprocess`` checks a database trial, so that
    scores here are the evaluations' scores: the plates re-sampled at the kinematics-to-plate
    time offset (``chi_aligned``), and foot-frames where a loaded foot stands off every plate left
    out (``measured_checked``) (:func:`ddid_jax.preprocess.checks.check_trial`)."""
    from ddid_jax.preprocess import checks
    from ddid_jax.preprocess.pipeline import aligned_trial

    rec = trial.record
    tc = checks.check_trial(trial.model, rec, mass_kg=trial.mass_kg)
    al = aligned_trial(rec, tc)
    rec = dataclasses.replace(
        rec, derived={**rec.derived, "chi_aligned": al.chi, "measured_checked": al.measured},
        attrs={**rec.attrs, "plate_time_offset_s": float(tc.alignment.offset_s)},
    )
    return dataclasses.replace(trial, record=rec)


def _status(on_stage: Callable[[str], None] | None, text: str) -> None:
    if on_stage is not None:
        on_stage(text)


def _prior_for(prior: Prior | PathLike | None, exclude, needs: bool) -> tuple[Prior | None, str | None]:
    if not needs:
        if exclude:
            raise InputError("prior_exclude goes with a method that uses a prior")
        return None, None
    if prior is None:
        if exclude:
            raise InputError("prior_exclude needs prior= (a database); the embedded library has nothing to exclude")
        return default_prior(), "embedded synthetic library"
    if isinstance(prior, Prior):
        if exclude:
            raise InputError("prior_exclude goes with a database path; a built Prior has its exclusions already")
        return prior, str(prior.source)
    path = Path(prior)
    if not path.is_file():
        raise InputError("no such prior database", path)
    return build_prior(path, exclude=exclude), str(path.resolve())


def estimate_kinematics(
    model: PathLike,
    kinematics: PathLike,
    *,
    mass_kg: float | None = None,
    height_m: float | None = None,
    prior: Prior | PathLike | None = None,
    prior_exclude: str | list[str] | None = None,
    method: str = "ddid",
    grf: PathLike | None = None,
    external_loads: PathLike | None = None,
    floor_height_m: float | None = None,
    name: str | None = None,
    category: str | None = None,
    cutoff_hz: float | None | str = "auto",
    on_stage: Callable[[str], None] | None = None,
) -> EstimateResult:
    """Contact forces per foot and joint torques of a recording from its kinematics alone.

    Host code that runs the jitted solvers (as :func:`ddid_jax.solve`).

    Args:
        model: an OpenSim ``.osim`` model, or a built :class:`~ddid_jax.model.build.BodyModel`
            (e.g. ``ddid_jax.skeleton44(1.75, 70.0)``) with a ``.mot`` of its coordinates.
        kinematics: the motion (``.mot``/``.sto``, e.g. OpenSim IK output) of ``model``'s
            coordinates.
        mass_kg: body mass, kg (default the model's own; required when the model has none).
        height_m: standing height, m (default unknown: the prior's scales come from the model).
        prior: a preprocessed motion database (path) or a :class:`~ddid_jax.api.Prior`;
            default the embedded synthetic library (:func:`~ddid_jax.api.default_prior`).
        prior_exclude: trials or subjects of the ``prior`` database to leave out.
        method: ``ddid`` (the paper's), ``physics-only``, ``ko-badler``, ... (see
            :data:`ddid_jax.evaluation.protocols.METHODS`).
        grf: optional force plates of the same recording, used *only* to score the result.
        external_loads: the OpenSim ExternalLoads ``.xml`` that goes with ``grf``.
        floor_height_m: the floor's height (ground-frame y), m, when known; default estimated
            from the feet.
        name: the trial's name (default the motion file's stem).
        category: its motion category (walk, run, jump, ...; default guessed from the name; it
            picks the low-pass cutoff).
        cutoff_hz: low-pass cutoff of the coordinates, Hz: ``"auto"`` the category's (6 Hz
            walking, 10 Hz running and jumps, 12 Hz sprint), None none (noise-free motion, e.g.
            synthetic or already filtered).
        on_stage: called with a short description as each step starts (progress display).

    Raises:
        InputError: bad input, said in one line: a file that is missing or unreadable, a motion
            column the model lacks, a model without recognisable feet, a missing or
            non-positive mass, a motion with no detectable foot contact, an unknown method.
    """
    t0 = time.perf_counter()
    seconds: dict[str, float] = {}
    spec_name = check_methods([method])[0]
    from ddid_jax.evaluation.protocols import METHODS

    needs_prior = METHODS[spec_name].needs_prior
    _status(on_stage, "reading the model and the motion")
    trial = load_trial(
        model, kinematics, mass_kg=mass_kg, height_m=height_m, name=name, category=category, floor_height_m=floor_height_m,
        cutoff_hz=cutoff_hz,
    )
    if trial.n_frames < 5:
        raise InputError(f"the motion has {trial.n_frames} frame(s) after resampling; at least 5 are needed", kinematics)
    measured = None
    if grf is not None:
        measured = _checked_plates(load_trial(
            model, kinematics, grf, external_loads=external_loads, mass_kg=mass_kg, height_m=height_m,
            name=name, category=category, cutoff_hz=cutoff_hz,
        ))
    seconds["load_s"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    _status(on_stage, "contact states and floor height from the feet")
    contact = labels_from_kinematics(trial.model, trial.q, trial.qd, trial.fps)
    if not contact.any():
        raise InputError(
            "no foot contact was detected in any frame (no contact point of either foot is ever low and at rest); "
            "the forces of a motion without ground contact are not this method's job",
            kinematics,
        )
    floor = trial.floor
    assert floor is not None  # load_trial without plates always says how it found the floor
    seconds["contact_s"] = time.perf_counter() - t1

    t2 = time.perf_counter()
    if needs_prior:
        _status(on_stage, "building the prior" if prior is not None else "loading the embedded synthetic prior")
    prior_obj, prior_name = _prior_for(prior, prior_exclude, needs_prior)
    seconds["prior_s"] = time.perf_counter() - t2

    t3 = time.perf_counter()
    _status(on_stage, f"solving {trial.n_frames} frames ({spec_name}; the first solve of a model compiles)")
    est = solve(trial, prior_obj, spec_name, contact=contact)
    seconds["solve_s"] = time.perf_counter() - t3

    scores = None
    if measured is not None:
        _status(on_stage, "scoring against the force plates")
        scores = score(est, measured)
        plate = np.asarray(measured.cop_height, float)
        scores["floor_height_m"] = floor.height_m
        scores["plate_height_m"] = plate.tolist()
        scores["floor_height_error_m"] = float(np.max(np.abs(plate - floor.height_m)))
        from ddid_jax.prior.database import scored_mask

        scored = scored_mask(measured.record)
        scores["contact_agreement"] = label_agreement(contact, measured.contact, scored)
        scores["plate_time_offset_s"] = float(measured.record.attrs.get("plate_time_offset_s", 0.0))
        scores["unscored_foot_frames"] = int((np.asarray(measured.record.measured, bool) & ~scored).sum())
    seconds["total_s"] = time.perf_counter() - t0
    model_file = None if not isinstance(model, (str, os.PathLike)) else Path(model)
    return EstimateResult(
        trial=trial, estimate=est, contact=contact, floor=floor, prior=prior_name, model_file=model_file,
        kinematics_file=Path(kinematics), scores=scores, measured=measured, seconds=seconds,
    )


# ------------------------------------------------------------------------------------------------
# Outputs
# ------------------------------------------------------------------------------------------------
def check_output_path(path: PathLike, what: str, *, folder: bool = False) -> Path:
    """``path`` as a Path if something can be written there (checked before any work is done)."""
    p = Path(path)
    place = p if folder and p.is_dir() else p.parent
    if place.is_dir() and not os.access(place, os.W_OK | os.X_OK):
        raise InputError(f"cannot write the {what} {'folder' if folder else 'file'} here (no write permission)", p)
    if folder:
        if p.exists() and not p.is_dir():
            raise InputError(f"the {what} folder is a file", p)
        if not p.parent.is_dir():
            raise InputError(f"the {what} folder's parent does not exist", p)
    else:
        if p.is_dir():
            raise InputError(f"the {what} file is a folder", p)
        if not p.parent.is_dir():
            raise InputError(f"the {what} file's folder does not exist", p)
    return p


def write_result(path: PathLike, result: EstimateResult) -> Path:
    """The result as HDF5, atomically: per-foot ``force`` (T, 2, 3) N, ``cop`` (T, 2, 3) m,
    ``free_moment`` (T, 2) N m, ``chi`` (T, 2, 6), ``tau`` (T, na) N m on ``actuated_names``,
    ``root_residual`` (T, nr), ``contact`` (T, 2), ``status`` (T,), ``time``, ``q``, ``qdd``,
    ``cop_height`` and the body (``body/``, :func:`ddid_jax.io.results.write_body`); attributes
    say the method, prior, floor and files; with plates, ``chi_measured``, ``scored_mask`` and a
    ``metrics`` group."""
    import h5py

    from ddid_jax.io.database import atomic_write
    from ddid_jax.io.results import write_body

    p = check_output_path(path, "result")
    est, trial = result.estimate, result.trial
    summary = result.summary()

    def fill(f: h5py.File) -> None:
        f.attrs.update({"format": "ddid_jax.estimate", "version": 2, "chi_fields": list(CHI_FIELDS), "feet": list(FEET)})
        for k in ("trial", "model", "kinematics", "method", "prior", "mass_kg", "fps", "floor_height_m", "floor_source", "floor"):
            if summary.get(k) is not None:
                f.attrs[k] = summary[k]
        f["time"] = trial.time
        f["q"] = trial.q
        f["qdd"] = trial.qdd
        f["cop_height"] = np.asarray(est.cop_height, np.float64)
        write_body(f, trial.model)
        f["coordinate_names"] = np.array(list(trial.coordinate_names), dtype=h5py.string_dtype())
        f["force"] = est.force
        f["cop"] = est.cop
        f["free_moment"] = est.free_moment
        f["chi"] = est.chi
        f["tau"] = est.tau
        if est.chi_std is not None:  # the posterior bands (ddid_jax.solver.uncertainty)
            f["chi_std"] = est.chi_std
            f["force_std"], f["cop_std"], f["free_moment_std"] = est.force_std, est.cop_std, est.free_moment_std
            if est.tau_std is not None:
                f["tau_std"] = est.tau_std
        f["actuated_names"] = np.array(list(est.coordinate_names), dtype=h5py.string_dtype())
        f["root_residual"] = est.root_residual
        f["contact"] = result.contact
        f["status"] = np.array([str(s) for s in est.frame_status], dtype=h5py.string_dtype())
        if result.measured is not None:
            f["chi_measured"] = np.asarray(result.measured.chi)
            f["scored_mask"] = np.asarray(result.measured.record.measured, bool)
        g = f.create_group("metrics")
        for k, v in (result.scores or {}).items():
            if isinstance(v, bool) or v is None:
                continue
            if isinstance(v, (int, float)):
                g.attrs[k] = float(v)
            elif k == "tau_rmse_per_joint" or k.startswith("coverage_"):
                g.create_group(k).attrs.update({j: float("nan") if x is None else float(x) for j, x in v.items()})

    atomic_write(p, fill)
    return p


def write_report(folder: PathLike, result: EstimateResult) -> Path:
    """``folder/report.md`` and ``folder/estimate.png``: each foot's vertical and horizontal
    force, the COP path drawn on the foot's outline, and the hip, knee and ankle torques, with the
    contact states shaded (and the plates in black when the recording has them)."""
    from ddid_jax.evaluation.protocols import write_text_atomic

    out = check_output_path(folder, "report", folder=True)
    out.mkdir(exist_ok=True)
    fig = estimate_figure(result, out / "estimate.png")
    s = result.summary()
    lines = [
        f"# {s['trial']}: {s['method']}",
        "",
        f"- model: `{s['model']}`; motion: `{s['kinematics']}`; {s['frames']} frames at {s['fps']:g} Hz; mass {s['mass_kg']:.1f} kg",
        f"- prior: {s['prior'] or 'none (the method uses no prior)'}",
        f"- {s['floor']}",
        f"- contact frames (from the kinematics): right {s['contact_frames']['r']}, left {s['contact_frames']['l']}",
        f"- failed frames: {s['failed_frames']}" + (": " + "; ".join(s["failure_reasons"]) if s["failure_reasons"] else ""),
    ]
    st = s.get("stats") or {}
    if st.get("query_distance_median") is not None:
        lines.append(
            f"- distance from the prior's motions: median {st['query_distance_median']:.2f}, max {st['query_distance_max']:.2f}"
            f" (standard deviations); prior weight x{st.get('clip_prior_weight', 1.0):.3g}"
        )
    if s["scored"]:
        from ddid_jax.evaluation.report import TITLES

        lines += ["", "## Against the force plates (scored afterwards; not used by the solve)", "", "| metric | value |", "|---|---|"]
        for k, title in TITLES.items():
            v = s.get(k)
            lines.append(f"| {title} | {'n/a' if v is None else format(v, '.4g')} |")
        lines.append(f"| floor height error (m) | {s['floor_height_error_m']:.4f} |")
        lines.append(f"| contact agreement | {s['contact_agreement']:.3f} |")
    if fig is not None:
        lines += ["", f"![estimate]({fig.name})"]
    write_text_atomic(out / "report.md", "\n".join(lines) + "\n")
    return out / "report.md"


def _foot_frame_cop(trial: Trial, est: Estimate, load_n: float):
    """Per foot: the COP path and the foot's contact points in the foot's own floor frame
    (origin the heel, x along heel -> toe, z to the foot's left, m); COP where loaded only."""
    from ddid_jax.contact import _point_kinematics_sequence
    from ddid_jax.io.importer import foot_segments_sequence

    seg = foot_segments_sequence(trial.model, trial.q)  # (T, 2, 2, 3): heel, toe
    pts, _ = _point_kinematics_sequence(trial.model, trial.q, trial.qd)  # (T, 2, M, 3)
    cop = est.cop
    out = []
    for k in range(2):
        heel, toe = seg[:, k, 0], seg[:, k, 1]
        ax = toe - heel
        ax[:, 1] = 0.0
        ax /= np.maximum(np.linalg.norm(ax, axis=-1, keepdims=True), 1e-9)
        side = np.stack([ax[:, 2], np.zeros(len(ax)), -ax[:, 0]], -1)  # horizontal, perpendicular
        rel = cop[:, k] - heel
        path = np.stack([(rel * ax).sum(-1), (rel * side).sum(-1)], -1)
        path[est.force[:, k, 1] <= load_n] = np.nan
        prel = pts[:, k] - heel[:, None]
        outline = np.stack([(prel * ax[:, None]).sum(-1), (prel * side[:, None]).sum(-1)], -1)  # (T, M, 2)
        toe_rel = toe - heel
        toe_2d = np.stack([(toe_rel * ax).sum(-1), (toe_rel * side).sum(-1)], -1)
        out.append((path, np.median(outline, axis=0), np.median(toe_2d, axis=0)))
    return out


def estimate_figure(result: EstimateResult, path: PathLike) -> Path | None:
    """The figure of :func:`write_report` (:func:`forces_figure` of the result, its title the
    prior and how the floor was found), written to ``path``."""
    title = (f"{result.trial.name}: {result.estimate.method}, prior {result.prior or 'none'}; grey: contact from the "
             f"kinematics\n{result.floor.describe()}")
    fig = forces_figure(result.trial, result.estimate, contact=result.contact, measured=result.measured, title=title)
    p = Path(path)
    fig.savefig(p, dpi=90)
    return p


def forces_figure(
    trial: Trial,
    estimate: Estimate,
    *,
    contact: Bool[np.ndarray, "T 2"] | None = None,
    measured: Trial | None = None,
    title: str | None = None,
):
    """A matplotlib ``Figure`` of an estimate (host code; no pyplot, so the caller's backend
    and open figures stay as they are): per foot (columns right, left) the vertical and the
    horizontal force (N/kg), the COP path on the foot's outline (the convex hull of its contact
    points, heel and toe tip, in the foot's frame), and the hip, knee and ankle flexion torques
    (N m/kg); contact states shaded, the plates in black when ``measured`` has them; the
    estimate's 95 % interval shaded in its colour when it has posterior bands.

    Args:
        trial: the trial the estimate is of (its model, time base and kinematics).
        estimate: the :class:`~ddid_jax.evaluation.protocols.Estimate` to draw.
        contact: (T, 2) bool contact states to shade (default: the frames the estimate loads
            each foot, vertical force > 0).
        measured: a trial with force plates to draw in black (e.g. ``trial`` itself).
        title: the figure's title (default the trial's name and the method).
    """
    from matplotlib.figure import Figure

    from ddid_jax.constants import STANDARD_GRAVITY
    from ddid_jax.evaluation.metrics import COP_MIN_LOAD_BW, COVERAGE_LEVELS
    from ddid_jax.kinematics import true_runs

    est = estimate
    t, mass = trial.time, float(trial.mass_kg)
    if est.n_frames != trial.n_frames:
        raise InputError(f"the estimate has {est.n_frames} frames, trial {trial.name!r} has {trial.n_frames}")
    meas = measured if measured is not None and measured.has_measured_contact else None
    labels = np.asarray(est.force[..., 1] > 0) if contact is None else np.asarray(contact, bool)
    names = list(est.coordinate_names)
    feet = _foot_frame_cop(trial, est, COP_MIN_LOAD_BW * mass * STANDARD_GRAVITY)
    z95 = COVERAGE_LEVELS["coverage_95"]

    def band(ax, t, y, sd, color):
        if sd is not None:
            ax.fill_between(t, y - z95 * sd, y + z95 * sd, color=color, alpha=0.2, lw=0)

    fig = Figure(figsize=(12, 12))
    axes = fig.subplots(4, 2, squeeze=False)
    for k, (side, s) in enumerate((("right", "r"), ("left", "l"))):
        shade = lambda ax: [ax.axvspan(t[a], t[min(b, len(t) - 1)], color="0.92", lw=0) for a, b in true_runs(labels[:, k])]  # noqa: E731
        ax = axes[0, k]
        shade(ax)
        if meas is not None:
            ax.plot(t, meas.chi[:, k, 1] / mass, "k", lw=2, label="plates (scored only)")
        ax.plot(t, est.force[:, k, 1] / mass, "C0", lw=1.4, label=f"{est.method}")
        band(ax, t, est.force[:, k, 1] / mass, None if est.force_std is None else est.force_std[:, k, 1] / mass, "C0")
        ax.set_title(f"{side} foot: vertical force (N/kg)")
        ax = axes[1, k]
        shade(ax)
        for j, (c, lab) in enumerate(((0, "fore-aft x"), (2, "lateral z"))):
            if meas is not None:
                ax.plot(t, meas.chi[:, k, c] / mass, "k", lw=1.6, ls="-" if j == 0 else "--")
            ax.plot(t, est.force[:, k, c] / mass, f"C{j + 1}", lw=1.3, label=lab)
            band(ax, t, est.force[:, k, c] / mass, None if est.force_std is None else est.force_std[:, k, c] / mass, f"C{j + 1}")
        ax.set_title("horizontal force (N/kg)")
        ax.legend(fontsize=8)
        ax = axes[2, k]
        cop_path, outline, toe = feet[k]
        poly = np.vstack([outline, toe[None]])
        try:
            from scipy.spatial import ConvexHull

            hull = poly[ConvexHull(poly).vertices]
            ax.fill(hull[:, 0], hull[:, 1], color="0.85", label="foot (contact points)")
        except Exception:  # degenerate outline: draw the points
            ax.plot(poly[:, 0], poly[:, 1], "s", color="0.6")
        ax.plot(cop_path[:, 0], cop_path[:, 1], "C0.-", ms=2, lw=0.8, label="COP (loaded frames)")
        ax.set_aspect("equal")
        ax.set_xlabel("heel -> toe (m)")
        ax.set_title("COP path on the foot")
        ax.legend(fontsize=8)
        ax = axes[3, k]
        shade(ax)
        for j, joint in enumerate(("hip_flexion", "knee_angle", "ankle_angle")):
            col = next((i for i, n in enumerate(names) if n.startswith(joint) and n.endswith(f"_{s}")), None)
            if col is not None:
                ax.plot(t, est.tau[:, col] / mass, f"C{j}", lw=1.3, label=names[col])
                band(ax, t, est.tau[:, col] / mass, None if est.tau_std is None else est.tau_std[:, col] / mass, f"C{j}")
        ax.set_title("joint torques (N m/kg)")
        ax.set_xlabel("time (s)")
        ax.legend(fontsize=8)
        for r in (0, 1, 3):
            axes[r, k].grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(title if title is not None else f"{trial.name}: {est.method}; grey: contact", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    return fig
