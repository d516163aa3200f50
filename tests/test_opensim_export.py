"""OpenSim export (``ddid_jax.io.opensim_export``): the files OpenSim's InverseDynamicsTool reads.

OpenSim is not installed here, so the files are checked against what OpenSim would do with
them: one real trial with force plates (OpenSimGait2354 walk1, 121 frames at 100 Hz) is
exported with its ground truth (an ``Estimate`` of the measured contact), read back, and

* ``motion.mot`` gives back ``q`` after OpenSim's degree conversion (rotational columns only);
* ``grf.mot`` holds the estimate's force, COP and free moment, and the package's own reader of
  GRF files + ExternalLoads finds them on ``calcn_r`` / ``calcn_l``;
* our inverse dynamics from the files' kinematics and loads reproduces ``torques.sto``, whose
  column names are exactly those of OpenSim's own ID output for this model;
* OpenSim's motion types, read from the ``.osim``, name the columns of the reference ID outputs
  of three dev models.

No solver runs, and nothing is compiled but one small coordinate map.
"""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

import ddid_jax
from conftest import DATA, opensim_inverse_dynamics, table_columns
from ddid_jax.dynamics import host
from ddid_jax.errors import InputError
from ddid_jax.io.grf import read_external_loads, read_grf
from ddid_jax.io.opensim_export import OPENSIM_FILES, opensim_motion_types, read_opensim_table, write_opensim
from ddid_jax.io.records import FEET
from ddid_jax.io.tables import read_kinematics

GAIT = DATA / "OpenSimGait2354_Walk" / "subject01"
#: q after a write at 17 significant digits and OpenSim's deg -> rad conversion, rad / m.
Q_ROUND_TRIP_ATOL = 1e-12
#: Our inverse dynamics from the exported files against torques.sto, N m / N.
TAU_ATOL = 1e-7

pytestmark = [pytest.mark.shared, pytest.mark.xdist_group(name="gait2354")]

_CACHE: dict[str, object] = {}


def _trial():
    """The Gait2354 walk with its plates, loaded once per session."""
    if not GAIT.is_dir():
        pytest.skip(f"../shared/data not found at {DATA}")
    if "trial" not in _CACHE:
        p = GAIT / "subject01_"
        _CACHE["trial"] = ddid_jax.load_trial(
            f"{p}simbody.osim", f"{p}walk1_ik.mot", f"{p}walk1_grf.mot",
            external_loads=f"{p}walk1_grf.xml", mass_kg=72.6, height_m=1.803,
        )
        _CACHE["truth"] = ddid_jax.ground_truth(_CACHE["trial"])
    return _CACHE["trial"], _CACHE["truth"]


@pytest.fixture()
def exported(tmp_path):
    trial, truth = _trial()
    paths = write_opensim(tmp_path / "export", GAIT / "subject01_simbody.osim", trial.model, trial.time, trial.q, truth)
    return trial, truth, paths


_columns = table_columns
_opensim_id = opensim_inverse_dynamics


def test_folder_holds_the_five_files(exported):
    trial, _, paths = exported
    assert set(paths) == set(OPENSIM_FILES)
    assert sorted(p.name for p in paths["model"].parent.iterdir()) == sorted(OPENSIM_FILES.values())
    assert paths["model"].read_bytes() == (GAIT / "subject01_simbody.osim").read_bytes()
    for role in ("motion", "grf", "torques"):
        head = paths[role].read_text().splitlines()[:6]
        assert head[1:4] == ["version=1", f"nRows={trial.n_frames}", f"nColumns={len(_columns(paths[role]))}"]
        assert head[4] == ("inDegrees=yes" if role == "motion" else "inDegrees=no") and head[5] == "endheader"


def test_motion_round_trips_q_in_degrees(exported):
    trial, _, paths = exported
    model = trial.model
    cols = _columns(paths["motion"])
    types = opensim_motion_types(paths["model"])
    assert list(cols) == ["time", *model.coordinate_names]  # Gait2354 has no coupled coordinates
    np.testing.assert_array_equal(cols["time"], trial.time)
    for i, c in enumerate(model.coordinate_names):
        back = np.deg2rad(cols[c]) if types[c] == "rotational" else cols[c]
        np.testing.assert_allclose(back, trial.q[:, i], rtol=0, atol=Q_ROUND_TRIP_ATOL, err_msg=c)
    assert np.abs(cols["knee_angle_r"]).max() > 30.0  # degrees, not radians
    rotational = [c for c, k in zip(model.coordinate_names, model.coordinate_kinds) if k == "rotational"]
    table = read_kinematics(paths["motion"], rotational)  # the package's own reader of IK files
    np.testing.assert_allclose(table.select(model.coordinate_names), trial.q, rtol=0, atol=Q_ROUND_TRIP_ATOL)


