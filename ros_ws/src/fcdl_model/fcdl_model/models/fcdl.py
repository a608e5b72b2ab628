"""FCDL: VQ codebook of events, each decoding to a local causal graph (spec §1-3).

Per step: shared per-input features F -> VQ encoder (its first layer is the masked block's
dense consumer) -> EMA codebook (straight-through) -> decoder -> fixed-structure edge
logits -> hard Gumbel-sigmoid mask (training) / threshold 0.5 (eval) -> masked heads.
Loss per step: NLL + reg_coef * mean edge probability (all N x (N+M) entries) +
commit_coef * commitment MSE; averaged over the roll-out steps by the base class.
"""

from __future__ import annotations

import contextlib

import torch
import torch.nn.functional as Fn
from fcdl_sim.spec import FactoredSpec
from torch import Tensor

from .. import table_cache
from ..base import DynamicsModel, StepOutput
from ..config import FCDLConfig
from ..graph import EdgeStructure, gumbel_sigmoid_hard, threshold_mask
from ..vq import EMACodebook
from .common import bn_mlp, masked_block


class FCDLModel(DynamicsModel):
    """Fine-grained causal dynamics with a quantized codebook of events."""

    name = "fcdl"
    has_codes = True

    def __init__(self, spec: FactoredSpec, config: FCDLConfig, seed: int = 0) -> None:
        super().__init__(spec, config, seed)
        gen = torch.Generator().manual_seed(int(seed))
        c = config
        enc = list(c.vq_encode_dims)
        self.block = masked_block(
            spec, c, gen, dense_out=enc[0], label_dim=c.codebook_size if c.code_labeling else 0
        )
        # encoder after its first layer (which lives in the block): BN -> LReLU -> ...
        self.encoder = bn_mlp(0, enc, c.code_dim, gen)
        self.codebook = EMACodebook(
            c.codebook_size,
            c.code_dim,
            gen,
            decay=c.ema_decay,
            eps=c.ema_eps,
            revive_threshold=c.revive_threshold,
            revive_warmup=c.revive_warmup,
            kmeans_init=c.kmeans_init,
            kmeans_iters=c.kmeans_iters,
        )
        self.edges = EdgeStructure(self.N, self.M, c.learn_upper, c.learn_action)
        self.decoder = bn_mlp(c.code_dim, list(c.vq_decode_dims), self.edges.num_learned, gen)
        self._cache: dict | None = None  # set by shared_tables()

    def _step(self, inputs: Tensor, train: bool) -> StepOutput:
        c = self.config
        feats = self.block.features(inputs)
        h = self.encoder(feats.consumer)
        quant, z, commit = self.codebook(h, self.generator() if train else None)
        if train:
            logits = self.edges(self.decoder(quant))
            mask = gumbel_sigmoid_hard(logits, c.mask_tau, self.generator())
            probs = torch.sigmoid(logits)
            adjacency = mask.detach() > 0.5
        else:
            mask = self._code_masks()[z]
            adjacency = mask > 0.5
        label = None
        if c.code_labeling:
            label = Fn.one_hot(z, c.codebook_size).to(inputs.dtype)
        params = self.block.heads(feats, mask, label)
        aux = {"commit": (c.commit_coef, commit)}
        if train:  # the sparsity term is a training loss only
            aux["reg"] = (c.reg_coef, probs.mean())
        return StepOutput(params, aux, z, adjacency)

    def _code_masks(self) -> Tensor:
        """Eval masks of every code ``[K, N, N+M]``, decoded once per weights (kept across
        eval calls)."""
        cache = self._cache
        masks = None if cache is None else cache.get("code_masks")
        if masks is None:
            masks = threshold_mask(self.edges(self.decoder(self.codebook.embed.t())))
            if cache is not None:
                cache["code_masks"] = masks
        return masks

    def local_graph(self, state: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """Event codes and their decoded graphs; only the quantizer runs (no heads)."""
        with self._evaluating(), self._shared_tables():
            inputs = self._model_inputs(self._inputs(state, action))
            h = self.encoder(self.block.features(inputs).consumer)
            codes = self.codebook.assign(h)
            return codes, self._code_masks()[codes] > 0.5

    def shared_tables(self, key: tuple | None = None) -> contextlib.AbstractContextManager[None]:
        """Keep the decoded per-code masks across evaluation calls until the weights (or the
        codebook) change (:mod:`fcdl_model.table_cache`)."""
        return table_cache.shared_tables(self, key)

    @torch.no_grad()
    def code_graphs(self) -> tuple[Tensor, Tensor]:
        """Per-code edge probabilities ``[K, N, N+M]`` and eval adjacency (bool), decoded
        in eval mode (BatchNorm running statistics)."""
        was = self.training
        self.eval()
        try:
            logits = self.edges(self.decoder(self.codebook.embed.t()))
        finally:
            self.train(was)
        probs = torch.sigmoid(logits)
        return probs, probs > 0.5
