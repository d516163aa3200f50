"""Evaluation protocols, the method registry, ``ddid evaluate`` / ``ddid solve`` (Ko & Badler only),
and ``ddid export`` of a solve (OpenSim 4.6's InverseDynamicsTool on the files, where installed).

The data-driven solves are too slow for the test suite (about a minute per trial with its
compilation); they run in ``ddid evaluate`` and ``experiments/bench_solve.py``. Here one short
real trial (OpenSimGait2354 walk1, 121 frames) is imported without preprocessing, so the
ground-truth torques take the measured-contact inverse-dynamics path; a second trial is the same
record under another name (same length and model: one Ko & Badler compilation for the module).
"""

from __future__ import annotations

import dataclasses
import json
import math

import h5py
import numpy as np
import pytest

from conftest import DATA, opensim_inverse_dynamics, opensim_worst_torque, table_columns
from ddid_jax import cli
from ddid_jax.errors import InputError
from ddid_jax.evaluation import protocols as P
from ddid_jax.evaluation.metrics import METRIC_KEYS

TRIAL = "OpenSimGait2354_Walk/subject01/walk1"
COPY = "OpenSimGait2354_Walk/subject01/walk1b"
#: Ko & Badler reproduces the required root wrench exactly in every contact frame (walk1 has no
#: flight), so its root residual is round-off (measured ~2e-15 % BW).
ROOT_RESIDUAL_TOL_PCT_BW = 1e-6
#: OpenSim's ID tool on ``ddid export`` of a solve against its torques.sto, fraction of each
#: coordinate's peak (issue 15's bar; measured 7e-6 for Ko & Badler, 5e-4 for spacetime).
EXPORT_TORQUE_TOL = 0.01

pytestmark = [pytest.mark.xdist_group(name="gait2354")]


# ------------------------------------------------------------------------------------------------
# No data needed
# ------------------------------------------------------------------------------------------------
def test_unknown_method_lists_the_known_ones(tmp_path):
    with pytest.raises(InputError) as err:
        P.evaluate(tmp_path / "missing.h5", "leave-trial-out", ["ddid", "spacetimee"])
    msg = str(err.value)
    assert "spacetimee" in msg and "\n" not in msg
    for m in P.METHODS:
        assert m in msg
    assert P.check_methods("ddid, ko-badler,ddid") == ("ddid", "ko-badler")
    with pytest.raises(InputError, match="known methods"):
        P.check_methods("")


def test_protocol_and_labels_are_checked(tmp_path):
    with pytest.raises(InputError, match="leave-subject-out"):
        P.Evaluation(tmp_path / "missing.h5", "leave-nothing-out")
    with pytest.raises(InputError, match="kinematic"):
        P.Evaluation(tmp_path / "missing.h5", "leave-trial-out", labels="plates")
    with pytest.raises(InputError, match="--test-db"):
        P.Evaluation(tmp_path / "missing.h5", "leave-trial-out", test_db=tmp_path / "t.h5")
    with pytest.raises(InputError, match="--test-db"):
        P.Evaluation(tmp_path / "missing.h5", "test-db")


def test_summary_means_and_strict_json(tmp_path):
    per_trial = {
        "a/s/1": {"category": "walk", **{k: 1.0 for k in METRIC_KEYS}, "cop_err_cm": math.nan},
        "a/s/2": {"category": "run", **{k: 3.0 for k in METRIC_KEYS}},
        "a/s/3": {"category": "jump", **{k: None for k in METRIC_KEYS}, "error": "no flight examples"},
    }
    s = P.summarize(per_trial)
    assert s["overall"]["grf_err_n_per_kg"] == 2.0 and s["overall"]["trials"] == 2 and s["overall"]["failed"] == 1
    assert s["overall"]["cop_err_cm"] == 3.0  # an undefined metric leaves that trial out
    assert s["walk+run"]["grf_err_n_per_kg"] == 2.0
    assert s["per_category"]["walk"]["grf_err_n_per_kg"] == 1.0
    assert s["per_category"]["jump"]["trials"] == 0 and s["per_category"]["jump"]["grf_err_n_per_kg"] is None
    assert s["failed"] == {"a/s/3": "no flight examples"}
    out = tmp_path / "x.json"
    P.write_json_atomic(out, {"per_trial": per_trial, "v": np.float64(np.inf)})
    back = json.loads(out.read_text())  # strict JSON: NaN / inf became null
    assert back["per_trial"]["a/s/1"]["cop_err_cm"] is None and back["v"] is None
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]  # no temporary file left