def test_grf_columns_are_the_estimate(exported):
    _, truth, paths = exported
    cols = _columns(paths["grf"])
    for k, s in enumerate(FEET):
        force = np.column_stack([cols[f"ground_force_{s}_v{a}"] for a in "xyz"])
        cop = np.column_stack([cols[f"ground_force_{s}_p{a}"] for a in "xyz"])
        torque = np.column_stack([cols[f"ground_torque_{s}_{a}"] for a in "xyz"])
        np.testing.assert_array_equal(force, truth.force[:, k])
        np.testing.assert_array_equal(cop, truth.cop[:, k])
        fm = truth.free_moment[:, k]
        np.testing.assert_array_equal(torque, np.column_stack([0 * fm, fm, 0 * fm]))
    assert max(cols["ground_force_r_vy"].max(), cols["ground_force_l_vy"].max()) > 500.0  # a real stance
    # The package's reader of OpenSim GRF + ExternalLoads files finds the same loads on the feet.
    rec = read_grf(paths["grf"], paths["external_loads"])
    assert [g.body for g in rec.groups] == ["calcn_r", "calcn_l"]
    for k, g in enumerate(rec.groups):
        np.testing.assert_array_equal(g.force, truth.force[:, k])
        np.testing.assert_array_equal(g.point, truth.cop[:, k])


def test_our_inverse_dynamics_from_the_files_is_torques_sto(exported):
    trial, truth, paths = exported
    model = trial.model
    types = opensim_motion_types(paths["model"])
    motion = _columns(paths["motion"])
    q = np.column_stack([np.deg2rad(motion[c]) if types[c] == "rotational" else motion[c] for c in model.coordinate_names])
    grf = _columns(paths["grf"])
    force = np.stack([np.column_stack([grf[f"ground_force_{s}_v{a}"] for a in "xyz"]) for s in FEET], axis=1)
    cop = np.stack([np.column_stack([grf[f"ground_force_{s}_p{a}"] for a in "xyz"]) for s in FEET], axis=1)
    free_moment = np.stack([grf[f"ground_torque_{s}_y"] for s in FEET], axis=1)
    # qd and qdd are not in the files: OpenSim differentiates motion.mot itself.
    gen = host.generalized_forces(model, q, trial.qd, trial.qdd, force, cop, free_moment)
    torques = _columns(paths["torques"])
    names = [c + ("_moment" if types[c] == "rotational" else "_force") for c in model.coordinate_names]
    assert list(torques) == ["time", *names]
    for i, c in enumerate(names):
        np.testing.assert_allclose(torques[c], gen[:, i], rtol=0, atol=TAU_ATOL, err_msg=c)
    root = [model.coordinate_names[i] + "_force" for i in model.root_index if types[model.coordinate_names[i]] != "rotational"]
    assert root == ["pelvis_tx_force", "pelvis_ty_force", "pelvis_tz_force"]
    # Exactly the columns of OpenSim's own ID output for this model (the peer's reference run).
    reference, _ = read_opensim_table(GAIT / "inverse_dynamics.sto")
    assert reference == list(torques)


def test_external_loads_xml_names_the_feet(exported):
    trial, _, paths = exported
    root = ET.parse(paths["external_loads"]).getroot()
    assert root.tag == "OpenSimDocument" and root.get("Version") == "40000"
    loads = root.find("ExternalLoads")
    assert loads.findtext("datafile") == "grf.mot"
    forces = loads.findall("objects/ExternalForce")
    assert len(forces) == 2
    for s, foot, ef in zip(FEET, trial.model.feet, forces):
        assert ef.findtext("applied_to_body") == trial.model.body_names[foot.body_id] == f"calcn_{s}"
        assert ef.findtext("appliesForce") == "true"
        assert ef.findtext("force_expressed_in_body") == ef.findtext("point_expressed_in_body") == "ground"
        assert ef.findtext("force_identifier") == f"ground_force_{s}_v"
        assert ef.findtext("point_identifier") == f"ground_force_{s}_p"
        assert ef.findtext("torque_identifier") == f"ground_torque_{s}_"
        assert ef.findtext("data_source_name") == "grf.mot"
    specs = read_external_loads(paths["external_loads"])
    assert [(x.applied_to_body, Path(x.datafile).name) for x in specs] == [("calcn_r", "grf.mot"), ("calcn_l", "grf.mot")]


