"""Ground reaction forces: column groups, ExternalLoads XML, plate-to-foot assignment,
exact combination of plates into feet, and resampling onto the kinematic time base.

Conventions (OpenSim ground frame): Y up; ``*_v[xyz]`` is the force the ground applies to
the body (N), ``*_p[xyz]`` the centre of pressure (COP) in ground (m) with ``py`` the
plate height, and the torque columns (``*ground_torque_[xyz]`` or ``*_m[xyz]``) the free
moment at the COP (N m). Every wrench is converted to force + moment about the ground
origin ``M = p x F + T`` before it is summed or interpolated, so no operation here moves
the line of action of a force.

Feet are indexed by :data:`FEET` = ``("r", "l")``: index 0 is the right foot.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ddid_jax.constants import UP_AXIS
from ddid_jax.errors import InputError
from ddid_jax.io.tables import Table, read_table
from ddid_jax.kinematics import true_runs

__all__ = [
    "FEET",
    "DEFAULT_THRESHOLD_N",
    "ForceGroup",
    "GRFRecording",
    "ExternalForceSpec",
    "BoutAssignment",
    "FootLoads",
    "detect_force_groups",
    "read_external_loads",
    "read_grf",
    "c3d_recording",
    "foot_of_body",
    "foot_from_name",
    "loaded_bouts",
    "wrench_to_cop",
    "combine_groups",
    "assign_plates_to_feet",
    "build_foot_loads",
    "resample_loads",
]

FEET: tuple[str, str] = ("r", "l")
DEFAULT_THRESHOLD_N = 20.0


@dataclass(frozen=True)
class ForceGroup:
    """One force group of a GRF file: a foot (``ground_force_r_*``) or a plate (``ground_force_1_*``).

    Attributes:
        name: the group's name (force column prefix without ``_v``), e.g. ``"1_ground_force"``.
        force: (T, 3) force on the body, ground frame, N.
        point: (T, 3) COP in ground, m.
        torque: (T, 3) free moment at the COP, N m (zeros when the file has no torque columns).
        body: the body it is applied to (from an ExternalLoads file), or None.
        identifiers: column prefixes (force, point, torque or None), e.g.
            ``("ground_force_v", "ground_force_p", "ground_torque_")``.
    """

    name: str
    force: np.ndarray
    point: np.ndarray
    torque: np.ndarray
    body: str | None = None
    identifiers: tuple[str, str, str | None] = ("", "", None)


@dataclass(frozen=True)
class GRFRecording:
    """A GRF file's time base and force groups."""

    path: str
    time: np.ndarray
    groups: tuple[ForceGroup, ...]
    external_loads: str | None = None  # the ExternalLoads file that named the groups, if any

    def group(self, name: str) -> ForceGroup:
        """The group called ``name`` (InputError listing the groups if absent)."""
        for g in self.groups:
            if g.name == name:
                return g
        raise InputError(f"has no force group '{name}'; groups: {', '.join(g.name for g in self.groups)}", self.path)


@dataclass(frozen=True)
class ExternalForceSpec:
    """One ``<ExternalForce>`` of an OpenSim ExternalLoads XML file (ground-expressed only)."""

    name: str
    applied_to_body: str
    force_identifier: str
    point_identifier: str
    torque_identifier: str | None
    datafile: str | None


@dataclass(frozen=True)
class BoutAssignment:
    """Which foot one loaded bout of one force group was given to, and why.

    Attributes:
        plate: force-group name.
        foot: ``"r"`` or ``"l"``.
        start_index, stop_index: frame range ``[start, stop)`` on the GRF time base.
        start_time, end_time: times of the first and last frame of the bout, s.
        method: ``"external_loads"`` (body from XML), ``"name"`` (``_r``/``R_`` in the
            group name) or ``"nearest_foot"`` (:func:`assign_plates_to_feet`).
        distance_m: median horizontal COP distance to the chosen foot's heel-toe
            segment (NaN unless ``method == "nearest_foot"``).
        other_distance_m: the same for the other foot.
        flagged: True when the COP is farther than the limit from both feet.
    """

    plate: str
    foot: str
    start_index: int
    stop_index: int
    start_time: float
    end_time: float
    method: str
    distance_m: float = float("nan")
    other_distance_m: float = float("nan")
    flagged: bool = False


