"""ddid_jax: data-driven inverse dynamics for human motion in JAX + MuJoCo MJX.

The public surface is re-exported here; submodules hold the rest (see the README's map).
"""

# Importing the package sets one process default, float64 (the solvers need it;
# DDID_JAX_X64=0 before the import leaves it off). XLA flags, CPU pinning and the compilation
# cache are set only by an explicit ddid_jax.configure() (the CLI, experiments and tests call it).
from ddid_jax.config import configure, require_x64, x64_default as _x64_default  # noqa: E402

_x64_default()

__version__ = "0.1.0"

# MJX prints "Failed to import warp" to stdout when its optional GPU backend (NVIDIA Warp) is
# absent; that is expected on CPU, so the first import of MJX is made quietly.
import contextlib as _contextlib  # noqa: E402
import io as _io  # noqa: E402

with _contextlib.redirect_stdout(_io.StringIO()):
    import mujoco.mjx as _mjx  # noqa: E402,F401

from ddid_jax.dynamics import (  # noqa: E402
    FootWrench,
    InverseDynamicsResult,
    bias_force,
    contact_generalized_force,
    foot_segments,
    inverse_dynamics,
    inverse_dynamics_sequence,
    mass_matrix,
    wrench_jacobian,
)
from ddid_jax.errors import DDIDError, InputError, ModelError  # noqa: E402
from ddid_jax.io.database import MotionDatabase  # noqa: E402
from ddid_jax.io.records import SubjectRecord, TrialRecord  # noqa: E402
from ddid_jax.model.build import BodyModel, build_model  # noqa: E402
from ddid_jax.model.osim import load_osim  # noqa: E402
from ddid_jax.model.skeleton import skeleton44  # noqa: E402
from ddid_jax.api import (  # noqa: E402
    Database,
    Edited,
    Estimate,
    Prior,
    Trial,
    build_prior,
    default_prior,
    edit_motion,
    ground_truth,
    load_trial,
    plot_forces,
    render_clip,
    score,
    solve,
    synthetic_database,
)
from ddid_jax.estimate import EstimateResult, estimate_kinematics  # noqa: E402

__all__ = [
    "BodyModel",
    # the public API (ddid_jax.api)
    "Database",
    "Edited",
    "Estimate",
    "Prior",
    "Trial",
    "build_prior",
    "default_prior",
    "edit_motion",
    "ground_truth",
    "load_trial",
    "plot_forces",
    "render_clip",
    "score",
    "solve",
    "synthetic_database",
    # the main job (ddid_jax.estimate)
    "EstimateResult",
    "estimate_kinematics",
    # building blocks
    "DDIDError",
    "FootWrench",
    "InputError",
    "InverseDynamicsResult",
    "ModelError",
    "MotionDatabase",
    "SubjectRecord",
    "TrialRecord",
    "bias_force",
    "configure",
    "build_model",
    "contact_generalized_force",
    "foot_segments",
    "inverse_dynamics",
    "inverse_dynamics_sequence",
    "load_osim",
    "mass_matrix",
    "require_x64",
    "skeleton44",
    "wrench_jacobian",
]