def test_unloaded_frames_get_a_finite_cop(tmp_path):
    trial, truth = _trial()
    chi = np.array(truth.chi)
    unloaded = np.all(chi[..., :3] == 0.0, axis=-1)
    assert unloaded.any() and (~unloaded).any()
    chi[..., 3:5] = np.where(unloaded[..., None], np.nan, chi[..., 3:5])
    est = dataclasses.replace(truth, chi=chi)
    paths = write_opensim(tmp_path / "e", GAIT / "subject01_simbody.osim", trial.model, trial.time, trial.q, est)
    cols = _columns(paths["grf"])
    assert all(np.isfinite(v).all() for v in cols.values())
    for k, s in enumerate(FEET):
        loaded = ~unloaded[:, k]
        np.testing.assert_array_equal(cols[f"ground_force_{s}_px"][loaded], truth.cop[loaded, k, 0])
    # A loaded foot without a COP is the estimate's mistake, not something to fill.
    chi[..., 3] = np.nan
    with pytest.raises(InputError, match="cop of foot '[rl]' is not finite"):
        write_opensim(tmp_path / "f", GAIT / "subject01_simbody.osim", trial.model, trial.time, trial.q,
                      dataclasses.replace(truth, chi=chi))


def test_existing_folder_keeps_other_files(tmp_path):
    trial, truth = _trial()
    out = tmp_path / "export"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / "torques.sto").write_text("old")
    write_opensim(out, GAIT / "subject01_simbody.osim", trial.model, trial.time, trial.q, truth)
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "torques.sto").read_text().startswith("Inverse Dynamics Generalized Forces\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["export"]  # no temporary sibling left


def test_bad_input(tmp_path):
    trial, truth = _trial()
    osim = GAIT / "subject01_simbody.osim"
    skeleton = ddid_jax.skeleton44(height_m=1.8, mass_kg=72.6)
    with pytest.raises(InputError, match="needs the model's .osim file"):
        write_opensim(tmp_path / "a", None, skeleton, trial.time, np.zeros((trial.n_frames, skeleton.nc)), truth)
    with pytest.raises(InputError, match="needs the model's .osim file"):
        write_opensim(tmp_path / "a", osim, skeleton, trial.time, np.zeros((trial.n_frames, skeleton.nc)), truth)
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(InputError, match="is not a folder"):
        write_opensim(afile, osim, trial.model, trial.time, trial.q, truth)
    with pytest.raises(InputError, match="q must have shape"):
        write_opensim(tmp_path / "c", osim, trial.model, trial.time, trial.q[:, :-1], truth)
    with pytest.raises(InputError, match="frames"):
        write_opensim(tmp_path / "d", osim, trial.model, trial.time[:-1], trial.q[:-1], truth)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]  # nothing half-written


@pytest.mark.parametrize("osim, reference", [
    ("OpenSimGait2354_Walk/subject01/subject01_simbody.osim", "OpenSimGait2354_Walk/subject01/inverse_dynamics.sto"),
    ("Rajagopal2016_Walk/subject_walk/subject_walk_scaled.osim", "Rajagopal2016_Walk/subject_walk/id_walk.sto"),
    ("Sprint_JA1Gait35/JA1/rescaled.osim", "Sprint_JA1Gait35/JA1/JA1Gait35_id_output.sto"),
])
def test_motion_types_name_opensims_id_columns(osim, reference):
    """OpenSim names a coordinate ``_moment`` exactly when it is rotational: every column of its
    ID output is named so by the types read from the model (the left hip of Rajagopal's model
    turns about ``-1 x`` coordinate axes, the patella's ``knee_angle_r_beta`` is coupled)."""
    if not (DATA / osim).is_file():
        pytest.skip(f"../shared/data not found at {DATA}")
    types = opensim_motion_types(DATA / osim)
    labels, _ = read_opensim_table(DATA / reference)
    named = {c + ("_moment" if k == "rotational" else "_force") for c, k in types.items()}
    assert set(labels[1:]) <= named