@dataclass(frozen=True)
class FootLoads:
    """Ground reaction per foot (index 0 right, 1 left, see :data:`FEET`).

    Attributes:
        time: (T,) s.
        force: (T, 2, 3) N, zero where not loaded.
        cop: (T, 2, 3) m; ``cop[..., 1]`` is the plate height; x, z are 0 where not loaded.
        free_moment: (T, 2) vertical free moment about the COP, N m.
        loaded: (T, 2) bool, vertical force above ``threshold``.
        measured: (T,) bool, False at frames outside the GRF file's time range.
        plate_height: (2,) height of the plane the COP lies on, per foot.
        source: the GRF file.
        assignment: the plate-to-foot record.
        threshold: the vertical-force threshold used, N.
    """

    time: np.ndarray
    force: np.ndarray
    cop: np.ndarray
    free_moment: np.ndarray
    loaded: np.ndarray
    measured: np.ndarray
    plate_height: np.ndarray
    source: str
    assignment: tuple[BoutAssignment, ...] = ()
    threshold: float = DEFAULT_THRESHOLD_N

    def moment_about_origin(self) -> np.ndarray:
        """(T, 2, 3) moment about the ground origin, ``cop x force + (0, free_moment, 0)``."""
        m = np.cross(self.cop, self.force)
        m[..., 1] += self.free_moment
        return m


# ----------------------------------------------------------------------------------------
# Column groups and ExternalLoads
# ----------------------------------------------------------------------------------------


def _xyz(table: Table, prefix: str) -> np.ndarray | None:
    names = [prefix + a for a in "xyz"]
    if all(n in table.columns for n in names):
        return table.select(names)
    return None


def _torque_candidates(force_prefix: str) -> list[str]:
    base = force_prefix[:-1]  # "ground_force_r_v" -> "ground_force_r_"
    out = []
    i = base.rfind("force")
    if i >= 0:
        out.append(base[:i] + "torque" + base[i + 5 :])
    out.append(base + "m")
    return out


def detect_force_groups(table: Table) -> list[ForceGroup]:
    """Find the force groups of a GRF table from its column names.

    A group is any set of columns ``<F>v[xyz]`` whose prefix contains ``force``, with the
    matching ``<F>p[xyz]`` COP columns and, if present, torque columns ``<F with force ->
    torque>[xyz]`` or ``<F>m[xyz]``. This covers ``ground_force_*`` / ``1_ground_force_*``,
    ``ground_force_r_*`` / ``_l_``, ``R_ground_force_*`` / ``L_``, ``ground_force_1_*`` and
    ``3_ground_force_*`` with ``ground_torque_*`` or ``ground_force_N_m*`` torques. Other
    columns (the all-zero coordinates of old SIMM GRF files) are ignored.

    Raises:
        InputError: a force triple without COP columns, or no force group at all.
    """
    groups = []
    for lab in table.columns:
        if not lab.endswith("vx") or "force" not in lab:
            continue
        fpre = lab[:-1]
        force = _xyz(table, fpre)
        if force is None:
            continue
        ppre = fpre[:-1] + "p"
        point = _xyz(table, ppre)
        if point is None:
            raise InputError(f"has force columns {fpre}[xyz] but no COP columns {ppre}[xyz]", table.path)
        tpre, torque = None, None
        for cand in _torque_candidates(fpre):
            torque = _xyz(table, cand)
            if torque is not None:
                tpre = cand
                break
        if torque is None:
            torque = np.zeros_like(force)
        name = fpre[:-1].rstrip("_")
        groups.append(ForceGroup(name, force, point, torque, None, (fpre, ppre, tpre)))
    if not groups:
        raise InputError("has no ground-force columns (expected names like ground_force_vx)", table.path)
    return groups


def _text(el: ET.Element, tag: str) -> str | None:
    child = el.find(tag)
    if child is None or child.text is None:
        return None
    s = child.text.strip()
    return s or None


