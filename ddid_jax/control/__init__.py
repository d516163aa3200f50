"""Sampling-based motion control with the torque prior (the paper's Section 6.3), in MuJoCo.

* :mod:`ddid_jax.control.sim`: the simulatable body (:func:`~ddid_jax.control.sim.simulation_body`):
  the dynamics' model with foot spheres, a floor, joint limits, coupled joints as equality
  constraints and PD actuators.
* :mod:`ddid_jax.control.samcon`: SAMCON (Liu et al. 2010) over a reference motion, with a
  feed-forward torque track, batched on MuJoCo's multi-threaded rollout or ``jax.vmap(mjx.step)``.
* :mod:`ddid_jax.control.run`: a database trial tracked with each feed-forward variant (what
  ``ddid control`` runs), its JSON summary and HDF5 result.

Import the modules directly; nothing heavy is imported here.
"""
