"""Tests of the kinematic motion generators (ddid_jax.synth).

Everything runs on MuJoCo's C engine on the host (no MJX compile). Each motion is generated once
per module for two body sizes: the standard set (:func:`standard_motions`) for a 1.75 m, 70 kg
skeleton and shorter clips of every generator for a 1.62 m, 58 kg one. The checks are the
properties the spacetime optimiser relies on: shapes, smoothness, planted feet that neither
sink nor slide, swing feet above the floor, flight only where the motion has it, and a
ballistic centre of mass in flight.
"""

from __future__ import annotations

import math
import types

import numpy as np
import pytest

from ddid_jax.errors import InputError
from ddid_jax.kinematics import derivatives, true_runs
from ddid_jax.model.skeleton import skeleton44
from ddid_jax.synth import (
    CATEGORIES,
    MOTION_LIBRARY,
    STRIDE_LENGTH_PER_HEIGHT,
    Motion,
    com_trajectory,
    contact_points,
    hermite_path,
    hop,
    jump,
    required_wrench,
    run,
    run_cadence,
    smootherstep,
    standard_motions,
    turn,
    walk,
)

pytestmark = [pytest.mark.xdist_group(name="motions")]

G = 9.80665
PLANTED_HEIGHT_M = 2e-3
"""A labelled-contact foot's lowest point is within this of the floor (the brief asks 1.5 cm;
the IK puts it there to ~0.03 mm)."""
SLIP_M = 2e-3
"""Largest horizontal travel of a contact point while it is on the floor (brief: 2 cm)."""
SWING_BELOW_M = 2e-3
"""Swing feet may not go further below the floor than this."""
FLIGHT_ACC_TOL = 0.1
"""COM acceleration in flight: vertical within this of -g, horizontal within this of 0 [m/s^2]
(the brief asks 1.5; the design is exact, the finite differences are not quite)."""
MAX_ANGULAR_ACC = 2500.0  # rad/s^2, second differences of the rotational coordinates
MAX_LINEAR_ACC = 80.0  # m/s^2, of the pelvis translations
MAX_ANGULAR_JERK = 2.5e5  # rad/s^3, third differences (a kink or acceleration step shows far above)

MAIN = (1.75, 70.0)
OTHER = (1.62, 58.0)


@pytest.fixture(scope="module")
def models():
    return {MAIN: skeleton44(*MAIN), OTHER: skeleton44(*OTHER)}


@pytest.fixture(scope="module")
def motions(models):
    """``{(body, name): Motion}``: the standard set on MAIN, one short clip per generator on OTHER."""
    out = {}
    for mo in standard_motions(models[MAIN]):
        out[(MAIN, mo.name)] = mo
    m = models[OTHER]
    for mo in (
        walk(m, 1.3, duration_s=1.5, phase0=0.7, name="walk"),
        turn(m, 1.0, -60.0, duration_s=1.8, name="turn"),
        run(m, 3.3, duration_s=1.5, phase0=0.25, name="run"),
        jump(m, flight_s=0.35, duration_s=2.2, forward_m=0.3, name="jump"),
        hop(m, speed=0.8, duration_s=1.5, name="hop"),
    ):
        out[(OTHER, mo.name)] = mo
    return out


def _cases():
    return [(MAIN, n) for n in MOTION_LIBRARY] + [(OTHER, c) for c in CATEGORIES]


CASES = pytest.mark.parametrize("case", _cases(), ids=lambda c: f"{c[0][0]:g}m-{c[1]}")
FLIGHT_CASES = pytest.mark.parametrize(
    "case", [c for c in _cases() if not c[1].startswith(("walk", "turn"))], ids=lambda c: f"{c[0][0]:g}m-{c[1]}"
)
FLIGHT_DL = {"jump": 5.0, "hop": 5.0, "run": 25.0}
"""Largest change of the angular momentum about the COM over a flight [kg m^2/s]: the
pelvis-tilt correction brings it from ~22 (jump) to ~2; running is left uncorrected (~16,
see ``RUN_CONSERVE_FLIGHT``)."""


