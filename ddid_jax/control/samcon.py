"""SAMCON: sampling-based tracking of a reference motion (Liu et al. 2010), with feed-forward torques.

The reference (coordinates at its frame times, and a feed-forward torque per actuated
coordinate) is cut into control windows of :attr:`SamconConfig.window_s` (0.1 s). Per window:

1. ``samples`` rollouts start from the ``save`` states kept at the end of the previous window
   (sample ``i`` from saved state ``i mod n_saved``: each saved state gets an equal share, as in
   Liu et al. 2010); the first window starts from the reference's first frame.
2. Each rollout's PD targets are the reference's actuated coordinates (linearly interpolated to
   the simulation steps) plus one random offset per coordinate held over the window, drawn from
   ``N(0, sigma^2)`` (:attr:`SamconConfig.sigma_rad` for rotations, ``sigma_m`` for
   translations), their target velocities the reference's; its actuator controls add the
   feed-forward torque track
   (:meth:`~ddid_jax.control.sim.SimBody.controls`).
3. The end state of each rollout is scored by :func:`window_cost` against the reference at the
   window's end; the ``save`` cheapest that did not fall are kept.

After the last window the cheapest saved state is traced back through its parents, its open-loop
controls are assembled and replayed from the first state in one rollout: the replay reproduces
the saved end state exactly (warm start is off in :mod:`ddid_jax.control.sim`), and the tracked
motion is read from it. Random numbers come from ``numpy.random.default_rng(seed)``: a run is
deterministic for a seed, engine and thread count.

Rollouts run on MuJoCo's multi-threaded native rollout (:mod:`mujoco.rollout`, ``engine="rollout"``)
or on ``jax.vmap`` of an ``mjx.step`` scan (``engine="mjx"``). Which one is faster on a CPU was
measured, not assumed: ``experiments/control.py`` times both on the same batch (its report has
the numbers); the default is the one that measured faster there, the native rollout.

The cost (Liu et al. 2010, Section 4.2, with our weights; every term a squared error against
the reference at the window's end):

* pose: ``w_pose`` 1 times the sum over actuated coordinates of the angle error [rad^2] (a
  translation's in m^2), plus ``w_velocity`` 0.01 times the sum of their velocity errors;
* root: ``w_root_orientation`` 5 times the pelvis's rotation angle error [rad^2] and
  ``w_root_position`` 100 times its position error [m^2];
* end effectors: ``w_end_effector`` 30 times the sum over feet of the error of the foot's position
  relative to the centre of mass [m^2] (its height above the floor counts twice: once alone);
* centre of mass: ``w_com`` 20 times its position error, plus ``w_com_velocity`` 1 times its
  velocity error;
* balance: ``w_balance`` 20 times the error of the horizontal offset from the feet's midpoint to
  the centre of mass [m^2].

A rollout *falls* when the pelvis drops below half its reference height or strays more than
:attr:`SamconConfig.fall_distance_m` (0.5 m) from the reference; a fallen rollout is never saved.
"""

from __future__ import annotations

import dataclasses
import os
import time as _time
from typing import Callable, Literal

import mujoco
import numpy as np
from jaxtyping import Float
from mujoco import rollout as mj_rollout

from ddid_jax.control.sim import SimBody
from ddid_jax.errors import InputError

__all__ = ["check_finite_frames", "Reference", "SamconConfig", "SamconResult", "samcon", "window_cost", "replay", "Rollouts"]

_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


