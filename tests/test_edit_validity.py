"""The validity numbers of motion editing (ddid_jax.edit.validity), on a physically valid walk of
the embedded synthetic library and on known perturbations of it.

The walk's stored contact makes the root rows of Eq. 3 vanish, so each perturbation's effect on a
number is known in closed form: 20 % more force leaves 20 % of the net force as root residual, a
pelvis moved 3 mm per frame moves every planted point 3 mm per frame, a pelvis 2 cm lower pushes
the planted feet 2 cm into the floor. Everything runs on MuJoCo's C engine (no MJX compile).
"""

from __future__ import annotations

import numpy as np
import pytest

import ddid_jax

ddid_jax.configure()

from ddid_jax.contact import friction_basis, labels_from_forces  # noqa: E402
from ddid_jax.edit.validity import (  # noqa: E402
    VALIDITY_KEYS,
    distance_outside_polygon,
    format_validity,
    motion_validity,
)
from ddid_jax.errors import InputError  # noqa: E402
from ddid_jax.model.skeleton import skeleton44  # noqa: E402
from ddid_jax.synth.library import load_library  # noqa: E402

pytestmark = [pytest.mark.xdist_group(name="skeleton44")]

TRIAL = "SyntheticValid/s2/walk_slow"
MU = 0.8
MOON = (0.0, -1.62, 0.0)


class Walk:
    """The library walk, its own body (1.70 m, 65 kg) and its contact in the function's arguments."""

    def __init__(self):
        v, attrs = load_library()[TRIAL]
        self.attrs = attrs
        self.model = skeleton44(float(attrs["height_m"]), float(attrs["mass_kg"]))
        self.q = np.array(v.q)
        self.chi = np.array(v.chi)
        self.T = self.q.shape[0]
        self.time = np.arange(self.T) / v.fps
        self.force = self.chi[..., 0:3].copy()
        self.cop = self.chi[..., 3:5].copy()  # chi's (cop_x, cop_z) on the floor y = 0
        self.free_moment = self.chi[..., 5].copy()
        self.contact = labels_from_forces(self.chi)
        self.loaded = self.force[..., 1] > 20.0
        self.idx = {n: i for i, n in enumerate(self.model.coordinate_names)}

    def validity(self, model=None, q=None, force=None, cop=None, free_moment=None, contact=None, mu=MU, **kw):
        pick = lambda a, b: b if a is None else a  # noqa: E731
        return motion_validity(
            pick(model, self.model), self.time, pick(q, self.q), pick(force, self.force), pick(cop, self.cop),
            pick(free_moment, self.free_moment), pick(contact, self.contact), mu=mu, **kw,
        )


@pytest.fixture(scope="module")
def walk() -> Walk:
    return Walk()


@pytest.fixture(scope="module")
def base(walk):
    return walk.validity(input_q=walk.q)


def test_valid_walk_is_valid(walk, base):
    assert list(base) == list(VALIDITY_KEYS)
    assert base["root_residual_force_pct_bw_mean"] < 0.5
    assert base["root_residual_force_pct_bw_max"] < 0.1  # the library's validity threshold
    assert base["root_residual_moment_pct_bw_h_max"] < 0.05
    # the same host dynamics as the library's own check: the same largest residual and ratio
    stored = walk.attrs["validity_root_force_max_pct_bw"]
    assert base["root_residual_force_pct_bw_max"] == pytest.approx(stored, rel=1e-6)
    assert max(base["peak_friction_ratio"]) == pytest.approx(walk.attrs["validity_friction_ratio_max"], rel=1e-12)
    # walking: 0.39-0.48 on the dev motion-capture walks (at light loads near heel strike and toe-off)
    assert 0.1 < min(base["peak_friction_ratio"]) <= max(base["peak_friction_ratio"]) < 0.5
    assert base["cone_check"] == "foot_cone"
    assert base["cone_violation_frac"] == 0.0
    assert base["cop_outside_frac"] == 0.0
    assert base["slip_mm_per_frame"] < 0.5 and base["slip_mm_per_frame_max"] < 2.0
    assert base["penetration_mm"] < 1.5 and base["float_mm"] < 1.5  # the library moves planted points <= ~1 mm
    assert base["joint_change_deg_rms"] == 0.0 and base["root_change_cm_rms"] == 0.0
    # 2 s of level walking: mean vertical force = body weight (the change of momentum is small)
    assert base["mean_vertical_grf_n"] == pytest.approx(walk.model.body_weight, rel=0.02)
    # gait: step length x cadence = walking speed (the pelvis's travel over the clip)
    tx = walk.idx["pelvis_tx"]
    speed = (walk.q[-1, tx] - walk.q[0, tx]) / (walk.time[-1] - walk.time[0])
    assert 0.45 < base["step_length_m"] < 0.8 and 90 < base["cadence_steps_per_min"] < 130
    assert base["step_length_m"] * base["cadence_steps_per_min"] / 60.0 == pytest.approx(speed, rel=0.03)
    line = format_validity(base)
    assert "\n" not in line and "%BW" in line and "cadence" in line


