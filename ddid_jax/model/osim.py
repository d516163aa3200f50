"""OpenSim ``.osim`` (format 4.x) -> :class:`~ddid_jax.model.spec.ModelSpec`.

Only what rigid-body dynamics needs is read: the ``BodySet`` (mass, mass_center, inertia), the
``JointSet`` (joint frames, coordinates and spatial transforms) and the
``CoordinateCouplerConstraint``\\ s. Muscles, markers, geometry meshes and other constraints are
ignored.

Joint types and how they map (``F`` the joint's parent frame, ``M`` its child frame):

* ``CustomJoint``: the six ``TransformAxis`` of its ``SpatialTransform``; rotations 1-3 are
  applied as successive body-fixed rotations, then translations 1-3 along axes fixed in ``F``
  (Simbody's ``FunctionBased`` mobilizer). Each axis's function of its coordinate is kept exactly.
* ``PinJoint``: rotation about ``F``'s z axis. ``SliderJoint``: translation along x.
  ``UniversalJoint``: rotations about x then y. ``GimbalJoint`` and ``BallJoint``: x-y-z body-fixed
  rotations. ``FreeJoint``: x-y-z body-fixed rotations and translations along ``F``'s axes.
  ``WeldJoint``: no motion.
* Anything else (``EllipsoidJoint``, ``PlanarJoint``, ``ScapulothoracicJoint``, reversed joints,
  axes driven by several coordinates) raises :class:`~ddid_jax.errors.ModelError` naming the
  joint.

Coupled coordinates (``CoordinateCouplerConstraint`` with one independent coordinate, such as the
``knee_angle_r_beta`` of the patella) become dependent coordinates that follow their constraint
exactly; they are not inputs of the model.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ddid_jax.constants import STANDARD_GRAVITY
from ddid_jax.errors import ModelError
from ddid_jax.model.build import BodyModel, build_model, mat_to_quat
from ddid_jax.model.feet import TOE_EXTENSION, osim_contact_points  # noqa: F401  (TOE_EXTENSION: re-exported)
from ddid_jax.model.spec import (
    AxisSpec,
    BodySpec,
    CoordinateSpec,
    FootSpec,
    Function1D,
    GeomSpec,
    ModelSpec,
)

_FUNCTION_TAGS = (
    "Constant",
    "LinearFunction",
    "PolynomialFunction",
    "SimmSpline",
    "NaturalCubicSpline",
    "PiecewiseLinearFunction",
    "MultiplierFunction",
)
_UNSUPPORTED_FUNCTIONS = ("GCVSpline", "PiecewiseConstantFunction", "StepFunction", "Sine", "MultivariatePolynomialFunction")
_SIMPLE_JOINTS = {
    # joint type -> list of (kind, axis) elementary axes in coordinate order
    "PinJoint": [("hinge", (0, 0, 1))],
    "SliderJoint": [("slide", (1, 0, 0))],
    "UniversalJoint": [("hinge", (1, 0, 0)), ("hinge", (0, 1, 0))],
    "GimbalJoint": [("hinge", (1, 0, 0)), ("hinge", (0, 1, 0)), ("hinge", (0, 0, 1))],
    "BallJoint": [("hinge", (1, 0, 0)), ("hinge", (0, 1, 0)), ("hinge", (0, 0, 1))],
    "FreeJoint": [
        ("hinge", (1, 0, 0)),
        ("hinge", (0, 1, 0)),
        ("hinge", (0, 0, 1)),
        ("slide", (1, 0, 0)),
        ("slide", (0, 1, 0)),
        ("slide", (0, 0, 1)),
    ],
    "WeldJoint": [],
}
_SUPPORTED_JOINTS = set(_SIMPLE_JOINTS) | {"CustomJoint"}


def _floats(text: str | None, n: int | None = None, *, what: str, path: str) -> np.ndarray:
    try:
        vals = np.array([float(v) for v in (text or "").split()], dtype=float)
    except ValueError:
        raise ModelError(f"{what}: expected numbers, got {text!r}", path) from None
    if n is not None and vals.size != n:
        raise ModelError(f"{what}: expected {n} numbers, got {vals.size}", path)
    return vals


def _child_text(el: ET.Element, tag: str) -> str | None:
    c = el.find(tag)
    return None if c is None else (c.text or "").strip()


def xyz_body_fixed_quat(angles: np.ndarray) -> np.ndarray:
    """Quaternion of OpenSim's frame-fixed x-y-z rotation sequence ``R = Rx(a) Ry(b) Rz(c)``."""
    a, b, c = (float(v) for v in angles)

    def rot(axis, ang):
        r = np.eye(3)
        ca, sa = math.cos(ang), math.sin(ang)
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        r[i, i] = ca
        r[j, j] = ca
        r[i, j] = -sa
        r[j, i] = sa
        return r

    return mat_to_quat(rot(0, a) @ rot(1, b) @ rot(2, c))


