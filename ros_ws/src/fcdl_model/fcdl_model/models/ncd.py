"""NCD: sample-specific graphs from an auxiliary network on the features (spec §7.2).

The auxiliary net maps the concatenated per-input features to the learned edge logits
(its first layer is the masked block's dense consumer): Linear(no bias) -> BN -> LeakyReLU
per ``aux_dims``, then Linear -> fixed-structure logits -> hard Gumbel-sigmoid (training) /
threshold 0.5 (eval). With code labeling (default on), head j also receives row j of the
sampled, detached mask. Loss = NLL + reg_coef * mean edge probability.
"""

from __future__ import annotations

import torch
from fcdl_sim.spec import FactoredSpec
from torch import Tensor

from ..base import DynamicsModel, StepOutput
from ..config import NCDConfig
from ..graph import EdgeStructure, gumbel_sigmoid_hard, threshold_mask
from .common import bn_mlp, masked_block


class NCDModel(DynamicsModel):
    """Neural causal dynamics with a per-sample graph (no codebook)."""

    name = "ncd"

    def __init__(self, spec: FactoredSpec, config: NCDConfig, seed: int = 0) -> None:
        super().__init__(spec, config, seed)
        gen = torch.Generator().manual_seed(int(seed))
        c = config
        aux = list(c.aux_dims)
        self.block = masked_block(
            spec, c, gen, dense_out=aux[0], label_dim=self.Nin if c.code_labeling else 0
        )
        self.edges = EdgeStructure(self.N, self.M, c.learn_upper, c.learn_action)
        self.aux_net = bn_mlp(0, aux, self.edges.num_learned, gen)

    def _step(self, inputs: Tensor, train: bool) -> StepOutput:
        c = self.config
        feats = self.block.features(inputs)
        logits = self.edges(self.aux_net(feats.consumer))
        if train:
            mask = gumbel_sigmoid_hard(logits, c.mask_tau, self.generator())
        else:
            mask = threshold_mask(logits)
        label = mask.detach() if c.code_labeling else None
        params = self.block.heads(feats, mask, label)
        aux = {"reg": (c.reg_coef, torch.sigmoid(logits).mean())}
        return StepOutput(params, aux, None, mask.detach() > 0.5)
