"""Malformed result files given to the commands that read them (``ddid export``, ``ddid render``).

Each case gives exit status 2, exactly one ``ddid: error:`` line that names the file and the
problem, no traceback, and writes nothing. The valid file the cases start from is a library walk
written as a result (the 44-DOF body; no ``../shared`` needed).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from ddid_jax import cli

pytestmark = [pytest.mark.xdist_group(name="skeleton44")]


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> Path:
    from ddid_jax.io.results import read_result, write_motion_result
    from ddid_jax.model.skeleton import skeleton44
    from ddid_jax.synth.library import load_library

    v, attrs = load_library()["SyntheticValid/s2/walk_slow"]
    model = skeleton44(float(attrs["height_m"]), float(attrs["mass_kg"]))
    path = write_motion_result(tmp_path_factory.mktemp("good") / "good.h5", model, np.arange(30) / 100.0,
                               np.asarray(v.q)[:30], np.asarray(v.chi)[:30])
    assert read_result(path).q.shape == (30, model.nc)
    return path


def _copy_then(fn):
    def make(good: Path, bad: Path) -> None:
        shutil.copyfile(good, bad)
        with h5py.File(bad, "r+") as f:
            fn(f)
    return make


def _truncated(good: Path, bad: Path) -> None:
    bad.write_bytes(good.read_bytes()[: good.stat().st_size // 3])


def _random(good: Path, bad: Path) -> None:
    bad.write_bytes(np.random.default_rng(0).bytes(4096))


def _foreign(good: Path, bad: Path) -> None:
    with h5py.File(bad, "w") as f:
        f["x"] = np.arange(3)


def _folder(good: Path, bad: Path) -> None:
    bad.mkdir()


def _nan_q(f):
    q = f["q"][()]
    q[5, 3] = np.nan
    f["q"][...] = q


def _short_q(f):
    q = f["q"][()]
    del f["q"]
    f["q"] = q[:, :-2]


def _no_tau(f):
    del f["tau"]


def _bad_spec(f):
    f["body"].attrs["spec"] = "{not json"


def _bad_inertia(f):
    m = f["body/body_mass"][()]
    del f["body/body_mass"]
    f["body/body_mass"] = m[:-1]


CASES = {
    "truncated": (_truncated, "not an HDF5"),
    "random_bytes": (_random, "not an HDF5"),
    "foreign_hdf5": (_foreign, "not a ddid_jax result"),
    "a_folder": (_folder, "not a file"),
    "nan_in_q": (_copy_then(_nan_q), "not finite"),
    "q_of_another_body": (_copy_then(_short_q), "shape"),
    "no_torques": (_copy_then(_no_tau), "'tau'"),
    "damaged_body_spec": (_copy_then(_bad_spec), "body/"),
    "damaged_body_inertials": (_copy_then(_bad_inertia), "body/body_mass"),
}


def _argv(command: str, result: Path, out: Path) -> list[str]:
    return {"export": ["export", "--result", str(result), "--opensim", str(out / "osim")],
            "render": ["render", "--result", str(result), "--out", str(out / "clip.mp4")]}[command]


@pytest.mark.parametrize("command", ["export", "render"])
@pytest.mark.parametrize("kind", list(CASES))
def test_result_commands_refuse_broken_files(good, tmp_path, capsys, command, kind):
    make, words = CASES[kind]
    bad = tmp_path / "bad.h5"
    make(good, bad)
    before = sorted(p.name for p in tmp_path.iterdir())
    rc = cli.main(_argv(command, bad, tmp_path))
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert err.startswith("ddid: error:") and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert "bad.h5" in err and words in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == before


@pytest.mark.parametrize("command", ["export", "render"])
def test_result_commands_refuse_a_missing_file(tmp_path, capsys, command):
    rc = cli.main(_argv(command, tmp_path / "absent.h5", tmp_path))
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "absent.h5" in err and "no such result file" in err and len(err.splitlines()) == 1, err
    assert not list(tmp_path.iterdir())


def test_export_of_a_body_without_an_osim_is_refused(good, tmp_path, capsys):
    rc = cli.main(_argv("export", good, tmp_path))
    err = capsys.readouterr().err.strip()
    assert rc == 2 and ".osim" in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "osim").exists()