def parse_function(el: ET.Element, *, what: str, path: str) -> Function1D:
    """The OpenSim function element ``el`` (or the first function element inside it)."""
    tag = el.tag
    if tag not in _FUNCTION_TAGS:
        for child in el:
            if child.tag in _FUNCTION_TAGS or child.tag in _UNSUPPORTED_FUNCTIONS:
                return parse_function(child, what=what, path=path)
            if child.tag == "function":
                return parse_function(child, what=what, path=path)
        if tag in _UNSUPPORTED_FUNCTIONS:
            raise ModelError(f"{what}: unsupported function type {tag}", path)
        raise ModelError(f"{what}: no function found", path)
    if tag == "Constant":
        return Function1D.constant(float(_floats(_child_text(el, "value"), 1, what=what, path=path)[0]))
    if tag == "LinearFunction":
        c = _floats(_child_text(el, "coefficients"), 2, what=what, path=path)
        return Function1D.linear(c[0], c[1])
    if tag == "PolynomialFunction":
        return Function1D.polynomial(_floats(_child_text(el, "coefficients"), what=what, path=path))
    if tag in ("SimmSpline", "NaturalCubicSpline", "PiecewiseLinearFunction"):
        x = _floats(_child_text(el, "x"), what=what, path=path)
        y = _floats(_child_text(el, "y"), what=what, path=path)
        try:
            if tag == "SimmSpline":
                return Function1D.simm_spline(x, y)
            if tag == "NaturalCubicSpline":
                return Function1D.natural_cubic_spline(x, y)
            return Function1D.piecewise_linear(x, y)
        except ValueError as exc:
            raise ModelError(f"{what}: {exc}", path) from None
    if tag == "MultiplierFunction":
        inner = el.find("function")
        if inner is None:
            raise ModelError(f"{what}: MultiplierFunction without a function", path)
        scale = _child_text(el, "scale")
        s = 1.0 if scale is None else float(_floats(scale, 1, what=what, path=path)[0])
        return parse_function(inner, what=what, path=path).scaled(s)
    raise ModelError(f"{what}: unsupported function type {tag}", path)  # pragma: no cover


def _last(path_text: str) -> str:
    return [p for p in path_text.strip().split("/") if p and p != ".."][-1] if path_text.strip() else ""


