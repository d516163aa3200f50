"""HDF5 motion database: round trips, plain-h5py layout, atomic writes, validation."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import h5py
import numpy as np
import pytest

from ddid_jax.errors import InputError
from ddid_jax.io import database as dbm
from ddid_jax.io.database import MotionDatabase, update_database, write_database
from ddid_jax.io.records import CHI_FIELDS, FEET, ReferenceID, SubjectRecord, TrialRecord
from ddid_jax.io.validation import validate_trial

COORDS = ("pelvis_tx", "pelvis_ty", "hip_flexion_r", "knee_angle_r", "ankle_angle_r")


def make_subject(key: str = "DS/s01", **kw: object) -> SubjectRecord:
    fields: dict[str, object] = dict(
        key=key,
        mass_kg=72.6,
        height_m=1.803,
        model_mjcf='<mujoco model="s01"><worldbody/></mujoco>',
        model_source="models/s01.osim",
        coordinate_names=COORDS + ("lumbar_bending",),
        attrs={"sex": "m", "age_years": 31, "leg_length_m": 0.92, "scaled": True},
    )
    fields.update(kw)
    return SubjectRecord(**fields)  # type: ignore[arg-type]


def make_trial(
    name: str = "DS/s01/walk1", n: int = 120, fps: float = 100.0, seed: int = 0, **kw: object
) -> TrialRecord:
    rng = np.random.default_rng(seed)
    c = len(COORDS)
    time = 0.4 + np.arange(n) / fps
    contact = rng.random((n, 2)) > 0.3
    measured = contact.copy()
    measured[:5] = False
    fields: dict[str, object] = dict(
        name=name,
        subject=name.rsplit("/", 1)[0],
        category="walk",
        time=time,
        fps=fps,
        coordinate_names=COORDS,
        q=rng.normal(size=(n, c)),
        qd=rng.normal(size=(n, c)),
        qdd=rng.normal(size=(n, c)),
        chi=rng.normal(size=(n, 2, 6)) * contact[:, :, None],
        cop_height=np.array([-0.0075, 0.006]),
        contact=contact,
        measured=measured,
        sources={"kinematics": "DS/s01/walk1_ik.mot", "grf": "DS/s01/walk1_grf.mot"},
        reference_id=ReferenceID(
            time=time[::2].copy(),
            names=("hip_flexion_r_moment", "knee_angle_r_moment"),
            values=rng.normal(size=(len(time[::2]), 2)),
        ),
        derived={"tau": rng.normal(size=(n, c)), "flags": np.arange(n) % 3 == 0},
        attrs={"speed_m_s": 1.1, "treadmill": True, "note": "trial with ünïcode"},
    )
    fields.update(kw)
    return TrialRecord(**fields)  # type: ignore[arg-type]


def assert_trials_equal(a: TrialRecord, b: TrialRecord) -> None:
    for f in dataclasses.fields(TrialRecord):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "reference_id":
            assert (x is None) == (y is None)
            if x is not None:
                np.testing.assert_array_equal(x.time, y.time)
                assert x.names == y.names
                np.testing.assert_array_equal(x.values, y.values)
        elif f.name == "derived":
            assert sorted(x) == sorted(y)
            for k in x:
                np.testing.assert_array_equal(x[k], y[k])
                assert np.asarray(x[k]).dtype == y[k].dtype
        elif isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y)
            assert x.dtype == y.dtype, f.name
        else:
            assert x == y, f.name


@pytest.fixture()
def db_path(tmp_path: Path) -> Path:
    path = tmp_path / "db.h5"
    write_database(
        path,
        [make_subject(), make_subject("DS/s02", height_m=None, attrs={})],
        [
            make_trial(),
            make_trial("DS/s01/run1", n=90, fps=59.9, seed=1, category="run"),
            make_trial("DS/s02/walk1", n=3000, seed=2, reference_id=None, derived={}, attrs={}),
        ],
    )
    return path


def test_round_trip(db_path: Path) -> None:
    with MotionDatabase(db_path) as db:
        assert db.trial_names() == ["DS/s01/run1", "DS/s01/walk1", "DS/s02/walk1"]
        assert db.subject_keys() == ["DS/s01", "DS/s02"]
        assert db.categories() == ["run", "walk"]
        assert_trials_equal(db.trial("DS/s01/walk1"), validate_trial(make_trial()))
        big = db.trial("DS/s02/walk1")
        assert big.reference_id is None and big.derived == {} and big.attrs == {}
        assert big.n_frames == 3000
        s = db.subject("DS/s01")
        want = make_subject()
        for f in dataclasses.fields(SubjectRecord):
            assert getattr(s, f.name) == getattr(want, f.name), f.name
        assert type(s.attrs["age_years"]) is int and type(s.attrs["scaled"]) is bool
        assert db.subject("DS/s02").height_m is None
        assert [t.name for t in db.trials(category="walk")] == ["DS/s01/walk1", "DS/s02/walk1"]
        assert [t.name for t in db.trials(subject="DS/s01")] == ["DS/s01/run1", "DS/s01/walk1"]
        assert [t.name for t in db.trials("walk", "DS/s01")] == ["DS/s01/walk1"]


def test_plain_h5py_layout(db_path: Path) -> None:
    with h5py.File(db_path, "r") as f:
        assert f.attrs["format"] == "ddid_jax.motiondb"
        assert f.attrs["version"] == 1
        assert list(f.attrs["chi_fields"]) == list(CHI_FIELDS)
        assert list(f.attrs["feet"]) == list(FEET) == ["r", "l"]
        assert "+Y up" in f.attrs["ground_frame"]
        s = f["subjects/DS/s01"]
        assert s.attrs["mass_kg"] == 72.6 and s.attrs["model_source"] == "models/s01.osim"
        assert np.isnan(f["subjects/DS/s02"].attrs["height_m"])
        assert s["model_mjcf"].asstr()[()].startswith("<mujoco")
        assert h5py.check_string_dtype(s["model_mjcf"].dtype).encoding == "utf-8"
        g = f["trials/DS/s01/walk1"]
        assert g.attrs["category"] == "walk" and g.attrs["fps"] == 100.0
        assert g.attrs["subject"] == "DS/s01"
        assert '"kinematics"' in g.attrs["sources"]
        assert g.attrs["note"] == "trial with ünïcode"
        assert tuple(g["coordinate_names"].asstr()[()]) == COORDS
        assert g["q"].shape == (120, len(COORDS)) and g["q"].dtype == np.float64
        assert g["chi"].shape == (120, 2, 6)
        assert g["contact"].dtype == np.bool_ and g["measured"].shape == (120, 2)
        assert g["cop_height"][()].tolist() == [-0.0075, 0.006]
        assert list(g["reference_id"]) == ["names", "time", "values"]
        assert set(g["derived"]) == {"tau", "flags"}
        big = f["trials/DS/s02/walk1"]
        assert big["q"].compression == "gzip"  # 3000 x 5 x 8 bytes
        assert g["cop_height"].compression is None


def test_summary_lines(db_path: Path) -> None:
    with MotionDatabase(db_path) as db:
        assert db.summary_lines() == [
            "DS/s01/run1 run 90 59.9",
            "DS/s01/walk1 walk 120 100",
            "DS/s02/walk1 walk 3000 100",
        ]


def test_atomic_write_failure_leaves_original(
    db_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    before = db_path.read_bytes()
    real_write_trial = dbm._write_trial
    calls = []

    def failing(f: h5py.File, t: TrialRecord) -> None:
        calls.append(t.name)
        real_write_trial(f, t)
        if len(calls) == 2:
            raise RuntimeError("disk on fire")

    monkeypatch.setattr(dbm, "_write_trial", failing)
    with pytest.raises(RuntimeError, match="disk on fire"):
        write_database(
            db_path, [make_subject()], [make_trial(), make_trial("DS/s01/b")], overwrite=True
        )
    assert db_path.read_bytes() == before
    assert sorted(os.listdir(db_path.parent)) == ["db.h5"]

    calls.clear()
    with pytest.raises(RuntimeError, match="disk on fire"):
        update_database(db_path, trials=[make_trial("DS/s01/c"), make_trial("DS/s01/d")])
    assert db_path.read_bytes() == before
    assert sorted(os.listdir(db_path.parent)) == ["db.h5"]

    # A new file that fails mid-write does not appear at all.
    calls.clear()
    new = db_path.parent / "new.h5"
    with pytest.raises(RuntimeError):
        write_database(new, [make_subject()], [make_trial(), make_trial("DS/s01/b")])
    assert sorted(os.listdir(db_path.parent)) == ["db.h5"]


def test_write_refuses_existing_and_bad_paths(db_path: Path, tmp_path: Path) -> None:
    with pytest.raises(InputError, match="already exists"):
        write_database(db_path, [], [])
    write_database(db_path, [make_subject()], [], overwrite=True)
    with MotionDatabase(db_path) as db:
        assert db.trial_names() == [] and db.summary_lines() == []
    with pytest.raises(InputError, match="does not exist"):
        write_database(tmp_path / "nope" / "db.h5", [], [])


def test_open_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file"):
        MotionDatabase(tmp_path / "missing.h5")
    text = tmp_path / "text.h5"
    text.write_text("hello")
    with pytest.raises(InputError, match="is not a ddid_jax motion database"):
        MotionDatabase(text)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = 1
    with pytest.raises(InputError, match="is not a ddid_jax motion database") as e:
        MotionDatabase(other)
    assert e.value.path == str(other)


def test_unknown_names_list_available(db_path: Path) -> None:
    with MotionDatabase(db_path) as db:
        with pytest.raises(InputError, match="available: DS/s01/run1, DS/s01/walk1"):
            db.trial("DS/s01/walk9")
        with pytest.raises(InputError, match="available: DS/s01, DS/s02"):
            db.subject("DS/s03")
        with pytest.raises(InputError, match="available: run, walk"):
            db.trials(category="jump")


BAD_TRIALS = [
    (dict(q=np.zeros((120, 4))), "field 'q' has shape"),
    (dict(chi=np.zeros((120, 6))), "field 'chi' has shape"),
    (dict(contact=np.zeros((120, 2))), "field 'contact' must be a bool array"),
    (dict(measured=np.ones((119, 2), bool)), "field 'measured' has shape"),
    (dict(cop_height=np.zeros(3)), "field 'cop_height' has shape"),
    (dict(qdd=np.full((120, 5), np.nan)), "field 'qdd' is not finite at index \\(0, 0\\)"),
    (dict(time=np.r_[0.0, 0.01, 0.01, 0.03]), "field 'time' is not strictly increasing"),
    (dict(fps=60.0), "field 'fps' is 60 Hz but the time column has 100 Hz"),
    (dict(coordinate_names=COORDS[:4] + ("pelvis_tx",)), "duplicate names: pelvis_tx"),
    (dict(subject="DS/s02"), "field 'subject'"),
    (dict(name="DS/walk1", subject="DS"), "field 'name'"),
    (dict(category="over ground"), "field 'category'"),
    (dict(attrs={"fps": 3.0}), "clashes with a fixed attribute"),
    (
        dict(reference_id=ReferenceID(np.arange(3.0), ("a", "b"), np.zeros((3, 3)))),
        "field 'reference_id.values' has shape",
    ),
    (dict(derived={"a/b": np.zeros(3)}), "field 'derived'"),
]


@pytest.mark.parametrize(("change", "message"), BAD_TRIALS)
def test_validation_errors(tmp_path: Path, change: dict, message: str) -> None:
    path = tmp_path / "db.h5"
    with pytest.raises(InputError, match=message) as e:
        write_database(path, [make_subject()], [dataclasses.replace(make_trial(), **change)])
    assert "trial 'DS/s01/walk1'" in str(e.value) or "trial 'DS/walk1'" in str(e.value)
    assert str(path) in str(e.value)
    assert not path.exists() and os.listdir(tmp_path) == []


def test_validation_errors_across_records(tmp_path: Path) -> None:
    path = tmp_path / "db.h5"
    with pytest.raises(InputError, match="trial 'DS/s01/walk1' is given twice"):
        write_database(path, [make_subject()], [make_trial(), make_trial()])
    with pytest.raises(InputError, match="subject 'DS/s01' is not among"):
        write_database(path, [], [make_trial()])
    with pytest.raises(InputError, match="subject 'DS/s01': field 'mass_kg'"):
        write_database(path, [make_subject(mass_kg=-1.0)], [])
    with pytest.raises(InputError, match="subject 'DS/s01': field 'coordinate_names'"):
        write_database(path, [make_subject(coordinate_names=("a", "a"))], [])
    assert os.listdir(tmp_path) == []


def test_update_replaces_and_adds(db_path: Path) -> None:
    new = make_trial(n=50, seed=7, category="walkfast", derived={}, reference_id=None)
    extra = make_trial("DS/s03/hop", n=30, seed=8, category="hop")
    tau = np.linspace(0.0, 1.0, 90 * 5).reshape(90, 5)
    update_database(
        db_path,
        subjects=[make_subject("DS/s03")],
        trials=[new, extra],
        derived={"DS/s01/run1": {"tau": tau, "chi_reconciled": np.full((90, 2, 6), np.nan)},
                 "DS/s03/hop": {"tau": np.ones((30, 5))}},
        subject_attrs={"DS/s01": {"segment_mass_femur_r_kg": 9.1, "sex": "f"}},
    )
    with MotionDatabase(db_path) as db:
        assert db.trial_names() == ["DS/s01/run1", "DS/s01/walk1", "DS/s02/walk1", "DS/s03/hop"]
        assert_trials_equal(db.trial("DS/s01/walk1"), validate_trial(new))
        run = db.trial("DS/s01/run1")
        np.testing.assert_array_equal(run.derived["tau"], tau)  # replaced
        assert np.isnan(run.derived["chi_reconciled"]).all()
        assert "flags" in run.derived  # untouched derived arrays are kept
        # untouched trials are copied bit for bit
        assert_trials_equal(
            run, validate_trial(make_trial("DS/s01/run1", n=90, fps=59.9, seed=1, category="run",
                                           derived=run.derived))
        )
        assert db.trial("DS/s03/hop").derived["tau"].shape == (30, 5)
        s = db.subject("DS/s01")
        assert s.attrs["segment_mass_femur_r_kg"] == 9.1 and s.attrs["sex"] == "f"
        assert s.attrs["age_years"] == 31
        assert "DS/s02/walk1 walk 3000 100" in db.summary_lines()


def test_update_errors(db_path: Path) -> None:
    before = db_path.read_bytes()
    with pytest.raises(InputError, match="already holds DS/s01/walk1"):
        update_database(db_path, trials=[make_trial()], replace=False)
    with pytest.raises(InputError, match="derived arrays tau exist"):
        update_database(db_path, derived={"DS/s01/walk1": {"tau": np.zeros(3)}}, replace=False)
    with pytest.raises(InputError, match="unknown trial 'DS/s01/nope'"):
        update_database(db_path, derived={"DS/s01/nope": {"tau": np.zeros(3)}})
    with pytest.raises(InputError, match="unknown subject 'DS/s09'"):
        update_database(db_path, subject_attrs={"DS/s09": {"a": 1.0}})
    with pytest.raises(InputError, match="subject 'DS/s09' is neither"):
        update_database(db_path, trials=[make_trial("DS/s09/t")])
    with pytest.raises(InputError, match="no such file"):
        update_database(db_path.parent / "missing.h5", trials=[make_trial()])
    assert db_path.read_bytes() == before
    assert os.listdir(db_path.parent) == ["db.h5"]


def test_update_does_not_grow_file(db_path: Path) -> None:
    big = make_trial("DS/s02/walk1", n=3000, seed=2, reference_id=None, derived={}, attrs={})
    sizes = []
    for _ in range(3):
        update_database(db_path, trials=[big])
        sizes.append(db_path.stat().st_size)
    assert sizes[0] == sizes[1] == sizes[2]
