"""A simulatable body: the dynamics' MJCF with foot collision geometry, a floor, joint limits,
coupled joints as equality constraints and PD actuation on every actuated coordinate.

:func:`simulation_body` turns a :class:`~ddid_jax.model.build.BodyModel` into a MuJoCo model
that :func:`mujoco.mj_step`, :func:`mujoco.rollout.rollout` and :func:`mujoco.mjx.step` can run.
The bodies, joints, masses, centres of mass and inertias are the model's own (its runtime
parameters: an edited gravity or a shoe's mass is what the simulation sees); what is added:

* **Foot geometry**: a sphere of radius :attr:`SimConfig.contact_radius` at each of the model's
  contact points (the points the solver's contact forces act at), raised by its radius along
  the model's up axis in the default pose, so that its lowest point is the contact point. The
  spheres collide with the floor only (``contype`` 1, ``conaffinity`` 0; the floor 0, 1).
* **Floor**: a plane at ``floor_height`` along the up axis with friction ``mu`` (sliding;
  torsional and rolling friction off), pyramidal friction cones as the solver has them.
* **Contact model**: ``solref`` (0.01 s, 1.0) (a critically damped contact with a 10 ms time
  constant, stiff enough that a standing body sinks about a millimetre), ``solimp`` (0.95, 0.99,
  1 mm), timestep :attr:`SimConfig.timestep` (2 ms), the ``implicitfast`` integrator (the PD
  damping is integrated implicitly), warm start off so that a state and its controls determine
  the next state exactly (the sampler's saved states are replayed bit for bit).
* **Coordinates**: each independent coordinate drives one MuJoCo joint that is a linear function
  of it (``qpos = a q + b``; OpenSim's mirrored left-hip axes have ``a = -1``). Every other joint
  (a knee's translations, a patella, a constant offset) follows its coordinate through an
  ``equality`` joint constraint: MuJoCo's quartic in the driving joint, fitted by least squares
  over the coordinate's range (OpenSim's knee splines are fitted to about 0.1 mm and 0.01 rad;
  the worst fit error is in :attr:`SimBody.notes`).
* **Joint limits**: each actuated coordinate's range from the model where it is finite (widened
  by :attr:`SimConfig.limit_margin`), none on the root.
* **PD actuation**: a ``general`` actuator on the driving joint of each actuated coordinate, with
  gear ``1/a`` (its length and force are the coordinate's) and an affine bias, so that its force is
  ``ctrl - kp q - kd qd``: the control of a step is ``kp * target + kd * target velocity +
  feed-forward torque`` (:meth:`SimBody.controls`). The root is unactuated.

PD gains (the same for every controller variant of one body): ``kp = kappa * m g * 1 m`` per
radian, with ``kappa`` :attr:`SimConfig.kp_body_weights` (0.5) on the joints between the pelvis and
the feet and on those whose subtree carries at least half the body mass (the lumbar joints), and
``kappa`` scaled by twice the subtree's mass fraction elsewhere (arms, head); capped at
``omega_max^2 M_jj`` with ``omega_max dt = 0.4`` (``M_jj`` the joint's diagonal of the mass matrix
in the default pose) so that the explicit position feedback of the lightest joints (toes) stays
stable. ``kd = 2 sqrt(kp M_jj)``: each joint critically damped on its own inertia.
"""

from __future__ import annotations

import copy
import dataclasses
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
from jaxtyping import Float

from ddid_jax.errors import InputError, ModelError
from ddid_jax.model.build import BodyModel, _HOST_FIELDS, model_to_mjcf

__all__ = ["SimBody", "SimConfig", "resting_point_heights", "simulation_body"]


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """How a :class:`~ddid_jax.model.build.BodyModel` is made simulatable (see the module's text)."""

    timestep: float = 0.002
    contact_radius: float = 0.01
    solref: tuple[float, float] = (0.01, 1.0)
    solimp: tuple[float, float, float] = (0.95, 0.99, 0.001)
    kp_body_weights: float = 0.5
    omega_dt_max: float = 0.4
    limit_margin: float = 0.2
    poly_degree: int = 4


