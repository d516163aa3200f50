"""Cross-validation protocols: every method on every test trial, scored against the plates.

A *protocol* says which database frames the prior of a test trial may learn from (DESIGN.md,
"Evaluation protocols"):

====================  ==========================================================================
protocol              the prior of test trial ``t`` learns from
====================  ==========================================================================
leave-trial-out       every trial of ``--db`` except ``t`` (the paper's cross validation)
leave-subject-out     every trial of ``--db`` whose subject is not ``t``'s (new people)
leave-category-out    every trial of ``--db`` whose category is not ``t``'s (new motions)
test-db               all of ``--db``; the test trials are those of ``--test-db`` (imported data)
====================  ==========================================================================

A *method* turns one trial's kinematics and contact labels into an :class:`Estimate` (contact
per foot, joint torques, root residual, per-frame status: the package's one result type, also
that of :func:`ddid_jax.solve`); :data:`METHODS` is the registry (adding a method is one
:class:`Method` entry) and :func:`run_method` the one way a method is run (timed, checked,
completed with its name, coordinates and timings).
``ddid``, ``physics-only``, ``prior-only`` and ``global-pca`` are
:func:`ddid_jax.solver.solve.solve_clip`; ``ko-badler`` is
:func:`ddid_jax.baselines.solve_ko_badler` (no prior).

Ground truth (one definition, :func:`ground_truth`): contact scores compare with the
time-aligned *measured* plates (``derived['chi_aligned']``, else ``chi``) on the foot-frames of
:func:`ddid_jax.prior.database.scored_mask`; the ground-truth torques are ``derived['tau']``
(inverse dynamics with the reconciled contact, ``ddid preprocess``) on the actuated
coordinates, or, for a trial that was not preprocessed (an imported ``--test-db``), inverse
dynamics with the measured contact (:func:`ddid_jax.dynamics.host.generalized_forces`, the
MuJoCo-C twin of :func:`ddid_jax.dynamics.inverse_dynamics_sequence`: the same numbers without
an XLA compile per model). Contact labels are the measured ones (vertical force > 20 N,
``labels="ground-truth"``, the paper's protocol) or inferred from the kinematics alone
(``labels="kinematic"``, :func:`ddid_jax.contact.labels_from_kinematics`).

A trial without force plates (imported with no GRF, :attr:`TrialRecord.has_measured_contact`
False) has no ground truth: it is solved with contact labels from the kinematics whatever
``labels`` says, and its record says ``"scored": false`` with ``"not_scored_reason"``
(:func:`not_scored_reason`); its scores are None (``seconds_per_frame`` is kept, it is a
timing), and the summaries leave it out of every mean and count it as ``not_scored``.

Timing: each solve runs under a JAX compile timer; ``compile_s`` is the time JAX spent tracing,
lowering and compiling inside it, ``solve_s`` the rest of the wall time, and
``seconds_per_frame`` is ``solve_s / T``.

A solve that raises :class:`~ddid_jax.errors.InputError` for one trial (a contact primitive with
no database examples, a model that shares too few coordinates) is recorded for that trial with
its reason; the evaluation goes on. With ``json_path`` the result is written (atomically) after
every trial, with ``"complete": false`` until the last one, so an interrupted run keeps what it
finished.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from pathlib import Path
from typing import Any, Callable, Collection, Literal, NamedTuple, Sequence

import numpy as np

from ddid_jax.dynamics.mjx_engine import FootWrench
from ddid_jax.dynamics.wrench import chi_to_wrench
from ddid_jax.errors import InputError
from ddid_jax.evaluation.metrics import (
    COVERAGE_KINDS, COVERAGE_LEVELS, MEDIAN_KEYS, METRIC_KEYS, body_weight, coverage_scores, root_force_rows, score_trial,
)
from ddid_jax.evaluation.plausibility import check_estimate
from ddid_jax.io.database import MotionDatabase
from ddid_jax.io.records import FEET, SubjectRecord, TrialRecord
from ddid_jax.model.build import BodyModel

__all__ = [
    "CATEGORY_GROUPS",
    "Estimate",
    "Evaluation",
    "EvalEvent",
    "GroundTruth",
    "LABELS",
    "METHODS",
    "Method",
    "PROTOCOLS",
    "STATUS_OK",
    "SolveInput",
    "TrialOutcome",
    "check_methods",
    "configured_method",
    "evaluate",
    "ALL_FRAMES_KEYS",
    "EXCLUSION_REASONS",
    "REFERENCE_TORQUES",
    "exclusions",
    "ground_truth",
    "not_scored_reason",
    "outcome_line",
    "run_method",
    "summarize",
    "summarize_methods",
    "write_json_atomic",
]

PROTOCOLS: tuple[str, ...] = ("leave-trial-out", "leave-subject-out", "leave-category-out", "test-db")
LABELS: tuple[str, ...] = ("ground-truth", "kinematic")
CATEGORY_GROUPS: dict[str, tuple[str, ...]] = {"walk+run": ("walk", "run")}
"""Groups of categories whose trials are also averaged together (the issue's joint bar)."""

#: Clips are padded to a multiple of this many frames before the Ko & Badler solve, so that
#: trials of one model share a compilation (as ``solve_clip`` does).
KO_BADLER_BUCKET = 128


# ------------------------------------------------------------------------------------------------
# Methods
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class SolveInput:
    """What a method sees of one test trial (host arrays)."""

    name: str
    model: BodyModel
    q: np.ndarray  # (T, nc)
    qd: np.ndarray
    qdd: np.ndarray
    fps: float
    contact: np.ndarray  # (T, 2) labels the method must match
    cop_height: np.ndarray  # (2,)
    mass_kg: float
    height_m: float | None
    prior: Any = None  # PriorData when the method needs a prior, else None


STATUS_OK = "ok"
"""``Estimate.status`` of a frame the method solved without a reported failure."""


@dataclasses.dataclass(frozen=True)
class Estimate:
    """A method's answer for one clip: contact per foot, joint torques, root residual, and how
    the solve went (the one result type of :func:`ddid_jax.solve`, the protocols and ``ddid
    solve``).

    Feet are ordered ``("r", "l")``; everything is in the ground frame (+Y up). Contact is
    stored as the database's ``chi`` (fields ``CHI_FIELDS``) with the floor height under each
    foot, and read as force / COP / free moment through :mod:`ddid_jax.dynamics.wrench`.

    Attributes:
        chi: (T, 2, 6) per foot (fx, fy, fz [N], cop_x, cop_z [m], tau_y [N m]).
        tau: (T, na) joint torques on the model's actuated coordinates, N m (N for a
            translational one); also :attr:`torques`, named by :attr:`coordinate_names`.
        root_residual: (T, nr) root rows of Eq. 3 with the estimated contact (the model's
            ``root_index`` order), N and N m.
        stats: the method's own report (JSON-safe scalars; copied into the protocols' records).
        stage1_failed: (T,) bool for the data-driven methods (stage-1 LM diverged or went
            non-finite), else None.
        arrays: method-specific outputs (spacetime: its optimised ``q``, ``qd``, ``qdd``).
        method: the method's name.
        coordinate_names: (na,) the actuated coordinates, the columns of :attr:`tau`.
        cop_height: (2,) the floor height (ground-frame y) under each foot, m.
        status: (T,) str per frame, :data:`STATUS_OK` or why the frame failed; None when the
            method reports nothing per frame (every frame is then ``"ok"``).
        timings: ``compile_s`` (JAX tracing + compilation inside the solve), ``solve_s`` (the
            rest of the wall time), ``wall_s``, ``seconds_per_frame`` (``solve_s / T``).
        chi_std: (T, 2, 6) posterior standard deviations of ``chi`` (the Laplace approximation
            of the data-driven solve, calibrated: :mod:`ddid_jax.solver.uncertainty`; 0 on a
            foot the labels leave unloaded), or None for a method without bands; read as
            :attr:`force_std`, :attr:`cop_std`, :attr:`free_moment_std`.
        tau_std: (T, na) posterior standard deviations of ``tau`` (:attr:`torque_std`), or None.
    """

    chi: np.ndarray  # (T, 2, 6)
    tau: np.ndarray  # (T, na) on model.actuated_index
    root_residual: np.ndarray  # (T, nr) on model.root_index
    stats: dict[str, Any] = dataclasses.field(default_factory=dict)
    stage1_failed: np.ndarray | None = None  # (T,) bool, when the method has a stage 1
    arrays: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)  # method-specific outputs
    method: str = ""
    coordinate_names: tuple[str, ...] = ()
    cop_height: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))
    status: np.ndarray | None = None
    timings: dict[str, float] = dataclasses.field(default_factory=dict)
    failure_reasons: tuple[str, ...] = ()  # one sentence per failed plausibility check
    chi_std: np.ndarray | None = None  # (T, 2, 6) posterior standard deviations of chi
    tau_std: np.ndarray | None = None  # (T, na) posterior standard deviations of tau

    @property
    def force_std(self) -> np.ndarray | None:
        """(T, 2, 3) standard deviation of each force component, N (None: no bands)."""
        return None if self.chi_std is None else np.asarray(self.chi_std)[..., 0:3]

    @property
    def cop_std(self) -> np.ndarray | None:
        """(T, 2, 3) standard deviation of the COP's floor-plane coordinates (x, z; 0 for the
        height, which is the floor's), m (None: no bands)."""
        if self.chi_std is None:
            return None
        c = np.asarray(self.chi_std)
        return np.stack([c[..., 3], np.zeros_like(c[..., 3]), c[..., 4]], axis=-1)

    @property
    def free_moment_std(self) -> np.ndarray | None:
        """(T, 2) standard deviation of the free moment, N m (None: no bands)."""
        return None if self.chi_std is None else np.asarray(self.chi_std)[..., 5]

    @property
    def torque_std(self) -> np.ndarray | None:
        """(T, na) standard deviation of each joint torque, columns :attr:`coordinate_names`
        (None: no bands)."""
        return None if self.tau_std is None else np.asarray(self.tau_std)

    @property
    def n_frames(self) -> int:
        """Number of frames T."""
        return int(np.shape(self.chi)[0])

    def wrench(self) -> FootWrench:
        """The contact as a :class:`~ddid_jax.dynamics.FootWrench` of host arrays."""
        return chi_to_wrench(self.chi, self.cop_height, xp=np)

    @property
    def force(self) -> np.ndarray:
        """(T, 2, 3) force of the ground on each foot, N, ground frame."""
        return self.wrench().force

    @property
    def cop(self) -> np.ndarray:
        """(T, 2, 3) centre of pressure of each foot, a point on the floor, m."""
        return self.wrench().cop

    @property
    def free_moment(self) -> np.ndarray:
        """(T, 2) free moment about the vertical (+Y) at each COP, N m."""
        return self.wrench().free_moment

    @property
    def torques(self) -> np.ndarray:
        """(T, na) joint torques, columns :attr:`coordinate_names` (the same array as ``tau``)."""
        return self.tau

    @property
    def frame_status(self) -> np.ndarray:
        """(T,) str: :attr:`status`, or ``"ok"`` for every frame when the method reports none."""
        if self.status is None:
            return np.full(self.n_frames, STATUS_OK, dtype=object)
        return np.asarray(self.status, dtype=object)

    @property
    def failed_frames(self) -> np.ndarray:
        """(T,) bool: frames whose status is not ``"ok"``."""
        return self.frame_status != STATUS_OK

    def to_dict(self) -> dict[str, Any]:
        """The estimate as JSON-safe Python (lists, floats, str; NaN -> None).

        Keys: ``method``, ``feet``, ``coordinate_names``, ``force`` (T x 2 x 3), ``cop``
        (T x 2 x 3), ``free_moment`` (T x 2), ``torques`` (T x na), ``root_residual`` (T x nr),
        ``failed_frames`` (T), ``status`` (T), ``timings``, ``stats``, and ``arrays`` (the
        method-specific outputs); with bands also ``force_std``, ``cop_std``,
        ``free_moment_std`` and ``torque_std``, shaped as the values.
        """
        w = self.wrench()
        bands = {} if self.chi_std is None else {
            "force_std": self.force_std.tolist(), "cop_std": self.cop_std.tolist(),
            "free_moment_std": self.free_moment_std.tolist(),
            "torque_std": None if self.tau_std is None else self.torque_std.tolist(),
        }
        return _json_safe({
            **bands,
            "method": self.method,
            "feet": list(FEET),
            "coordinate_names": list(self.coordinate_names),
            "force": w.force.tolist(),
            "cop": w.cop.tolist(),
            "free_moment": w.free_moment.tolist(),
            "torques": np.asarray(self.tau).tolist(),
            "root_residual": np.asarray(self.root_residual).tolist(),
            "failed_frames": self.failed_frames.tolist(),
            "failure_reasons": list(self.failure_reasons),
            "status": [str(s) for s in self.frame_status],
            "timings": dict(self.timings),
            "stats": dict(self.stats),
            "arrays": {k: np.asarray(v).tolist() for k, v in self.arrays.items()},
        })


