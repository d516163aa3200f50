"""``ddid estimate`` on malformed inputs (issue 14): every bad file, number or output place stops
with exit code 2 and one ``ddid: error:`` line that names the file or the problem, no traceback,
nothing written; the few harmless oddities (a UTF-8 BOM, CRLF line endings, trailing blank lines,
a header whose nRows is wrong, jittered time stamps) are read and solved.

The motion is 1 s of the package's synthetic walk of the 44-DOF body at 100 fps. Refused cases
never reach the solve (it is replaced by one that fails the test); three runs solve for real."""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np
import pytest

from ddid_jax import cli
from ddid_jax import estimate as estimate_mod
from ddid_jax.io.importer import write_trial_kinematics
from ddid_jax.model.skeleton import skeleton44
from ddid_jax.synth import synthesize_walk

pytestmark = pytest.mark.xdist_group(name="skeleton44")
HEIGHT, MASS = 1.75, 70.0
BODY = ["--model", "skeleton44", "--height", str(HEIGHT), "--mass", str(MASS)]
FAST = ["--method", "ko-badler", "--category", "walk"]


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    """(model, time, q, the valid .mot file and its text)."""
    model = skeleton44(HEIGHT, MASS)
    t, q = synthesize_walk(model, duration_s=1.0, fps=100.0)
    path = write_trial_kinematics(tmp_path_factory.mktemp("walk") / "walk.mot", model, t, q, name="walk")
    return model, t, q, path, path.read_text()


def _split(text: str) -> tuple[list[str], str, list[str]]:
    """(header lines up to endheader, the label line, the data rows)."""
    lines = text.splitlines()
    end = lines.index("endheader")
    return lines[: end + 1], lines[end + 1], lines[end + 2:]


def _join(head: list[str], labels: str, rows: list[str]) -> str:
    return "\n".join([*head, labels, *rows]) + "\n"


def _with_rows(text: str, fn) -> str:
    head, labels, rows = _split(text)
    return _join(head, labels, fn(rows))


def _set_column(text: str, name: str, fn) -> str:
    """The text with column ``name``'s values (as floats, per row index) replaced by ``fn``."""
    head, labels, rows = _split(text)
    c = labels.split("\t").index(name)
    out = []
    for i, r in enumerate(rows):
        v = r.split("\t")
        v[c] = repr(fn(i, float(v[c])))
        out.append("\t".join(v))
    return _join(head, labels, out)


def _retime(text: str, times: np.ndarray) -> str:
    head, labels, rows = _split(text)
    return _join(head, labels, ["\t".join([repr(float(t)), *r.split("\t")[1:]]) for t, r in zip(times, rows)])


def _drop_column(text: str, c: int) -> str:
    head, labels, rows = _split(text)
    keep = lambda line: "\t".join(v for i, v in enumerate(line.split("\t")) if i != c)  # noqa: E731
    return _join(head, keep(labels), [keep(r) for r in rows])


def _dup_column(text: str, c: int) -> str:
    head, labels, rows = _split(text)
    dup = lambda line: line + "\t" + line.split("\t")[c]  # noqa: E731
    return _join(head, dup(labels), [dup(r) for r in rows])


OSIM_NO_BODYSET = """<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000"><Model name="empty"><Ground name="ground"/><gravity>0 -9.80665 0</gravity>
</Model></OpenSimDocument>
"""

