"""Implicit sensitivities of an edit (issue 13, Deliver 5) against finite differences of re-solves.

    python experiments/edit_sensitivity.py [--duration 1.0] [--kg 10] [--steps 40] [--h 0.5]
        [--json experiments/results/edit_sensitivity.json]

A walk of the 44-DOF body (the synthetic library's generator, ``duration`` s at 100 fps; prior:
the embedded library, no ``../shared`` needed) is edited with ``kg`` at ``calcn_r``
(:func:`ddid_jax.edit.editor.edit_motion`, one window), the window's solution is taken to the
exact objective's minimiser (:func:`ddid_jax.edit.sensitivity.newton_polish`, ``--steps``), and
the derivatives with respect to the load's mass of

* the mean vertical GRF over the clip (N/kg; a rigid load of m kg adds about g = 9.81 N/kg
  plus its share of the clip's change of momentum),
* the peak and the mean right hip flexion torque over the right foot's swing (N m/kg: the
  issue's swing-phase demand of a heavy shoe),
* the mean right knee torque over the right swing (N m/kg),

are computed twice: by the implicit function theorem (``jax.jacfwd`` of
:func:`~ddid_jax.edit.sensitivity.implicit_solution`: one banded solve), and by central
differences of re-solves (Newton's method again from the minimiser under ``kg +- h``). Each stage
runs in its own process (``--stage ift`` / ``--stage fd``; the default runs both, one after the
other), sharing the minimiser through a file next to the JSON. Prints and writes both, their
relative differences (the issue's bar: within 5 %) and the times.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

OUTPUTS = ("mean_vertical_grf_n", "peak_swing_hip_flexion_n_m", "mean_swing_hip_flexion_n_m", "mean_swing_knee_n_m")


def _problem(a):
    import ddid_jax

    ddid_jax.configure()
    from ddid_jax.edit import editor as ed
    from ddid_jax.model.skeleton import skeleton44
    from ddid_jax.synth.walking import walk

    model = skeleton44(1.75, 70.0)
    mot = walk(model, duration_s=a.duration)
    prior = ddid_jax.default_prior().data(model)
    edit = ed.Edit(added_mass=(ed.AddedMass("calcn_r", a.kg),))
    t0 = time.perf_counter()
    r = ed.edit_motion(model, mot.time, mot.q, mot.contact, prior, edit, height_m=1.75, keep_problems=True)
    if len(r.problems) != 1:
        raise SystemExit(f"--duration {a.duration} makes {len(r.problems)} windows; the check takes one")
    return model, mot, r, time.perf_counter() - t0


def _outputs_fn(model, mot, pb):
    import jax.numpy as jnp

    from ddid_jax.edit import sensitivity as se

    hip = model.coordinate_names.index("hip_flexion_r")
    knee = model.coordinate_names.index("knee_angle_r")
    n = len(pb.frames)
    inner = slice(1, n - 1)
    if mot.contact[1:n - 1, 0].all():
        raise SystemExit("the right foot does not swing in this clip: take a longer --duration")
    swing = jnp.asarray(~mot.contact[1:n - 1, 0], float)

    def outputs(y, data):
        o = se.exact_outputs(y, data)
        g = o.generalized[inner]
        fv = o.chi[inner, :, 1].sum(-1)
        w = swing / jnp.sum(swing)
        return jnp.stack([jnp.mean(fv), jnp.max(jnp.where(swing > 0, g[:, hip], -jnp.inf)),
                          jnp.sum(w * g[:, hip]), jnp.sum(w * g[:, knee])])

    return outputs


def _data_of(model, pb):
    from ddid_jax.edit import editor as ed
    from ddid_jax.edit import sensitivity as se

    return lambda kg: se.with_physics(pb.data, model, added_mass=(ed.AddedMass("calcn_r", kg),))


def stage_ift(a, state: Path) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from ddid_jax.edit import sensitivity as se

    model, mot, r, t_edit = _problem(a)
    pb = r.problems[0]
    data_of = _data_of(model, pb)
    outputs = _outputs_fn(model, mot, pb)
    d0 = data_of(jnp.asarray(a.kg))
    t0 = time.perf_counter()
    p = se.newton_polish(pb.y, d0, steps=a.steps, tol=1e-7)
    t_polish = time.perf_counter() - t0
    kappa = se.contact_shift(p.y, d0)
    np.savez(state, y=p.y, y_editor=pb.y)
    f = lambda kg: outputs(se.implicit_solution(p.y, data_of(kg), contact_shift=kappa, hessian_batch=64), data_of(kg))  # noqa: E731
    t0 = time.perf_counter()
    value = np.asarray(jax.jit(f)(jnp.asarray(a.kg)))
    grad = np.asarray(jax.jit(jax.jacfwd(f))(jnp.asarray(a.kg)))
    t_ift = time.perf_counter() - t0
    return {"frames": int(len(pb.frames)), "edit_s": t_edit, "polish_s": t_polish, "polish_steps": p.steps,
            "polish_energy": [sum(r.stats[0]["energy"].values()), p.energy],
            "polish_last": list(p.history[-1]) if p.history else None, "contact_shift": kappa,
            "value": dict(zip(OUTPUTS, value.tolist())), "implicit": dict(zip(OUTPUTS, grad.tolist())), "implicit_s": t_ift}


def stage_fd(a, state: Path) -> dict:
    import jax.numpy as jnp
    import numpy as np

    from ddid_jax.edit import sensitivity as se

    model, mot, r, _ = _problem(a)
    pb = r.problems[0]
    z = np.load(state)
    if np.abs(z["y_editor"] - pb.y).max() > 1e-8:
        raise SystemExit("the edit differs from the implicit stage's: run both stages with the same code and arguments")
    data_of = _data_of(model, pb)
    outputs = _outputs_fn(model, mot, pb)
    t0 = time.perf_counter()
    vals, logs = [], []
    for sign in (1.0, -1.0):
        d = data_of(jnp.asarray(a.kg + sign * a.h))
        p = se.newton_polish(z["y"], d, steps=a.fd_steps, tol=1e-7)
        vals.append(np.asarray(outputs(jnp.asarray(p.y), d)))
        logs.append({"steps": p.steps, "last": list(p.history[-1]) if p.history else None})
    fd = (vals[0] - vals[1]) / (2 * a.h)
    return {"fd": dict(zip(OUTPUTS, fd.tolist())), "fd_h": a.h, "fd_resolves": logs, "fd_s": time.perf_counter() - t0}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=1.0)
    p.add_argument("--kg", type=float, default=10.0)
    p.add_argument("--steps", type=int, default=40, help="Newton steps of the polish")
    p.add_argument("--fd-steps", type=int, default=20, help="Newton steps of each re-solve")
    p.add_argument("--h", type=float, default=0.5, help="kg step of the central differences")
    p.add_argument("--stage", choices=("both", "ift", "fd"), default="both")
    p.add_argument("--json", default="experiments/results/edit_sensitivity.json")
    a = p.parse_args(argv)
    out = Path(a.json)
    state = out.with_suffix(".state.npz")
    part = out.with_suffix(f".{a.stage}.json")
    if a.stage == "both":
        for stage in ("ift", "fd"):
            rc = subprocess.call([sys.executable, __file__, *(argv if argv is not None else sys.argv[1:]), "--stage", stage])
            if rc:
                return rc
        res = {**json.loads(out.with_suffix(".ift.json").read_text()), **json.loads(out.with_suffix(".fd.json").read_text())}
        res["relative_difference"] = {k: abs(res["implicit"][k] - res["fd"][k]) / max(abs(res["fd"][k]), 1e-12) for k in OUTPUTS}
        res["command"] = "python experiments/edit_sensitivity.py " + " ".join(argv if argv is not None else sys.argv[1:])
        out.write_text(json.dumps(res, indent=2) + "\n")
        for k in OUTPUTS:
            print(f"{k:32s} implicit {res['implicit'][k]:+.5g}  fd {res['fd'][k]:+.5g}  rel {res['relative_difference'][k]:.3%}")
        for f in (out.with_suffix(".ift.json"), out.with_suffix(".fd.json"), state):
            f.unlink(missing_ok=True)
        return 0
    res = stage_ift(a, state) if a.stage == "ift" else stage_fd(a, state)
    part.write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
