"""An estimate as OpenSim files, so that OpenSim's own InverseDynamicsTool can check it.

:func:`write_opensim` writes one folder of five files:

=====================  ===========================================================================
``model.osim``         a byte copy of the user's model file, or, for a model whose gravity or
                       segment masses differ from the file (an edit, :func:`edited_model_xml`),
                       the file with those values rewritten
``motion.mot``         time and every coordinate (the model's own, then the coupled ones it
                       follows), ``inDegrees=yes``: degrees for the coordinates OpenSim calls
                       rotational, radians / metres for the others, as OpenSim converts them
``grf.mot``            per foot (``FEET`` order) force ``ground_force_<s>_v[xyz]`` (N), centre
                       of pressure ``ground_force_<s>_p[xyz]`` (m, ground frame) and torque
                       ``ground_torque_<s>_[xyz]`` = the free moment about the vertical (N m)
``external_loads.xml`` an ExternalLoads document: one ExternalForce per foot, applied to the
                       model's foot body (``calcn_r`` / ``calcn_l``), force and point expressed
                       in ground, data from ``grf.mot``
``torques.sto``        the estimate's generalized forces named like OpenSim's ID output:
                       ``<coordinate>_moment`` (rotational) or ``<coordinate>_force``, the root
                       rows (``pelvis_tx_force`` ...) from the root residual
=====================  ===========================================================================

Units follow OpenSim, not our own coordinate kinds: OpenSim calls a coordinate *rotational* only
when a rotation axis of its joint is the coordinate itself (a ``LinearFunction`` of slope 1 in
a ``CustomJoint``, or a pin, gimbal, ball ... joint); a coordinate that drives a rotation
through a spline (the patella's ``knee_angle_r_beta``) is *coupled*. Only rotational columns of
an ``inDegrees=yes`` file are converted by OpenSim, and only rotational coordinates get
``_moment`` in its ID output, so :func:`opensim_motion_types` reads the types from the
``.osim`` the way OpenSim decides them.

The folder is written atomically: a new folder is filled as a temporary sibling and renamed
into place; an existing folder keeps whatever else it holds and has its five files replaced
one by one (each with an atomic rename).
"""

from __future__ import annotations

import os
import shutil
import uuid
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from jaxtyping import Float

from ddid_jax.errors import InputError
from ddid_jax.io.records import FEET
from ddid_jax.io.tables import read_table, write_table
from ddid_jax.model.build import BodyModel

if TYPE_CHECKING:
    from ddid_jax.evaluation.protocols import Estimate

__all__ = ["OPENSIM_FILES", "edited_model_xml", "opensim_motion_types", "read_opensim_table", "write_opensim"]

OPENSIM_FILES: dict[str, str] = {
    "model": "model.osim",
    "motion": "motion.mot",
    "grf": "grf.mot",
    "external_loads": "external_loads.xml",
    "torques": "torques.sto",
}
"""The files of an export folder, by role (the names ``../shared/tools/osim_check.py`` reads)."""

# Motion types of the coordinates of OpenSim's fixed joints, in their coordinate order.
_FIXED_JOINT_TYPES: dict[str, str] = {
    "PinJoint": "R", "UniversalJoint": "RR", "GimbalJoint": "RRR", "BallJoint": "RRR",
    "EllipsoidJoint": "RRR", "SliderJoint": "T", "PlanarJoint": "RTT", "FreeJoint": "RRRTTT",
    "WeldJoint": "",
}
_AXES = ("rotation1", "rotation2", "rotation3", "translation1", "translation2", "translation3")
_TYPE_NAMES = {"R": "rotational", "T": "translational", "C": "coupled", "U": "undefined"}


# ------------------------------------------------------------------------------------------------
# The .osim: bodies, coordinates and OpenSim's motion types
# ------------------------------------------------------------------------------------------------
def _words(el: ET.Element | None) -> list[str]:
    return [] if el is None or el.text is None else el.text.split()


def _axis_function(axis: ET.Element) -> ET.Element | None:
    """The function element of a TransformAxis (OpenSim 4: ``<X name="function">``; 3.x:
    ``<function><X/></function>``)."""
    for child in axis:
        if child.get("name") == "function":
            return child
        if child.tag == "function":
            return next(iter(child), None)
    return None


