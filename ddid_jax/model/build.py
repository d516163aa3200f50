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

import copy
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


def _eval_piecewise_host(f: PackedFunctions, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Values and first and second derivatives of packed functions at ``x`` (T, n), numpy: the
    same pieces and the same Horner recurrence as :func:`_eval_piecewise`."""
    knots, origins, coeffs = (np.asarray(a) for a in (f.knots, f.origins, f.coeffs))
    n = knots.shape[0]
    piece = np.empty(x.shape, dtype=np.intp)
    for j in range(n):
        piece[:, j] = np.searchsorted(knots[j], x[:, j], side="right")
    piece = np.minimum(piece, origins.shape[1] - 1)  # jnp's gather clamps (padded knots are inf)
    col = np.arange(n)[None, :]
    u = x - origins[col, piece]
    c = coeffs[col, piece]  # (T, n, d)
    val, d1, d2 = np.zeros_like(u), np.zeros_like(u), np.zeros_like(u)
    for k in range(c.shape[-1] - 1, -1, -1):
        d2 = d2 * u + 2.0 * d1
        d1 = d1 * u + val
        val = val * u + c[..., k]
    return val, d1, d2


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

    def host_qpos(self, q: Float[np.ndarray, "T nc"]) -> Float[np.ndarray, "T nq"]:
        """:meth:`qpos` of every frame at once in numpy (host code that needs positions only)."""
        q = np.atleast_2d(np.asarray(q, np.float64))
        dep = np.asarray(self.dep_source, dtype=np.intp)
        a = np.concatenate([q, _eval_piecewise_host(self.dep_function, q[:, dep])[0]], 1) if dep.size else q
        return _eval_piecewise_host(self.jnt_function, a[:, np.asarray(self.jnt_source, dtype=np.intp)])[0]

    def host_lift(
        self, q: Float[np.ndarray, "T nc"], qd: Float[np.ndarray, "T nc"] | None = None,
        qdd: Float[np.ndarray, "T nc"] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`lift` and :meth:`jacobian` of every frame at once in numpy, for host code:
        ``(qpos, qvel, qacc, J)`` with ``J (T, nq, nc)`` (``qd``, ``qdd`` default zero).

        Every MuJoCo dof is a 1-D function of one coordinate (directly, or through one coupled
        coordinate), so the chain rule is elementwise: ``qvel = f'(a) a'``,
        ``qacc = f''(a) a'^2 + f'(a) a''`` with ``a`` the coordinate (or coupled coordinate) the
        dof follows. The same polynomials as the traced map, evaluated without XLA (no program
        to compile or load per clip length); equal to it to rounding (tests/test_dynamics.py)."""
        q = np.atleast_2d(np.asarray(q, np.float64))
        qd = np.zeros_like(q) if qd is None else np.atleast_2d(np.asarray(qd, np.float64))
        qdd = np.zeros_like(q) if qdd is None else np.atleast_2d(np.asarray(qdd, np.float64))
        T, nc = q.shape
        dep = np.asarray(self.dep_source, dtype=np.intp)
        src = np.asarray(self.jnt_source, dtype=np.intp)
        follows = np.concatenate([np.arange(nc), dep])  # the coordinate each of [q, dependent] follows
        if dep.size:
            g, g1, g2 = _eval_piecewise_host(self.dep_function, q[:, dep])
            a = np.concatenate([q, g], 1)
            chain = np.concatenate([np.ones_like(q), g1], 1)  # d a / d q[follows]
            ad = np.concatenate([qd, g1 * qd[:, dep]], 1)
            add = np.concatenate([qdd, g2 * qd[:, dep] ** 2 + g1 * qdd[:, dep]], 1)
        else:
            a, chain, ad, add = q, np.ones_like(q), qd, qdd
        f, f1, f2 = _eval_piecewise_host(self.jnt_function, a[:, src])
        qvel = f1 * ad[:, src]
        qacc = f2 * ad[:, src] ** 2 + f1 * add[:, src]
        jac = np.zeros((T, src.size, nc))
        jac[:, np.arange(src.size), follows[src]] = f1 * chain[:, src]
        return f, qvel, qacc, jac


# ------------------------------------------------------------------------------------------------
# The body model
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class FootIndex:
    """A foot of a built model: MuJoCo body ids (static) and points in those bodies' frames.

    ``heel``, ``toe`` and each of ``contact_points`` are ``(body id, point)``; the points are the
    arrays of the model pytree (:class:`FootPoints`), so they may be traced.
    """

    side: str
    body_id: int
    heel: tuple[int, Float[Array, " 3"]]
    toe: tuple[int, Float[Array, " 3"]]
    contact_points: tuple[tuple[int, Float[Array, " 3"]], ...]


@dataclasses.dataclass(frozen=True)
class FootTopology:
    """The static part of a foot: its side and the MuJoCo bodies its points ride on."""

    side: str
    body_id: int
    heel_body: int
    toe_body: int
    contact_bodies: tuple[int, ...]


class FootPoints(eqx.Module):
    """The runtime part of a foot: heel, toe and contact points in their bodies' MuJoCo frames [m]."""

    heel: Float[Array, " 3"]
    toe: Float[Array, " 3"]
    contact: Float[Array, "m 3"]


class _HostSide:
    """Host-only companions of a model (its spec, MJCF text, compiled C model, notes).

    They are static data of the pytree but compare equal for every model of one *topology*
    (body tree, joints, coordinates), so that jitted functions taking a model as an argument
    compile once per topology: two subjects scaled from one base model, or one model with other
    masses or gravity, reuse one executable. Nothing numeric is read from here under a trace;
    the numbers are the pytree's arrays (see :attr:`BodyModel.mj_model`).
    """

    __slots__ = ("spec", "mjcf", "c_model", "notes", "_key")

    def __init__(self, spec: ModelSpec, mjcf: str, c_model: mujoco.MjModel, notes: tuple[str, ...]):
        self.spec, self.mjcf, self.c_model, self.notes = spec, mjcf, c_model, notes
        self._key = (
            c_model.nq, c_model.nv, c_model.nbody, c_model.njnt,
            tuple(int(x) for x in c_model.body_parentid), tuple(int(x) for x in c_model.jnt_type),
            tuple(int(x) for x in c_model.jnt_bodyid),
        )

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _HostSide) and self._key == other._key

    def __hash__(self) -> int:
        return hash(self._key)

    def cache_key(self) -> tuple:
        """The topology, by content (:mod:`ddid_jax.aot` keys traced programs with it)."""
        return self._key

    def __repr__(self) -> str:
        return f"_HostSide({self.spec.name!r})"


