"""The physically valid synthetic motions (ddid_jax.synth: make_valid, the embedded library).

Validity is checked from the stored motion and contact alone, with the host inverse dynamics
(MuJoCo C), not with anything the generator computed: the root rows of Eq. 3, the friction-cone
ratio of every loaded foot and the COP's distance outside the foot's support polygon.
"""

from __future__ import annotations

import numpy as np
import pytest

from ddid_jax import synth as S
from ddid_jax.contact import labels_from_forces, primitive_codes
from ddid_jax.errors import InputError
from ddid_jax.kinematics import finite_differences
from ddid_jax.model.skeleton import skeleton44

pytestmark = [pytest.mark.xdist_group(name="skeleton44")]

#: Thresholds of "physically valid" (the generator reaches about a tenth of each).
ROOT_FORCE_MAX_PCT_BW = 0.1
ROOT_MOMENT_MAX_PCT_BWH = 0.05
COP_OUTSIDE_MAX_M = 1e-3
MU = 0.8


def _valid(v: S.Validity) -> None:
    assert v.root_force_max_pct_bw < ROOT_FORCE_MAX_PCT_BW, v
    assert v.root_moment_max_pct_bwh < ROOT_MOMENT_MAX_PCT_BWH, v
    assert v.friction_ratio_max <= MU + 1e-6, v
    assert v.cop_outside_max_m < COP_OUTSIDE_MAX_M, v
    assert v.unscheduled_force_max_n == 0.0, v


@pytest.fixture(scope="module")
def library():
    return S.load_library()


def test_embedded_library_is_the_specified_one(library):
    assert list(library) == [s.name for s in S.LIBRARY]
    cats = {v.category for v, _ in library.values()}
    assert cats == {"walk", "turn", "run", "jump", "hop"}
    heights = {float(a["height_m"]) for _, a in library.values()}
    masses = {float(a["mass_kg"]) for _, a in library.values()}
    assert len(heights) == len(masses) == 4


def test_every_embedded_motion_is_physically_valid(library):
    models = {}
    for name, (v, a) in library.items():
        key = (float(a["height_m"]), float(a["mass_kg"]))
        model = models.setdefault(key, skeleton44(*key))
        qd, qdd = v.derivatives()
        _valid(S.physical_validity(model, v.q, qd, qdd, v.chi, v.schedule))
        flight = ~labels_from_forces(v.chi).any(1)
        if v.category in ("run", "jump", "hop"):
            assert flight.mean() > 0.05, name  # these have flight phases (no foot loaded)
        else:
            assert not flight.any(), name
        if v.category == "hop":
            assert not v.schedule[:, 1].any(), name  # hopping on the right leg


def test_derivatives_are_the_papers_differences(library):
    v, _ = next(iter(library.values()))
    qd, qdd = v.derivatives()
    fd_qd, fd_qdd = finite_differences(v.q_ext, 1.0 / v.fps)
    np.testing.assert_allclose(qd, fd_qd[1:-1], atol=1e-9)
    np.testing.assert_allclose(qdd, fd_qdd[1:-1], atol=1e-6)


def _single_support_contact(w: S.RequiredWrench, contact: np.ndarray) -> np.ndarray:
    """``chi`` (T, 2, 6) that puts the whole required wrench on the one foot in contact, its COP on
    the floor y = 0: in single support the only contact that satisfies the root rows of Eq. 3."""
    f, n, c = w.force, w.moment, w.com
    ry = -c[:, 1]  # COP minus COM, vertical
    rx = (n[:, 2] + ry * f[:, 0]) / f[:, 1]  # moment about the COM: (r x f)_z = n_z
    rz = (ry * f[:, 2] - n[:, 0]) / f[:, 1]  # (r x f)_x = n_x
    tau_y = n[:, 1] - (rz * f[:, 0] - rx * f[:, 2])
    chi = np.zeros(contact.shape + (6,))
    rows = np.arange(contact.shape[0])
    chi[rows, contact.argmax(1)] = np.stack([f[:, 0], f[:, 1], f[:, 2], c[:, 0] + rx, c[:, 2] + rz, tau_y], 1)
    return chi


def test_generator_makes_an_invalid_motion_valid():
    """A fresh body and a short walk: straight from the generator, the kinematic motion needs a
    COP off the foot in single support (invalid); after make_valid the same checks pass with a
    deviation of a few degrees."""
    model = skeleton44(1.66, 61.0)
    m = S.walk(model, speed=1.25, duration_s=1.0)
    qd, qdd = finite_differences(m.q, 1.0 / m.fps)
    single = m.contact.sum(1) == 1
    q1, qd1, qdd1, c1 = m.q[single], qd[single], qdd[single], m.contact[single]
    chi = _single_support_contact(S.required_wrench(model, q1, qd1, qdd1), c1)
    before = S.physical_validity(model, q1, qd1, qdd1, chi, c1)
    assert before.root_force_max_pct_bw < 1e-6 and before.root_moment_max_pct_bwh < 1e-6  # the motion's own contact
    assert before.cop_outside_max_m > 0.05  # the motion itself asks for a COP off the foot
    v = S.make_valid(model, m)
    vqd, vqdd = v.derivatives()
    _valid(S.physical_validity(model, v.q, vqd, vqdd, v.chi, v.schedule))
    rot = np.array([k != "translational" for k in model.coordinate_kinds])
    assert np.degrees(np.abs(v.q_ext - m.q)[:, rot].max()) < 5.0