def test_coupled_coordinates_are_written_unconverted(tmp_path):
    """Rajagopal's patella follows the knee (``knee_angle_r_beta = knee_angle_r``, a coupler);
    OpenSim's ID does not enforce couplers, so motion.mot carries the coupled coordinate too, and
    since OpenSim calls it coupled, in radians even with ``inDegrees=yes``."""
    from ddid_jax.model.osim import load_osim

    osim = DATA / "Rajagopal2016_Walk/subject_walk/subject_walk_scaled.osim"
    if not osim.is_file():
        pytest.skip(f"../shared/data not found at {DATA}")
    model = load_osim(osim)
    t = np.arange(4) / 100.0
    q = np.tile(model.default_q(), (4, 1))
    q[:, model.coordinate_names.index("knee_angle_r")] = [0.1, 0.4, 0.8, 1.2]
    est = ddid_jax.Estimate(
        chi=np.zeros((4, 2, 6)), tau=np.zeros((4, len(model.actuated_index))), root_residual=np.zeros((4, len(model.root_index))),
        coordinate_names=tuple(model.coordinate_names[i] for i in model.actuated_index),
    )
    paths = write_opensim(tmp_path / "e", osim, model, t, q, est)
    cols = _columns(paths["motion"])
    assert list(cols) == ["time", *model.coordinate_names, *model.dependent_names]
    np.testing.assert_allclose(cols["knee_angle_r"], np.rad2deg([0.1, 0.4, 0.8, 1.2]), rtol=1e-15)
    np.testing.assert_allclose(cols["knee_angle_r_beta"], [0.1, 0.4, 0.8, 1.2], rtol=1e-12)
    torques = _columns(paths["torques"])
    assert "hip_adduction_l_moment" in torques and "knee_angle_r_beta_force" not in torques


