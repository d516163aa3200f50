"""The paper's 44-DOF skeleton, scaled from a subject's height and mass.

Lv, Chai & Xia (2016, Sec. 3) describe the pose by ``q in R^44``: the root position and
orientation and the angles of 17 joints, with pelvis 6 DOF, head 3, thorax 3, left and right
shoulders 2, arms 3, forearms 2, hands 2, upper legs 3, lower legs 1 and feet 3. Each segment
starts as a uniform-density cuboid whose mass follows from the subject's weight (their initial
body-segment parameters, refined later by Eq. 4). This module builds that skeleton as a
:class:`~ddid_jax.model.spec.ModelSpec`.

Segments, joints and coordinates (17 bodies, one joint each, 44 coordinates)
----------------------------------------------------------------------------
======================  ===========  ==================  =============================================
body (parent)           joint        axes (right side)   coordinates, positive direction
======================  ===========  ==================  =============================================
pelvis (ground)         ground_pelvis slide X, Y, Z;      pelvis_tx/ty/tz; pelvis_tilt (+Z, posterior
                                     hinge Z, X, Y       tilt), pelvis_list (+X), pelvis_rotation (+Y)
thorax (pelvis)         back         Z, X, Y             lumbar_extension, lumbar_bending (to the
                                                         right), lumbar_rotation
head (thorax)           neck         Z, X, Y             neck_extension, neck_bending, neck_rotation
clavicle_<s> (thorax)   sternoclav.  -X, +Y              clavicle_elevation_<s>, clavicle_protraction_<s>
humerus_<s> (clavicle)  acromial     Z, X, Y             arm_flex_<s>, arm_add_<s>, arm_rot_<s> (internal)
radius_<s> (humerus)    elbow        Z, Y                elbow_flex_<s>, pro_sup_<s> (pronation)
hand_<s> (radius)       wrist        Z, X                wrist_flex_<s>, wrist_dev_<s> (ulnar)
femur_<s> (pelvis)      hip          Z, X, Y             hip_flexion_<s>, hip_adduction_<s>,
                                                         hip_rotation_<s> (internal)
tibia_<s> (femur)       knee         -Z                  knee_angle_<s> (flexion)
calcn_<s> (tibia)       ankle        Z, X, Y             ankle_angle_<s> (dorsiflexion),
                                                         subtalar_angle_<s> (inversion),
                                                         foot_rotation_<s> (toes in)
======================  ===========  ==================  =============================================

The root joint is OpenSim's ``ground_pelvis`` (translations along the ground axes, then
body-fixed tilt-list-rotation), so ``root_coordinates`` are the 6 pelvis coordinates and the
pelvis rows of the inverse dynamics are the total external force (along the ground axes) and
moment that a motion needs. Coordinate names and signs are those of OpenSim's Rajagopal (2016)
full-body model wherever it has the joint; in particular ``knee_angle`` is *positive in flexion*
(Rajagopal; Gait2354 uses the opposite sign). The left side is the mirror image of the right in
the sagittal plane: points ``(x, y, z) -> (x, y, -z)``, rotation axes ``(x, y, z) -> (-x, -y, z)``,
so every coordinate has the same anatomical meaning on both sides (as OpenSim's ``arm_add_l``
about ``-X``). The three foot rotations are successive body-fixed rotations at the ankle joint
centre: talocrural dorsiflexion, then subtalar inversion, then a rotation about the shank's long
axis (toes in positive, the foot's share of axial rotation); the clavicle joints are a
simplified shoulder girdle (elevation lifts the lateral end, protraction moves it forward).
Rotations are in radians, the ground frame is OpenSim's (+Y up, +X forward, +Z to the right).

Segment parameters
------------------
Lengths, mass fractions and centre-of-mass locations are de Leva's (1996) adjustment of
Zatsiorsky-Seluyanov's parameters, male table (:data:`DE_LEVA_MALE`): P. de Leva, "Adjustments to
Zatsiorsky-Seluyanov's segment inertia parameters", J. Biomech. 29(9):1223-1230, 1996, Table 4
(reference stature 1741 mm). Lengths scale with ``height_m / 1.741``; masses are fractions of
``mass_kg`` (the thorax takes the rounding remainder, so the segment masses sum to ``mass_kg``).
The trunk is split at de Leva's landmarks: pelvis = lower trunk (OMPH-MIDH), thorax = upper +
middle trunk (CERV-OMPH) less the two shoulder girdles, head = head and neck (VERT-CERV).
De Leva has no shoulder-girdle segment; :data:`SHOULDER_GIRDLE_MASS_FRACTION` of the body mass
per side (clavicle and scapula) is taken from the upper trunk (a project choice).

Each segment is a cuboid of uniform density :data:`BODY_DENSITY` (the paper's same-density
cuboids): its length is the segment length, its cross-section area ``mass / (density * length)``
and the cross-section's depth/width ratio is :data:`CROSS_SECTION_ASPECT`. The inertia is the
cuboid's about its centroid, ``m (b^2 + c^2) / 12`` etc., placed at de Leva's centre of mass along
the segment axis. The rendered box spans the segment between its joint centres (so feet and
soles line up with the contact points); the centre of mass may sit off the box's centre.

Standing pose: with all angles 0 the body stands upright, arms hanging, and the soles lie on
``y = 0``: the default ``pelvis_ty`` is the height of the hip-joint centres. The ankle height
above the sole closes the stature (``height_m`` = sole to vertex).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ddid_jax.errors import ModelError
from ddid_jax.model.build import BodyModel, build_model
from ddid_jax.model.spec import (
    AxisSpec,
    BodySpec,
    CoordinateSpec,
    FootSpec,
    Function1D,
    GeomSpec,
    ModelSpec,
)

# ------------------------------------------------------------------------------------------------
# Anthropometric table (de Leva 1996, Table 4, males)
# ------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class DeLevaSegment:
    """One row of de Leva's table: length between its landmarks, mass and COM location.

    ``com_fraction`` is measured from the ``origin`` landmark towards the ``end`` landmark, as a
    fraction of ``length_m``.
    """

    origin: str
    end: str
    length_m: float
    mass_fraction: float
    com_fraction: float


DE_LEVA_REFERENCE_STATURE_M = 1.741
"""Mean stature of de Leva's male sample, the reference for the segment lengths."""

