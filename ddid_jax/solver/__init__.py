"""The MAP solve of Eq. 8: named residual terms, banded whole-sequence LM, two-stage solve."""

from ddid_jax.solver.banded import BandedLeastSquares
from ddid_jax.solver.solve import METHODS, SolveResult, solve_clip
from ddid_jax.solver.terms import SolverConfig

__all__ = ["BandedLeastSquares", "METHODS", "SolveResult", "SolverConfig", "solve_clip"]
