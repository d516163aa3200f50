"""Physics-based motion editing and foot-skate filtering (the paper's Section 6.1-6.2).

Landed so far: what the editors are judged by and the kinematic baseline beside them. Import the
modules directly (``from ddid_jax.edit import validity``); nothing heavy is imported here.
"""
