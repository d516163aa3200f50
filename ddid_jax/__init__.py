"""ddid_jax: data-driven inverse dynamics for human motion in JAX + MuJoCo MJX."""

import jax as _jax

# The solvers and the comparisons against MuJoCo C / OpenSim need float64.
_jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