@dataclasses.dataclass(frozen=True)
class Method:
    """One entry of :data:`METHODS`: a name, whether it needs a prior, and the solve."""

    name: str
    needs_prior: bool
    solve: Callable[[SolveInput], Estimate]
    summary: str


def _solve_clip_method(name: str, config=None) -> Callable[[SolveInput], Estimate]:
    def run(x: SolveInput) -> Estimate:
        from ddid_jax.solver.solve import solve_clip
        from ddid_jax.solver.terms import SolverConfig

        res = solve_clip(
            x.model, x.q, x.qd, x.qdd, x.fps, x.contact, x.cop_height, x.prior,
            height_m=x.height_m, method=name, config=SolverConfig() if config is None else config,
        )
        return Estimate(
            chi=np.asarray(res.chi),
            tau=np.asarray(res.tau),
            root_residual=np.asarray(res.root_residual),
            stage1_failed=np.asarray(res.stage1_failed, bool),
            status=_solve_clip_status(res),
            chi_std=res.chi_std,
            tau_std=res.tau_std,
            stats={
                "band_calibration": res.band_calibration,
                "bands_nonfinite_frames": (None if res.chi_std is None
                                           else int(np.sum(~np.isfinite(res.chi_std).all(axis=(1, 2))))),
                "stage1_failed_frames": int(np.sum(res.stage1_failed)),
                "stage1_steps_mean": float(np.mean(res.stage1_steps)),
                "stage2_result": res.stage2_result,
                "stage2_steps": int(res.stage2_steps),
                "nonfinite_frames": int(np.sum(res.nonfinite_frames)),
                "subspace_dim_mean": float(np.mean(res.subspace_dim)),
                "gmm_components_mean": float(np.mean(res.gmm_components)),
                "breakdown_s": {k: float(v) for k, v in res.seconds.items()},
                # how far the query lies from the database (left-out features: the database never varies them)
                "query_distance_max": float(np.max(res.query_distance)) if res.query_distance is not None else None,
                "query_distance_median": (
                    float(np.median(res.query_distance)) if res.query_distance is not None else None
                ),
                "clip_prior_weight": (
                    float(np.min(res.clip_prior_weight)) if res.clip_prior_weight is not None else None
                ),
                "out_of_reach_frames": int(np.sum(res.out_of_reach)) if res.out_of_reach is not None else 0,
                "left_out_features": list(res.left_out_features),
            },
        )

    return run


