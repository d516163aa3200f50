"""``ddid estimate`` (issue 20): a user's model and kinematics alone in, forces and torques out.

On motion the project makes itself (a library walk of the 44-DOF body written as a ``.mot``):
the floor from the feet, the whole command with its files, and one clear error line with
nothing written for each kind of bad input."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from ddid_jax import cli
from ddid_jax.contact import LAB_FLOOR_TOLERANCE, floor_height_from_kinematics, labels_from_kinematics
from ddid_jax.errors import InputError
from ddid_jax.io.tables import read_kinematics, write_kinematics
from ddid_jax.model.skeleton import skeleton44
from ddid_jax.synth.library import load_library

TRIAL = "SyntheticValid/s2/walk_slow"
pytestmark = pytest.mark.xdist_group(name="skeleton44")


@pytest.fixture(scope="module")
def walk():
    v, a = load_library()[TRIAL]
    model = skeleton44(float(a["height_m"]), float(a["mass_kg"]))
    qd, _ = v.derivatives()
    return model, v, qd, float(a["height_m"]), float(a["mass_kg"])


def _mot(path: Path, model, q, fps, extra: dict[str, np.ndarray] | None = None) -> Path:
    """The motion as a user's .mot (degrees), with ``extra`` columns the model does not have."""
    rotational = [n for n, k in zip(model.coordinate_names, model.coordinate_kinds) if k == "rotational"]
    cols = list(model.coordinate_names) + list(extra or {})
    data = np.column_stack([q, *(extra or {}).values()]) if extra else q
    return write_kinematics(path, np.arange(q.shape[0]) / fps, cols, data, rotational, name="walk")


def test_floor_from_the_feet(walk):
    model, v, qd, _, _ = walk
    contact = labels_from_kinematics(model, v.q, qd, v.fps)
    on_floor = floor_height_from_kinematics(model, v.q, qd, v.fps, contact)
    assert on_floor.source == "ground-plane" and on_floor.height_m == 0.0
    assert abs(on_floor.feet_height_m) < 0.02, "the 44-DOF body's contact points are on its soles"
    # the same walk on a platform 0.5 m up: the floor follows the feet
    up = model.up_axis
    ty = list(model.coordinate_names).index("pelvis_ty")
    assert up == 1
    raised = v.q.copy()
    raised[:, ty] += 0.5
    high = floor_height_from_kinematics(model, raised, qd, v.fps, contact)
    assert high.source == "feet" and abs(high.height_m - 0.5) < 0.04
    assert abs(high.feet_height_m - on_floor.feet_height_m - 0.5) < 1e-9
    assert 0.5 > LAB_FLOOR_TOLERANCE
    given = floor_height_from_kinematics(model, raised, qd, v.fps, contact, given=0.47)
    assert given.source == "given" and given.height_m == 0.47


def _run(tmp_path: Path, *args: str) -> tuple[int, Path]:
    out = tmp_path / "out"
    out.mkdir(exist_ok=True)
    rc = cli.main(["estimate", *args, "--out", str(out / "r.h5"), "--json", str(out / "r.json"),
                   "--report", str(out / "report")])
    return rc, out


def test_estimate_command_writes_forces_torques_and_report(walk, tmp_path):
    model, v, _, height, mass = walk
    mot = _mot(tmp_path / "walk.mot", model, v.q, v.fps)
    rc, out = _run(tmp_path, "--model", "skeleton44", "--height", str(height), "--mass", str(mass),
                   "--kinematics", str(mot), "--method", "ko-badler", "--category", "walk")
    assert rc == 0
    s = json.loads((out / "r.json").read_text())
    assert s["method"] == "ko-badler" and s["floor_source"] == "ground-plane" and not s["scored"]
    assert min(s["contact_frames"].values()) > 10
    with h5py.File(out / "r.h5") as f:
        force, cop, tau = f["force"][()], f["cop"][()], f["tau"][()]
        assert force.shape == (s["frames"], 2, 3) and cop.shape == force.shape and tau.shape[0] == s["frames"]
        assert f["contact"].shape == (s["frames"], 2) and f.attrs["floor_source"] == "ground-plane"
    # the vertical force carries the body over the clip (the walk is physically valid)
    mean_fy = force[..., 1].sum(1).mean() / (mass * 9.80665)
    assert 0.9 < mean_fy < 1.1, f"mean vertical force {mean_fy:.3f} BW"
    # the COP lies on the floor, under the foot that is loaded
    loaded = force[..., 1] > 20.0
    assert np.allclose(cop[..., 1][loaded], 0.0)
    assert (out / "report" / "report.md").is_file() and (out / "report" / "estimate.png").is_file()


def _error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ddid: error: "), err
    return err[0]