@CASES
def test_shapes_and_finite(case, motions, models):
    mo = motions[case]
    model = models[case[0]]
    assert isinstance(mo, Motion) and mo.category in CATEGORIES
    T = mo.time.size
    assert mo.q.shape == (T, model.nc) and mo.contact.shape == (T, 2) and mo.contact.dtype == bool
    assert mo.fps == 100.0
    np.testing.assert_allclose(mo.time, np.arange(T) / mo.fps, atol=1e-12)
    assert np.all(np.isfinite(mo.q))
    lo = np.array([model.spec.coordinate(n).range[0] for n in model.coordinate_names])
    hi = np.array([model.spec.coordinate(n).range[1] for n in model.coordinate_names])
    assert np.all(mo.q >= lo - 1e-9) and np.all(mo.q <= hi + 1e-9), "a coordinate leaves its range"


@CASES
def test_smooth(case, motions, models):
    mo = motions[case]
    model = models[case[0]]
    dt = 1.0 / mo.fps
    lin = model.coordinate_index(["pelvis_tx", "pelvis_ty", "pelvis_tz"])
    rot = np.setdiff1d(np.arange(model.nc), lin)
    acc = np.abs(np.diff(mo.q, 2, axis=0)) / dt**2
    jerk = np.abs(np.diff(mo.q, 3, axis=0)) / dt**3
    assert acc[:, rot].max() < MAX_ANGULAR_ACC
    assert acc[:, lin].max() < MAX_LINEAR_ACC
    assert jerk[:, rot].max() < MAX_ANGULAR_JERK


@CASES
def test_planted_feet_on_floor_without_slip(case, motions, models):
    mo = motions[case]
    P = contact_points(models[case[0]], mo.q)  # (T, 2, P, 3)
    low = P[..., 1].min(-1)
    assert np.abs(low[mo.contact]).max() < PLANTED_HEIGHT_M
    assert low[~mo.contact].min() > -SWING_BELOW_M if (~mo.contact).any() else True
    for k in range(2):
        for a, b in true_runs(mo.contact[:, k]):
            pts = P[a:b, k]  # (n, P, 3)
            for j in range(pts.shape[1]):
                for r0, r1 in true_runs(pts[:, j, 1] < PLANTED_HEIGHT_M):
                    xz = pts[r0:r1, j][:, [0, 2]]
                    assert np.linalg.norm(xz - xz[0], axis=1).max() < SLIP_M, (k, a, j)
            # the whole stance keeps some point on the floor, and the foot rolls: heel or toe
            assert np.all(pts[..., 1].min(-1) < PLANTED_HEIGHT_M)


@CASES
def test_flight_only_where_the_motion_has_it(case, motions):
    mo = motions[case]
    flight = ~mo.contact.any(1)
    if mo.category in ("walk", "turn"):
        assert not flight.any()
        assert mo.contact.all(1).any() and (mo.contact.sum(1) == 1).any()  # double and single support
        for k in range(2):  # both feet step
            assert len(true_runs(~mo.contact[:, k])) >= 1
    else:
        assert flight.sum() >= 10
    if mo.category == "hop":
        assert not mo.contact[:, 1].any() and len(true_runs(mo.contact[:, 0])) >= 2
    if mo.category == "jump":
        assert len(true_runs(flight)) == 1
        np.testing.assert_array_equal(mo.contact[:, 0], mo.contact[:, 1])
        assert mo.contact[0].all() and mo.contact[-1].all()
    if mo.category == "run":
        assert not mo.contact.all(1).any()  # no double support


@FLIGHT_CASES
def test_flight_is_ballistic(case, motions, models):
    mo = motions[case]
    flight = ~mo.contact.any(1)
    com = com_trajectory(models[case[0]], mo.q)
    acc = np.diff(com, 2, axis=0) * mo.fps**2  # at frames 1..T-2
    inner = flight[1:-1] & flight[:-2] & flight[2:]
    assert inner.sum() >= 5
    a = acc[inner]
    assert np.abs(a[:, 1] + G).max() < FLIGHT_ACC_TOL
    assert np.abs(a[:, [0, 2]]).max() < FLIGHT_ACC_TOL


