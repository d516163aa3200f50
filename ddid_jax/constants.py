"""Physical constants and conventions shared by every module (one owner each, lowest layer)."""

STANDARD_GRAVITY: float = 9.80665
"""Standard gravity [m/s^2] (ISO 80000-3), OpenSim's default. A model's own gravity vector is
runtime data of the model (:attr:`ddid_jax.model.build.BodyModel.gravity`)."""

UP_AXIS: int = 1
"""The vertical axis of the ground frame (+Y up, OpenSim's convention); floor axes are X and Z."""

__all__ = ["STANDARD_GRAVITY", "UP_AXIS"]