def read_external_loads(xml_path: str | Path) -> list[ExternalForceSpec]:
    """Parse an OpenSim ExternalLoads XML file.

    Each enabled ``<ExternalForce>`` gives ``applied_to_body``, ``force_identifier``,
    ``point_identifier``, ``torque_identifier`` and its data file: its own
    ``data_source_name`` unless empty or ``Unassigned``, else the ExternalLoads
    ``<datafile>``, resolved relative to the XML's folder.

    Raises:
        InputError: unreadable XML, no ExternalForce, a missing body or identifier, or
            force/point expressed in a body other than ``ground`` (not supported).
    """
    p = str(xml_path)
    try:
        root = ET.parse(p).getroot()
    except (OSError, ET.ParseError) as e:
        raise InputError(f"cannot be read as XML ({e})", p) from None
    loads = root if root.tag == "ExternalLoads" else root.find(".//ExternalLoads")
    datafile_all = _text(loads, "datafile") if loads is not None else None
    base = Path(p).parent
    specs = []
    for ef in root.iter("ExternalForce"):
        name = ef.get("name", "?")
        if (_text(ef, "isDisabled") or "false").lower() == "true":
            continue
        if (_text(ef, "appliesForce") or "true").lower() == "false":
            continue
        for tag in ("force_expressed_in_body", "point_expressed_in_body"):
            frame = _text(ef, tag) or "ground"
            if frame != "ground":
                raise InputError(
                    f"ExternalForce '{name}' has {tag}={frame}; only ground-expressed forces are supported", p
                )
        body = _text(ef, "applied_to_body")
        fid = _text(ef, "force_identifier")
        pid = _text(ef, "point_identifier")
        if not body or not fid or not pid:
            missing = [t for t, v in (("applied_to_body", body), ("force_identifier", fid), ("point_identifier", pid)) if not v]
            raise InputError(f"ExternalForce '{name}' has no {', '.join(missing)}", p)
        src = _text(ef, "data_source_name")
        datafile = src if src and src != "Unassigned" else datafile_all
        if datafile and datafile != "Unassigned":
            datafile = str((base / datafile).resolve()) if not Path(datafile).is_absolute() else datafile
        else:
            datafile = None
        specs.append(ExternalForceSpec(name, body, fid, pid, _text(ef, "torque_identifier"), datafile))
    if not specs:
        raise InputError("has no enabled ExternalForce", p)
    return specs


def c3d_recording(path: str | Path) -> GRFRecording:
    """A C3D file's force plates as a :class:`GRFRecording`: one group per plate (``plate1``,
    ``plate2``, ...) with its force, COP (0 where the plate is unloaded, as GRF ``.mot`` files
    write it) and free moment about the ground's vertical, on the analog time base
    (:func:`ddid_jax.io.c3d.read_c3d_plates`: OpenSim ground frame, time 0 at the file's first
    frame). The plates are then assigned to the feet from the kinematics like any per-plate file."""
    from ddid_jax.io.c3d import read_c3d_plates

    plates = read_c3d_plates(path)
    groups = []
    for k, p in enumerate(plates):
        torque = np.zeros_like(p.force)
        torque[:, UP_AXIS] = p.free_moment
        point = np.where(np.isfinite(p.cop), p.cop, 0.0)
        groups.append(ForceGroup(f"plate{k + 1}", np.asarray(p.force, float), point, torque))
    return GRFRecording(str(path), np.asarray(plates[0].time, float), tuple(groups))


def read_grf(
    path: str | Path, external_loads: str | Path | Sequence[ExternalForceSpec] | None = None
) -> GRFRecording:
    """Read a GRF ``.mot`` file (or a ``.c3d``'s force plates, :func:`c3d_recording`) and its
    force groups.

    Without ``external_loads`` every detected group is returned with ``body=None``. With an
    ExternalLoads file (or its parsed specs) exactly the groups it names are returned,
    built from its identifiers and carrying ``applied_to_body`` as ``body`` (like OpenSim,
    columns the XML does not name are ignored).

    Raises:
        InputError: naming the GRF file (and XML) when a column the XML names is missing,
            plus everything :func:`read_table` and :func:`detect_force_groups` reject.
    """
    if Path(path).suffix.lower() == ".c3d":
        if external_loads is not None:
            raise InputError(
                "a .c3d holds force plates, not the .mot columns an ExternalLoads file names: "
                "leave the ExternalLoads file out (the plates are assigned to the feet from the kinematics)",
                path,
            )
        return c3d_recording(path)
    table = read_table(path)
    if external_loads is None:
        rec = GRFRecording(table.path, table.time, tuple(detect_force_groups(table)))
        check_up_axis(rec)
        return rec
    if isinstance(external_loads, (str, Path)):
        xml = str(external_loads)
        specs = read_external_loads(external_loads)
    else:
        xml, specs = "ExternalLoads", list(external_loads)
    groups = []
    for s in specs:
        cols = {}
        for kind, pre in (("force", s.force_identifier), ("point", s.point_identifier), ("torque", s.torque_identifier)):
            if pre is None:
                continue
            v = _xyz(table, pre)
            if v is None:
                raise InputError(
                    f"has no columns {pre}[xyz] named as {kind}_identifier of ExternalForce '{s.name}' in {xml}",
                    table.path,
                )
            cols[kind] = v
        torque = cols.get("torque", np.zeros_like(cols["force"]))
        name = s.force_identifier[:-1].rstrip("_") if s.force_identifier.endswith("v") else s.force_identifier
        groups.append(
            ForceGroup(name, cols["force"], cols["point"], torque, s.applied_to_body,
                       (s.force_identifier, s.point_identifier, s.torque_identifier))
        )
    rec = GRFRecording(table.path, table.time, tuple(groups), xml)
    check_up_axis(rec)
    return rec


