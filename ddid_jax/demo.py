"""End-to-end demo on motion the project makes itself: the 44-DOF skeleton walking.

:func:`synthesize_walk` makes a smooth, periodic, walking-like motion (textbook sagittal gait
curves for hip, knee and ankle, pelvis tilt/list/rotation, trunk counter-rotation and arm
swing, the pelvis moving forward at a constant speed and its height chosen so that the lower
foot touches the floor). :func:`run_demo` runs it through the pipeline as a short sequence of
named stages (build model, synthesize motion, derivatives, inverse dynamics without contact,
write outputs); the root rows of the result are the total external force and moment the motion
asks of the ground. Later stages (contact estimation) slot in after ``inverse dynamics``.
"""

from __future__ import annotations

import contextlib
import math
import time
from pathlib import Path
from typing import Callable, Iterator

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from scipy.interpolate import CubicSpline

from ddid_jax.dynamics import InverseDynamicsResult, inverse_dynamics_sequence
from ddid_jax.errors import InputError
from ddid_jax.io.tables import write_table
from ddid_jax.kinematics import derivatives
from ddid_jax.model.build import BodyModel

# ------------------------------------------------------------------------------------------------
# Gait patterns: (percent of the gait cycle from right heel strike, angle in degrees) key points,
# after the mean adult curves of Winter (1991) and Perry (1992). Each becomes a periodic cubic
# spline truncated to GAIT_HARMONICS harmonics, so every curve is smooth and exactly periodic.
# ------------------------------------------------------------------------------------------------
HIP_FLEXION_DEG = ((0, 30), (10, 27), (30, 8), (50, -10), (60, -2), (75, 22), (87, 32), (100, 30))
KNEE_FLEXION_DEG = ((0, 5), (15, 18), (40, 4), (60, 38), (72, 62), (85, 35), (97, 4), (100, 5))
ANKLE_DORSIFLEXION_DEG = ((0, 0), (7, -6), (30, 5), (45, 10), (62, -18), (72, -6), (85, 1), (100, 0))
GAIT_HARMONICS = 6
"""Harmonics kept in every periodic curve (6 at 0.9 strides/s: content up to about 5.5 Hz)."""

HIP_ADDUCTION_AMPLITUDE_DEG = 4.0
PELVIS_TILT_AMPLITUDE_DEG = 2.0  # twice per stride
PELVIS_LIST_AMPLITUDE_DEG = 4.0  # swing side drops
PELVIS_ROTATION_AMPLITUDE_DEG = 5.0  # the leading leg's side forward
TRUNK_COUNTER_ROTATION = 0.6  # lumbar_rotation = -0.6 pelvis_rotation
TRUNK_LIST_COMPENSATION = 0.7  # lumbar_bending = -0.7 pelvis_list
ARM_SWING_AMPLITUDE_DEG = 18.0
ARM_ABDUCTION_DEG = 6.0  # keeps the hands clear of the thighs
ELBOW_FLEXION_DEG = (20.0, 8.0)  # mean, swing amplitude (more flexed with the arm forward)
PELVIS_SWAY_M = 0.02  # lateral sway of the pelvis towards the stance leg
STRIDE_LENGTH_PER_HEIGHT = 0.78
"""Stride length / body height at 1.2 m/s; it grows as sqrt(speed / 1.2)."""
FLOOR_SOFTMIN_M = 0.004
"""Temperature of the soft minimum over the feet's contact-point heights (pelvis height)."""
PELVIS_HEIGHT_HARMONICS = 2
"""Harmonics kept in the pelvis height: the mean and the step-frequency oscillation (the 2nd
stride harmonic). Higher ones, from the corners of the lowest-foot envelope, would ask for
vertical forces far from walking's; without them the lower foot stays within about 2 cm of the
floor."""
STRIDE_SAMPLES = 128

DEMO_DURATION_S = 2.0
DEMO_FPS = 100.0
DEMO_SPEED_M_S = 1.2