@dataclasses.dataclass(frozen=True)
class SimBody:
    """A simulatable MuJoCo model of a body model and how its coordinates sit in it.

    Attributes:
        model: the dynamics' body model it was made from.
        mj: the MuJoCo model (treat as read-only; :meth:`with_floor` gives another floor).
        mjcf: its MJCF text.
        drive_qpos: (nc,) the qpos address of each coordinate's driving joint.
        drive_slope, drive_offset: (nc,) ``qpos = slope * q + offset`` of that joint.
        actuated: (na,) coordinate indices of the actuators, in actuator order
            (``model.actuated_index``).
        kp, kd: (na,) PD gains [N m/rad, N m s/rad] (N/m for a translation).
        foot_geoms: per foot (right, left), the geom ids of its contact spheres.
        floor_geom: the floor's geom id.
        floor_height: [m] along the up axis.
        mu: the floor's friction coefficient.
        notes: what the conversion approximated.
    """

    model: BodyModel
    mj: mujoco.MjModel
    mjcf: str
    drive_qpos: np.ndarray
    drive_slope: np.ndarray
    drive_offset: np.ndarray
    actuated: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    foot_geoms: tuple[np.ndarray, np.ndarray]
    floor_geom: int
    floor_height: float
    mu: float
    notes: tuple[str, ...]

    @property
    def na(self) -> int:
        return int(self.actuated.size)

    def coordinates(self, qpos: Float[np.ndarray, "... nq"]) -> Float[np.ndarray, "... nc"]:
        """The model's coordinates of MuJoCo positions (the driving joints, unscaled)."""
        qpos = np.asarray(qpos)
        return (qpos[..., self.drive_qpos] - self.drive_offset) / self.drive_slope

    def coordinate_velocities(self, qvel: Float[np.ndarray, "... nv"]) -> Float[np.ndarray, "... nc"]:
        qvel = np.asarray(qvel)
        return qvel[..., self.drive_qpos] / self.drive_slope  # every joint has one dof: qpos and qvel addresses agree

    def state_of(self, q: Float[np.ndarray, " nc"], qd: Float[np.ndarray, " nc"]) -> tuple[np.ndarray, np.ndarray]:
        """MuJoCo (qpos, qvel) of coordinates and their velocities: the dynamics' coordinate map for
        the driving joints, and the simulation's own quartics for the coupled ones (so that the
        state satisfies its equality constraints exactly, and the first step has no constraint
        violation to correct)."""
        qpos, qvel, _, _ = self.model.cmap.host_lift(np.asarray(q, float)[None], np.asarray(qd, float)[None])
        qpos, qvel = qpos[0], qvel[0]
        m = self.mj
        for e in range(m.neq):
            if m.eq_type[e] != mujoco.mjtEq.mjEQ_JOINT:
                continue
            j1, j2 = int(m.eq_obj1id[e]), int(m.eq_obj2id[e])
            c = m.eq_data[e, :5]
            a1, v1 = int(m.jnt_qposadr[j1]), int(m.jnt_dofadr[j1])
            if j2 < 0:
                qpos[a1], qvel[v1] = c[0] + m.qpos0[a1], 0.0
                continue
            a2, v2 = int(m.jnt_qposadr[j2]), int(m.jnt_dofadr[j2])
            x = qpos[a2] - m.qpos0[a2]
            qpos[a1] = m.qpos0[a1] + np.polynomial.polynomial.polyval(x, c)
            qvel[v1] = np.polynomial.polynomial.polyval(x, np.polynomial.polynomial.polyder(c)) * qvel[v2]
        return qpos, qvel

    def controls(
        self,
        target: Float[np.ndarray, "... na"],
        feedforward: Float[np.ndarray, "... na"] | None = None,
        target_velocity: Float[np.ndarray, "... na"] | None = None,
    ) -> Float[np.ndarray, "... na"]:
        """Actuator controls for PD targets (actuated coordinates), their target velocities
        (default zero) and feed-forward torques: the actuator force is then
        ``kp (target - q) + kd (target_velocity - qd) + feedforward``."""
        target = np.asarray(target, float)
        # the actuator's length is qpos / slope = q + offset / slope (see the module's text)
        u = self.kp * (target + (self.drive_offset / self.drive_slope)[self.actuated])
        if target_velocity is not None:
            u = u + self.kd * np.asarray(target_velocity, float)
        if feedforward is not None:
            u = u + np.asarray(feedforward, float)
        return u

    def with_floor(self, floor_height: float | None = None, mu: float | None = None) -> "SimBody":
        """The same body over another floor height [m] or friction coefficient."""
        m = copy.copy(self.mj)
        h = self.floor_height if floor_height is None else float(floor_height)
        f = self.mu if mu is None else _checked_mu(mu)
        up = self.model.up_axis
        m.geom_pos[self.floor_geom, up] = h
        m.geom_friction[self.floor_geom, 0] = f
        return dataclasses.replace(self, mj=m, floor_height=h, mu=f)


