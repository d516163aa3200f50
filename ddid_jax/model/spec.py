"""Model description shared by every body-model source (OpenSim import, the 44-DOF skeleton).

A body model is described once, as plain frozen dataclasses, and turned into MJCF/MJX by
:func:`ddid_jax.model.build.build_model`. Both :mod:`ddid_jax.model.osim` and
:mod:`ddid_jax.model.skeleton` produce a :class:`ModelSpec`; nothing else builds MJCF.

Conventions
-----------
* A :class:`BodySpec` is attached to its parent through a *joint frame* ``F`` given by
  ``pos``/``quat`` in the parent's MuJoCo body frame. The joint is a sequence of elementary
  axes: first ``translations`` (slides along axes fixed in ``F``), then ``rotations`` (hinges,
  applied as successive body-fixed rotations). This is exactly OpenSim's ``CustomJoint``
  ``SpatialTransform`` (Simbody ``FunctionBased`` mobilizer) and MuJoCo's joint order.
* Each elementary axis carries a :class:`Function1D` of one *model coordinate*: the MuJoCo joint
  value is ``function(coordinate value)``. OpenSim's translations of the knee that are
  functions of the knee angle, and patellar coordinates coupled to it, are expressed this way.
* The frame after the joint (OpenSim's child frame ``M``) is the MuJoCo body frame. The body's
  inertial parameters (mass, centre of mass, inertia about the centre of mass) and the frames of
  its children are given in the body's *own* frame ``B``; ``child_pos``/``child_quat`` is the pose
  of ``B`` in ``M`` (identity for most models).
* Quaternions are ``(w, x, y, z)`` like MuJoCo's.
"""

from __future__ import annotations

import dataclasses
from typing import Literal, Sequence

from ddid_jax.constants import STANDARD_GRAVITY
import numpy as np

CoordinateKind = Literal["rotational", "translational"]


@dataclasses.dataclass(frozen=True)
class Function1D:
    """A scalar function of one variable stored as a piecewise polynomial.

    ``value(x) = sum_k coeffs[i, k] * (x - origins[i]) ** k`` on piece ``i``, where
    ``i = searchsorted(knots, x, side="right")``. ``knots`` has one entry fewer than there are
    pieces; the first and last pieces extend to -inf and +inf, which is how OpenSim's spline
    extrapolation (linear with the end slope) is represented. Every OpenSim function that body
    models use (Constant, LinearFunction, PolynomialFunction, SimmSpline, NaturalCubicSpline,
    PiecewiseLinearFunction, MultiplierFunction) is exactly representable.
    """

    knots: np.ndarray  # (P-1,)
    origins: np.ndarray  # (P,)
    coeffs: np.ndarray  # (P, D+1), ascending powers
    kind: str = "piecewise"

    @property
    def is_constant(self) -> bool:
        return self.coeffs.shape[0] == 1 and np.all(self.coeffs[:, 1:] == 0.0)

    @property
    def is_identity(self) -> bool:
        c = self.coeffs
        return (
            c.shape[0] == 1
            and c.shape[1] >= 2
            and float(c[0, 0] - self.origins[0] * c[0, 1]) == 0.0
            and float(c[0, 1]) == 1.0
            and np.all(c[0, 2:] == 0.0)
        )

    def __call__(self, x: np.ndarray | float) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        i = np.searchsorted(self.knots, x, side="right")
        u = x - self.origins[i]
        c = self.coeffs[i]
        out = np.zeros_like(u)
        for k in range(self.coeffs.shape[1] - 1, -1, -1):
            out = out * u + c[..., k]
        return out

    def scaled(self, s: float) -> "Function1D":
        return dataclasses.replace(self, coeffs=self.coeffs * float(s))

    # -- constructors -------------------------------------------------------------------------
    @staticmethod
    def constant(c: float) -> "Function1D":
        return Function1D(np.zeros(0), np.zeros(1), np.array([[float(c)]]), "constant")

    @staticmethod
    def linear(slope: float, intercept: float) -> "Function1D":
        return Function1D(
            np.zeros(0), np.zeros(1), np.array([[float(intercept), float(slope)]]), "linear"
        )

    @staticmethod
    def identity() -> "Function1D":
        return Function1D.linear(1.0, 0.0)

    @staticmethod
    def polynomial(coefficients_high_first: Sequence[float]) -> "Function1D":
        """OpenSim ``PolynomialFunction``: coefficients from the highest power down."""
        c = np.asarray(coefficients_high_first, dtype=float)[::-1].copy()
        if c.size == 0:
            c = np.zeros(1)
        return Function1D(np.zeros(0), np.zeros(1), c[None, :], "polynomial")

    @staticmethod
    def piecewise_linear(x: Sequence[float], y: Sequence[float]) -> "Function1D":
        """OpenSim ``PiecewiseLinearFunction``: linear between points, end segments extended."""
        x, y = _check_xy(x, y)
        slopes = np.diff(y) / np.diff(x)
        coeffs = np.stack([y[:-1], slopes], axis=1)
        return Function1D(x[1:-1].copy(), x[:-1].copy(), coeffs, "piecewise_linear")

    @staticmethod
    def simm_spline(x: Sequence[float], y: Sequence[float]) -> "Function1D":
        """OpenSim ``SimmSpline``: the Forsythe-Malcolm-Moler cubic spline.

        End conditions match the third derivatives of the cubics through the first and the last
        four points; outside ``[x0, xn]`` the spline continues linearly with its end slope, as
        ``SimmSpline::calcValue`` does.
        """
        x, y = _check_xy(x, y)
        b, c, d = _fmm_spline(x, y)
        n = x.size
        inner = np.stack([y[:-1], b[:-1], c[:-1], d[:-1]], axis=1)
        left = np.array([[y[0], b[0], 0.0, 0.0]])
        right = np.array([[y[-1], b[-1], 0.0, 0.0]])
        coeffs = np.concatenate([left, inner, right], axis=0)
        origins = np.concatenate([[x[0]], x[:-1], [x[-1]]])
        knots = x.copy()  # n knots -> n+1 pieces
        assert coeffs.shape[0] == n + 1
        return Function1D(knots, origins, coeffs, "simm_spline")

    @staticmethod
    def natural_cubic_spline(x: Sequence[float], y: Sequence[float]) -> "Function1D":
        """OpenSim ``NaturalCubicSpline`` (SimTK natural spline; linear extrapolation)."""
        from scipy.interpolate import CubicSpline

        x, y = _check_xy(x, y)
        cs = CubicSpline(x, y, bc_type="natural")
        c = cs.c[::-1].T  # (n-1, 4) ascending
        s0 = cs(x[0], 1)
        s1 = cs(x[-1], 1)
        coeffs = np.concatenate(
            [[[y[0], s0, 0.0, 0.0]], c, [[y[-1], s1, 0.0, 0.0]]], axis=0
        )
        origins = np.concatenate([[x[0]], x[:-1], [x[-1]]])
        return Function1D(x.copy(), origins, coeffs, "natural_cubic_spline")