def _periodic_curve(points: tuple[tuple[float, float], ...] | np.ndarray, harmonics: int = GAIT_HARMONICS):
    """A smooth 1-periodic function of the gait phase through ``(percent, value)`` key points."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim == 2 and pts.shape[1] == 2:
        spline = CubicSpline(pts[:, 0] / 100.0, pts[:, 1], bc_type="periodic")
        samples = spline(np.arange(STRIDE_SAMPLES) / STRIDE_SAMPLES)
    else:
        samples = pts  # already STRIDE_SAMPLES samples over one stride
    coef = np.fft.rfft(samples) / samples.size
    coef[harmonics + 1 :] = 0.0

    def curve(phase: np.ndarray) -> np.ndarray:
        k = np.arange(harmonics + 1)
        arg = 2.0 * np.pi * np.outer(np.asarray(phase, float), k)
        scale = np.where(k == 0, 1.0, 2.0)
        return (np.cos(arg) * (scale * coef[: harmonics + 1].real) - np.sin(arg) * (scale * coef[: harmonics + 1].imag)).sum(1)

    return curve


def _model_height(model: BodyModel) -> float:
    if model.spec.height_m:
        return float(model.spec.height_m)
    try:  # hip height is about 0.53 of stature
        return float(model.spec.coordinate("pelvis_ty").default) / 0.53
    except KeyError:
        return 1.75


def _contact_heights(model: BodyModel, q: np.ndarray) -> np.ndarray:
    """Heights (world y) of every foot contact point, (T, n_points), by MuJoCo's C kinematics."""
    qpos = np.asarray(jax.jit(jax.vmap(model.cmap.qpos))(jnp.asarray(q)))
    mj = model.mj_model
    data = mujoco.MjData(mj)
    pts = [p for f in model.feet for p in (f.contact_points or (f.heel, f.toe))]
    up = model.up_axis
    out = np.empty((q.shape[0], len(pts)))
    for i in range(q.shape[0]):
        data.qpos[:] = qpos[i]
        mujoco.mj_kinematics(mj, data)
        for j, (bid, p) in enumerate(pts):
            out[i, j] = data.xpos[bid][up] + data.xmat[bid].reshape(3, 3)[up] @ np.asarray(p)
    return out


def _gait_angles(phase: np.ndarray) -> dict[str, np.ndarray]:
    """Joint angles [rad] of one gait phase array (0 = right heel strike), by coordinate name."""
    hip, knee, ankle = (_periodic_curve(p) for p in (HIP_FLEXION_DEG, KNEE_FLEXION_DEG, ANKLE_DORSIFLEXION_DEG))
    rad = math.radians
    c, s = np.cos(2 * np.pi * phase), np.sin(2 * np.pi * phase)
    out: dict[str, np.ndarray] = {}
    for side, ph, sign in (("r", phase, 1.0), ("l", phase + 0.5, -1.0)):
        out[f"hip_flexion_{side}"] = np.deg2rad(hip(ph))
        out[f"knee_angle_{side}"] = np.deg2rad(knee(ph))
        out[f"ankle_angle_{side}"] = np.deg2rad(ankle(ph))
        out[f"hip_adduction_{side}"] = rad(HIP_ADDUCTION_AMPLITUDE_DEG) * sign * s
        out[f"arm_flex_{side}"] = -rad(ARM_SWING_AMPLITUDE_DEG) * sign * c
        out[f"arm_add_{side}"] = np.full_like(phase, -rad(ARM_ABDUCTION_DEG))
        out[f"elbow_flex_{side}"] = rad(ELBOW_FLEXION_DEG[0]) - rad(ELBOW_FLEXION_DEG[1]) * sign * c
    out["pelvis_tilt"] = rad(PELVIS_TILT_AMPLITUDE_DEG) * np.cos(4 * np.pi * phase)
    out["pelvis_list"] = -rad(PELVIS_LIST_AMPLITUDE_DEG) * s
    out["pelvis_rotation"] = rad(PELVIS_ROTATION_AMPLITUDE_DEG) * c
    out["lumbar_rotation"] = -TRUNK_COUNTER_ROTATION * out["pelvis_rotation"]
    out["lumbar_bending"] = -TRUNK_LIST_COMPENSATION * out["pelvis_list"]
    return out


