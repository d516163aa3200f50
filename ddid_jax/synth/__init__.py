"""Synthetic motion: kinematic generators of the 44-DOF body, their correction into physically
valid motion, and the library of such motions shipped with the package.

Kinematic generators (walk, turn, run, countermovement jump, single-leg hop) return a
:class:`~ddid_jax.synth.body.Motion` (time, coordinates in ``model.coordinate_names`` order,
(right, left) contact labels). They are starting points for the spacetime optimiser, so each is
built to need as small a correction as possible: every coordinate is C2 in time
(:mod:`~ddid_jax.synth.curves`), planted feet roll on the floor without sliding and swing legs
join them C2 (:mod:`~ddid_jax.synth.stance`), the centre of mass is ballistic whenever no foot
is on the floor (:mod:`~ddid_jax.synth.com`), and the contact labels are the stance schedule the
motion was built from. What kinematics cannot do (put the required centre of pressure under the
foot, regulate the angular momentum outside the flights of jump and hop, the walking COM's
height) is left to :func:`~ddid_jax.synth.correction.make_valid`.

Modules, lowest first:

* :mod:`~ddid_jax.synth.curves`: C2 building blocks (smootherstep, quintic Hermite paths,
  periodic curves through key points);
* :mod:`~ddid_jax.synth.body`: the generators' body helper (host FK, COM, leg IK), ``Motion``;
* :mod:`~ddid_jax.synth.gait`: walking gait curves (Winter, Perry) and ``synthesize_walk``;
* :mod:`~ddid_jax.synth.stance`: planted feet, swing blends, the realisation of a reference;
* :mod:`~ddid_jax.synth.com`: COM designs from force shapes, flight angular momentum;
* :mod:`~ddid_jax.synth.walking` (``walk``, ``turn``), :mod:`~ddid_jax.synth.running`
  (``run``), :mod:`~ddid_jax.synth.jumping` (``jump``), :mod:`~ddid_jax.synth.hopping`
  (``hop``): one module per kind of motion;
* :mod:`~ddid_jax.synth.standard`: the generator of each category, the standard set of clips;
* :mod:`~ddid_jax.synth.validity`: ``physical_validity`` from the host dynamics alone;
* :mod:`~ddid_jax.synth.patterns`: the contact patterns measured on real gait (COP
  progression, load transfer, free moment) that the library's contact follows;
* :mod:`~ddid_jax.synth.correction`: ``make_valid``, the spacetime correction;
* :mod:`~ddid_jax.synth.library`: the embedded library (``ddid synthesize``,
  ``load_library``, ``write_valid_database``).
"""

from ddid_jax.synth.body import Motion, com_trajectory, contact_points, model_height
from ddid_jax.synth.correction import ValidMotion, make_valid
from ddid_jax.synth.curves import hermite_path, smootherstep
from ddid_jax.synth.gait import (
    DEMO_DURATION_S,
    DEMO_FPS,
    DEMO_SPEED_M_S,
    STRIDE_LENGTH_PER_HEIGHT,
    contact_heights,
    synthesize_walk,
)
from ddid_jax.synth.hopping import hop
from ddid_jax.synth.jumping import jump
from ddid_jax.synth.library import (
    EMBEDDED_PATH,
    LIBRARY,
    VALID_DATASET,
    MotionSpec,
    generate_library,
    kinematic_motion,
    load_library,
    subject_record,
    valid_trial,
    write_valid_database,
)
from ddid_jax.synth.patterns import MEASURED_PATTERNS, ContactPattern, measure_patterns, pattern_targets
from ddid_jax.synth.running import run, run_cadence
from ddid_jax.synth.standard import CATEGORIES, GENERATORS, MOTION_LIBRARY, standard_motions
from ddid_jax.synth.validity import RequiredWrench, Validity, is_valid, physical_validity, required_wrench
from ddid_jax.synth.walking import turn, walk

__all__ = [
    "CATEGORIES",
    "DEMO_DURATION_S",
    "DEMO_FPS",
    "DEMO_SPEED_M_S",
    "EMBEDDED_PATH",
    "GENERATORS",
    "LIBRARY",
    "MEASURED_PATTERNS",
    "MOTION_LIBRARY",
    "STRIDE_LENGTH_PER_HEIGHT",
    "VALID_DATASET",
    "ContactPattern",
    "Motion",
    "MotionSpec",
    "RequiredWrench",
    "ValidMotion",
    "Validity",
    "com_trajectory",
    "contact_heights",
    "contact_points",
    "generate_library",
    "hermite_path",
    "hop",
    "is_valid",
    "jump",
    "kinematic_motion",
    "load_library",
    "make_valid",
    "measure_patterns",
    "model_height",
    "pattern_targets",
    "physical_validity",
    "required_wrench",
    "run",
    "run_cadence",
    "smootherstep",
    "standard_motions",
    "subject_record",
    "synthesize_walk",
    "turn",
    "valid_trial",
    "walk",
    "write_valid_database",
]
