"""Safe interruption (issue 14): ``kill -9`` during ``import``, ``preprocess``, ``evaluate`` and
``synthesize`` leaves every file either as it was before or complete, never corrupt, and
``--resume`` (for ``synthesize``: running it again) continues where the work stopped, giving what
an uninterrupted run gives.

Each test starts the command in a subprocess, waits until it has finished one unit of work (a
trial, a subject, a motion: its checkpoint or its JSON shows it), kills it with SIGKILL, checks
the files, resumes, and compares with an uninterrupted run.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

import h5py
import numpy as np
import pytest

from ddid_jax.io.database import MotionDatabase

pytestmark = pytest.mark.skipif(os.name != "posix", reason="SIGKILL is POSIX")

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
GAIT = DATA / "OpenSimGait2354_Walk" / "subject01"
TIMING_KEYS = {"seconds", "wall_s", "compile_s", "solve_s", "breakdown_s", "seconds_per_frame", "compile_s_total",
               "solve_s_total", "prior_build_s", "command", "timing_s"}


def _ddid(*argv: str) -> list[str]:
    return [sys.executable, "-c", "from ddid_jax.cli import run; run()", *argv]


def _kill_when(argv: list[str], ready: Callable[[], bool], timeout_s: float = 600.0) -> str:
    """Runs ``argv``, SIGKILLs it as soon as ``ready()``; returns its output. Fails if the command
    ended by itself first (the test then checks nothing about interruption)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True)
    t0 = time.monotonic()
    try:
        while not ready():
            if p.poll() is not None:
                pytest.fail(f"the command ended (status {p.returncode}) before it could be interrupted:\n{p.stdout.read()}")
            if time.monotonic() - t0 > timeout_s:
                pytest.fail("the command did not reach the point of interruption in time")
            time.sleep(0.02)
        p.send_signal(signal.SIGKILL)
        out, _ = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == -signal.SIGKILL, out
    return out


def _run(argv: list[str]) -> str:
    p = subprocess.run(argv, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "Traceback" not in p.stdout + p.stderr
    return p.stdout


def _sha(path: Path) -> str | None:
    return hashlib.sha1(path.read_bytes()).hexdigest() if path.exists() else None


def _journal_units(db: Path, command: str) -> int:
    return len(list((db.parent / f".{db.name}.{command}.journal").glob("*.pkl")))


def _strip(x):
    """A JSON value without its timings and command line (they differ between runs)."""
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items() if k not in TIMING_KEYS}
    if isinstance(x, list):
        return [_strip(v) for v in x]
    return x


def _differences(a, b, path: str = "") -> list[str]:
    """Where two JSON values differ (for the failure message)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b)) for d in _differences(a.get(k), b.get(k), f"{path}/{k}")]
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _differences(x, y, f"{path}[{i}]")]
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]


def _same_trials(a: Path, b: Path) -> None:
    with MotionDatabase(a) as da, MotionDatabase(b) as db_:
        assert da.trial_names() == db_.trial_names()
        for name in da.trial_names():
            ta, tb = da.trial(name), db_.trial(name)
            for f in ("q", "qd", "qdd", "chi", "contact", "measured"):
                np.testing.assert_array_equal(getattr(ta, f), getattr(tb, f), err_msg=f"{name} {f}")
            assert set(ta.derived) == set(tb.derived), name
            for k in ta.derived:
                np.testing.assert_array_equal(ta.derived[k], tb.derived[k], err_msg=f"{name} derived/{k}")


# ------------------------------------------------------------------------------------------------
@pytest.mark.shared
@pytest.mark.skipif(not GAIT.is_dir(), reason=f"../shared/data not found at {DATA}")
def test_import_killed_and_resumed(tmp_path):
    """Three trials (Gait2354 walk1 under three names): killed after the first is checkpointed,
    the database to add to is untouched; --resume takes that trial from the checkpoint and gives
    the database an uninterrupted import gives."""
    root = tmp_path / "root"
    names = []
    for s in ("s1", "s2", "s3"):
        d = root / "Fz" / s
        d.mkdir(parents=True)
        for f in ("subject01_simbody.osim", "subject01_walk1_ik.mot", "subject01_walk1_grf.mot", "subject01_walk1_grf.xml"):
            shutil.copyfile(GAIT / f, d / f)
        names.append(f"Fz/{s}/walk1,walk,subject01_simbody.osim,subject01_walk1_ik.mot,subject01_walk1_grf.mot,"
                     "subject01_walk1_grf.xml,,72.6,1.8")
    (root / "trials.csv").write_text("trial,category,model,kinematics,grf,external_loads,reference_id,mass_kg,height_m\n"
                                     + "\n".join(names) + "\n")
    # the database to add to: the synthetic library's slow walk
    from ddid_jax.synth import write_valid_database

    db = tmp_path / "db.h5"
    write_valid_database(db, ["SyntheticValid/s1/walk_slow"], duration_s=0.5)
    before = _sha(db)
    _kill_when(_ddid("import", str(root), "--db", str(db)), lambda: _journal_units(db, "import") >= 1)
    assert _sha(db) == before, "the interrupted import changed the database"
    with MotionDatabase(db) as d:
        assert d.trial_names() == ["SyntheticValid/s1/walk_slow"]
    ref = tmp_path / "ref.h5"
    shutil.copyfile(db, ref)
    out = _run(_ddid("import", str(root), "--db", str(db), "--resume"))
    assert "resumed Fz/s1/walk1" in out and "taken from the interrupted run" in out, out
    assert not (tmp_path / ".db.h5.import.journal").exists()
    assert not list(tmp_path.glob(".db.h5.*.tmp")), "a dead writer's temporary file was left"
    _run(_ddid("import", str(root), "--db", str(ref)))
    _same_trials(db, ref)


@pytest.fixture(scope="module")
def synthetic_db(tmp_path_factory) -> Path:
    """Two subjects' slow walks (0.6 s) of the synthetic library, not preprocessed."""
    from ddid_jax.synth import write_valid_database

    p = tmp_path_factory.mktemp("db") / "synthetic.h5"
    write_valid_database(p, ["SyntheticValid/s1/walk_slow", "SyntheticValid/s2/walk_slow",
                             "SyntheticValid/s3/walk_slow"], duration_s=0.6)
    return p