#: Stage-2 results that leave its frames usable (hitting the step limit only ends the polish).
_STAGE2_OK = ("successful", "nonlinear_max_steps_reached")


def _solve_clip_status(res) -> np.ndarray:
    """(T,) str per frame of a :class:`~ddid_jax.solver.solve.SolveResult`."""
    status = np.full(np.shape(res.stage1_failed), STATUS_OK, dtype=object)
    status[np.asarray(res.stage1_failed, bool)] = "stage 1 failed (diverged or non-finite; restarted from its initial value)"
    if res.stage2_result not in _STAGE2_OK:
        status[:] = f"stage 2: {res.stage2_result}"
    status[np.asarray(res.nonfinite_frames, bool)] = "stage 2 non-finite (the stage-1 value is kept)"
    return status


def _ko_badler(x: SolveInput) -> Estimate:
    from ddid_jax.baselines import solve_ko_badler
    from ddid_jax.solver.solve import pad_frames

    n = x.q.shape[0]
    n_pad = int(math.ceil(n / KO_BADLER_BUCKET) * KO_BADLER_BUCKET)
    P = lambda a: pad_frames(np.asarray(a), n_pad)  # noqa: E731
    res = solve_ko_badler(x.model, P(x.q), P(x.qd), P(x.qdd), P(np.asarray(x.contact, bool)), x.cop_height)
    return Estimate(
        chi=np.asarray(res.chi)[:n],
        tau=np.asarray(res.tau)[:n],
        root_residual=np.asarray(res.root_residual)[:n],
    )


def _spacetime(x: SolveInput, config=None) -> Estimate:
    from ddid_jax.baselines.spacetime import SpacetimeConfig, solve_spacetime

    res = solve_spacetime(x.model, x.q, x.qd, x.qdd, x.fps, x.contact, x.cop_height, height_m=x.height_m,
                          config=SpacetimeConfig() if config is None else config)
    bw = x.mass_kg * 9.80665
    rot = np.array([k != "translational" for k in x.model.coordinate_kinds])
    dev = res.q - np.asarray(x.q)
    own = res.own_root_residual[:, root_force_rows(x.model)]
    return Estimate(
        chi=res.chi,
        tau=res.tau,
        root_residual=res.root_residual,
        arrays={"q_optimised": res.q, "qd_optimised": res.qd, "qdd_optimised": res.qdd},
        stats={
            "deviation_rms_deg": float(np.degrees(np.sqrt(np.mean(dev[:, rot] ** 2)))) if rot.any() else 0.0,
            "deviation_max_deg": float(np.degrees(np.abs(dev[:, rot]).max())) if rot.any() else 0.0,
            "deviation_max_translation_cm": float(100 * np.abs(dev[:, ~rot]).max()) if (~rot).any() else 0.0,
            "own_root_residual_pct_bw": float(100 * np.sqrt(np.mean(np.sum(own**2, axis=1))) / bw),
            "sqp_iterations": int(res.outer_iterations),
            "subproblem_results": ",".join(sorted(set(res.inner_results))),
            "breakdown_s": {k: float(v) for k, v in res.seconds.items()},
        },
    )


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("ddid", True, _solve_clip_method("ddid"), "data-driven inverse dynamics (Sec. 5, all terms)"),
        Method("physics-only", True, _solve_clip_method("physics-only"), "ddid without the prior term"),
        Method("prior-only", True, _solve_clip_method("prior-only"), "ddid without the physical term"),
        Method("global-pca", True, _solve_clip_method("global-pca"), "ddid with one PCA per contact primitive"),
        Method("ko-badler", False, _ko_badler, "single-frame inverse dynamics, Ko & Badler split"),
        Method("spacetime", False, _spacetime, "spacetime optimisation (Sec. 7.2.3): motion deviation + torques, SQP"),
    )
}
"""The method registry, in report order."""


def configured_method(base: str, name: str, config: Any) -> Method:
    """A method like ``base`` with other settings, for sensitivity runs: ``config`` is a
    :class:`~ddid_jax.solver.terms.SolverConfig` for ddid and its ablations, a
    :class:`~ddid_jax.baselines.spacetime.SpacetimeConfig` for spacetime. Add it to
    :data:`METHODS` (``METHODS[m.name] = m``) to evaluate it by name."""
    spec = METHODS[check_methods([base])[0]]
    if base == "spacetime":
        return Method(name, False, lambda x: _spacetime(x, config), f"{spec.summary}; {config}")
    if base == "ko-badler":
        raise InputError("ko-badler has no settings")
    return Method(name, True, _solve_clip_method(base, config), f"{spec.summary}; {config}")


