"""The result files of ``ddid solve``, ``ddid estimate``, ``ddid edit`` and ``ddid filter``, read
back as one thing, and their export to OpenSim (``ddid export``).

Every result file is HDF5 with a ``format`` attribute (``ddid_jax.solve``, ``ddid_jax.estimate``,
``ddid_jax.edit``) and, from version 2, what is needed to rebuild the motion and the body that
its torques belong to without the database or the input files:

================  =============================================================================
``time`` (T,)     s
``q`` (T, nc)     the motion the torques are of, on ``coordinate_names`` (the trial's; an
                  edit's or filter's edited motion; spacetime's optimised one is
                  ``q_optimised``, which :func:`read_result` takes instead)
``qdd`` (T, nc)   the accelerations the torques were computed with (the importer's spline
                  derivatives, the editor's central differences, spacetime's B-spline's)
``cop_height``    (2,) the floor height under each foot (the COP's ground-frame y)
``body/``         the body model: attribute ``spec`` (:func:`ddid_jax.model.spec.spec_to_json`;
                  its ``source`` names the ``.osim`` it came from) and the physical parameters
                  it was solved with: ``gravity`` (3,) and the segments' ``body_mass``,
                  ``body_ipos``, ``body_inertia``, ``body_iquat`` (MuJoCo's conventions), so
                  an edit's gravity and added masses come back exactly
================  =============================================================================

plus the contact ``chi`` (T, 2, 6), ``tau`` on ``actuated_names`` and ``root_residual``, which
every version has, and, from a data-driven ``ddid solve``, the posterior standard deviations
``chi_std`` (T, 2, 6) and ``tau_std`` (T, na) (:mod:`ddid_jax.solver.uncertainty`). :func:`write_body` writes the ``body/`` group; :func:`read_result` returns
a :class:`StoredResult`; :func:`export_opensim` writes the five OpenSim files of
:func:`ddid_jax.io.opensim_export.write_opensim` from a result file.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ddid_jax.errors import InputError
from ddid_jax.model.build import BodyModel

__all__ = ["RESULT_FORMATS", "StoredResult", "export_opensim", "read_result", "write_body", "write_motion_result"]

RESULT_FORMATS: dict[str, str] = {
    "ddid_jax.solve": "ddid solve",
    "ddid_jax.estimate": "ddid estimate",
    "ddid_jax.edit": "ddid edit / ddid filter",
}
"""The result file formats, by their ``format`` attribute, and the command that writes each."""

_BODY_ARRAYS = ("body_mass", "body_ipos", "body_inertia", "body_iquat")


def write_body(f: h5py.File, model: BodyModel) -> None:
    """The ``body/`` group of a result file (module docstring): ``model``'s spec and its
    physical parameters as they are (an edited model's gravity and masses included)."""
    from ddid_jax.model.spec import spec_to_json

    g = f.create_group("body")
    g.attrs["spec"] = spec_to_json(model.spec)
    g["gravity"] = np.asarray(model.mjx_model.opt.gravity, np.float64)
    for name in _BODY_ARRAYS:
        g[name] = np.asarray(getattr(model.mjx_model, name), np.float64)


def _read_body(g: h5py.Group) -> BodyModel:
    from ddid_jax.model.build import build_model
    from ddid_jax.model.spec import spec_from_json

    model = build_model(spec_from_json(str(g.attrs["spec"])))
    arrays = {name: np.asarray(g[name], np.float64) for name in (*_BODY_ARRAYS, "gravity")}
    for name, a in arrays.items():
        want = (3,) if name == "gravity" else np.shape(getattr(model.mjx_model, name))
        if a.shape != want:
            raise InputError(f"the result's body/{name} has shape {a.shape}, its model's {want}: the file is damaged")
        if not np.isfinite(a).all() or (name == "body_mass" and (a < 0).any()):
            raise InputError(f"the result's body/{name} is not finite (or a mass is negative): the file is damaged")
    model = model.with_segments(mass=arrays["body_mass"], ipos=arrays["body_ipos"], inertia=arrays["body_inertia"],
                                iquat=arrays["body_iquat"])
    return model.with_gravity(arrays["gravity"])


@dataclasses.dataclass(frozen=True, eq=False)
class StoredResult:
    """A result file read back (:func:`read_result`).

    Attributes:
        path: the file.
        kind: its ``format`` attribute (a key of :data:`RESULT_FORMATS`).
        model: the body the torques belong to, with the physical parameters it was solved
            with (an edit's gravity and masses).
        time: (T,) s.
        q: (T, nc) the motion on ``model.coordinate_names``.
        qdd: (T, nc) the accelerations the torques were computed with.
        estimate: contact, torques and root residual as the package's one result type
            (:class:`~ddid_jax.evaluation.protocols.Estimate`).
        attrs: the file's attributes (method, trial, summary ...).
        input_q, input_estimate: an edit's or filter's input motion and its data-driven contact
            under the edited physics (None for the other results).
    """

    path: Path
    kind: str
    model: BodyModel
    time: np.ndarray
    q: np.ndarray
    qdd: np.ndarray
    estimate: Any
    attrs: dict[str, Any]
    input_q: np.ndarray | None = None
    input_estimate: Any = None


def _dataset(f: h5py.File, name: str, path: Path, shape: tuple[int | None, ...], nan_ok: bool = False) -> np.ndarray:
    """A dataset of the given shape (None: any length), finite (``nan_ok``: NaN allowed, for the
    bands of frames whose posterior could not be computed; never +-inf)."""
    if name not in f:
        raise InputError(f"the result file has no {name!r}: it is damaged, or not a complete result", path)
    a = np.asarray(f[name])
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
        raise InputError(f"the result's {name!r} has shape {a.shape}, expected {shape}", path)
    if a.dtype.kind == "f" and not (np.isfinite(a) | (nan_ok & np.isnan(a))).all():
        raise InputError(f"the result's {name!r} is not finite everywhere", path)
    if a.dtype.kind == "f" and nan_ok and (a[np.isfinite(a)] < 0).any():
        raise InputError(f"the result's {name!r} has negative standard deviations", path)
    return a


def read_result(path: str | Path) -> StoredResult:
    """Read a result file of ``ddid solve``, ``estimate``, ``edit`` or ``filter`` (module docstring).

    Raises:
        InputError: not a file, not HDF5, not one of :data:`RESULT_FORMATS`, a file written
            before version 2 (no ``body/``: solve or edit it again), or a damaged file (missing
            datasets, shapes that disagree, non-finite values).
    """
    from ddid_jax.evaluation.protocols import Estimate

    p = Path(path)
    if not p.is_file():
        raise InputError("no such result file" if not p.exists() else "the result is not a file", p)
    try:
        f = h5py.File(p, "r")
    except OSError as exc:
        raise InputError(f"not an HDF5 result file ({exc})", p) from None
    with f:
        kind = str(f.attrs.get("format", ""))
        if kind not in RESULT_FORMATS:
            known = ", ".join(f"{k} ({v})" for k, v in RESULT_FORMATS.items())
            raise InputError(f"not a ddid_jax result file (format {kind or 'missing'!r}; known: {known})", p)
        if "body" not in f:
            raise InputError(
                f"this {RESULT_FORMATS[kind]} result was written by an earlier version of ddid_jax, which did not "
                "store the body model and motion: run the command again to export it", p)
        try:
            model = _read_body(f["body"])
        except InputError as exc:
            raise InputError(str(exc), p) from None
        except (KeyError, ValueError, TypeError, AttributeError) as exc:
            raise InputError(f"the result's body/ group is damaged ({type(exc).__name__}: {exc})", p) from None
        time = _dataset(f, "time", p, (None,))
        n = time.shape[0]
        if n < 3 or (np.diff(time) <= 0).any():
            raise InputError(f"the result's time has {n} frames" + ("" if n < 3 else " and is not increasing")
                             + ": a result needs 3 or more frames in time order", p)
        motion = "q_optimised" if "q_optimised" in f else "q"
        q = _dataset(f, motion, p, (n, model.nc))
        qdd = _dataset(f, "qdd_optimised" if motion == "q_optimised" else "qdd", p, (n, model.nc))
        if "actuated_names" not in f:
            raise InputError("the result file has no 'actuated_names': it is damaged, or not a complete result", p)
        names = tuple(str(x.decode() if isinstance(x, bytes) else x) for x in np.asarray(f["actuated_names"]))
        unknown = [c for c in names if c not in model.coordinate_names]
        if unknown:
            raise InputError(f"the result's torques name {unknown[:3]}, which its body does not have", p)
        chi = _dataset(f, "chi", p, (n, 2, 6))
        tau = _dataset(f, "tau", p, (n, len(names)))
        root = _dataset(f, "root_residual", p, (n, len(model.root_index)))
        cop_height = _dataset(f, "cop_height", p, (2,))
        chi_std = _dataset(f, "chi_std", p, (n, 2, 6), nan_ok=True) if "chi_std" in f else None
        tau_std = _dataset(f, "tau_std", p, (n, len(names)), nan_ok=True) if "tau_std" in f else None
        attrs = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in f.attrs.items()}
        input_q = input_est = None
        if "input_q" in f and "input_chi" in f:
            input_q = _dataset(f, "input_q", p, (n, model.nc))
            input_est = Estimate(chi=_dataset(f, "input_chi", p, (n, 2, 6)), tau=_dataset(f, "input_tau", p, (n, len(names))),
                                 root_residual=np.zeros_like(root), method="input", coordinate_names=names,
                                 cop_height=cop_height)
    est = Estimate(chi=chi, tau=tau, root_residual=root, method=str(attrs.get("method", RESULT_FORMATS[kind])),
                   coordinate_names=names, cop_height=cop_height, chi_std=chi_std, tau_std=tau_std)
    return StoredResult(path=p, kind=kind, model=model, time=time, q=q, qdd=qdd, estimate=est, attrs=attrs,
                        input_q=input_q, input_estimate=input_est)


