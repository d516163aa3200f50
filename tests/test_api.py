"""The public API (``ddid_jax.load_trial``, ``Database``, ``build_prior``, ``solve``, ``score``).

One real trial (OpenSimGait2354 walk1, 121 frames at 100 Hz) carries the tests that need data:
the README's Python example is executed as written (from a folder whose ``../shared/data`` is
the data) and its ``trial`` and ``estimate`` (a ddid solve with a prior from the package's
synthetic walks) are reused, so the module compiles ddid once and Ko & Badler once for one
model. The tests of the chi <-> wrench conversion and of the errors raised before any data is
read need nothing.
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ddid_jax
from conftest import DATA
from ddid_jax.dynamics.wrench import chi_to_wrench, wrench_to_chi
from ddid_jax.evaluation.metrics import METRIC_KEYS
from ddid_jax.evaluation.protocols import METHODS

README = Path(__file__).resolve().parents[1] / "README.md"
GAIT = DATA / "OpenSimGait2354_Walk" / "subject01"
TRIAL = "OpenSimGait2354_Walk/subject01/walk1"
#: The README's ddid solve of walk1 with the synthetic walks' prior: measured 0.459 N/kg GRF
#: error and 5.46 cm COP error (Ko & Badler on the same trial: 0.975 N/kg, 7.77 cm).
README_GRF_ERR_MAX_N_PER_KG = 0.6
README_COP_ERR_MAX_CM = 7.0

pytestmark = [pytest.mark.xdist_group(name="gait2354")]


def readme_example() -> str:
    """The ```python block that follows the README's "Python API" paragraph."""
    text = README.read_text()
    start = text.index("Python API (`ddid_jax.api`)")
    m = re.compile(r"```python\n(.*?)```", re.S).search(text, start)
    assert m is not None, "README: no python block after the Python API paragraph"
    return m.group(1)


def _gait_files() -> dict[str, Path]:
    if not GAIT.is_dir():
        pytest.skip(f"../shared/data not found at {DATA}")
    p = "subject01_"
    return {
        "model": GAIT / f"{p}simbody.osim",
        "kinematics": GAIT / f"{p}walk1_ik.mot",
        "grf": GAIT / f"{p}walk1_grf.mot",
        "external_loads": GAIT / f"{p}walk1_grf.xml",
    }


def _one_line_error(fn, *match: str) -> str:
    with pytest.raises(ddid_jax.InputError) as err:
        fn()
    msg = str(err.value)
    assert "\n" not in msg, msg
    for m in match:
        assert m in msg, (m, msg)
    return msg


# ------------------------------------------------------------------------------------------------
# No data needed
# ------------------------------------------------------------------------------------------------
def test_readme_example_uses_only_the_top_level():
    code = readme_example()
    assert [ln for ln in code.splitlines() if ln.startswith(("import", "from"))] == ["import ddid_jax"]
    assert "ddid_jax.load_trial" in code and "ddid_jax.solve" in code and "ddid_jax.score" in code


def test_public_names():
    for name in ("Database", "Estimate", "Prior", "Trial", "build_prior", "ground_truth", "load_trial", "score", "solve",
                 "synthetic_database", "InputError"):
        assert name in ddid_jax.__all__ and hasattr(ddid_jax, name), name
    # one result type: the protocols' own
    from ddid_jax.evaluation import protocols

    assert ddid_jax.Estimate is protocols.Estimate


def test_chi_wrench_round_trip_and_vmap():
    rng = np.random.default_rng(0)
    chi = rng.normal(size=(7, 2, 6))
    height = np.array([-0.0075, 0.006])
    w = chi_to_wrench(chi, height)
    assert w.force.shape == (7, 2, 3) and w.cop.shape == (7, 2, 3) and w.free_moment.shape == (7, 2)
    np.testing.assert_array_equal(np.asarray(w.cop[..., 1]), np.broadcast_to(height, (7, 2)))
    np.testing.assert_array_equal(np.asarray(w.cop[..., [0, 2]]), chi[..., 3:5])
    np.testing.assert_array_equal(np.asarray(wrench_to_chi(w)), chi)  # exact: a rearrangement
    per_frame = jax.vmap(lambda c: wrench_to_chi(chi_to_wrench(c, height)))(jnp.asarray(chi))
    np.testing.assert_array_equal(np.asarray(per_frame), chi)
    host = chi_to_wrench(chi, height, xp=np)  # the same numbers as host arrays, never views of chi
    assert all(isinstance(a, np.ndarray) and a.dtype == np.float64 for a in host)
    for a, b in zip(host, w):
        np.testing.assert_array_equal(a, np.asarray(b))
    assert not any(np.shares_memory(a, chi) for a in host)
    back = wrench_to_chi(host, xp=np)
    assert isinstance(back, np.ndarray)
    np.testing.assert_array_equal(back, chi)


def test_estimate_views_and_json():
    chi = np.zeros((3, 2, 6))
    chi[:, 0, 1], chi[:, 0, 3], chi[:, 1, 5] = 700.0, 0.25, np.nan
    est = ddid_jax.Estimate(chi=chi, tau=np.ones((3, 2)), root_residual=np.zeros((3, 6)), method="x",
                            coordinate_names=("a", "b"), cop_height=np.array([0.01, 0.0]),
                            status=np.array(["ok", "stage 1 failed", "ok"], dtype=object))
    assert est.force[0, 0, 1] == 700.0 and est.cop[0, 0].tolist() == [0.25, 0.01, 0.0]
    assert est.failed_frames.tolist() == [False, True, False] and est.torques is est.tau
    back = json.loads(json.dumps(est.to_dict(), allow_nan=False))
    assert back["free_moment"][0] == [0.0, None]  # NaN -> null
    assert back["feet"] == ["r", "l"] and back["status"][1] == "stage 1 failed"
    # a method that reports no per-frame status: every frame ok
    plain = ddid_jax.Estimate(chi=np.zeros((2, 2, 6)), tau=np.zeros((2, 1)), root_residual=np.zeros((2, 6)))
    assert plain.frame_status.tolist() == ["ok", "ok"] and not plain.failed_frames.any()


def test_bad_files_are_one_sentence(tmp_path):
    missing = tmp_path / "nope.osim"
    _one_line_error(lambda: ddid_jax.load_trial(missing, tmp_path / "k.mot"), str(missing), "no such model file")
    not_osim = tmp_path / "model.xml"
    not_osim.write_text("<x/>")
    _one_line_error(lambda: ddid_jax.load_trial(not_osim, tmp_path / "k.mot"), "model.xml", ".osim")
    _one_line_error(lambda: ddid_jax.load_trial(42, tmp_path / "k.mot"), "BodyModel")
    _one_line_error(lambda: ddid_jax.Database(tmp_path / "db.h5"), "db.h5", "no such file")
    _one_line_error(lambda: ddid_jax.build_prior(tmp_path / "db.h5"), "db.h5")


# ------------------------------------------------------------------------------------------------
# The README example on real data; the trial and the ddid estimate it leaves behind
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def readme(tmp_path_factory):
    """The README example's namespace, executed in a project folder next to ``shared/data``."""
    _gait_files()
    base = tmp_path_factory.mktemp("readme")
    (base / "shared").mkdir()
    (base / "shared" / "data").symlink_to(DATA, target_is_directory=True)
    project = base / "project"
    project.mkdir()
    ns: dict = {}
    cwd = os.getcwd()
    os.chdir(project)
    code = readme_example()
    last = code.rstrip().splitlines()[-1]
    assert last.startswith("ddid_jax.render_clip("), "README: the example's last line is the clip (a machine without OpenGL stops there)"
    try:
        exec(compile(code, str(README), "exec"), ns)
        ns["no_gl"] = None
    except ddid_jax.InputError as exc:  # the last line, on a machine without EGL or OSMesa
        if "no headless OpenGL backend" not in str(exc):
            raise
        ns["no_gl"] = str(exc)
    finally:
        os.chdir(cwd)
    ns["project"] = project
    return ns


@pytest.mark.slow
@pytest.mark.shared
def test_readme_example_runs(readme, capsys):
    est, trial = readme["estimate"], readme["trial"]
    assert isinstance(est, ddid_jax.Estimate) and est.method == "ddid"
    assert (readme["project"] / "walks.h5").is_file()
    assert readme["prior"].exclude == () and readme["prior"].source == (readme["project"] / "walks.h5").resolve()
    scores = ddid_jax.score(est, trial)
    assert scores["grf_err_n_per_kg"] < README_GRF_ERR_MAX_N_PER_KG, scores
    assert scores["cop_err_cm"] < README_COP_ERR_MAX_CM, scores
    assert scores["friction_violation_frac"] == 0.0
    # the posterior bands: shaped as the values, positive on loaded feet, zero on unloaded ones
    T = trial.n_frames
    assert est.force_std.shape == (T, 2, 3) and est.cop_std.shape == (T, 2, 3) and est.free_moment_std.shape == (T, 2)
    assert est.torque_std.shape == est.torques.shape and (est.torque_std >= 0).all()
    loaded = est.force[..., 1] > 0
    assert (est.force_std[..., 1][loaded] > 0).all() and (est.force_std[~loaded] == 0).all()
    for key in ("coverage_68", "coverage_95"):
        assert {"vertical_force", "horizontal_force", "cop"} <= set(scores[key]), scores.get(key)
    assert scores["coverage_68"]["vertical_force"] <= scores["coverage_95"]["vertical_force"]


@pytest.mark.slow
@pytest.mark.shared
def test_readme_plot_edit_and_clip(readme):
    """The tour's figure, its edit onto ice (valid under mu 0.2 by the host inverse dynamics) and
    its clip."""
    trial, icy, project = readme["trial"], readme["icy"], readme["project"]
    from matplotlib.figure import Figure

    assert isinstance(readme["fig"], Figure) and len(readme["fig"].axes) >= 8
    assert (project / "forces.png").stat().st_size > 10_000 and (project / "icy_forces.png").stat().st_size > 10_000
    assert isinstance(icy, ddid_jax.Edited) and icy.trial.n_frames == trial.n_frames
    assert icy.trial.coordinate_names == trial.coordinate_names  # friction is the contact's: the same body
    assert not icy.trial.has_measured_contact and icy.estimate.method == "edit"
    inp, out = readme["v"]["input"], readme["v"]["output"]
    # the input needs more friction than ice gives; the edit stays inside the cone and moves the joints
    # on ice the input motion leaves force unexplained (measured 5.3 % BW at its worst frame);
    # the edited motion is explained by forces inside the mu 0.2 pyramid (0.25 % BW)
    assert inp["root_residual_force_pct_bw_max"] > 2.0 and out["root_residual_force_pct_bw_max"] < 1.0, (inp, out)
    assert max(out["peak_friction_ratio"]) <= 0.2 + 1e-6 and out["cone_violation_frac"] == 0.0, out
    assert 0.1 < out["joint_change_deg_rms"] < 10.0, out
    np.testing.assert_allclose(icy.trial.q, icy.result.q)
    # the edited trial solves like any other (its kinematics, the prior), and is not scored
    with pytest.raises(ddid_jax.InputError, match="no measured contact"):
        ddid_jax.score(icy.estimate, icy.trial)
    if readme["no_gl"] is not None:
        pytest.skip(readme["no_gl"])
    clip = project / "icy.mp4"
    assert clip.stat().st_size > 10_000
    import imageio_ffmpeg

    frames, secs = imageio_ffmpeg.count_frames_and_secs(str(clip))
    assert frames == trial.n_frames and secs == pytest.approx(trial.n_frames / trial.fps, abs=0.05)


@pytest.mark.slow
@pytest.mark.shared
def test_plot_edit_and_render_refuse_bad_input(readme, tmp_path):
    trial, est = readme["trial"], readme["estimate"]
    short = ddid_jax.load_trial(trial.model, GAIT / "subject01_walk1_ik.mot", mass_kg=72.6, fps=50.0)
    _one_line_error(lambda: ddid_jax.plot_forces(est, short), "frames")
    _one_line_error(lambda: ddid_jax.plot_forces(trial, est), "must be a ddid_jax")
    _one_line_error(lambda: ddid_jax.render_clip(est, short, tmp_path / "x.mp4"), "frames")
    _one_line_error(lambda: ddid_jax.render_clip(est, trial, tmp_path / "x.avi"), ".mp4")
    _one_line_error(lambda: ddid_jax.render_clip(est, trial, tmp_path / "x.png", still=99.0), "outside the clip")
    prior = readme["prior"]
    _one_line_error(lambda: ddid_jax.edit_motion(trial, None, friction=0.2), "prior must be")
    _one_line_error(lambda: ddid_jax.edit_motion(trial, prior, friction=-1.0), "must be positive")
    _one_line_error(lambda: ddid_jax.edit_motion(trial, prior, friction="ice"), "friction")
    _one_line_error(lambda: ddid_jax.edit_motion(trial, prior, gravity=(0, 0, 0)), "gravity must not be zero")
    _one_line_error(lambda: ddid_jax.edit_motion(trial, prior, gravity=(0, -9.8)), "three finite numbers")
    _one_line_error(lambda: ddid_jax.edit_motion(trial, prior, added_mass={"no_such_body": 10}), "unknown body")
    _one_line_error(lambda: ddid_jax.edit_motion(trial, prior, added_mass={"calcn_r": -1}), "non-negative")
    _one_line_error(lambda: ddid_jax.edit_motion(trial, prior, added_mass=10.0), "added_mass must be")
    assert not list(tmp_path.iterdir())


@pytest.mark.slow
@pytest.mark.shared
def test_ddid_estimate_fields(readme):
    est, trial = readme["estimate"], readme["trial"]
    T = trial.n_frames
    model = trial.model
    actuated = tuple(model.coordinate_names[i] for i in model.actuated_index)
    assert est.force.shape == (T, 2, 3) and est.cop.shape == (T, 2, 3) and est.free_moment.shape == (T, 2)
    assert est.torques.shape == (T, len(actuated)) and est.coordinate_names == actuated
    assert est.root_residual.shape == (T, len(model.root_index))
    np.testing.assert_array_equal(est.cop[..., 1], np.broadcast_to(trial.cop_height, (T, 2)))  # on the floor
    assert est.failed_frames.shape == (T,) and est.failed_frames.dtype == bool
    assert len(est.status) == T and all(isinstance(s, str) for s in est.status)
    assert not est.failed_frames.any(), sorted(set(est.status))
    assert set(est.timings) == {"compile_s", "solve_s", "wall_s", "seconds_per_frame"}
    assert est.stats["stage2_result"] in ("successful", "nonlinear_max_steps_reached")
    # feet are (right, left): each estimated vertical force follows the plate of its own foot
    gt = ddid_jax.ground_truth(trial)
    own = [np.corrcoef(est.force[:, k, 1], gt.force[:, k, 1])[0, 1] for k in (0, 1)]
    other = [np.corrcoef(est.force[:, k, 1], gt.force[:, 1 - k, 1])[0, 1] for k in (0, 1)]
    assert min(own) > 0.9 and max(other) < min(own), (own, other)


@pytest.mark.slow
@pytest.mark.shared
def test_to_dict_json_round_trip(readme):
    est = readme["estimate"]
    text = json.dumps(est.to_dict(), allow_nan=False)
    back = json.loads(text)
    assert back["method"] == "ddid" and back["coordinate_names"] == list(est.coordinate_names)
    for key in ("force", "cop", "free_moment", "torques", "root_residual", "failed_frames"):
        np.testing.assert_array_equal(np.asarray(back[key]), getattr(est, key))
    assert back["status"] == [str(s) for s in est.status]
    assert back["timings"] == est.timings and back["stats"]["stage2_steps"] == est.stats["stage2_steps"]


@pytest.mark.slow
@pytest.mark.shared
def test_score_keys_and_ground_truth(readme):
    est, trial = readme["estimate"], readme["trial"]
    scores = ddid_jax.score(est, trial)
    assert set(METRIC_KEYS) <= set(scores)
    assert all(math.isfinite(scores[k]) for k in METRIC_KEYS), scores
    assert scores["compile_s"] == est.timings["compile_s"]
    assert scores["seconds_per_frame"] == pytest.approx(est.timings["solve_s"] / trial.n_frames)
    gt = ddid_jax.ground_truth(trial)
    np.testing.assert_array_equal(gt.force, trial.chi[..., :3])
    assert gt.method == "ground-truth" and gt.stats["tau_source"] == "measured-contact inverse dynamics"
    assert ddid_jax.score(gt, trial)["grf_err_n_per_kg"] == 0.0


# ------------------------------------------------------------------------------------------------
# load_trial against `ddid import`; a trial without force plates; Ko & Badler
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def walk():
    """walk1 with its plates (the README's trial; load_trial keeps one model object per file)."""
    f = _gait_files()
    return ddid_jax.load_trial(f["model"], f["kinematics"], f["grf"], external_loads=f["external_loads"],
                               mass_kg=72.6, height_m=1.803)


@pytest.fixture(scope="module")
def kinematics_only():
    f = _gait_files()
    return ddid_jax.load_trial(f["model"], f["kinematics"], name="walk1_kinematics")


@pytest.mark.shared
def test_load_trial_is_ddid_import(walk):
    from ddid_jax.io.importer import discover_trials, import_trial

    trial = walk
    files = next(t for t in discover_trials(DATA)[0] if t.name == TRIAL)
    record, _ = import_trial(files, trial.model)
    for field in ("time", "q", "qd", "qdd", "chi", "cop_height", "contact", "measured"):
        np.testing.assert_array_equal(getattr(trial.record, field), getattr(record, field), err_msg=field)
    assert trial.fps == 100.0 and trial.n_frames == 121 and trial.mass_kg == 72.6 and trial.height_m == 1.803
    assert trial.coordinate_names == trial.model.coordinate_names
    assert trial.contact.shape == (121, 2) and trial.contact.any(axis=0).all()
    assert np.all(trial.cop_height == -0.0075)  # the plates' surface


@pytest.mark.shared
def test_load_trial_without_grf(walk, kinematics_only):
    with_grf, trial = walk, kinematics_only
    assert trial.model is with_grf.model  # one model per file: one compilation per method
    assert trial.contact is None and trial.chi is None and not trial.has_measured_contact
    assert trial.name == "walk1_kinematics" and trial.mass_kg == pytest.approx(float(trial.model.mass))
    for field in ("time", "q", "qd", "qdd"):
        np.testing.assert_array_equal(getattr(trial, field), getattr(with_grf, field), err_msg=field)
    assert np.all(trial.cop_height == 0.0)
    est = ddid_jax.Estimate(chi=np.zeros((trial.n_frames, 2, 6)), tau=np.zeros((trial.n_frames, len(trial.model.actuated_index))),
                            root_residual=np.zeros((trial.n_frames, 6)))
    _one_line_error(lambda: ddid_jax.score(est, trial), "no measured contact", "walk1_kinematics")
    _one_line_error(lambda: ddid_jax.ground_truth(trial), "no measured contact")


@pytest.mark.slow
@pytest.mark.shared
def test_ko_badler_with_and_without_plates(walk, kinematics_only):
    from ddid_jax.contact import labels_from_kinematics
    from ddid_jax.evaluation.protocols import SolveInput, run_method

    trial = walk
    est = ddid_jax.solve(trial, method="ko-badler")
    assert est.method == "ko-badler" and not est.failed_frames.any()
    scores = ddid_jax.score(est, trial)
    assert scores["root_residual_pct_bw"] < 1e-6  # Ko & Badler meets the root rows exactly (no flight)
    # the same numbers as the protocols' runner given the same input
    x = SolveInput(name=trial.name, model=trial.model, q=trial.q, qd=trial.qd, qdd=trial.qdd, fps=trial.fps,
                   contact=trial.contact, cop_height=trial.cop_height, mass_kg=trial.mass_kg, height_m=trial.height_m)
    ref = run_method("ko-badler", x)
    np.testing.assert_array_equal(ref.chi, est.chi)
    np.testing.assert_array_equal(ref.tau, est.tau)
    # no plates: labels from the kinematics, the floor at y = 0
    bare = ddid_jax.solve(kinematics_only, method="ko-badler")
    labels = np.asarray(labels_from_kinematics(trial.model, trial.q, trial.qd, trial.fps), bool)
    assert bare.force.shape == (trial.n_frames, 2, 3) and labels.any(axis=0).all()
    assert np.all(bare.force[~labels] == 0.0) and np.all(np.linalg.norm(bare.force[labels], axis=-1) > 0.0)
    assert np.all(bare.cop[..., 1] == 0.0)


@pytest.mark.shared
def test_bad_input_on_real_files(walk, tmp_path):
    f = _gait_files()
    trial = walk
    _one_line_error(lambda: ddid_jax.solve(trial, method="ddidd"), "ddidd", *METHODS)
    _one_line_error(lambda: ddid_jax.solve(trial, method="ddid"), "needs a prior", "ko-badler")
    _one_line_error(lambda: ddid_jax.solve(trial, object(), method="ddid"), "build_prior")
    _one_line_error(lambda: ddid_jax.solve(trial, method="ko-badler", contact=np.ones((3, 2), bool)), "(121, 2)")
    _one_line_error(lambda: ddid_jax.load_trial(f["model"], tmp_path / "walk.mot"), "walk.mot", "no such kinematics file")
    _one_line_error(lambda: ddid_jax.load_trial(f["model"], f["kinematics"], tmp_path / "grf.mot"), "grf.mot", "GRF")
    _one_line_error(lambda: ddid_jax.load_trial(f["model"], f["kinematics"], external_loads=f["external_loads"]), "grf=")
    _one_line_error(lambda: ddid_jax.load_trial(f["model"], f["kinematics"], mass_kg=-1.0), "mass_kg")
    # a coordinate the model lacks
    bad = tmp_path / "renamed_ik.mot"
    bad.write_text(f["kinematics"].read_text().replace("lumbar_rotation", "lumbar_twist"))
    _one_line_error(lambda: ddid_jax.load_trial(f["model"], bad), "renamed_ik.mot", "lumbar_twist", "not coordinates")


def test_database_and_prior_exclusions(tmp_path):
    db = ddid_jax.synthetic_database(tmp_path / "walks.h5", ["walk"], duration_s=0.3)
    with ddid_jax.Database(db) as d:
        names, subjects = d.trial_names(), d.subject_keys()
        trial = d.load_trial(names[0])
    assert isinstance(trial, ddid_jax.Trial) and trial.subject == subjects[0] and trial.n_frames == 30
    assert trial.coordinate_names == trial.model.coordinate_names and trial.contact.shape == (30, 2)
    _one_line_error(lambda: ddid_jax.build_prior(db, exclude="SyntheticValid/s9"), "SyntheticValid/s9", "neither a trial")
    _one_line_error(lambda: ddid_jax.build_prior(db, exclude=subjects), "leaves no trial")
    other = next(n for n in names if not n.startswith(subjects[0] + "/"))
    prior = ddid_jax.build_prior(db, exclude=[subjects[0], other])
    assert prior.exclude == (subjects[0], other)
    kept = {r.name for r in prior.features.trials if prior.keeps(r)}
    assert kept == {n for n in names if not n.startswith(subjects[0] + "/")} - {other}
    assert len(kept) == len(names) - 3


@pytest.mark.slow
@pytest.mark.shared
def test_quick_tour_runs_and_times_itself(capsys):
    """The README's first quick-tour block, as written, from the project root (../shared/data)."""
    _gait_files()
    text = README.read_text()
    start = text.index("## Quick tour")
    code = text[text.index("```python", start) + len("```python"):]
    code = code[: code.index("```")]
    cwd = os.getcwd()
    os.chdir(README.parent)
    try:
        exec(compile(code, str(README), "exec"), {})
    finally:
        os.chdir(cwd)
    out = capsys.readouterr().out
    assert "first call:" in out and "second call:" in out and "pelvis_tx" in out, out