def check_methods(methods: Sequence[str] | str) -> tuple[str, ...]:
    """Method names as a tuple (a comma-separated string is split); one error for unknown ones."""
    names = [m.strip() for m in methods.split(",")] if isinstance(methods, str) else [str(m) for m in methods]
    names = [m for m in names if m]
    if not names:
        raise InputError(f"no method given; known methods: {', '.join(METHODS)}")
    unknown = [m for m in names if m not in METHODS]
    if unknown:
        raise InputError(f"unknown method(s) {', '.join(unknown)}; known methods: {', '.join(METHODS)}")
    return tuple(dict.fromkeys(names))


def run_method(method: Method | str, x: SolveInput) -> Estimate:
    """One method on one clip, timed, checked and completed: the one solve path of
    :meth:`Evaluation.run` and :func:`ddid_jax.solve`.

    The solve runs under a JAX compile timer (``timings``: ``compile_s``, ``solve_s`` the rest of
    the wall time, ``wall_s``, ``seconds_per_frame``); the result carries the method's name, the
    actuated coordinate names, the floor heights and a per-frame status (``"ok"`` where the
    method reports nothing). Raises InputError when the method returns non-finite contact,
    torques or root residual.
    """
    spec = METHODS[check_methods([method])[0]] if isinstance(method, str) else method
    with _compile_timer() as compiled:
        t0 = time.perf_counter()
        est = spec.solve(x)
        wall = time.perf_counter() - t0
    for field in ("chi", "tau", "root_residual"):
        if not np.isfinite(getattr(est, field)).all():
            raise InputError(f"{spec.name} returned non-finite {field} for {x.name}")
    compile_s = float(compiled["s"])
    solve_s = max(wall - compile_s, 0.0)
    n = int(np.shape(est.chi)[0])
    status = np.array(est.status if est.status is not None else np.full(n, STATUS_OK, dtype=object), dtype=object)
    # every method's output is checked against what no human motion reaches
    check = check_estimate(
        np.asarray(est.chi)[..., 0:3], est.tau, est.root_residual, mass_kg=x.mass_kg,
        gravity=x.model.gravity_magnitude,
        coordinate_kinds=[x.model.coordinate_kinds[i] for i in x.model.actuated_index],
        root_force_rows=root_force_rows(x.model), up_axis=x.model.up_axis,
    )
    if check.n_failed:
        implausible = "implausible: " + "; ".join(check.reasons)
        status[check.failed & (status == STATUS_OK)] = implausible
    return dataclasses.replace(
        est,
        failure_reasons=tuple(est.failure_reasons) + check.reasons,
        method=spec.name,
        coordinate_names=tuple(x.model.coordinate_names[i] for i in x.model.actuated_index),
        cop_height=np.asarray(x.cop_height, float),
        status=np.asarray(status, dtype=object),
        timings={"compile_s": compile_s, "solve_s": solve_s, "wall_s": wall, "seconds_per_frame": solve_s / max(n, 1)},
    )


def _check_choice(value: str, choices: Sequence[str], what: str) -> str:
    if value not in choices:
        raise InputError(f"unknown {what} {value!r}; choose from {', '.join(choices)}")
    return value


# ------------------------------------------------------------------------------------------------
# Ground truth
# ------------------------------------------------------------------------------------------------
class GroundTruth(NamedTuple):
    """What a trial is scored against (host arrays)."""

    chi: np.ndarray  # (T, 2, 6) measured, time-aligned, finite (0 where unknown)
    tau: np.ndarray  # (T, na) on the model's actuated coordinates
    mask: np.ndarray  # (T, 2) scored foot-frames
    contact: np.ndarray  # (T, 2) measured labels (vertical force > 20 N)
    tau_source: str  # "derived" (reconciled ID) or "measured-contact inverse dynamics"
    all_frames_mask: np.ndarray | None = None  # (T, 2) every measured, finite foot-frame (no exclusion)
    exclusions: dict | None = None  # {reason: {"frames": n, "ranges": "a-b, ..."}} (:func:`exclusions`)


EXCLUSION_REASONS = {
    "no_force_recording": "outside the force recording (no plate data at these frames)",
    "alignment_edge": "outside the force recording once time-aligned (the kinematics-to-plate offset moves its ends)",
    "off_plate_kinematic": "off-plate support: a low, slow foot bears no measured load off the plates' measured area",
    "off_plate_deficit": "off-plate support: the motion needs 0.3 BW more vertical force than measured, with a slow, "
                         "unloaded foot off the plates' measured area",
    "residual_test": "the 0.3 BW one-sided residual test: the motion needs more than 0.3 BW more vertical force than "
                     "the plates measure (no foot off the plates: kinematics and plates disagree, e.g. filter ends)",
    "non_finite_force": "the aligned force recording is not finite",
}
"""Why frames are left out of scoring, as :func:`exclusions` counts them (issue 14: disclosed)."""


def _ranges(mask: np.ndarray) -> str:
    from ddid_jax.kinematics import true_runs

    return ", ".join(f"{a}" if b - a == 1 else f"{a}-{b - 1}" for a, b in true_runs(np.asarray(mask, bool)))


def exclusions(trial: TrialRecord) -> dict[str, dict[str, Any]]:
    """Frames of ``trial`` left out of the frame-level scores, per reason of
    :data:`EXCLUSION_REASONS` (a frame counts once, under its first reason):
    ``{reason: {"frames": n, "ranges": "first-last, ..."}}``; reasons with no frame are absent.

    Off-plate support is what ``ddid preprocess``'s checks found with kinematic evidence
    (``derived/off_plate_support``; the deficit criterion's share in
    ``derived/unmeasured_support_by_deficit``); the other measured frames that
    ``derived/measured_checked`` drops are the ends the time alignment moved out of the recording; the residual test is the reconciliation's
    (``derived/unmeasured_support``: required vertical force above the measured by 0.3 BW)."""
    T = trial.n_frames
    measured = np.asarray(trial.measured, bool).all(axis=1)
    checked = np.asarray(trial.derived.get("measured_checked", trial.measured), bool)
    lost = measured & ~checked.all(axis=1)
    support = trial.derived.get("off_plate_support")
    off_plate = lost if support is None else lost & np.asarray(support, bool).any(axis=1)
    deficit = np.asarray(trial.derived.get("unmeasured_support_by_deficit", np.zeros((T, 2), bool)), bool)
    deficit = deficit.any(axis=1) if deficit.ndim == 2 else deficit
    residual = np.asarray(trial.derived.get("unmeasured_support", np.zeros(T, bool)), bool)
    residual = residual.any(axis=1) if residual.ndim == 2 else residual
    raw = np.asarray(trial.derived.get("chi_aligned", trial.chi), np.float64)
    finite = np.isfinite(raw).all(axis=(1, 2))
    left = np.ones(T, bool)
    out: dict[str, dict[str, Any]] = {}
    for key, m in (("no_force_recording", ~measured), ("alignment_edge", lost & ~off_plate),
                   ("off_plate_deficit", off_plate & deficit),
                   ("off_plate_kinematic", off_plate & ~deficit), ("residual_test", residual),
                   ("non_finite_force", ~finite)):
        m = m & left
        left &= ~m
        if m.any():
            out[key] = {"frames": int(m.sum()), "ranges": _ranges(m)}
    return out


