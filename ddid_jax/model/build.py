"""Turn a :class:`~ddid_jax.model.spec.ModelSpec` into MJCF, a MuJoCo model and an MJX model.

The result, :class:`BodyModel`, keeps the MJX model (the rigid-body engine) apart from the
*coordinate map*: the differentiable function from the model's independent coordinates ``q``
(OpenSim's coordinates, the ones in a ``.mot`` file) to MuJoCo's ``qpos``. Every MuJoCo joint is
a hinge or a slide whose value is a piecewise polynomial of one coordinate, so knee translations
that follow the knee angle and coupled patellar coordinates are exact, and

    qvel = J(q) qd,     qacc = J(q) qdd + Jdot(q, qd) qd,     tau_q = J(q)^T qfrc

are computed with ``jax.jvp``/``jax.vjp`` of the map, never by finite differences.
"""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET
from typing import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jaxtyping import Array, Float
from mujoco import mjx

from ddid_jax.errors import ModelError
from ddid_jax.model.spec import FootSpec, Function1D, ModelSpec

FEET = ("r", "l")


# ------------------------------------------------------------------------------------------------
# Small rigid-transform helpers (numpy, host side)
# ------------------------------------------------------------------------------------------------
def quat_to_mat(q: Sequence[float]) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, dtype=float))
    return m.reshape(3, 3)


def mat_to_quat(r: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(r, dtype=float).reshape(9))
    return q


def compose(pos_a, quat_a, pos_b, quat_b) -> tuple[np.ndarray, np.ndarray]:
    """Pose of ``b`` (given in ``a``) in the frame in which ``a`` is given."""
    ra = quat_to_mat(quat_a)
    pos = np.asarray(pos_a, float) + ra @ np.asarray(pos_b, float)
    q = np.zeros(4)
    mujoco.mju_mulQuat(q, np.asarray(quat_a, float), np.asarray(quat_b, float))
    return pos, q


def _fmt(v) -> str:
    return " ".join(repr(float(x)) for x in np.ravel(v))


# ------------------------------------------------------------------------------------------------
# Packed piecewise polynomials (device side)
# ------------------------------------------------------------------------------------------------
class PackedFunctions(eqx.Module):
    """``n`` :class:`Function1D` padded to common sizes so they evaluate in one vmapped call."""

    knots: Float[Array, "n k"]
    origins: Float[Array, "n p"]
    coeffs: Float[Array, "n p d"]

    @staticmethod
    def pack(functions: Sequence[Function1D]) -> "PackedFunctions":
        n = len(functions)
        k = max([f.knots.size for f in functions] + [1])
        p = max([f.coeffs.shape[0] for f in functions] + [1])
        d = max([f.coeffs.shape[1] for f in functions] + [1])
        knots = np.full((n, k), np.inf)
        origins = np.zeros((n, p))
        coeffs = np.zeros((n, p, d))
        for i, f in enumerate(functions):
            knots[i, : f.knots.size] = f.knots
            origins[i, : f.origins.size] = f.origins
            coeffs[i, : f.coeffs.shape[0], : f.coeffs.shape[1]] = f.coeffs
        return PackedFunctions(jnp.asarray(knots), jnp.asarray(origins), jnp.asarray(coeffs))

    def __call__(self, x: Float[Array, " n"]) -> Float[Array, " n"]:
        return jax.vmap(_eval_piecewise)(self.knots, self.origins, self.coeffs, x)


def _eval_piecewise(knots, origins, coeffs, x):
    i = jnp.searchsorted(knots, x, side="right")
    u = x - origins[i]
    c = coeffs[i]
    out = jnp.zeros_like(u)
    for k in range(c.shape[0] - 1, -1, -1):
        out = out * u + c[k]
    return out


