"""End-to-end: ddid import / list / compare-id on the real development data (../shared/data)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddid_jax import cli, dynamics
from ddid_jax.io.database import MotionDatabase

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
pytestmark = [
    pytest.mark.shared,
    pytest.mark.xdist_group(name="pipeline"),
    pytest.mark.skipif(not DATA.is_dir(), reason=f"../shared/data not found at {DATA}"),
]

#: Agreement with OpenSim 4.6's own InverseDynamicsTool on the same inputs (% of peak |torque|).
OPENSIM_TOOL_PCT = 0.5
#: Distance from a loaded foot's COP to its heel-toe segment (horizontal plane), m: median and
#: 95th percentile over loaded frames (forefoot running and sprinting put the COP under the
#: toes, a few cm lateral of the segment).
COP_TO_FOOT_MEDIAN_M = 0.04
COP_TO_FOOT_P95_M = 0.08


@pytest.fixture(scope="module")
def dev_db(tmp_path_factory) -> Path:
    db = tmp_path_factory.mktemp("db") / "dev.h5"
    assert cli.main(["import", str(DATA), "--db", str(db)]) == 0
    return db


def test_import_all_dev_trials(dev_db, capsys):
    with MotionDatabase(dev_db) as db:
        names = db.trial_names()
        assert len(names) == 10
        lines = db.summary_lines()
    assert cli.main(["list", "--db", str(dev_db)]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out == lines
    for line in out:
        name, category, frames, fps = line.split()
        assert name.count("/") == 2 and category in {"walk", "run", "sprint", "jump"}
        assert int(frames) > 50 and float(fps) == 100.0


def _segment_distance(p, a, b):
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def test_plates_on_the_right_foot(dev_db):
    """Every loaded foot's COP lies within a few cm of that foot's calcaneus-MTP segment."""
    worst = {}
    with MotionDatabase(dev_db) as db:
        fns = {}
        for name in db.trial_names():
            tr = db.trial(name)
            if tr.subject not in fns:
                model = db.subject(tr.subject).body_model()
                fns[tr.subject] = jax.jit(jax.vmap(lambda q, m=model: dynamics.foot_segments(m, q)))
            segs = np.asarray(fns[tr.subject](jnp.asarray(tr.q)))
            loaded = tr.contact & tr.measured & (tr.chi[..., 1] > 100.0)
            for k in range(2):
                m = loaded[:, k]
                if not m.any():
                    continue
                cop = tr.chi[m, k][:, [3, 4]]
                heel = segs[m, k, 0][:, [0, 2]]
                toe = segs[m, k, 1][:, [0, 2]]
                own = _segment_distance(cop, heel, toe)
                other = _segment_distance(cop, segs[m, 1 - k, 0][:, [0, 2]], segs[m, 1 - k, 1][:, [0, 2]])
                worst[(name, k)] = (float(np.median(own)), float(np.percentile(own, 95)))
                assert np.median(own) < np.median(other), (name, k)
    print({f"{n} {'rl'[k]}": (round(a, 3), round(b, 3)) for (n, k), (a, b) in worst.items()})
    assert max(a for a, _ in worst.values()) < COP_TO_FOOT_MEDIAN_M, worst
    assert max(b for _, b in worst.values()) < COP_TO_FOOT_P95_M, worst


def test_compare_id_json(dev_db, tmp_path):
    out = tmp_path / "cmp.json"
    assert cli.main(["compare-id", "--db", str(dev_db), "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert set(res["trials"]) == {
        "OpenSimGait2354_Walk/subject01/walk1",
        "Rajagopal2016_Walk/subject_walk/walk",
        "Sprint_JA1Gait35/JA1/JA1Gait35",
    }
    for trial, coords in res["trials"].items():
        for c, e in coords.items():
            assert set(e) >= {"rmse_n_m", "rmse_pct_peak"} and np.isfinite(e["rmse_n_m"])
    # JA1 (OpenSim 4, no filter) and Rajagopal (6 Hz) must agree: 2 % of peak for hip, knee and
    # ankle, 5 % for the rest. Gait2354's shipped output is not reproduced by OpenSim 4.6's own
    # ID tool either (see test_matches_opensim_id_tool), so it is checked against that tool.
    for trial in ("Sprint_JA1Gait35/JA1/JA1Gait35", "Rajagopal2016_Walk/subject_walk/walk"):
        for c, e in res["trials"][trial].items():
            limit = 2.0 if c.startswith(("hip", "knee", "ankle")) else 5.0
            assert e["rmse_pct_peak"] <= limit, (trial, c, e)


def test_matches_opensim_id_tool(dev_db, tmp_path):
    """Ours vs the opensim package's InverseDynamicsTool run on the shipped setup and files."""
    osim = pytest.importorskip("opensim")
    import dataclasses

    from ddid_jax.evaluation.compare_id import compare_trial
    from ddid_jax.io.records import ReferenceID

    src = DATA / "OpenSimGait2354_Walk" / "subject01"
    work = tmp_path / "gait2354"
    work.mkdir()
    for f in src.iterdir():
        os.symlink(f, work / f.name)
    cwd = os.getcwd()
    os.chdir(work)
    try:
        tool = osim.InverseDynamicsTool("subject01_Setup_InverseDynamics.xml")
        tool.setResultsDir(str(work / "out"))
        tool.setOutputGenForceFileName("id.sto")
        assert tool.run()
    finally:
        os.chdir(cwd)
    table = osim.TimeSeriesTable(str(work / "out" / "id.sto"))
    ref = ReferenceID(
        np.array(table.getIndependentColumn()), tuple(table.getColumnLabels()), table.getMatrix().to_numpy()
    )
    with MotionDatabase(dev_db) as db:
        tr = db.trial("OpenSimGait2354_Walk/subject01/walk1")
        model = db.subject(tr.subject).body_model()
    errs = compare_trial(model, dataclasses.replace(tr, reference_id=ref))
    worst = max(e.rmse_pct_peak for e in errs.values())
    print(f"worst coordinate vs OpenSim 4.6 ID tool: {worst:.4f} % of peak")
    assert worst <= OPENSIM_TOOL_PCT