def _check_coordinates(trial: TrialRecord, model: BodyModel) -> None:
    if tuple(trial.coordinate_names) != tuple(model.coordinate_names):
        raise InputError(
            f"trial {trial.name}: its coordinate columns differ from its subject's model "
            f"{model.name!r}; re-import the trial"
        )


def not_scored_reason(trial: TrialRecord) -> str | None:
    """Why ``trial`` cannot be scored (no force plates measured it), or None when it can."""
    if trial.has_measured_contact:
        return None
    if "grf" in trial.sources:
        return "no force plates: its GRF recording measures no frame, nothing to score against"
    return "no force plates: imported without GRF (kinematics only), nothing measured to score against"


REFERENCE_TORQUES = ("same-model", "fitted")
"""Where the ground-truth torques come from (issue 14, "one body model per comparison"):

* ``same-model`` (default): inverse dynamics of the trial with its reconciled contact (Eq. 5)
  on the model every method solves on (the imported model), so a method's torque error is its
  own and not the difference between two bodies;
* ``fitted``: the torques ``ddid preprocess`` stored, inverse dynamics with the reconciled
  contact on the subject's Eq. 4 fitted (for flagged subjects mass-corrected) model; every
  method then carries that model difference as a floor it cannot go below.

A trial that has not been preprocessed has no reconciled contact: both use the measured one on
the solved model."""


def ground_truth(trial: TrialRecord, model: BodyModel, reference: str = "same-model") -> GroundTruth:
    """The measured contact, scored mask, labels and ground-truth torques of ``trial``
    (``reference``: :data:`REFERENCE_TORQUES`).

    Raises:
        InputError: the trial has no measured contact (:func:`not_scored_reason`).
    """
    reference = _check_choice(reference, REFERENCE_TORQUES, "torque reference")
    from ddid_jax.prior.database import contact_labels, scored_mask

    _check_coordinates(trial, model)
    reason = not_scored_reason(trial)
    if reason is not None:
        raise InputError(f"trial {trial.name}: {reason}")
    raw = np.asarray(trial.derived.get("chi_aligned", trial.chi), np.float64)
    finite = np.isfinite(raw).all(axis=-1)
    chi = np.where(finite[..., None], raw, 0.0)
    mask = scored_mask(trial) & finite
    act = list(model.actuated_index)
    if reference == "fitted" and "tau" in trial.derived:
        tau = np.asarray(trial.derived["tau"], np.float64)[:, act]
        source = "derived"
    else:
        from ddid_jax.dynamics import host

        rec = trial.derived.get("chi_reconciled")
        use = chi if rec is None else np.where(np.isfinite(rec), rec, 0.0)
        w = chi_to_wrench(use, np.asarray(trial.cop_height, float), xp=np)
        gen = host.generalized_forces(model, trial.q, trial.qd, trial.qdd, w.force, w.cop, w.free_moment)
        tau = np.asarray(gen)[:, act]
        source = ("reconciled-contact inverse dynamics on the solved model" if rec is not None
                  else "measured-contact inverse dynamics")
    if not np.isfinite(tau[mask.all(axis=1)]).all():
        raise InputError(f"trial {trial.name}: the ground-truth torques are not finite on scored frames")
    every = np.asarray(trial.measured, bool) & finite & np.isfinite(tau).all(axis=1)[:, None]
    return GroundTruth(chi=chi, tau=np.nan_to_num(tau), mask=mask, contact=contact_labels(trial), tau_source=source,
                       all_frames_mask=every, exclusions=exclusions(trial))


# ------------------------------------------------------------------------------------------------
# One trial, one method
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class TrialOutcome:
    """One method on one trial: the per-trial record of the JSON, and the series for plots."""

    trial: str
    method: str
    record: dict[str, Any]  # {"category", metrics..., extras} or {"category", "error"}
    estimate: Estimate | None  # None when the solve failed
    truth: GroundTruth | None  # None when the solve failed or the trial has no force plates
    time: np.ndarray | None
    contact: np.ndarray | None = None  # (T, 2) the labels the method was given


class EvalEvent(NamedTuple):
    """Progress of an evaluation, for ``on_event`` (``kind``: prior, start, done, trial)."""

    kind: Literal["prior", "start", "done", "trial"]
    message: str
    trial: str | None = None
    method: str | None = None
    index: int = 0  # trials finished so far
    total: int = 0  # trials in the evaluation
    record: dict | None = None


_MODELS: dict[tuple, BodyModel] = {}


def _model_key(path: Path, subject: str) -> tuple:
    st = path.stat()
    return (str(path.resolve()), st.st_mtime_ns, st.st_size, subject)


def _compile_timer():
    from ddid_jax.preprocess.pipeline import compile_timer

    return compile_timer()


