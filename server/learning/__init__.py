"""PAnDR's learning package: pure torch, no FastAPI, no SQL.

Arrays and configs in, modules and metrics out. One module per idea of the paper; the
map from each equation to its function is docs/learner.md.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the checker sees the real names; at run time __getattr__ imports them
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

# name -> module: the package's public API, imported on first use (PEP 562), so that the
# server can read a preset or a config without importing torch (about 1.4 s here)
_EXPORTS = {
    "ALGORITHMS": "algorithms",
    "AlgorithmSpec": "algorithms",
    "get_algorithm": "algorithms",
    "decoder_to_safetensors": "checkpoint",
    "model_from_safetensors": "checkpoint",
    "model_to_safetensors": "checkpoint",
    "value_to_safetensors": "checkpoint",
    "OfflineData": "data",
    "adapt": "inference",
    "decode_actions": "inference",
    "encode_behaviour": "inference",
    "encode_context": "inference",
    "predict_value": "inference",
    "TrainedModel": "model",
    "PRESETS": "presets",
    "TrainConfig": "presets",
    "make_config": "presets",
    "Cancelled": "trainer",
    "train": "trainer",
}

__all__ = [
    "ALGORITHMS",
    "AlgorithmSpec",
    "Cancelled",
    "OfflineData",
    "PRESETS",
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


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{module}"), name)
