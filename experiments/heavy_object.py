"""Heavy-object experiment (paper Sec. 7.4, Fig. 9): does the estimate respond to a load the
motion database never saw?

    python experiments/heavy_object.py --db DB.h5 [--trial T] [--load-kg 5] [--body hand_l]
                                       [--out experiments/results]

A load of ``--load-kg`` is added to one body of a walking trial's model (default 5 kg at the
left hand's centre of mass; the kinematics are unchanged, as if the subject carried it without
changing the gait). The trial is solved leave-subject-out with the full method (``ddid``) and
without the physical term (``prior-only``), with the subject's model and with the loaded model.

The quantity of Fig. 9 is the external moment of the coronal (frontal) plane: per foot, the
moment of that foot's ground reaction (force at the COP, plus the free moment's share, which
is vertical and so has none) about the same side's hip joint centre, component along the
walking direction, signed so that an adduction moment is positive on both sides, in N m / kg
of the subject's mass (without the load), averaged over that foot's single-support frames.

Expected (rigid-body mechanics): a load in the left hand moves the centre of mass to the left,
so the left stance's moment falls and the right stance's rises; with the physical term the
estimate must follow, without it the contact comes from the examples, which carry no load, and
stays as symmetric as the unloaded estimate. The script measures, for each method, the change
(loaded - unloaded) of the left and the right stance moments and their asymmetry
``(R - L)``, and writes ``OUT/heavy_object.md``, ``OUT/heavy_object.json`` and the figure
``OUT/heavy_object.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
import time
from pathlib import Path

import mujoco
import numpy as np

import ddid_jax

ddid_jax.configure()  # XLA flags, worker pinning, compilation cache

from ddid_jax.errors import InputError
from ddid_jax.evaluation.metrics import external_coronal_moment as coronal_moment
from ddid_jax.evaluation.protocols import Evaluation, ground_truth, write_json_atomic
from ddid_jax.dynamics import host
from ddid_jax.prior import features as ft
from ddid_jax.solver.solve import solve_clip

METHODS = ("ddid", "prior-only")
SIDES = ("r", "l")


@dataclasses.dataclass(frozen=True)
class Config:
    db: Path
    out: Path = Path("experiments/results")
    trial: str = "Rajagopal2016_Walk/subject_walk/walk"
    load_kg: float = 5.0
    body: str = "hand_l"


def say(msg: str) -> None:
    print(msg, flush=True)


def single_support(contact: np.ndarray) -> np.ndarray:
    """(T, 2) frames where that foot alone is in contact."""
    c = np.asarray(contact, bool)
    return np.stack([c[:, 0] & ~c[:, 1], c[:, 1] & ~c[:, 0]], -1)


def body_positions(model, q: np.ndarray, body: str) -> np.ndarray:
    """(T, 3) world position of ``body``'s centre of mass per frame (MuJoCo C on the host)."""
    qpos = np.asarray(host.lift(model, q, np.zeros_like(q), np.zeros_like(q)).qpos)
    data = mujoco.MjData(model.mj_model)
    bid = model.body_names.index(body)
    out = np.empty((len(q), 3))
    for t, qp in enumerate(qpos):
        data.qpos[:] = qp
        mujoco.mj_kinematics(model.mj_model, data)
        out[t] = data.xipos[bid]
    return out


def loaded_model(model, body: str, load_kg: float):
    if body not in model.body_names:
        raise InputError(f"model {model.name!r} has no body {body!r}; bodies: {', '.join(model.body_names)}")
    masses = np.asarray(model.mjx_model.body_mass).copy()
    masses[model.body_names.index(body)] += load_kg
    return model.with_body_masses(masses)