@FLIGHT_CASES
def test_flight_conserves_angular_momentum(case, motions, models):
    """The moment the motion asks about the COM (root rows of inverse dynamics without contact)
    integrates to little over every flight: the angular momentum is nearly conserved."""
    mo = motions[case]
    model = models[case[0]]
    qd, qdd = derivatives(mo.time, mo.q, method="spline")
    w = required_wrench(model, mo.q, qd, qdd)
    flight = ~mo.contact.any(1)
    for a, b in true_runs(flight):
        if a == 0 or b == flight.size:
            continue
        dL = w.moment[a:b].sum(0) / mo.fps
        assert np.abs(dL).max() < FLIGHT_DL[mo.category], (a, b, dL)


def test_walk_speed_and_cadence(motions, models):
    mo = motions[(MAIN, "walk_1.4ms")]
    model = models[MAIN]
    ix = model.coordinate_names.index("pelvis_tx")
    v = (mo.q[-1, ix] - mo.q[0, ix]) / mo.time[-1]
    assert v == pytest.approx(1.4, rel=0.03)
    com = com_trajectory(model, mo.q)
    assert (com[-1, 0] - com[0, 0]) / mo.time[-1] == pytest.approx(1.4, rel=0.03)
    # walking loads: the COM's vertical acceleration stays within walking's (0.3..1.8 BW)
    ay = np.diff(com[:, 1], 2) * mo.fps**2
    assert ay.min() > -0.7 * G and ay.max() < 0.8 * G


@pytest.mark.parametrize("case,turn_deg", [((MAIN, "turn_90deg"), 90.0), ((OTHER, "turn"), -60.0)],
                         ids=["left90", "right60"])
def test_turn_heading(case, turn_deg, motions, models):
    mo = motions[case]
    model = models[case[0]]
    names = model.coordinate_names
    rot = mo.q[:, names.index("pelvis_rotation")]
    assert math.degrees(rot[-1] - rot[0]) == pytest.approx(turn_deg, abs=0.1)
    # the path bends the same way: the travel direction (+X towards -Z for a left turn) over a
    # whole stride (which cancels the lateral sway) at the start and at the end of the clip
    x, z = mo.q[:, names.index("pelvis_tx")], mo.q[:, names.index("pelvis_tz")]
    speed = 1.1 if case[0] == MAIN else 1.0
    stride_s = STRIDE_LENGTH_PER_HEIGHT * case[0][0] * math.sqrt(speed / 1.2) / speed
    n = int(round(stride_s * mo.fps))
    assert n < mo.time.size
    h0 = math.atan2(-(z[n] - z[0]), x[n] - x[0])
    h1 = math.atan2(-(z[-1] - z[-1 - n]), x[-1] - x[-1 - n])
    expected = turn_deg * (mo.time.size - 1 - n) / (mo.time.size - 1)  # constant turning rate
    assert math.degrees(h1 - h0) == pytest.approx(expected, rel=0.25)


def test_run_duty_factor(motions, models):
    mo = motions[(MAIN, "run_3.0ms")]
    f, duty = run_cadence(models[MAIN], 3.0)
    assert 0.33 <= duty <= 0.4
    for k in range(2):
        assert mo.contact[:, k].mean() == pytest.approx(duty, abs=0.03)
    com = com_trajectory(models[MAIN], mo.q)
    v = (com[-1, 0] - com[0, 0]) / mo.time[-1]
    assert v == pytest.approx(3.0, rel=0.05)


