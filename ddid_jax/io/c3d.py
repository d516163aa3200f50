"""Force plates of a C3D file: force, centre of pressure and free moment per plate, in the
OpenSim ground frame, at the analog rate (read with ezc3d, the field's C3D library).

Per plate (``FORCE_PLATFORM`` parameters):

- the six analog channels ``CHANNEL`` (1-based), in physical units. ezc3d already returns
  analogs as ``(raw - ANALOG:OFFSET) * ANALOG:SCALE * ANALOG:GEN_SCALE``, so no scale is applied
  here again (``tests/test_c3d.py`` checks this on a file whose SCALE is not 1);
- ``TYPE`` 2 (channels Fx Fy Fz Mx My Mz, plate frame) or 4 (six raw channels, multiplied by the
  6x6 ``CAL_MATRIX`` to Fx..Mz); any other type is an :class:`~ddid_jax.errors.InputError`;
- ``CORNERS`` (lab, ``POINT:UNITS``) give the plate frame: corners 1..4 lie in the plate's
  (+x +y), (-x +y), (-x -y), (+x -y) quadrants, so ``x`` points from the 2-3 edge to the 1-4 edge,
  ``y`` from the 3-4 edge to the 1-2 edge and ``z = x cross y`` (down into the plate, for the
  usual counter-clockwise-from-above numbering);
- ``ORIGIN`` is the vector from the plate's surface centre to the sensor origin, in plate
  coordinates, so the surface lies at plate ``z = -ORIGIN_z`` relative to the sensor origin.

With the surface height ``dz = -ORIGIN_z`` (m) and the moments about the sensor origin (N m)::

    COP_x = (dz * Fx - My) / Fz,   COP_y = (Mx + dz * Fy) / Fz,   Tz = Mz - COP_x * Fy + COP_y * Fx

(plate frame), rotated into the lab. The force is ``R @ F`` with ``R`` the plate axes: the
wrench as the file stores it, which for the reference file is the force the ground applies to
the body (vertical component up). Frames whose ``|Fz|`` is below ``threshold`` (N) have COP NaN
and free moment 0: there is no centre of pressure without load.

The lab frame (Z up) is mapped to the OpenSim ground frame (Y up) by :data:`LAB_TO_GROUND`:
ground ``(X, Y, Z) = lab (Y, Z, X)``, a rotation (cyclic permutation, det +1) that puts the lab's
walkway axis (Y) on OpenSim's forward X. It is the map under which the reference file's forces
match the OpenSim ``.mot`` made from it (``tests/test_c3d.py``).
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np
from jaxtyping import Float

from ddid_jax.errors import InputError

__all__ = ["PlateData", "LAB_TO_GROUND", "DEFAULT_COP_THRESHOLD_N", "read_c3d_plates"]

#: ground = LAB_TO_GROUND @ lab: ground X = lab Y, ground Y (up) = lab Z (up), ground Z = lab X.
LAB_TO_GROUND: np.ndarray = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
DEFAULT_COP_THRESHOLD_N = 10.0

_LENGTH_TO_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}


class PlateData(NamedTuple):
    """One force plate of a C3D file, in the OpenSim ground frame (Y up), at the analog rate.

    Attributes:
        time: (T,) s, 0 at the file's first frame (``header.points.first_frame``).
        force: (T, 3) force, N, as the file's wrench (for the reference file: on the body).
        cop: (T, 3) centre of pressure on the plate surface, m; NaN where ``|Fz| < threshold``.
        free_moment: (T,) free moment about ground Y at the COP, N m; 0 where the COP is NaN.
        corners: (4, 3) the plate's corners, m, in the order of ``FORCE_PLATFORM:CORNERS``.
        plate_type: ``FORCE_PLATFORM:TYPE`` (2 or 4).
        rate: analog rate, Hz.
    """

    time: Float[np.ndarray, "T"]
    force: Float[np.ndarray, "T 3"]
    cop: Float[np.ndarray, "T 3"]
    free_moment: Float[np.ndarray, "T"]
    corners: Float[np.ndarray, "4 3"]
    plate_type: int
    rate: float


def _param(params: dict, group: str, name: str, path: str) -> np.ndarray:
    try:
        return np.asarray(params[group][name]["value"])
    except KeyError:
        raise InputError(f"has no {group}:{name} parameter", path) from None


def _plate_frame(corners: np.ndarray) -> np.ndarray:
    """(3, 3) plate axes as columns, in the lab, from the (4, 3) corners."""
    x = corners[0] + corners[3] - corners[1] - corners[2]
    y = corners[0] + corners[1] - corners[2] - corners[3]
    x = x / np.linalg.norm(x)
    y = y - x * (x @ y)
    y = y / np.linalg.norm(y)
    return np.stack([x, y, np.cross(x, y)], axis=1)


def read_c3d_plates(
    path: str | Path, threshold: float = DEFAULT_COP_THRESHOLD_N, *, use_origin_depth: bool = True
) -> list[PlateData]:
    """Read every force plate of a C3D file (see the module docstring for the conventions).

    Args:
        path: the ``.c3d`` file.
        threshold: ``|Fz|`` (N) below which a frame has no COP (NaN) and no free moment (0).
        use_origin_depth: True (the C3D standard) takes the moments about the sensor origin,
            ``ORIGIN_z`` below/above the surface; False treats them as taken at the surface
            (``dz = 0``), which is how the OpenSim ``.mot`` shipped with the reference file was
            made (its COP differs from the standard one by ``ORIGIN_z * F_horizontal / Fz``,
            up to 95 mm at toe-off; the free moment does not depend on ``dz``).

    Returns:
        One :class:`PlateData` per plate, in ``FORCE_PLATFORM`` order.

    Raises:
        InputError: a missing or unreadable file, a file without force plates, a plate type
            other than 2 or 4, an unknown length unit or a channel outside the analogs.
    """
    import ezc3d  # heavy compiled module: imported only when a C3D is read

    p = str(path)
    if not Path(p).is_file():
        raise InputError("does not exist (no such C3D file)", p)
    try:
        c = ezc3d.c3d(p)
    except Exception as e:  # ezc3d raises RuntimeError/IOError subclasses with its own text
        raise InputError(f"cannot be read as a C3D file ({type(e).__name__}: {str(e).strip()[:120]})", p) from None
    params = c["parameters"]
    n_used = int(np.ravel(params.get("FORCE_PLATFORM", {}).get("USED", {}).get("value", [0]))[0]) \
        if "FORCE_PLATFORM" in params else 0
    analogs = np.asarray(c["data"]["analogs"], dtype=float)
    if n_used == 0 or analogs.size == 0:
        raise InputError("has no force plates (FORCE_PLATFORM:USED is 0 or there are no analog channels)", p)
    analogs = analogs.reshape(analogs.shape[-2], analogs.shape[-1])  # (channels, samples)

    units = str(np.ravel(_param(params, "POINT", "UNITS", p))[0]).strip().lower()
    if units not in _LENGTH_TO_M:
        raise InputError(f"has POINT:UNITS '{units}'; expected mm, cm or m", p)
    to_m = _LENGTH_TO_M[units]
    rate = float(np.ravel(_param(params, "ANALOG", "RATE", p))[0])
    types = np.ravel(_param(params, "FORCE_PLATFORM", "TYPE", p)).astype(int)
    channels = np.asarray(_param(params, "FORCE_PLATFORM", "CHANNEL", p), dtype=int).reshape(-1, n_used)
    corners_all = np.asarray(_param(params, "FORCE_PLATFORM", "CORNERS", p), dtype=float).reshape(3, 4, -1)
    origins = np.asarray(_param(params, "FORCE_PLATFORM", "ORIGIN", p), dtype=float).reshape(3, -1)
    cal = None
    n_samples = analogs.shape[1]
    time = np.arange(n_samples) / rate

    plates = []
    for i in range(n_used):
        ptype = int(types[i])
        if ptype not in (2, 4):
            raise InputError(f"has force plate {i + 1} of FORCE_PLATFORM:TYPE {ptype}; only types 2 and 4 are supported", p)
        ch = channels[:6, i] - 1
        if ch.min() < 0 or ch.max() >= analogs.shape[0]:
            raise InputError(f"force plate {i + 1} names analog channels {ch + 1} outside the file's {analogs.shape[0]}", p)
        raw = analogs[ch]  # (6, T)
        if ptype == 4:
            if cal is None:
                cal = np.asarray(_param(params, "FORCE_PLATFORM", "CAL_MATRIX", p), dtype=float).reshape(6, 6, -1)
            if cal.shape[2] <= i:
                raise InputError(f"force plate {i + 1} is of TYPE 4 but FORCE_PLATFORM:CAL_MATRIX has no matrix for it", p)
            # C3D stores each 6x6 matrix column-major: element (r, c) at [c, r] of ezc3d's array.
            raw = cal[:, :, i].T @ raw
        f = raw[:3]
        m = raw[3:] * to_m  # N <length> -> N m
        corners = corners_all[:, :, i].T * to_m  # (4, 3) lab, m
        r = _plate_frame(corners)
        dz = -origins[2, i] * to_m if use_origin_depth else 0.0  # surface z rel. to the sensor origin
        loaded = np.abs(f[2]) >= threshold
        fz = np.where(loaded, f[2], 1.0)
        cx = np.where(loaded, (dz * f[0] - m[1]) / fz, np.nan)
        cy = np.where(loaded, (m[0] + dz * f[1]) / fz, np.nan)
        tz = np.where(loaded, m[2] - cx * f[1] + cy * f[0], 0.0)
        # sensor origin in the lab: surface centre minus R @ (surface centre relative to sensor)
        surf = np.array([-origins[0, i] * to_m, -origins[1, i] * to_m, dz])
        sensor = corners.mean(axis=0) - r @ surf
        cop_plate = np.stack([cx, cy, np.full(n_samples, dz)], axis=1)
        cop_lab = sensor + cop_plate @ r.T
        force_lab = f.T @ r.T
        free_lab = r[:, 2]  # plate z in the lab; the free moment is tz about it
        plates.append(
            PlateData(
                time=time,
                force=force_lab @ LAB_TO_GROUND.T,
                cop=cop_lab @ LAB_TO_GROUND.T,
                free_moment=tz * (LAB_TO_GROUND @ free_lab)[1],
                corners=corners @ LAB_TO_GROUND.T,
                plate_type=ptype,
                rate=rate,
            )
        )
    return plates
