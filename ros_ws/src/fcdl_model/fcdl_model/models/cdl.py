"""CDL (Wang et al., 2022) with its own dynamics network (spec cdl_baseline.md §1).

Network (:mod:`.cdl_net`): one feature network per (output, input) pair, element-wise max
over the inputs a head may use, per-variable generative heads.

Training (:meth:`CDLModel.loss`): three forward modes roll out on the same batch, each with
its own hard Gumbel-softmax samples:

* *full*: every input;
* *masked*: per sample and head one random state input dropped; head j sees its own
  rolled-out variable and the *full* roll-out's features of every other input (CDL's
  masked roll-out);
* *causal*: the current CMI graph.

Loss = full + masked + causal NLL, each summed over variables and steps and averaged over
the batch (as in CDL); on every ``cmi_every``-th update (those after which the training loop
makes a CMI update) the causal term is left out, as in CDL.

CMI (:meth:`CDLModel.observe_held_out`, every ``cmi_every`` updates, on a held-out batch):
a full roll-out and N leave-one-out roll-outs in the masked mode (the k-th drops, for head
j, input k if k < j else k + 1: every other state variable and the action once, never the
head's own variable); the CMI of edge i -> j is the batch mean of the step-averaged NLL
increase. ``cmi <- tau * cmi + (1 - tau) * estimate`` (initialised at the threshold), edge
iff ``cmi >= cmi_threshold``, self edges always. Predictions, roll-outs and planning use
the causal mode.
"""

from __future__ import annotations

import torch
from fcdl_sim.spec import FactoredSpec
from torch import Tensor

from ..base import DynamicsModel, Prediction, SequenceBatch, StepOutput, variable_nll
from ..config import CDLConfig
from .cdl_net import CDLNetwork


def _own_head(feat: Tensor, base: Tensor, i: int) -> Tensor:
    """Input i's features ``[B, N, F]`` for the masked mode: head i's own pair from this
    roll-out (``feat``), every other head's from the full one (``base``); an action input
    (``i >= N``) is no head's own variable. Concatenated (its backward takes slices), the
    same values as a ``where`` on a one-hot head mask."""
    if i >= base.shape[1]:
        return base
    return torch.cat([base[:, :i], feat[:, i : i + 1], base[:, i + 1 :]], 1)