DE_LEVA_MALE: dict[str, DeLevaSegment] = {
    "head": DeLevaSegment("VERT", "CERV", 0.2429, 0.0694, 0.5976),
    "upper_trunk": DeLevaSegment("CERV", "XYPH", 0.2421, 0.1596, 0.2999),
    "middle_trunk": DeLevaSegment("XYPH", "OMPH", 0.2155, 0.1633, 0.4502),
    "lower_trunk": DeLevaSegment("OMPH", "MIDH", 0.1457, 0.1117, 0.6115),
    "upper_arm": DeLevaSegment("SJC", "EJC", 0.2817, 0.0271, 0.5772),
    "forearm": DeLevaSegment("EJC", "WJC", 0.2689, 0.0162, 0.4574),
    "hand": DeLevaSegment("WJC", "MET3", 0.0862, 0.0061, 0.7900),
    "thigh": DeLevaSegment("HJC", "KJC", 0.4222, 0.1416, 0.4095),
    "shank": DeLevaSegment("KJC", "LMAL", 0.4340, 0.0433, 0.4459),
    "foot": DeLevaSegment("HEEL", "TTIP", 0.2581, 0.0137, 0.4415),
}
"""De Leva (1996) Table 4, male: lengths [m], mass fractions, COM from the origin landmark."""

DE_LEVA_SUPRASTERNALE_DEPTH_M = 0.2421 - 0.1707
"""CERV-to-SUPR distance along the trunk axis: de Leva's upper trunk measured from CERV
(242.1 mm) minus the same segment measured from SUPR (170.7 mm)."""

SHOULDER_GIRDLE_MASS_FRACTION = 0.010
"""Mass of one clavicle + scapula segment as a fraction of body mass, taken from the upper trunk."""

BODY_DENSITY = 1050.0
"""Uniform density of every cuboid [kg/m^3] (whole-body density of an adult, about 1.05 g/cm^3)."""

CROSS_SECTION_ASPECT: dict[str, float] = {
    # depth (x, anterior) / width (z, lateral) for the vertical segments; for the foot height (y) /
    # width (z); for the clavicle depth (x) / height (y).
    "pelvis": 0.6,
    "thorax": 0.65,
    "head": 1.15,
    "clavicle": 1.0,
    "upper_arm": 1.0,
    "forearm": 1.0,
    "hand": 0.4,
    "thigh": 1.0,
    "shank": 1.0,
    "foot": 0.4,
}
"""Depth/width ratio of each cuboid's cross-section (project choice; widths follow from density)."""