def test_preprocess_killed_and_resumed(synthetic_db, tmp_path):
    db = tmp_path / "db.h5"
    shutil.copyfile(synthetic_db, db)
    before = _sha(db)
    _kill_when(_ddid("preprocess", "--db", str(db)), lambda: _journal_units(db, "preprocess") >= 1)
    assert _sha(db) == before, "the interrupted preprocess changed the database"
    out = _run(_ddid("preprocess", "--db", str(db), "--resume", "--json", str(tmp_path / "resumed.json")))
    assert "resumed: preprocessed before the interruption" in out, out
    assert not (tmp_path / ".db.h5.preprocess.journal").exists()
    ref = tmp_path / "ref.h5"
    shutil.copyfile(synthetic_db, ref)
    _run(_ddid("preprocess", "--db", str(ref), "--json", str(tmp_path / "ref.json")))
    _same_trials(db, ref)
    a, b = (json.loads((tmp_path / f).read_text()) for f in ("resumed.json", "ref.json"))
    diff = _differences(_strip(a), _strip(b))
    assert not diff, "\n".join(diff[:20])


def test_evaluate_killed_and_resumed(synthetic_db, tmp_path):
    """Killed after its JSON holds the first trial; --resume solves only the others, and its JSON
    equals an uninterrupted run's but for timings."""
    db = tmp_path / "db.h5"
    shutil.copyfile(synthetic_db, db)
    _run(_ddid("preprocess", "--db", str(db)))
    js = tmp_path / "eval.json"
    argv = ["evaluate", "--db", str(db), "--protocol", "leave-subject-out", "--methods", "ddid,ko-badler"]

    def one_trial_done() -> bool:
        try:
            return len(json.loads(js.read_text())["methods"]["ddid"]["per_trial"]) >= 1
        except (OSError, ValueError, KeyError):
            return False

    _kill_when(_ddid(*argv, "--json", str(js)), one_trial_done)
    first = json.loads(js.read_text())  # whole: written atomically
    assert first["complete"] is False and len(first["methods"]["ddid"]["per_trial"]) < 3
    out = _run(_ddid(*argv, "--json", str(js), "--resume"))
    assert "taken from" in out, out
    ref = tmp_path / "ref.json"
    _run(_ddid(*argv, "--json", str(ref)))
    a, b = json.loads(js.read_text()), json.loads(ref.read_text())
    assert a["complete"] and b["complete"]
    diff = _differences(_strip(a), _strip(b))
    assert not diff, "\n".join(diff[:20])
    # issue 18's keys: ddid's band coverage; every method's contact agreement with the plates
    solved = [r for r in b["methods"]["ddid"]["per_trial"].values() if "error" not in r and r.get("scored", True)]
    assert solved
    for rec in solved:
        for key in ("coverage_68", "coverage_95"):
            assert {"vertical_force", "horizontal_force", "cop"} <= set(rec[key]), rec.get(key)
        lo, hi = rec["coverage_68"]["vertical_force"], rec["coverage_95"]["vertical_force"]
        assert 0.0 <= lo <= hi <= 1.0
    for method in ("ddid", "ko-badler"):
        for rec in b["methods"][method]["per_trial"].values():
            if "error" in rec:
                continue
            assert rec["contact_agreement"] == rec["label_agreement"] and 0.0 <= rec["contact_agreement"] <= 1.0
    assert all("coverage_68" not in r for r in b["methods"]["ko-badler"]["per_trial"].values())
    assert set(b["methods"]["ddid"]["overall"]["coverage_95"]) >= {"vertical_force", "horizontal_force", "cop"}


def test_resume_of_another_evaluation_is_refused(synthetic_db, tmp_path, capsys):
    from ddid_jax import cli

    js = tmp_path / "other.json"
    js.write_text(json.dumps({"protocol": "leave-trial-out", "labels": "ground-truth", "methods": {}}))
    rc = cli.main(["evaluate", "--db", str(synthetic_db), "--protocol", "leave-subject-out", "--methods", "ko-badler",
                   "--json", str(js), "--resume"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "of another evaluation" in err[0] and "other.json" in err[0], err


def test_synthesize_killed_and_run_again(tmp_path):
    """The library file is written whole after each motion: killed after the first, it holds
    that motion, readable; running the command again keeps it and makes the rest."""
    lib = tmp_path / "lib.h5"
    trials = "SyntheticValid/s1/walk_slow,SyntheticValid/s1/hop"

    def has_one() -> bool:
        try:
            with h5py.File(lib, "r") as f:
                return len(f["trials"]) >= 1
        except (OSError, KeyError):
            return False

    _kill_when(_ddid("synthesize", "--out", str(lib), "--trials", trials), has_one)
    from ddid_jax.synth import load_library

    first = load_library(lib)
    assert len(first) == 1 and set(first) <= set(trials.split(","))
    (name,) = first
    _run(_ddid("synthesize", "--out", str(lib), "--trials", trials))
    again = load_library(lib)
    assert set(again) == set(trials.split(","))
    np.testing.assert_array_equal(again[name][0].q_ext, first[name][0].q_ext)
    assert not list(tmp_path.glob(".lib.h5.*.tmp"))