def test_methods_are_compared_on_the_trials_all_of_them_solved():
    def rec(cat, v, **kw):
        return {"category": cat, **{k: v for k in METRIC_KEYS}, **kw}

    methods = {
        "a": {"per_trial": {"d/s/1": rec("walk", 1.0), "d/s/2": rec("walk", 5.0), "d/s/3": rec("walk", 2.0)}},
        "b": {"per_trial": {"d/s/1": rec("walk", 3.0), "d/s/2": rec("walk", None, error="diverged"),
                            "d/s/3": rec("walk", 4.0)}},
    }
    common = P.summarize_methods(methods)
    assert common == ["d/s/1", "d/s/3"]
    a, b = methods["a"], methods["b"]
    assert a["overall"]["grf_err_n_per_kg"] == 1.5 and a["overall"]["trials"] == 2  # d/s/2 left out for a too
    assert a["left_out_of_means"] == ["d/s/2"] and b["left_out_of_means"] == []
    assert b["overall"]["grf_err_n_per_kg"] == 3.5 and b["overall"]["failed"] == 1 and b["failed"] == {"d/s/2": "diverged"}
    assert P.summarize(a["per_trial"])["overall"]["grf_err_n_per_kg"] == 8.0 / 3  # alone: every trial it solved


# ------------------------------------------------------------------------------------------------
# One short real trial
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def walk_db(tmp_path_factory):
    if not (DATA / "OpenSimGait2354_Walk").is_dir():
        pytest.skip(f"../shared/data not found at {DATA}")
    from ddid_jax.io.database import write_database
    from ddid_jax.io.importer import discover_trials, import_trials

    found, _ = discover_trials(DATA)
    subjects, records, failed = import_trials([t for t in found if t.name == TRIAL])
    assert not failed and len(records) == 1
    records.append(dataclasses.replace(records[0], name=COPY))
    db = tmp_path_factory.mktemp("eval") / "walk.h5"
    write_database(db, subjects, records)
    return db