def load_osim_spec(path: str | Path) -> ModelSpec:
    """Parse an ``.osim`` file into a :class:`ModelSpec` (see the module docstring)."""
    path = str(path)
    p = Path(path)
    if not p.is_file():
        raise ModelError("file not found", path)
    try:
        tree = ET.parse(path)
    except ET.ParseError as exc:
        raise ModelError(f"not a valid XML file ({exc})", path) from None
    doc = tree.getroot()
    version = int(doc.get("Version", "0") or 0)
    model = doc.find("Model")
    if model is None:
        raise ModelError("no <Model> element: not an OpenSim model file", path)
    if version < 40000:
        raise ModelError(
            f"OpenSim model format version {version} is older than 4.0; open and save it with OpenSim 4 first",
            path,
        )
    name = model.get("name", p.stem)
    gravity = _floats(_child_text(model, "gravity") or f"0 {-STANDARD_GRAVITY!r} 0", 3, what="gravity", path=path)

    # ---- bodies ------------------------------------------------------------------------------
    bodies: dict[str, dict] = {}
    frames: dict[str, tuple[str, np.ndarray, np.ndarray]] = {}  # frame name -> (parent, pos, quat)
    for b in model.iterfind("BodySet/objects/Body"):
        bname = b.get("name")
        what = f"body {bname!r}"
        mass = float(_floats(_child_text(b, "mass") or "0", 1, what=what + " mass", path=path)[0])
        com = _floats(_child_text(b, "mass_center") or "0 0 0", 3, what=what + " mass_center", path=path)
        inertia = _floats(_child_text(b, "inertia") or "0 0 0 0 0 0", 6, what=what + " inertia", path=path)
        bodies[bname] = dict(mass=mass, com=com, inertia=inertia)
        for fr in b.iterfind("components/PhysicalOffsetFrame"):
            frames[fr.get("name")] = _offset_frame(fr, default_parent=bname, path=path)
    ground = model.find("Ground")
    ground_name = ground.get("name", "ground") if ground is not None else "ground"

    # ---- coupler constraints -----------------------------------------------------------------
    couplers: dict[str, tuple[str, Function1D]] = {}
    for c in model.iterfind("ConstraintSet/objects/CoordinateCouplerConstraint"):
        enforced = (_child_text(c, "isEnforced") or _child_text(c, "isDisabled") or "true").lower()
        if c.find("isDisabled") is not None and enforced == "true":
            continue
        if c.find("isEnforced") is not None and enforced == "false":
            continue
        dep = (_child_text(c, "dependent_coordinate_name") or "").strip()
        ind = (_child_text(c, "independent_coordinate_names") or "").split()
        what = f"coupler constraint {c.get('name')!r}"
        if len(ind) != 1:
            raise ModelError(f"{what}: only one independent coordinate is supported, got {ind}", path)
        fel = c.find("coupled_coordinates_function")
        if fel is None:
            raise ModelError(f"{what}: no coupled_coordinates_function", path)
        fn = parse_function(fel, what=what, path=path)
        scale = _child_text(c, "scale_factor")
        if scale is not None:
            fn = fn.scaled(float(scale))
        couplers[dep] = (ind[0], fn)

    # ---- joints ------------------------------------------------------------------------------
    joints = []
    coords: dict[str, dict] = {}
    coord_kind: dict[str, str] = {}
    objects = model.find("JointSet/objects")
    for j in list(objects) if objects is not None else []:
        jtype, jname = j.tag, j.get("name")
        if jtype not in _SUPPORTED_JOINTS:
            raise ModelError(f"joint {jname!r} has the unsupported joint type {jtype}", path)
        if (_child_text(j, "reverse") or "false").lower() == "true":
            raise ModelError(f"joint {jname!r} is reversed, which is not supported", path)
        local_frames = {
            fr.get("name"): _offset_frame(fr, default_parent=None, path=path)
            for fr in j.iterfind("frames/PhysicalOffsetFrame")
        }
        jcoords = []
        for c in j.iterfind("coordinates/Coordinate"):
            cname = c.get("name")
            rng = _floats(_child_text(c, "range") or "-inf inf", 2, what=f"coordinate {cname!r} range", path=path)
            coords[cname] = dict(
                default=float(_child_text(c, "default_value") or 0.0),
                range=(float(rng[0]), float(rng[1])),
                locked=(_child_text(c, "locked") or "false").lower() == "true",
                joint=jname,
            )
            jcoords.append(cname)
        translations, rotations = [], []
        if jtype == "CustomJoint":
            st = j.find("SpatialTransform")
            if st is None:
                raise ModelError(f"joint {jname!r} (CustomJoint) has no SpatialTransform", path)
            for ta in st.iterfind("TransformAxis"):
                aname = ta.get("name", "")
                what = f"joint {jname!r} {aname}"
                cnames = (_child_text(ta, "coordinates") or "").split()
                axis = _floats(_child_text(ta, "axis"), 3, what=what + " axis", path=path)
                if len(cnames) > 1:
                    raise ModelError(f"{what} depends on several coordinates {cnames}; not supported", path)
                fn = parse_function(ta, what=what, path=path) if _has_function(ta) else None
                coord = cnames[0] if cnames else None
                if fn is None:
                    fn = Function1D.identity() if coord else Function1D.constant(0.0)
                if coord is None or fn.is_constant:
                    fn = Function1D.constant(float(fn(0.0)) if coord is None else float(fn.coeffs[0, 0]))
                    coord = None
                kind = "hinge" if aname.startswith("rotation") else "slide"
                if coord is not None:
                    if coord not in jcoords:
                        raise ModelError(f"{what} uses coordinate {coord!r}, which joint {jname!r} does not own", path)
                    coord_kind.setdefault(coord, "rotational" if kind == "hinge" else "translational")
                    if kind == "hinge":
                        coord_kind[coord] = "rotational"
                ax = AxisSpec(kind, tuple(axis), coord, fn)
                (rotations if kind == "hinge" else translations).append(ax)
        else:
            layout = _SIMPLE_JOINTS[jtype]
            if len(jcoords) != len(layout):
                raise ModelError(
                    f"joint {jname!r} ({jtype}) should have {len(layout)} coordinates, has {len(jcoords)}", path
                )
            for cname, (kind, axis) in zip(jcoords, layout):
                coord_kind[cname] = "rotational" if kind == "hinge" else "translational"
                ax = AxisSpec(kind, tuple(float(a) for a in axis), cname, Function1D.identity())
                (rotations if kind == "hinge" else translations).append(ax)
        parent_frame = _last(_child_text(j, "socket_parent_frame") or "")
        child_frame = _last(_child_text(j, "socket_child_frame") or "")
        joints.append(
            dict(name=jname, type=jtype, parent=parent_frame, child=child_frame, frames=local_frames,
                 translations=tuple(translations), rotations=tuple(rotations), coords=jcoords)
        )

    def resolve(frame: str, local: dict) -> tuple[str, np.ndarray, np.ndarray]:
        """(body, pos, quat) of a frame relative to the body it is fixed to.

        Offset frames are owned by a joint (names repeat between joints) or by a body.
        """
        pos, quat = np.zeros(3), np.array([1.0, 0, 0, 0])
        seen = set()
        while frame in local or frame in frames:
            if frame in seen:
                raise ModelError(f"frame {frame!r} is its own parent", path)
            seen.add(frame)
            parent, fpos, fquat = local[frame] if frame in local else frames[frame]
            from ddid_jax.model.build import compose

            pos, quat = compose(fpos, fquat, pos, quat)
            frame = parent
        if frame != ground_name and frame not in bodies:
            raise ModelError(f"a joint refers to the unknown frame or body {frame!r}", path)
        return frame, pos, quat

    # ---- tree order ----------------------------------------------------------------------------
    by_child: dict[str, dict] = {}
    for jd in joints:
        pb, ppos, pquat = resolve(jd["parent"], jd["frames"])
        cb, cpos, cquat = resolve(jd["child"], jd["frames"])
        if cb in by_child:
            raise ModelError(f"body {cb!r} is the child of two joints (closed loops are not supported)", path)
        jd.update(parent_body=pb, ppos=ppos, pquat=pquat, child_body=cb, cpos=cpos, cquat=cquat)
        by_child[cb] = jd
    order: list[str] = []
    frontier = [ground_name]
    children: dict[str, list[str]] = {}
    for cb, jd in by_child.items():
        children.setdefault(jd["parent_body"], []).append(cb)
    while frontier:
        nxt = []
        for b in frontier:
            for c in children.get(b, []):
                order.append(c)
                nxt.append(c)
        frontier = nxt
    missing = [b for b in bodies if b not in order]
    if missing:
        raise ModelError(f"bodies {missing} are not connected to {ground_name!r} by joints", path)

    specs = []
    for bname in order:
        jd = by_child[bname]
        bd = bodies[bname]
        # X_MB = inverse(X_BM): child frame M given in B by (cpos, cquat)
        from ddid_jax.model.build import quat_to_mat

        r_bm = quat_to_mat(jd["cquat"])
        r_mb = r_bm.T
        p_mb = -r_mb @ jd["cpos"]
        specs.append(
            BodySpec(
                name=bname,
                parent=None if jd["parent_body"] == ground_name else jd["parent_body"],
                pos=tuple(jd["ppos"]),
                quat=tuple(jd["pquat"]),
                translations=jd["translations"],
                rotations=jd["rotations"],
                mass=bd["mass"],
                com=tuple(bd["com"]),
                inertia=tuple(bd["inertia"]),
                child_pos=tuple(p_mb),
                child_quat=tuple(mat_to_quat(r_mb)),
                joint_name=jd["name"],
                geoms=(GeomSpec("sphere", (0.02,), pos=tuple(bd["com"])),) if bd["mass"] > 0.05 else (),
            )
        )

    coordinates = []
    for cname, cd in coords.items():
        kind = coord_kind.get(cname, "rotational")
        coupled = couplers.get(cname)
        coordinates.append(
            CoordinateSpec(
                name=cname,
                kind=kind,  # type: ignore[arg-type]
                default=cd["default"],
                range=cd["range"],
                locked=cd["locked"],
                coupled_to=coupled[0] if coupled else None,
                coupling=coupled[1] if coupled else None,
            )
        )
    root_bodies = [b for b in order if by_child[b]["parent_body"] == ground_name]
    root_coords: tuple[str, ...] = ()
    if root_bodies:
        root_coords = tuple(c for c in by_child[root_bodies[0]]["coords"] if c not in couplers)
    feet = tuple(_osim_foot(side, bodies, order, by_child, path) for side in ("r", "l"))
    return ModelSpec(
        name=name,
        bodies=tuple(specs),
        coordinates=tuple(coordinates),
        feet=feet,
        gravity=tuple(float(g) for g in gravity),
        up_axis=int(np.argmax(np.abs(gravity))) if np.any(gravity) else 1,
        root_coordinates=root_coords,
        source=path,
    )


