"""Small building blocks shared by the models (explicitly seeded initialisation)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from fcdl_sim.spec import FactoredSpec
from torch import Tensor, nn
from torch.nn.utils import skip_init

from ..base import DynamicsModel, StepOutput
from ..masked import MaskedBlock


def vq_linear(n_in: int, n_out: int, bias: bool, gen: torch.Generator) -> nn.Linear:
    """Linear with the VQ / NCD-aux init: W ~ U(+-sqrt(1.5/in)), b ~ U(+-1/sqrt(in))."""
    layer = skip_init(nn.Linear, n_in, n_out, bias=bias)  # no draw from the global stream
    with torch.no_grad():
        layer.weight.uniform_(-math.sqrt(1.5 / n_in), math.sqrt(1.5 / n_in), generator=gen)
        if bias:
            layer.bias.uniform_(-1 / math.sqrt(n_in), 1 / math.sqrt(n_in), generator=gen)
    return layer


def default_linear(n_in: int, n_out: int, gen: torch.Generator, bias: bool = True) -> nn.Linear:
    """Linear with PyTorch's default init (U(+-1/sqrt(in)) for weight and bias), seeded."""
    layer = skip_init(nn.Linear, n_in, n_out, bias=bias)  # no draw from the global stream
    bound = 1 / math.sqrt(n_in)
    with torch.no_grad():
        layer.weight.uniform_(-bound, bound, generator=gen)
        if bias:
            layer.bias.uniform_(-bound, bound, generator=gen)
    return layer


def bn_mlp(n_in: int, dims: Sequence[int], n_out: int, gen: torch.Generator) -> nn.Sequential:
    """[Linear(no bias) -> BatchNorm1d -> LeakyReLU(0.01)] per hidden dim, then Linear.

    The first Linear is omitted when ``n_in`` is 0 (the caller supplies its output).
    """
    layers: list[nn.Module] = []
    prev = n_in
    for i, d in enumerate(dims):
        if not (i == 0 and n_in == 0):
            layers.append(vq_linear(prev, d, False, gen))
        layers += [nn.BatchNorm1d(d, momentum=0.1, eps=1e-5), nn.LeakyReLU(0.01)]
        prev = d
    layers.append(vq_linear(prev, n_out, True, gen))
    return nn.Sequential(*layers)


def masked_block(spec: FactoredSpec, config, gen: torch.Generator, **extra) -> MaskedBlock:  # noqa: ANN001, ANN003
    """The shared masked block with a masked-network config's sizes and output options
    (``extra``: the block's optional inputs, e.g. ``dense_out``, ``label_dim``)."""
    return MaskedBlock(
        spec,
        feature_dim=config.feature_dim,
        head_dims=config.head_dims,
        generator=gen,
        learn_std=config.learn_std,
        log_std_min=config.log_std_min,
        log_std_max=config.log_std_max,
        **extra,
    )


class GlobalGraphModel(DynamicsModel):
    """Masked heads with one graph for every sample (Oracle, CDL, GRADER): subclasses give
    :meth:`graph`; the loss is the prediction NLL unless they add terms."""

    def __init__(self, spec: FactoredSpec, config, seed: int = 0) -> None:  # noqa: ANN001
        super().__init__(spec, config, seed)
        self.block = masked_block(spec, config, torch.Generator().manual_seed(int(seed)))

    def graph(self) -> Tensor:
        """The global graph, bool ``[N, N+M]``."""
        raise NotImplementedError

    def _step_mask(self) -> Tensor:
        """The mask of one step (the graph unless a subclass says otherwise)."""
        return self.graph()

    def _step(self, inputs: Tensor, train: bool) -> StepOutput:
        return StepOutput(self.block.heads(self.block.features(inputs), self._step_mask()))

    def default_graph(self, B: int, device: torch.device) -> Tensor:
        """The global graph, for every sample."""
        return self.graph().to(device)[None].expand(B, -1, -1)