def _fill(model: BodyModel, phase: np.ndarray) -> np.ndarray:
    q = np.tile(model.default_q(), (phase.size, 1))
    lookup = {n: i for i, n in enumerate(model.coordinate_names)}
    for name, values in _gait_angles(phase).items():
        if name in lookup:
            q[:, lookup[name]] = values
    return q


def synthesize_walk(
    model: BodyModel,
    duration_s: float = DEMO_DURATION_S,
    fps: float = DEMO_FPS,
    speed: float = DEMO_SPEED_M_S,
) -> tuple[np.ndarray, np.ndarray]:
    """A smooth, periodic walking-like motion of ``model``: ``(time (T,), q (T, nc))``.

    Rotations in radians, in the order of ``model.coordinate_names``; coordinates the model
    lacks are skipped and the others stay at their defaults. The pelvis moves along +X at
    ``speed`` [m/s] with a stride frequency ``speed / stride_length``; its height is the
    standing height minus a soft minimum (:data:`FLOOR_SOFTMIN_M`) of the contact points'
    heights over one stride, truncated to :data:`PELVIS_HEIGHT_HARMONICS` harmonics, so the lower
    foot stays near the floor and every coordinate is a smooth periodic function of time.
    """
    for what, v in (("duration_s", duration_s), ("fps", fps), ("speed", speed)):
        if not (np.isfinite(v) and v > 0):
            raise InputError(f"synthesize_walk: {what} must be a positive number, got {v}")
    n = int(round(duration_s * fps))
    if n < 6:
        raise InputError(f"synthesize_walk: {duration_s} s at {fps} fps gives {n} frames; need at least 6")
    for needed in ("pelvis_tx", "pelvis_ty"):
        if needed not in model.coordinate_names:
            raise InputError(f"synthesize_walk: model {model.name!r} has no coordinate {needed!r}")
    t = np.arange(n) / fps
    stride = STRIDE_LENGTH_PER_HEIGHT * _model_height(model) * math.sqrt(speed / DEMO_SPEED_M_S)
    freq = speed / stride
    phase = freq * t
    ix = {n_: i for i, n_ in enumerate(model.coordinate_names)}

    # Pelvis height over one stride: lift the body so that the lowest contact point is on y = 0.
    grid = np.arange(STRIDE_SAMPLES) / STRIDE_SAMPLES
    q_grid = _fill(model, grid)
    heights = _contact_heights(model, q_grid)
    tau = FLOOR_SOFTMIN_M
    low = heights.min(1)
    softmin = low - tau * np.log(np.exp(-(heights - low[:, None]) / tau).sum(1))
    ty = _periodic_curve(q_grid[:, ix["pelvis_ty"]] - softmin, PELVIS_HEIGHT_HARMONICS)

    q = _fill(model, phase)
    q[:, ix["pelvis_tx"]] = speed * t
    q[:, ix["pelvis_ty"]] = ty(phase)
    if "pelvis_tz" in ix:
        q[:, ix["pelvis_tz"]] = PELVIS_SWAY_M * np.sin(2 * np.pi * phase)
    return t, q


# ------------------------------------------------------------------------------------------------
# The demo pipeline
# ------------------------------------------------------------------------------------------------
RIGHT_LEG = ("hip_flexion_r", "knee_angle_r", "ankle_angle_r")