HIP_JOINT_SEPARATION = 0.095
"""Distance between the hip-joint centres / stature (about half Drillis & Contini's hip breadth,
0.191 H)."""

SHOULDER_JOINT_SEPARATION = 0.21
"""Distance between the shoulder-joint centres / stature."""

STERNOCLAVICULAR_SEPARATION = 0.024
"""Distance between the two sternoclavicular joints / stature."""

ANKLE_HEEL_OFFSET = 0.23
"""Ankle-joint centre ahead of the heel, as a fraction of foot length (HEEL-TTIP)."""

BALL_OF_FOOT = 0.72
"""Metatarsal heads (ball of the foot) ahead of the heel, as a fraction of foot length."""

HEEL_WIDTH = 0.6
"""Width spanned by the two heel contact points, as a fraction of the foot cuboid's width."""

SIDES = ("r", "l")

_IDENTITY_QUAT = (1.0, 0.0, 0.0, 0.0)


# ------------------------------------------------------------------------------------------------
# Segment parameters
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class SegmentParameters:
    """Scaled parameters of the 11 distinct segments (each limb segment is used on both sides)."""

    lengths: dict[str, float]
    masses: dict[str, float]
    com_fraction: dict[str, float]
    ankle_height: float
    hip_half_width: float
    shoulder_half_width: float
    sternoclavicular_half_width: float


def segment_mass_fractions() -> dict[str, float]:
    """Mass fraction of each segment type (per side for limbs); sums to 1 with limbs doubled."""
    t = DE_LEVA_MALE
    g = SHOULDER_GIRDLE_MASS_FRACTION
    return {
        "pelvis": t["lower_trunk"].mass_fraction,
        "thorax": t["upper_trunk"].mass_fraction + t["middle_trunk"].mass_fraction - 2 * g,
        "head": t["head"].mass_fraction,
        "clavicle": g,
        "upper_arm": t["upper_arm"].mass_fraction,
        "forearm": t["forearm"].mass_fraction,
        "hand": t["hand"].mass_fraction,
        "thigh": t["thigh"].mass_fraction,
        "shank": t["shank"].mass_fraction,
        "foot": t["foot"].mass_fraction,
    }


BODY_SEGMENT = {
    "pelvis": "pelvis",
    "thorax": "thorax",
    "head": "head",
    **{f"{k}_{s}": v for s in SIDES for k, v in (
        ("clavicle", "clavicle"),
        ("humerus", "upper_arm"),
        ("radius", "forearm"),
        ("hand", "hand"),
        ("femur", "thigh"),
        ("tibia", "shank"),
        ("calcn", "foot"),
    )},
}
"""Body name -> segment type (the key of :func:`segment_mass_fractions`)."""


