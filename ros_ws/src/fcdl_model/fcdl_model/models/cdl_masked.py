"""CDL variant ``cdl_masked`` (Wang et al., 2022, on this framework's network): the shared
masked network with one global causal graph learned from conditional mutual information
(spec cdl_baseline.md §1). The default ``cdl`` (``models/cdl.py``) uses CDL's own networks.

Training loss = the open-loop loss of three forward modes on the same batch, summed:
*full* (every input), *drop* (for every sample and head, one random state input removed)
and *causal* (the current graph). Every ``cmi_every`` updates the training loop hands the
model a held-out batch (:meth:`observe_held_out`): per input i, the gain in each head's
one-step NLL from seeing i (NLL with i removed minus NLL with every input, from the true
states of every step) is the CMI estimate of the edge i -> j;
``cmi <- tau * cmi + (1 - tau) * estimate`` (initialised at the threshold, so every edge
starts present), and an edge is in the graph when its CMI is at least ``cmi_threshold``;
self edges always are. Predictions, roll-outs and planning use the
causal mode.

Deviations from CDL's code (docs/models.md): the shared masked block (sum of per-input
features into a masked per-variable layer) instead of CDL's per-pair feature networks with
element-wise max pooling; every mode rolls out its own predictions; losses are averaged over
variables and steps as for every model here; the CMI estimate uses one-step predictions
from true states (CDL mixes the full roll-out's inputs into the masked one instead: with
every head losing input i at once, an open-loop estimate would credit i with the effect
of its children's errors).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch
from fcdl_sim.spec import FactoredSpec
from torch import Tensor

from ..base import SequenceBatch, variable_nll
from ..config import CDLMaskedConfig
from .common import GlobalGraphModel

MODES = ("full", "drop", "causal")


class CDLMaskedModel(GlobalGraphModel):
    """Masked heads with a global graph from CMI estimates."""

    name = "cdl_masked"

    def __init__(self, spec: FactoredSpec, config: CDLMaskedConfig, seed: int = 0) -> None:
        super().__init__(spec, config, seed)
        c = config
        self.held_out_every = int(c.cmi_every)
        self.register_buffer("cmi", torch.full((self.N, self.Nin), float(c.cmi_threshold)))
        self_edges = torch.zeros(self.N, self.Nin, dtype=torch.bool)
        self_edges[:, : self.N] = torch.eye(self.N, dtype=torch.bool)
        self.register_buffer("_self_edges", self_edges, persistent=False)
        self._mask: Tensor | None = None  # the mode's mask while a loss or CMI pass runs

    # ------------------------------------------------------------------ graph
    def graph(self) -> Tensor:
        """The current global graph, bool ``[N, N+M]``."""
        return (self.cmi >= self.config.cmi_threshold) | self._self_edges

    @contextlib.contextmanager
    def _masking(self, mask: Tensor | None) -> Iterator[None]:
        prev, self._mask = self._mask, mask
        try:
            yield
        finally:
            self._mask = prev

    def _step_mask(self) -> Tensor:
        return self._mask if self._mask is not None else self.graph()

    # ------------------------------------------------------------------ training
    def _drop_mask(self, B: int, device: torch.device) -> Tensor:
        """Per sample and head, every input but one random state input: ``[B, N, N+M]``."""
        drop = torch.randint(0, self.N, (B, self.N), generator=self.generator(), device=device)
        mask = torch.ones(B, self.N, self.Nin, device=device)
        return mask.scatter_(2, drop[..., None], 0.0)

    def loss(self, batch: SequenceBatch) -> tuple[Tensor, dict[str, float]]:
        """Sum of the full, drop and causal modes' open-loop losses; logs per mode, and
        ``pred_loss`` / ``accuracy`` of the causal mode (the one used for planning)."""
        B, device = batch.batch_size, batch.state.device
        masks = {
            "full": torch.ones(self.N, self.Nin, device=device),
            "drop": self._drop_mask(B, device),
            "causal": self.graph().float().to(device),
        }
        total = torch.zeros((), device=device)
        logs: dict[str, float] = {}
        for mode in MODES:
            with self._masking(masks[mode]):
                value, mode_logs = super().loss(batch)
            total = total + value
            logs.update({f"{mode}_{k}": v for k, v in mode_logs.items()})
        logs["pred_loss"] = logs["causal_pred_loss"]
        if "causal_accuracy" in logs:
            logs["accuracy"] = logs["causal_accuracy"]
        logs["loss"] = float(total.detach())
        logs["edges"] = float(self.graph().sum())
        return total, logs

    @torch.no_grad()
    def _one_step_nll(self, batch: SequenceBatch, mask: Tensor) -> Tensor:
        """Per-variable one-step NLL ``[N]`` with ``mask``, from the true state of every step
        of the held-out sequences, averaged over the batch and the steps."""
        state, total = batch.state, torch.zeros(self.N, device=batch.state.device)
        with self._masking(mask):
            for t in range(batch.horizon):
                out = self._forward(self._inputs(state, batch.actions[:, t]), train=False)
                total += variable_nll(self.spec, out.params, batch.next_states[:, t]).mean(0)
                state = batch.next_states[:, t]
        return total / batch.horizon

    @torch.no_grad()
    def observe_held_out(self, batch: SequenceBatch) -> None:
        """One CMI update of every edge from a held-out batch (see the module docstring)."""
        batch.validate(self.spec)
        c = self.config
        device = batch.state.device
        with self._evaluating(), self._shared_tables():
            full = self._one_step_nll(batch, torch.ones(self.N, self.Nin, device=device))
            estimate = torch.full_like(self.cmi, float(c.cmi_threshold))  # self edges
            for i in range(self.Nin):
                mask = torch.ones(self.N, self.Nin, device=device)
                mask[:, i] = 0.0
                if i < self.N:
                    mask[i, i] = 1.0  # a variable's own input is never removed
                gain = self._one_step_nll(batch, mask) - full
                heads = torch.arange(self.N, device=device) != i
                estimate[heads, i] = gain[heads]
        self.cmi.mul_(c.cmi_tau).add_((1.0 - c.cmi_tau) * estimate)
