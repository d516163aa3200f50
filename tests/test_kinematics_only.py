"""Kinematics-only trials (a model and kinematics, no force plates) in the motion database.

A ``trials.csv`` row with an empty ``grf`` is imported as :func:`ddid_jax.io.importer.kinematics_record`
builds it (no measured frame); ``ddid solve`` and ``ddid evaluate`` solve it with contact labels
from the kinematics and say that it is not scored; ``ddid preprocess`` and the prior leave it out.
The real-data tests use the shortest dev trial (OpenSimGait2354 walk1, 121 frames) twice in one
temporary folder: once without its GRF file and once with it; every solve is Ko & Badler (one
compilation for the module).
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil

import h5py
import numpy as np
import pytest

from conftest import DATA
from ddid_jax import cli
from ddid_jax.errors import InputError
from ddid_jax.evaluation import protocols as P
from ddid_jax.evaluation.metrics import METRIC_KEYS
from ddid_jax.io.database import MotionDatabase
from ddid_jax.io.importer import discover_trials, import_trial, kinematics_record

pytestmark = [pytest.mark.xdist_group(name="gait2354")]

SRC = DATA / "OpenSimGait2354_Walk" / "subject01"
KIN = "Kin/s1/walk1"  # the kinematics-only copy
GRF = "OpenSimGait2354_Walk/subject01/walk1"  # the same trial with its plates
HEADER = "trial,category,model,kinematics,grf,external_loads,reference_id,mass_kg,height_m\n"


# ------------------------------------------------------------------------------------------------
# No data needed
# ------------------------------------------------------------------------------------------------
def test_forces_columns_without_grf_are_skipped_with_the_reason(tmp_path):
    (tmp_path / "trials.csv").write_text(
        HEADER + "A/s/t1,walk,m.osim,k.mot,,loads.xml,,70,\nA/s/t2,walk,m.osim,k.mot,,,id.sto,70,\n"
    )
    found, skipped = discover_trials(tmp_path)
    assert found == []
    reasons = dict(skipped)
    assert "'external_loads'" in reasons["A/s/t1"] and "'grf' is empty" in reasons["A/s/t1"]
    assert "'reference_id'" in reasons["A/s/t2"] and "'grf' is empty" in reasons["A/s/t2"]


def test_a_manifest_without_a_grf_column_is_accepted(tmp_path):
    (tmp_path / "trials.csv").write_text("trial,model,kinematics\nA/s/t1,m.osim,k.mot\n")
    found, skipped = discover_trials(tmp_path)
    assert found == [] and "missing file(s)" in dict(skipped)["A/s/t1"]  # the files, not the column


def test_summary_counts_unscored_trials_apart():
    per_trial = {
        "a/s/1": {"category": "walk", **{k: 1.0 for k in METRIC_KEYS}, "scored": True},
        "a/s/2": {"category": "walk", **{k: 3.0 for k in METRIC_KEYS}},  # records written before "scored"
        "a/s/3": {"category": "walk", **{k: None for k in METRIC_KEYS}, "seconds_per_frame": 50.0,
                  "scored": False, "not_scored_reason": "no force plates: kinematics only"},
        "a/s/4": {"category": "run", **{k: None for k in METRIC_KEYS}, "error": "no flight examples"},
    }
    s = P.summarize(per_trial)
    o = s["overall"]
    assert (o["trials"], o["failed"], o["not_scored"]) == (2, 1, 1)
    assert o["grf_err_n_per_kg"] == 2.0 and o["seconds_per_frame"] == 2.0  # the unscored trial is in no mean
    assert s["per_category"]["walk"]["not_scored"] == 1 and s["per_category"]["run"]["not_scored"] == 0
    assert s["not_scored"] == {"a/s/3": "no force plates: kinematics only"}
    assert s["failed"] == {"a/s/4": "no flight examples"}


# ------------------------------------------------------------------------------------------------
# One short real trial, with and without its plates
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    if not SRC.is_dir():
        pytest.skip(f"../shared/data not found at {DATA} (needs OpenSimGait2354_Walk/subject01)")
    root = tmp_path_factory.mktemp("kinonly") / "data"
    (root / "Kin" / "s1").mkdir(parents=True)
    for f in ("subject01_simbody.osim", "subject01_walk1_ik.mot"):
        (root / "Kin" / "s1" / f).symlink_to(SRC / f)
    (root / "trials.csv").write_text(
        HEADER
        + f"{KIN},walk,subject01_simbody.osim,subject01_walk1_ik.mot,,,,72.6,1.803\n"
        + f"{GRF},walk,{SRC / 'subject01_simbody.osim'},{SRC / 'subject01_walk1_ik.mot'},"
        f"{SRC / 'subject01_walk1_grf.mot'},{SRC / 'subject01_walk1_grf.xml'},,72.6,1.803\n"
    )
    return root


@pytest.fixture(scope="module")
def db(folder, tmp_path_factory):
    path = tmp_path_factory.mktemp("kinonly_db") / "x.h5"
    assert cli.main(["import", str(folder), "--db", str(path)]) == 0
    return path


def test_import_stores_kinematics_record(folder, db, capsys):
    found, skipped = discover_trials(folder)
    assert not skipped and {t.name for t in found} == {KIN, GRF}
    kin_files = next(t for t in found if t.name == KIN)
    assert kin_files.grf is None
    with MotionDatabase(db) as d:
        stored, subject = d.trial(KIN), d.subject("Kin/s1")
        with_plates = d.trial(GRF)
    model = subject.body_model()
    expected = kinematics_record(model, kin_files.kinematics, KIN, "walk", model_source=str(kin_files.model))
    assert not stored.has_measured_contact and with_plates.has_measured_contact
    for f in ("time", "q", "qd", "qdd", "chi", "cop_height", "contact", "measured"):
        np.testing.assert_array_equal(getattr(stored, f), getattr(expected, f), err_msg=f)
    assert stored.sources == expected.sources and "grf" not in stored.sources
    assert not stored.chi.any() and not stored.contact.any() and not stored.measured.any()
    assert subject.mass_kg == 72.6 and subject.height_m == 1.803  # from the manifest


def test_import_with_grf_is_unchanged(folder, db):
    """The row with plates gives the record ``ddid import ../shared/data`` gives (same files)."""
    files = next(t for t in discover_trials(DATA)[0] if t.name == GRF)
    with MotionDatabase(db) as d:
        stored = d.trial(GRF)
        model = d.subject(GRF.rsplit("/", 1)[0]).body_model()
    ref, report = import_trial(files, model)
    assert report["force_plates"] and report["plate_assignment"]
    assert stored.measured.any() and stored.contact.any()
    for f in ("time", "q", "qd", "qdd", "chi", "cop_height", "contact", "measured"):
        np.testing.assert_array_equal(getattr(stored, f), getattr(ref, f), err_msg=f)
    for k in ("chi_raw", "contact_raw", "measured_raw"):
        np.testing.assert_array_equal(stored.derived[k], ref.derived[k], err_msg=k)


def test_import_says_kinematics_only(folder, tmp_path, capsys):
    assert cli.main(["import", str(folder), "--db", str(tmp_path / "y.h5")]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if x.startswith(f"imported {KIN}:"))
    assert "no force plates" in line and "not scored" in line
    assert "plates 1_ground_force->l, ground_force->r" in out  # the trial with plates, as before


@pytest.fixture(scope="module")
def evaluated(db, tmp_path_factory):
    """``ddid solve`` of the kinematics-only trial, then ``ddid evaluate`` of both (Ko & Badler)."""
    out = tmp_path_factory.mktemp("kinonly_out")
    solved, js, rep = out / "solve.h5", out / "eval.json", out / "report"
    assert cli.main(["solve", "--db", str(db), "--trial", KIN, "--method", "ko-badler", "--out", str(solved)]) == 0
    assert cli.main([
        "evaluate", "--db", str(db), "--protocol", "leave-trial-out", "--methods", "ko-badler",
        "--json", str(js), "--report", str(rep),
    ]) == 0
    return solved, json.loads(js.read_text()), rep


def test_solve_writes_an_unscored_result(db, evaluated):
    solved, _, _ = evaluated
    with h5py.File(solved, "r") as f:
        assert not f.attrs["scored"] and "no force plates" in f.attrs["not_scored_reason"]
        assert f.attrs["labels"] == "kinematic"
        for k in ("chi_measured", "tau_ground_truth", "scored_mask"):
            assert k not in f
        chi, contact, tau = f["chi"][()], f["contact"][()], f["tau"][()]
        names = f["actuated_names"].asstr()[()]
        assert not f["metrics"].attrs["scored"]
        assert all(math.isnan(f["metrics"].attrs[k]) for k in METRIC_KEYS if k != "seconds_per_frame")
    with P.Evaluation(db, "leave-trial-out") as ev:
        trial, subject = ev.trial(KIN)
        model = ev.model(subject)
        labels = ev.contact_labels(trial, model, None)
    from ddid_jax.contact import labels_from_kinematics

    np.testing.assert_array_equal(labels, np.asarray(labels_from_kinematics(model, trial.q, trial.qd, trial.fps)))
    np.testing.assert_array_equal(contact, labels)  # the kinematics' labels, not the (absent) plates'
    assert labels.any() and np.isfinite(chi).all() and np.isfinite(tau).all()
    assert chi[labels][:, 1].min() > 0 and not chi[~labels][:, 0:3].any()  # only the labelled feet bear load
    assert list(names) == [model.coordinate_names[i] for i in model.actuated_index]


def test_evaluate_records_and_summaries(evaluated):
    _, res, rep = evaluated
    m = res["methods"]["ko-badler"]
    r, g = m["per_trial"][KIN], m["per_trial"][GRF]
    assert r["scored"] is False and r["not_scored_reason"].startswith("no force plates")
    assert "error" not in r and r["labels"] == "kinematic" and r["label_agreement"] is None
    assert all(r[k] is None for k in METRIC_KEYS if k != "seconds_per_frame")
    assert r["seconds_per_frame"] > 0 and r["scored_frames"] == 0
    assert g["scored"] is True and g["labels"] == "ground-truth" and g["grf_err_n_per_kg"] > 0
    o = m["overall"]
    assert (o["trials"], o["failed"], o["not_scored"]) == (1, 0, 1)
    for k in METRIC_KEYS:  # the mean is the scored trial's own value
        assert o[k] == pytest.approx(g[k]), k
    assert m["not_scored"] == {KIN: r["not_scored_reason"]} and m["failed"] == {}
    md = (rep / "report.md").read_text()
    assert f"| {KIN} | ko-badler | not scored: no force plates" in md
    assert (rep / "Kin__s1__walk1.png").is_file()


def test_ground_truth_refuses_a_trial_without_plates(db):
    with MotionDatabase(db) as d:
        trial, model = d.trial(KIN), d.subject("Kin/s1").body_model()
    with pytest.raises(InputError, match="no force plates"):
        P.ground_truth(trial, model)
    assert P.not_scored_reason(trial).startswith("no force plates: imported without GRF")
    assert P.not_scored_reason(dataclasses.replace(trial, measured=np.ones_like(trial.measured))) is None


def test_preprocess_and_prior_leave_it_out(db, tmp_path):
    from ddid_jax.preprocess.pipeline import PreprocessConfig, preprocess_database, stored_summary
    from ddid_jax.prior.database import PriorDatabase

    path = tmp_path / "p.h5"
    shutil.copy(db, path)
    with pytest.raises(InputError, match="no trials with measured contact.*1 trial\\(s\\) without force plates"):
        PriorDatabase.from_database(path, trials=[KIN])
    events: list[str] = []
    out = preprocess_database(path, PreprocessConfig(fit_bsp=False), on_event=events.append)  # no Eq. 4: faster
    assert set(out["trials"]) == {GRF} and set(out["skipped"]) == {KIN}
    assert any(e.startswith(f"{KIN}: skipped: no force plates") for e in events)
    assert out["subjects"]["Kin/s1"]["skipped"].startswith("no trial with force plates")
    summary = stored_summary(path)
    assert summary is not None and set(summary["skipped"]) == {KIN} and set(summary["trials"]) == {GRF}
    with MotionDatabase(path) as d:
        assert "chi_reconciled" not in d.trial(KIN).derived and "chi_reconciled" in d.trial(GRF).derived
    prior = PriorDatabase.from_database(path)
    assert [r.name for r in prior.trials] == [GRF]
    assert [name for name, _ in prior.skipped] == [KIN] and "no force plates" in prior.skipped[0][1]