def test_jump_rises_and_lands(motions, models):
    mo = motions[(MAIN, "jump")]
    com = com_trajectory(models[MAIN], mo.q)
    flight = ~mo.contact.any(1)
    assert 0.38 <= flight.sum() / mo.fps <= 0.46  # 0.42 s
    assert com[flight, 1].max() - com[0, 1] > 0.15  # jump height above standing
    np.testing.assert_allclose(com[-1], com[0], atol=1e-3)  # back to quiet stance where it started
    np.testing.assert_allclose(mo.q[-1], mo.q[0], atol=2e-3)  # the same standing pose
    fwd = motions[(OTHER, "jump")]
    c2 = com_trajectory(models[OTHER], fwd.q)
    assert c2[-1, 0] - c2[0, 0] == pytest.approx(0.3, abs=1e-3)


def test_standard_motions(motions):
    names = [n for (b, n) in motions if b == MAIN]
    assert names == list(MOTION_LIBRARY)
    cats = {motions[(MAIN, n)].category for n in names}
    assert cats == set(CATEGORIES)
    for n in names:
        mo = motions[(MAIN, n)]
        assert 1.5 <= mo.time[-1] + 1.0 / mo.fps <= 3.0


def test_building_blocks():
    u = np.linspace(-0.5, 1.5, 201)
    s = smootherstep(u)
    assert s[0] == 0.0 and s[-1] == 1.0 and np.all(np.diff(s) >= 0)
    f = hermite_path([(0.0, 1.0, 2.0, -3.0), (1.0, 0.5, 0.0, 4.0), (2.5, 2.0, 1.0, 0.0)])
    h = 1e-4
    for tk, p, v, a in [(0.0, 1.0, 2.0, -3.0), (1.0, 0.5, 0.0, 4.0)]:
        assert f(np.array([tk]))[0] == pytest.approx(p, abs=1e-12)
        for side in (-1.0, 1.0):  # one-sided differences within each piece: C2 at the knot
            x = f(tk + side * h * np.arange(4))
            assert side * (-11 * x[0] + 18 * x[1] - 9 * x[2] + 2 * x[3]) / (6 * h) == pytest.approx(v, abs=1e-6)
            assert (2 * x[0] - 5 * x[1] + 4 * x[2] - x[3]) / h**2 == pytest.approx(a, abs=1e-3)
    with pytest.raises(InputError):
        hermite_path([(1.0, 0, 0, 0), (0.5, 0, 0, 0)])


def test_bad_inputs(models):
    m = models[MAIN]
    bad = [
        lambda: walk(m, speed=0.0),
        lambda: walk(m, speed=-1.0),
        lambda: walk(m, speed=3.5),
        lambda: walk(m, duration_s=0.2),
        lambda: walk(m, fps=0.0),
        lambda: walk(m, phase0=float("nan")),
        lambda: walk(m, stride_scale=0.0),
        lambda: turn(m, speed=0.0),
        lambda: turn(m, turn_deg=0.0),
        lambda: turn(m, turn_deg=720.0, duration_s=1.0),
        lambda: run(m, speed=0.0),
        lambda: run(m, speed=12.0),
        lambda: run(m, duration_s=0.1),
        lambda: jump(m, flight_s=0.0),
        lambda: jump(m, flight_s=2.0),
        lambda: jump(m, forward_m=1.0),
        lambda: jump(m, duration_s=1.0),
        lambda: jump(m, forward_m=-0.5),
        lambda: hop(m, hop_hz=0.0),
        lambda: hop(m, contact_s=0.01),
        lambda: hop(m, speed=-1.0),
        lambda: standard_motions(m, ["moonwalk"]),
    ]
    for f in bad:
        with pytest.raises(InputError):
            f()
    # a model without the pelvis coordinates (only the names are looked at before failing)
    names = tuple(n for n in m.coordinate_names if not n.startswith("pelvis_t"))
    stub = types.SimpleNamespace(coordinate_names=names, name="no_pelvis", feet=m.feet, up_axis=1)
    for gen in (walk, turn, run, jump, hop):
        with pytest.raises(InputError, match="pelvis_t"):
            gen(stub)