class Evaluation:
    """The databases of one protocol, with the prior features and models loaded once.

    ``Evaluation(db, protocol, test_db=None, labels=...)``; :meth:`run` solves one trial with
    one method and scores it. Use it as a context manager (it holds the HDF5 files open).
    """

    def __init__(
        self,
        db_path: str | os.PathLike,
        protocol: str,
        test_db: str | os.PathLike | None = None,
        labels: str = "ground-truth",
        on_event: Callable[[EvalEvent], None] | None = None,
        reference: str = "same-model",
    ):
        self.protocol = _check_choice(protocol, PROTOCOLS, "protocol")
        self.labels = _check_choice(labels, LABELS, "contact labels")
        self.reference = _check_choice(reference, REFERENCE_TORQUES, "torque reference")
        if (protocol == "test-db") != (test_db is not None):
            raise InputError(
                "--test-db goes with --protocol test-db (and that protocol needs a test database)"
            )
        self.db_path = Path(db_path)
        self.test_path = Path(test_db) if test_db is not None else self.db_path
        self._say = on_event or (lambda e: None)
        self._db = MotionDatabase(self.db_path)
        self._test = MotionDatabase(self.test_path) if test_db is not None else self._db
        self._prior_db = None
        self._layouts: dict[str, Any] = {}
        self._selection: tuple[Any, Any] | None = None  # (key, PriorData): the last one
        self._truths: dict[str, GroundTruth] = {}  # per test trial (the reference is fixed per Evaluation)
        self.prior_build_s = 0.0

    # context manager ------------------------------------------------------------------------
    def close(self) -> None:
        self._db.close()
        if self._test is not self._db:
            self._test.close()

    def __enter__(self) -> "Evaluation":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # trials ---------------------------------------------------------------------------------
    def test_trials(self, trials: Sequence[str] | None = None) -> list[str]:
        """The test trials (all of the test database by default), checked to exist."""
        have = self._test.trial_names()
        if not have:
            raise InputError(f"{self.test_path}: holds no trial to evaluate; import some first (ddid import)")
        if trials is None:
            return have
        names = list(dict.fromkeys(t.strip() for t in trials if t.strip()))
        missing = [t for t in names if t not in have]
        if missing:
            raise InputError(f"{self.test_path}: no trial {', '.join(missing)} (see `ddid list --db {self.test_path}`)")
        if not names:
            raise InputError("no test trial given")
        return names

    def trial(self, name: str) -> tuple[TrialRecord, SubjectRecord]:
        t = self._test.trial(name)
        return t, self._test.subject(t.subject)

    def category(self, name: str) -> str:
        return self._test.trial(name).category

    def model(self, subject: SubjectRecord) -> BodyModel:
        """The subject's body model, one object per database file and subject in the process
        (jitted solves key on the model object: the same model never compiles twice)."""
        key = _model_key(self.test_path, subject.key)
        if key not in _MODELS:
            pdb = self._prior_db if self._test is self._db else None
            if pdb is not None and subject.key in pdb.models:
                _MODELS[key] = pdb.models[subject.key]
            else:
                _MODELS[key] = subject.body_model()
        return _MODELS[key]

    # prior ----------------------------------------------------------------------------------
    def prior_database(self):
        """Per-trial prior features of all of ``--db`` (built once, on first use)."""
        if self._prior_db is None:
            from ddid_jax.prior.database import PriorDatabase

            self._say(EvalEvent("prior", f"building prior features of {self.db_path}"))
            t0 = time.perf_counter()
            self._prior_db = PriorDatabase.from_database(self.db_path)
            self.prior_build_s = time.perf_counter() - t0
            skipped = self._prior_db.skipped
            left_out = f"; {len(skipped)} trial(s) without measured contact left out" if skipped else ""
            self._say(EvalEvent(
                "prior", f"prior features of {len(self._prior_db.trials)} trial(s) in {self.prior_build_s:.1f} s{left_out}"
            ))
        return self._prior_db

    def keep(self, trial: TrialRecord) -> Callable[[Any], bool]:
        """The protocol's rule: which database trials' rows the prior of ``trial`` may use."""
        if self.protocol == "leave-trial-out":
            return lambda r: r.name != trial.name
        if self.protocol == "leave-subject-out":
            return lambda r: r.subject != trial.subject
        if self.protocol == "leave-category-out":
            return lambda r: r.category != trial.category
        return lambda r: True

    def _exclusion_key(self, trial: TrialRecord) -> tuple:
        return {
            "leave-trial-out": ("trial", trial.name),
            "leave-subject-out": ("subject", trial.subject),
            "leave-category-out": ("category", trial.category),
            "test-db": ("none",),
        }[self.protocol]

    def prior(self, trial: TrialRecord, model: BodyModel, subject_key: str):
        """PriorData for ``trial`` under the protocol (the last selection is cached)."""
        from ddid_jax.prior.features import shared_layout

        pdb = self.prior_database()
        if subject_key not in self._layouts:
            self._layouts[subject_key] = shared_layout(list(pdb.models.values()) + [model])
        layout = self._layouts[subject_key]
        key = (self._exclusion_key(trial), subject_key)
        if self._selection is None or self._selection[0] != key:
            self._selection = (key, pdb.select(layout, keep=self.keep(trial)))
        return self._selection[1]

    # one solve ------------------------------------------------------------------------------
    def contact_labels(self, trial: TrialRecord, model: BodyModel, truth: GroundTruth | None) -> np.ndarray:
        """The labels the method must match: the plates' (``labels="ground-truth"``), else, or
        when the trial has no plates (``truth`` None), inferred from the kinematics."""
        if self.labels == "ground-truth" and truth is not None:
            return truth.contact
        from ddid_jax.contact import labels_from_kinematics

        return np.asarray(labels_from_kinematics(model, trial.q, trial.qd, trial.fps), bool)

    def run(self, name: str, method: str) -> TrialOutcome:
        """Solve ``name`` with ``method`` and score it; an InputError becomes the record's error.

        A trial without force plates is solved with kinematic contact labels and not scored
        (``record["scored"]`` False, ``record["not_scored_reason"]``, scores None)."""
        spec = METHODS[check_methods([method])[0]]
        trial, subject = self.trial(name)
        record: dict[str, Any] = {
            "category": trial.category, "subject": trial.subject, "mass_kg": float(subject.mass_kg),
            "frames": trial.n_frames,
        }
        try:
            if spec.needs_prior:
                self.prior_database()
            model = self.model(subject)
            unscored = not_scored_reason(trial)
            if unscored:
                truth = None
            else:  # one inverse dynamics of the reference per trial, whatever the number of methods
                if name not in self._truths:
                    self._truths[name] = ground_truth(trial, model, self.reference)
                truth = self._truths[name]
            labels = self.contact_labels(trial, model, truth)
            prior = self.prior(trial, model, ("test:" if self._test is not self._db else "") + subject.key) if spec.needs_prior else None
            x = SolveInput(
                name=name, model=model, q=np.asarray(trial.q), qd=np.asarray(trial.qd), qdd=np.asarray(trial.qdd),
                fps=float(trial.fps), contact=labels, cop_height=np.asarray(trial.cop_height, float),
                mass_kg=float(subject.mass_kg), height_m=subject.height_m, prior=prior,
            )
            est = run_method(spec, x)
            compile_s, solve_s, wall = (est.timings[k] for k in ("compile_s", "solve_s", "wall_s"))
            if truth is None:
                scores = {k: None for k in METRIC_KEYS + MEDIAN_KEYS}
                scores.update(seconds_per_frame=est.timings["seconds_per_frame"], frames=trial.n_frames,
                              scored_frames=0, scored_foot_frames=0, compile_s=compile_s)
            else:
                scores = score_trial(
                    est.chi, est.tau, truth.chi, truth.tau, truth.mask, subject.mass_kg, model,
                    est.root_residual, solve_s, compile_seconds=compile_s,
                )
                every = score_trial(est.chi, est.tau, truth.chi, truth.tau, truth.all_frames_mask, subject.mass_kg,
                                    model, est.root_residual, solve_s)
                scores.update({f"{k}_all_frames": every[k] for k in ALL_FRAMES_KEYS})
                scores["excluded_frames"] = truth.exclusions
                if est.chi_std is not None:
                    scores.update(coverage_scores(est.chi, est.chi_std, truth.chi, truth.mask, labels,
                                                  body_weight(subject.mass_kg, model.gravity),
                                                  tau_est=est.tau, tau_std=est.tau_std, tau_gt=truth.tau))
        except InputError as exc:
            record.update({k: None for k in METRIC_KEYS})
            record["error"] = str(exc)
            return TrialOutcome(name, method, record, None, None, None)
        from ddid_jax.contact import label_agreement

        record.update(scores)
        agreement = None if truth is None else label_agreement(labels, truth.contact, truth.mask)
        record["scored"] = truth is not None
        if truth is None:
            record["not_scored_reason"] = unscored
        record.update(
            solve_s=solve_s,
            wall_s=wall,
            labels=self.labels if truth is not None else "kinematic",
            label_agreement=agreement,
            contact_agreement=agreement,  # of the contact the estimate ended with: its labels, for every method so far
            tau_ground_truth=None if truth is None else truth.tau_source,
            prior_rows=None if prior is None else int(prior.n_rows),
            failed_frames=int(np.sum(est.failed_frames)),
            failure_reasons=list(est.failure_reasons),
            **est.stats,
        )
        return TrialOutcome(name, method, record, est, truth, np.asarray(trial.time), labels)