def segment_parameters(height_m: float, mass_kg: float) -> SegmentParameters:
    """Lengths [m], masses [kg] and COM fractions of the segments of a subject."""
    if not (np.isfinite(height_m) and 0.5 <= height_m <= 2.5):
        raise ModelError(f"skeleton height must be between 0.5 and 2.5 m, got {height_m}")
    if not (np.isfinite(mass_kg) and 5.0 <= mass_kg <= 300.0):
        raise ModelError(f"skeleton mass must be between 5 and 300 kg, got {mass_kg}")
    t = DE_LEVA_MALE
    s = height_m / DE_LEVA_REFERENCE_STATURE_M
    frac = segment_mass_fractions()
    masses = {k: f * mass_kg for k, f in frac.items()}
    # The thorax takes the rounding remainder so that the 17 bodies sum to mass_kg.
    limbs = ("clavicle", "upper_arm", "forearm", "hand", "thigh", "shank", "foot")
    others = math.fsum([masses["pelvis"], masses["head"]] + [2.0 * masses[k] for k in limbs])
    masses["thorax"] = mass_kg - others

    # Thorax COM: upper trunk (less the girdles) and middle trunk combined, measured from CERV.
    upt, mpt = t["upper_trunk"], t["middle_trunk"]
    m_upt = upt.mass_fraction - 2 * SHOULDER_GIRDLE_MASS_FRACTION
    c_upt = upt.com_fraction * upt.length_m
    c_mpt = upt.length_m + mpt.com_fraction * mpt.length_m
    thorax_len = upt.length_m + mpt.length_m
    thorax_com_from_cerv = (m_upt * c_upt + mpt.mass_fraction * c_mpt) / (m_upt + mpt.mass_fraction)

    sc_half = 0.5 * STERNOCLAVICULAR_SEPARATION * DE_LEVA_REFERENCE_STATURE_M
    sh_half = 0.5 * SHOULDER_JOINT_SEPARATION * DE_LEVA_REFERENCE_STATURE_M
    ref_lengths = {
        "pelvis": t["lower_trunk"].length_m,
        "thorax": thorax_len,
        "head": t["head"].length_m,
        "clavicle": sh_half - sc_half,
        "upper_arm": t["upper_arm"].length_m,
        "forearm": t["forearm"].length_m,
        "hand": t["hand"].length_m,
        "thigh": t["thigh"].length_m,
        "shank": t["shank"].length_m,
        "foot": t["foot"].length_m,
    }
    # COM fractions measured from the *proximal joint* of our body (the body frame's origin).
    com = {
        "pelvis": 1.0 - t["lower_trunk"].com_fraction,  # from MIDH upwards
        "thorax": 1.0 - thorax_com_from_cerv / thorax_len,  # from OMPH upwards
        "head": 1.0 - t["head"].com_fraction,  # from CERV upwards
        "clavicle": 0.5,
        "upper_arm": t["upper_arm"].com_fraction,
        "forearm": t["forearm"].com_fraction,
        "hand": t["hand"].com_fraction,
        "thigh": t["thigh"].com_fraction,
        "shank": t["shank"].com_fraction,
        "foot": t["foot"].com_fraction,  # from the heel
    }
    stacked = t["head"].length_m + thorax_len + ref_lengths["pelvis"] + ref_lengths["thigh"] + ref_lengths["shank"]
    ankle_ref = DE_LEVA_REFERENCE_STATURE_M - stacked
    return SegmentParameters(
        lengths={k: v * s for k, v in ref_lengths.items()},
        masses=masses,
        com_fraction=com,
        ankle_height=ankle_ref * s,
        hip_half_width=0.5 * HIP_JOINT_SEPARATION * height_m,
        shoulder_half_width=sh_half * s,
        sternoclavicular_half_width=sc_half * s,
    )


def cuboid_dimensions(mass: float, length: float, aspect: float) -> tuple[float, float]:
    """(width, depth) of a uniform-density cuboid of ``mass`` and ``length``, depth = aspect * width."""
    area = mass / (BODY_DENSITY * length)
    width = math.sqrt(area / aspect)
    return width, aspect * width


def cuboid_inertia(mass: float, dims: tuple[float, float, float]) -> tuple[float, float, float]:
    """Principal moments (Ixx, Iyy, Izz) of a uniform cuboid of edge lengths ``dims`` (x, y, z)."""
    a, b, c = dims
    return (mass * (b * b + c * c) / 12.0, mass * (a * a + c * c) / 12.0, mass * (a * a + b * b) / 12.0)


# ------------------------------------------------------------------------------------------------
# Spec construction
# ------------------------------------------------------------------------------------------------
def _mirror_point(p, side: str) -> tuple[float, float, float]:
    return (float(p[0]), float(p[1]), float(-p[2] if side == "l" else p[2]))


def _mirror_axis(a, side: str) -> tuple[float, float, float]:
    if side == "l":
        return (float(-a[0]), float(-a[1]), float(a[2]))
    return (float(a[0]), float(a[1]), float(a[2]))


def _hinges(side: str, pairs) -> tuple[AxisSpec, ...]:
    return tuple(
        AxisSpec("hinge", _mirror_axis(ax, side), name, Function1D.identity()) for name, ax in pairs
    )


_SEGMENT_RGBA = {
    "pelvis": (0.55, 0.55, 0.75, 1.0),
    "thorax": (0.55, 0.55, 0.75, 1.0),
    "head": (0.85, 0.7, 0.6, 1.0),
    "r": (0.8, 0.45, 0.4, 1.0),
    "l": (0.4, 0.55, 0.8, 1.0),
}


