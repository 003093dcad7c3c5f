"""PAnDR's learning package: pure torch, no FastAPI, no SQL.

Arrays and configs in, modules and metrics out. One module per idea of the paper; the
map from each equation to its function is docs/learner.md.
"""

from server.learning.algorithms import ALGORITHMS, AlgorithmSpec, get_algorithm
from server.learning.checkpoint import (
    decoder_to_safetensors,
    model_from_safetensors,
    model_to_safetensors,
    value_to_safetensors,
)
from server.learning.data import OfflineData
from server.learning.inference import (
    adapt,
    decode_actions,
    encode_behaviour,
    encode_context,
    predict_value,
)
from server.learning.model import TrainedModel
from server.learning.presets import PRESETS, TrainConfig, make_config
from server.learning.trainer import Cancelled, train

__all__ = [
    "ALGORITHMS",
    "PRESETS",
    "AlgorithmSpec",
    "Cancelled",
    "OfflineData",
    "TrainConfig",
    "TrainedModel",
    "adapt",
    "decode_actions",
    "decoder_to_safetensors",
    "encode_behaviour",
    "encode_context",
    "get_algorithm",
    "make_config",
    "model_from_safetensors",
    "model_to_safetensors",
    "predict_value",
    "train",
    "value_to_safetensors",
]
