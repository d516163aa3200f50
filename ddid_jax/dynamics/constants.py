"""Physical constants shared by every module (one owner each)."""

STANDARD_GRAVITY: float = 9.80665
"""Standard gravity [m/s^2] (ISO 80000-3), OpenSim's default; a model's own gravity vector is
runtime data of the model (:attr:`ddid_jax.model.build.BodyModel.gravity`)."""

__all__ = ["STANDARD_GRAVITY"]