def _box_body(
    name: str,
    parent: str | None,
    pos,
    rotations: tuple[AxisSpec, ...],
    mass: float,
    dims: tuple[float, float, float],
    com,
    box_center,
    rgba,
    *,
    joint_name: str,
    translations: tuple[AxisSpec, ...] = (),
    child_pos=(0.0, 0.0, 0.0),
    sites=(),
) -> BodySpec:
    ixx, iyy, izz = cuboid_inertia(mass, dims)
    return BodySpec(
        name=name,
        parent=parent,
        pos=tuple(float(v) for v in pos),
        quat=_IDENTITY_QUAT,
        translations=translations,
        rotations=rotations,
        mass=float(mass),
        com=tuple(float(v) for v in com),
        inertia=(ixx, iyy, izz, 0.0, 0.0, 0.0),
        child_pos=tuple(float(v) for v in child_pos),
        joint_name=joint_name,
        geoms=(GeomSpec("box", tuple(0.5 * d for d in dims), pos=tuple(float(v) for v in box_center), rgba=rgba),),
        sites=tuple(sites),
    )


def skeleton44_spec(height_m: float = 1.75, mass_kg: float = 70.0, name: str = "skeleton44") -> ModelSpec:
    """The paper's 44-DOF, 17-joint skeleton for a subject of ``height_m`` and ``mass_kg``.

    See the module docstring for the segments, joints, sign conventions and the anthropometric
    source. Raises :class:`~ddid_jax.errors.ModelError` for a height outside 0.5-2.5 m or a mass
    outside 5-300 kg.
    """
    sp = segment_parameters(float(height_m), float(mass_kg))
    L, M, C = sp.lengths, sp.masses, sp.com_fraction
    asp = CROSS_SECTION_ASPECT
    bodies: list[BodySpec] = []
    coords: list[CoordinateSpec] = []

    def rot(name: str, lo_deg: float, hi_deg: float) -> None:
        coords.append(CoordinateSpec(name, "rotational", 0.0, (math.radians(lo_deg), math.radians(hi_deg))))

    def vertical_dims(seg: str) -> tuple[float, float, float]:
        w, d = cuboid_dimensions(M[seg], L[seg], asp[seg])
        return (d, L[seg], w)

    # ---- root: pelvis --------------------------------------------------------------------------
    stand_height = sp.ankle_height + L["shank"] + L["thigh"]
    for c, lo, hi in (("pelvis_tilt", -90, 90), ("pelvis_list", -90, 90), ("pelvis_rotation", -180, 180)):
        rot(c, lo, hi)
    coords.append(CoordinateSpec("pelvis_tx", "translational", 0.0, (-50.0, 50.0)))
    coords.append(CoordinateSpec("pelvis_ty", "translational", stand_height, (-1.0, 3.0)))
    coords.append(CoordinateSpec("pelvis_tz", "translational", 0.0, (-50.0, 50.0)))
    slides = tuple(
        AxisSpec("slide", ax, c, Function1D.identity())
        for c, ax in (("pelvis_tx", (1.0, 0, 0)), ("pelvis_ty", (0, 1.0, 0)), ("pelvis_tz", (0, 0, 1.0)))
    )
    up = (0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)  # Z, X, Y
    bodies.append(
        _box_body(
            "pelvis", None, (0, 0, 0),
            _hinges("r", zip(("pelvis_tilt", "pelvis_list", "pelvis_rotation"), up)),
            M["pelvis"], vertical_dims("pelvis"), (0, C["pelvis"] * L["pelvis"], 0), (0, 0.5 * L["pelvis"], 0),
            _SEGMENT_RGBA["pelvis"], joint_name="ground_pelvis", translations=slides,
        )
    )
    # ---- legs ----------------------------------------------------------------------------------
    foot_w, foot_h = cuboid_dimensions(M["foot"], L["foot"], asp["foot"])
    heel_x = -ANKLE_HEEL_OFFSET * L["foot"]
    feet: list[FootSpec] = []
    for s in SIDES:
        rgba = _SEGMENT_RGBA[s]
        rot(f"hip_flexion_{s}", -30, 120)
        rot(f"hip_adduction_{s}", -50, 30)
        rot(f"hip_rotation_{s}", -40, 40)
        rot(f"knee_angle_{s}", -10, 140)
        rot(f"ankle_angle_{s}", -50, 40)
        rot(f"subtalar_angle_{s}", -30, 30)
        rot(f"foot_rotation_{s}", -30, 30)
        thigh = vertical_dims("thigh")
        bodies.append(
            _box_body(
                f"femur_{s}", "pelvis", _mirror_point((0, 0, sp.hip_half_width), s),
                _hinges(s, zip((f"hip_flexion_{s}", f"hip_adduction_{s}", f"hip_rotation_{s}"), up)),
                M["thigh"], thigh, (0, -C["thigh"] * L["thigh"], 0), (0, -0.5 * L["thigh"], 0), rgba,
                joint_name=f"hip_{s}",
            )
        )
        bodies.append(
            _box_body(
                f"tibia_{s}", f"femur_{s}", (0, -L["thigh"], 0),
                _hinges(s, [(f"knee_angle_{s}", (0.0, 0.0, -1.0))]),
                M["shank"], vertical_dims("shank"), (0, -C["shank"] * L["shank"], 0), (0, -0.5 * L["shank"], 0), rgba,
                joint_name=f"knee_{s}",
            )
        )
        # calcn_<s>: body frame B at the heel on the sole (as OpenSim's calcn); the joint frame M
        # is the ankle-joint centre, so B sits at (heel_x, -ankle_height, 0) in M.
        fdims = (L["foot"], foot_h, foot_w)
        half_w = 0.5 * foot_w
        ball = BALL_OF_FOOT * L["foot"]
        med = -1.0  # medial is -z on the right foot; mirrored for the left
        pts = (
            ("heel_medial", (0.0, 0.0, med * HEEL_WIDTH * half_w)),
            ("heel_lateral", (0.0, 0.0, -med * HEEL_WIDTH * half_w)),
            ("ball_medial", (ball, 0.0, med * half_w)),
            ("ball_lateral", (ball, 0.0, -med * half_w)),
            ("toe", (L["foot"], 0.0, 0.0)),
        )
        pts = tuple((n, _mirror_point(p, s)) for n, p in pts)
        bodies.append(
            _box_body(
                f"calcn_{s}", f"tibia_{s}", (0, -L["shank"], 0),
                _hinges(s, zip((f"ankle_angle_{s}", f"subtalar_angle_{s}", f"foot_rotation_{s}"), up)),
                M["foot"], fdims, (C["foot"] * L["foot"], 0.5 * foot_h, 0), (0.5 * L["foot"], 0.5 * foot_h, 0), rgba,
                joint_name=f"ankle_{s}", child_pos=(heel_x, -sp.ankle_height, 0.0),
                sites=tuple((f"{n}_{s}", p) for n, p in pts),
            )
        )
        body = f"calcn_{s}"
        feet.append(
            FootSpec(
                side=s,  # type: ignore[arg-type]
                body=body,
                heel=(body, (0.0, 0.0, 0.0)),
                toe=(body, (L["foot"], 0.0, 0.0)),
                contact_points=tuple((n, body, p) for n, p in pts),
            )
        )
    # ---- trunk and head ------------------------------------------------------------------------
    for c, lo, hi in (("lumbar_extension", -90, 90), ("lumbar_bending", -90, 90), ("lumbar_rotation", -90, 90)):
        rot(c, lo, hi)
    for c, lo, hi in (("neck_extension", -80, 80), ("neck_bending", -60, 60), ("neck_rotation", -80, 80)):
        rot(c, lo, hi)
    bodies.append(
        _box_body(
            "thorax", "pelvis", (0, L["pelvis"], 0),
            _hinges("r", zip(("lumbar_extension", "lumbar_bending", "lumbar_rotation"), up)),
            M["thorax"], vertical_dims("thorax"), (0, C["thorax"] * L["thorax"], 0), (0, 0.5 * L["thorax"], 0),
            _SEGMENT_RGBA["thorax"], joint_name="back",
        )
    )
    bodies.append(
        _box_body(
            "head", "thorax", (0, L["thorax"], 0),
            _hinges("r", zip(("neck_extension", "neck_bending", "neck_rotation"), up)),
            M["head"], vertical_dims("head"), (0, C["head"] * L["head"], 0), (0, 0.5 * L["head"], 0),
            _SEGMENT_RGBA["head"], joint_name="neck",
        )
    )
    # ---- arms ----------------------------------------------------------------------------------
    sc_y = L["thorax"] - DE_LEVA_SUPRASTERNALE_DEPTH_M * height_m / DE_LEVA_REFERENCE_STATURE_M
    for s in SIDES:
        rgba = _SEGMENT_RGBA[s]
        rot(f"clavicle_elevation_{s}", -20, 40)
        rot(f"clavicle_protraction_{s}", -30, 30)
        rot(f"arm_flex_{s}", -90, 180)
        rot(f"arm_add_{s}", -180, 60)
        rot(f"arm_rot_{s}", -90, 90)
        rot(f"elbow_flex_{s}", 0, 150)
        rot(f"pro_sup_{s}", -90, 90)
        rot(f"wrist_flex_{s}", -70, 70)
        rot(f"wrist_dev_{s}", -25, 35)
        cw, ch = cuboid_dimensions(M["clavicle"], L["clavicle"], asp["clavicle"])
        bodies.append(
            _box_body(
                f"clavicle_{s}", "thorax", _mirror_point((0, sc_y, sp.sternoclavicular_half_width), s),
                _hinges(s, [(f"clavicle_elevation_{s}", (-1.0, 0, 0)), (f"clavicle_protraction_{s}", (0, 1.0, 0))]),
                M["clavicle"], (ch, cw, L["clavicle"]),
                _mirror_point((0, 0, C["clavicle"] * L["clavicle"]), s), _mirror_point((0, 0, 0.5 * L["clavicle"]), s),
                rgba, joint_name=f"sternoclavicular_{s}",
            )
        )
        bodies.append(
            _box_body(
                f"humerus_{s}", f"clavicle_{s}", _mirror_point((0, 0, L["clavicle"]), s),
                _hinges(s, zip((f"arm_flex_{s}", f"arm_add_{s}", f"arm_rot_{s}"), up)),
                M["upper_arm"], vertical_dims("upper_arm"), (0, -C["upper_arm"] * L["upper_arm"], 0),
                (0, -0.5 * L["upper_arm"], 0), rgba, joint_name=f"acromial_{s}",
            )
        )
        bodies.append(
            _box_body(
                f"radius_{s}", f"humerus_{s}", (0, -L["upper_arm"], 0),
                _hinges(s, [(f"elbow_flex_{s}", (0, 0, 1.0)), (f"pro_sup_{s}", (0, 1.0, 0))]),
                M["forearm"], vertical_dims("forearm"), (0, -C["forearm"] * L["forearm"], 0),
                (0, -0.5 * L["forearm"], 0), rgba, joint_name=f"elbow_{s}",
            )
        )
        bodies.append(
            _box_body(
                f"hand_{s}", f"radius_{s}", (0, -L["forearm"], 0),
                _hinges(s, [(f"wrist_flex_{s}", (0, 0, 1.0)), (f"wrist_dev_{s}", (1.0, 0, 0))]),
                M["hand"], vertical_dims("hand"), (0, -C["hand"] * L["hand"], 0), (0, -0.5 * L["hand"], 0),
                rgba, joint_name=f"wrist_{s}",
            )
        )
    spec = ModelSpec(
        name=name,
        bodies=tuple(bodies),
        coordinates=tuple(coords),
        feet=tuple(feet),
        root_coordinates=("pelvis_tilt", "pelvis_list", "pelvis_rotation", "pelvis_tx", "pelvis_ty", "pelvis_tz"),
        source=f"skeleton44(height_m={float(height_m)!r}, mass_kg={float(mass_kg)!r})",
        height_m=float(height_m),
    )
    _check(spec)
    return spec