def test_body_inertials_of_the_unedited_model_are_the_files():
    """The model's MuJoCo inertials mapped back to each OpenSim body frame are the file's own
    values (the inverse of the spec's placement), so an unedited model rewrites nothing."""
    from ddid_jax.io.opensim_export import _body_inertials, edited_model_xml

    trial, _ = _trial()
    got = _body_inertials(trial.model)
    for b in trial.model.spec.bodies:
        m, com, inertia = got[b.name]
        assert m == pytest.approx(b.mass, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(com, b.com, rtol=0, atol=1e-12, err_msg=b.name)
        np.testing.assert_allclose(inertia, b.inertia, rtol=1e-9, atol=1e-12, err_msg=b.name)
    assert edited_model_xml(GAIT / "subject01_simbody.osim", trial.model) is None


@pytest.mark.opensim
def test_opensim_inverse_dynamics_of_an_edited_export_is_torques_sto(tmp_path):
    """An edited body (a 10 kg load with its own inertia, off the right calcaneus' origin, and
    moon gravity) is exported with its gravity and segment inertials rewritten in model.osim;
    OpenSim reads that mass, centre of mass, inertia and gravity, and its InverseDynamicsTool on
    the five files reproduces torques.sto (our host inverse dynamics on the edited model with the
    same loads) within 2 % of each coordinate's peak, the issue's bar for ``--opensim``."""
    opensim = pytest.importorskip("opensim", reason="opensim python package not installed")
    opensim.Logger.removeFileSink()
    opensim.Logger.setLevelString("error")
    from ddid_jax.evaluation.protocols import Estimate

    trial, truth = _trial()
    model = trial.model.with_added_mass("calcn_r", 10.0, (0.05, 0.01, 0.0), (0.01, 0.02, 0.015, 0.001, 0.0, 0.0))
    model = model.with_gravity(np.array([0.0, -1.62, 0.0]))
    gen = host.generalized_forces(model, trial.q, trial.qd, trial.qdd, truth.force, truth.cop, truth.free_moment)
    est = Estimate(chi=truth.chi, tau=gen[:, list(model.actuated_index)], root_residual=gen[:, list(model.root_index)],
                   coordinate_names=tuple(model.coordinate_names[i] for i in model.actuated_index), cop_height=truth.cop_height)
    paths = write_opensim(tmp_path / "export", GAIT / "subject01_simbody.osim", model, trial.time, trial.q, est)
    assert paths["model"].read_bytes() != (GAIT / "subject01_simbody.osim").read_bytes()

    osim = opensim.Model(str(paths["model"]))
    state = osim.initSystem()
    assert osim.getTotalMass(state) == pytest.approx(model.mass, rel=1e-9)
    g = osim.getGravity()
    np.testing.assert_allclose([g.get(i) for i in range(3)], [0.0, -1.62, 0.0], rtol=0, atol=1e-12)
    body = osim.getBodySet().get("calcn_r")
    spec = next(b for b in trial.model.spec.bodies if b.name == "calcn_r")
    assert body.getMass() == pytest.approx(spec.mass + 10.0, rel=1e-12)
    c = body.getMassCenter()
    expected_com = (spec.mass * np.asarray(spec.com) + 10.0 * np.array([0.05, 0.01, 0.0])) / (spec.mass + 10.0)
    np.testing.assert_allclose([c.get(i) for i in range(3)], expected_com, rtol=0, atol=1e-12)

    ours, theirs = _columns(paths["torques"]), _opensim_id(opensim, paths, trial.time, tmp_path / "id")
    assert set(ours) == set(theirs)
    keep = slice(2, -2)  # OpenSim's spline derivatives are poor at the ends
    worst = max(np.sqrt(np.mean((theirs[c][keep] - ours[c][keep]) ** 2)) / max(np.abs(ours[c][keep]).max(), 1e-6)
                for c in ours if c != "time" and np.abs(ours[c]).max() > 1.0)
    assert worst <= 0.02, worst


def test_opensim_reproduces_torques_of_central_differences_from_spline_matched_samples(tmp_path):
    """Torques computed with the paper's central differences (the editor's scheme) and exported
    with ``accelerations=``: motion.mot then holds samples moved by micro-radians so that
    OpenSim's quintic spline has those accelerations, and OpenSim's InverseDynamicsTool
    reproduces the joint torques within 2 % of each coordinate's peak (the root rows, as
    ``../shared/tools/osim_check.py`` does, as a root residual in body weights: the same), where
    the plain samples leave OpenSim the spline's own accelerations (26 % off at the hip). What
    remains is the velocities (OpenSim's spline's, the torques' backward differences): 1.4 %;
    with central velocities (``finite_differences(velocity="central")``, the spline's to second
    order) it is several times less."""
    opensim = pytest.importorskip("opensim", reason="opensim python package not installed")
    opensim.Logger.removeFileSink()
    opensim.Logger.setLevelString("error")
    from ddid_jax.evaluation.protocols import Estimate
    from ddid_jax.kinematics import finite_differences

    trial, truth = _trial()
    model = trial.model
    dt = float(trial.time[1] - trial.time[0])
    # an edit-like motion: the trial with a 1 mm frame-to-frame wobble of the knee over 10 frames
    # (accelerations that change within a frame, as at a heel strike)
    q = trial.q.copy()
    k = model.coordinate_names.index("knee_angle_r")
    q[50:60, k] += 1e-3 * (-1.0) ** np.arange(10)
    def estimate(velocity: str):
        qd, qdd = finite_differences(q, dt, velocity=velocity)
        gen = host.generalized_forces(model, q, qd, qdd, truth.force, truth.cop, truth.free_moment)
        return qdd, Estimate(chi=truth.chi, tau=gen[:, list(model.actuated_index)], root_residual=gen[:, list(model.root_index)],
                             coordinate_names=tuple(model.coordinate_names[i] for i in model.actuated_index),
                             cop_height=truth.cop_height)

    qdd, est = estimate("backward")

    def opensim_worst(folder: Path, accelerations, est=est) -> tuple[float, float]:
        paths = write_opensim(folder, GAIT / "subject01_simbody.osim", model, trial.time, q, est, accelerations=accelerations)
        ours, theirs = _columns(paths["torques"]), _opensim_id(opensim, paths, trial.time, folder / "id")
        keep = slice(2, -2)
        worst = max(np.sqrt(np.mean((theirs[c][keep] - ours[c][keep]) ** 2)) / max(np.abs(ours[c][keep]).max(), 1e-6)
                    for c in ours if c != "time" and not c.startswith("pelvis") and np.abs(ours[c]).max() > 1.0)
        root = [f"pelvis_t{a}_force" for a in "xyz"]
        residual = [np.sqrt(sum(d[c][keep] ** 2 for c in root)) / model.body_weight * 100 for d in (ours, theirs)]
        moved = np.abs(np.deg2rad(_columns(paths["motion"])["knee_angle_r"]) - q[:, k]).max()
        return worst, residual, moved

    plain, _, _ = opensim_worst(tmp_path / "plain", None)
    matched, (res_ours, res_opensim), moved = opensim_worst(tmp_path / "matched", qdd)
    assert matched <= 0.02, matched
    assert plain > 5 * matched, (plain, matched)
    assert abs(res_opensim.mean() - res_ours.mean()) <= 0.2 and abs(res_opensim.max() - res_ours.max()) <= 0.5
    assert moved < 1e-3  # the samples move by less than the wobble itself
    _, central = estimate("central")
    matched_central, _, _ = opensim_worst(tmp_path / "central", qdd, central)
    assert matched_central <= 0.5 * matched, (matched_central, matched)
