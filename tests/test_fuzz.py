"""The fuzz campaign (issue 14): malformed inputs to every command that reads files.

Each case gives exit status 2, exactly one ``ddid: error:`` line on stderr that names the file
(or the argument) and the problem, no traceback, and writes nothing: no database, no result
file, and a database given to a command is left byte for byte as it was. ``ddid import`` may
also print a ``skipped NAME: reason`` line per trial it could not take (its documented
per-trial failure record) before that error.

``import`` cases start from one real trial (Gait2354 walk1 of ../shared/data, copied into a
temporary folder with a ``trials.csv`` manifest) and break one thing; the database commands
(``list``, ``preprocess``, ``solve``, ``evaluate``, ``edit``, ``filter``) start from a small
database of the package's synthetic library. ``ddid estimate``'s own malformed files are in
``test_estimate_fuzz.py``. The README lists the cases (``Bad input``).
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from ddid_jax import cli

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
GAIT = DATA / "OpenSimGait2354_Walk" / "subject01"
NAME = "Fz/s1/walk1"
HEADER = "trial,category,model,kinematics,grf,external_loads,reference_id,mass_kg,height_m"
ROW = {"trial": NAME, "category": "walk", "model": "model.osim", "kinematics": "walk_ik.mot", "grf": "walk_grf.mot",
       "external_loads": "walk_grf.xml", "reference_id": "", "mass_kg": "72.6", "height_m": "1.8"}


# ------------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------------
def _read(path: Path) -> tuple[list[str], list[str], np.ndarray]:
    """(header lines up to endheader, column labels, data) of an OpenSim table."""
    lines = path.read_text().splitlines()
    end = next(i for i, x in enumerate(lines) if x.strip().lower() == "endheader")
    labels = lines[end + 1].split("\t") if "\t" in lines[end + 1] else lines[end + 1].split()
    data = np.array([[float(v) for v in r.split()] for r in lines[end + 2:] if r.strip()])
    return lines[: end + 1], [x.strip() for x in labels], data


def _write(path: Path, head: list[str], labels: list[str], data: np.ndarray) -> None:
    rows = ["\t".join(repr(float(v)) for v in r) for r in data]
    path.write_text("\n".join([*head, "\t".join(labels), *rows]) + "\n")


def _edit(path: Path, fn) -> None:
    head, labels, data = _read(path)
    head, labels, data = fn(head, labels, data.copy())
    _write(path, head, labels, data)


def _cols(labels: list[str], *names: str) -> list[int]:
    return [labels.index(n) for n in names]


def _manifest(root: Path, rows: list[dict] | None = None, header: str = HEADER) -> None:
    rows = [ROW] if rows is None else rows
    keys = header.split(",")
    (root / "trials.csv").write_text("\n".join([header, *(",".join(r.get(k, "") for k in keys) for r in rows)]) + "\n")


def _snapshot(folder: Path) -> dict[str, str]:
    """Every file under ``folder`` (hidden ones too) with its content's hash."""
    return {str(p.relative_to(folder)): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _refused(capsys, argv: list[str], watch: Path, words: tuple[str, ...]) -> str:
    """Runs ``ddid ARGV``: exit status 2, one error line holding every word (case-insensitive),
    no traceback, and nothing under ``watch`` created or changed."""
    before = _snapshot(watch)
    rc = cli.main(argv)
    cap = capsys.readouterr()
    assert "Traceback" not in cap.out + cap.err, cap.out + cap.err
    err = [x for x in cap.err.splitlines() if x.strip()]
    assert len(err) == 1 and err[0].startswith("ddid: error: "), cap.err
    assert rc == 2, err[0]
    for w in words:
        assert w.lower() in err[0].lower(), f"{w!r} not in {err[0]!r}"
    assert _snapshot(watch) == before, f"{argv[0]} wrote or changed files: {err[0]}"
    return err[0]


# ------------------------------------------------------------------------------------------------
# ddid import
# ------------------------------------------------------------------------------------------------
def _degrees_as_radians(h, lab, x):
    return [v.replace("inDegrees=yes", "inDegrees=no") for v in h], lab, x


def _radians_as_degrees(h, lab, x):
    rot = [i for i, n in enumerate(lab) if n != "time" and not n.endswith(("_tx", "_ty", "_tz"))]
    x[:, rot] = np.radians(x[:, rot])
    return h, lab, x


def _nan_frames(h, lab, x):
    x[20:24, lab.index("knee_angle_r")] = np.nan
    return h, lab, x


def _inf_frame(h, lab, x):
    x[30, lab.index("pelvis_ty")] = np.inf
    return h, lab, x


def _cop_mm(h, lab, x):
    for c in _cols(lab, "ground_force_px", "ground_force_py", "ground_force_pz",
                   "1_ground_force_px", "1_ground_force_py", "1_ground_force_pz"):
        x[:, c] *= 1000.0
    return h, lab, x


def _z_up(h, lab, x):
    """Forces and points of a Z-up lab frame (y -> z, z -> -y)."""
    for pre in ("ground_force_v", "ground_force_p", "1_ground_force_v", "1_ground_force_p", "ground_torque_",
                "1_ground_torque_"):
        if pre + "y" in lab:
            y, z = lab.index(pre + "y"), lab.index(pre + "z")
            x[:, [y, z]] = np.stack([-x[:, z], x[:, y]], axis=1)
    return h, lab, x


def _negated(h, lab, x):
    for c in _cols(lab, "ground_force_vx", "ground_force_vy", "ground_force_vz", "1_ground_force_vx",
                   "1_ground_force_vy", "1_ground_force_vz"):
        x[:, c] *= -1.0
    return h, lab, x


def _drop_left_point(h, lab, x):
    keep = [i for i, n in enumerate(lab) if not n.startswith("1_ground_force_p")]
    return h, [lab[i] for i in keep], x[:, keep]


def _grf_nan(h, lab, x):
    x[200:260, lab.index("ground_force_vy")] = np.nan
    return h, lab, x


def _no_feet(root: Path) -> None:
    p = root / "Fz/s1/model.osim"
    p.write_text(p.read_text().replace("calcn_r", "bodyA_r").replace("calcn_l", "bodyA_l")
                 .replace("toes_r", "bodyB_r").replace("toes_l", "bodyB_l"))


def _plate_to_no_foot(root: Path) -> None:
    p = root / "Fz/s1/walk_grf.xml"
    text = p.read_text()
    i = text.index("calcn_l")
    p.write_text(text[:i] + "pelvis" + text[i + len("calcn_l"):])


def _plate_to_unknown_body(root: Path) -> None:
    p = root / "Fz/s1/walk_grf.xml"
    p.write_text(p.read_text().replace("calcn_r", "no_such_body"))


def _truncate(path: Path, keep: float = 0.5) -> None:
    b = path.read_bytes()
    path.write_bytes(b[: int(len(b) * keep)])


def _row(**change) -> list[dict]:
    return [{**ROW, **change}]


IMPORT_CASES = {
    # name: (change of the folder, words the error line holds)
    "kinematics_degrees_flagged_radians": (lambda r: _edit(r / "Fz/s1/walk_ik.mot", _degrees_as_radians),
                                           ("walk_ik.mot", "degrees")),
    "kinematics_radians_flagged_degrees": (lambda r: _edit(r / "Fz/s1/walk_ik.mot", _radians_as_degrees),
                                           ("walk_ik.mot", "radians")),
    "kinematics_nan_frames": (lambda r: _edit(r / "Fz/s1/walk_ik.mot", _nan_frames), ("walk_ik.mot", "nan")),
    "kinematics_inf_frame": (lambda r: _edit(r / "Fz/s1/walk_ik.mot", _inf_frame), ("walk_ik.mot", "inf")),
    "kinematics_zero_rows": (lambda r: _edit(r / "Fz/s1/walk_ik.mot", lambda h, lab, x: (h, lab, x[:0])),
                             ("walk_ik.mot", "no data rows")),
    "kinematics_one_row": (lambda r: _edit(r / "Fz/s1/walk_ik.mot", lambda h, lab, x: (h, lab, x[:1])),
                           ("walk_ik.mot", "1 data row")),
    "kinematics_truncated": (lambda r: _truncate(r / "Fz/s1/walk_ik.mot", 0.01), ("walk_ik.mot",)),
    "kinematics_binary": (lambda r: (r / "Fz/s1/walk_ik.mot").write_bytes(bytes(range(256)) * 20), ("walk_ik.mot",)),
    "grf_cop_in_mm": (lambda r: _edit(r / "Fz/s1/walk_grf.mot", _cop_mm), ("walk_grf.mot", "millimetres")),
    "grf_z_up": (lambda r: _edit(r / "Fz/s1/walk_grf.mot", _z_up), ("walk_grf.mot", "z-up")),
    "grf_plate_reaction_sign": (lambda r: _edit(r / "Fz/s1/walk_grf.mot", _negated), ("walk_grf.mot", "points down")),
    "grf_missing_named_columns": (lambda r: _edit(r / "Fz/s1/walk_grf.mot", _drop_left_point),
                                  ("walk_grf.mot", "1_ground_force_p")),
    "grf_nan": (lambda r: _edit(r / "Fz/s1/walk_grf.mot", _grf_nan), ("walk_grf.mot", "nan")),
    "grf_truncated": (lambda r: _truncate(r / "Fz/s1/walk_grf.mot", 0.002), ("walk_grf.mot",)),
    "grf_zero_rows": (lambda r: _edit(r / "Fz/s1/walk_grf.mot", lambda h, lab, x: (h, lab, x[:0])),
                      ("walk_grf.mot", "no data rows")),
    "external_loads_not_xml": (lambda r: (r / "Fz/s1/walk_grf.xml").write_text("<ExternalLoads><objects>"),
                               ("walk_grf.xml", "xml")),
    "plate_assigned_to_no_foot": (_plate_to_no_foot, ("walk_grf.xml", "pelvis", "foot")),
    "plate_assigned_to_unknown_body": (_plate_to_unknown_body, ("walk_grf.xml", "no_such_body")),
    "model_without_feet": (_no_feet, ("model.osim", "no foot body")),
    "model_truncated": (lambda r: _truncate(r / "Fz/s1/model.osim", 0.3), ("model.osim", "xml")),
    "manifest_mass_zero": (lambda r: _manifest(r, _row(mass_kg="0")), ("trials.csv", "mass")),
    "manifest_mass_negative": (lambda r: _manifest(r, _row(mass_kg="-70")), ("trials.csv", "mass")),
    "manifest_mass_absurd": (lambda r: _manifest(r, _row(mass_kg="72600")), ("trials.csv", "mass")),
    "manifest_mass_nan": (lambda r: _manifest(r, _row(mass_kg="nan")), ("trials.csv", "mass")),
    "manifest_mass_not_a_number": (lambda r: _manifest(r, _row(mass_kg="heavy")), ("trials.csv", "mass_kg")),
    "manifest_height_absurd": (lambda r: _manifest(r, _row(height_m="180")), ("trials.csv", "height")),
    "manifest_missing_columns": (lambda r: _manifest(r, header="trial,category,grf"), ("trials.csv", "kinematics")),
    "manifest_unknown_file": (lambda r: _manifest(r, _row(kinematics="nope.mot")), ("nope.mot", "missing")),
    "manifest_duplicate_trial": (lambda r: _manifest(r, [ROW, ROW]), ("trials.csv", NAME, "twice")),
    "manifest_bad_trial_name": (lambda r: _manifest(r, _row(trial="walk1")), ("trials.csv", "DATASET/SUBJECT/TRIAL")),
    "manifest_empty": (lambda r: (r / "trials.csv").write_text(""), ("trials.csv",)),
    "manifest_forces_as_kinematics": (lambda r: _manifest(r, _row(kinematics="walk_grf.mot")),
                                      ("walk_grf.mot", "not coordinates of the model")),
    "empty_folder": (lambda r: [shutil.rmtree(r / "Fz"), (r / "trials.csv").unlink()], ("no trial",)),
}


@pytest.fixture
def import_folder(tmp_path) -> Path:
    """``root/`` with ``Fz/s1/{model.osim, walk_ik.mot, walk_grf.mot, walk_grf.xml}`` (copies of
    Gait2354 walk1) and a one-row ``trials.csv``; ``tmp_path/out/`` for the database."""
    if not GAIT.is_dir():
        pytest.skip(f"../shared/data not found at {DATA}")
    root = tmp_path / "root"
    d = root / "Fz" / "s1"
    d.mkdir(parents=True)
    for src, dst in (("subject01_simbody.osim", "model.osim"), ("subject01_walk1_ik.mot", "walk_ik.mot"),
                     ("subject01_walk1_grf.mot", "walk_grf.mot"), ("subject01_walk1_grf.xml", "walk_grf.xml")):
        shutil.copyfile(GAIT / src, d / dst)
    _manifest(root)
    (tmp_path / "out").mkdir()
    return root


@pytest.mark.shared
@pytest.mark.xdist_group(name="fuzz_import")
@pytest.mark.parametrize("case", list(IMPORT_CASES))
def test_import_refuses(import_folder, capsys, case):
    change, words = IMPORT_CASES[case]
    change(import_folder)
    out = import_folder.parent / "out"
    _refused(capsys, ["import", str(import_folder), "--db", str(out / "db.h5")], out, words)


@pytest.mark.shared
@pytest.mark.xdist_group(name="fuzz_import")
def test_import_refuses_into_a_broken_database(import_folder, capsys):
    """Adding to a file that is not a database (or one of another schema version) is refused,
    and that file is left as it was."""
    out = import_folder.parent / "out"
    (out / "db.h5").write_bytes(b"not hdf5 at all" * 100)
    _refused(capsys, ["import", str(import_folder), "--db", str(out / "db.h5")], out, ("db.h5", "not an hdf5"))


# ------------------------------------------------------------------------------------------------
# the database commands
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def small_db(tmp_path_factory) -> Path:
    """A valid two-subject database of the synthetic library (0.6 s walks), not preprocessed."""
    from ddid_jax.synth import write_valid_database

    p = tmp_path_factory.mktemp("db") / "small.h5"
    write_valid_database(p, ["SyntheticValid/s1/walk_slow", "SyntheticValid/s2/walk_slow"], duration_s=0.6)
    return p


def _truncated_db(src: Path, dst: Path) -> None:
    shutil.copyfile(src, dst)
    _truncate(dst, 0.5)


def _random_db(src: Path, dst: Path) -> None:
    dst.write_bytes(np.random.default_rng(0).bytes(20000))


def _version_db(src: Path, dst: Path) -> None:
    shutil.copyfile(src, dst)
    with h5py.File(dst, "r+") as f:
        f.attrs["version"] = np.int64(99)


def _foreign_h5(src: Path, dst: Path) -> None:
    with h5py.File(dst, "w") as f:
        f["x"] = np.arange(3)


def _empty_db(src: Path, dst: Path) -> None:
    from ddid_jax.io.database import write_database

    write_database(dst, [], [])


def _directory(src: Path, dst: Path) -> None:
    dst.mkdir()


DB_FILES = {
    # name: (how the file is made, words of the error line)
    "truncated": (_truncated_db, ("bad.h5",)),
    "random_bytes": (_random_db, ("bad.h5", "not an hdf5")),
    "other_schema_version": (_version_db, ("bad.h5", "version 99")),
    "foreign_hdf5": (_foreign_h5, ("bad.h5", "not a ddid_jax motion database")),
    "a_folder": (_directory, ("bad.h5", "directory")),
}


def _db_argv(command: str, db: Path, out: Path, trial: str = "SyntheticValid/s1/walk_slow") -> list[str]:
    return {
        "list": ["list", "--db", str(db)],
        "preprocess": ["preprocess", "--db", str(db), "--json", str(out / "p.json")],
        "solve": ["solve", "--db", str(db), "--trial", trial, "--method", "ko-badler", "--out", str(out / "s.h5")],
        "evaluate": ["evaluate", "--db", str(db), "--protocol", "leave-subject-out", "--methods", "ko-badler",
                     "--json", str(out / "e.json")],
        "edit": ["edit", "--db", str(db), "--trial", trial, "--friction", "0.2", "--out", str(out / "e.h5"),
                 "--json", str(out / "e.json")],
        "filter": ["filter", "--db", str(db), "--trial", trial, "--out", str(out / "f.h5"), "--json", str(out / "f.json")],
    }[command]


DB_COMMANDS = ("list", "preprocess", "solve", "evaluate", "edit", "filter")


@pytest.mark.parametrize("command", DB_COMMANDS)
@pytest.mark.parametrize("kind", list(DB_FILES))
def test_database_commands_refuse_broken_files(small_db, tmp_path, capsys, command, kind):
    make, words = DB_FILES[kind]
    bad = tmp_path / "bad.h5"
    make(small_db, bad)
    _refused(capsys, _db_argv(command, bad, tmp_path), tmp_path, words)


@pytest.mark.parametrize("command", DB_COMMANDS)
def test_database_commands_refuse_a_missing_file(tmp_path, capsys, command):
    _refused(capsys, _db_argv(command, tmp_path / "absent.h5", tmp_path), tmp_path, ("absent.h5", "no such file"))


@pytest.mark.parametrize("command", ["preprocess", "solve", "evaluate", "edit", "filter"])
def test_database_commands_refuse_an_empty_database(tmp_path, capsys, command):
    _empty_db(None, tmp_path / "empty.h5")
    _refused(capsys, _db_argv(command, tmp_path / "empty.h5", tmp_path), tmp_path, ("empty.h5", "no trial"))


@pytest.mark.parametrize("command", ["solve", "edit", "filter"])
def test_trial_commands_refuse_an_unknown_trial(small_db, tmp_path, capsys, command):
    db = tmp_path / "db.h5"
    shutil.copyfile(small_db, db)
    _refused(capsys, _db_argv(command, db, tmp_path, trial="SyntheticValid/s9/nope"), tmp_path,
             ("SyntheticValid/s9/nope", "no trial"))


@pytest.mark.parametrize("command", ["preprocess", "evaluate", "solve", "edit", "filter"])
def test_output_in_a_missing_folder_is_refused_before_any_work(small_db, tmp_path, capsys, command):
    db = tmp_path / "db.h5"
    shutil.copyfile(small_db, db)
    argv = _db_argv(command, db, tmp_path / "nowhere")
    _refused(capsys, argv, tmp_path, ("nowhere",))


def test_evaluate_refuses_unknown_trials_and_methods(small_db, tmp_path, capsys):
    db = tmp_path / "db.h5"
    shutil.copyfile(small_db, db)
    argv = _db_argv("evaluate", db, tmp_path)
    _refused(capsys, [*argv, "--trials", "SyntheticValid/s9/nope"], tmp_path, ("SyntheticValid/s9/nope",))
    _refused(capsys, [*argv[:-4], "--methods", "magic", "--json", str(tmp_path / "e.json")], tmp_path, ("magic",))
