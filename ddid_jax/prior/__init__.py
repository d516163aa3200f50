"""The data-driven prior of Section 5.2: features (Eq. 14-17), kNN (Eq. 13), local PCA, GMM."""

from ddid_jax.prior.database import PriorData, PriorDatabase
from ddid_jax.prior.features import FeatureLayout, shared_layout
from ddid_jax.prior.local import PriorConfig, PriorModels, global_models, local_models

__all__ = [
    "FeatureLayout", "PriorConfig", "PriorData", "PriorDatabase", "PriorModels", "global_models",
    "local_models", "shared_layout",
]
