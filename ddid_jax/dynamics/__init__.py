"""Rigid-body dynamics of a :class:`~ddid_jax.model.build.BodyModel`: one signature, two engines.

* :mod:`ddid_jax.dynamics.mjx_engine` — pure JAX on MuJoCo MJX: differentiable, vmapped, jitted
  at the caller's outermost function. The functions re-exported here.
* :mod:`ddid_jax.dynamics.host` — MuJoCo's C engine for fixed-kinematics batches (no XLA
  compile), for preprocessing, the spacetime linearisation and validity checks.

Both read the physical parameters (gravity, segment masses, centres of mass, inertias) from the
one model pytree, so an edited model (:meth:`BodyModel.with_gravity`,
:meth:`~BodyModel.with_body_masses`, :meth:`~BodyModel.with_added_mass`) is the same model to
both. :mod:`ddid_jax.dynamics.wrench` owns the conversion between the stored contact vector
``chi`` and :class:`FootWrench`; :mod:`ddid_jax.constants` the gravity constant.
"""

from ddid_jax.dynamics.mjx_engine import *  # noqa: F401,F403
from ddid_jax.dynamics.mjx_engine import __all__ as _mjx_all

__all__ = list(_mjx_all)
