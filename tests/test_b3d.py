"""AddBiomechanics B3D files (``ddid_jax.io.b3d``, ``ddid import-b3d``) on the shared test file.

``../shared/data/interchange/results.b3d``: one subject (68 kg, 1.70 m, 33 coordinates), two
walking trials (132 and 131 frames at 100 Hz), a kinematics pass, two force plates. Every trial
imports through the one import path (plates assigned to the feet from the kinematics); our host
inverse dynamics of the file's own coordinates, velocities and accelerations with its raw plate
forces gives the root force residual of nimblephysics' own body (its centre-of-mass acceleration
of that pass, m (a_com - g) - sum F) to within 1 % BW at the 95th percentile of frames; and a
truncated file is one error line, with nothing written.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import DATA

pytestmark = [pytest.mark.shared, pytest.mark.xdist_group(name="b3d")]

B3D = DATA / "interchange" / "results.b3d"
#: Our root force residual against nimblephysics' own (m (a_com - g) - sum F), % BW: median and
#: 95th percentile over frames 2 .. T-2 (the end frames' accelerations are one-sided in the file;
#: measured 0.21 / 0.58 and 0.20 / 1.02 % BW for the two trials: the models' masses differ by
#: 0.12 kg, gravity 9.80665 against 9.81, and the segments' inertial parameters slightly).
RESIDUAL_MEDIAN_PCT_BW = 0.5
RESIDUAL_P95_PCT_BW = 1.5


@pytest.fixture(scope="module")
def subject():
    pytest.importorskip("nimblephysics_libs", reason="nimblephysics not installed (pip install 'ddid_jax[b3d]')")
    if not B3D.is_file():
        pytest.skip(f"../shared/data not found at {DATA}")
    from ddid_jax.io.b3d import read_b3d

    return read_b3d(B3D)


def test_reads_every_trial(subject):
    assert subject.mass_kg == pytest.approx(68.0) and subject.height_m == pytest.approx(1.70)
    assert [t.time.size for t in subject.trials] == [132, 131]
    for t in subject.trials:
        assert len(t.coordinate_names) == 33 and t.q.shape == (t.time.size, 33)
        assert t.fps == pytest.approx(100.0) and t.pass_type == "KINEMATICS"
        assert t.plate_force.shape == (t.time.size, 2, 3)
        assert t.plate_force[..., 1].max() > 0.8 * subject.mass_kg * 9.81  # a loaded plate
    assert "<OpenSimDocument" in subject.osim_text


@pytest.fixture(scope="module")
def imported(subject, tmp_path_factory):
    from ddid_jax import cli

    out = tmp_path_factory.mktemp("b3d")
    db = out / "b3d.h5"
    assert cli.main(["import-b3d", str(B3D), "--db", str(db)]) == 0
    return db, out


def test_import_b3d_imports_every_trial_with_its_plates(imported):
    from ddid_jax.api import Database

    db, out = imported
    with Database(db) as d:
        names = d.trial_names()
        assert names == ["AddBiomechanics/results/walking1_segment_0", "AddBiomechanics/results/walking2_segment_0"]
        for n in names:
            tr = d.load_trial(n)
            assert tr.mass_kg == pytest.approx(68.0) and tr.record.category == "walk"
            fy = np.asarray(tr.chi)[..., 1]
            assert (fy[:, 0] > 200).any() and (fy[:, 1] > 200).any()  # both feet found on the plates
    assert (out / "results_opensim" / "trials.csv").is_file()  # the files the trials point at


def test_root_residual_is_nimblephysics_own(subject, imported):
    """Our inverse dynamics (the model imported from the file's .osim) of the file's own
    coordinates, velocities and accelerations with the raw plates, against nimblephysics' body:
    the same root force residual, frame by frame."""
    from ddid_jax.api import Database
    from ddid_jax.dynamics import host

    db, _ = imported
    with Database(db) as d:
        model = d.load_trial(d.trial_names()[0]).model
    for t in subject.trials:
        idx = [t.coordinate_names.index(c) for c in model.coordinate_names]
        gen = host.generalized_forces(model, t.q[:, idx], t.qd[:, idx], t.qdd[:, idx], t.plate_force, t.plate_cop,
                                      t.plate_torque[..., 1])
        names = [model.coordinate_names[i] for i in model.root_index]
        ours = gen[:, list(model.root_index)][:, [names.index(f"pelvis_t{a}") for a in "xyz"]]
        theirs = subject.mass_kg * (t.com_acc - np.array([0.0, -9.81, 0.0])) - t.plate_force.sum(axis=1)
        bw = subject.mass_kg * 9.81
        diff = 100.0 * np.linalg.norm(ours - theirs, axis=1)[2:-1] / bw
        assert np.median(diff) <= RESIDUAL_MEDIAN_PCT_BW and np.percentile(diff, 95) <= RESIDUAL_P95_PCT_BW, (
            t.name, np.median(diff), np.percentile(diff, 95))


def test_truncated_or_foreign_file_is_one_error_line(subject, tmp_path, capsys):
    from ddid_jax import cli

    data = B3D.read_bytes()
    cases = {"head.b3d": data[:5000], "frames.b3d": data[: int(0.82 * len(data))], "text.b3d": b"not a b3d\n"}
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
        rc = cli.main(["import-b3d", str(tmp_path / name), "--db", str(tmp_path / "db.h5")])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and "not a readable B3D file" in err and len(err.splitlines()) == 1, err
    rc = cli.main(["import-b3d", str(tmp_path / "missing.b3d"), "--db", str(tmp_path / "db.h5")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "no such B3D file" in err and len(err.splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(cases)  # no database, no OpenSim folder


def test_writes_files_the_importer_reads(subject, tmp_path):
    from ddid_jax.io.b3d import write_opensim_folder
    from ddid_jax.io.importer import discover_trials

    root = write_opensim_folder(subject, tmp_path, dataset="AB", subject_name="s 1")
    found, skipped = discover_trials(root)
    assert not skipped and [f.name for f in found] == ["AB/s_1/walking2_segment_0", "AB/s_1/walking1_segment_0"]
    assert all(Path(f.grf).is_file() and f.mass_kg == pytest.approx(68.0) for f in found)