@contextlib.contextmanager
def _stages(quiet: bool) -> Iterator[Callable[[str], contextlib.AbstractContextManager]]:
    """``stage(name)`` context managers that show a rich spinner and record wall times."""
    from rich.console import Console

    console = Console(stderr=True, quiet=quiet)
    times: dict[str, float] = {}

    @contextlib.contextmanager
    def stage(name: str):
        t0 = time.perf_counter()
        with console.status(f"[bold]{name}[/bold] ..."):
            yield
        times[name] = time.perf_counter() - t0
        console.log(f"{name}: {times[name]:.2f} s")

    stage.times = times  # type: ignore[attr-defined]
    yield stage


def _timed_inverse_dynamics(model, q, qd, qdd) -> tuple[InverseDynamicsResult, float, float]:
    """Inverse dynamics of the clip; (result, compile seconds, run seconds)."""
    args = [jnp.asarray(a) for a in (q, qd, qdd)]
    t0 = time.perf_counter()
    jax.block_until_ready(inverse_dynamics_sequence(model, *args))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = jax.block_until_ready(inverse_dynamics_sequence(model, *args))
    run = time.perf_counter() - t0
    return res, max(first - run, 0.0), run


def _summarize(model: BodyModel, t, q, tau: np.ndarray, speed: float) -> dict:
    ix = {n: i for i, n in enumerate(model.coordinate_names)}
    weight = model.mass * float(np.linalg.norm(model.gravity))
    fy = tau[:, ix["pelvis_ty"]] / weight
    peaks = {n: float(np.abs(tau[:, ix[n]]).max()) for n in model.coordinate_names if ix[n] in model.actuated_index}
    return {
        "model": model.name,
        "mass_kg": model.mass,
        "height_m": _model_height(model),
        "n_dofs": model.nc,
        "n_bodies": len(model.spec.bodies),
        "n_frames": int(t.size),
        "fps": float(1.0 / (t[1] - t[0])),
        "duration_s": float(t[-1] - t[0] + (t[1] - t[0])),
        "speed_m_s": float(speed),
        "distance_m": float(q[-1, ix["pelvis_tx"]] - q[0, ix["pelvis_tx"]]),
        "pelvis_height_range_m": [float(q[:, ix["pelvis_ty"]].min()), float(q[:, ix["pelvis_ty"]].max())],
        "peak_torque_n_m": {n: peaks[n] for n in (*RIGHT_LEG, "hip_flexion_l", "knee_angle_l", "ankle_angle_l") if n in peaks},
        "peak_torque_max_n_m": max(peaks.values()) if peaks else 0.0,
        "root_vertical_force_bw": {"min": float(fy.min()), "max": float(fy.max()), "mean": float(fy.mean())},
        "root_horizontal_force_max_n": float(np.abs(tau[:, [ix["pelvis_tx"], ix.get("pelvis_tz", ix["pelvis_tx"])]]).max()),
    }


