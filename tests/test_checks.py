"""Kinematics-to-plate checks (ddid_jax.preprocess.checks) on the real development trials.

Trials are imported from ../shared/data with the package's importer. Plate-to-foot assignment
of the trials without an ExternalLoads file (Hamner2013, OpenCap) needs heel/toe points for
every frame; the importer gets them from a jitted MJX function that takes about a minute of
XLA compile per model on CPU, so here the same points come from ``checks.body_kinematics``
(MuJoCo C ``mj_kinematics``, the reference MJX is tested against in test_mjx_reference.py).
Synthetic cases are built from the real kinematics with a contact signal whose offset, mass
or missing support is known.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from ddid_jax.errors import InputError
from ddid_jax.io import importer
from ddid_jax.preprocess import checks as C

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
pytestmark = [
    pytest.mark.shared,
    pytest.mark.xdist_group(name="checks"),
    pytest.mark.skipif(not DATA.is_dir(), reason=f"../shared/data not found at {DATA}"),
]

TRIALS = (
    "Hamner2013_AddBiomechanics/subject01/run200",
    "Hamner2013_AddBiomechanics/subject01/run300",
    "OpenCap2023_Mocap/subject6/walking1",
    "OpenCap2023_Mocap/subject5/DJ1",
    "Sprint_JA1Gait35/JA1/JA1Gait35",
)
#: Required force from the COM (Taylor central differences) against MuJoCo's mj_inverse, N.
REQUIRED_FORCE_TOL_N = 0.01
#: README: Hamner2013 plates lag the kinematics by about one frame (7.5-12.5 ms).
HAMNER_LAG_MS = (6.0, 14.0)
#: Synthetic offsets must be recovered to this, ms (linear interpolation of a 100 Hz signal).
SYNTHETIC_OFFSET_TOL_MS = 0.5


def _host_foot_segments(model, q):
    z = np.zeros_like(q)
    return C.body_kinematics(model, q, z, z).foot_points


@pytest.fixture(scope="module")
def dev():
    """name -> (model, trial, stated mass) for TRIALS, imported from ../shared/data."""
    found, _ = importer.discover_trials(DATA)
    files = {f.name: f for f in found}
    missing = [n for n in TRIALS if n not in files]
    if missing:
        pytest.skip(f"trials missing from {DATA}: {missing}")
    cache = importer.ModelCache()
    out = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(importer, "foot_segments_sequence", _host_foot_segments)
        for name in TRIALS:
            tf = files[name]
            model = cache.get(tf.model)
            trial, _ = importer.import_trial(tf, model)
            out[name] = (model, trial, tf.mass_kg if tf.mass_kg is not None else model.mass)
    return out


@pytest.fixture(scope="module")
def checked(dev):
    return {n: C.check_trial(m, t, mass_kg=mass) for n, (m, t, mass) in dev.items()}


# ------------------------------------------------------------------------------------------------
# Required force
# ------------------------------------------------------------------------------------------------
def test_required_force_equals_mujoco_inverse_root_rows(dev):
    """m (a_com - g) = the root translation rows of MuJoCo's inverse dynamics without contact."""
    model, trial, _ = dev["OpenCap2023_Mocap/subject6/walking1"]
    frames = np.array([20, 60, 100])
    kin = C.body_kinematics(model, trial.q[frames], trial.qd[frames], trial.qdd[frames])
    lift = jax.vmap(model.cmap.lift)
    qpos, qvel, qacc = map(np.asarray, lift(*(jnp.asarray(x[frames]) for x in (trial.q, trial.qd, trial.qdd))))
    m = model.mj_model
    d = mujoco.MjData(m)
    slides = [
        j for j in range(m.njnt)
        if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE and m.body_parentid[m.jnt_bodyid[j]] == 0
    ]
    assert len(slides) == 3
    for k in range(frames.size):
        d.qpos[:], d.qvel[:], d.qacc[:] = qpos[k], qvel[k], qacc[k]
        mujoco.mj_inverse(m, d)
        assert d.ncon == 0
        for j in slides:
            ours = kin.required_force[k] @ d.xaxis[j]
            assert abs(d.qfrc_inverse[m.jnt_dofadr[j]] - ours) < REQUIRED_FORCE_TOL_N


# ------------------------------------------------------------------------------------------------
# 1. Time alignment
# ------------------------------------------------------------------------------------------------
def test_hamner2013_plates_lag_about_one_frame(checked):
    for name in TRIALS[:2]:
        a = checked[name].alignment
        assert HAMNER_LAG_MS[0] < a.offset_ms < HAMNER_LAG_MS[1], (name, a.offset_ms)
        assert not a.at_bound and a.offset_se_ms < 2.0
        # correcting the offset lowers the kinematics-to-plate disagreement, by >= 15 %
        assert a.rms_after_pct_bw < 0.85 * a.rms_before_pct_bw, (name, a)
        assert a.source == "chi_raw" and a.frames_used > 150


def test_correction_never_raises_disagreement(checked):
    for name, c in checked.items():
        a = c.alignment
        assert np.isfinite(a.offset_s) and abs(a.offset_s) <= C.CheckOptions().search_s
        assert a.rms_after_pct_bw <= a.rms_before_pct_bw + 1e-9, name


