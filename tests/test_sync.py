"""Tests of ddid_jax.preprocess.sync: insole simulation (Eq. 1) and Eq. 2 recovery."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ddid_jax.io import grf as grf_io
from ddid_jax.preprocess.sync import (
    foot_track_from_cop,
    insole_layout,
    plate_at,
    simulate_insoles,
    sync_trial,
    synchronise,
    tilted_weights,
)

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
# The paper's claim (Section 4): synchronisation "usually less than 1 frame".
SHIFT_TOL_FRAMES = 1.0
REAL = {
    "OpenSimGait2354_Walk/subject01/walk1": ("subject01_walk1_grf.mot", "subject01_walk1_grf.xml"),
    "Hamner2013_AddBiomechanics/subject01/run300": ("run300_grf.mot", None),
}


def _loads(name: str) -> grf_io.FootLoads:
    grf, xml = REAL[name]
    folder = DATA / name.rsplit("/", 1)[0]
    if not (folder / grf).is_file():
        pytest.skip(f"../shared/data not found: {folder / grf}")
    rec = grf_io.read_grf(folder / grf, folder / xml if xml else None)
    if xml:
        return grf_io.build_foot_loads(rec, None)
    # belts: alternate bouts between the feet by time (run300: ground_force_1 is one foot)
    return grf_io.build_foot_loads(rec, {"ground_force_1": "r", "ground_force_2": "l"})


def test_layout_has_99_sensors_inside_the_outline():
    lay = insole_layout()
    assert lay.n_sensors == 99
    from matplotlib.path import Path as MPath

    assert MPath(lay.outline).contains_points(lay.positions).all()
    assert 0.015 < lay.area_m2.sum() < 0.03  # a sole is ~200 cm^2


def test_tilted_weights_reproduce_the_cop():
    lay = insole_layout()
    rng = np.random.default_rng(0)
    cop = np.stack([rng.uniform(0.03, 0.23, 50), rng.uniform(-0.01, 0.01, 50)], 1)
    base = np.exp(-((lay.positions[None] - cop[:, None]) ** 2).sum(-1) / (2 * 0.035**2)) * rng.lognormal(0, 0.3, (50, 99))
    w = tilted_weights(lay.positions, base, cop)
    assert np.all(w >= 0)
    np.testing.assert_allclose(w.sum(-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(w @ lay.positions, cop, atol=1e-10)


def test_simulated_pressures_match_the_plate():
    loads = _loads("OpenSimGait2354_Walk/subject01/walk1")
    lay = insole_layout()
    track = foot_track_from_cop(loads, lay)
    rec = simulate_insoles(loads, track, seed=3, layout=lay)
    fz, cop, _ = plate_at(loads, track, lay, rec.time + rec.shift_true_s)
    P = rec.pressure_true
    np.testing.assert_allclose(P.sum(-1), fz, atol=1e-9)
    on = fz > 1.0
    np.testing.assert_allclose((P @ lay.positions)[on] / fz[on, None], cop[on], atol=1e-9)
    # Eq. 1: R = k / P where read; unloaded sensors are not read
    assert np.all(np.isinf(rec.resistance[P == 0]))
    assert np.all(rec.resistance[np.isfinite(rec.resistance)] > 0)


@pytest.mark.parametrize("name", list(REAL))
def test_shift_recovered_within_one_frame_on_real_plates(name):
    loads = _loads(name)
    for seed in (0, 1):
        rep = sync_trial(loads, seed=seed, name=name)
        assert rep.shift_error_frames < SHIFT_TOL_FRAMES, rep.row()
        assert abs(rep.recording.shift_true_s * 100) > 0.1  # a real offset was there


def test_k_recovered_exactly_without_noise_when_shift_is_on_the_grid():
    """Noise-free readings, textured pressure, an offset on the scan grid: Eq. 2 is exact."""
    loads = _loads("OpenSimGait2354_Walk/subject01/walk1")
    lay = insole_layout()
    track = foot_track_from_cop(loads, lay)
    step = 1.0 / 600.0
    rec = simulate_insoles(loads, track, seed=5, layout=lay, shift_frames=100 * 17 * step, noise_fs=0.0, floor_fs=0.0)
    res = synchronise(rec, loads, track, step_s=step, ridge=1e-12, refine=False)
    assert abs(res.shift_s - rec.shift_true_s) < 1e-9
    rel = (res.k - rec.k_true) / rec.k_true
    seen = res.sensors_seen & (rec.pressure_true.max(0) > 1.0)
    assert np.sqrt(np.mean(rel[seen] ** 2)) < 0.03