def run(cfg: Config) -> dict:
    t0 = time.perf_counter()
    out: dict = {"trial": cfg.trial, "load_kg": cfg.load_kg, "body": cfg.body, "methods": {}}
    with Evaluation(cfg.db, "leave-subject-out") as ev:
        trial, subject = ev.trial(cfg.trial)
        model = ev.model(subject)
        truth = ground_truth(trial, model)
        prior = ev.prior(trial, model, subject.key)
        heavy = loaded_model(model, cfg.body, cfg.load_kg)
        q, qd, qdd = (np.asarray(x) for x in (trial.q, trial.qd, trial.qdd))
        scales = ft.body_scales(model, subject.height_m)
        geo = ft.trial_features(model, q, qd, qdd, float(trial.fps), scales).geometry
        hip, heading = np.asarray(geo.hip), np.asarray(geo.heading)
        cop_h = np.asarray(trial.cop_height, float)
        single = single_support(truth.contact)
        curves: dict = {}
        for method in METHODS:
            rec = {}
            for label, mdl in (("unloaded", model), ("loaded", heavy)):
                t1 = time.perf_counter()
                res = solve_clip(mdl, q, qd, qdd, float(trial.fps), truth.contact, cop_h, prior,
                                 height_m=subject.height_m, method=method)
                mom = coronal_moment(np.asarray(res.chi), hip, heading, cop_h) / subject.mass_kg
                curves[(method, label)] = mom
                means = {s: float(np.mean(mom[single[:, i], i])) for i, s in enumerate(SIDES)}
                rec[label] = {"stance_r_n_m_per_kg": means["r"], "stance_l_n_m_per_kg": means["l"],
                              "asymmetry_r_minus_l": means["r"] - means["l"], "solve_s": time.perf_counter() - t1}
                say(f"{method:10s} {label:8s}: coronal moment R stance {means['r']:.3f}, L stance {means['l']:.3f} "
                    f"N m/kg (R - L {means['r'] - means['l']:+.3f})")
            rec["change_r"] = rec["loaded"]["stance_r_n_m_per_kg"] - rec["unloaded"]["stance_r_n_m_per_kg"]
            rec["change_l"] = rec["loaded"]["stance_l_n_m_per_kg"] - rec["unloaded"]["stance_l_n_m_per_kg"]
            rec["change_asymmetry"] = rec["loaded"]["asymmetry_r_minus_l"] - rec["unloaded"]["asymmetry_r_minus_l"]
            out["methods"][method] = rec
        # quasi-static expectation: in single support the extra ground reaction balances the load's
        # weight, so its coronal moment about the stance hip is that of the weight at the load
        pos = body_positions(model, q, cfg.body)
        g = float(np.linalg.norm(np.asarray(model.mj_model.opt.gravity)))
        load = np.zeros((len(q), 2, 6))
        load[:, :, 1] = cfg.load_kg * g
        load[:, :, 3], load[:, :, 4] = pos[:, None, 0], pos[:, None, 2]
        expect = coronal_moment(load, hip, heading, cop_h) / subject.mass_kg
        out["quasi_static_change"] = {f"stance_{s}_n_m_per_kg": float(np.mean(expect[single[:, i], i]))
                                      for i, s in enumerate(SIDES)}
        e = out["quasi_static_change"]
        e["asymmetry_r_minus_l"] = e["stance_r_n_m_per_kg"] - e["stance_l_n_m_per_kg"]
        truth_mom = coronal_moment(np.asarray(truth.chi), hip, heading, cop_h) / subject.mass_kg
        valid = np.asarray(truth.mask, bool)
        out["measured"] = {f"stance_{s}_n_m_per_kg": float(np.mean(truth_mom[single[:, i] & valid[:, i], i]))
                           for i, s in enumerate(SIDES)}
        out["frames"] = int(trial.n_frames)
        out["single_support_frames"] = {s: int(single[:, i].sum()) for i, s in enumerate(SIDES)}
        t = np.asarray(trial.time)
    out["wall_s"] = time.perf_counter() - t0
    _figure(cfg, t, curves, single)
    return out


