"""C3D force plates (ddid_jax.io.c3d) against the OpenSim .mot made from the same recording.

Reference: ``../shared/data/interchange/JA1Gait35.c3d`` (8 type-2 plates, mm, Z up, analog
1500 Hz, first frame 832) is the recording behind ``Sprint_JA1Gait35/JA1/JA1Gait35_grf.mot``
(250 Hz, time from 0, per-plate columns ``ground_force_N_{v,p,m}[xyz]``, free moment in ``my``).
Measured (session of issue 15): one constant shift ``t_c3d = t_mot + 0.008 s`` (12 analog
samples, 2 marker frames); force max error 0.005 N; free moment max error 4.9e-5 N m; COP
with ``use_origin_depth=False`` max 0.005 mm where Fz > 20 N, and with the C3D standard
(``ORIGIN_z`` = 69 mm used) up to 95 mm, exactly ``ORIGIN_z * F_horizontal / Fz``: the .mot was
made ignoring the origin's depth.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ddid_jax.errors import InputError
from ddid_jax.io import read_c3d_plates
from ddid_jax.io.tables import read_table

DATA = Path(__file__).parents[1] / ".." / "shared" / "data"
C3D = DATA / "interchange" / "JA1Gait35.c3d"
MOT = DATA / "Sprint_JA1Gait35" / "JA1" / "JA1Gait35_grf.mot"
SHIFT_S = 0.008  # t_c3d = t_mot + SHIFT_S, found by matching (see test_time_shift_is_found)
LOADED_N = 20.0

pytestmark = pytest.mark.skipif(
    not (C3D.is_file() and MOT.is_file()),
    reason=f"reference files {C3D} and {MOT} are absent (need ../shared/data next to the repo)",
)


def _interp(t_src, t_dst, y):
    y = np.where(np.isnan(y), 0.0, y)
    if y.ndim == 1:
        return np.interp(t_dst, t_src, y)
    return np.stack([np.interp(t_dst, t_src, y[:, k]) for k in range(y.shape[1])], axis=1)


@pytest.fixture(scope="module")
def mot():
    return read_table(MOT)


@pytest.fixture(scope="module")
def plates():
    return read_c3d_plates(C3D)


def _cols(table, i, kind):
    return table.select([f"ground_force_{i + 1}_{kind}{a}" for a in "xyz"])


def _force_error(plates, mot, shift):
    return max(np.abs(_interp(p.time, mot.time + shift, p.force) - _cols(mot, i, "v")).max()
               for i, p in enumerate(plates))


def test_plates_and_time_base(plates):
    assert len(plates) == 8
    assert all(p.plate_type == 2 and p.rate == 1500.0 for p in plates)
    p = plates[0]
    assert p.time[0] == 0.0 and np.isclose(p.time[1], 1 / 1500)
    assert p.force.shape == p.cop.shape == (p.time.size, 3) and p.free_moment.shape == p.time.shape
    # corners in ground (Y up): the plate surface is the floor, 600 mm (ground Z) x 900 mm (ground X)
    c = plates[0].corners
    assert np.allclose(c[:, 1], 0.0)
    assert np.isclose(np.ptp(c[:, 2]), 0.6) and np.isclose(np.ptp(c[:, 0]), 0.9)


def test_time_shift_is_found(plates, mot):
    shifts = np.arange(-0.05, 0.05 + 1e-9, 1 / 1500)
    errs = [_force_error(plates, mot, s) for s in shifts]
    best = shifts[int(np.argmin(errs))]
    assert abs(best - SHIFT_S) < 1e-9
    assert min(errs) < 0.01 and np.partition(errs, 1)[1] > 10.0  # unique, sharp optimum


def test_force_cop_free_moment_match_mot(plates, mot):
    f_err, cop_err, cop_std_err, tz_err = 0.0, 0.0, 0.0, 0.0
    flat = read_c3d_plates(C3D, use_origin_depth=False)
    n_loaded = 0
    for i, (p, q) in enumerate(zip(plates, flat)):
        t = mot.time + SHIFT_S
        force, cop, m = _cols(mot, i, "v"), _cols(mot, i, "p"), _cols(mot, i, "m")
        loaded = force[:, 1] > LOADED_N
        n_loaded += loaded.sum()
        f_err = max(f_err, np.abs(_interp(p.time, t, p.force) - force).max())
        if loaded.any():
            cop_err = max(cop_err, np.abs(_interp(q.time, t, q.cop) - cop)[loaded].max())
            cop_std_err = max(cop_std_err, np.abs(_interp(p.time, t, p.cop) - cop)[loaded].max())
            tz_err = max(tz_err, np.abs(_interp(p.time, t, p.free_moment) - m[:, 1])[loaded].max())
        assert np.allclose(m[:, [0, 2]], 0.0)  # the .mot's torque is the vertical free moment
        assert np.allclose(p.force, q.force) and np.allclose(p.free_moment, q.free_moment)
    assert n_loaded > 100
    assert f_err < 0.05  # bar: 1 N; measured 0.005 N
    assert cop_err < 0.05e-3  # bar: 2 mm; measured 0.005 mm (moments taken at the surface)
    assert tz_err < 1e-3  # measured 4.9e-5 N m
    # the C3D standard (moments about the sensor origin 69 mm from the surface) moves the COP
    # by ORIGIN_z * F_horizontal / Fz: up to ~95 mm at push-off, where |F_h / Fz| is large
    print(f"force {f_err:.4f} N, COP {cop_err * 1e3:.4f} mm (standard {cop_std_err * 1e3:.1f} mm), free moment {tz_err:.2e} N m")
    assert 0.08 < cop_std_err < 0.11


def test_standard_cop_offset_is_the_origin_depth(plates):
    flat = read_c3d_plates(C3D, use_origin_depth=False)
    p, q = plates[1], flat[1]
    ok = np.abs(p.force[:, 1]) > 100
    d = p.cop[ok] - q.cop[ok]
    # plate z is down (lab -Z), ORIGIN_z = +69 mm: the COP moves by +0.069 m * F_h / F_vertical
    assert np.allclose(d[:, [0, 2]], 0.069 * p.force[ok][:, [0, 2]] / p.force[ok][:, [1]], atol=1e-9)


def _write_points_only(path: Path, analogs: np.ndarray | None = None, scale: float | None = None):
    import ezc3d

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [100]
    c["parameters"]["POINT"]["LABELS"]["value"] = ("m1",)
    c["data"]["points"] = np.ones((4, 1, 5))
    if analogs is not None:
        c["parameters"]["ANALOG"]["RATE"]["value"] = [100]
        c["parameters"]["ANALOG"]["LABELS"]["value"] = ("a1",)
        c["data"]["analogs"] = analogs.reshape(1, 1, -1)
    c.write(str(path))
    if scale is not None:
        c = ezc3d.c3d(str(path))
        c["parameters"]["ANALOG"]["SCALE"]["value"] = [scale]
        c.write(str(path))


def test_ezc3d_applies_analog_scale(tmp_path):
    """The reader relies on ezc3d returning scaled analogs; pin that on the raw bytes."""
    import ezc3d

    f = tmp_path / "scaled.c3d"
    _write_points_only(f, np.arange(5.0) + 10.0, scale=2.0)
    raw = np.frombuffer(f.read_bytes()[: f.stat().st_size // 4 * 4], dtype="<f4")
    assert np.isin([5.0, 5.5, 6.0], raw).all()  # stored unscaled: value / SCALE
    assert np.allclose(np.ravel(ezc3d.c3d(str(f))["data"]["analogs"]), np.arange(5.0) + 10.0)


def test_bad_input_is_one_clear_error(tmp_path):
    no_plates = tmp_path / "points_only.c3d"
    _write_points_only(no_plates)
    not_c3d = tmp_path / "table.c3d"
    not_c3d.write_text("time\tx\n0\t1\n")
    missing = tmp_path / "missing.c3d"
    for f, words in ((no_plates, "no force plates"), (not_c3d, "cannot be read as a C3D"), (missing, "does not exist")):
        with pytest.raises(InputError) as e:
            read_c3d_plates(f)
        msg = str(e.value)
        assert str(f) in msg and words in msg and "\n" not in msg


def test_read_grf_takes_a_c3d_as_per_plate_groups(plates, mot, tmp_path):
    """``ddid import``'s GRF reader: a .c3d becomes one force group per plate (force, COP with 0
    where unloaded, free moment about ground Y), the same as the .mot's plates after the shift;
    an ExternalLoads file beside a .c3d is refused."""
    from ddid_jax.io.grf import read_grf

    rec = read_grf(C3D)
    mot_rec = read_grf(MOT)
    assert [g.name for g in rec.groups] == [f"plate{k + 1}" for k in range(len(plates))]
    assert len(rec.groups) == len(mot_rec.groups) == 8
    np.testing.assert_array_equal(rec.time, plates[0].time)
    for g, m in zip(rec.groups, mot_rec.groups):
        assert np.isfinite(g.point).all()
        np.testing.assert_allclose(g.torque[:, [0, 2]], 0.0)
        np.testing.assert_allclose(_interp(rec.time, mot.time + SHIFT_S, g.force), m.force, atol=1.0)
        np.testing.assert_allclose(_interp(rec.time, mot.time + SHIFT_S, g.torque[:, 1]), m.torque[:, 1], atol=1e-3)
    xml = tmp_path / "loads.xml"
    xml.write_text("<OpenSimDocument/>")
    with pytest.raises(InputError, match="ExternalLoads"):
        read_grf(C3D, xml)


def test_ddid_import_takes_a_c3d_grf(tmp_path):
    """A manifest row whose ``grf`` is the .c3d imports: its plates are assigned to the feet from
    the kinematics, and the trial's vertical impulse equals the .mot import's within 1 % (the
    frames differ by the files' 8 ms shift and the COP by the origin depth, see above)."""
    from ddid_jax import cli
    from ddid_jax.io.database import MotionDatabase

    src = DATA / "Sprint_JA1Gait35" / "JA1"
    trial = tmp_path / "Sprint_JA1Gait35" / "JA1"
    trial.mkdir(parents=True)
    for name in ("rescaled.osim", "JA1Gait35_ik.mot"):
        (trial / name).symlink_to((src / name).resolve())
    (trial / "JA1Gait35.c3d").symlink_to(C3D.resolve())
    (tmp_path / "trials.csv").write_text(
        "trial,category,model,kinematics,grf,external_loads,reference_id,mass_kg,height_m\n"
        "Sprint_JA1Gait35/JA1/JA1Gait35,sprint,rescaled.osim,JA1Gait35_ik.mot,JA1Gait35.c3d,,,68.1,\n"
    )
    db = tmp_path / "c3d.h5"
    assert cli.main(["import", str(tmp_path), "--db", str(db)]) == 0
    with MotionDatabase(db) as d:
        t = d.trial("Sprint_JA1Gait35/JA1/JA1Gait35")
        chi, time = np.asarray(t.chi), np.asarray(t.time)
    ref = read_table(MOT)
    inside = (ref.time >= time[0]) & (ref.time <= time[-1])
    fy_ref = sum(ref.select([f"ground_force_{k}_vy"])[:, 0] for k in range(1, 9))
    impulse_ref = np.trapezoid(fy_ref[inside], ref.time[inside])
    impulse = np.trapezoid(chi[..., 1].sum(1), time)
    assert impulse == pytest.approx(impulse_ref, rel=0.01)