def _checked_mu(mu: float) -> float:
    mu = float(mu)
    if not (np.isfinite(mu) and mu > 0):
        raise InputError(f"the floor's friction coefficient must be a positive number, got {mu}")
    return mu


def resting_point_heights(
    model: BodyModel,
    q: Float[np.ndarray, "T nc"],
    contact: np.ndarray,
    floor_height: float,
    *,
    percentile: float = 10.0,
    limits: tuple[float, float] = (-0.02, 0.05),
) -> np.ndarray:
    """(2, M) where each contact point of each foot rests above the floor in a motion [m]: the
    ``percentile``-th percentile of its height over the frames its foot is in contact (low, so that
    a heel that rises before toe-off or a toe that lands late counts where it rests), clipped to
    ``limits``; zero for a foot never in contact. Motion capture puts the model's contact points a
    centimetre or more above or below the floor where the real foot stood (marker placement, the
    model's foot, soft tissue): fitting the foot spheres to it keeps the simulated stance foot at
    the reference's pitch."""
    from ddid_jax.contact import _point_kinematics_sequence

    q = np.asarray(q, float)
    c = np.asarray(contact, bool)
    pts, _ = _point_kinematics_sequence(model, q, np.zeros_like(q))  # (T, 2, M, 3), host MuJoCo; cached per clip
    out = np.zeros((2, pts.shape[2]))
    for side in range(2):
        on = c[:, side]
        if on.any():
            h = pts[on, side, :, model.up_axis] - float(floor_height)
            out[side] = np.clip(np.percentile(h, percentile, axis=0), *limits)
    return out


def _fmt(v) -> str:
    return " ".join(repr(float(x)) for x in np.atleast_1d(v))