# ------------------------------------------------------------------------------------------------
# Summaries and the JSON
# ------------------------------------------------------------------------------------------------
def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _scored(r: dict) -> bool:
    """Whether a per-trial record was solved and scored (not failed, not without plates)."""
    return "error" not in r and r.get("scored", True)


ALL_FRAMES_KEYS = tuple(k for k in METRIC_KEYS if k != "seconds_per_frame")
"""Metrics also scored on every measured frame (``<key>_all_frames``: nothing left out for
off-plate support), the sensitivity of the headline to the exclusions."""


def _means(records: list[dict]) -> dict[str, Any]:
    ok = [r for r in records if _scored(r)]
    out: dict[str, Any] = {}
    for k in (METRIC_KEYS + MEDIAN_KEYS + tuple(f"{k}_all_frames" for k in ALL_FRAMES_KEYS)
              + ("root_residual_support_pct_bw", "compile_s", "solve_s")):
        vals = [r[k] for r in ok if _finite(r.get(k))]
        out[k] = float(np.mean(vals)) if vals else None
    for k in ("label_agreement", "contact_agreement"):
        vals = [r[k] for r in ok if _finite(r.get(k))]
        if vals:
            out[k] = float(np.mean(vals))
    for key in COVERAGE_LEVELS:
        # pooled over the trials' values (the fraction of all scored foot-frames), not a mean of fractions
        pooled = {}
        for kind in COVERAGE_KINDS:
            got = [(r[key][kind], r["coverage_values"][kind]) for r in ok
                   if isinstance(r.get(key), dict) and _finite(r[key].get(kind)) and r.get("coverage_values", {}).get(kind)]
            n = sum(c for _, c in got)
            if n:
                pooled[kind] = float(sum(f * c for f, c in got) / n)
        if pooled:
            out[key] = pooled
    out["trials"] = len(ok)
    out["failed"] = sum("error" in r for r in records)
    out["not_scored"] = sum("error" not in r and not r.get("scored", True) for r in records)
    return out


def summarize(per_trial: dict[str, dict], common: Collection[str] | None = None) -> dict[str, Any]:
    """``{"overall", "per_category", "<group>", "failed"}`` of one method's per-trial records.

    Overall and per category: the mean over trials of each metric (trials whose metric is
    undefined, e.g. no loaded frame for the COP, are left out of that metric's mean). Trials
    solved but not scored (no force plates) are left out of every mean, counted as
    ``not_scored`` and listed with their reason under ``"not_scored"``. With ``common`` (the
    trials every compared method solved, :func:`summarize_methods`), the means use only those:
    a trial that another method failed is listed under ``"left_out_of_means"``, so that methods
    are compared on one set of trials.
    """
    records = list(per_trial.values())
    mean_recs = records if common is None else [r for t, r in per_trial.items() if t in common or not _scored(r)]
    cats = sorted({r["category"] for r in records})
    out: dict[str, Any] = {
        "overall": _means(mean_recs),
        "per_category": {c: _means([r for r in mean_recs if r["category"] == c]) for c in cats},
    }
    for group, members in CATEGORY_GROUPS.items():
        out[group] = _means([r for r in mean_recs if r["category"] in members])
    out["left_out_of_means"] = [] if common is None else [t for t, r in per_trial.items() if _scored(r) and t not in common]
    out["failed"] = {t: r["error"] for t, r in per_trial.items() if "error" in r}
    out["not_scored"] = {
        t: r.get("not_scored_reason", "") for t, r in per_trial.items() if "error" not in r and not r.get("scored", True)
    }
    out["compile_s_total"] = float(sum(r.get("compile_s") or 0.0 for r in records))
    out["solve_s_total"] = float(sum(r.get("solve_s") or 0.0 for r in records))
    out["stage1_failed_frames"] = int(sum(r.get("stage1_failed_frames") or 0 for r in records))
    out["failed_frames"] = int(sum(r.get("failed_frames") or 0 for r in records))
    out["failure_reasons"] = {t: r["failure_reasons"] for t, r in per_trial.items() if r.get("failure_reasons")}
    return out


def summarize_methods(methods: dict[str, dict[str, Any]]) -> list[str]:
    """Summarises every method of an evaluation on the trials that all of them solved and
    scored (:func:`summarize` with ``common``), in place; returns those trials."""
    solved = [{t for t, r in d.get("per_trial", {}).items() if _scored(r)} for d in methods.values()]
    common = set.intersection(*solved) if solved else set()
    order = [t for d in methods.values() for t in d.get("per_trial", {})]
    for d in methods.values():
        d.update(summarize(d.get("per_trial", {}), common))
    return list(dict.fromkeys(t for t in order if t in common))


def _json_safe(x: Any) -> Any:
    """NaN / inf -> None, numpy scalars -> Python, recursively (strict JSON)."""
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    return x


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """``text`` into ``path`` (its folder must exist): temporary sibling, fsync, rename."""
    p = Path(path)
    if not p.parent.is_dir():
        raise InputError(f"folder {str(p.parent)!r} does not exist", p)
    from ddid_jax.io.database import write_bytes_atomic

    return write_bytes_atomic(p, text.encode())


def write_json_atomic(path: str | os.PathLike, obj: Any) -> None:
    """``obj`` as strict JSON (NaN -> null) into ``path``: temporary sibling, fsync, rename."""
    write_text_atomic(path, json.dumps(_json_safe(obj), indent=1, allow_nan=False))