class CoordinateMap(eqx.Module):
    """Differentiable map from independent coordinates ``q`` to MuJoCo ``qpos``."""

    dep_source: jax.Array  # (nd,) int: index into q of the coordinate each dependent one follows
    dep_function: PackedFunctions
    jnt_source: jax.Array  # (nq,) int: index into [q, q_dependent]
    jnt_function: PackedFunctions

    def all_coordinates(self, q: Float[Array, " nc"]) -> Float[Array, " na"]:
        """``q`` followed by the dependent (coupled) coordinates."""
        if self.dep_source.shape[0] == 0:
            return q
        dep = self.dep_function(q[self.dep_source])
        return jnp.concatenate([q, dep])

    def qpos(self, q: Float[Array, " nc"]) -> Float[Array, " nq"]:
        return self.jnt_function(self.all_coordinates(q)[self.jnt_source])

    def lift(self, q, qd, qdd):
        """(qpos, qvel, qacc) of MuJoCo from (q, qd, qdd) of the model's coordinates.

        ``qvel = J qd`` and ``qacc = J qdd + Jdot qd``, where ``Jdot qd`` is the second
        directional derivative of the map along ``qd``.
        """

        def along_qd(qq):
            return jax.jvp(self.qpos, (qq,), (qd,))

        (qpos, qvel), (_, jdot_qd) = jax.jvp(along_qd, (q,), (qd,))
        _, j_qdd = jax.jvp(self.qpos, (q,), (qdd,))
        return qpos, qvel, j_qdd + jdot_qd

    def project(self, q, qfrc):
        """Generalized forces on MuJoCo dofs -> generalized forces on the coordinates (J^T f)."""
        _, vjp = jax.vjp(self.qpos, q)
        return vjp(qfrc)[0]

    def jacobian(self, q) -> Float[Array, "nq nc"]:
        return jax.jacfwd(self.qpos)(q)


# ------------------------------------------------------------------------------------------------
# The body model
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class FootIndex:
    """Device-independent description of a foot in a built model (MuJoCo ids, local points)."""

    side: str
    body_id: int
    heel: tuple[int, tuple[float, float, float]]  # (body id, point in the MuJoCo body frame)
    toe: tuple[int, tuple[float, float, float]]
    contact_points: tuple[tuple[int, tuple[float, float, float]], ...]


class BodyModel(eqx.Module):
    """A human body model ready for the dynamics functions of :mod:`ddid_jax.dynamics`.

    Static metadata (names, indices, the MuJoCo C model) lives in static fields; the MJX model
    and the coordinate map are pytrees, so segment masses can be differentiated through
    (see :meth:`with_body_masses`).
    """

    mjx_model: mjx.Model
    cmap: CoordinateMap
    mj_model: mujoco.MjModel = eqx.field(static=True)
    spec: ModelSpec = eqx.field(static=True)
    mjcf: str = eqx.field(static=True)
    coordinate_names: tuple[str, ...] = eqx.field(static=True)
    coordinate_kinds: tuple[str, ...] = eqx.field(static=True)
    dependent_names: tuple[str, ...] = eqx.field(static=True)
    root_index: tuple[int, ...] = eqx.field(static=True)
    actuated_index: tuple[int, ...] = eqx.field(static=True)
    feet: tuple[FootIndex, ...] = eqx.field(static=True)
    body_names: tuple[str, ...] = eqx.field(static=True)
    notes: tuple[str, ...] = eqx.field(static=True, default=())

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def nc(self) -> int:
        return len(self.coordinate_names)

    @property
    def mass(self) -> float:
        return float(np.sum(self.mj_model.body_mass))

    @property
    def gravity(self) -> np.ndarray:
        return np.asarray(self.mj_model.opt.gravity).copy()

    @property
    def up_axis(self) -> int:
        return self.spec.up_axis

    def coordinate_index(self, names: Sequence[str]) -> np.ndarray:
        lookup = {n: i for i, n in enumerate(self.coordinate_names)}
        missing = [n for n in names if n not in lookup]
        if missing:
            raise KeyError(f"model {self.name!r} has no coordinate(s) {missing}")
        return np.array([lookup[n] for n in names], dtype=int)

    def body_id(self, name: str) -> int:
        i = mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_BODY, name)
        if i < 0:
            raise KeyError(f"model {self.name!r} has no body {name!r}")
        return int(i)

    def default_q(self) -> np.ndarray:
        return np.array([self.spec.coordinate(n).default for n in self.coordinate_names])

    @property
    def body_masses(self) -> jax.Array:
        return self.mjx_model.body_mass

    def with_body_masses(self, masses: Float[Array, " nbody"]) -> "BodyModel":
        """The same model with other segment masses (differentiable)."""
        new = jnp.asarray(masses, dtype=self.mjx_model.body_mass.dtype)
        if not isinstance(new, jax.core.Tracer):
            # keep the original placement so that a jit that saw this model does not recompile
            new = jax.device_put(new, self.mjx_model.body_mass.sharding)
        return eqx.tree_at(lambda b: b.mjx_model.body_mass, self, new)

    def with_gravity(self, gravity: Sequence[float]) -> "BodyModel":
        m = self.mjx_model
        opt = m.opt.replace(gravity=jnp.asarray(gravity, dtype=float))
        return eqx.tree_at(lambda b: b.mjx_model, self, m.replace(opt=opt))