def _pure_axis(axis: ET.Element) -> bool | None:
    """Whether the axis displacement is its coordinate, up to sign (a ``LinearFunction`` of slope
    +1 or -1). An axis without a function counts as pure when it has one coordinate (OpenSim
    gives it the default ``LinearFunction(1, 0)`` when it connects the joint, before a tool
    initialises the model again) and is skipped (None) otherwise."""
    fn = _axis_function(axis)
    if fn is None:
        return True if len(_words(axis.find("coordinates"))) == 1 else None
    if fn.tag != "LinearFunction":
        return False
    coefficients = _words(fn.find("coefficients"))
    try:
        return bool(coefficients) and abs(float(coefficients[0])) == 1.0
    except ValueError:
        return False


def _custom_joint_types(joint: ET.Element) -> dict[str, str]:
    """OpenSim 4's ``CustomJoint::constructCoordinates``: over the axes in transform order
    (rotation1-3, translation1-3), an axis that is the coordinate itself makes it rotational
    (j < 3) or translational; any other axis it drives makes it coupled unless an earlier axis
    already made it pure."""
    axes = {a.get("name"): a for a in joint.iter("TransformAxis")}
    types: dict[str, str] = {}
    for j, name in enumerate(_AXES):
        axis = axes.get(name)
        if axis is None:
            continue
        pure = _pure_axis(axis)
        for c in _words(axis.find("coordinates")):
            if pure is None:
                continue
            if pure:
                types[c] = "R" if j < 3 else "T"
            else:
                types.setdefault(c, "C")
    return types


def _read_osim(path: Path) -> tuple[set[str], dict[str, str]]:
    """Body names and ``{coordinate: motion type letter}`` of an ``.osim`` file."""
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as e:
        raise InputError(f"cannot be read as an OpenSim model ({e})", path) from None
    bodies = {b.get("name") for b in root.iter("Body") if b.get("name")}
    types: dict[str, str] = {}
    for el in root.iter():
        if el.tag == "CustomJoint":
            axis_types = _custom_joint_types(el)
            for c in [c.get("name") for c in el.iter("Coordinate") if c.get("name")] + list(axis_types):
                types[c] = axis_types.get(c, "U")
        elif el.tag in _FIXED_JOINT_TYPES:
            coords = [c.get("name") for c in el.iter("Coordinate") if c.get("name")]
            for c, letter in zip(coords, _FIXED_JOINT_TYPES[el.tag]):
                types[c] = letter
    return bodies, types


def opensim_motion_types(model_file: str | Path) -> dict[str, str]:
    """Each coordinate's motion type as OpenSim 4 decides it from the ``.osim`` file.

    Returns:
        ``{coordinate: "rotational" | "translational" | "coupled" | "undefined"}`` (undefined:
        a coordinate of a custom joint that no axis with a function uses). Rotational coordinates
        are the ones OpenSim reads in degrees from an ``inDegrees=yes`` file and names
        ``<coordinate>_moment`` in its inverse dynamics output; the others are read unconverted
        and named ``<coordinate>_force``.

    Raises:
        InputError: the file is not readable XML.
    """
    return {c: _TYPE_NAMES[t] for c, t in _read_osim(Path(model_file))[1].items()}