UP_SHARE_MIN = 0.5
"""Loaded frames of a GRF file whose force is mostly vertical (y) must be at least this share:
in Y-up walking, running and jumping the vertical component dominates every stance."""
LOADED_TOTAL_N = 50.0
"""A frame counts as loaded, for :func:`check_up_axis`, when the summed force exceeds this."""


def check_up_axis(recording: GRFRecording) -> None:
    """Refuses a GRF recording whose forces are not Y-up (the ground frame of OpenSim and of
    this package).

    Over the frames where the summed force of all groups exceeds :data:`LOADED_TOTAL_N`, the
    median share of the force along +y must be at least :data:`UP_SHARE_MIN`; a Z-up lab frame
    (C3D's usual one, here in a ``.mot``) puts it along z, and a plate's own reaction (the
    force on the plate, not on the body) points it down.

    Raises:
        InputError: naming the file and the axis the load is along.
    """
    if not recording.groups:
        return
    total = np.sum([np.nan_to_num(g.force) for g in recording.groups], axis=0)  # (T, 3)
    mag = np.linalg.norm(total, axis=1)
    loaded = mag > LOADED_TOTAL_N
    if loaded.sum() < 3:
        return
    share = total[loaded] / mag[loaded, None]
    up = float(np.median(share[:, UP_AXIS]))
    if up >= UP_SHARE_MIN:
        return
    axis = int(np.argmax(np.median(np.abs(share), axis=0)))
    name = "xyz"[axis]
    sign = "-" if np.median(share[:, axis]) < 0 else "+"
    if axis == UP_AXIS:
        why = "the vertical force points down: the force on the plate rather than on the body? (negate it)"
    elif name == "z":
        why = "a Z-up recording? the ground frame must be Y-up (OpenSim's): rotate it (y = z, z = -y)"
    else:
        why = "the ground frame must be Y-up (OpenSim's)"
    raise InputError(
        f"the ground reaction force is mostly along {sign}{name}, not +y (median vertical share {up:.2f} "
        f"over {int(loaded.sum())} loaded frames): {why}",
        recording.external_loads and f"{recording.path} (with {recording.external_loads})" or recording.path,
    )


def foot_of_body(body: str) -> str | None:
    """``"r"`` / ``"l"`` for a body name ending in ``_r`` / ``_l`` (``calcn_r``), else None."""
    b = body.strip().lower()
    if b.endswith("_r"):
        return "r"
    if b.endswith("_l"):
        return "l"
    return None


def foot_from_name(name: str) -> str | None:
    """Foot implied by a group name: ``ground_force_r``/``R_ground_force`` -> ``"r"``, left alike.

    Numbered groups (``ground_force``, ``1_ground_force``, ``ground_force_2``) give None:
    their foot is not in the name (use an ExternalLoads file or
    :func:`assign_plates_to_feet`).
    """
    tokens = set(name.lower().split("_"))
    r, l = bool(tokens & {"r", "right"}), bool(tokens & {"l", "left"})
    if r != l:
        return "r" if r else "l"
    return None


# ----------------------------------------------------------------------------------------
# Wrench algebra
# ----------------------------------------------------------------------------------------


def loaded_bouts(fy: np.ndarray, threshold: float = DEFAULT_THRESHOLD_N) -> list[tuple[int, int]]:
    """Contiguous frame ranges ``[start, stop)`` where ``fy > threshold``."""
    return true_runs(np.asarray(fy) > threshold)