# The MuJoCo C model of a BodyModel carrying its runtime parameters, kept for the last few
# models asked (building one copies the C model, a few hundred microseconds).
_C_MODELS: dict[int, tuple["BodyModel", mujoco.MjModel]] = {}
_C_MODELS_KEEP = 16


class BodyModel(eqx.Module):
    """A human body model ready for the dynamics functions of :mod:`ddid_jax.dynamics`.

    The physical parameters are arrays of this pytree and nowhere else: gravity
    (``mjx_model.opt.gravity``), segment masses, centres of mass and inertias (``mjx_model.body_*``)
    and each foot's contact geometry (``foot_points``). Every consumer reads them from here: the
    MJX engine, the host engine (:attr:`mj_model` is a C model carrying them), the prior's
    feature scaling and the metrics (:attr:`mass`, :attr:`gravity`). The editors
    :meth:`with_gravity`, :meth:`with_body_masses` and :meth:`with_added_mass` return a model on
    which every path agrees, and are differentiable.

    Static fields are topology only (names, indices, body ids), so jitted functions that take
    the model as an argument compile once per topology.
    """

    mjx_model: mjx.Model
    cmap: CoordinateMap
    foot_points: tuple[FootPoints, ...]
    host: _HostSide = eqx.field(static=True)
    coordinate_names: tuple[str, ...] = eqx.field(static=True)
    coordinate_kinds: tuple[str, ...] = eqx.field(static=True)
    dependent_names: tuple[str, ...] = eqx.field(static=True)
    root_index: tuple[int, ...] = eqx.field(static=True)
    actuated_index: tuple[int, ...] = eqx.field(static=True)
    foot_topology: tuple[FootTopology, ...] = eqx.field(static=True)
    body_names: tuple[str, ...] = eqx.field(static=True)
    up_axis: int = eqx.field(static=True, default=1)

    # -- host-side companions ------------------------------------------------------------------
    @property
    def spec(self) -> ModelSpec:
        """The :class:`ModelSpec` the model was built from (its masses are the *built* values;
        the runtime parameters are the pytree's)."""
        return self.host.spec

    @property
    def mjcf(self) -> str:
        """The MJCF text the model was compiled from (runtime edits are not written into it)."""
        return self.host.mjcf

    @property
    def notes(self) -> tuple[str, ...]:
        return self.host.notes

    @property
    def name(self) -> str:
        return self.host.spec.name

    @property
    def nc(self) -> int:
        return len(self.coordinate_names)

    @property
    def nv(self) -> int:
        """MuJoCo dofs (``qvel`` size)."""
        return int(self.host.c_model.nv)

    @property
    def body_parent(self) -> tuple[int, ...]:
        """Parent body of each MuJoCo body (topology; usable under a trace)."""
        return tuple(int(x) for x in self.host.c_model.body_parentid)

    @property
    def mj_model(self) -> mujoco.MjModel:
        """MuJoCo's C model carrying this model's runtime parameters (host engine; not traceable).

        A copy of the compiled C model with gravity, body poses, masses, centres of mass,
        inertias and joint axes of :attr:`mjx_model` written in; treat it as read-only.
        """
        hit = _C_MODELS.get(id(self))
        if hit is not None and hit[0] is self:
            return hit[1]
        m = _c_model_of(self)
        if len(_C_MODELS) >= _C_MODELS_KEEP:
            _C_MODELS.pop(next(iter(_C_MODELS)))
        _C_MODELS[id(self)] = (self, m)
        return m

    # -- physical parameters -------------------------------------------------------------------
    @property
    def body_masses(self) -> jax.Array:
        """Segment masses [kg] (nbody,), world body first (0 kg)."""
        return self.mjx_model.body_mass

    @property
    def total_mass(self) -> jax.Array:
        """Whole-body mass [kg] as an array (traceable)."""
        return jnp.sum(self.mjx_model.body_mass)

    @property
    def mass(self) -> float:
        """Whole-body mass [kg], a host float (under a trace use :attr:`total_mass`)."""
        return float(np.sum(np.asarray(self.mjx_model.body_mass, dtype=np.float64)))

    @property
    def gravity(self) -> np.ndarray:
        """Gravity vector [m/s^2] in the world frame, a host array (traced: ``mjx_model.opt.gravity``)."""
        return np.array(self.mjx_model.opt.gravity, dtype=np.float64)

    @property
    def gravity_magnitude(self) -> float:
        return float(np.linalg.norm(self.gravity))

    @property
    def body_weight(self) -> float:
        """``mass * |gravity|`` [N], the unit of every %BW number."""
        return self.mass * self.gravity_magnitude

    @property
    def feet(self) -> tuple[FootIndex, ...]:
        """Both feet, ordered (right, left), with their points from the pytree."""
        out = []
        for top, pts in zip(self.foot_topology, self.foot_points):
            # concrete leaves are read once as numpy (one eager device op per point otherwise);
            # traced ones (the model an argument of a jitted function) stay traced
            pts = jax.tree_util.tree_map(lambda x: x if isinstance(x, jax.core.Tracer) else np.asarray(x), pts)
            out.append(FootIndex(
                side=top.side, body_id=top.body_id, heel=(top.heel_body, pts.heel), toe=(top.toe_body, pts.toe),
                contact_points=tuple((b, pts.contact[i]) for i, b in enumerate(top.contact_bodies)),
            ))
        return tuple(out)

    def coordinate_index(self, names: Sequence[str]) -> np.ndarray:
        lookup = {n: i for i, n in enumerate(self.coordinate_names)}
        missing = [n for n in names if n not in lookup]
        if missing:
            raise KeyError(f"model {self.name!r} has no coordinate(s) {missing}")
        return np.array([lookup[n] for n in names], dtype=int)

    def body_id(self, name: str) -> int:
        try:
            return self.body_names.index(name)
        except ValueError:
            raise KeyError(f"model {self.name!r} has no body {name!r}") from None

    def default_q(self) -> np.ndarray:
        return np.array([self.spec.coordinate(n).default for n in self.coordinate_names])

    def default_qpos(self) -> np.ndarray:
        """MuJoCo ``qpos`` of the default pose (numpy, :meth:`CoordinateMap.host_qpos`)."""
        return self.cmap.host_qpos(self.default_q())[0]

    # -- editors -------------------------------------------------------------------------------
    def with_body_masses(self, masses: Float[Array, " nbody"]) -> "BodyModel":
        """The same model with other segment masses [kg] (nbody,); centres of mass and
        inertias unchanged (differentiable)."""
        new = jnp.asarray(masses, dtype=self.mjx_model.body_mass.dtype)
        if new.shape != self.mjx_model.body_mass.shape:
            raise ValueError(f"masses must have shape {self.mjx_model.body_mass.shape}, got {new.shape}")
        return self._with_inertial(mass=new)

    def with_gravity(self, gravity: Sequence[float] | Float[Array, " 3"]) -> "BodyModel":
        """The same model under another gravity vector [m/s^2], world frame (differentiable)."""
        g = jnp.asarray(gravity, dtype=self.mjx_model.opt.gravity.dtype)
        if g.shape != (3,):
            raise ValueError(f"gravity must be a 3-vector, got shape {g.shape}")
        g = _keep_placement(g, self.mjx_model.opt.gravity)
        m = self.mjx_model
        return eqx.tree_at(lambda b: b.mjx_model, self, m.replace(opt=m.opt.replace(gravity=g)))

    def with_added_mass(
        self,
        body: str,
        kg: float | Float[Array, ""],
        offset: Sequence[float] = (0.0, 0.0, 0.0),
        inertia: Sequence[float] | None = None,
    ) -> "BodyModel":
        """The same model with a rigid load fixed to ``body`` (for example a 10 kg shoe at ``calcn_r``).

        ``kg`` is the load's mass; ``offset`` its centre of mass in the body's own frame (the
        OpenSim body frame, or the 44-DOF body's segment frame) [m]; ``inertia`` its inertia about
        its own centre of mass in that frame, ``(xx, yy, zz, xy, xz, yz)`` [kg m^2] (default: a
        point mass). The segment's mass, centre of mass and inertia become those of the union
        (parallel-axis theorem); its principal axes are recomputed. Differentiable in ``kg``
        (and in ``inertia``) wherever the new principal moments are distinct.
        """
        i = self.body_id(body)
        spec_body = next((b for b in self.spec.bodies if b.name == body), None)
        if spec_body is None:
            raise KeyError(f"model {self.name!r} has no body {body!r}")
        rmb = quat_to_mat(spec_body.child_quat)
        p = jnp.asarray(np.asarray(spec_body.child_pos, float) + rmb @ np.asarray(offset, float))
        if inertia is None:
            i_add = jnp.zeros((3, 3))
        else:
            xx, yy, zz, xy, xz, yz = (inertia[k] for k in range(6))
            i_add = jnp.asarray(rmb) @ jnp.asarray([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]]) @ jnp.asarray(rmb).T
        mx = self.mjx_model
        kg = jnp.asarray(kg, dtype=mx.body_mass.dtype)
        m0, c0 = mx.body_mass[i], mx.body_ipos[i]
        r0 = quat_to_mat_jnp(mx.body_iquat[i])
        i0 = (r0 * mx.body_inertia[i]) @ r0.T  # about c0, MuJoCo body axes
        m1 = m0 + kg
        c1 = (m0 * c0 + kg * p) / m1

        def shift(m, d):  # inertia of mass m at offset d about the new centre
            return m * (jnp.dot(d, d) * jnp.eye(3) - jnp.outer(d, d))

        i1 = i0 + shift(m0, c0 - c1) + i_add + shift(kg, p - c1)
        # principal axes, expressed relative to the old ones so that a small load turns them little
        ev, vec = jnp.linalg.eigh(r0.T @ i1 @ r0)
        vec = vec * jnp.where(jnp.linalg.det(vec) < 0, -1.0, 1.0)
        return self._with_inertial(
            mass=mx.body_mass.at[i].set(m1),
            ipos=mx.body_ipos.at[i].set(c1),
            inertia=mx.body_inertia.at[i].set(ev),
            iquat=mx.body_iquat.at[i].set(mat_to_quat_jnp(r0 @ vec)),
        )

    def with_segments(
        self,
        mass: Float[Array, " nbody"] | None = None,
        ipos: Float[Array, "nbody 3"] | None = None,
        inertia: Float[Array, "nbody 3"] | None = None,
        iquat: Float[Array, "nbody 4"] | None = None,
    ) -> "BodyModel":
        """The same model with other segment parameters (any subset; MuJoCo's conventions:
        centre of mass in the body frame, principal moments about it, principal axes as a
        quaternion). Differentiable."""
        return self._with_inertial(mass=mass, ipos=ipos, inertia=inertia, iquat=iquat)

    def _with_inertial(self, mass=None, ipos=None, inertia=None, iquat=None) -> "BodyModel":
        mx = self.mjx_model
        upd = {}
        for name, val in (("body_mass", mass), ("body_ipos", ipos), ("body_inertia", inertia), ("body_iquat", iquat)):
            if val is not None:
                upd[name] = _keep_placement(jnp.asarray(val, dtype=getattr(mx, name).dtype), getattr(mx, name))
        if "body_mass" in upd:
            upd["body_subtreemass"] = _keep_placement(
                _subtree_mass(upd["body_mass"], self.host.c_model.body_parentid), mx.body_subtreemass
            )
        return eqx.tree_at(lambda b: b.mjx_model, self, mx.replace(**upd))