def _check_xy(x: Sequence[float], y: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    if x.size != y.size or x.size < 2:
        raise ValueError(f"a spline needs >= 2 points with as many x as y (got {x.size}, {y.size})")
    if np.any(np.diff(x) <= 0):
        raise ValueError("spline x values must be strictly increasing")
    return x, y


def _fmm_spline(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Coefficients b, c, d of the FMM cubic spline (value y + b dx + c dx^2 + d dx^3)."""
    n = x.size
    if n == 2:
        s = (y[1] - y[0]) / (x[1] - x[0])
        return np.array([s, s]), np.zeros(2), np.zeros(2)
    h = np.diff(x)
    # Tridiagonal system for sigma (second derivatives / 6): diag, off-diagonal h, rhs.
    diag = np.zeros(n)
    rhs = np.zeros(n)
    delta = np.diff(y) / h
    diag[1:-1] = 2.0 * (h[:-1] + h[1:])
    rhs[1:-1] = delta[1:] - delta[:-1]
    diag[0] = -h[0]
    diag[-1] = -h[-1]
    if n > 3:
        r0 = rhs[2] / (x[3] - x[1]) - rhs[1] / (x[2] - x[0])
        r1 = rhs[n - 2] / (x[n - 1] - x[n - 3]) - rhs[n - 3] / (x[n - 2] - x[n - 4])
        rhs[0] = r0 * h[0] ** 2 / (x[3] - x[0])
        rhs[-1] = -r1 * h[-1] ** 2 / (x[n - 1] - x[n - 4])
    off = h
    # Thomas algorithm (symmetric tridiagonal).
    diag = diag.copy()
    for i in range(1, n):
        t = off[i - 1] / diag[i - 1]
        diag[i] -= t * off[i - 1]
        rhs[i] -= t * rhs[i - 1]
    sigma = np.zeros(n)
    sigma[-1] = rhs[-1] / diag[-1]
    for i in range(n - 2, -1, -1):
        sigma[i] = (rhs[i] - off[i] * sigma[i + 1]) / diag[i]
    b = np.zeros(n)
    c = np.zeros(n)
    d = np.zeros(n)
    b[-1] = delta[-1] + h[-1] * (sigma[-2] + 2.0 * sigma[-1])
    b[:-1] = delta - h * (sigma[1:] + 2.0 * sigma[:-1])
    d[:-1] = (sigma[1:] - sigma[:-1]) / h
    c = 3.0 * sigma
    d[-1] = d[-2]
    return b, c, d


@dataclasses.dataclass(frozen=True)
class AxisSpec:
    """One elementary joint axis: a MuJoCo hinge or slide whose value is ``function(coordinate)``.

    ``coordinate`` is ``None`` for an axis held at the constant ``function``.
    """

    kind: Literal["hinge", "slide"]
    axis: tuple[float, float, float]
    coordinate: str | None
    function: Function1D


@dataclasses.dataclass(frozen=True)
class CoordinateSpec:
    """A model coordinate (OpenSim ``Coordinate``).

    A coordinate is *independent* unless ``coupled_to`` names the independent coordinate it
    follows (OpenSim ``CoordinateCouplerConstraint``): then its value is
    ``coupling(value of coupled_to)``.
    """

    name: str
    kind: CoordinateKind
    default: float = 0.0
    range: tuple[float, float] = (-np.inf, np.inf)
    locked: bool = False
    coupled_to: str | None = None
    coupling: Function1D | None = None


@dataclasses.dataclass(frozen=True)
class GeomSpec:
    """A visual/contact primitive in the body frame ``B`` (MuJoCo geom attributes)."""

    type: Literal["box", "capsule", "sphere", "ellipsoid"]
    size: tuple[float, ...]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    fromto: tuple[float, ...] | None = None
    rgba: tuple[float, float, float, float] = (0.8, 0.6, 0.5, 1.0)


@dataclasses.dataclass(frozen=True)
class BodySpec:
    """A rigid segment and the joint that attaches it to its parent (see module docstring)."""

    name: str
    parent: str | None  # None: attached to the world
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float]
    translations: tuple[AxisSpec, ...]
    rotations: tuple[AxisSpec, ...]
    mass: float
    com: tuple[float, float, float]
    inertia: tuple[float, float, float, float, float, float]  # Ixx Iyy Izz Ixy Ixz Iyz about com, in B
    child_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    child_quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    joint_name: str = ""
    geoms: tuple[GeomSpec, ...] = ()
    sites: tuple[tuple[str, tuple[float, float, float]], ...] = ()  # named points in B


@dataclasses.dataclass(frozen=True)
class FootSpec:
    """Which bodies make a foot, and points on it (in the frame ``B`` of the named body).

    ``body`` receives the ground reaction wrench (OpenSim's ``calcn``). ``heel`` and ``toe`` span
    the calcaneus-toe segment used to assign force plates to feet; ``contact_points`` are the
    friction-cone points on the sole (name, body, position in that body's frame).
    """

    side: Literal["r", "l"]
    body: str
    heel: tuple[str, tuple[float, float, float]]
    toe: tuple[str, tuple[float, float, float]]
    contact_points: tuple[tuple[str, str, tuple[float, float, float]], ...] = ()


@dataclasses.dataclass(frozen=True)
class ModelSpec:
    """A whole body model: bodies in topological order, coordinates, feet, gravity."""

    name: str
    bodies: tuple[BodySpec, ...]
    coordinates: tuple[CoordinateSpec, ...]
    feet: tuple[FootSpec, ...]
    gravity: tuple[float, float, float] = (0.0, -STANDARD_GRAVITY, 0.0)
    up_axis: int = 1
    root_coordinates: tuple[str, ...] = ()
    source: str = ""
    height_m: float | None = None

    @property
    def mass(self) -> float:
        return float(sum(b.mass for b in self.bodies))

    def coordinate(self, name: str) -> CoordinateSpec:
        for c in self.coordinates:
            if c.name == name:
                return c
        raise KeyError(name)

    @property
    def independent_coordinates(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.coordinates if c.coupled_to is None)


# ------------------------------------------------------------------------------------------------
# JSON round trip (the motion database stores each subject's spec, so that a database is
# self-contained: the coordinate map cannot be recovered from MJCF alone)
# ------------------------------------------------------------------------------------------------
def _to_jsonable(obj):
    if isinstance(obj, np.ndarray):
        return {"__nd__": obj.tolist()}
    if dataclasses.is_dataclass(obj):
        return {"__dc__": type(obj).__name__, **{f.name: _to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}}
    if isinstance(obj, (list, tuple)):
        return [_to_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return {"__float__": repr(obj)}
    return obj


_CLASSES = {}


def _from_jsonable(obj):
    if isinstance(obj, dict):
        if "__nd__" in obj:
            return np.asarray(obj["__nd__"], dtype=float)
        if "__float__" in obj:
            return float(obj["__float__"])
        cls = _CLASSES[obj["__dc__"]]
        kwargs = {k: _from_jsonable(v) for k, v in obj.items() if k != "__dc__"}
        for f in dataclasses.fields(cls):
            if isinstance(kwargs.get(f.name), list):
                kwargs[f.name] = _tuplify(kwargs[f.name])
        return cls(**kwargs)
    if isinstance(obj, list):
        return [_from_jsonable(v) for v in obj]
    return obj


def _tuplify(v):
    return tuple(_tuplify(x) if isinstance(x, list) else x for x in v)


def spec_to_json(spec: ModelSpec) -> str:
    """Serialise a :class:`ModelSpec` (exactly; floats keep all their digits)."""
    import json

    return json.dumps(_to_jsonable(spec))


def spec_from_json(text: str) -> ModelSpec:
    """Inverse of :func:`spec_to_json`."""
    import json

    spec = _from_jsonable(json.loads(text))
    if not isinstance(spec, ModelSpec):
        raise ValueError("JSON text does not describe a ModelSpec")
    return spec


_CLASSES.update(
    {c.__name__: c for c in (Function1D, AxisSpec, CoordinateSpec, GeomSpec, BodySpec, FootSpec, ModelSpec)}
)