def export_opensim(
    result: str | Path | StoredResult,
    folder: str | Path,
    model_file: str | Path | None = None,
) -> dict[str, Path]:
    """OpenSim files of a result (``ddid export --result R.h5 --opensim DIR``): the model (with the
    result's gravity and segment masses written in when they are not the file's), the motion,
    per-foot GRF, COP and free moment with their ExternalLoads, and the torques under OpenSim's
    ID column names (:func:`ddid_jax.io.opensim_export.write_opensim`; the same five file names
    as ``ddid edit --opensim``). ``motion.mot`` holds the samples whose quintic spline (OpenSim's
    ID tool's) has the accelerations the torques were computed with.

    Args:
        result: a result file, or one read by :func:`read_result`.
        folder: the export folder (created; an existing one has its five files replaced).
        model_file: the model's ``.osim`` when the one the result names (its body's source)
            has moved.

    Raises:
        InputError: an unreadable result (:func:`read_result`), a body without an ``.osim``
            (``skeleton44``), a model file that is not the result's model.
    """
    from ddid_jax.io.opensim_export import write_opensim

    r = result if isinstance(result, StoredResult) else read_result(result)
    return write_opensim(folder, model_file, r.model, r.time, r.q, r.estimate, accelerations=r.qdd)


def write_motion_result(
    path: str | Path,
    model: BodyModel,
    time: np.ndarray,
    q: np.ndarray,
    chi: np.ndarray,
    *,
    method: str = "ground truth",
    trial: str | None = None,
) -> Path:
    """A motion with a contact of its own (a synthetic motion's ground truth, a measured trial's
    plates) as a result file (``ddid_jax.estimate`` format, version 2), so that ``ddid render``
    and ``ddid export`` take it like any solve: the torques and root residual are the host
    inverse dynamics of ``q`` (the paper's differences, uniform ``time``) with the contact
    ``chi`` (T, 2, 6) on the floor ``y = 0``."""
    import h5py

    from ddid_jax.dynamics import host
    from ddid_jax.dynamics.wrench import chi_to_wrench
    from ddid_jax.io.database import atomic_write
    from ddid_jax.io.records import CHI_FIELDS, FEET
    from ddid_jax.kinematics import check_uniform, finite_differences

    t = np.asarray(time, np.float64)
    qq = np.asarray(q, np.float64)
    c = np.asarray(chi, np.float64)
    if qq.shape != (t.shape[0], model.nc) or c.shape != (t.shape[0], 2, 6):
        raise InputError(f"q {qq.shape} and chi {c.shape} must be (T, {model.nc}) and (T, 2, 6) for T = {t.shape[0]}")
    qd, qdd = finite_differences(qq, check_uniform(t))
    w = chi_to_wrench(c, np.zeros(2), xp=np)
    gen = host.generalized_forces(model, qq, qd, qdd, w.force, w.cop, w.free_moment)

    def fill(f: h5py.File) -> None:
        f.attrs.update({"format": "ddid_jax.estimate", "version": 2, "chi_fields": list(CHI_FIELDS), "feet": list(FEET),
                        "method": method})
        if trial:
            f.attrs["trial"] = trial
        f["time"], f["q"], f["qdd"], f["chi"] = t, qq, qdd, c
        f["coordinate_names"] = np.array(list(model.coordinate_names), dtype=h5py.string_dtype())
        f["tau"] = gen[:, list(model.actuated_index)]
        f["actuated_names"] = np.array([model.coordinate_names[i] for i in model.actuated_index],
                                       dtype=h5py.string_dtype())
        f["root_residual"] = gen[:, list(model.root_index)]
        f["cop_height"] = np.zeros(2)
        write_body(f, model)

    p = Path(path)
    atomic_write(p, fill)
    return p