def model_to_mjcf(spec: ModelSpec) -> tuple[str, list[tuple[str, int, Function1D]], list[str]]:
    """MJCF text for ``spec``; per MuJoCo joint (name, coordinate or '', function); notes."""
    root = ET.Element("mujoco", model=spec.name)
    ET.SubElement(
        root,
        "compiler",
        angle="radian",
        inertiafromgeom="false",
        boundmass="1e-9",
        boundinertia="1e-12",
        autolimits="true",
    )
    opt = ET.SubElement(
        root, "option", gravity=_fmt(spec.gravity), timestep="0.01", integrator="Euler"
    )
    ET.SubElement(opt, "flag", contact="disable", constraint="disable")
    default = ET.SubElement(root, "default")
    ET.SubElement(default, "geom", contype="0", conaffinity="0", group="1")
    ET.SubElement(default, "joint", limited="false", armature="0", damping="0")
    world = ET.SubElement(root, "worldbody")
    up = np.zeros(3)
    up[spec.up_axis] = 1.0
    floor_quat = mat_to_quat(_frame_with_z(up))
    ET.SubElement(
        world,
        "geom",
        name="floor",
        type="plane",
        size="5 5 0.05",
        quat=_fmt(floor_quat),
        rgba="0.85 0.88 0.9 1",
        group="0",
    )
    elems: dict[str | None, ET.Element] = {None: world}
    child_pose: dict[str | None, tuple[np.ndarray, np.ndarray]] = {
        None: (np.zeros(3), np.array([1.0, 0, 0, 0]))
    }
    joints: list[tuple[str, int, Function1D]] = []
    notes: list[str] = []
    seen: set[str] = set()
    for b in spec.bodies:
        if b.parent not in elems:
            raise ModelError(
                f"body {b.name!r} comes before its parent {b.parent!r} (bodies must be in tree order)",
                spec.source or None,
            )
        if b.name in seen:
            raise ModelError(f"body name {b.name!r} appears twice", spec.source or None)
        seen.add(b.name)
        # frame F in the parent's MuJoCo frame M_parent = X_{M_parent B_parent} * X_{B_parent F}
        ppos, pquat = child_pose[b.parent]
        fpos, fquat = compose(ppos, pquat, b.pos, b.quat)
        el = ET.SubElement(elems[b.parent], "body", name=b.name, pos=_fmt(fpos), quat=_fmt(fquat))
        for k, ax in enumerate(b.translations + b.rotations):
            if ax.coordinate is None and ax.function.is_constant and ax.function.coeffs[0, 0] == 0.0:
                continue
            a = np.asarray(ax.axis, dtype=float)
            nrm = np.linalg.norm(a)
            if nrm < 1e-12:
                if ax.coordinate is None or ax.function.is_constant:
                    continue
                raise ModelError(f"joint of body {b.name!r} has a zero-length axis", spec.source or None)
            jname = f"{b.joint_name or b.name}:{ax.coordinate or 'const'}:{ax.kind}{k}"
            ET.SubElement(el, "joint", name=jname, type=ax.kind, axis=_fmt(a / nrm), pos="0 0 0")
            joints.append((jname, ax.coordinate or "", ax.function))
        cpos = np.asarray(b.child_pos, float)
        cquat = np.asarray(b.child_quat, float)
        rmb = quat_to_mat(cquat)
        com_m = cpos + rmb @ np.asarray(b.com, float)
        ixx, iyy, izz, ixy, ixz, iyz = b.inertia
        ib = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        im = rmb @ ib @ rmb.T
        full = [im[0, 0], im[1, 1], im[2, 2], im[0, 1], im[0, 2], im[1, 2]]
        if b.mass > 0 or np.any(np.abs(full) > 0):
            _check_inertia(b.name, b.mass, im, spec.source)
            im, note = _triangle_inertia(b.name, im)
            if note:
                notes.append(note)
            full = [im[0, 0], im[1, 1], im[2, 2], im[0, 1], im[0, 2], im[1, 2]]
            ET.SubElement(
                el, "inertial", pos=_fmt(com_m), mass=repr(float(max(b.mass, 0.0))), fullinertia=_fmt(full)
            )
        for g in b.geoms:
            attrs = dict(type=g.type, size=_fmt(g.size), rgba=_fmt(g.rgba))
            if g.fromto is not None:
                p0 = cpos + rmb @ np.asarray(g.fromto[:3])
                p1 = cpos + rmb @ np.asarray(g.fromto[3:])
                attrs["fromto"] = _fmt(np.concatenate([p0, p1]))
            else:
                gp, gq = compose(cpos, cquat, g.pos, g.quat)
                attrs["pos"] = _fmt(gp)
                attrs["quat"] = _fmt(gq)
            ET.SubElement(el, "geom", **attrs)
        for sname, spos in b.sites:
            ET.SubElement(el, "site", name=sname, pos=_fmt(cpos + rmb @ np.asarray(spos)), size="0.01")
        elems[b.name] = el
        child_pose[b.name] = (cpos, cquat)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode"), joints, notes