def _plot(path: Path, model: BodyModel, t, tau: np.ndarray) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ix = {n: i for i, n in enumerate(model.coordinate_names)}
    weight = model.mass * float(np.linalg.norm(model.gravity))
    fig, (a0, a1) = plt.subplots(2, 1, figsize=(8, 6), sharex=True, constrained_layout=True)
    for n in RIGHT_LEG:
        a0.plot(t, tau[:, ix[n]], label=n)
    a0.set_ylabel("generalized force [N m]")
    a0.set_title(f"{model.name}: inverse dynamics without contact (right leg)")
    a0.legend(loc="upper right", fontsize="small")
    a0.grid(alpha=0.3)
    a1.plot(t, tau[:, ix["pelvis_ty"]] / weight, color="k")
    a1.axhline(1.0, color="0.6", ls="--", lw=1)
    a1.set_ylabel("root vertical force / BW")
    a1.set_xlabel("time [s]")
    a1.grid(alpha=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _report(path: Path, summary: dict) -> None:
    s = summary
    lines = [
        f"# ddid_jax demo: {s['model']} walking",
        "",
        "## Model",
        f"- mass {s['mass_kg']:.2f} kg, height {s['height_m']:.3f} m",
        f"- {s['n_dofs']} DOFs, {s['n_bodies']} bodies (de Leva 1996 segments as uniform cuboids)",
        "",
        "## Motion (synthesized, periodic)",
        f"- {s['n_frames']} frames at {s['fps']:.0f} fps ({s['duration_s']:.2f} s), speed {s['speed_m_s']:.2f} m/s,"
        f" distance {s['distance_m']:.2f} m",
        f"- pelvis height {s['pelvis_height_range_m'][0]:.3f}-{s['pelvis_height_range_m'][1]:.3f} m",
        "",
        "## Inverse dynamics (no contact: root rows = required external wrench)",
        "",
        "| coordinate | peak abs generalized force [N m] |",
        "|---|---|",
        *[f"| {n} | {v:.1f} |" for n, v in s["peak_torque_n_m"].items()],
        "",
        f"- root vertical force / body weight: min {s['root_vertical_force_bw']['min']:.3f}, "
        f"max {s['root_vertical_force_bw']['max']:.3f}, mean {s['root_vertical_force_bw']['mean']:.3f}",
        f"- largest horizontal root force: {s['root_horizontal_force_max_n']:.1f} N",
        "",
        "## Timing",
        f"- model build {s['build_s']:.2f} s, motion synthesis {s['synthesize_s']:.2f} s",
        f"- inverse dynamics: compile {s['compile_s']:.2f} s, run {s['run_s'] * 1e3:.1f} ms"
        f" ({s['run_s'] / s['n_frames'] * 1e6:.1f} us/frame)",
        "",
        "Files: motion.mot (coordinates, degrees), model.xml (MJCF), inverse_dynamics.png.",
        "",
    ]
    path.write_text("\n".join(lines), encoding="utf-8")


def run_demo(
    out_dir: str | Path,
    *,
    model: BodyModel | None = None,
    duration_s: float = DEMO_DURATION_S,
    fps: float = DEMO_FPS,
    speed: float = DEMO_SPEED_M_S,
    method: str = "paper",
    quiet: bool = False,
) -> dict:
    """Build the skeleton, synthesize a walk, run inverse dynamics and write the outputs.

    Writes ``motion.mot``, ``model.xml``, ``inverse_dynamics.png`` and ``report.md`` to
    ``out_dir`` and returns the summary (model, motion, peak torques, root force / body weight,
    ``build_s``, ``synthesize_s``, ``compile_s``, ``run_s``, ``files``). ``model`` defaults to
    :func:`~ddid_jax.model.skeleton.skeleton44` at its default height and mass.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with _stages(quiet) as stage:
        with stage("build model"):
            if model is None:
                from ddid_jax.model.skeleton import skeleton44

                model = skeleton44()
        with stage("synthesize motion"):
            t, q = synthesize_walk(model, duration_s, fps, speed)
        with stage("derivatives"):
            qd, qdd = derivatives(t, q, method=method)  # type: ignore[arg-type]
        with stage("inverse dynamics"):
            result, compile_s, run_s = _timed_inverse_dynamics(model, q, qd, qdd)
            tau = np.asarray(result.generalized)
        with stage("write outputs"):
            summary = _summarize(model, t, q, tau, speed)
            summary.update(
                build_s=stage.times["build model"],
                synthesize_s=stage.times["synthesize motion"],
                compile_s=compile_s,
                run_s=run_s,
            )
            rot = np.array([k == "rotational" for k in model.coordinate_kinds])
            q_out = np.where(rot, np.rad2deg(q), q)
            files = {
                "motion": write_table(out / "motion.mot", time=t, columns=model.coordinate_names, data=q_out,
                                      in_degrees=True, name=f"{model.name}_walk"),
                "model": out / "model.xml",
                "figure": out / "inverse_dynamics.png",
                "report": out / "report.md",
            }
            files["model"].write_text(model.mjcf, encoding="utf-8")
            _plot(files["figure"], model, t, tau)
            _report(files["report"], summary)
            summary["files"] = {k: str(v) for k, v in files.items()}
    return summary


__all__ = ["run_demo", "synthesize_walk"]