# name -> (motion text from the valid text (None: the valid file), extra/replaced CLI arguments,
#          a word the error line must hold)
MOTION_CASES = {
    "empty": (lambda s: "", [], "no 'endheader'"),
    "header_only": (lambda s: "\n".join(_split(s)[0]) + "\n", [], "no column-label line"),
    "labels_no_rows": (lambda s: _with_rows(s, lambda r: []), [], "no data rows"),
    "no_endheader": (lambda s: s.replace("endheader\n", ""), [], "endheader"),
    "one_row": (lambda s: _with_rows(s, lambda r: r[:1]), [], "1 data row"),
    "two_rows": (lambda s: _with_rows(s, lambda r: r[:2]), [], "2 data row"),
    "short_row": (lambda s: _with_rows(s, lambda r: r[:10] + ["\t".join(r[10].split("\t")[:-3])] + r[11:]), [], "values"),
    "non_numeric": (lambda s: _with_rows(s, lambda r: r[:5] + [r[5].replace(r[5].split("\t")[3], "abc", 1)] + r[6:]), [],
                    "non-numeric"),
    "nan_some": (lambda s: _set_column(s, "knee_angle_r", lambda i, v: float("nan") if 20 <= i < 25 else v), [], "nan"),
    "inf_all": (lambda s: _set_column(s, "hip_flexion_l", lambda i, v: float("inf")), [], "inf"),
    "time_duplicate": (lambda s: _retime(s, np.r_[np.arange(50), 49, np.arange(51, 100)] / 100.0), [], "not increasing"),
    "time_decreasing": (lambda s: _retime(s, np.arange(100)[::-1] / 100.0), [], "not increasing"),
    "time_gap": (lambda s: _retime(s, np.r_[np.arange(50), np.arange(80, 130)] / 100.0), [], "gap"),
    "no_time_column": (lambda s: _drop_column(s, 0), [], "'time'"),
    "duplicate_column": (lambda s: _dup_column(s, 5), [], "duplicate"),
    "binary": (lambda s: "\x00\x01\x02\xff\xfe garbage \x89PNG\r\n\x1a\n" * 40, [], "endheader"),
    "pelvis_ty_spike": (lambda s: _set_column(s, "pelvis_ty", lambda i, v: v + 5.0 if i == 40 else v), [], "faster than"),
    "millimetres": (lambda s: _set_column(s, "pelvis_tx", lambda i, v: 1000.0 * v), [], "millimetres"),
    "pelvis_ty_1e6_all": (lambda s: _set_column(s, "pelvis_ty", lambda i, v: 1e6), [], "farther than"),
    "degrees_flagged_radians": (lambda s: s.replace("inDegrees=yes", "inDegrees=no"), [], "look like degrees"),
    "bad_indegrees": (lambda s: s.replace("inDegrees=yes", "inDegrees=maybe"), [], "inDegrees"),
    "no_indegrees": (lambda s: s.replace("inDegrees=yes\n", ""), [], "inDegrees"),
}


def _no_solve(*args, **kwargs):
    raise AssertionError("a refused input reached the solve")


def _error_line(capsys) -> str:
    cap = capsys.readouterr()
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ddid: error: "), err
    assert "Traceback" not in cap.err + cap.out
    return err[0]


def _refused(tmp_path: Path, capsys, monkeypatch, args: list[str], out: list[str] | None = None) -> str:
    """Runs ``ddid estimate ARGS`` expecting exit code 2, one error line and an empty output folder."""
    monkeypatch.setattr(estimate_mod, "solve", _no_solve)
    folder = tmp_path / "out"
    folder.mkdir(exist_ok=True)
    outs = out if out is not None else ["--out", str(folder / "r.h5"), "--json", str(folder / "r.json")]
    rc = cli.main(["estimate", *args, *outs])
    line = _error_line(capsys)
    assert rc == 2, line
    assert list(folder.iterdir()) == [], f"something was written: {list(folder.iterdir())}"
    return line


@pytest.mark.parametrize("case", list(MOTION_CASES))
def test_malformed_motion_is_refused(walk, tmp_path, capsys, monkeypatch, case):
    make, extra, word = MOTION_CASES[case]
    text = make(walk[4])
    bad = tmp_path / f"{case}.mot"
    if case == "binary":
        bad.write_bytes(text.encode("latin-1"))
    else:
        bad.write_text(text)
    line = _refused(tmp_path, capsys, monkeypatch, [*BODY, *FAST, "--kinematics", str(bad), *extra])
    assert word.lower() in line.lower(), line
    assert bad.name in line, f"the error does not name the file: {line}"


def _osim_cases(tmp_path: Path, mot: Path) -> dict[str, tuple[list[str], str]]:
    not_xml = tmp_path / "notxml.osim"
    not_xml.write_text("this is not XML <Model>\n")
    no_bodies = tmp_path / "nobodies.osim"
    no_bodies.write_text(OSIM_NO_BODYSET)
    folder = tmp_path / "models.osim"
    folder.mkdir()
    bom = tmp_path / "binary.osim"
    bom.write_bytes(b"\x00\xff\xfe\x01" * 100)
    return {
        "not_xml": (["--model", str(not_xml)], "not a valid XML"),
        "no_bodyset": (["--model", str(no_bodies)], "bod"),
        "directory": (["--model", str(folder)], "not a file"),
        "mot_as_model": (["--model", str(mot)], "not an OpenSim model"),
        "binary_osim": (["--model", str(bom)], "XML"),
        "missing": (["--model", str(tmp_path / "nope.osim")], "no such model file"),
    }


def test_malformed_model_is_refused(walk, tmp_path, capsys, monkeypatch):
    mot = walk[3]
    for case, (args, word) in _osim_cases(tmp_path, mot).items():
        line = _refused(tmp_path, capsys, monkeypatch, [*args, "--kinematics", str(mot), "--mass", "70", *FAST])
        assert word.lower() in line.lower(), f"{case}: {line}"