def test_without_input_the_change_is_nan(walk):
    d = walk.validity()
    assert np.isnan(d["joint_change_deg_rms"]) and np.isnan(d["root_change_cm_rms"])


def test_cop_as_world_points_and_a_raised_floor(walk, base):
    cop3 = np.stack([walk.cop[..., 0], np.zeros((walk.T, 2)), walk.cop[..., 1]], axis=-1)
    d3 = walk.validity(cop=cop3, input_q=walk.q)
    for k in VALIDITY_KEYS:
        assert d3[k] == base[k], k
    # the whole scene 5 cm higher: motion and floor (chi's COP takes the floor's height)
    q = walk.q.copy()
    q[:, walk.idx["pelvis_ty"]] += 0.05
    up = walk.validity(q=q, floor_height=0.05)
    for k in ("root_residual_force_pct_bw_max", "penetration_mm", "float_mm", "cop_outside_frac"):
        assert up[k] == pytest.approx(base[k], abs=1e-6), k


def test_more_force_leaves_its_excess_as_root_residual(walk):
    d = walk.validity(force=1.2 * walk.force)
    # the valid walk's residual is ~0, so the translational root rows are 0.2 x the net force
    net = np.linalg.norm(walk.force.sum(axis=1), axis=-1)[1:-1]
    expected = 100.0 * 0.2 * net / walk.model.body_weight
    assert d["root_residual_force_pct_bw_mean"] == pytest.approx(expected.mean(), abs=0.05)
    assert d["root_residual_force_pct_bw_max"] == pytest.approx(expected.max(), abs=0.1)
    assert 17.0 < d["root_residual_force_pct_bw_mean"] < 23.0


def test_moon_gravity_with_earth_forces(walk, base):
    moon = walk.model.with_gravity(MOON)
    d = walk.validity(model=moon)
    # the ground pushes with the earth weight, the moon pulls with 1.62 / 9.81 of it: the excess
    # (9.81 - 1.62) / 1.62 = 5.1 moon body weights is left at the root
    assert 450.0 < d["root_residual_force_pct_bw_mean"] < 560.0
    assert d["mean_vertical_grf_n"] == base["mean_vertical_grf_n"]
    assert d["mean_vertical_grf_n"] / moon.body_weight > 5.0


def test_sliding_planted_feet(walk, base):
    q = walk.q.copy()
    q[:, walk.idx["pelvis_tx"]] += 0.003 * np.arange(walk.T)  # every point 3 mm per frame further
    d = walk.validity(q=q, input_q=walk.q)
    assert d["slip_mm_per_frame"] == pytest.approx(3.0, abs=0.3)
    assert d["slip_mm_per_frame_max"] > 2.9
    # a constant added velocity of the root: no force, the residual stays ~0
    assert d["root_residual_force_pct_bw_max"] < 0.1
    assert d["joint_change_deg_rms"] == 0.0
    assert d["root_change_cm_rms"] == pytest.approx(0.3 * np.sqrt(np.mean(np.arange(walk.T) ** 2.0)), rel=1e-9)


def test_penetration_and_float(walk, base):
    q = walk.q.copy()
    q[:, walk.idx["pelvis_ty"]] -= 0.02
    low = walk.validity(q=q, input_q=walk.q)
    assert 19.5 < low["penetration_mm"] < 21.5
    assert low["float_mm"] == 0.0
    assert low["root_change_cm_rms"] == pytest.approx(2.0, rel=1e-9)
    q[:, walk.idx["pelvis_ty"]] += 0.04
    high = walk.validity(q=q)
    assert 19.5 < high["float_mm"] < 21.5
    assert high["penetration_mm"] == 0.0
    assert high["slip_mm_per_frame"] == pytest.approx(base["slip_mm_per_frame"], abs=1e-6)


def test_cop_in_front_of_the_toe(walk):
    cop = walk.cop.copy()
    cop[:, 0, 0] += 0.30  # the right COP 30 cm forward: beyond the toe of a 26 cm foot
    d = walk.validity(cop=cop)
    assert d["cop_outside_frac"] == pytest.approx(walk.loaded[:, 0].sum() / walk.loaded.sum())
    cop[:, 0, 0] -= 0.30 - 1e-4  # 0.1 mm: within the tolerance
    assert walk.validity(cop=cop)["cop_outside_frac"] == 0.0