# Static (numpy) fields of the MJX model that depend on geometry sizes, not on the topology; they
# serve collision detection, which these models never run (contacts are disabled), so they are
# zeroed: otherwise two bodies of one topology but other sizes would compile twice.
_SIZE_DEPENDENT_STATICS = ("geom_rbound_hfield",)


def _topology_only_statics(mx: mjx.Model) -> mjx.Model:
    impl = mx._impl
    upd = {n: np.zeros_like(getattr(impl, n)) for n in _SIZE_DEPENDENT_STATICS
           if isinstance(getattr(impl, n, None), np.ndarray)}
    return mx.replace(_impl=impl.replace(**upd)) if upd else mx


def _keep_placement(new: jax.Array, old: jax.Array) -> jax.Array:
    """``new`` on ``old``'s device placement, so that a jit that saw the old model does not recompile."""
    if isinstance(new, jax.core.Tracer) or isinstance(old, jax.core.Tracer):
        return new
    return jax.device_put(new, old.sharding)


def _subtree_mass(mass: Float[Array, " nbody"], parent: np.ndarray) -> Float[Array, " nbody"]:
    """Mass of each body's subtree (MuJoCo's ``body_subtreemass``), differentiable."""
    n = len(parent)
    anc = np.zeros((n, n))
    for b in range(n):
        a = b
        while True:
            anc[a, b] = 1.0
            if a == 0:
                break
            a = int(parent[a])
    return jnp.asarray(anc) @ mass