def _check(spec: ModelSpec) -> None:
    n = len(spec.coordinates)
    joints = {b.joint_name for b in spec.bodies}
    if n != 44 or len(joints) != 17 or len(spec.bodies) != 17:
        raise ModelError(f"internal error: skeleton has {n} coordinates and {len(joints)} joints, not 44 and 17")


def skeleton44(height_m: float = 1.75, mass_kg: float = 70.0) -> BodyModel:
    """:func:`skeleton44_spec` built to MJCF/MuJoCo/MJX (:func:`~ddid_jax.model.build.build_model`).

    Host code (MuJoCo's compiler).

    Args:
        height_m: the subject's stature, m (0.5-2.5).
        mass_kg: the subject's mass, kg (5-300).

    Returns:
        The paper's 44-DOF, 17-joint body (de Leva segment proportions, uniform-density cuboids).
    """
    return build_model(skeleton44_spec(height_m, mass_kg))


__all__ = [
    "BODY_DENSITY",
    "BODY_SEGMENT",
    "CROSS_SECTION_ASPECT",
    "DE_LEVA_MALE",
    "DE_LEVA_REFERENCE_STATURE_M",
    "DeLevaSegment",
    "SHOULDER_GIRDLE_MASS_FRACTION",
    "SegmentParameters",
    "cuboid_dimensions",
    "cuboid_inertia",
    "segment_mass_fractions",
    "segment_parameters",
    "skeleton44",
    "skeleton44_spec",
]