def wrench_to_cop(
    force: np.ndarray, moment: np.ndarray, height: float | np.ndarray, threshold: float = DEFAULT_THRESHOLD_N
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """COP on the plane ``y = h`` and vertical free moment of a wrench about the origin.

    With ``M = r x F + (0, Ty, 0)`` and ``r = (x, h, z)``:
    ``x = (Mz + h Fx) / Fy``, ``z = (h Fz - Mx) / Fy``, ``Ty = My - z Fx + x Fz``,
    which reproduces ``F`` and ``M`` exactly. Frames with ``Fy <= threshold`` are
    unloaded: force 0, COP ``(0, h, 0)``, free moment 0.

    Args:
        force: (..., 3).
        moment: (..., 3).
        height: plane height, scalar or broadcastable to ``force[..., 0]``.
        threshold: vertical-force threshold, N.

    Returns:
        ``(force, cop, free_moment, loaded)`` with shapes (..., 3), (..., 3), (...), (...).
    """
    F = np.asarray(force, dtype=np.float64)
    M = np.asarray(moment, dtype=np.float64)
    h = np.broadcast_to(np.asarray(height, dtype=np.float64), F.shape[:-1])
    loaded = F[..., 1] > threshold
    fy = np.where(loaded, F[..., 1], 1.0)
    x = (M[..., 2] + h * F[..., 0]) / fy
    z = (h * F[..., 2] - M[..., 0]) / fy
    ty = M[..., 1] - z * F[..., 0] + x * F[..., 2]
    cop = np.stack([np.where(loaded, x, 0.0), h, np.where(loaded, z, 0.0)], axis=-1)
    return np.where(loaded[..., None], F, 0.0), cop, np.where(loaded, ty, 0.0), loaded


def _group_wrench(g: ForceGroup, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    F = np.where(active[:, None], g.force, 0.0)
    M = np.cross(np.where(active[:, None], g.point, 0.0), F) + np.where(active[:, None], g.torque, 0.0)
    return F, M


def combine_groups(
    groups: Sequence[ForceGroup],
    masks: Sequence[np.ndarray] | None = None,
    *,
    height: float | None = None,
    threshold: float = DEFAULT_THRESHOLD_N,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """Sum several groups (plates) into one wrench and express it as COP + free moment, exactly.

    Each group contributes ``F_i`` and ``p_i x F_i + T_i`` (its full torque columns) at the
    frames where its own ``Fy > threshold`` and its mask is True (a group below threshold
    has a meaningless COP and is left out); the totals are turned into a COP on ``y = h``
    by :func:`wrench_to_cop`, so total force and total moment about the origin are kept.

    Args:
        groups: the groups (same time base).
        masks: optional (T,) bool per group: frames the group counts for this foot.
        height: plane height; default the median ``py`` of the contributing frames (0 if none).
        threshold: vertical-force threshold, N, per group and for the total.

    Returns:
        ``(force, cop, free_moment, loaded, height)``.
    """
    if not groups:
        raise InputError("no force groups to combine")
    T = groups[0].force.shape[0]
    F = np.zeros((T, 3))
    M = np.zeros((T, 3))
    heights = []
    for i, g in enumerate(groups):
        active = g.force[:, 1] > threshold
        if masks is not None:
            active = active & np.asarray(masks[i], dtype=bool)
        Fi, Mi = _group_wrench(g, active)
        F += Fi
        M += Mi
        heights.append(g.point[active, 1])
    if height is None:
        hs = np.concatenate(heights)
        height = float(np.median(hs)) if hs.size else 0.0
    force, cop, free, loaded = wrench_to_cop(F, M, height, threshold)
    return force, cop, free, loaded, float(height)


# ----------------------------------------------------------------------------------------
# Plate-to-foot assignment
# ----------------------------------------------------------------------------------------


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    denom = np.maximum((ab * ab).sum(-1), 1e-12)
    s = np.clip(((p - a) * ab).sum(-1) / denom, 0.0, 1.0)
    d = p - (a + s[..., None] * ab)
    return np.sqrt((d * d).sum(-1))


def assign_plates_to_feet(
    groups: Sequence[ForceGroup],
    time: np.ndarray,
    foot_segments: np.ndarray,
    *,
    threshold: float = DEFAULT_THRESHOLD_N,
    max_distance: float = 0.25,
) -> tuple[BoutAssignment, ...]:
    """Give each loaded bout of each plate to the foot whose heel-toe segment is nearest its COP.

    A bout is a run of contiguous frames with ``Fy > threshold``. For each bout the
    horizontal (x, z) distance from the COP to each foot's heel-toe segment is computed
    per frame, and the bout goes to the foot with the smaller median distance. A bout
    whose median distance exceeds ``max_distance`` for both feet is still assigned (to the
    nearer foot) but ``flagged``, so callers can report or drop it. A plate stepped on by
    both feet without unloading in between (one treadmill belt in walking) forms a single
    bout and is given wholly to one foot: check the record.

    Args:
        groups: force groups on the time base ``time``.
        time: (T,) GRF times, s.
        foot_segments: (T, 2, 2, 3) = [frame, foot (r, l), (heel, toe), xyz] in ground,
            sampled on ``time``.
        threshold: vertical-force threshold, N.
        max_distance: flagging distance, m.

    Returns:
        One :class:`BoutAssignment` per bout, ordered by plate then time.
    """
    t = np.asarray(time, dtype=np.float64).reshape(-1)
    seg = np.asarray(foot_segments, dtype=np.float64)
    if seg.shape != (t.shape[0], 2, 2, 3):
        raise InputError(f"foot_segments must have shape (T, 2, 2, 3) = ({t.shape[0]}, 2, 2, 3), got {seg.shape}")
    if not np.isfinite(seg).all():
        raise InputError("foot_segments has non-finite values")
    out = []
    for g in groups:
        if g.force.shape[0] != t.shape[0]:
            raise InputError(f"force group '{g.name}' has {g.force.shape[0]} frames but time has {t.shape[0]}")
        for a, b in loaded_bouts(g.force[:, 1], threshold):
            cop = g.point[a:b][:, [0, 2]]
            d = np.stack(
                [np.median(_point_segment_distance(cop, seg[a:b, f, 0][:, [0, 2]], seg[a:b, f, 1][:, [0, 2]]))
                 for f in range(2)]
            )
            f = int(np.argmin(d))
            out.append(
                BoutAssignment(
                    plate=g.name, foot=FEET[f], start_index=a, stop_index=b,
                    start_time=float(t[a]), end_time=float(t[b - 1]), method="nearest_foot",
                    distance_m=float(d[f]), other_distance_m=float(d[1 - f]),
                    flagged=bool(d.min() > max_distance),
                )
            )
    return tuple(out)


def build_foot_loads(
    recording: GRFRecording,
    assignment: Sequence[BoutAssignment] | Mapping[str, str] | None = None,
    *,
    threshold: float = DEFAULT_THRESHOLD_N,
    plate_height: float | None = None,
) -> FootLoads:
    """Combine a recording's groups into right/left foot loads, exactly (see :func:`combine_groups`).

    Args:
        recording: from :func:`read_grf`.
        assignment: None to use each group's ``body`` (``calcn_r`` -> right) or, lacking a
            body, its name (``_r_``, ``R_``); a mapping ``{group name: "r" | "l"}``; or the
            bouts from :func:`assign_plates_to_feet`.
        threshold: vertical-force threshold, N.
        plate_height: COP plane height for both feet; default the median ``py`` of the
            frames each foot is loaded.

    Raises:
        InputError: naming the GRF file, when a loaded group has no foot.
    """
    T = recording.time.shape[0]
    feet = np.full((len(recording.groups), T), -1, dtype=np.int8)
    records: list[BoutAssignment] = []
    if assignment is None or isinstance(assignment, Mapping):
        for i, g in enumerate(recording.groups):
            bouts = loaded_bouts(g.force[:, 1], threshold)
            if assignment is not None:
                foot, method = assignment.get(g.name), "given"
            elif g.body is not None:
                foot, method = foot_of_body(g.body), "external_loads"
                if foot is None and bouts:
                    raise InputError(
                        f"force group '{g.name}' is applied to body '{g.body}'"
                        + (f" by {recording.external_loads}" if recording.external_loads else "")
                        + ", which is not a right or left foot (_r/_l)",
                        recording.path,
                    )
            else:
                foot, method = foot_from_name(g.name), "name"
            if foot is None:
                if bouts:
                    raise InputError(
                        f"force group '{g.name}' is loaded but not assigned to a foot (no ExternalLoads body, no r/l "
                        "in its name); give an ExternalLoads file or use assign_plates_to_feet",
                        recording.path,
                    )
                continue
            if foot not in FEET:
                raise InputError(f"force group '{g.name}' is assigned to foot {foot!r}; expected 'r' or 'l'", recording.path)
            feet[i, :] = FEET.index(foot)
            records += [
                BoutAssignment(g.name, foot, a, b, float(recording.time[a]), float(recording.time[b - 1]), method)
                for a, b in bouts
            ]
    else:
        names = [g.name for g in recording.groups]
        for r in assignment:
            if r.plate not in names:
                raise InputError(f"assignment names force group '{r.plate}', which the file does not have", recording.path)
            feet[names.index(r.plate), r.start_index : r.stop_index] = FEET.index(r.foot)
        records = list(assignment)

    force = np.zeros((T, 2, 3))
    cop = np.zeros((T, 2, 3))
    free = np.zeros((T, 2))
    loaded = np.zeros((T, 2), dtype=bool)
    heights = np.zeros(2)
    for f in range(2):
        masks = [feet[i] == f for i in range(len(recording.groups))]
        force[:, f], cop[:, f], free[:, f], loaded[:, f], heights[f] = combine_groups(
            recording.groups, masks, height=plate_height, threshold=threshold
        )
    return FootLoads(
        time=recording.time.copy(), force=force, cop=cop, free_moment=free, loaded=loaded,
        measured=np.ones(T, dtype=bool), plate_height=heights, source=recording.path,
        assignment=tuple(records), threshold=float(threshold),
    )


# ----------------------------------------------------------------------------------------
# Resampling
# ----------------------------------------------------------------------------------------


def resample_loads(
    loads: FootLoads, t_new: np.ndarray, *, cutoff_hz: float | None = None, order: int = 4
) -> FootLoads:
    """Put foot loads on the kinematic time base without smearing the COP across touch-down.

    Each foot's wrench (force and moment about the origin, which is zero when unloaded)
    is optionally low-passed with a zero-lag Butterworth filter
    (:func:`ddid_jax.kinematics.butterworth_filtfilt`, ``order`` per pass), linearly
    interpolated at ``t_new``, and turned back into COP and free moment
    (:func:`wrench_to_cop`, same plate height and threshold). Because force and moment
    are interpolated together, a frame between a zero and a loaded sample gets a small
    force at the loaded sample's COP, not a COP dragged towards the origin.

    Frames of ``t_new`` outside the GRF time range (beyond a tolerance of 0.1 % of a GRF
    step) get zero force and ``measured=False``.

    Raises:
        InputError: naming the GRF file and both time ranges when they do not overlap.
    """
    t = loads.time
    tn = np.asarray(t_new, dtype=np.float64).reshape(-1)
    if tn.size == 0:
        raise InputError("has no kinematic frames to resample onto", loads.source)
    t0, t1 = float(t[0]), float(t[-1])
    if tn[-1] < t0 or tn[0] > t1:
        raise InputError(
            f"GRF time range {t0:.4f}-{t1:.4f} s does not overlap the kinematics time range "
            f"{tn[0]:.4f}-{tn[-1]:.4f} s",
            loads.source,
        )
    T = t.shape[0]
    W = np.concatenate([loads.force, loads.moment_about_origin()], axis=-1).reshape(T, 12)
    if cutoff_hz is not None:
        from ddid_jax.kinematics import butterworth_filtfilt, check_uniform

        try:
            dt = check_uniform(t, rtol=1e-2)
        except InputError as e:
            raise InputError(f"cannot be low-pass filtered: {e}", loads.source) from None
        W = butterworth_filtfilt(W, 1.0 / dt, cutoff_hz, order=order)
    tol = 1e-3 * float(np.median(np.diff(t))) if T > 1 else 1e-9
    measured = (tn >= t0 - tol) & (tn <= t1 + tol)
    Wn = np.stack([np.interp(tn, t, W[:, c]) for c in range(12)], axis=1).reshape(-1, 2, 6)
    Wn[~measured] = 0.0
    force, cop, free, loaded = wrench_to_cop(Wn[..., :3], Wn[..., 3:], loads.plate_height[None, :], loads.threshold)
    return replace(
        loads, time=tn.copy(), force=force, cop=cop, free_moment=free, loaded=loaded & measured[:, None],
        measured=measured,
    )