def _has_function(el: ET.Element) -> bool:
    return any(c.tag in _FUNCTION_TAGS or c.tag in _UNSUPPORTED_FUNCTIONS or c.tag == "function" for c in el)


def _offset_frame(fr: ET.Element, default_parent: str | None, path: str):
    name = fr.get("name")
    parent = _last(_child_text(fr, "socket_parent") or "") or default_parent
    if not parent:
        raise ModelError(f"offset frame {name!r} has no parent", path)
    pos = _floats(_child_text(fr, "translation") or "0 0 0", 3, what=f"frame {name!r} translation", path=path)
    ori = _floats(_child_text(fr, "orientation") or "0 0 0", 3, what=f"frame {name!r} orientation", path=path)
    return parent, pos, xyz_body_fixed_quat(ori)


def _osim_foot(side: str, bodies, order, by_child, path: str) -> FootSpec:
    """The foot of one side: wrench on ``calcn_<side>`` (or ``foot_<side>``), heel to toe-tip segment.

    OpenSim models carry no sole geometry that dynamics can use, so the foot is the calcaneus
    origin (heel), the MTP joint centre at +-3 cm and a toe tip ``TOE_EXTENSION`` of the heel-MTP
    length beyond it (:func:`ddid_jax.model.feet.osim_contact_points`; its anthropometric outline
    is :func:`ddid_jax.model.feet.with_sole_outline`).
    """
    cands = [f"calcn_{side}", f"foot_{side}", f"calcaneus_{side}"]
    body = next((b for b in cands if b in bodies), None)
    if body is None:
        raise ModelError(f"no foot body for side {side!r} (looked for {cands})", path)
    toes = next((c for c in order if by_child[c]["parent_body"] == body), None)
    if toes is not None:
        jd = by_child[toes]
        mtp = tuple(float(v) for v in jd["ppos"])  # MTP joint centre in the calcaneus frame
    else:
        mtp = (0.15, 0.0, 0.0)
    heel = (0.0, 0.0, 0.0)
    toe, contact = osim_contact_points(body, heel, mtp, side)
    return FootSpec(side=side, body=body, heel=(body, heel), toe=toe, contact_points=contact)  # type: ignore[arg-type]


def load_osim(path: str | Path) -> BodyModel:
    """Import an OpenSim model as a :class:`BodyModel` (MJCF, MuJoCo and MJX).

    Host code (XML parsing and MuJoCo's compiler).

    Args:
        path: an OpenSim 4 ``.osim`` file (bodies in kg, m, kg m^2; coordinates in rad or m).

    Returns:
        The model: ``coordinate_names`` OpenSim's independent coordinates, ``feet`` the right and
        left calcaneus with their contact points (:mod:`ddid_jax.model.feet`).

    Raises:
        ModelError: a missing or malformed file, an unsupported joint or function (one sentence
            naming the file and the element).
    """
    return build_model(load_osim_spec(path))


__all__ = ["load_osim", "load_osim_spec", "parse_function", "xyz_body_fixed_quat"]
