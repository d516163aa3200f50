"""The stored contact vector ``chi`` <-> :class:`~ddid_jax.dynamics.mjx_engine.FootWrench`.

The motion database, the solvers and the metrics keep per-foot contact as
``chi = (fx, fy, fz, cop_x, cop_z, tau_y)`` (``CHI_FIELDS``, ground frame +Y up, feet ordered
``("r", "l")``): the centre of pressure is stored by its two floor-plane coordinates, its
height being the floor under that foot (``cop_height``, constant per foot and trial). The
dynamics take a :class:`FootWrench`: force (N) and centre of pressure (a 3-D world point, m) per
foot and the free moment about +Y (N m). These two functions are the one conversion between
them; both are pure ``jax.numpy`` (vmap / grad / jit safe) and accept any leading frame axes.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from ddid_jax.dynamics.mjx_engine import FootWrench

__all__ = ["chi_to_wrench", "wrench_to_chi"]


def chi_to_wrench(chi: Float[ArrayLike, "*T 2 6"], cop_height: Float[ArrayLike, " 2"]) -> FootWrench:
    """``chi`` (..., 2, 6) and the floor height per foot (2,) m -> :class:`FootWrench`.

    ``force`` (..., 2, 3) N = ``chi[..., 0:3]``; ``cop`` (..., 2, 3) m = ``(cop_x, cop_height,
    cop_z)``; ``free_moment`` (..., 2) N m = ``chi[..., 5]``.
    """
    chi = jnp.asarray(chi)
    height = jnp.broadcast_to(jnp.asarray(cop_height, chi.dtype), chi.shape[:-1])
    cop = jnp.stack([chi[..., 3], height, chi[..., 4]], axis=-1)
    return FootWrench(force=chi[..., 0:3], cop=cop, free_moment=chi[..., 5])


def wrench_to_chi(wrench: FootWrench) -> Float[Array, "*T 2 6"]:
    """:class:`FootWrench` -> ``chi`` (..., 2, 6) = (fx, fy, fz, cop_x, cop_z, tau_y).

    The COP's height (its y) is not part of ``chi``: it is the floor height ``cop_height`` that
    :func:`chi_to_wrench` takes back.
    """
    force, cop = jnp.asarray(wrench.force), jnp.asarray(wrench.cop)
    free_moment = jnp.asarray(wrench.free_moment)
    return jnp.concatenate([force, cop[..., 0:1], cop[..., 2:3], free_moment[..., None]], axis=-1)