@dataclasses.dataclass(frozen=True)
class SamconConfig:
    """SAMCON's settings (see the module's text; the weights are the cost's)."""

    samples: int = 500
    save: int = 100
    window_s: float = 0.1
    sigma_rad: float = 0.1
    sigma_m: float = 0.005
    seed: int = 0
    fall_distance_m: float = 0.5
    engine: Literal["rollout", "mjx"] = "rollout"
    threads: int | None = None
    w_pose: float = 130.0
    w_velocity: float = 1.0
    w_root_orientation: float = 130.0
    w_root_position: float = 400.0
    w_root_velocity: float = 1.0
    w_end_effector: float = 1100.0
    w_com: float = 1100.0
    w_com_velocity: float = 100.0
    w_balance: float = 1100.0

    def checked(self) -> "SamconConfig":
        for name in ("samples", "save"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise InputError(f"{name} must be a positive whole number, got {v!r}")
        if self.save > self.samples:
            raise InputError(f"nSave ({self.save}) cannot exceed nSample ({self.samples}): only sampled states can be saved")
        if not (np.isfinite(self.window_s) and self.window_s > 0):
            raise InputError(f"window_s must be a positive number of seconds, got {self.window_s}")
        if self.engine not in ("rollout", "mjx"):
            raise InputError(f"engine must be 'rollout' or 'mjx', got {self.engine!r}")
        return self


def check_finite_frames(name: str, a: np.ndarray, what: str = "the reference's") -> None:
    """One error line naming how many frames (rows) of ``a`` hold NaN or infinite values."""
    a = np.asarray(a, np.float64)
    bad = ~np.isfinite(a).reshape(a.shape[0], -1).all(axis=1)
    if bad.any():
        raise InputError(f"{what} {name} has {int(bad.sum())} frame(s) with NaN or infinite values "
                         f"(first at frame {int(np.argmax(bad))}); fill or trim them before tracking")


@dataclasses.dataclass(frozen=True)
class Reference:
    """What SAMCON tracks: coordinates at frame times and a feed-forward torque track.

    Attributes:
        time: (T,) s, increasing.
        q: (T, nc) the model's coordinates.
        qd: (T, nc) their rates (the first frame's start the simulation).
        feedforward: (T, na) torques on the actuated coordinates (``model.actuated_index``) [N m],
            zeros for PD alone.
    """

    time: Float[np.ndarray, " T"]
    q: Float[np.ndarray, "T nc"]
    qd: Float[np.ndarray, "T nc"]
    feedforward: Float[np.ndarray, "T na"]

    def checked(self, sim: SimBody) -> "Reference":
        t, q, qd, ff = (np.asarray(x, np.float64) for x in (self.time, self.q, self.qd, self.feedforward))
        nc, na = sim.model.nc, sim.na
        if t.ndim != 1 or t.size < 2:
            raise InputError(f"the reference needs at least two frame times, got shape {t.shape}")
        if q.shape != (t.size, nc) or qd.shape != (t.size, nc):
            raise InputError(f"the reference's q and qd must be ({t.size}, {nc}) for model {sim.model.name!r}; got {q.shape}, {qd.shape}")
        if ff.shape != (t.size, na):
            raise InputError(f"the feed-forward torques must be ({t.size}, {na}) (the actuated coordinates), got {ff.shape}")
        for name, a in (("time", t), ("q", q), ("qd", qd), ("feed-forward torques", ff)):
            check_finite_frames(name, a)
        if np.any(np.diff(t) <= 0):
            raise InputError("the reference's frame times must increase")
        return Reference(t, q, qd, ff)


@dataclasses.dataclass
class SamconResult:
    """A tracked motion.

    Attributes:
        time: (S + 1,) s, the simulation's step times from the reference's start.
        qpos, qvel: (S + 1, nq / nv) the replayed simulation.
        controls: (S, na) the open-loop actuator controls of the best path.
        offsets: (W, na) the PD-target offsets of the best path per window.
        window_steps: (W + 1,) the first step of each window (and the end).
        window_cost: (W,) the best path's cost at each window's end.
        fell: whether every sample of some window fell (the motion then ends there).
        tracked_steps: how many steps the best path covers (S unless it fell).
        replay_error: max |qpos| difference between the replay and the sampled end state.
        seconds: wall time of the sampling and of the replay.
        simulated_steps: steps simulated by the sampling (all rollouts).
    """

    time: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    controls: np.ndarray
    offsets: np.ndarray
    window_steps: np.ndarray
    window_cost: np.ndarray
    fell: bool
    tracked_steps: int
    replay_error: float
    seconds: dict[str, float]
    simulated_steps: int


# ------------------------------------------------------------------------------------------------
# Features of states, for the cost
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass
class _Features:
    q: np.ndarray  # (B, nc)
    qd: np.ndarray
    root_pos: np.ndarray  # (B, 3) pelvis origin
    root_mat: np.ndarray  # (B, 3, 3)
    com: np.ndarray  # (B, 3)
    com_vel: np.ndarray
    feet: np.ndarray  # (B, 2, 3) foot body origins


def _features(sim: SimBody, qpos: np.ndarray, qvel: np.ndarray, data: mujoco.MjData | None = None) -> _Features:
    m = sim.mj
    d = mujoco.MjData(m) if data is None else data
    B = qpos.shape[0]
    root = int(m.jnt_bodyid[0])
    feet_ids = [f.body_id for f in sim.model.feet]
    out = dict(root_pos=np.zeros((B, 3)), root_mat=np.zeros((B, 3, 3)), com=np.zeros((B, 3)), com_vel=np.zeros((B, 3)),
               feet=np.zeros((B, 2, 3)))
    for b in range(B):
        d.qpos[:] = qpos[b]
        d.qvel[:] = qvel[b]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_comVel(m, d)
        mujoco.mj_subtreeVel(m, d)
        out["root_pos"][b] = d.xpos[root]
        out["root_mat"][b] = d.xmat[root].reshape(3, 3)
        out["com"][b] = d.subtree_com[0]
        out["com_vel"][b] = d.subtree_linvel[0]
        out["feet"][b] = d.xpos[feet_ids]
    return _Features(q=sim.coordinates(qpos), qd=sim.coordinate_velocities(qvel), **out)


def _rotation_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle [rad] of the relative rotation between rotation matrices (..., 3, 3)."""
    r = np.einsum("...ji,...jk->...ik", a, b)
    c = np.clip((np.trace(r, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    return np.arccos(c)


def window_cost(sim: SimBody, cfg: SamconConfig, f: _Features, ref: _Features, k: int) -> np.ndarray:
    """The cost of each state of ``f`` against frame ``k`` of the reference's features (the
    module's text); inf where the state fell."""
    up = sim.model.up_axis
    horiz = [i for i in range(3) if i != up]
    act = sim.actuated
    dq = f.q[:, act] - ref.q[k, act]
    dqd = f.qd[:, act] - ref.qd[k, act]
    e_pose = cfg.w_pose * np.mean(dq ** 2, 1) + cfg.w_velocity * np.mean(dqd ** 2, 1)
    e_root = (cfg.w_root_orientation * _rotation_angle(f.root_mat, ref.root_mat[k]) ** 2
              + cfg.w_root_position * np.sum((f.root_pos - ref.root_pos[k]) ** 2, 1))
    rot = np.asarray([i for i in sim.model.root_index if sim.model.coordinate_kinds[i] != "translation"], int)
    if rot.size:
        e_root = e_root + cfg.w_root_velocity * np.mean((f.qd[:, rot] - ref.qd[k, rot]) ** 2, 1)
    rel = f.feet - f.com[:, None, :]
    rel_ref = ref.feet[k] - ref.com[k][None, :]
    height = f.feet[..., up] - ref.feet[k][:, up]
    e_end = cfg.w_end_effector * (np.mean(np.sum((rel - rel_ref) ** 2, 2), 1) + np.mean(height ** 2, 1))
    e_com = cfg.w_com * np.sum((f.com - ref.com[k]) ** 2, 1) + cfg.w_com_velocity * np.sum((f.com_vel - ref.com_vel[k]) ** 2, 1)
    bal = (f.com - f.feet.mean(1))[:, horiz]
    bal_ref = (ref.com[k] - ref.feet[k].mean(0))[horiz]
    e_bal = cfg.w_balance * np.sum((bal - bal_ref) ** 2, 1)
    cost = e_pose + e_root + e_end + e_com + e_bal
    return np.where(fell(sim, cfg, f, ref, k), np.inf, cost)


def fell(sim: SimBody, cfg: SamconConfig, f: _Features, ref: _Features, k: int) -> np.ndarray:
    """Whether each state has fallen: the pelvis below half its reference height above the floor,
    or more than ``fall_distance_m`` from the reference's pelvis."""
    up = sim.model.up_axis
    h = f.root_pos[:, up] - sim.floor_height
    h_ref = ref.root_pos[k, up] - sim.floor_height
    far = np.linalg.norm(f.root_pos - ref.root_pos[k], axis=1) > cfg.fall_distance_m
    bad = ~np.isfinite(f.root_pos).all(1)
    return (h < 0.5 * h_ref) | far | bad


# ------------------------------------------------------------------------------------------------
# Batched rollouts
# ------------------------------------------------------------------------------------------------
class Rollouts:
    """Batched open-loop rollouts of one simulatable body (native MuJoCo or MJX).

    ``run(states, controls)`` takes (B, nstate) full-physics states and (B, S, na) controls and
    returns the (B, S, nstate) states after each step.
    """

    def __init__(self, sim: SimBody, engine: str = "rollout", threads: int | None = None):
        self.sim, self.engine = sim, engine
        m = sim.mj
        self.nstate = mujoco.mj_stateSize(m, _STATE)
        self.nq, self.nv = m.nq, m.nv
        if engine == "rollout":
            n = threads or (os.cpu_count() or 1)
            self.threads = max(1, int(n))
            self._datas = [mujoco.MjData(m) for _ in range(self.threads)]
            self._pool = mj_rollout.Rollout(nthread=self.threads if self.threads > 1 else 0)
        elif engine == "mjx":
            self.threads = 1
            self._mjx = _MjxRollout(m)
        else:
            raise InputError(f"engine must be 'rollout' or 'mjx', got {engine!r}")

    def state(self, qpos: np.ndarray, qvel: np.ndarray, t: float = 0.0) -> np.ndarray:
        m = self.sim.mj
        d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:], d.time = qpos, qvel, t
        s = np.zeros(self.nstate)
        mujoco.mj_getState(m, d, s, _STATE)
        return s

    def split(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(qpos, qvel) of full-physics states (..., nstate): time is first, then qpos, qvel."""
        return states[..., 1:1 + self.nq], states[..., 1 + self.nq:1 + self.nq + self.nv]

    def run(self, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
        states = np.ascontiguousarray(states, np.float64)
        controls = np.ascontiguousarray(controls, np.float64)
        if self.engine == "rollout":
            out, _ = self._pool.rollout(self.sim.mj, self._datas, states, controls)
            return out
        return self._mjx.run(states, controls, self.nq, self.nv)

    def close(self) -> None:
        if self.engine == "rollout" and self._pool is not None:
            self._pool.close()
            self._pool = None


MJX_CHUNK = 4
"""Rollouts per call of the vmapped MJX program. On the 2-core CPU this was built on (jax 0.7,
MuJoCo 4.1) the program with 16 or 64 rollouts in one batch stalled after compiling (0 % CPU, no
result within minutes) while 4 ran: larger batches are run 4 at a time."""


class _MjxRollout:
    """``jax.vmap`` over the batch of a ``lax.scan`` of ``mjx.step`` (jitted once per shape; the
    batch is cut into :data:`MJX_CHUNK` rollouts per call, the last chunk padded)."""

    def __init__(self, m: mujoco.MjModel):
        import jax
        from mujoco import mjx

        self.mx = mjx.put_model(m)
        self._jax = jax

        def one(qpos, qvel, t, ctrl):
            d = mjx.make_data(self.mx).replace(qpos=qpos, qvel=qvel, time=t)

            def step(d, u):
                d = mjx.step(self.mx, d.replace(ctrl=u))
                return d, (d.time, d.qpos, d.qvel)

            _, out = jax.lax.scan(step, d, ctrl)
            return out

        self._fn = jax.jit(jax.vmap(one))

    def run(self, states, controls, nq, nv):
        import jax.numpy as jnp

        B = states.shape[0]
        pad = (-B) % MJX_CHUNK
        st = np.concatenate([states, np.repeat(states[-1:], pad, 0)]) if pad else states
        ct = np.concatenate([controls, np.repeat(controls[-1:], pad, 0)]) if pad else controls
        parts = []
        for i in range(0, st.shape[0], MJX_CHUNK):
            s, c = st[i:i + MJX_CHUNK], ct[i:i + MJX_CHUNK]
            parts.append([np.asarray(x) for x in self._fn(jnp.asarray(s[:, 1:1 + nq]), jnp.asarray(s[:, 1 + nq:1 + nq + nv]),
                                                          jnp.asarray(s[:, 0]), jnp.asarray(c))])
        tt, qp, qv = (np.concatenate([p[k] for p in parts])[:B] for k in range(3))
        out = np.zeros(controls.shape[:2] + (states.shape[1],))
        out[..., 0] = np.asarray(tt)
        out[..., 1:1 + nq] = np.asarray(qp)
        out[..., 1 + nq:1 + nq + nv] = np.asarray(qv)
        out[..., 1 + nq + nv:] = states[:, None, 1 + nq + nv:]
        return out


# ------------------------------------------------------------------------------------------------
# SAMCON
# ------------------------------------------------------------------------------------------------
def _step_grid(sim: SimBody, ref: Reference) -> tuple[np.ndarray, int]:
    dt = float(sim.mj.opt.timestep)
    n = int(np.floor((ref.time[-1] - ref.time[0]) / dt + 1e-9))
    return ref.time[0] + dt * np.arange(n + 1), n


def _interp(t: np.ndarray, tt: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(t, tt, x[:, j]) for j in range(x.shape[1])], 1)


def reference_features(sim: SimBody, ref: Reference, times: np.ndarray) -> _Features:
    """Cost features of the reference at ``times`` (its coordinates interpolated linearly)."""
    q = _interp(times, ref.time, ref.q)
    qd = _interp(times, ref.time, ref.qd)
    qpos, qvel, _, _ = sim.model.cmap.host_lift(q, qd)
    return _features(sim, qpos, qvel)


def samcon(
    sim: SimBody,
    reference: Reference,
    config: SamconConfig = SamconConfig(),
    *,
    on_window: Callable[[int, int, float, int], None] | None = None,
) -> SamconResult:
    """Tracks ``reference`` with SAMCON on ``sim`` (see the module's text).

    ``on_window(k, n_windows, best_cost, n_alive)`` is called after each window (progress).
    """
    cfg = config.checked()
    ref = reference.checked(sim)
    t_steps, n_steps = _step_grid(sim, ref)
    if n_steps < 1:
        raise InputError("the reference is shorter than one simulation step")
    per = max(1, int(round(cfg.window_s / sim.mj.opt.timestep)))
    bounds = list(range(0, n_steps, per)) + [n_steps]
    if len(bounds) > 2 and bounds[-1] - bounds[-2] < per // 2:  # a short tail joins the last window
        bounds.pop(-2)
    W = len(bounds) - 1
    act = sim.actuated
    target = _interp(t_steps, ref.time, ref.q)[:, act]
    target_v = _interp(t_steps, ref.time, ref.qd)[:, act]
    ff = _interp(t_steps, ref.time, ref.feedforward)
    kinds = np.asarray(sim.model.coordinate_kinds)[act]
    sigma = np.where(kinds == "translation", cfg.sigma_m, cfg.sigma_rad)
    rf = reference_features(sim, ref, t_steps[bounds[1:]])
    rng = np.random.default_rng(cfg.seed)
    ro = Rollouts(sim, cfg.engine, cfg.threads)
    t0 = _time.perf_counter()
    try:
        qpos0, qvel0 = sim.state_of(ref.q[0], ref.qd[0])
        saved = ro.state(qpos0, qvel0, float(t_steps[0]))[None]
        parents: list[np.ndarray] = []
        offsets: list[np.ndarray] = []
        costs: list[np.ndarray] = []
        simulated = 0
        fell_at = None
        scratch = mujoco.MjData(sim.mj)
        for k in range(W):
            s0, s1 = bounds[k], bounds[k + 1]
            n_s = cfg.samples
            parent = np.arange(n_s) % saved.shape[0]
            delta = rng.standard_normal((n_s, act.size)) * sigma
            u = sim.controls(target[None, s0:s1] + delta[:, None, :], ff[None, s0:s1], target_v[None, s0:s1])
            out = ro.run(saved[parent], u)
            simulated += n_s * (s1 - s0)
            end = out[:, -1]
            qp, qv = ro.split(end)
            cost = window_cost(sim, cfg, _features(sim, qp, qv, scratch), rf, k)
            order = np.argsort(cost, kind="stable")[: cfg.save]
            order = order[np.isfinite(cost[order])]
            if order.size == 0:
                fell_at = k
                break
            saved = end[order]
            parents.append(parent[order])
            offsets.append(delta[order])
            costs.append(cost[order])
            if on_window is not None:
                on_window(k, W, float(cost[order[0]]), int(order.size))
        sampling_s = _time.perf_counter() - t0
        done = len(parents)
        # trace the cheapest saved state back through its parents
        chain = np.zeros(done, dtype=int)
        idx = 0
        for k in range(done - 1, -1, -1):
            chain[k] = idx
            idx = int(parents[k][idx])
        best_off = np.array([offsets[k][chain[k]] for k in range(done)]).reshape(done, act.size)
        best_cost = np.array([costs[k][chain[k]] for k in range(done)])
        last = bounds[done]
        ctrl = np.zeros((last, act.size))
        for k in range(done):
            s0, s1 = bounds[k], bounds[k + 1]
            ctrl[s0:s1] = sim.controls(target[s0:s1] + best_off[k], ff[s0:s1], target_v[s0:s1])
        t1 = _time.perf_counter()
        start = ro.state(qpos0, qvel0, float(t_steps[0]))
        if last > 0:
            traj = ro.run(start[None], ctrl[None])[0]
            qp_all, qv_all = ro.split(np.concatenate([start[None], traj], 0))
            replay_err = float(np.max(np.abs(traj[-1] - saved[0]))) if done else 0.0
        else:
            qp_all, qv_all = ro.split(start[None])
            replay_err = 0.0
        replay_s = _time.perf_counter() - t1
    finally:
        ro.close()
    return SamconResult(
        time=t_steps[: last + 1], qpos=qp_all, qvel=qv_all, controls=ctrl, offsets=best_off,
        window_steps=np.asarray(bounds[: done + 1]), window_cost=best_cost, fell=fell_at is not None,
        tracked_steps=int(last), replay_error=replay_err, seconds={"sampling": sampling_s, "replay": replay_s},
        simulated_steps=int(simulated),
    )


def replay(sim: SimBody, result: SamconResult) -> tuple[np.ndarray, np.ndarray]:
    """The replayed motion's contact forces: (S + 1,) times and (S + 1, 2, 3) total floor force on
    each foot [N], world frame (MuJoCo's ``mj_contactForce`` of each foot sphere's contacts,
    summed; steps with no contact are zero). Simulated again step by step from the first state
    with the result's controls."""
    m = sim.mj
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:], d.time = result.qpos[0], result.qvel[0], result.time[0]
    geoms = [set(int(g) for g in gl) for gl in sim.foot_geoms]
    forces = np.zeros((result.controls.shape[0] + 1, 2, 3))
    f6 = np.zeros(6)

    def collect(i):
        for c in range(d.ncon):
            con = d.contact[c]
            g = {int(con.geom1), int(con.geom2)}
            if sim.floor_geom not in g:
                continue
            other = (g - {sim.floor_geom}).pop() if len(g) > 1 else -1
            for side in range(2):
                if other in geoms[side]:
                    mujoco.mj_contactForce(m, d, c, f6)
                    frame = np.asarray(con.frame).reshape(3, 3)
                    fw = frame.T @ f6[:3]  # force on geom2 by geom1, world frame
                    # the floor is geom1 or geom2: the force on the foot
                    forces[i, side] += fw if int(con.geom1) == sim.floor_geom else -fw

    mujoco.mj_forward(m, d)
    collect(0)
    for s in range(result.controls.shape[0]):
        d.ctrl[:] = result.controls[s]
        mujoco.mj_step(m, d)
        mujoco.mj_forward(m, d)
        collect(s + 1)
    return result.time, forces
