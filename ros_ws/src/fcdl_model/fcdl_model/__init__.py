"""fcdl_model: dynamics models (FCDL and baselines), VQ codebook, checkpoints.

Pure Python + PyTorch (no ROS imports). Library calls (docs/api.md): :func:`build_model`,
:func:`make_buffer` / :func:`random_buffer` (replay buffers), :class:`Trainer` (updates on a
buffer), :func:`save_checkpoint` / :func:`load_checkpoint`; metrics in :mod:`fcdl_model.metrics`.
"""

from __future__ import annotations

from typing import Any

import torch
from fcdl_sim.spec import FactoredSpec

from .base import DynamicsModel, Prediction, RolloutResult, SequenceBatch
from .buffers import make_buffer, random_buffer
from .checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from .config import ConfigError, config_from_dict
from .data import collect_random_episodes
from .replay import EpisodeReplayBuffer
from .trainer import Trainer

MODEL_NAMES = (
    "fcdl",
    "ncd",
    "oracle",
    "cdl",
    "cdl_masked",
    "grader",
    "mlp",
    "modular",
    "gnn",
    "nps",
)


def _model_class(name: str) -> type[DynamicsModel]:
    if name == "fcdl":
        from .models.fcdl import FCDLModel

        return FCDLModel
    if name == "mlp":
        from .models.mlp import MLPModel

        return MLPModel
    if name == "ncd":
        from .models.ncd import NCDModel

        return NCDModel
    if name == "oracle":
        from .models.oracle import OracleModel

        return OracleModel
    if name == "cdl":
        from .models.cdl import CDLModel

        return CDLModel
    if name == "cdl_masked":
        from .models.cdl_masked import CDLMaskedModel

        return CDLMaskedModel
    if name == "grader":
        from .models.grader import GRADERModel

        return GRADERModel
    if name == "modular":
        from .models.modular import ModularModel

        return ModularModel
    if name == "gnn":
        from .models.gnn import GNNModel

        return GNNModel
    if name == "nps":
        from .models.nps import NPSModel

        return NPSModel
    raise ConfigError(f"unknown model {name!r} (known: {', '.join(MODEL_NAMES)})")


def build_model(
    name: str,
    spec: FactoredSpec,
    config: dict[str, Any] | None = None,
    device: str | torch.device = "cpu",
    seed: int = 0,
) -> DynamicsModel:
    """Build dynamics model ``name`` for ``spec`` (config: plain dict of overrides).

    Parameters are initialised from ``seed`` (same seed -> same parameters); sampling noise
    uses the model's own generator derived from the seed.
    """
    cls = _model_class(name)
    cfg = config_from_dict(name, config)
    model = cls(spec, cfg, seed=seed)
    return model.to(device)


__all__ = [
    "MODEL_NAMES",
    "CheckpointError",
    "ConfigError",
    "DynamicsModel",
    "EpisodeReplayBuffer",
    "Prediction",
    "RolloutResult",
    "SequenceBatch",
    "Trainer",
    "build_model",
    "collect_random_episodes",
    "config_from_dict",
    "load_checkpoint",
    "make_buffer",
    "random_buffer",
    "save_checkpoint",
]