def _figure(cfg: Config, t, curves, single) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), sharey=True)
    for ax, method in zip(axes, METHODS):
        for i, (side, colour) in enumerate(zip(SIDES, ("tab:red", "tab:blue"))):
            for label, style in (("unloaded", ":"), ("loaded", "-")):
                m = np.where(single[:, i], curves[(method, label)][:, i], np.nan)
                ax.plot(t, m, style, color=colour, label=f"{side.upper()} stance, {label}")
        ax.set_title({"ddid": "with the physical term (ddid)", "prior-only": "without it (prior-only)"}[method])
        ax.set_xlabel("time (s)")
        ax.axhline(0, color="0.7", lw=0.5)
    axes[0].set_ylabel("coronal external moment (N m/kg)")
    axes[1].legend(fontsize=8, loc="best")
    fig.suptitle(f"{cfg.load_kg:g} kg at {cfg.body}: {cfg.trial}")
    fig.tight_layout()
    cfg.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(cfg.out / "heavy_object.png", dpi=120)
    plt.close(fig)


def report(cfg: Config, out: dict, command: str) -> str:
    L = ["# Heavy object (paper Sec. 7.4, Fig. 9)", "", f"Command: `{command}`", "",
         f"{out['load_kg']:g} kg added to `{out['body']}` of the model of `{out['trial']}` (kinematics unchanged), "
         "solved leave-subject-out with and without the physical term. Coronal-plane external moment of each "
         "foot's ground reaction about its hip, adduction positive, mean over that foot's single-support frames "
         f"({out['single_support_frames']['r']} right, {out['single_support_frames']['l']} left), N m/kg. "
         f"Measured plates (unloaded subject): R {out['measured']['stance_r_n_m_per_kg']:.3f}, "
         f"L {out['measured']['stance_l_n_m_per_kg']:.3f}.", "",
         "| method | model | R stance | L stance | R - L |", "|---|---|---|---|---|"]
    for method, rec in out["methods"].items():
        for label in ("unloaded", "loaded"):
            r = rec[label]
            L.append(f"| {method} | {label} | {r['stance_r_n_m_per_kg']:.3f} | {r['stance_l_n_m_per_kg']:.3f} | "
                     f"{r['asymmetry_r_minus_l']:+.3f} |")
    L += ["", "Change with the load (loaded - unloaded):", "", "| method | R stance | L stance | R - L |", "|---|---|---|---|"]
    for method, rec in out["methods"].items():
        L.append(f"| {method} | {rec['change_r']:+.3f} | {rec['change_l']:+.3f} | {rec['change_asymmetry']:+.3f} |")
    e = out["quasi_static_change"]
    L.append(f"| quasi-static mechanics | {e['stance_r_n_m_per_kg']:+.3f} | {e['stance_l_n_m_per_kg']:+.3f} | "
             f"{e['asymmetry_r_minus_l']:+.3f} |")
    d, p = out["methods"]["ddid"], out["methods"]["prior-only"]
    L += ["", "Quasi-static mechanics: in single support the extra ground reaction balances the load's weight, so its "
          "coronal moment about the stance hip is the weight's moment at the load's position (hand accelerations "
          "neglected).", "",
          f"With the physical term the asymmetry R - L changes by {d['change_asymmetry']:+.3f} N m/kg; without it by "
          f"{p['change_asymmetry']:+.3f}; mechanics expects {e['asymmetry_r_minus_l']:+.3f}.", "",
          "![coronal moment](heavy_object.png)", "",
          f"Wall time {out['wall_s']:.0f} s (including compilation)."]
    return "\n".join(L) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--db", required=True, type=Path, help="preprocessed motion database")
    p.add_argument("--out", type=Path, default=Config.out)
    p.add_argument("--trial", default=Config.trial, help=f"walking trial (default {Config.trial})")
    p.add_argument("--load-kg", type=float, default=Config.load_kg)
    p.add_argument("--body", default=Config.body, help="body that carries the load (default hand_l)")
    a = p.parse_args(argv)
    cfg = Config(db=a.db, out=a.out, trial=a.trial, load_kg=a.load_kg, body=a.body)
    command = "python experiments/heavy_object.py " + " ".join(shlex.quote(x) for x in (argv if argv is not None else sys.argv[1:]))
    try:
        out = run(cfg)
    except InputError as exc:
        raise SystemExit(f"error: {exc}")
    out["command"] = command
    cfg.out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(cfg.out / "heavy_object.json", out)
    (cfg.out / "heavy_object.md").write_text(report(cfg, out, command))
    say(f"wrote {cfg.out / 'heavy_object.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
