"""Tests of ddid_jax.io.grf: group detection, ExternalLoads, exact plate combination,
plate-to-foot assignment and resampling."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from ddid_jax.errors import InputError
from ddid_jax.io.grf import (
    FEET,
    ForceGroup,
    GRFRecording,
    assign_plates_to_feet,
    build_foot_loads,
    combine_groups,
    foot_from_name,
    loaded_bouts,
    read_external_loads,
    read_grf,
    resample_loads,
    wrench_to_cop,
)
from ddid_jax.io.tables import read_table, write_table

DATA = Path(__file__).parents[1] / ".." / "shared" / "data"
# Wrench sums are a handful of float64 products of O(1e3) N and O(1) m.
WRENCH_TOL = 1e-9


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"shared data file {path} is absent (needs ../shared/data next to the repo)")
    return path


def _trials() -> list[dict[str, str]]:
    manifest = DATA / "trials.csv"
    if not manifest.exists():
        return []
    with manifest.open() as f:
        return list(csv.DictReader(f))


EXPECTED_GROUPS = {
    "subject01_walk1_grf.mot": ["ground_force", "1_ground_force"],
    "grf_walk.mot": ["ground_force_r", "ground_force_l"],
    "subject02_running_grf.mot": ["ground_force", "1_ground_force"],
    "subject02_grf_HiFreq.mot": ["ground_force", "1_ground_force"],
    "run200_grf.mot": ["ground_force_1", "ground_force_2"],
    "ground_reaction.mot": ["ground_force_r", "ground_force_l"],
    "DJ1_forces.mot": ["R_ground_force", "L_ground_force", "3_ground_force"],
    "walking1_forces.mot": ["R_ground_force", "L_ground_force"],
    "JA1Gait35_grf.mot": [f"ground_force_{i}" for i in range(1, 9)],
}


@pytest.mark.shared
@pytest.mark.parametrize("name", sorted(EXPECTED_GROUPS))
def test_group_detection_on_every_naming_style(name: str) -> None:
    path = next(DATA.glob(f"*/*/{name}"), None) if DATA.is_dir() else None
    if path is None:
        pytest.skip(f"shared data file {name} is absent under {DATA}")
    rec = read_grf(path)
    assert [g.name for g in rec.groups] == EXPECTED_GROUPS[name]
    for g in rec.groups:
        assert g.force.shape == g.point.shape == g.torque.shape == (rec.time.shape[0], 3)
        assert g.identifiers[2] is not None  # every shared file has torque columns
    if name == "subject02_running_grf.mot":  # SIMM file: 42 columns, zero coordinates ignored
        assert len(read_table(path).columns) == 41
        assert rec.groups[1].identifiers == ("1_ground_force_v", "1_ground_force_p", "1_ground_torque_")
    if name == "JA1Gait35_grf.mot":
        assert rec.groups[0].identifiers[2] == "ground_force_1_m"


@pytest.mark.shared
def test_every_trial_builds_foot_loads_preserving_the_wrench() -> None:
    trials = _trials()
    if not trials:
        pytest.skip(f"{DATA / 'trials.csv'} is absent")
    for row in trials:
        folder = DATA / row["trial"].rsplit("/", 1)[0]
        xml = folder / row["external_loads"] if row["external_loads"] else None
        rec = read_grf(folder / row["grf"], xml)
        unassigned = [g for g in rec.groups if foot_from_name(g.name) is None and g.body is None]
        if any((g.force[:, 1] > 20.0).any() for g in unassigned):  # OpenCap's all-zero plate 3 is fine
            with pytest.raises(InputError, match="not assigned to a foot") as e:
                build_foot_loads(rec)
            assert row["grf"] in str(e.value)
            continue
        loads = build_foot_loads(rec)
        active = [g.force[:, 1] > loads.threshold for g in rec.groups]
        m_in = sum(np.cross(g.point * a[:, None], g.force * a[:, None]) + g.torque * a[:, None]
                   for g, a in zip(rec.groups, active))
        f_in = sum(g.force * a[:, None] for g, a in zip(rec.groups, active))
        both = loads.loaded.any(1) | ~np.any(active, axis=0)
        assert np.abs(loads.moment_about_origin().sum(1) - m_in)[both].max() < WRENCH_TOL * 1e3
        assert np.abs(loads.force.sum(1) - f_in)[both].max() < WRENCH_TOL * 1e3
        assert np.isfinite(loads.cop).all() and np.isfinite(loads.free_moment).all()


@pytest.mark.shared
def test_external_loads_files() -> None:
    xml = _need(DATA / "Sprint_JA1Gait35/JA1/JA1Gait35_external_forces.xml")
    specs = read_external_loads(xml)
    assert [s.applied_to_body for s in specs] == ["calcn_r", "calcn_r", "calcn_l", "calcn_l",
                                                  "calcn_r", "calcn_r", "calcn_r", "calcn_l"]
    assert specs[0].torque_identifier == "ground_force_1_m"
    assert Path(specs[0].datafile).name == "JA1Gait35_grf.mot"
    g = read_external_loads(_need(DATA / "OpenSimGait2354_Walk/subject01/subject01_walk1_grf.xml"))
    assert (g[1].applied_to_body, g[1].force_identifier) == ("calcn_l", "1_ground_force_v")  # padded text
    rec = read_grf(DATA / "Sprint_JA1Gait35/JA1/JA1Gait35_grf.mot", xml)
    loads = build_foot_loads(rec)
    loaded_plates = {r.plate: r.foot for r in loads.assignment}
    assert loaded_plates == {"ground_force_2": "r", "ground_force_7": "r", "ground_force_4": "l", "ground_force_8": "l"}


def test_external_loads_errors(tmp_path: Path) -> None:
    body = ("<OpenSimDocument><ExternalLoads><objects><ExternalForce name='f'>"
            "<applied_to_body>calcn_r</applied_to_body><force_expressed_in_body>{frame}</force_expressed_in_body>"
            "<force_identifier>g_force_v</force_identifier><point_identifier>g_force_p</point_identifier>"
            "</ExternalForce></objects><datafile>g.mot</datafile></ExternalLoads></OpenSimDocument>")
    bad = tmp_path / "bad.xml"
    bad.write_text(body.format(frame="pelvis"))
    with pytest.raises(InputError, match="force_expressed_in_body=pelvis; only ground") as e:
        read_external_loads(bad)
    assert "bad.xml" in str(e.value)
    good = tmp_path / "good.xml"
    good.write_text(body.format(frame="ground"))
    (spec,) = read_external_loads(good)
    assert spec.datafile == str(tmp_path / "g.mot") and spec.torque_identifier is None
    t = np.arange(5) / 100.0
    write_table(tmp_path / "g.mot", time=t, columns=["g_force_vx", "g_force_vy", "g_force_vz"], data=np.ones((5, 3)))
    with pytest.raises(InputError, match=r"no columns g_force_p\[xyz\].*ExternalForce 'f'") as e:
        read_grf(tmp_path / "g.mot", good)
    assert "g.mot" in str(e.value)
    (tmp_path / "broken.xml").write_text("<a>")
    with pytest.raises(InputError, match="cannot be read as XML"):
        read_external_loads(tmp_path / "broken.xml")


# ----------------------------------------------------------------------------------------
# synthetic wrench algebra
# ----------------------------------------------------------------------------------------


def _plate(name: str, rng: np.random.Generator, T: int, h: float, body: str | None = None) -> ForceGroup:
    force = np.column_stack([rng.normal(0, 50, T), rng.uniform(100, 900, T), rng.normal(0, 30, T)])
    point = np.column_stack([rng.uniform(-1, 2, T), np.full(T, h), rng.uniform(-0.5, 0.5, T)])
    torque = np.column_stack([rng.normal(0, 2, T), rng.normal(0, 5, T), rng.normal(0, 2, T)])
    return ForceGroup(name, force, point, torque, body)


def test_combination_is_exact() -> None:
    rng = np.random.default_rng(0)
    T = 200
    plates = [_plate("p1", rng, T, -0.0075), _plate("p2", rng, T, 0.006), _plate("p3", rng, T, 0.0)]
    F_in = sum(p.force for p in plates)
    M_in = sum(np.cross(p.point, p.force) + p.torque for p in plates)
    for h in (None, 0.0, 0.1):
        F, cop, ty, loaded, height = combine_groups(plates, height=h)
        assert loaded.all() and (h is None or height == h)
        assert np.allclose(cop[:, 1], height)
        M = np.cross(cop, F)
        M[:, 1] += ty
        assert np.abs(F - F_in).max() < WRENCH_TOL * 1e3
        assert np.abs(M - M_in).max() < WRENCH_TOL * 1e3
    # one plate alone with zero x/z torque reproduces its own COP and free moment
    p = plates[0]
    p0 = ForceGroup("p", p.force, p.point, p.torque * [0, 1, 0])
    _, cop, ty, _, _ = combine_groups([p0])
    assert np.allclose(cop, p.point, atol=1e-12) and np.allclose(ty, p.torque[:, 1], atol=1e-12)


def test_unloaded_frames_are_zero() -> None:
    F = np.array([[1.0, 5.0, 2.0], [10.0, 500.0, 3.0], [0.0, 0.0, 0.0]])
    M = np.array([[100.0, 1.0, 3.0], [1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
    force, cop, ty, loaded = wrench_to_cop(F, M, -0.0075)
    assert loaded.tolist() == [False, True, False]
    assert np.array_equal(force[[0, 2]], np.zeros((2, 3))) and np.array_equal(ty[[0, 2]], [0.0, 0.0])
    assert np.array_equal(cop[[0, 2]], [[0, -0.0075, 0], [0, -0.0075, 0]])
    assert loaded_bouts(np.array([0, 30, 40, 0, 0, 50, 10, 25]), 20.0) == [(1, 3), (5, 6), (7, 8)]


def _feet_segments(T: int) -> np.ndarray:
    seg = np.zeros((T, 2, 2, 3))
    seg[:, 0, 0] = [0.0, 0.05, 0.10]  # right heel
    seg[:, 0, 1] = [0.20, 0.02, 0.12]  # right toe
    seg[:, 1, 0] = [0.60, 0.05, -0.10]  # left heel
    seg[:, 1, 1] = [0.80, 0.02, -0.08]
    return seg


def test_assign_plates_to_feet_synthetic() -> None:
    T = 100
    t = np.arange(T) / 100.0
    fy = np.zeros(T)
    fy[10:40] = 700.0
    fy[60:90] = 600.0
    point = np.zeros((T, 3))
    point[10:40] = [0.10, 0.0, 0.11]  # under the right foot
    point[60:90] = [0.70, 0.0, -0.09]  # under the left foot
    p1 = ForceGroup("ground_force_1", np.column_stack([np.zeros(T), fy, np.zeros(T)]), point, np.zeros((T, 3)))
    far = np.zeros((T, 3))
    far[:, 0] = 3.0
    f2 = np.zeros((T, 3))
    f2[45:55, 1] = 300.0
    p2 = ForceGroup("ground_force_2", f2, far, np.zeros((T, 3)))
    p3 = ForceGroup("ground_force_3", np.zeros((T, 3)), np.zeros((T, 3)), np.zeros((T, 3)))  # never loaded
    rec = assign_plates_to_feet([p1, p2, p3], t, _feet_segments(T))
    assert [(r.plate, r.foot, r.start_index, r.stop_index, r.flagged) for r in rec] == [
        ("ground_force_1", "r", 10, 40, False),
        ("ground_force_1", "l", 60, 90, False),
        ("ground_force_2", "l", 45, 55, True),
    ]
    assert rec[0].distance_m < 0.02 and rec[0].other_distance_m > 0.5
    assert rec[0].start_time == pytest.approx(0.10) and rec[0].end_time == pytest.approx(0.39)
    loads = build_foot_loads(GRFRecording("synthetic.mot", t, (p1, p2, p3)), rec)
    assert loads.loaded[10:40, 0].all() and not loads.loaded[10:40, 1].any()
    assert loads.loaded[60:90, 1].all() and not loads.loaded[60:90, 0].any()
    assert np.allclose(loads.cop[60:90, 1], [0.70, 0.0, -0.09])
    with pytest.raises(InputError, match="shape"):
        assign_plates_to_feet([p1], t, np.zeros((T, 2, 3)))


def _step_recording(T: int = 601, fs: float = 600.0, t0: float = 0.0) -> GRFRecording:
    t = t0 + np.arange(T) / fs
    fy = np.where((t > 0.2) & (t < 0.7), 800.0 * np.sin(np.pi * (t - 0.2) / 0.5), 0.0)
    force = np.column_stack([0.1 * fy, fy, -0.05 * fy])
    point = np.column_stack([0.3 + 0.2 * (t - 0.2), np.full(T, -0.0075), np.full(T, 0.1)])
    point[fy == 0] = 0.0  # unloaded COP reported as 0 as in the files
    torque = np.column_stack([np.zeros(T), 0.01 * fy, np.zeros(T)])
    return GRFRecording("step_grf.mot", t, (ForceGroup("ground_force_r", force, point, torque),))


def test_resample_keeps_cop_at_touch_down() -> None:
    loads = build_foot_loads(_step_recording())
    t_new = np.arange(0.0, 1.0 + 1e-9, 1 / 60.0) + 0.003  # not aligned with the GRF samples
    r = resample_loads(loads, t_new)
    on = r.loaded[:, 0]
    assert on.sum() > 20 and r.measured[:-1].all()
    expected_x = 0.3 + 0.2 * (t_new - 0.2)
    # COP stays on the true path even at the first/last loaded frames (no pull to 0)
    assert np.abs(r.cop[on, 0, 0] - expected_x[on]).max() < 1e-3
    assert np.allclose(r.cop[on, 0, 2], 0.1) and np.allclose(r.cop[:, 0, 1], -0.0075)
    # on coincident times resampling is the identity
    same = resample_loads(loads, loads.time[::10])
    assert np.allclose(same.force, loads.force[::10]) and np.allclose(same.cop, loads.cop[::10])
    # low-pass first: still finite, still COP on the plate plane
    f = resample_loads(loads, t_new, cutoff_hz=15.0)
    assert np.isfinite(f.cop).all() and np.allclose(f.cop[:, 0, 1], -0.0075)
    assert abs(f.force[:, 0, 1].max() - 800.0) < 20.0


def test_resample_time_range_errors_and_partial_overlap() -> None:
    loads = build_foot_loads(_step_recording())
    with pytest.raises(InputError, match=r"GRF time range 0.0000-1.0000 s does not overlap the kinematics time "
                                         r"range 2.0000-3.0000 s") as e:
        resample_loads(loads, np.linspace(2.0, 3.0, 11))
    assert "step_grf.mot" in str(e.value)
    r = resample_loads(loads, np.linspace(0.5, 1.5, 11))
    assert r.measured.tolist() == [True] * 6 + [False] * 5
    assert not r.loaded[~r.measured].any() and np.array_equal(r.force[~r.measured], np.zeros((5, 2, 3)))


@pytest.mark.shared
def test_arnold_grf_ends_before_ik() -> None:
    folder = DATA / "Arnold2013_Walk/subject02"
    rec = read_grf(_need(folder / "ground_reaction.mot"), folder / "external_loads.xml")
    ik = read_table(_need(folder / "subject02_walk3_ik_solution.mot"))
    r = resample_loads(build_foot_loads(rec), ik.time, cutoff_hz=20.0)
    assert r.force.shape == (ik.time.shape[0], 2, 3)
    outside = ik.time > rec.time[-1] + 1e-6
    assert outside.sum() == 10 and np.array_equal(r.measured, ~outside)
    assert FEET == ("r", "l") and r.loaded[r.measured].any(axis=0).all()
