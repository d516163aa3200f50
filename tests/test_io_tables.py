"""Tests of ddid_jax.io.tables: every shared .mot/.sto reads, bad inputs fail clearly, round trips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ddid_jax.errors import InputError
from ddid_jax.io.tables import Table, read_kinematics, read_table, write_table

DATA = Path(__file__).parents[1] / ".." / "shared" / "data"
TABLE_FILES = sorted(p for p in DATA.glob("*/*/*") if p.suffix in (".mot", ".sto")) if DATA.is_dir() else []



def _opensim():
    """Import opensim (skip when absent) without letting it write opensim.log into the cwd."""
    opensim = pytest.importorskip("opensim", reason="opensim python package not installed")
    opensim.Logger.removeFileSink()
    opensim.Logger.setLevelString("error")
    return opensim

def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"shared data file {path} is absent (needs ../shared/data next to the repo)")
    return path


@pytest.mark.shared
@pytest.mark.parametrize("path", TABLE_FILES or [DATA / "absent.mot"], ids=lambda p: p.name)
def test_every_shared_table_reads(path: Path) -> None:
    t = read_table(_need(path))
    assert t.data.dtype == np.float64
    assert t.data.shape == (t.time.shape[0], len(t.columns)) and t.data.shape[0] > 1
    assert np.all(np.diff(t.time) > 0)
    assert np.isfinite(t.data).all()
    assert "time" not in [c.lower() for c in t.columns]
    assert not any(c.startswith("/") for c in t.columns)


@pytest.mark.shared
def test_rajagopal_header_lies_about_columns() -> None:
    t = read_table(_need(DATA / "Rajagopal2016_Walk/subject_walk/coordinates.sto"))
    assert t.header["nColumns"] == "40"
    assert len(t.columns) == 31  # 32 with time: trust the label line, not the header
    assert t.in_degrees is False
    assert t.columns[0] == "pelvis_tilt"
    assert t.source_labels()["pelvis_tilt"] == "/jointset/ground_pelvis/pelvis_tilt/value"
    assert np.allclose(np.diff(t.time), 0.001)


@pytest.mark.shared
def test_state_paths_renamed_and_degrees() -> None:
    t = read_table(_need(DATA / "Arnold2013_Walk/subject02/subject02_walk3_ik_solution.mot"))
    assert t.in_degrees is True
    assert "hip_flexion_r" in t.columns and "pelvis_tx" in t.columns
    assert t.source_labels()["hip_flexion_r"] == "/jointset/hip_r/hip_flexion_r/value"
    k = read_kinematics(DATA / "Arnold2013_Walk/subject02/subject02_walk3_ik_solution.mot", {"hip_flexion_r"})
    assert np.allclose(k.column("hip_flexion_r"), np.deg2rad(t.column("hip_flexion_r")))
    assert np.array_equal(k.column("pelvis_tx"), t.column("pelvis_tx"))
    assert k.in_degrees is False and k.header["converted_from_degrees"] == "hip_flexion_r"


@pytest.mark.shared
def test_old_simm_grf_header() -> None:
    t = read_table(_need(DATA / "Hamner2010_Run/subject02/subject02_running_grf.mot"))
    assert t.in_degrees is None
    assert t.header["datacolumns"] == "42" and t.header["name"] == "subject02_running.mot"
    assert len(t.columns) == 41 and t.columns[0] == "pelvis_tx"
    assert t.time[-1] == pytest.approx(10.0)


@pytest.mark.shared
def test_kinematics_without_degrees_flag_is_refused() -> None:
    with pytest.raises(InputError, match="no inDegrees flag.*cannot tell degrees from radians") as e:
        read_kinematics(_need(DATA / "Hamner2013_AddBiomechanics/subject01/run200_grf.mot"), {"x"})
    assert "run200_grf.mot" in str(e.value)


# ----------------------------------------------------------------------------------------
# bad inputs written to tmp_path
# ----------------------------------------------------------------------------------------

GOOD = "demo\nversion=1\nnRows=3\nnColumns=3\ninDegrees=yes\nendheader\ntime\ta\tb\n0.0\t1\t2\n0.1\t3\t4\n0.2\t5\t6\n"


def _write(tmp_path: Path, text: str, name: str = "bad.sto") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_good_small_file(tmp_path: Path) -> None:
    t = read_table(_write(tmp_path, GOOD, "good.sto"))
    assert t.columns == ("a", "b") and t.in_degrees is True
    assert np.array_equal(t.select(["b", "a"]), [[2, 1], [4, 3], [6, 5]])
    assert t.header["nRows"] == "3" and t.header["name"] == "demo"


def test_whitespace_separated_and_trailing_tabs(tmp_path: Path) -> None:
    text = "x\nendheader \n   time     a   b\t\n 0  1  2\t\n 1  3  4\t\n\n"
    t = read_table(_write(tmp_path, text, "ws.mot"))
    assert t.columns == ("a", "b") and t.in_degrees is None
    assert np.array_equal(t.data, [[1, 2], [3, 4]])


@pytest.mark.parametrize(
    "text, pattern",
    [
        (GOOD.replace("0.1\t3\t4", "0.1\t3"), r"data row 2 \(line 9, time 0.1\) has 2 values but the label line has 3"),
        (GOOD.replace("endheader\n", ""), "no 'endheader' line.*missing header"),
        (GOOD.replace("0.1\t3\t4", "0.1\tnan\t4"), "nan value in column 'a' first at time 0.1"),
        (GOOD.replace("0.2\t5\t6", "0.2\t5\tinf"), "inf value in column 'b' first at time 0.2"),
        (GOOD.replace("0.1\t3\t4", "0.1\tx3\t4"), "non-numeric value 'x3' in column 'a' at data row 2"),
        (GOOD.replace("0.2\t5\t6", "0.1\t5\t6"), "time is not increasing at data row 3"),
        (GOOD.split("0.0\t")[0], "no data rows"),
        (GOOD.replace("time\ta", "t\ta"), "no 'time' column"),
        (GOOD.replace("time\ta\tb", "time\ta\ta"), "duplicate column labels"),
        (GOOD.replace("inDegrees=yes", "inDegrees=maybe"), "inDegrees='maybe'"),
    ],
    ids=["column-count", "missing-header", "nan", "inf", "non-numeric", "time", "empty", "no-time", "dup", "deg-flag"],
)
def test_bad_inputs_raise_input_error_naming_the_file(tmp_path: Path, text: str, pattern: str) -> None:
    p = _write(tmp_path, text)
    with pytest.raises(InputError, match=pattern) as e:
        read_table(p)
    assert str(p) in str(e.value) and e.value.path == str(p)


def test_missing_degrees_flag(tmp_path: Path) -> None:
    p = _write(tmp_path, GOOD.replace("inDegrees=yes\n", ""))
    assert read_table(p).in_degrees is None
    with pytest.raises(InputError, match="has no inDegrees flag in its header; cannot tell degrees from radians") as e:
        read_kinematics(p, {"a"})
    assert str(p) in str(e.value)


def test_missing_column_lists_close_names(tmp_path: Path) -> None:
    t = read_table(_write(tmp_path, GOOD.replace("time\ta\tb", "time\thip_flexion_r\thip_flexion_l")))
    with pytest.raises(InputError, match="no column 'hip_flexon_r'; close names: hip_flexion_r") as e:
        t.column("hip_flexon_r")
    assert "bad.sto" in str(e.value)
    with pytest.raises(InputError, match="no columns 'x', 'y'"):
        t.select(["x", "y", "hip_flexion_l"])


def test_missing_file() -> None:
    with pytest.raises(InputError, match="cannot be read"):
        read_table("/nonexistent/dir/file.mot")


# ----------------------------------------------------------------------------------------
# writing
# ----------------------------------------------------------------------------------------


def _random_table(rng: np.random.Generator) -> Table:
    T = 50
    time = 0.3 + np.arange(T) / 120.0
    data = rng.normal(size=(T, 4)) * [1.0, 1e-9, 1e6, 30.0]
    return Table("", time, ("q1", "q_2", "knee_angle_r", "x"), data, True, {})


def test_round_trip_is_exact(tmp_path: Path) -> None:
    src = _random_table(np.random.default_rng(0))
    for name in ("rt.sto", "rt.mot"):
        out = write_table(tmp_path / name, src)
        back = read_table(out)
        assert back.columns == src.columns and back.in_degrees is True
        assert np.array_equal(back.time, src.time) and np.array_equal(back.data, src.data)
        assert back.header["nRows"] == "50" and back.header["nColumns"] == "5"
    out = write_table(tmp_path / "arr.sto", time=src.time, columns=["a"], data=src.data[:, 0])
    assert read_table(out).in_degrees is None and read_table(out).columns == ("a",)


def test_write_rejects_bad_tables(tmp_path: Path) -> None:
    t = np.arange(3.0)
    with pytest.raises(InputError, match="shape"):
        write_table(tmp_path / "a.sto", time=t, columns=["a", "b"], data=np.zeros((3, 3)))
    with pytest.raises(InputError, match="whitespace"):
        write_table(tmp_path / "a.sto", time=t, columns=["a b"], data=np.zeros(3))
    with pytest.raises(InputError, match="non-finite value in column 'a' at row 2"):
        write_table(tmp_path / "a.sto", time=t, columns=["a"], data=np.array([0.0, np.nan, 1.0]))
    with pytest.raises(InputError, match="not increasing"):
        write_table(tmp_path / "a.sto", time=np.array([0.0, 0.0, 1.0]), columns=["a"], data=np.zeros(3))


@pytest.mark.opensim
def test_opensim_reads_what_we_write(tmp_path: Path) -> None:
    opensim = _opensim()
    src = _random_table(np.random.default_rng(1))
    for name in ("os.sto", "os.mot"):
        out = write_table(tmp_path / name, src)
        tst = opensim.TimeSeriesTable(str(out))
        assert list(tst.getColumnLabels()) == list(src.columns)
        assert tst.getNumRows() == 50
        assert tst.getTableMetaDataAsString("inDegrees") == "yes"
        got = np.array([[tst.getRowAtIndex(i)[j] for j in range(4)] for i in range(50)])
        assert np.array_equal(got, src.data)
        assert np.array_equal(np.array(tst.getIndependentColumn()), src.time)
        sto = opensim.Storage(str(out))
        assert sto.getSize() == 50 and sto.isInDegrees()
