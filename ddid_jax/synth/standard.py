"""The generators by category and the standard set of kinematic motions (one default clip of
each generator, as the generators' tests use them)."""

from __future__ import annotations

from typing import Callable, Sequence

from ddid_jax.errors import InputError
from ddid_jax.model.build import BodyModel
from ddid_jax.synth.body import Motion
from ddid_jax.synth.hopping import hop
from ddid_jax.synth.jumping import jump
from ddid_jax.synth.running import run
from ddid_jax.synth.walking import turn, walk

CATEGORIES = ("walk", "turn", "run", "jump", "hop")
GENERATORS: dict[str, Callable[..., Motion]] = {"walk": walk, "turn": turn, "run": run, "jump": jump, "hop": hop}
"""The kinematic generator of every category (each ``fn(model, ..., fps=, name=) -> Motion``)."""

MOTION_LIBRARY: dict[str, tuple[Callable[..., Motion], dict]] = {
    "walk_1.0ms": (walk, dict(speed=1.0, duration_s=2.5)),
    "walk_1.4ms": (walk, dict(speed=1.4, duration_s=2.0, phase0=0.3)),
    "turn_90deg": (turn, dict(speed=1.1, turn_deg=90.0, duration_s=2.5)),
    "run_3.0ms": (run, dict(speed=3.0, duration_s=2.0)),
    "jump": (jump, dict(duration_s=2.5)),
    "hop": (hop, dict(duration_s=2.0)),
}
"""Default motions: name -> (generator, keyword arguments); each clip 2-2.5 s at 100 fps."""


def standard_motions(model: BodyModel, names: Sequence[str] | None = None, fps: float = 100.0) -> list[Motion]:
    """The motions of :data:`MOTION_LIBRARY` (or the ``names`` among them) for ``model``."""
    names = list(MOTION_LIBRARY) if names is None else list(names)
    unknown = [n for n in names if n not in MOTION_LIBRARY]
    if unknown:
        raise InputError(f"standard_motions: unknown motion(s) {unknown}; known: {sorted(MOTION_LIBRARY)}")
    out = []
    for nm in names:
        fn, kw = MOTION_LIBRARY[nm]
        out.append(fn(model, fps=fps, name=nm, **kw))
    return out


__all__ = ["CATEGORIES", "GENERATORS", "MOTION_LIBRARY", "standard_motions"]