@pytest.fixture(scope="module")
def evaluated(walk_db, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval_out")
    js, rep = out / "eval.json", out / "report"
    rc = cli.main([
        "evaluate", "--db", str(walk_db), "--protocol", "leave-trial-out", "--methods", "ko-badler",
        "--trials", TRIAL, "--json", str(js), "--report", str(rep),
    ])
    assert rc == 0
    return json.loads(js.read_text()), rep


def test_evaluate_json_shape(evaluated):
    result, _ = evaluated
    assert result["protocol"] == "leave-trial-out" and result["complete"] is True
    assert result["trials"] == [TRIAL]
    m = result["methods"]["ko-badler"]
    assert set(METRIC_KEYS) <= set(m["overall"])
    rec = m["per_trial"][TRIAL]
    assert rec["category"] == "walk" and "error" not in rec
    for k in METRIC_KEYS:
        assert isinstance(rec[k], float) and math.isfinite(rec[k]), k
        assert m["overall"][k] == pytest.approx(rec[k])
    assert m["walk+run"]["trials"] == 1 and m["per_category"]["walk"]["trials"] == 1
    # not preprocessed: ground-truth torques by inverse dynamics with the measured contact
    assert rec["tau_ground_truth"] == "measured-contact inverse dynamics"
    assert rec["root_residual_pct_bw"] < ROOT_RESIDUAL_TOL_PCT_BW
    assert 0.0 < rec["grf_err_n_per_kg"] < 3.0 and 0.0 < rec["tau_hka_rmse_n_m_per_kg"] < 2.0
    assert rec["compile_s"] >= 0.0 and rec["solve_s"] > 0.0
    assert rec["seconds_per_frame"] == pytest.approx(rec["solve_s"] / rec["frames"])


def test_report_folder(evaluated):
    _, rep = evaluated
    text = (rep / "report.md").read_text()
    assert "| ko-badler |" in text and TRIAL in text
    png = rep / "OpenSimGait2354_Walk__subject01__walk1.png"
    assert png.is_file() and png.stat().st_size > 10_000
    assert f"]({png.name})" in text


def test_failing_method_is_recorded_and_partial_json_kept(walk_db, tmp_path, monkeypatch, evaluated):
    def broken(x):
        raise InputError("contact primitive 'flight' has 0 examples in the database")

    monkeypatch.setitem(P.METHODS, "broken", P.Method("broken", False, broken, "always fails"))
    js = tmp_path / "partial.json"

    def stop_after_first(e):
        if e.kind == "trial":
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        P.evaluate(walk_db, "leave-trial-out", "ko-badler,broken", json_path=js, on_event=stop_after_first)
    result = json.loads(js.read_text())
    assert result["complete"] is False and sorted(result["trials"]) == sorted([TRIAL, COPY])
    first = result["trials"][0]
    assert list(result["methods"]["ko-badler"]["per_trial"]) == [first]
    bad = result["methods"]["broken"]["per_trial"][first]
    assert "0 examples" in bad["error"] and bad["grf_err_n_per_kg"] is None
    assert result["methods"]["broken"]["overall"]["failed"] == 1
    good = result["methods"]["ko-badler"]["per_trial"][first]
    assert good["grf_err_n_per_kg"] == pytest.approx(evaluated[0]["methods"]["ko-badler"]["per_trial"][TRIAL]["grf_err_n_per_kg"])


def test_solve_writes_hdf5(walk_db, tmp_path, evaluated):
    out = tmp_path / "res.h5"
    assert cli.main(["solve", "--db", str(walk_db), "--trial", TRIAL, "--method", "ko-badler", "--out", str(out)]) == 0
    rec = evaluated[0]["methods"]["ko-badler"]["per_trial"][TRIAL]
    with h5py.File(out, "r") as f:
        assert f.attrs["method"] == "ko-badler" and f.attrs["trial"] == TRIAL and f.attrs["exclude"] == "trial"
        T = rec["frames"]
        assert f["chi"].shape == (T, 2, 6) and f["contact"].shape == (T, 2) and f["root_residual"].shape == (T, 6)
        assert f["tau"].shape == (T, len(f["actuated_names"]))
        assert f["metrics"].attrs["grf_err_n_per_kg"] == pytest.approx(rec["grf_err_n_per_kg"])
        assert f["metrics/tau_rmse_per_joint"].attrs["knee_angle_r"] == pytest.approx(rec["tau_rmse_per_joint"]["knee_angle_r"])
    assert [p.name for p in tmp_path.iterdir()] == ["res.h5"]


def test_solve_spacetime_writes_its_optimised_motion(walk_db, tmp_path):
    out = tmp_path / "st.h5"
    assert cli.main(["solve", "--db", str(walk_db), "--trial", TRIAL, "--method", "spacetime", "--out", str(out)]) == 0
    with h5py.File(out, "r") as f:
        assert f.attrs["method"] == "spacetime"
        T = f["chi"].shape[0]
        assert f["q_optimised"].shape == f["qd_optimised"].shape == f["qdd_optimised"].shape == (T, 23)
        m = f["metrics"].attrs
        # physics holds on its own motion; the motion changes by under 2 degrees
        assert m["own_root_residual_pct_bw"] < 0.05 and m["deviation_max_deg"] < 2.0
        assert m["friction_violation_frac"] == 0.0 and 0.0 < m["grf_err_n_per_kg"] < 1.0
    # its export is of the optimised motion, which OpenSim's inverse dynamics reproduces
    worst, name, _, _ = _opensim_round_trip(out, tmp_path / "osim", tmp_path)
    assert worst <= EXPORT_TORQUE_TOL, (worst, name)


def test_cli_errors_are_one_line(walk_db, tmp_path, capsys):
    rc = cli.main(["evaluate", "--db", str(walk_db), "--protocol", "leave-trial-out", "--methods", "ddid,nope",
                   "--json", str(tmp_path / "x.json")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("ddid: error:") and "nope" in err and len(err.splitlines()) == 1
    rc = cli.main(["solve", "--db", str(walk_db), "--trial", "A/b/none", "--method", "ko-badler", "--out", str(tmp_path / "r.h5")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "A/b/none" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "r.h5").exists() and not (tmp_path / "x.json").exists()


def _opensim_round_trip(result, folder, tmp_path) -> tuple[float, str, dict, dict]:
    opensim = pytest.importorskip("opensim", reason="opensim python package not installed")
    opensim.Logger.removeFileSink()
    opensim.Logger.setLevelString("error")
    assert cli.main(["export", "--result", str(result), "--opensim", str(folder)]) == 0
    from ddid_jax.io.opensim_export import OPENSIM_FILES

    paths = {k: folder / v for k, v in OPENSIM_FILES.items()}
    assert all(p.is_file() for p in paths.values())
    with h5py.File(result, "r") as f:
        time = np.asarray(f["time"])
    ours, theirs = table_columns(paths["torques"]), opensim_inverse_dynamics(opensim, paths, time, tmp_path / "id")
    worst, name = opensim_worst_torque(ours, theirs)
    return worst, name, ours, theirs


@pytest.fixture(scope="module")
def solved(walk_db, tmp_path_factory):
    """A ``ddid solve`` result file of the trial (Ko & Badler)."""
    out = tmp_path_factory.mktemp("solved") / "res.h5"
    assert cli.main(["solve", "--db", str(walk_db), "--trial", TRIAL, "--method", "ko-badler", "--out", str(out)]) == 0
    return out


def test_export_of_a_solve_round_trips_through_opensim(walk_db, solved, tmp_path):
    """``ddid export`` of a ``ddid solve`` result: the result file carries the trial's motion and
    body (nothing else is read), and OpenSim's own InverseDynamicsTool on the five files
    reproduces the torques within 1 % of each coordinate's peak, and the root rows."""
    from ddid_jax.api import Database
    from ddid_jax.io.results import read_result

    out = solved
    stored = read_result(out)
    with Database(walk_db) as d:
        trial = d.load_trial(TRIAL)
    np.testing.assert_array_equal(stored.q, trial.q)
    np.testing.assert_array_equal(stored.qdd, trial.qdd)
    np.testing.assert_array_equal(np.asarray(stored.model.mjx_model.body_mass), np.asarray(trial.model.mjx_model.body_mass))
    assert stored.kind == "ddid_jax.solve" and stored.estimate.coordinate_names == tuple(
        trial.model.coordinate_names[i] for i in trial.model.actuated_index)
    worst, name, ours, theirs = _opensim_round_trip(out, tmp_path / "osim", tmp_path)
    assert worst <= EXPORT_TORQUE_TOL, (worst, name)
    root = [f"pelvis_t{a}_force" for a in "xyz"]
    bw = trial.model.body_weight
    np.testing.assert_allclose(np.linalg.norm([theirs[c][2:-2] for c in root], axis=0) / bw,
                               np.linalg.norm([ours[c][2:-2] for c in root], axis=0) / bw, rtol=0, atol=2e-3)


def test_export_errors_are_one_line(walk_db, tmp_path, capsys):
    """A missing file, a file that is not HDF5, an HDF5 file of another kind and a result of an
    earlier version (no body stored) each give one error line, and nothing is written."""
    not_h5 = tmp_path / "not.h5"
    not_h5.write_text("hello")
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.attrs["format"] = "something.else"
    old = tmp_path / "old.h5"
    with h5py.File(old, "w") as f:
        f.attrs["format"] = "ddid_jax.solve"
        f.attrs["version"] = 1
    cases = {tmp_path / "missing.h5": "no such result file", not_h5: "not an HDF5", other: "not a ddid_jax result",
             old: "earlier version"}
    for path, words in cases.items():
        folder = tmp_path / f"osim_{path.stem}"
        rc = cli.main(["export", "--result", str(path), "--opensim", str(folder)])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and words in err and len(err.splitlines()) == 1, err
        assert not folder.exists()
    rc = cli.main(["export", "--result", str(old), "--opensim", str(tmp_path / "no" / "such")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1


def test_render_of_a_solved_trial_draws_each_loaded_foots_force(solved, tmp_path):
    """``ddid render`` of the solve: at the frame where each foot is most loaded, its arrow (red
    right, blue left) leaves the floor at the projection of its COP; a still PNG is written."""
    from ddid_jax import render
    from ddid_jax.io.results import read_result

    try:
        render.gl_backend()
    except InputError as exc:
        pytest.skip(str(exc))
    r = read_result(solved)
    force, cop = np.asarray(r.estimate.force), np.asarray(r.estimate.cop)
    colour = {0: lambda im: (im[..., 0] > 120) & (im[..., 1] < 90) & (im[..., 2] < 90),
              1: lambda im: (im[..., 2] > 150) & (im[..., 0] < 90)}
    with render.Renderer(r.model, 640, 480) as rr:
        for k in (0, 1):
            t = int(np.argmax(force[:, k, 1]))
            im = rr.frame(r.q[t], force[t], cop[t], floor_height=float(r.estimate.cop_height[k]))
            base = rr.project(cop[t, k])[0]
            rows, cols = np.nonzero(colour[k](im))
            assert rows.size > 200, k
            low = rows >= rows.max() - 3
            assert abs(rows.max() - base[1]) <= 12 and abs(cols[low].mean() - base[0]) <= 12, (k, rows.max(), base)
    assert cli.main(["render", "--result", str(solved), "--out", str(tmp_path / "still.png"), "--still", "0.5"]) == 0
    assert (tmp_path / "still.png").stat().st_size > 1000