def test_valid_database_reads_back_as_prior(tmp_path):
    from ddid_jax.io.database import MotionDatabase
    from ddid_jax.prior import PriorDatabase, shared_layout

    path = tmp_path / "valid.h5"
    models = S.write_valid_database(path, ["walk", "SyntheticValid/s1/run"], duration_s=1.0)
    assert set(models) == {f"{S.VALID_DATASET}/s{i}" for i in range(1, 5)}
    with MotionDatabase(path) as db:
        trials = db.trials()
    assert {t.category for t in trials} == {"walk", "run"} and len(trials) == 9
    assert all(t.n_frames == 100 for t in trials)
    walk = next(t for t in trials if t.category == "walk")
    assert set(np.unique(primitive_codes(walk.contact))) >= {1, 2, 3}  # right, left and double support
    pdb = PriorDatabase.from_database(path)
    data = pdb.select(shared_layout(list(pdb.models.values())))
    assert data.n_rows == 900
    with pytest.raises(InputError, match="unknown synthetic"):
        S.write_valid_database(tmp_path / "x.h5", ["swim"])
    with pytest.raises(InputError, match="no synthetic motion library"):
        S.load_library(tmp_path / "missing.h5")


def test_embedded_contact_follows_the_measured_patterns(tmp_path):
    """The library's ground-truth contact follows the patterns measured on real force plates
    (COP heel to toe, the double-support load transfer, free moments of measured size), not the
    torque-minimal contact (spacetime's own objective). Measured on the library as generated
    (ddid synthesize), walk / run: COP gap to the pattern 0.10 / 0.05 foot lengths (mean over
    20-80 % of stance), free-moment RMS 1.7 / 0.8 x the measured, load share within 0.04; the
    torque-minimal library it replaces: 0.17 / 0.28, 15 / 5 x, 0.41."""
    path = tmp_path / "valid.h5"
    S.write_valid_database(path, ["walk", "run"])
    got = S.measure_patterns(path)
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))  # noqa: E731
    for cat in ("walk", "run"):
        ref, g = S.MEASURED_PATTERNS[cat], got[cat]
        gap = np.abs(np.subtract(g.progression, ref.progression))[2:9]  # 20-80 % of stance: loaded
        assert gap.mean() < 0.12, (cat, g.progression, ref.progression)
        assert g.progression[8] - g.progression[1] > 0.4, cat  # heel to toe
        assert 0.5 < rms(g.free_moment) / rms(ref.free_moment) < 2.5, (cat, g.free_moment, ref.free_moment)
    share = np.asarray(got["walk"].share)
    assert np.abs(share - np.asarray(S.MEASURED_PATTERNS["walk"].share))[1:-1].max() < 0.1, share


def test_pattern_targets_follow_the_schedule():
    model = skeleton44(1.70, 65.0)
    spec = next(s for s in S.LIBRARY if s.name == "SyntheticValid/s2/walk_slow")
    m = S.kinematic_motion(spec, model)
    tg = S.pattern_targets(model, m.q, m.contact, S.MEASURED_PATTERNS["walk"], 65.0)
    on = np.asarray(m.contact, bool)
    assert (tg.weight[..., 0] == on).all() and (tg.weight[..., 2] == on).all()
    ds = on.all(1)
    hand = tg.weight[:, 0, 1] > 0
    assert (tg.weight[..., 1] == hand[:, None]).all() and not (hand & ~ds).any()
    assert hand.sum() >= 0.8 * ds.sum()  # all but a double support cut by the clip's ends
    np.testing.assert_allclose(tg.share[hand].sum(1), 1.0)
    assert np.abs(tg.free_moment[~on]).max() == 0.0
    with pytest.raises(InputError, match="no 'share'"):
        S.MEASURED_PATTERNS["run"].curve("share", np.zeros(1))


def test_contact_targets_steer_the_valid_contact():
    """Spacetime's ContactTargets terms (the library generator's measured patterns) move the valid
    contact of a double support towards a target load share the library's own contact is far
    from, with the motion staying valid."""
    from ddid_jax.baselines.spacetime import ContactTargets, SpacetimeConfig, solve_spacetime

    v, a = S.load_library()["SyntheticValid/s2/walk_slow"]
    model = skeleton44(float(a["height_m"]), float(a["mass_kg"]))
    both = v.schedule.all(1)
    start = int(np.argmax(both))  # the first double support, from 4 frames before it
    sl = slice(max(start - 4, 0), max(start - 4, 0) + 30)
    q_ext = v.q_ext[sl.start : sl.stop + 2]
    q = q_ext[1:-1]
    qd, qdd = finite_differences(q, 1.0 / v.fps)
    sched = v.schedule[sl]
    n = q.shape[0]
    weight = np.zeros((n, 2, 3))
    weight[sched.all(1), :, 1] = 1.0
    share = np.where(sched.all(1)[:, None], [0.5, 0.5], 0.0)
    tg = ContactTargets(cop=np.zeros((n, 2, 2)), share=share, free_moment=np.zeros((n, 2)), weight=weight)
    cfg = SpacetimeConfig(outer_iterations=2, inner_steps=10, lambda_torque=0.01)
    res = solve_spacetime(model, q, qd, qdd, v.fps, sched, np.zeros(2), config=cfg, window=0, targets=tg)
    ds = sched.all(1)
    got = res.chi[ds, 0, 1] / res.chi[ds, :, 1].sum(1)
    lib = v.chi[sl][ds, 0, 1] / v.chi[sl][ds, :, 1].sum(1)
    assert np.abs(lib - 0.5).mean() > 0.15  # the library's own transfer is far from an even split
    assert np.abs(got - 0.5).mean() < 0.05, got
    rows = res.own_root_residual[:, :3]
    assert np.abs(rows).max() < 0.01 * model.body_weight  # still valid: root rows ~0
    with pytest.raises(InputError, match="targets.share"):
        solve_spacetime(model, q, qd, qdd, v.fps, sched, np.zeros(2), config=cfg, window=0,
                        targets=tg._replace(share=share[:-1]))