# ------------------------------------------------------------------------------------------------
# Reading a table back
# ------------------------------------------------------------------------------------------------
def read_opensim_table(path: str | Path) -> tuple[list[str], Float[np.ndarray, "T C"]]:
    """The column labels (``time`` first) and values of an OpenSim ``.mot`` / ``.sto`` file.

    Header-tolerant like ``../shared/tools/osim_check.py``: everything up to ``endheader`` is
    skipped, the next non-blank line gives the labels, values are not unit-converted.

    Raises:
        InputError: no such file, no ``endheader``, a ragged or non-numeric row.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError("no such OpenSim table file", p)
    lines = p.read_text(encoding="utf-8", errors="replace").splitlines()
    end = next((i for i, ln in enumerate(lines) if ln.strip().lower() == "endheader"), None)
    if end is None:
        raise InputError("has no 'endheader' line, so it is not an OpenSim .mot/.sto table", p)
    rest = [(i + 1, ln.split()) for i, ln in enumerate(lines[end + 1:], start=end + 1) if ln.strip()]
    if not rest:
        raise InputError("has no column-label line after 'endheader'", p)
    labels = rest[0][1]
    rows = []
    for line_no, vals in rest[1:]:
        if len(vals) != len(labels):
            raise InputError(f"line {line_no} has {len(vals)} values for {len(labels)} column labels", p)
        try:
            rows.append([float(v) for v in vals])
        except ValueError:
            raise InputError(f"line {line_no} has a non-numeric value", p) from None
    return labels, np.array(rows, dtype=np.float64).reshape(len(rows), len(labels))


# ------------------------------------------------------------------------------------------------
# Checks of the inputs
# ------------------------------------------------------------------------------------------------
def _model_file(model_file: str | Path | None, model: BodyModel) -> Path:
    source = str(model.spec.source or "")
    if not source.lower().endswith(".osim"):
        raise InputError(
            f"OpenSim export needs the model's .osim file, and model {model.name!r} was built "
            f"without one ({source or 'no source'})"
        )
    path = Path(source if model_file is None else model_file)
    if not path.is_file():
        raise InputError("no such OpenSim model file" if not path.exists() else "the model file is not a file", path)
    if path.suffix.lower() != ".osim":
        raise InputError("is not an OpenSim model (.osim) file", path)
    return path


def _check_model_matches(path: Path, model: BodyModel) -> tuple[dict[str, str], tuple[str, str]]:
    """OpenSim motion types of the model's coordinates and the names of its two foot bodies,
    checked against the file (a wrong or edited file would make OpenSim's check meaningless)."""
    bodies, types = _read_osim(path)
    names = list(model.coordinate_names) + list(model.dependent_names)
    missing = [c for c in names if c not in types]
    if missing:
        raise InputError(f"has no coordinate(s) {missing[:5]} of the model {model.name!r}; is it the model's file?", path)
    feet = tuple(model.body_names[f.body_id] for f in model.feet)
    if any(b not in bodies for b in feet):
        raise InputError(f"has no foot body {[b for b in feet if b not in bodies]} of the model {model.name!r}", path)
    return types, feet  # type: ignore[return-value]


def _body_inertials(model: BodyModel) -> dict[str, tuple[float, np.ndarray, np.ndarray]]:
    """Each body's mass (kg), centre of mass (m) and inertia about it ``(xx yy zz xy xz yz)``
    (kg m^2) in its OpenSim body frame ``B``, from the model's current (possibly edited) MuJoCo
    parameters: the inverse of the spec's ``M = child_pos + R(child_quat) B`` placement."""
    from ddid_jax.model.build import quat_to_mat

    mx = model.mjx_model
    mass, ipos = np.asarray(mx.body_mass, np.float64), np.asarray(mx.body_ipos, np.float64)
    iquat, inertia = np.asarray(mx.body_iquat, np.float64), np.asarray(mx.body_inertia, np.float64)
    out = {}
    for b in model.spec.bodies:
        i = model.body_id(b.name)
        r_i = quat_to_mat(iquat[i])
        i_m = (r_i * inertia[i]) @ r_i.T
        r_mb = quat_to_mat(b.child_quat)
        com = r_mb.T @ (ipos[i] - np.asarray(b.child_pos, np.float64))
        i_b = r_mb.T @ i_m @ r_mb
        out[b.name] = (float(mass[i]), com, np.array([i_b[0, 0], i_b[1, 1], i_b[2, 2], i_b[0, 1], i_b[0, 2], i_b[1, 2]]))
    return out


def _edited_bodies(model: BodyModel) -> dict[str, tuple[float, np.ndarray, np.ndarray]]:
    """The bodies whose mass, centre of mass or inertia differ from the model's file (an edit:
    an added load, fitted segment masses)."""
    now = _body_inertials(model)
    out = {}
    for b in model.spec.bodies:
        m, c, i = now[b.name]
        scale = max(1e-9, abs(b.mass))
        if (abs(m - b.mass) > 1e-9 * scale or not np.allclose(c, b.com, rtol=0, atol=1e-9)
                or not np.allclose(i, b.inertia, rtol=1e-9, atol=1e-12)):
            out[b.name] = now[b.name]
    return out


def _numbers(x) -> str:
    return " ".join(repr(float(v)) for v in np.atleast_1d(x))


def edited_model_xml(model_path: str | Path, model: BodyModel) -> str | None:
    """The ``.osim`` of ``model_path`` with ``model``'s gravity and the mass, centre of mass and
    inertia of every body that differs from the file (:meth:`BodyModel.with_added_mass`, fitted
    masses), or None when nothing differs (the file can be copied as it is). Only the
    ``<gravity>`` of the model and the ``<mass>``, ``<mass_center>`` and ``<inertia>`` of the
    changed bodies are rewritten; the rest of the document is kept (comments aside)."""
    path = Path(model_path)
    bodies = _edited_bodies(model)
    g_file = np.asarray(model.spec.gravity, np.float64)
    g_new = np.asarray(model.gravity, np.float64)
    new_gravity = not np.allclose(g_new, g_file, rtol=1e-12, atol=1e-12)
    if not bodies and not new_gravity:
        return None
    try:
        tree = ET.parse(path)
    except ET.ParseError as e:
        raise InputError(f"is not a readable OpenSim model ({e})", path) from None
    root = tree.getroot()
    osim_model = root.find("Model")
    if osim_model is None:
        raise InputError("has no <Model> element", path)
    if new_gravity:
        g = osim_model.find("gravity")
        if g is None:
            g = ET.SubElement(osim_model, "gravity")
        g.text = _numbers(g_new)
    by_name = {el.get("name"): el for el in osim_model.iter("Body")}
    for name, (m, com, inertia) in bodies.items():
        el = by_name.get(name)
        if el is None:
            raise InputError(f"has no <Body name={name!r}> for the edited segment", path)
        for tag, value in (("mass", m), ("mass_center", com), ("inertia", inertia)):
            sub = el.find(tag)
            if sub is None:
                if tag == "inertia" and el.find("inertia_xx") is not None:
                    raise InputError("uses the OpenSim 3 inertia layout (inertia_xx ...); open and save it in OpenSim 4 first", path)
                sub = ET.SubElement(el, tag)
            sub.text = _numbers(value)
    return '<?xml version="1.0" encoding="UTF-8" ?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def _finite(name: str, x: np.ndarray, time: np.ndarray) -> None:
    bad = ~np.isfinite(x)
    if bad.any():
        frame = int(np.argwhere(bad)[0][0])
        raise InputError(f"{name} is not finite at frame {frame} (time {time[frame]:.6g} s)")


def _held(cop: np.ndarray, valid: np.ndarray, floor: float) -> np.ndarray:
    """``cop`` (T, 3) with the rows where ``valid`` is False replaced by the last valid row (the
    first valid one before it; the floor point under the origin when there is none)."""
    if valid.all():
        return cop
    if not valid.any():
        out = np.zeros_like(cop)
        out[:, 1] = floor
        return out
    idx = np.where(valid, np.arange(len(valid)), -1)
    idx = np.maximum.accumulate(idx)
    idx[idx < 0] = int(np.argmax(valid))
    return cop[idx]


# ------------------------------------------------------------------------------------------------
# The files
# ------------------------------------------------------------------------------------------------
def _dependent_values(model: BodyModel, q: np.ndarray) -> np.ndarray:
    """(T, nd) values of the coupled coordinates that follow ``q`` (the model's couplers)."""
    if not model.dependent_names:
        return np.zeros((q.shape[0], 0))
    import jax
    import jax.numpy as jnp

    full = jax.vmap(model.cmap.all_coordinates)(jnp.asarray(q, jnp.float64))
    return np.asarray(full, np.float64)[:, model.nc:]


def _grf_columns() -> list[str]:
    cols = []
    for s in FEET:
        cols += [f"ground_force_{s}_v{a}" for a in "xyz"]
        cols += [f"ground_force_{s}_p{a}" for a in "xyz"]
        cols += [f"ground_torque_{s}_{a}" for a in "xyz"]
    return cols


def _external_loads_xml(feet: tuple[str, str], datafile: str) -> str:
    doc = ET.Element("OpenSimDocument", Version="40000")
    loads = ET.SubElement(doc, "ExternalLoads", name="external_loads")
    objects = ET.SubElement(loads, "objects")
    for s, body in zip(FEET, feet):
        ef = ET.SubElement(objects, "ExternalForce", name=f"{'Right' if s == 'r' else 'Left'}_GRF")
        for tag, text in (
            ("appliesForce", "true"),
            ("applied_to_body", body),
            ("force_expressed_in_body", "ground"),
            ("point_expressed_in_body", "ground"),
            ("force_identifier", f"ground_force_{s}_v"),
            ("point_identifier", f"ground_force_{s}_p"),
            ("torque_identifier", f"ground_torque_{s}_"),
            ("data_source_name", datafile),
        ):
            ET.SubElement(ef, tag).text = text
    ET.SubElement(loads, "groups")
    ET.SubElement(loads, "datafile").text = datafile
    ET.indent(doc, space="\t")
    return '<?xml version="1.0" encoding="UTF-8" ?>\n' + ET.tostring(doc, encoding="unicode") + "\n"


def _write_files(tmp: Path, model_path: Path, model: BodyModel, time: np.ndarray, q: np.ndarray,
                 estimate: "Estimate", types: dict[str, str], feet: tuple[str, str]) -> None:
    edited = edited_model_xml(model_path, model)
    if edited is None:
        shutil.copyfile(model_path, tmp / OPENSIM_FILES["model"])
    else:
        (tmp / OPENSIM_FILES["model"]).write_text(edited, encoding="utf-8")

    names = list(model.coordinate_names) + list(model.dependent_names)
    values = np.concatenate([q, _dependent_values(model, q)], axis=1)
    degrees = np.array([types[c] == "R" for c in names])
    values = np.where(degrees, np.rad2deg(values), values)
    write_table(tmp / OPENSIM_FILES["motion"], time=time, columns=names, data=values, in_degrees=True, name="Coordinates")

    force = np.asarray(estimate.force, np.float64)
    cop = np.asarray(estimate.cop, np.float64)
    free_moment = np.asarray(estimate.free_moment, np.float64)
    up = np.zeros(3)
    up[model.up_axis] = 1.0
    floor = np.asarray(estimate.cop_height, np.float64)
    per_foot = []
    for k in range(len(FEET)):
        per_foot += [force[:, k], _held(cop[:, k], np.isfinite(cop[:, k]).all(axis=1), float(floor[k])),
                     free_moment[:, k, None] * up]
    write_table(tmp / OPENSIM_FILES["grf"], time=time, columns=_grf_columns(), data=np.concatenate(per_foot, axis=1),
                in_degrees=False, name=OPENSIM_FILES["grf"])

    (tmp / OPENSIM_FILES["external_loads"]).write_text(_external_loads_xml(feet, OPENSIM_FILES["grf"]), encoding="utf-8")

    actuated = {c: j for j, c in enumerate(estimate.coordinate_names)}
    root = {model.coordinate_names[i]: j for j, i in enumerate(model.root_index)}
    tau, residual = np.asarray(estimate.tau, np.float64), np.asarray(estimate.root_residual, np.float64)
    cols, data = [], []
    for c in model.coordinate_names:
        if c in root:
            data.append(residual[:, root[c]])
        elif c in actuated:
            data.append(tau[:, actuated[c]])
        else:
            continue
        cols.append(c + ("_moment" if types[c] == "R" else "_force"))
    write_table(tmp / OPENSIM_FILES["torques"], time=time, columns=cols, data=np.stack(data, axis=1),
                in_degrees=False, name="Inverse Dynamics Generalized Forces")


def write_opensim(
    folder: str | Path,
    model_file: str | Path | None,
    model: BodyModel,
    time: Float[np.ndarray, " T"],
    q: Float[np.ndarray, "T nc"],
    estimate: "Estimate",
    accelerations: Float[np.ndarray, "T nc"] | None = None,
) -> dict[str, Path]:
    """Write ``estimate`` of the motion ``q`` as OpenSim files (module docstring) in ``folder``.

    Args:
        folder: the export folder; created (its parent must exist), or, when it exists, its
            five files are replaced and anything else in it is left alone.
        model_file: the model's ``.osim`` (copied byte for byte); None: the file the model was
            imported from.
        model: the :class:`~ddid_jax.model.build.BodyModel` imported from that file.
        time: (T,) s, strictly increasing.
        q: (T, nc) the model's coordinates in ``model.coordinate_names`` order, rad / m.
        estimate: a :class:`~ddid_jax.evaluation.protocols.Estimate` of the same T frames
            (contact per foot, ``tau`` on its ``coordinate_names``, the root residual).
        accelerations: (T, nc) the accelerations ``estimate``'s torques were computed with, when
            they are not the quintic spline's of ``q`` (OpenSim's ID tool's; the importer's
            derivatives are): ``motion.mot`` then holds the least change of ``q`` whose spline
            has them at frames 1 .. T-2 (:func:`ddid_jax.kinematics.spline_matched_samples`;
            micro-radians), so that OpenSim's inverse dynamics reproduces the torques. The
            editor's central differences are such accelerations.

    Returns:
        ``{role: path}`` for the roles of :data:`OPENSIM_FILES`.

    Raises:
        InputError: a model built without an ``.osim`` (``skeleton44``), a file that is not the
            model's (coordinates, foot bodies, masses or gravity differ), a folder path that is a
            file, shapes that disagree, non-finite kinematics or loads.
    """
    if not isinstance(model, BodyModel):
        raise InputError(f"model must be a BodyModel, got {type(model).__name__}")
    model_path = _model_file(model_file, model)
    types, feet = _check_model_matches(model_path, model)

    t = np.asarray(time, np.float64)
    qq = np.asarray(q, np.float64)
    if t.ndim != 1 or t.shape[0] < 1:
        raise InputError(f"time must be a (T,) array with T >= 1, got shape {t.shape}")
    n = t.shape[0]
    if qq.shape != (n, model.nc):
        raise InputError(f"q must have shape (T, nc) = ({n}, {model.nc}) in the model's coordinate order, got {qq.shape}")
    _finite("time", t, np.arange(n, dtype=float))
    if (np.diff(t) <= 0).any():
        raise InputError(f"time is not increasing at frame {int(np.argmax(np.diff(t) <= 0)) + 1}")
    _finite("q", qq, t)
    if accelerations is not None:
        from ddid_jax.kinematics import spline_matched_samples

        acc = np.asarray(accelerations, np.float64)
        if acc.shape != qq.shape:
            raise InputError(f"accelerations must have the motion's shape {qq.shape}, got {acc.shape}")
        _finite("accelerations", acc, t)
        qq = spline_matched_samples(t, qq, acc)
    if estimate.n_frames != n:
        raise InputError(f"the estimate has {estimate.n_frames} frames and the motion {n}")
    names = tuple(estimate.coordinate_names)
    root_names = {model.coordinate_names[i] for i in model.root_index}
    unknown = [c for c in names if c not in model.coordinate_names or c in root_names]
    if unknown:
        raise InputError(f"estimate torques name {unknown[:5]}, which are not actuated coordinates of the model {model.name!r}")
    if np.shape(estimate.tau) != (n, len(names)):
        raise InputError(f"estimate.tau has shape {np.shape(estimate.tau)}, expected ({n}, {len(names)}) for its coordinate_names")
    if np.shape(estimate.root_residual) != (n, len(model.root_index)):
        raise InputError(f"estimate.root_residual has shape {np.shape(estimate.root_residual)}, expected ({n}, {len(model.root_index)})")
    _finite("estimate.tau", np.asarray(estimate.tau, np.float64), t)
    _finite("estimate.root_residual", np.asarray(estimate.root_residual, np.float64), t)
    _finite("estimate.force", np.asarray(estimate.force, np.float64), t)
    _finite("estimate.free_moment", np.asarray(estimate.free_moment, np.float64), t)
    cop = np.asarray(estimate.cop, np.float64)
    loaded_nan = ~np.isfinite(cop).all(axis=-1) & (np.abs(np.asarray(estimate.force, np.float64)).sum(axis=-1) > 0)
    if loaded_nan.any():
        frame, foot = (int(x) for x in np.argwhere(loaded_nan)[0])
        raise InputError(
            f"estimate.cop of foot {FEET[foot]!r} is not finite at frame {frame} (time {t[frame]:.6g} s) "
            "where it carries a force"
        )

    out = Path(folder)
    if out.exists() and not out.is_dir():
        raise InputError("is not a folder: the OpenSim export needs a folder path", out)
    if not out.parent.is_dir():
        raise InputError(f"folder {str(out.parent)!r} does not exist", out)
    tmp = out.with_name(f".{out.name}.{uuid.uuid4().hex[:12]}.tmp")
    tmp.mkdir()
    try:
        _write_files(tmp, model_path, model, t, qq, estimate, types, feet)
        if out.is_dir():
            for name in OPENSIM_FILES.values():
                os.replace(tmp / name, out / name)
            tmp.rmdir()
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {role: out / name for role, name in OPENSIM_FILES.items()}