# Fields of the MJX model that hold runtime parameters the host engine must see.
_HOST_FIELDS = (
    "body_pos", "body_quat", "body_ipos", "body_iquat", "body_mass", "body_inertia", "body_subtreemass",
    "jnt_pos", "jnt_axis",
)


def _c_model_of(model: BodyModel) -> mujoco.MjModel:
    """A copy of the compiled C model with the runtime parameters of ``model.mjx_model``."""
    mx = model.mjx_model
    leaves = [getattr(mx, n) for n in _HOST_FIELDS] + [mx.opt.gravity]
    if any(isinstance(x, jax.core.Tracer) for x in leaves):
        raise TypeError(
            f"model {model.name!r}: the host (MuJoCo C) model needs concrete parameters; it was asked "
            "for inside a jax transformation"
        )
    m = copy.copy(model.host.c_model)
    for n in _HOST_FIELDS:
        getattr(m, n)[:] = np.asarray(getattr(mx, n), np.float64)
    m.opt.gravity[:] = np.asarray(mx.opt.gravity, np.float64)
    # mj_kinematics skips body_ipos / body_iquat of bodies flagged "inertial frame = body frame"
    m.body_sameframe[:] = 0
    return m


def quat_to_mat_jnp(q: Float[Array, " 4"]) -> Float[Array, "3 3"]:
    """Rotation matrix of a unit quaternion (w, x, y, z), differentiable."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def mat_to_quat_jnp(r: Float[Array, "3 3"]) -> Float[Array, " 4"]:
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method), differentiable."""
    t = jnp.trace(r)
    cands = jnp.stack([
        jnp.array([1 + t, r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]),
        jnp.array([r[2, 1] - r[1, 2], 1 + 2 * r[0, 0] - t, r[0, 1] + r[1, 0], r[0, 2] + r[2, 0]]),
        jnp.array([r[0, 2] - r[2, 0], r[0, 1] + r[1, 0], 1 + 2 * r[1, 1] - t, r[1, 2] + r[2, 1]]),
        jnp.array([r[1, 0] - r[0, 1], r[0, 2] + r[2, 0], r[1, 2] + r[2, 1], 1 + 2 * r[2, 2] - t]),
    ])
    k = jnp.argmax(jnp.array([t, r[0, 0], r[1, 1], r[2, 2]]))
    q = cands[k]
    q = q / jnp.linalg.norm(q)
    return q * jnp.where(q[0] < 0, -1.0, 1.0)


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
    """Compile ``spec`` to MuJoCo and MJX and build its coordinate map.

    Host code (MuJoCo's compiler); the model it returns is what the jitted dynamics take as an
    argument.

    Args:
        spec: the body (:class:`~ddid_jax.model.spec.ModelSpec`: bodies with masses in kg,
            positions in m, inertias in kg m^2; coordinates; feet).

    Returns:
        The :class:`BodyModel`.

    Raises:
        ModelError: MuJoCo cannot compile the model, or a coupled coordinate names no
            independent one.
    """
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
        heel, toe = site_point(*f.heel), site_point(*f.toe)
        contacts = [site_point(b, p) for _, b, p in f.contact_points]
        feet.append((
            FootTopology(
                side=f.side, body_id=site_point(f.body, (0, 0, 0))[0], heel_body=heel[0], toe_body=toe[0],
                contact_bodies=tuple(c[0] for c in contacts),
            ),
            FootPoints(
                heel=jnp.asarray(heel[1], dtype=float), toe=jnp.asarray(toe[1], dtype=float),
                contact=jnp.asarray(np.array([c[1] for c in contacts], float).reshape(-1, 3)),
            ),
        ))
    feet.sort(key=lambda f: FEET.index(f[0].side))
    if [f[0].side for f in feet] != list(FEET):
        raise ModelError("a body model needs exactly one right and one left foot", spec.source or None)

    mx = _topology_only_statics(mjx.put_model(mj))
    return BodyModel(
        mjx_model=mx,
        cmap=cmap,
        foot_points=tuple(f[1] for f in feet),
        host=_HostSide(spec, xml, mj, tuple(notes)),
        coordinate_names=tuple(names),
        coordinate_kinds=tuple(c.kind for c in indep),
        dependent_names=tuple(c.name for c in dep),
        root_index=tuple(root),
        actuated_index=tuple(actuated),
        foot_topology=tuple(f[0] for f in feet),
        body_names=tuple(mj.body(i).name for i in range(mj.nbody)),
        up_axis=int(spec.up_axis),
    )


__all__ = [
    "BodyModel",
    "CoordinateMap",
    "FEET",
    "FootIndex",
    "FootPoints",
    "FootTopology",
    "FootSpec",
    "PackedFunctions",
    "build_model",
    "model_to_mjcf",
]