def _synthetic_measured(trial, force, foot=0):
    """chi with ``force`` (T, 3) on one foot at a fixed COP, no raw-rate copy (source = chi)."""
    chi = np.zeros_like(trial.chi)
    chi[:, foot, :3] = force
    chi[:, foot, 3] = 0.3
    chi[:, foot, 4] = 0.1
    loaded = force[:, 1] > 20.0
    chi[~loaded, foot] = 0.0
    contact = np.zeros_like(trial.contact)
    contact[:, foot] = loaded
    derived = {k: v for k, v in trial.derived.items() if k not in ("chi_raw", "time_raw")}
    return dataclasses.replace(
        trial, chi=chi, contact=contact, measured=np.ones_like(trial.measured), derived=derived
    )


@pytest.mark.parametrize("lag_ms", [-6.0, 3.5, 9.0])
def test_synthetic_lag_is_recovered(dev, lag_ms):
    """Plates carrying exactly the required force, delayed by a known lag."""
    model, trial, _ = dev["Hamner2013_AddBiomechanics/subject01/run200"]
    kin = C.body_kinematics(model, trial.q, trial.qd, trial.qdd)
    t = trial.time
    F = kin.required_force
    delayed = np.stack([np.interp(t - 1e-3 * lag_ms, t, F[:, k]) for k in range(3)], axis=1)
    synth = _synthetic_measured(trial, np.maximum(delayed, [-np.inf, 0.0, -np.inf]))
    c = C.check_trial(model, synth)
    a = c.alignment
    assert abs(a.offset_ms - lag_ms) < SYNTHETIC_OFFSET_TOL_MS
    # the estimated correction is as good as the true one (what is left: flight-phase
    # clipping at 0 N, the 20 N threshold, interpolating twice)
    exact = C.shift_chi(synth, 1e-3 * lag_ms).chi[..., :3].sum(axis=1)
    ok = c.usable & ~c.glitches
    floor = np.sqrt(np.mean(np.sum((F[ok] - exact[ok]) ** 2, axis=-1))) / (model.mass * C.G) * 100
    assert a.rms_after_pct_bw <= floor * 1.01 + 1e-9
    assert a.rms_after_pct_bw < 0.8 * a.rms_before_pct_bw


def test_shift_chi_interpolates_wrench_not_cop(dev):
    model, trial, _ = dev["OpenCap2023_Mocap/subject6/walking1"]
    zero = C.shift_chi(trial, 0.0)
    loaded = trial.contact
    np.testing.assert_allclose(zero.chi[..., :3], trial.chi[..., :3], atol=1e-6)
    np.testing.assert_allclose(zero.chi[loaded][:, 3:], trial.chi[loaded][:, 3:], atol=1e-6)
    assert zero.valid.all()
    # half a frame before touch-down the COP is the loaded sample's, not dragged to the origin
    f = 1
    td = int(np.flatnonzero(np.diff(loaded[:, f].astype(int)) == 1)[0]) + 1
    synth = trial.chi.copy()
    synth[td, f, 3:5] = (0.8, -0.2)
    synth[td - 1, f] = 0.0
    big = np.maximum(synth[td, f, 1], 500.0)
    synth[td, f, :3] = (0.0, big, 0.0)
    synth[td, f, 5] = 0.0
    t2 = dataclasses.replace(trial, chi=synth, derived={})
    half = C.shift_chi(t2, -0.005, threshold_n=1.0)
    np.testing.assert_allclose(half.chi[td, f, 1], 0.5 * big, rtol=1e-9)
    np.testing.assert_allclose(half.chi[td, f, 3:5], (0.8, -0.2), atol=1e-9)
    # shifting by exactly one frame of the 100 Hz base moves the signal by one frame
    one = C.shift_chi(t2, 0.01)
    np.testing.assert_allclose(one.chi[:-1, :, :3], synth[1:, :, :3], atol=1e-6)
    assert not one.valid[-1] and one.valid[:-1].all()


# ------------------------------------------------------------------------------------------------
# 2. Mass
# ------------------------------------------------------------------------------------------------
def test_opencap_subject6_mass_is_flagged_low(checked):
    m = checked["OpenCap2023_Mocap/subject6/walking1"].mass
    assert m.reliable and m.flagged
    assert 1.05 < m.ratio < 1.09  # README: model mass about 7 % low
    lines = C.format_report(list(checked.values()))
    assert any(line.startswith("mass: OpenCap2023_Mocap/subject6:") and "low" in line for line in lines)
    assert not any(line.startswith("mass: Hamner2013_AddBiomechanics/subject01") for line in lines)


def test_hamner2013_mass_agrees_and_sprint_is_untrusted(checked):
    for name in TRIALS[:2]:
        m = checked[name].mass
        assert abs(m.ratio - 1.0) < 0.03 and not m.flagged and m.window_s[1] - m.window_s[0] > 1.5
    ja1 = checked["Sprint_JA1Gait35/JA1/JA1Gait35"].mass
    assert not ja1.reliable and not ja1.flagged


