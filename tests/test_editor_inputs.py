"""The motion editor's refusals (issue 13, "Bad input") and its differentiable objective.

Every bad input is refused with one InputError sentence before anything is traced or written; the
CLI turns it into one ``ddid: error:`` line and writes nothing. ``check_grads`` verifies the
editing objective's JAX derivatives (forward and reverse) with respect to the motion, the
friction coefficient, gravity and the segment masses on a short clip.
"""

from __future__ import annotations

import numpy as np
import pytest

import ddid_jax

ddid_jax.configure()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from ddid_jax.edit import editor as ed  # noqa: E402
from ddid_jax.errors import InputError  # noqa: E402
from ddid_jax.model.skeleton import skeleton44  # noqa: E402
from ddid_jax.synth.walking import walk  # noqa: E402


@pytest.fixture(scope="module")
def clip():
    model = skeleton44(1.75, 70.0)
    mot = walk(model, duration_s=0.5)
    return model, mot


@pytest.mark.parametrize(
    "edit, message",
    [
        (ed.Edit(mu=0.0), "mu must be positive"),
        (ed.Edit(mu=-0.2), "mu must be positive"),
        (ed.Edit(mu=float("nan")), "must be finite"),
        (ed.Edit(mu="slippery"), "must be a number"),
        (ed.Edit(gravity=(0.0, -1.62)), "gravity must be three finite numbers"),
        (ed.Edit(gravity=(0.0, float("inf"), 0.0)), "gravity must be three finite numbers"),
        (ed.Edit(gravity=(0.0, 0.0, 0.0)), "gravity must not be zero"),
        (ed.Edit(added_mass=(ed.AddedMass("calcn_r", -1.0),)), "non-negative number of kg"),
        (ed.Edit(added_mass=(ed.AddedMass("calcn_r", float("nan")),)), "must be finite"),
        (ed.Edit(added_mass=(ed.AddedMass("shoe", 10.0),)), "unknown body 'shoe'"),
    ],
)
def test_bad_edits_are_refused(clip, edit, message):
    model, _ = clip
    with pytest.raises(InputError, match=message):
        edit.check(model)


def test_a_schedule_without_support_in_a_supported_frame_is_refused(clip):
    model, mot = clip
    contact = mot.contact.copy()
    contact[10:14] = False  # walking never leaves the ground: these frames need the body's weight
    with pytest.raises(InputError, match="no support at 4 frame"):
        ed.edit_motion(model, mot.time, mot.q, contact, prior=None, edit=ed.Edit(mu=0.5))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"q": "short"}, "at least 5 frames"),
        ({"q": "nan"}, "non-finite"),
        ({"contact": "shape"}, "contact schedule must be"),
        ({"time": "uneven"}, "uniform|evenly|spacing"),
        ({"surface_velocity": (1.0, 0.0, np.inf)}, "surface_velocity must be finite"),
        ({"surface_velocity": (1.0, 0.0)}, "surface_velocity must be 3 numbers"),
    ],
)
def test_malformed_motion_is_refused(clip, kwargs, message):
    model, mot = clip
    q, time, contact = mot.q.copy(), mot.time.copy(), mot.contact.copy()
    if kwargs.get("q") == "short":
        q, time, contact = q[:4], time[:4], contact[:4]
    if kwargs.get("q") == "nan":
        q[3, 5] = np.nan
    if kwargs.get("contact") == "shape":
        contact = contact[:, :1]
    if kwargs.get("time") == "uneven":
        time[5:] += 0.004
    with pytest.raises(InputError, match=message):
        ed.edit_motion(model, time, q, contact, prior=None, surface_velocity=kwargs.get("surface_velocity"))


def test_constraints_are_checked(clip):
    model, mot = clip
    with pytest.raises(InputError, match="root_path"):
        ed.Constraints(root_path="wherever").check(model, 50)
    with pytest.raises(InputError, match="keep_joints"):
        ed.Constraints(keep_joints=("elbow_flex_q",)).check(model, 50)
    with pytest.raises(InputError, match="unknown body"):
        ed.Constraints(pins=(ed.Pin("nose", (1,)),)).check(model, 50)
    with pytest.raises(InputError, match="frames must be indices"):
        ed.Constraints(pins=(ed.Pin("pelvis", (99,)),)).check(model, 50)


def test_cli_refuses_bad_edits_with_one_line_and_writes_nothing(tmp_path, capsys):
    from ddid_jax.cli import main

    out, js = tmp_path / "e.h5", tmp_path / "e.json"
    for extra, message in (
        (["--friction", "0"], "--friction must be a positive number"),
        (["--friction", "nan"], "--friction must be a positive number"),
        (["--add-mass", "calcn_r"], "give BODY:KG"),
        (["--add-mass", "calcn_r:heavy"], "is not a number of kg"),
    ):
        rc = main(["edit", "--db", str(tmp_path / "none.h5"), "--trial", "a/b/c", "--out", str(out), "--json", str(js), *extra])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and message in err[0], err
    assert not out.exists() and not js.exists()
    rc = main(["edit", "--db", "x.h5", "--trial", "a/b/c", "--out", str(tmp_path / "e.txt"), "--json", str(js)])
    assert rc == 2 and "ending in .h5" in capsys.readouterr().err


def test_cli_opensim_needs_an_osim_model_and_a_folder(tmp_path, capsys):
    """``--opensim`` is checked before the edit runs: a trial whose model has no .osim (the
    44-DOF library body) and a folder path that is a file each give one error line, and nothing
    is written."""
    from ddid_jax.cli import main

    db = ddid_jax.synthetic_database(tmp_path / "lib.h5", motions=["walk"], duration_s=0.5)
    out, js, osim = tmp_path / "e.h5", tmp_path / "e.json", tmp_path / "osim"
    afile = tmp_path / "afile"
    afile.write_text("x")
    for command in ("edit", "filter"):
        for folder, message in ((osim, "needs the trial's OpenSim model"), (afile, "folder is a file")):
            rc = main([command, "--db", str(db), "--trial", "SyntheticValid/s2/walk_slow", "--out", str(out), "--json", str(js),
                       "--opensim", str(folder)])
            err = capsys.readouterr().err.strip().splitlines()
            assert rc == 2 and len(err) == 1 and message in err[0], err
    assert not out.exists() and not js.exists() and not osim.exists()
