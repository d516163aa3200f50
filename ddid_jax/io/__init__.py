from ddid_jax.io.c3d import read_c3d_plates  # noqa: F401  (ezc3d is imported inside it)