def _triangle_inertia(name: str, inertia: np.ndarray) -> tuple[np.ndarray, str]:
    """Smallest change that makes the principal moments satisfy A + B >= C (MuJoCo requires it).

    Some OpenSim models (e.g. the toes of Rajagopal-type models) violate the triangle
    inequality; OpenSim accepts them, MuJoCo does not. The largest principal moment is lowered to
    the sum of the other two, and the change is reported in ``BodyModel.notes``.
    """
    ev, vec = np.linalg.eigh(inertia)
    if ev[2] <= ev[0] + ev[1]:
        return inertia, ""
    new = ev.copy()
    new[2] = (ev[0] + ev[1]) * (1.0 - 1e-9)
    fixed = (vec * new) @ vec.T
    return fixed, (
        f"body {name!r}: principal inertia {ev[2]:.3g} > {ev[0]:.3g} + {ev[1]:.3g} violates the "
        f"triangle inequality; lowered to {new[2]:.3g} kg m^2"
    )


def _frame_with_z(z: np.ndarray) -> np.ndarray:
    z = z / np.linalg.norm(z)
    x = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = x - z * (x @ z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def _check_inertia(name: str, mass: float, inertia: np.ndarray, source: str) -> None:
    if mass < 0:
        raise ModelError(f"body {name!r} has negative mass {mass}", source or None)
    ev = np.linalg.eigvalsh(inertia)
    if ev.min() < -1e-12 * max(1.0, ev.max()):
        raise ModelError(f"body {name!r} has an inertia that is not positive semi-definite ({ev})", source or None)


def build_model(spec: ModelSpec) -> BodyModel:
    """Compile ``spec`` to MuJoCo and MJX and build its coordinate map."""
    xml, joints, notes = model_to_mjcf(spec)
    try:
        mj = mujoco.MjModel.from_xml_string(xml)
    except Exception as exc:  # MuJoCo's compiler message, one line
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ModelError(f"MuJoCo could not compile the model: {msg}", spec.source or None) from exc
    if mj.nq != len(joints) or mj.nv != len(joints):
        raise ModelError("internal error: joint count mismatch while building the model", spec.source or None)

    indep = [c for c in spec.coordinates if c.coupled_to is None]
    dep = [c for c in spec.coordinates if c.coupled_to is not None]
    names = [c.name for c in indep]
    index = {n: i for i, n in enumerate(names)}
    for j, c in enumerate(dep):
        if c.coupled_to not in index:
            raise ModelError(
                f"coordinate {c.name!r} is coupled to {c.coupled_to!r}, which is not an independent coordinate",
                spec.source or None,
            )
        index[c.name] = len(names) + j
    dep_source = np.array([index[c.coupled_to] for c in dep], dtype=np.int32)
    dep_fn = PackedFunctions.pack([c.coupling for c in dep] or [Function1D.constant(0.0)])
    jnt_source = []
    jnt_fns = []
    by_name = {jn: (coord, fn) for jn, coord, fn in joints}
    # MuJoCo numbers joints depth-first through the XML; look each one up by name.
    for jid in range(mj.njnt):
        coord, fn = by_name[mj.joint(jid).name]
        if coord == "":
            jnt_source.append(0)
            jnt_fns.append(Function1D.constant(float(fn(0.0))))
        else:
            if coord not in index:
                raise ModelError(f"a joint axis uses the unknown coordinate {coord!r}", spec.source or None)
            jnt_source.append(index[coord])
            jnt_fns.append(fn)
    cmap = CoordinateMap(
        dep_source=jnp.asarray(dep_source),
        dep_function=dep_fn,
        jnt_source=jnp.asarray(np.array(jnt_source, dtype=np.int32)),
        jnt_function=PackedFunctions.pack(jnt_fns),
    )
    if len(dep) == 0:
        cmap = eqx.tree_at(lambda c: c.dep_source, cmap, jnp.zeros((0,), dtype=jnp.int32))

    root = [names.index(n) for n in spec.root_coordinates if n in names]
    actuated = [i for i in range(len(names)) if i not in root]

    def site_point(body: str, pos) -> tuple[int, tuple[float, float, float]]:
        bid = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, body)
        if bid < 0:
            raise ModelError(f"foot point on unknown body {body!r}", spec.source or None)
        b = next(bb for bb in spec.bodies if bb.name == body)
        p = np.asarray(b.child_pos) + quat_to_mat(b.child_quat) @ np.asarray(pos, float)
        return int(bid), tuple(float(v) for v in p)

    feet = []
    for f in spec.feet:
        feet.append(
            FootIndex(
                side=f.side,
                body_id=site_point(f.body, (0, 0, 0))[0],
                heel=site_point(*f.heel),
                toe=site_point(*f.toe),
                contact_points=tuple(site_point(b, p) for _, b, p in f.contact_points),
            )
        )
    feet.sort(key=lambda f: FEET.index(f.side))
    if [f.side for f in feet] != list(FEET):
        raise ModelError("a body model needs exactly one right and one left foot", spec.source or None)

    mx = mjx.put_model(mj)
    return BodyModel(
        mjx_model=mx,
        cmap=cmap,
        mj_model=mj,
        spec=spec,
        mjcf=xml,
        coordinate_names=tuple(names),
        coordinate_kinds=tuple(c.kind for c in indep),
        dependent_names=tuple(c.name for c in dep),
        root_index=tuple(root),
        actuated_index=tuple(actuated),
        feet=tuple(feet),
        body_names=tuple(mj.body(i).name for i in range(mj.nbody)),
        notes=tuple(notes),
    )


__all__ = [
    "BodyModel",
    "CoordinateMap",
    "FEET",
    "FootIndex",
    "FootSpec",
    "PackedFunctions",
    "build_model",
    "model_to_mjcf",
]
