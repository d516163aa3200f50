"""Baselines the paper compares against (Sec. 7.2): single-frame inverse dynamics with the
Ko & Badler (1996) double-support split (:mod:`ddid_jax.baselines.ko_badler`) and spacetime
optimisation (:mod:`ddid_jax.baselines.spacetime`)."""

from ddid_jax.baselines.ko_badler import KoBadlerResult, ankle_body_ids, ko_badler_frame, solve_ko_badler
from ddid_jax.baselines.spacetime import SpacetimeConfig, SpacetimeResult, solve_spacetime

__all__ = [
    "KoBadlerResult", "SpacetimeConfig", "SpacetimeResult", "ankle_body_ids", "ko_badler_frame",
    "solve_ko_badler", "solve_spacetime",
]