def test_bad_input_one_line_nothing_written(walk, tmp_path, capsys):
    model, v, qd, height, mass = walk
    base = ["--model", "skeleton44", "--height", str(height), "--mass", str(mass), "--method", "ko-badler"]

    def refused(name: str, *args: str) -> str:
        d = tmp_path / name
        d.mkdir()
        rc, out = _run(d, *args)
        assert rc == 2
        assert list(out.iterdir()) == [], f"{name}: something was written: {list(out.iterdir())}"
        return _error_line(capsys)

    # a motion column the model lacks
    mot = _mot(tmp_path / "extra.mot", model, v.q, v.fps, {"wing_flap": np.zeros(v.q.shape[0])})
    assert "wing_flap" in refused("extra", *base, "--kinematics", str(mot))
    # no detectable contact: the whole body rises at 1 m/s, no foot is ever at rest
    ty = list(model.coordinate_names).index("pelvis_ty")
    flying = v.q.copy()
    flying[:, ty] += np.arange(v.q.shape[0]) / v.fps
    mot = _mot(tmp_path / "flying.mot", model, flying, v.fps)
    assert "no foot contact" in refused("flying", *base, "--kinematics", str(mot))
    # a negative mass; the 44-DOF body without a mass
    mot = _mot(tmp_path / "walk.mot", model, v.q, v.fps)
    assert "mass" in refused("negative", "--model", "skeleton44", "--height", str(height), "--mass", "-70",
                             "--kinematics", str(mot))
    assert "--mass" in refused("massless", "--model", "skeleton44", "--height", str(height), "--kinematics", str(mot))
    # a model with no recognisable feet
    osim = tmp_path / "nofeet.osim"
    osim.write_text("""<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000"><Model name="tiny"><Ground name="ground"/><gravity>0 -9.80665 0</gravity>
<BodySet name="bodyset"><objects><Body name="pelvis"><mass>10</mass><mass_center>0 0 0</mass_center>
<inertia>1 1 1 0 0 0</inertia></Body></objects></BodySet><JointSet name="jointset"><objects>
<GimbalJoint name="ground_pelvis"><socket_parent_frame>/ground</socket_parent_frame>
<socket_child_frame>/bodyset/pelvis</socket_child_frame><coordinates><Coordinate name="a"/><Coordinate name="b"/>
<Coordinate name="c"/></coordinates></GimbalJoint></objects></JointSet></Model></OpenSimDocument>
""")
    assert "no foot body" in refused("nofeet", "--model", str(osim), "--kinematics", str(mot), "--mass", "70")
    # a missing motion file
    assert "kinematics" in refused("missing", *base, "--kinematics", str(tmp_path / "nope.mot"))


def test_api_load_trial_without_plates_finds_the_floor(walk, tmp_path):
    import ddid_jax

    model, v, _, _, _ = walk
    mot = _mot(tmp_path / "walk.mot", model, v.q, v.fps)
    trial = ddid_jax.load_trial(model, mot, category="walk")
    assert trial.floor is not None and trial.floor.source == "ground-plane"
    assert np.all(trial.cop_height == 0.0) and not trial.has_measured_contact
    with pytest.raises(InputError, match="floor_height_m goes with a trial without force plates"):
        ddid_jax.load_trial(model, mot, mot, floor_height_m=0.0)


def test_write_kinematics_round_trips(walk, tmp_path):
    model, v, _, _, _ = walk
    rotational = [n for n, k in zip(model.coordinate_names, model.coordinate_kinds) if k == "rotational"]
    path = _mot(tmp_path / "walk.mot", model, v.q, v.fps)
    table = read_kinematics(path, rotational)
    assert list(table.columns) == list(model.coordinate_names) and table.header["converted_from_degrees"]
    np.testing.assert_allclose(table.data, v.q, rtol=0, atol=1e-12)


def test_a_long_clip_in_segments_is_solved_as_in_one_pass(tmp_path, monkeypatch):
    """A clip longer than ``SEGMENT_FRAMES`` is solved segment by segment (bounded memory):
    here a 5 s walk (500 frames) with the segment length made 360 frames (two segments of whole
    windows) gives the one-pass answer."""
    from ddid_jax.estimate import estimate_kinematics
    from ddid_jax.io.importer import write_trial_kinematics
    from ddid_jax.solver import solve as solve_mod
    from ddid_jax.synth import synthesize_walk

    model = skeleton44(1.75, 70.0)
    t, q = synthesize_walk(model, 5.0, 100.0)
    mot = write_trial_kinematics(tmp_path / "walk5s.mot", model, t, q, name="walk5s")
    one = estimate_kinematics(model, mot, mass_kg=70.0, height_m=1.75, category="walk")
    n = one.estimate.chi.shape[0]
    starts = solve_mod.window_starts(n)
    monkeypatch.setattr(solve_mod, "SEGMENT_FRAMES", 360)
    assert len(solve_mod.segments(starts, n)) >= 2
    seg = estimate_kinematics(model, mot, mass_kg=70.0, height_m=1.75, category="walk")
    bw = 70.0 * 9.80665
    np.testing.assert_allclose(seg.estimate.chi[..., :3], one.estimate.chi[..., :3], atol=1e-6 * bw)
    np.testing.assert_allclose(seg.estimate.tau, one.estimate.tau, atol=1e-6 * bw)