class CDLModel(DynamicsModel):
    """CDL's networks with a global graph from CMI estimates."""

    name = "cdl"

    def __init__(self, spec: FactoredSpec, config: CDLConfig, seed: int = 0) -> None:
        super().__init__(spec, config, seed)
        c = config
        self.net = CDLNetwork(
            spec,
            c.feature_dims,
            c.generative_dims,
            torch.Generator().manual_seed(int(seed)),
            learn_std=c.learn_std,
        )
        self.held_out_every = int(c.cmi_every)
        self.register_buffer("cmi", torch.full((self.N, self.Nin), float(c.cmi_threshold)))
        self.register_buffer("updates", torch.zeros((), dtype=torch.long))
        self_edges = torch.zeros(self.N, self.Nin, dtype=torch.bool)
        self_edges[:, : self.N] = torch.eye(self.N, dtype=torch.bool)
        self.register_buffer("_self_edges", self_edges, persistent=False)
        # set while a loss / CMI pass runs: (mask, features to take off-diagonal pairs from)
        self._mode: tuple[Tensor, list[Tensor] | None] | None = None
        self._feats: list[Tensor] | None = None  # the last step's (for the masked mode)

    # ------------------------------------------------------------------ graph
    def graph(self) -> Tensor:
        """The current global graph, bool ``[N, N+M]``."""
        return (self.cmi >= self.config.cmi_threshold) | self._self_edges

    def default_graph(self, B: int, device: torch.device) -> Tensor:
        """The CMI graph, for every sample."""
        return self.graph().to(device)[None].expand(B, -1, -1)

    # ------------------------------------------------------------------ one step
    def _step(self, inputs: Tensor, train: bool) -> StepOutput:
        feats = self.net.features(inputs)
        if self._mode is None:
            mask, base = self.graph(), None
        else:
            mask, base = self._mode
        if base is not None:  # masked mode: own variable from this roll-out, rest from full
            feats = [_own_head(f, b, i) for i, (f, b) in enumerate(zip(feats, base))]
        self._feats = feats
        return StepOutput(self._params(self.net.heads(feats, mask)))

    def _params(self, outs: list[Tensor]) -> list[tuple[Tensor, ...]]:
        c = self.config
        params: list[tuple[Tensor, ...]] = []
        for var, y in zip(self.spec.state, outs):
            if var.kind == "categorical":
                params.append((y,))
            elif c.learn_std:
                mean, log_std = y[:, : var.dim], y[:, var.dim :]
                params.append((mean, torch.exp(log_std.clamp(c.log_std_min, c.log_std_max))))
            else:
                params.append((y, torch.ones_like(y)))
        return params

    def _modes_rollout(
        self, batch: SequenceBatch, masks: dict[str, Tensor], train: bool
    ) -> dict[str, Tensor]:
        """Roll out the modes of ``masks`` ("full" first; any other name is a masked-mode
        roll-out on the full one's features) and return per mode the NLL ``[B, H, N]``;
        in training also ``"<mode>_correct"`` counts."""
        state = {m: batch.state for m in masks}
        nll = {m: [] for m in masks}
        correct: dict[str, Tensor] = {}
        for t in range(batch.horizon):
            target = batch.next_states[:, t]
            full_feats = None
            for mode, mask in masks.items():
                base = None if mode in ("full", "causal") else full_feats
                self._mode = (mask, base)
                try:
                    out = self._forward(self._inputs(state[mode], batch.actions[:, t]), train)
                finally:
                    self._mode = None
                if mode == "full":
                    full_feats = self._feats
                self._feats = None
                nll[mode].append(variable_nll(self.spec, out.params, target))
                if train:
                    with torch.no_grad():
                        ok = Prediction(self.spec, out.params).correct(target)
                        correct[mode] = correct.get(mode, 0) + ok.float().sum()
                    if t < batch.horizon - 1:
                        nxt = self._sample_next(out.params)
                        if not self.config.rollout_grad:
                            nxt = nxt.detach()
                        state[mode] = nxt
                elif t < batch.horizon - 1:
                    state[mode] = Prediction(self.spec, out.params).mode()
        res = {m: torch.stack(v, dim=1) for m, v in nll.items()}
        res.update({f"{m}_correct": v for m, v in correct.items()})
        return res

    # ------------------------------------------------------------------ training
    def _drop_mask(self, B: int, device: torch.device) -> Tensor:
        """Per sample and head, every input but one random state input: bool ``[B, N, Nin]``."""
        drop = torch.randint(0, self.N, (B, self.N), generator=self.generator(), device=device)
        mask = torch.ones(B, self.N, self.Nin, dtype=torch.bool, device=device)
        return mask.scatter_(2, drop[..., None], False)

    def loss(self, batch: SequenceBatch) -> tuple[Tensor, dict[str, float]]:
        """Full + masked + causal NLL (summed over variables and steps, mean over the batch;
        the causal term left out on CMI-update steps). ``pred_loss`` / ``accuracy``: the
        causal mode's, per variable and step (comparable with the other models)."""
        batch.validate(self.spec)
        self.train()
        B, H, device = batch.batch_size, batch.horizon, batch.state.device
        self.updates += 1
        skip_causal = int(self.updates) % self.held_out_every == 0
        masks = {
            "full": torch.ones(self.N, self.Nin, dtype=torch.bool, device=device),
            "masked": self._drop_mask(B, device),
            "causal": self.graph().to(device),
        }
        with self._shared_tables():
            res = self._modes_rollout(batch, masks, train=True)
        total = torch.zeros((), device=device)
        logs: dict[str, float] = {}
        n_cat = sum(v.kind == "categorical" for v in self.spec.state)
        for mode in masks:
            term = res[mode].sum(dim=(1, 2)).mean()
            if not (mode == "causal" and skip_causal):
                total = total + term
            logs[f"{mode}_pred_loss"] = float(res[mode].detach().mean())
            if n_cat:
                logs[f"{mode}_accuracy"] = float(res[f"{mode}_correct"]) / (B * H * n_cat)
        logs["pred_loss"] = logs["causal_pred_loss"]
        if n_cat:
            logs["accuracy"] = logs["causal_accuracy"]
        logs["loss"] = float(total.detach())
        logs["causal_term"] = 0.0 if skip_causal else 1.0
        logs["edges"] = float(self.graph().sum())
        return total, logs

    def _leave_one_out(self, k: int, device: torch.device) -> Tensor:
        """Mask ``[N, Nin]`` without input k for heads j > k and input k + 1 for j <= k."""
        mask = torch.ones(self.N, self.Nin, dtype=torch.bool, device=device)
        for j in range(self.N):
            mask[j, k if k < j else k + 1] = False
        return mask

    @torch.no_grad()
    def observe_held_out(self, batch: SequenceBatch) -> None:
        """One CMI update of every edge from a held-out batch (see the module docstring)."""
        batch.validate(self.spec)
        c, N, device = self.config, self.N, batch.state.device
        masks = {"full": torch.ones(N, self.Nin, dtype=torch.bool, device=device)}
        masks.update({f"loo{k}": self._leave_one_out(k, device) for k in range(N)})
        with self._evaluating(), self._shared_tables():
            res = self._modes_rollout(batch, masks, train=False)
        full = res["full"].mean(1)  # [B, N], averaged over steps
        estimate = torch.full_like(self.cmi, float(c.cmi_threshold))  # self edges
        for k in range(N):
            gain = (res[f"loo{k}"].mean(1) - full).mean(0)  # [N]
            for j in range(N):
                estimate[j, k if k < j else k + 1] = gain[j]
        self.cmi.mul_(c.cmi_tau).add_((1.0 - c.cmi_tau) * estimate)