MASS_CASES = {
    "zero": (["--mass", "0"], "mass"),
    "negative": (["--mass", "-70"], "mass"),
    "nan": (["--mass", "nan"], "mass"),
    "inf": (["--mass", "inf"], "mass"),
    "absurd": (["--mass", "1e6"], "mass"),
    "height_zero": (["--height", "0"], "height"),
    "height_negative": (["--height", "-1.75"], "height"),
    "height_absurd": (["--height", "175"], "height"),
}


def test_bad_mass_and_height_are_refused(walk, tmp_path, capsys, monkeypatch):
    mot = walk[3]
    for case, (args, word) in MASS_CASES.items():
        flags = dict(zip(BODY[2::2], BODY[3::2]))
        flags.update(dict(zip(args[::2], args[1::2])))
        argv = ["--model", "skeleton44", *[x for kv in flags.items() for x in kv]]
        line = _refused(tmp_path, capsys, monkeypatch, [*argv, *FAST, "--kinematics", str(mot)])
        assert word in line, f"{case}: {line}"
    # a mass that is not a number: argparse's own one-line usage error, exit code 2
    with pytest.raises(SystemExit) as exc:
        cli.main(["estimate", *BODY[:4], "--mass", "abc", "--kinematics", str(mot), "--out", str(tmp_path / "r.h5")])
    assert exc.value.code == 2 and "--mass: invalid float value: 'abc'" in capsys.readouterr().err
    # any model (an .osim's --mass too): a mass no person has is refused by load_trial
    from ddid_jax import load_trial
    from ddid_jax.errors import InputError

    with pytest.raises(InputError, match="a person's mass in kg"):
        load_trial(walk[0], mot, mass_kg=1e6)


def test_bad_output_places_are_refused(walk, tmp_path, capsys, monkeypatch):
    mot = walk[3]
    args = [*BODY, *FAST, "--kinematics", str(mot)]
    (tmp_path / "out").mkdir()
    cases = {
        "missing_folder": (["--out", str(tmp_path / "nowhere" / "r.h5")], "folder does not exist"),
        "out_is_dir": (["--out", str(tmp_path / "out")], "is a folder"),
        "json_missing_folder": (["--out", str(tmp_path / "out" / "r.h5"), "--json", str(tmp_path / "no" / "r.json")],
                                "folder does not exist"),
        "json_is_dir": (["--out", str(tmp_path / "out" / "r.h5"), "--json", str(tmp_path / "out")], "is a folder"),
        "out_not_h5": (["--out", str(tmp_path / "out" / "r.json")], ".h5"),
    }
    if os.name == "posix" and os.geteuid() != 0:
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o500)
        cases["unwritable"] = (["--out", str(locked / "r.h5")], "cannot write")
    for case, (out, word) in cases.items():
        line = _refused(tmp_path, capsys, monkeypatch, args, out=out)
        assert word in line, f"{case}: {line}"


def _solved(tmp_path: Path, capsys, mot: Path, out_name: str = "r.h5") -> tuple[dict, str]:
    out = tmp_path / "out"
    out.mkdir()
    rc = cli.main(["estimate", *BODY, *FAST, "--kinematics", str(mot), "--out", str(out / out_name),
                   "--json", str(out / "r.json")])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    s = json.loads((out / "r.json").read_text())
    with h5py.File(out / out_name) as f:
        assert f["force"].shape == (s["frames"], 2, 3) and np.isfinite(f["force"][()]).all()
    assert min(s["contact_frames"].values()) > 0
    return s, cap.out


def test_harmless_oddities_are_read(walk, tmp_path, capsys):
    """A UTF-8 BOM, CRLF line endings, trailing blank lines and a header that claims a
    10-minute recording (nRows=60000) are all read; the result is the clean file's."""
    model, t, q, path, text = walk
    head, labels, rows = _split(text)
    head = [h if not h.startswith("nRows=") else "nRows=60000" for h in head]
    odd = tmp_path / "odd.mot"
    odd.write_bytes(b"\xef\xbb\xbf" + ("\r\n".join([*head, labels, *rows]) + "\r\n\r\n  \r\n\n\n").encode())
    s, _ = _solved(tmp_path, capsys, odd)
    assert s["frames"] == t.size and s["fps"] == 100.0


def test_jittered_time_is_resampled(walk, tmp_path, capsys):
    """Time stamps off by up to 30 % of a step (video frames) are resampled at the mean step,
    and the command says so."""
    model, t, q, path, text = walk
    rng = np.random.default_rng(0)
    jitter = t + np.r_[0.0, rng.uniform(-0.003, 0.003, t.size - 2), 0.0]
    jit = tmp_path / "jitter.mot"
    jit.write_text(_retime(text, jitter))
    s, out = _solved(tmp_path, capsys, jit)
    assert "resampled" in out and s["frames"] == t.size
