"""Feature maps phi: observations -> [0, 1]^k: handcrafted, RBF, subsets and learned."""

from .base import FeatureMap, feature_table
from .box_rbf import CARTPOLE_BOUNDS, BoxRBFFeatures
from .coord import CoordEncoder
from .grid import PAPER_FEATURE_NAMES, OneHotFeatures, PaperGridFeatures
from .learned import (
    SIGMOID_LIPSCHITZ,
    CNNEncoder,
    LocalCNNEncoder,
    MLPEncoder,
    averaged_activation_bound,
    conv_operator_norm_bound,
    effective_weight,
)
from .rbf import RBFFeatures
from .registry import FEATURE_KINDS, LEARNED_DEFAULT_DIM, LEARNED_ENCODERS, make_features
from .subset import (
    FEATURE_ALIASES,
    FeatureSpec,
    FeatureSubset,
    feature_lipschitz_bounds,
    parse_feature_spec,
    resolve_feature_names,
    select_features,
)

__all__ = [
    "CARTPOLE_BOUNDS",
    "FEATURE_ALIASES",
    "FEATURE_KINDS",
    "LEARNED_DEFAULT_DIM",
    "LEARNED_ENCODERS",
    "PAPER_FEATURE_NAMES",
    "SIGMOID_LIPSCHITZ",
    "BoxRBFFeatures",
    "CNNEncoder",
    "CoordEncoder",
    "FeatureMap",
    "FeatureSpec",
    "FeatureSubset",
    "LocalCNNEncoder",
    "MLPEncoder",
    "OneHotFeatures",
    "PaperGridFeatures",
    "RBFFeatures",
    "averaged_activation_bound",
    "conv_operator_norm_bound",
    "effective_weight",
    "feature_lipschitz_bounds",
    "feature_table",
    "make_features",
    "parse_feature_spec",
    "resolve_feature_names",
    "select_features",
]
