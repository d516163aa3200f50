"""Baselines the paper compares against (Sec. 7.2): single-frame inverse dynamics with the
Ko & Badler (1996) double-support split (:mod:`ddid_jax.baselines.ko_badler`)."""

from ddid_jax.baselines.ko_badler import KoBadlerResult, ankle_body_ids, ko_badler_frame, solve_ko_badler

__all__ = ["KoBadlerResult", "ankle_body_ids", "ko_badler_frame", "solve_ko_badler"]