def test_friction_cone_of_the_net_force(walk, base):
    peak = max(base["peak_friction_ratio"])
    assert walk.validity(mu=peak * 1.001)["cone_violation_frac"] == 0.0
    d = walk.validity(mu=0.2)
    f = walk.force[walk.loaded]
    ratio = np.hypot(f[:, 0], f[:, 2]) / f[:, 1]
    assert 0.2 < peak and d["cone_violation_frac"] == pytest.approx(np.mean(ratio > 0.2))
    assert d["cone_violation_frac"] > 0.0
    assert d["peak_friction_ratio"] == base["peak_friction_ratio"]  # a property of the contact, not of mu


def test_friction_pyramid_of_point_forces(walk):
    M = len(walk.model.feet[0].contact_points)
    split = np.repeat(walk.force[:, :, None, :] / M, M, axis=2)  # (T, 2, M, 3)
    d = walk.validity(point_forces=split)
    assert d["cone_check"] == "point_pyramid" and d["cone_violation_frac"] == 0.0
    assert walk.validity(point_forces=split, mu=0.1)["cone_violation_frac"] > 0.0
    # on a pyramid edge (inside), and at the cone's ratio between two edges (outside the pyramid)
    fv = np.repeat(walk.force[..., 1][..., None, None] / M, M, axis=2)  # (T, 2, M, 1)
    edge = np.asarray(friction_basis(MU))[0] / np.asarray(friction_basis(MU))[0, 1]  # (mu, 1, 0)
    assert walk.validity(point_forces=fv * edge)["cone_violation_frac"] == 0.0
    diagonal = np.array([MU / np.sqrt(2.0), 1.0, MU / np.sqrt(2.0)])  # |f_h| = mu f_v: in the cone only
    assert walk.validity(point_forces=fv * diagonal)["cone_violation_frac"] == 1.0


def test_joint_change(walk):
    q = walk.q.copy()
    q[:, walk.idx["knee_angle_r"]] += np.radians(1.0)
    d = walk.validity(q=q, input_q=walk.q)
    kinds = np.asarray(walk.model.coordinate_kinds)
    n_joints = int(np.sum(kinds == "rotational")) - 3  # the pelvis's three rotations are the root's
    assert d["joint_change_deg_rms"] == pytest.approx(1.0 / np.sqrt(n_joints), rel=1e-9)
    assert d["root_change_cm_rms"] == 0.0


def test_distance_outside_polygon():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5]])
    assert distance_outside_polygon(np.array([0.3, 0.7]), square) == 0.0
    assert distance_outside_polygon(np.array([1.0, 0.5]), square) == 0.0
    assert distance_outside_polygon(np.array([1.5, 0.5]), square) == pytest.approx(0.5)
    assert distance_outside_polygon(np.array([2.0, 2.0]), square) == pytest.approx(np.sqrt(2.0))
    line = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])  # collinear: a segment
    assert distance_outside_polygon(np.array([1.0, 0.3]), line) == pytest.approx(0.3)


def _nan_force(w):
    f = w.force.copy()
    f[7, 1, 1] = np.nan
    return {"force": f}


@pytest.mark.parametrize(
    "bad, message",
    [
        (lambda w: {"mu": 0.0}, "mu must be positive"),
        (lambda w: {"mu": float("nan")}, "mu must be positive"),
        (lambda w: {"q": w.q[:, :-1]}, "q must have shape"),
        (lambda w: {"force": w.force[:-1]}, "force must have shape"),
        (_nan_force, "force is not finite at frame 7"),
        (lambda w: {"cop": w.cop[..., :1]}, "cop must have shape"),
        (lambda w: {"free_moment": w.free_moment[:, :1]}, "free_moment must have shape"),
        (lambda w: {"contact": np.ones((w.T, 3), bool)}, "contact must be (T, 2)"),
        (lambda w: {"contact": np.full((w.T, 2), 0.5)}, "contact must hold booleans"),
        (lambda w: {"input_q": w.q[:-1]}, "input_q must have shape"),
        (lambda w: {"point_forces": np.zeros((w.T, 2, 2, 3))}, "point_forces must have shape"),
        (lambda w: {"planted": np.ones(w.T, bool)}, "planted must be (T, 2)"),
        (lambda w: {"floor_height": float("inf")}, "floor_height must be finite"),
    ],
)
def test_bad_input_raises(walk, bad, message):
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        walk.validity(**bad(walk))


def test_non_uniform_time_raises(walk):
    t = walk.time.copy()
    t[50] += 0.004
    with pytest.raises(InputError, match="not uniform"):
        motion_validity(walk.model, t, walk.q, walk.force, walk.cop, walk.free_moment, walk.contact, mu=MU)
