"""Physics-based motion editing and foot-skate filtering (the paper's Section 6.1-6.2).

* :mod:`ddid_jax.edit.editor`: the paper's Eq. 23 as a solver (:func:`~ddid_jax.edit.editor.edit_motion`):
  the motion, its contact and the prior's coefficients are unknown under an edit of friction,
  gravity or segment masses (:class:`~ddid_jax.edit.editor.Edit`), with named user constraints.
* :mod:`ddid_jax.edit.run`: a database trial edited or foot-skate filtered (what ``ddid edit`` and
  ``ddid filter`` run), its JSON summary, HDF5 result and OpenSim files.
* :mod:`ddid_jax.edit.validity`: what the editors are judged by, measured outside them (host MuJoCo
  inverse dynamics under the edited physics).
* :mod:`ddid_jax.edit.foot_lock`: the kinematic foot-lock baseline and the seeded foot skate.

Import the modules directly (``from ddid_jax.edit.editor import edit_motion``); nothing heavy is
imported here.
"""
