"""The stored contact vector ``chi`` <-> :class:`~ddid_jax.dynamics.mjx_engine.FootWrench`.

The motion database, the solvers and the metrics keep per-foot contact as
``chi = (fx, fy, fz, cop_x, cop_z, tau_y)`` (``CHI_FIELDS``, ground frame +Y up, feet ordered
``("r", "l")``): the centre of pressure is stored by its two floor-plane coordinates, its
height being the floor under that foot (``cop_height``, constant per foot and trial). The
dynamics take a :class:`FootWrench`: force (N) and centre of pressure (a 3-D world point, m) per
foot and the free moment about +Y (N m). These two functions are the one conversion between
them, for any leading frame axes. ``xp`` picks the array namespace: ``jax.numpy`` (the
default; vmap / grad / jit safe) or ``numpy`` for host code (the arrays keep their own
precision whatever ``jax_enable_x64`` says, and are never views of the input).
"""

from __future__ import annotations

from types import ModuleType

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ddid_jax.dynamics.mjx_engine import FootWrench

__all__ = ["chi_to_wrench", "wrench_to_chi"]


def chi_to_wrench(
    chi: Float[ArrayLike, "*T 2 6"], cop_height: Float[ArrayLike, " 2"], *, xp: ModuleType = jnp
) -> FootWrench:
    """``chi`` (..., 2, 6) and the floor height per foot (2,) m -> :class:`FootWrench`.

    ``force`` (..., 2, 3) N = ``chi[..., 0:3]``; ``cop`` (..., 2, 3) m = ``(cop_x, cop_height,
    cop_z)``; ``free_moment`` (..., 2) N m = ``chi[..., 5]``. ``xp``: ``jax.numpy`` or ``numpy``
    (module docstring).
    """
    chi = xp.asarray(chi)
    height = xp.broadcast_to(xp.asarray(cop_height, chi.dtype), chi.shape[:-1])
    cop = xp.stack([chi[..., 3], height, chi[..., 4]], axis=-1)
    force, free_moment = chi[..., 0:3], chi[..., 5]
    if xp is np:  # new arrays, as jax.numpy's are: an edit of the wrench never reaches chi
        force, free_moment = force.copy(), free_moment.copy()
    return FootWrench(force=force, cop=cop, free_moment=free_moment)


def wrench_to_chi(wrench: FootWrench, *, xp: ModuleType = jnp) -> Float[Array, "*T 2 6"]:
    """:class:`FootWrench` -> ``chi`` (..., 2, 6) = (fx, fy, fz, cop_x, cop_z, tau_y).

    The COP's height (its y) is not part of ``chi``: it is the floor height ``cop_height`` that
    :func:`chi_to_wrench` takes back. ``xp``: ``jax.numpy`` or ``numpy`` (module docstring).
    """
    force, cop = xp.asarray(wrench.force), xp.asarray(wrench.cop)
    free_moment = xp.asarray(wrench.free_moment)
    return xp.concatenate([force, cop[..., 0:1], cop[..., 2:3], free_moment[..., None]], axis=-1)
