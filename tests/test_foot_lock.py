"""Foot skate corruption, the foot-lock baseline and the leg IK (ddid_jax.edit.foot_lock).

One clean 2 s, 100 fps walk of the 44-DOF body (planted feet that roll without sliding), its
kinematic contact labels, and every corrupted / locked motion are computed once per module: the
leg IK and the contact-point kinematics compile once each.
"""

from __future__ import annotations

import numpy as np
import pytest

import ddid_jax

ddid_jax.configure()

from ddid_jax.contact import labels_from_kinematics  # noqa: E402
from ddid_jax.edit import foot_lock as fl  # noqa: E402
from ddid_jax.errors import InputError  # noqa: E402
from ddid_jax.kinematics import finite_differences, true_runs  # noqa: E402
from ddid_jax.model.skeleton import skeleton44  # noqa: E402
from ddid_jax.synth.walking import walk  # noqa: E402

FPS = 100.0
DRIFT = (0.02, 0.05)


@pytest.fixture(scope="module")
def case():
    model = skeleton44(1.75, 70.0)
    q = walk(model, duration_s=2.0, fps=FPS).q
    qd, _ = finite_differences(q, 1.0 / FPS)
    contact = labels_from_kinematics(model, q, qd, FPS)
    skated = fl.add_foot_skate(model, q, contact, seed=0, drift_m=DRIFT, fps=FPS)
    return {
        "model": model,
        "q": q,
        "contact": contact,
        "skated": skated,
        "skated_again": fl.add_foot_skate(model, q, contact, seed=0, drift_m=DRIFT, fps=FPS),
        "skated_other": fl.add_foot_skate(model, q, contact, seed=1, drift_m=DRIFT, fps=FPS),
        "drift_only": fl.add_foot_skate(model, q, contact, seed=0, drift_m=DRIFT, pose_noise_deg=0.0, fps=FPS),
        "locked": fl.foot_lock(model, skated, contact, fps=FPS),
    }


def joint_rms_deg(model, a, b) -> float:
    cols = [i for i in range(model.nc) if i not in model.root_index]
    return float(np.rad2deg(np.sqrt(np.mean((a[:, cols] - b[:, cols]) ** 2))))


def test_skate_is_seeded(case):
    assert np.array_equal(case["skated"], case["skated_again"])
    assert np.abs(case["skated"] - case["skated_other"]).max() > np.deg2rad(0.2)
    # pose noise: 0.5 deg RMS on every non-root coordinate, the root untouched
    noise = case["skated"] - case["drift_only"]
    root = list(case["model"].root_index)
    assert np.abs(noise[:, root]).max() == 0.0
    assert np.rad2deg(np.sqrt(np.mean(np.delete(noise, root, axis=1) ** 2))) == pytest.approx(fl.POSE_NOISE_DEG, rel=1e-6)
    assert np.abs(case["drift_only"][:, root] - case["q"][:, root]).max() == 0.0  # the pelvis stays


def test_planted_foot_drifts_2_to_5_cm(case):
    model, q, contact = case["model"], case["q"], case["contact"]
    clean = fl.contact_points_sequence(model, q)
    drifted = fl.contact_points_sequence(model, case["drift_only"])
    n = 0
    for k in range(2):
        for a, b in true_runs(contact[:, k]):
            off = (drifted[a:b, k] - clean[a:b, k]).mean(axis=1)  # (n, 3) foot offset from clean
            assert np.abs(off[:, 1]).max() < 1e-3  # horizontal drift, the height kept
            total = np.linalg.norm(off[-1, [0, 2]] - off[0, [0, 2]])
            assert DRIFT[0] - 1e-3 <= total <= DRIFT[1] + 1e-3, (k, a, b, total)
            assert np.linalg.norm(off[:, [0, 2]].mean(axis=0)) < 2e-3  # centred on the clean footprint
            n += 1
    assert n >= 4
    assert fl.planted_slip_mm(model, case["drift_only"], contact) > 2.0 * fl.planted_slip_mm(model, q, contact)


def test_foot_lock_removes_slip(case):
    model, q, contact = case["model"], case["q"], case["contact"]
    slip_clean = fl.planted_slip_mm(model, q, contact)
    slip_skated = fl.planted_slip_mm(model, case["skated"], contact)
    slip_locked = fl.planted_slip_mm(model, case["locked"], contact)
    rms_skated = joint_rms_deg(model, case["skated"], q)
    rms_locked = joint_rms_deg(model, case["locked"], q)
    print(f"slip mm/frame clean {slip_clean:.3f} skated {slip_skated:.3f} locked {slip_locked:.3f}; "
          f"joint RMS to clean deg skated {rms_skated:.3f} locked {rms_locked:.3f}")
    assert slip_skated > 1.0
    assert slip_locked < 0.5
    assert slip_locked < 0.25 * slip_skated
    # The baseline does not bring the joints back to the clean motion: it locks a rolling foot at
    # one mean footprint, flat on the floor, and keeps the input's pose noise elsewhere.
    assert rms_locked < 1.5
    assert rms_locked > rms_skated


