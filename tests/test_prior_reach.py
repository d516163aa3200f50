"""A prior from a database that holds a coordinate still, asked about a motion that moves it
(issue 21): the feature is left out instead of amplified, frames beyond the database's reach
are reported, and the forces stay those of the motion (a prior of the package's own synthetic
walks once gave 30 x body weight here)."""

from __future__ import annotations

import numpy as np
import pytest

from ddid_jax.io.database import MotionDatabase
from ddid_jax.prior import features as ft
from ddid_jax.prior.database import PriorDatabase, contact_labels
from ddid_jax.prior.features import shared_layout
from ddid_jax.solver.solve import CLIP_REACH, CLIP_WEIGHT_MIN, OUT_OF_REACH, reach_weights, solve_clip
from ddid_jax.synth.library import write_valid_database

QUIET = "arm_rot_r"  # held still in every synthetic motion
TEST_TRIAL = "SyntheticValid/s4/walk_slow"


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    path = tmp_path_factory.mktemp("prior_reach") / "walks.h5"
    write_valid_database(path, trials=["walk"], duration_s=1.0)
    return path, PriorDatabase.from_database(path)


def _moved(trial, amplitude: float = 0.6):
    """The trial with ``QUIET`` swinging through +-amplitude rad at 1 Hz (exact derivatives)."""
    j = list(trial.coordinate_names).index(QUIET)
    t = np.arange(trial.n_frames) / trial.fps
    w = 2 * np.pi
    q, qd, qdd = (np.array(x, float) for x in (trial.q, trial.qd, trial.qdd))
    q[:, j] += amplitude * np.sin(w * t)
    qd[:, j] += amplitude * w * np.cos(w * t)
    qdd[:, j] -= amplitude * w * w * np.sin(w * t)
    return q, qd, qdd


@pytest.mark.slow
def test_quiet_coordinate_is_left_out_not_amplified(synthetic):
    path, pdb = synthetic
    with MotionDatabase(path) as db:
        trial = db.trial(TEST_TRIAL)
        subject = db.subject(trial.subject)
    model = pdb.models[trial.subject]
    layout = shared_layout(list(pdb.models.values()))
    prior = pdb.select(layout, keep=lambda r: r.subject != trial.subject)
    names = dict(zip(prior.feature_names, prior.active))
    assert QUIET in names and not names[QUIET], "a coordinate the database holds still must be left out"
    assert names["knee_angle_r"] and names["hip_flexion_r"]

    q, qd, qdd = _moved(trial)
    scales = ft.body_scales(model, subject.height_m)
    tf = ft.trial_features(model, q, qd, qdd, trial.fps, scales)
    z = prior.standardize_kinematics(ft.kinematic_features(tf, layout, q, qd, qdd))
    assert np.isfinite(z).all() and np.abs(z).max() < 1e3, f"standardised query features reach {np.abs(z).max():.3g}"

    contact = contact_labels(trial)
    base = solve_clip(model, trial.q, trial.qd, trial.qdd, trial.fps, contact, trial.cop_height, prior,
                      height_m=subject.height_m)
    moved = solve_clip(model, q, qd, qdd, trial.fps, contact, trial.cop_height, prior, height_m=subject.height_m)
    assert QUIET in moved.left_out_features
    # another synthetic subject's walk is within the database's reach: the prior keeps its full weight
    assert np.median(base.query_distance) < CLIP_REACH and np.all(base.clip_prior_weight == 1.0)
    assert moved.query_distance.shape == (trial.n_frames,) and np.isfinite(moved.query_distance).all()
    bw = model.mass * 9.80665
    # the arm's swing changes the contact little; what the prior says about the arm is nothing
    diff = np.linalg.norm(moved.chi[..., :3] - base.chi[..., :3], axis=-1).mean() / model.mass
    total = moved.chi[..., 1].sum(1) / bw
    assert diff < 0.5, f"moving a quiet arm coordinate changed the forces by {diff:.3g} N/kg"
    assert total.max() < 2.5, f"vertical force reached {total.max():.3g} body weights"
    print(f"force change {diff:.3f} N/kg, peak vertical {total.max():.2f} BW, "
          f"query distance max {moved.query_distance.max():.2f}, out of reach {int(moved.out_of_reach.sum())}")


def test_reach_weights_fall_only_beyond_reach():
    near = np.full(50, 0.5 * CLIP_REACH)
    frame, clip = reach_weights(near)
    assert clip == 1.0 and np.all(frame == 1.0)
    # a few far frames: only they lose weight, the clip as a whole keeps it
    mixed = near.copy()
    mixed[:5] = 2 * OUT_OF_REACH
    frame, clip = reach_weights(mixed)
    assert clip == 1.0 and np.all(frame[:5] < 0.1) and np.all(frame[5:] == 1.0)
    # a clip unlike the database throughout: every frame's weight falls, the farther the lower
    w = [reach_weights(np.full(50, k * CLIP_REACH))[1] for k in (1.2, 1.4, 1.6)]
    assert 1.0 > w[0] > w[1] > w[2] > CLIP_WEIGHT_MIN
    # ... but never below the floor: the prior does not fall silent
    assert reach_weights(np.full(50, 100 * CLIP_REACH))[1] == CLIP_WEIGHT_MIN