def test_mass_ratio_scales_with_the_plates(dev, checked):
    model, trial, mass = dev["Hamner2013_AddBiomechanics/subject01/run200"]
    chi = trial.chi.copy()
    chi[..., [0, 1, 2, 5]] *= 1.05
    c = C.check_trial(model, dataclasses.replace(trial, chi=chi), mass_kg=mass)
    base = checked["Hamner2013_AddBiomechanics/subject01/run200"].mass
    assert c.mass.ratio == pytest.approx(1.05 * base.ratio, rel=1e-9)
    assert c.mass.flagged


# ------------------------------------------------------------------------------------------------
# 3. Off-plate support
# ------------------------------------------------------------------------------------------------
def test_opencap_subject6_first_left_step_is_off_the_plates(checked):
    c = checked["OpenCap2023_Mocap/subject6/walking1"]
    r, l = c.support.counts
    assert r == 0 and 8 <= l <= 16
    assert c.unmeasured_support[:8, 1].all()  # left foot pushing off outside the plates
    assert not c.measured[:8, 1].any() and c.measured[:, 0].all()
    assert not c.usable[: l + C.CheckOptions().guard_frames].any()


def test_ja1_left_step_off_the_plates(checked):
    c = checked["Sprint_JA1Gait35/JA1/JA1Gait35"]
    left = np.flatnonzero(c.unmeasured_support[:, 1])
    assert c.support.counts[0] == 0
    assert left.size >= 8 and left.min() >= 10 and left.max() <= 22  # stance at about 0.11-0.21 s


def test_treadmill_and_flight_have_no_unmeasured_support(checked):
    for name in TRIALS[:2] + ("OpenCap2023_Mocap/subject5/DJ1",):
        assert checked[name].support.counts == (0, 0), name


def test_dj1_starts_after_the_box_and_its_ik_flips_are_found(dev, checked):
    """DJ1's kinematics begin with the feet already 0.4 m up and falling: no box support."""
    c = checked["OpenCap2023_Mocap/subject5/DJ1"]
    assert (c.support.foot_height_m[:10] > 0.3).all()
    times = {round(t, 2) for t, _ in c.glitch_list}
    assert any(abs(t - 1.46) <= 0.02 for t in times) and any(abs(t - 1.82) <= 0.02 for t in times)
    # README: single-frame flips of the arms and pelvis
    assert {n.split("_")[0] for _, n in c.glitch_list} <= {"arm", "pro", "elbow", "lumbar", "pelvis"}
    for name in TRIALS[:3]:
        assert checked[name].glitch_list == (), name


def test_box_phase_is_found_by_the_force_deficit(dev):
    """Put a 0.4 m box beside the plates under a single-stance phase: move the body there (up
    0.4 m, 1.5 m to the side of the walkway) and remove its force.

    Only ``q`` is changed (``qd``, ``qdd`` unchanged), so the motion's required force is the
    real one while the feet are far above the floor. The same box where the plates measured
    (only lifted) is not off-plate support: the kinematics show no foot off the plates' area.
    """
    model, trial, mass = dev["OpenCap2023_Mocap/subject6/walking1"]
    box = slice(20, 50)  # right foot alone on the ground
    assert trial.contact[box, 0].all() and not trial.contact[box, 1].any()
    names = list(model.coordinate_names)
    chi = trial.chi.copy()
    chi[box] = 0.0
    contact = trial.contact.copy()
    contact[box] = False
    for shift, found in ((1.5, True), (0.0, False)):
        q = trial.q.copy()
        q[box, names.index("pelvis_ty")] += 0.4
        q[box, names.index("pelvis_tz")] += shift
        lifted = dataclasses.replace(trial, q=q, chi=chi, contact=contact, derived={})
        c = C.check_trial(model, lifted, mass_kg=mass)
        s = c.support
        assert not s.by_kinematics[box].any()  # the feet are nowhere near the floor
        if found:
            assert s.off_measured_area[box, 0].all()
            assert s.by_deficit[box, 0].sum() >= 25 and not s.by_deficit[box, 1].any()
            assert c.unmeasured_support[box, 0].sum() >= 25
        else:  # over the plates' measured area: a force deficit alone is no evidence
            assert not s.off_measured_area[box, 0].any()
            assert not c.unmeasured_support[box].any() and s.unexplained_deficit[box].sum() >= 25


# ------------------------------------------------------------------------------------------------
# Report and errors
# ------------------------------------------------------------------------------------------------
def test_format_report_has_one_line_per_trial(checked):
    lines = C.format_report(list(checked.values()))
    assert lines[0].split()[:2] == ["trial", "offset_ms"]
    body = [line for line in lines[1:] if not line.startswith("mass:")]
    assert [line.split()[0] for line in body] == list(checked)
    assert C.format_report(checked[TRIALS[0]])[1].split()[0] == TRIALS[0]


def test_check_trial_names_a_mismatched_model(dev):
    model, _, _ = dev["Hamner2013_AddBiomechanics/subject01/run200"]
    _, other, _ = dev["OpenCap2023_Mocap/subject6/walking1"]
    with pytest.raises(InputError, match="walking1"):
        C.check_trial(model, other)