def test_foot_lock_changes_only_the_stance_leg(case):
    model, contact = case["model"], case["contact"]
    changed = np.abs(case["locked"] - case["skated"]) > 0
    legs = fl.leg_indices(model)
    others = np.setdiff1d(np.arange(model.nc), legs.ravel())
    assert not changed[:, others].any()
    T = contact.shape[0]
    for k in range(2):
        near = np.zeros(T, bool)
        for a, b in true_runs(contact[:, k]):
            near[max(0, a - fl.BLEND_FRAMES):min(T, b + fl.BLEND_FRAMES)] = True
        assert not changed[~near][:, legs[k]].any()
        assert changed[contact[:, k]][:, legs[k]].any()


def test_leg_ik_reaches_reachable_targets(case):
    model, q, contact = case["model"], case["q"], case["contact"]
    rng = np.random.default_rng(3)
    stance = [np.flatnonzero(contact[:, k])[::6] for k in range(2)]
    rows = np.concatenate(stance)
    feet = np.concatenate([np.full(r.size, k) for k, r in enumerate(stance)])
    legs = fl.leg_indices(model)
    goal = q[rows].copy()
    for i, k in enumerate(feet):
        goal[i, legs[k]] += np.deg2rad(rng.uniform(-6.0, 6.0, legs.shape[1]))
    targets = fl.contact_points_sequence(model, goal)[np.arange(rows.size), feet]
    solved, err = fl.solve_leg_ik(model, q[rows], feet, targets)
    reached = fl.contact_points_sequence(model, solved)[np.arange(rows.size), feet]
    dist = np.linalg.norm(reached - targets, axis=-1).max(axis=1)
    assert dist.max() < 1e-3
    np.testing.assert_allclose(err, dist, atol=1e-9)
    for i, k in enumerate(feet):
        keep = np.setdiff1d(np.arange(model.nc), legs[k])
        assert np.array_equal(solved[i, keep], q[rows[i], keep])


def test_bad_input_is_one_sentence(case):
    model, q, contact = case["model"], case["q"], case["contact"]
    bad_q = q.copy()
    bad_q[7, 3] = np.nan
    calls = [
        lambda: fl.add_foot_skate(model, q[:, :-1], contact, seed=0, fps=FPS),
        lambda: fl.add_foot_skate(model, bad_q, contact, seed=0, fps=FPS),
        lambda: fl.add_foot_skate(model, q, contact[:, :1], seed=0, fps=FPS),
        lambda: fl.add_foot_skate(model, q, contact[:-1], seed=0, fps=FPS),
        lambda: fl.add_foot_skate(model, q, contact, seed=0, drift_m=(-0.01, 0.02), fps=FPS),
        lambda: fl.foot_lock(model, bad_q, contact, fps=FPS),
        lambda: fl.foot_lock(model, q, np.zeros((q.shape[0], 3), bool), fps=FPS),
        lambda: fl.foot_lock(model, q, contact, fps=0.0),
        lambda: fl.planted_slip_mm(model, q[None], contact),
    ]
    for call in calls:
        with pytest.raises(InputError) as info:
            call()
        assert "\n" not in str(info.value) and str(info.value)


def test_treadmill_belt_is_found_and_slip_is_relative_to_it(case):
    """The same walk on a treadmill (the pelvis held in place, the feet carried back by the belt):
    the belt's velocity is estimated, and slip and the foot lock are relative to it."""
    from ddid_jax.contact import support_surface_velocity

    model, q, contact = case["model"], case["q"], case["contact"]
    kinds = np.asarray(model.coordinate_kinds)
    root_t = [i for i in model.root_index if kinds[i] == "translational"]
    horiz = [c for k, c in enumerate(root_t) if k != model.up_axis]
    t = np.arange(q.shape[0]) / FPS
    speed = (q[-1, horiz] - q[0, horiz]) / t[-1]  # the walk's mean horizontal velocity
    belt = np.zeros(3)
    belt[[k for k in range(3) if k != model.up_axis]] = -speed
    tread = q.copy()
    tread[:, horiz] -= t[:, None] * speed
    assert np.linalg.norm(speed) > 0.5
    found = support_surface_velocity(model, tread, finite_differences(tread, 1.0 / FPS)[0], FPS)
    assert np.linalg.norm(found - belt) < 0.1 * np.linalg.norm(speed), (found, belt)
    assert np.all(support_surface_velocity(model, q, finite_differences(q, 1.0 / FPS)[0], FPS) == 0.0)
    clean = fl.planted_slip_mm(model, q, contact)
    on_belt = fl.planted_slip_mm(model, tread, contact, fps=FPS, surface_velocity=belt)
    assert on_belt == pytest.approx(clean, abs=0.05)
    assert fl.planted_slip_mm(model, tread, contact) > 5.0  # the belt's own motion, ~1 cm a frame
    skated = fl.add_foot_skate(model, tread, contact, seed=0, drift_m=DRIFT, fps=FPS)
    locked = fl.foot_lock(model, skated, contact, fps=FPS, surface_velocity=belt)
    assert fl.planted_slip_mm(model, skated, contact, fps=FPS, surface_velocity=belt) > 1.0
    assert fl.planted_slip_mm(model, locked, contact, fps=FPS, surface_velocity=belt) < 0.5
    with pytest.raises(InputError, match="surface_velocity"):
        fl.foot_lock(model, skated, contact, fps=FPS, surface_velocity=(1.0, np.nan, 0.0))