def simulation_body(
    model: BodyModel,
    *,
    floor_height: float = 0.0,
    mu: float = 0.8,
    point_heights: Float[np.ndarray, "2 M"] | None = None,
    fit_range: Float[np.ndarray, "nc 2"] | None = None,
    config: SimConfig = SimConfig(),
) -> SimBody:
    """A simulatable MuJoCo model of ``model`` (see the module's text for what is added).

    ``point_heights`` (2, M): the height [m] above the floor at which each contact point of each
    foot (right, left) rests when the foot is planted (:func:`resting_point_heights` of a
    reference); each sphere is then lowered by it, so that its lowest point reaches the floor
    where the reference's planted foot is (default: zero, the spheres' lowest points are the
    contact points).

    Raises:
        ModelError: the model has no contact points on a foot, or a coordinate drives no joint
            linearly (the simulation needs a joint whose position is the coordinate).
    """
    if not isinstance(model, BodyModel):
        raise InputError(f"model must be a ddid_jax BodyModel, got {type(model).__name__}")
    mu = _checked_mu(mu)
    if not np.isfinite(floor_height):
        raise InputError(f"floor_height must be a finite number [m], got {floor_height}")
    if fit_range is not None:
        fit_range = np.asarray(fit_range, float)
        if fit_range.shape != (model.nc, 2) or not np.isfinite(fit_range).all() or np.any(fit_range[:, 1] < fit_range[:, 0]):
            raise InputError(f"fit_range must be a finite ({model.nc}, 2) array of (low, high) per coordinate")
    spec = model.spec
    feet = model.feet
    for f in feet:
        if len(f.contact_points) == 0:
            raise ModelError(
                f"model {model.name!r}: foot {f.side!r} has no contact points, so the simulation has no foot "
                "geometry to stand on (give the model's FootSpec contact_points)", spec.source or None)
    xml, joints, _ = model_to_mjcf(spec)
    c = model.host.c_model
    names = [c.joint(j).name for j in range(c.njnt)]
    fn_of = {jn: (coord, fn) for jn, coord, fn in joints}
    coords = list(model.coordinate_names)
    dep = {cs.name: cs for cs in spec.coordinates if cs.coupled_to is not None}
    notes: list[str] = []

    # -- the driving joint of each coordinate: a joint linear in it ---------------------------
    # the first joint linear in its coordinate drives it, unless a later one is the identity
    drive: dict[str, tuple[str, float, float]] = {}
    for jn in names:
        coord, fn = fn_of[jn]
        c0 = fn.coeffs
        if coord not in coords or c0.shape[0] != 1 or c0.shape[1] < 2 or np.any(c0[0, 2:] != 0.0) or c0[0, 1] == 0.0:
            continue
        a = float(c0[0, 1])
        if coord not in drive or (fn.is_identity and drive[coord][1:] != (1.0, 0.0)):
            drive[coord] = (jn, a, float(c0[0, 0] - fn.origins[0] * a))
    missing = [n for n in coords if n not in drive]
    if missing:
        raise ModelError(
            f"model {model.name!r}: coordinate(s) {missing} move no MuJoCo joint linearly, so the simulation "
            "cannot actuate them", spec.source or None)

    def ranged(name: str) -> tuple[float, float]:
        lo, hi = spec.coordinate(name).range
        return (float(lo), float(hi))

    # -- MJCF edits ----------------------------------------------------------------------------
    root = ET.fromstring(xml)
    opt = root.find("option")
    opt.set("timestep", repr(float(config.timestep)))
    opt.set("integrator", "implicitfast")
    opt.set("cone", "pyramidal")
    for fl in opt.findall("flag"):
        opt.remove(fl)
    ET.SubElement(opt, "flag", warmstart="disable")
    world = root.find("worldbody")
    floor = world.find("geom[@name='floor']")
    up = np.zeros(3)
    up[model.up_axis] = 1.0
    floor.set("pos", _fmt(up * float(floor_height)))
    floor.set("contype", "0")
    floor.set("conaffinity", "1")
    floor.set("condim", "3")
    floor.set("friction", f"{mu!r} 0 0")
    floor.set("solref", _fmt(config.solref))
    floor.set("solimp", _fmt(config.solimp))
    floor.set("size", "50 50 0.05")
    bodies = {b.get("name"): b for b in root.iter("body")}
    # default-pose orientation of each body (the up direction in body frames)
    d0 = mujoco.MjData(c)
    d0.qpos[:] = model.default_qpos()
    mujoco.mj_kinematics(c, d0)
    foot_geom_names: list[list[str]] = []
    if point_heights is not None:
        ph = [np.asarray(h, float).reshape(-1) for h in point_heights]
        if len(ph) != 2 or any(h.size != len(f.contact_points) or not np.isfinite(h).all() for h, f in zip(ph, feet)):
            raise InputError(f"point_heights must give a finite height for each contact point of each foot "
                             f"({[len(f.contact_points) for f in feet]})")
    else:
        ph = [np.zeros(len(f.contact_points)) for f in feet]
    for side, f in enumerate(feet):
        gl = []
        for k, (bid, p) in enumerate(f.contact_points):
            bname = model.body_names[bid]
            up_b = d0.xmat[bid].reshape(3, 3).T @ up
            centre = np.asarray(p, float) + (config.contact_radius - ph[side][k]) * up_b
            gname = f"contact_{f.side}_{k}"
            ET.SubElement(bodies[bname], "geom", name=gname, type="sphere", size=repr(config.contact_radius),
                          pos=_fmt(centre), contype="1", conaffinity="0", condim="3", group="2",
                          rgba="0.2 0.7 0.3 1", friction=f"{mu!r} 0 0", solref=_fmt(config.solref),
                          solimp=_fmt(config.solimp))
            gl.append(gname)
        foot_geom_names.append(gl)
    # joint limits on the actuated coordinates
    jel = {j.get("name"): j for j in root.iter("joint")}
    for i in model.actuated_index:
        name = coords[i]
        lo, hi = ranged(name)
        if np.isfinite(lo) and np.isfinite(hi) and hi > lo:
            jn, a, b = drive[name]
            lims = sorted([a * (lo - config.limit_margin) + b, a * (hi + config.limit_margin) + b])
            jel[jn].set("limited", "true")
            jel[jn].set("range", _fmt(lims))
    # equality constraints for every joint that is not a driving joint
    eq = ET.SubElement(root, "equality")
    eq_solref = _fmt([2.0 * config.timestep, 1.0])  # as stiff as MuJoCo allows (a time constant of two steps)
    driving = {v[0] for v in drive.values()}
    worst_fit = 0.0
    for jn in names:
        if jn in driving:
            continue
        coord, fn = fn_of[jn]
        if coord == "" or fn.is_constant:
            ET.SubElement(eq, "joint", joint1=jn, polycoef=_fmt([float(fn(0.0)), 0, 0, 0, 0]),
                          solref=eq_solref, solimp="0.99 0.9999 0.001")
            continue
        base = dep[coord].coupled_to if coord in dep else coord
        dj, a, b = drive[base]
        lo, hi = ranged(base) if fit_range is None else (float(fit_range[coords.index(base)][0]), float(fit_range[coords.index(base)][1]))
        if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
            lo, hi = -np.pi, np.pi
        qs = np.linspace(lo, hi, 201)
        vals = dep[coord].coupling(qs) if coord in dep else qs
        y = np.asarray(fn(vals), float)
        x = a * qs + b
        deg = config.poly_degree
        coef = np.polynomial.polynomial.polyfit(x, y, deg)
        worst_fit = max(worst_fit, float(np.max(np.abs(np.polynomial.polynomial.polyval(x, coef) - y))))
        coef = np.concatenate([coef, np.zeros(5 - coef.size)])
        ET.SubElement(eq, "joint", joint1=jn, joint2=dj, polycoef=_fmt(coef), solref=eq_solref, solimp="0.99 0.9999 0.001")
    if worst_fit > 0:
        notes.append(f"coupled joints follow quartics of their coordinates (worst fit error {worst_fit:.2e} over the coordinates' ranges)")
    # actuators: gains filled in after compiling (they need the mass matrix)
    act = ET.SubElement(root, "actuator")
    for i in model.actuated_index:
        jn, a, b = drive[coords[i]]
        ET.SubElement(act, "general", name=f"pd:{coords[i]}", joint=jn, gear=repr(1.0 / a),
                      gaintype="fixed", gainprm="1", biastype="affine", biasprm="0 0 0", ctrllimited="false")
    ET.indent(root)
    text = ET.tostring(root, encoding="unicode")
    try:
        mj = mujoco.MjModel.from_xml_string(text)
    except Exception as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ModelError(f"MuJoCo could not compile the simulation model: {msg}", spec.source or None) from exc
    if mj.nq != c.nq or mj.nbody != c.nbody:
        raise ModelError("internal error: the simulation model's bodies or joints differ from the model's", spec.source or None)
    # the runtime physical parameters of the model (edited gravity, masses) replace the MJCF's
    rt = model.mj_model
    for n in _HOST_FIELDS:
        getattr(mj, n)[:] = getattr(rt, n)
    mj.opt.gravity[:] = rt.opt.gravity
    mj.body_sameframe[:] = 0

    # -- PD gains --------------------------------------------------------------------------------
    d = mujoco.MjData(mj)
    d.qpos[:] = model.default_qpos()
    mujoco.mj_forward(mj, d)
    full = np.zeros((mj.nv, mj.nv))
    mujoco.mj_fullM(mj, d, full)
    bw = float(np.sum(mj.body_mass)) * float(np.linalg.norm(mj.opt.gravity) or 9.80665)
    foot_ancestors: set[int] = set()
    for f in feet:
        b = f.body_id
        while b > 0:
            foot_ancestors.add(b)
            b = int(mj.body_parentid[b])
    total = float(np.sum(mj.body_mass))
    subtree = mj.body_subtreemass
    acts = np.asarray(model.actuated_index, int)
    kp = np.zeros(acts.size)
    kd = np.zeros(acts.size)
    omega_max = config.omega_dt_max / config.timestep
    for k, i in enumerate(acts):
        jn, a, _ = drive[coords[i]]
        jid = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_JOINT, jn)
        bid = int(mj.jnt_bodyid[jid])
        dof = int(mj.jnt_dofadr[jid])
        frac = float(subtree[bid]) / total
        kappa = config.kp_body_weights * (1.0 if (bid in foot_ancestors or frac >= 0.5) else min(1.0, 2.0 * frac))
        m_jj = float(full[dof, dof]) * a * a  # the coordinate's own inertia
        kp[k] = min(kappa * bw, omega_max ** 2 * m_jj)
        kd[k] = 2.0 * np.sqrt(kp[k] * m_jj)
        mj.actuator_biasprm[k, :3] = (0.0, -kp[k], -kd[k])
    drive_qpos = np.array([mj.jnt_qposadr[mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_JOINT, drive[n][0])] for n in coords])
    foot_geoms = tuple(np.array([mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_GEOM, g) for g in gl]) for gl in foot_geom_names)
    return SimBody(
        model=model, mj=mj, mjcf=text, drive_qpos=drive_qpos,
        drive_slope=np.array([drive[n][1] for n in coords]), drive_offset=np.array([drive[n][2] for n in coords]),
        actuated=acts, kp=kp, kd=kd, foot_geoms=foot_geoms,
        floor_geom=mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_GEOM, "floor"), floor_height=float(floor_height), mu=mu,
        notes=tuple(notes),
    )