def test_import_bad_grf_time_range(tmp_path, capsys):
    """A GRF file whose time range misses the kinematics: one clear line, no database written."""
    src = DATA / "OpenSimGait2354_Walk" / "subject01"
    dst = tmp_path / "Bad" / "s1"
    dst.mkdir(parents=True)
    for f in ("subject01_simbody.osim", "subject01_walk1_ik.mot"):
        os.symlink(src / f, dst / f)
    text = (src / "subject01_walk1_grf.mot").read_text().splitlines()
    i = next(k for k, line in enumerate(text) if line.strip().lower() == "endheader")
    header, labels, rows = text[: i + 1], text[i + 1], text[i + 2 :]
    shifted = []
    for r in rows:
        parts = r.split()
        parts[0] = repr(float(parts[0]) + 100.0)
        shifted.append("\t".join(parts))
    (dst / "grf.mot").write_text("\n".join(header + [labels] + shifted) + "\n")
    (tmp_path / "trials.csv").write_text(
        "trial,category,model,kinematics,grf,external_loads,reference_id,mass_kg,height_m\n"
        "Bad/s1/walk1,walk,subject01_simbody.osim,subject01_walk1_ik.mot,grf.mot,,,72.6,1.8\n"
    )
    db = tmp_path / "bad.h5"
    assert cli.main(["import", str(tmp_path), "--db", str(db)]) == 2
    captured = capsys.readouterr()
    line = next(x for x in captured.out.splitlines() if "Bad/s1/walk1" in x)
    assert "grf.mot" in line and "does not overlap" in line
    assert "no trial could be imported" in captured.err
    assert not db.exists()
    assert not list(tmp_path.glob(".*h5*"))


def test_cli_errors_are_one_line(tmp_path, capsys):
    assert cli.main(["list", "--db", str(tmp_path / "missing.h5")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ddid: error:")
    bad = tmp_path / "not_a_db.h5"
    bad.write_text("hello")
    assert cli.main(["list", "--db", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a ddid_jax motion database" in err[0]
    shutil.rmtree(tmp_path)
