"""Oracle: the masked network with the known global graph as a fixed mask (spec §7.1).

No codebook, no regulariser: loss = prediction NLL. The mask is ``spec.global_graph``
(for Chemical: lower triangle including the diagonal, plus the action column).
"""

from __future__ import annotations

import torch
from fcdl_sim.spec import FactoredSpec
from torch import Tensor

from ..config import ConfigError, OracleConfig
from .common import GlobalGraphModel


def global_mask(spec: FactoredSpec, who: str) -> Tensor:
    """The spec's global graph as a float ``[N, N+M]`` tensor (error when unknown)."""
    graph = spec.global_graph_array()
    if graph is None:
        raise ConfigError(f"model {who!r} needs spec.global_graph, which this spec lacks")
    return torch.as_tensor(graph, dtype=torch.float32)


class OracleModel(GlobalGraphModel):
    """Masked heads with the ground-truth global mask."""

    name = "oracle"

    def __init__(self, spec: FactoredSpec, config: OracleConfig, seed: int = 0) -> None:
        super().__init__(spec, config, seed)
        self.register_buffer("mask", global_mask(spec, self.name), persistent=False)

    def graph(self) -> Tensor:
        return self.mask > 0.5

    def _step_mask(self) -> Tensor:
        return self.mask