def evaluate(
    db_path: str | os.PathLike,
    protocol: str,
    methods: Sequence[str] | str,
    test_db: str | os.PathLike | None = None,
    trials: Sequence[str] | None = None,
    labels: str = "ground-truth",
    on_event: Callable[[EvalEvent], None] | None = None,
    *,
    json_path: str | os.PathLike | None = None,
    command: str | None = None,
    report_dir: str | os.PathLike | None = None,
    resume: bool = False,
    reference: str = "same-model",
) -> dict[str, Any]:
    """Every method on every test trial under ``protocol``; the DESIGN.md JSON dict.

    Returns ``{"protocol", "labels", "db", "test_db", "trials", "complete", "methods":
    {method: {"overall": {metric: mean}, "per_trial": {trial: {"category", metric: value, ...}},
    "per_category": {...}, "walk+run": {...}, "failed": {trial: reason}, ...}}}``. Metrics that
    are undefined (no frame to average) are None in the JSON. With ``json_path`` the dict is
    written after every trial (``"complete": false`` until the end); with ``report_dir`` the
    Fig. 7-style figure of each trial and ``report.md`` are written as trials finish.

    ``reference`` picks the ground-truth torques (:data:`REFERENCE_TORQUES`). With ``resume``
    (and ``json_path``), the trials that an interrupted evaluation of the same databases,
    protocol, labels, torque reference, methods and trials finished are taken from its JSON instead
    of being solved again (:func:`resumable_records`); the rest is solved as usual, so the
    result equals an uninterrupted run's apart from timings.
    """
    names = check_methods(methods)
    if resume and json_path is None:
        raise InputError("--resume continues the evaluation in --json; give the JSON file")
    say = on_event or (lambda e: None)
    if report_dir is not None:
        from ddid_jax.evaluation import report as report_mod

        report_dir = Path(report_dir)
        report_dir.mkdir(parents=True, exist_ok=True)
    with Evaluation(db_path, protocol, test_db=test_db, labels=labels, on_event=say, reference=reference) as ev:
        tests = ev.test_trials(trials)
        result: dict[str, Any] = {
            "protocol": protocol,
            "command": command,
            "labels": labels,
            "reference_torques": ev.reference,
            "db": str(db_path),
            "test_db": None if test_db is None else str(test_db),
            "trials": tests,
            "complete": False,
            "methods": {m: {"overall": {}, "per_trial": {}} for m in names},
        }
        done = resumable_records(json_path, result) if resume and json_path is not None else {}
        if done:
            say(EvalEvent("prior", f"--resume: {len(done)} of {len(tests)} trial(s) taken from {json_path}"))
        if any(METHODS[m].needs_prior for m in names) and len(done) < len(tests):
            ev.prior_database()
        for i, name in enumerate(tests):
            if name in done:
                for m in names:
                    result["methods"][m]["per_trial"][name] = done[name][m]
                result["common_trials"] = summarize_methods(result["methods"])
                result["complete"] = i == len(tests) - 1
                continue
            outcomes = []
            for m in names:
                say(EvalEvent("start", f"{name}: {m}", name, m, i, len(tests)))
                out = ev.run(name, m)
                outcomes.append(out)
                result["methods"][m]["per_trial"][name] = out.record
                say(EvalEvent("done", outcome_line(out), name, m, i, len(tests), out.record))
            result["common_trials"] = summarize_methods(result["methods"])
            result["prior_build_s"] = ev.prior_build_s
            result["complete"] = i == len(tests) - 1
            if report_dir is not None:
                report_mod.trial_figure(outcomes, report_dir / report_mod.figure_name(name))
                report_mod.write_markdown(result, report_dir)
            if json_path is not None:
                write_json_atomic(json_path, result)
            say(EvalEvent("trial", f"{name} done", name, None, i + 1, len(tests)))
    return _json_safe(result)


def resumable_records(json_path: str | os.PathLike, result: dict[str, Any]) -> dict[str, dict[str, dict]]:
    """``{trial: {method: record}}`` of the trials an interrupted evaluation finished, from its
    JSON: every method of ``result`` has a record of the trial there.

    The JSON must be of the same evaluation as ``result`` (databases, protocol, labels, test
    trials and methods); a missing file resumes nothing.

    Raises:
        InputError: naming the JSON, when it is not an evaluation's JSON or is of another one.
    """
    p = Path(json_path)
    if not p.exists():
        return {}
    try:
        old = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"--resume: cannot be read as an evaluation's JSON ({exc})", str(p)) from None
    if not isinstance(old, dict) or not isinstance(old.get("methods"), dict):
        raise InputError("--resume: is not an evaluation's JSON (no 'methods')", str(p))
    for k in ("protocol", "labels", "reference_torques", "db", "test_db", "trials"):
        if old.get(k) != result[k]:
            raise InputError(f"--resume: is of another evaluation ({k} {old.get(k)!r}, this run's {result[k]!r}); "
                             "give another --json or leave --resume out", str(p))
    if sorted(old["methods"]) != sorted(result["methods"]):
        raise InputError(f"--resume: is of another evaluation (methods {sorted(old['methods'])}, this run's "
                         f"{sorted(result['methods'])})", str(p))
    done: dict[str, dict[str, dict]] = {}
    for name in result["trials"]:
        recs = {m: (old["methods"][m].get("per_trial") or {}).get(name) for m in result["methods"]}
        if all(isinstance(r, dict) for r in recs.values()):
            done[name] = recs
    return done


def outcome_line(out: TrialOutcome) -> str:
    """One line of a trial's outcome: its headline metrics and timings, or why it failed."""
    r = out.record
    if "error" in r:
        return f"{out.trial} {out.method}: failed: {r['error']}"

    def f(k, fmt):
        v = r.get(k)
        return "n/a" if not _finite(v) else format(v, fmt)

    extra = f", stage-1 failed {r['stage1_failed_frames']}" if "stage1_failed_frames" in r else ""
    if r.get("out_of_reach_frames"):
        extra += f", {r['out_of_reach_frames']} frame(s) beyond the database's reach"
    cw = r.get("clip_prior_weight")
    if cw is not None and cw < 1.0:
        extra += (
            f", motion unlike the database (median distance {r.get('query_distance_median', float('nan')):.1f}):"
            f" prior weight x{cw:.3g}"
        )
    if r.get("left_out_features"):
        extra += f", {len(r['left_out_features'])} feature(s) the database does not vary left out"
    if r.get("failed_frames"):
        extra += f"; FAILED {r['failed_frames']} frame(s): " + "; ".join(r.get("failure_reasons") or ["see status"])
    if not r.get("scored", True):
        return (
            f"{out.trial} {out.method}: solved, NOT SCORED ({r.get('not_scored_reason')}); contact labels from the "
            f"kinematics, compile {r['compile_s']:.1f} s, solve {r['solve_s']:.2f} s{extra}"
        )
    return (
        f"{out.trial} {out.method}: grf {f('grf_err_n_per_kg', '.3f')} N/kg, cop {f('cop_err_cm', '.2f')} cm, "
        f"tau_hka {f('tau_hka_rmse_n_m_per_kg', '.3f')} N m/kg, root {f('root_residual_pct_bw', '.2f')} %BW, "
        f"friction {f('friction_violation_frac', '.3f')}, compile {r['compile_s']:.1f} s, solve {r['solve_s']:.2f} s{extra}"
    )
