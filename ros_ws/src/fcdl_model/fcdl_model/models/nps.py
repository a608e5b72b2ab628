"""NPS: neural production systems (Goyal et al., 2021) as a factored dynamics model.

Structure (as in CDL's public NPS baseline; paper Table 6 sizes): a feature encoder per
state variable (first layer one-hot/value -> 128 with ReLU, then per-variable layers; ReLU
between layers, none after the last) and one for the whole action; learned rule
embeddings; for every next-state variable j (a "slot"):

* a *rule selector*: attention of a query from j's feature against keys from the rule
  embeddings -> one rule (hard Gumbel-softmax, straight-through, in training; argmax at
  eval);
* a *condition selector*: attention of a query from j's feature against keys from the
  action feature and every state feature -> one context input;
* the chosen rule's MLP on ``[feature_j, context feature]`` (ReLU between its layers and
  after the last) and a per-rule, per-variable output layer.

Attention: ``q = x_j W_q + b_q`` (per slot), ``k = y W_k + b_k`` (per key), logits
``q . k / sqrt(d)``; weights ~ U(+-sqrt(d)), biases 0, rule embeddings ~ N(0, 1) (CDL's
code). Other layers ~ U(+-sqrt(6/out)), biases U(+-1/sqrt(out)).

Each rule runs with gradient only on the rows that chose it; in training every rule's
output is also computed without gradient for the straight-through gradient of the rule
choice (:meth:`NPSModel._add_selector_gradient`). The model reports the dense graph.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as Fn
from fcdl_sim.spec import FactoredSpec
from torch import Tensor, nn

from ..base import DynamicsModel, StepOutput, exact_one_hot
from ..config import NPSConfig
from ..rollout_memo import first_rows
from .cdl_net import _layer
from .mlp import split_outputs


def _attention(n_query: int, q_dim: int, n_key: int, k_dim: int, d: int, gen: torch.Generator):  # noqa: ANN202
    a = math.sqrt(d)
    params = []
    for n, dim in ((n_query, q_dim), (n_key, k_dim)):
        w = nn.Parameter(torch.empty(n, dim, d))
        with torch.no_grad():
            w.uniform_(-a, a, generator=gen)
        params += [w, nn.Parameter(torch.zeros(n, 1, d))]
    return nn.ParameterList(params)


def _hard_gumbel(logits: Tensor, gen: torch.Generator) -> Tensor:
    """Straight-through hard Gumbel-softmax sample (value exactly one-hot), tau 1."""
    u = torch.rand(logits.shape, generator=gen, device=logits.device)
    soft = torch.softmax(logits - torch.log(-torch.log(u.clamp(1e-10, 1.0 - 1e-7))), dim=-1)
    hard = Fn.one_hot(soft.argmax(-1), logits.shape[-1]).to(soft.dtype)
    return hard + (soft - soft.detach())


class NPSModel(DynamicsModel):
    """Rule slots with learned rule and condition selection (dense graph)."""

    name = "nps"

    def __init__(self, spec: FactoredSpec, config: NPSConfig, seed: int = 0) -> None:
        super().__init__(spec, config, seed)
        gen = torch.Generator().manual_seed(int(seed))
        c = config
        N, R = self.N, int(c.num_rules)
        fd = [int(d) for d in c.feature_dims]
        E = fd[-1]
        self.E, self.R = E, R
        # action encoder (one network for the whole action vector)
        self.act = nn.ParameterList()
        prev = spec.action_width
        for d in fd:
            self.act.extend(_layer((prev,), d, gen))
            prev = d
        # state encoders: first layer per variable, later layers stacked [N, ., .]
        self.st1 = nn.ParameterList()
        for v in spec.state:
            self.st1.extend(_layer((v.width,), fd[0], gen))
        self.st = nn.ParameterList()
        for a, b in zip(fd[:-1], fd[1:]):
            self.st.extend(_layer((N, a), b, gen))
        self.rule_embed = nn.Parameter(
            torch.randn(R, int(c.rule_embed_dim), generator=gen, dtype=torch.float32)
        )
        self.rule_sel = _attention(N, E, R, int(c.rule_embed_dim), int(c.selector_dim), gen)
        self.cond_sel = _attention(N, E, N + 1, E, int(c.selector_dim), gen)
        self.rule = nn.ParameterList()
        prev = 2 * E
        for d in c.rule_dims:
            self.rule.extend(_layer((R, prev), int(d), gen))
            prev = int(d)
        self.out_width = [
            v.n if v.kind == "categorical" else v.dim * (2 if c.learn_std else 1)
            for v in spec.state
        ]
        self.out = nn.ParameterList()
        for o in self.out_width:
            self.out.extend(_layer((R, prev), o, gen))

    # ------------------------------------------------------------------ pieces
    @staticmethod
    def _mlp(x: Tensor, params: nn.ParameterList) -> Tensor:
        n = len(params) // 2
        for k in range(n):
            w, b = params[2 * k], params[2 * k + 1]
            x = torch.baddbmm(b, x, w) if w.dim() == 3 else torch.addmm(b, x, w)
            if k < n - 1:
                x = torch.relu(x)
        return x

    def _encode(self, inputs: Tensor) -> tuple[Tensor, Tensor]:
        """State features ``[N, B, E]`` and action feature ``[B, E]``."""
        sw = self.spec.state_width
        state, action = inputs[:, :sw], inputs[:, sw:]
        first = [
            torch.relu(torch.addmm(self.st1[2 * j + 1], state[:, sl], self.st1[2 * j]))
            for j, sl in enumerate(self.spec.state_slices())
        ]
        h = torch.stack(first)  # [N, B, F0]
        if len(self.st):
            h = self._mlp(h, self.st)
        return h, self._mlp(action, self.act)

    def _attend(self, att: nn.ParameterList, q: Tensor, k: Tensor) -> Tensor:
        """Logits ``[B, N, K]`` of queries ``q [N, B, .]`` against keys ``k [K, B|1, .]``."""
        wq, bq, wk, bk = att
        query = torch.baddbmm(bq, q, wq)  # [N, B, d]
        key = torch.baddbmm(bk, k, wk)  # [K, B|1, d]
        logits = torch.einsum("nbd,kbd->bnk", query, key.expand(-1, q.shape[1], -1))
        return logits / math.sqrt(wq.shape[-1])

    def selections(self, inputs: Tensor, train: bool) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``(state features [N,B,E], slot features [N+1,B,E], rule one-hot [B,N,R],
        condition one-hot [B,N,N+1])`` (hard samples in training, argmax at eval)."""
        st, af = self._encode(inputs)
        sa = torch.cat([af[None], st], dim=0)  # slot 0: the action, then the states
        rule_logits = self._attend(self.rule_sel, st, self.rule_embed[:, None, :])
        cond_logits = self._attend(self.cond_sel, st, sa)
        if train:
            gen = self.generator()
            rule, cond = _hard_gumbel(rule_logits, gen), _hard_gumbel(cond_logits, gen)
        else:
            rule = Fn.one_hot(rule_logits.argmax(-1), self.R).to(st.dtype)
            cond = Fn.one_hot(cond_logits.argmax(-1), self.N + 1).to(st.dtype)
        return st, sa, rule, cond

    def _step(self, inputs: Tensor, train: bool) -> StepOutput:
        st, sa, rule, cond = self.selections(inputs, train)
        ctx = torch.einsum("bnm,mbe->nbe", cond, sa)
        rin = torch.cat([st, ctx], dim=-1)  # [N, B, 2E]
        outs = self._chosen_rule_outputs(rin, rule.argmax(-1))
        if rule.requires_grad:
            outs = self._add_selector_gradient(outs, rin, rule, self._rule_row_keys(inputs, cond))
        c = self.config
        y = torch.cat(outs, dim=-1)
        return StepOutput(split_outputs(self.spec, y, c.learn_std, c.log_std_min, c.log_std_max))

    def _chosen_rule_outputs(self, rin: Tensor, chosen: Tensor) -> list[Tensor]:
        """Per slot j the output ``[B, o_j]`` of the rule each row chose (``chosen [B, N]``):
        each rule runs only on its rows."""
        N, B = self.N, rin.shape[1]
        rows_rule = chosen.t().reshape(-1)  # [N*B], row = (j, b)
        flat = rin.reshape(N * B, -1)
        n = len(self.rule) // 2
        # rows grouped by rule (each group in row order), one gather in and one scatter out,
        # and per-rule parameter views by unbind: a gather or [r] per rule would cost its
        # backward a zero-filled [N*B, in] or [R, in, D] gradient per rule used
        order = torch.argsort(rows_rule, stable=True)
        rules, counts = torch.unique_consecutive(rows_rule[order], return_counts=True)
        layers = [(self.rule[2 * k].unbind(0), self.rule[2 * k + 1].unbind(0)) for k in range(n)]
        hs = []
        for r, h in zip(rules.tolist(), flat.index_select(0, order).split(counts.tolist())):
            for w, b in layers:
                h = torch.relu(torch.addmm(b[r], h, w[r]))
            hs.append(h)
        h_all = flat.new_empty(N * B, hs[0].shape[-1]).index_copy_(0, order, torch.cat(hs))
        ch = chosen.t()  # [N, B]
        outs = []
        for j, hj in enumerate(h_all.view(N, B, -1).unbind(0)):
            w, b = self.out[2 * j][ch[j]], self.out[2 * j + 1][ch[j]]  # [B, h, o], [B, 1, o]
            outs.append(torch.baddbmm(b, hj[:, None, :], w).squeeze(1))
        return outs

    def _rule_row_keys(self, inputs: Tensor, cond: Tensor) -> Tensor | None:
        """An integer per rule-network row ``(j, b)``, ``[N, B]``, equal exactly when the
        rows' inputs ``[feature_j, context feature]`` are: (j, class of j, chosen slot,
        its class). None unless every state variable and the one action are categorical
        and given exactly one-hot (then the features are functions of the classes)."""
        spec = self.spec
        if len(spec.action) != 1 or any(
            v.kind != "categorical" for v in (*spec.state, *spec.action)
        ):
            return None
        sw = spec.state_width
        parts = [inputs[:, sl] for sl in spec.state_slices()] + [inputs[:, sw:]]
        if not all(exact_one_hot(x.detach()) for x in parts):
            return None
        cls = torch.stack([x.detach().argmax(-1) for x in parts])  # [N + 1, B], action last
        slot_cls = torch.cat([cls[-1:], cls[:-1]])  # in slot order: the action, then states
        slot = cond.detach().argmax(-1).t()  # [N, B]
        C = max(v.n for v in (*spec.state, *spec.action))
        j = torch.arange(self.N, device=inputs.device)[:, None]
        return ((j * C + cls[:-1]) * (self.N + 1) + slot) * C + slot_cls.gather(0, slot)

    def _add_selector_gradient(
        self, outs: list[Tensor], rin: Tensor, rule: Tensor, keys: Tensor | None = None
    ) -> list[Tensor]:
        """The straight-through rule choice's gradient: ``sum_r (rule_r - sg(rule_r)) y_r``
        (zero in value) with every rule's output ``y_r`` computed without gradient. Equal to
        weighting all rules' outputs by the sample (the unchosen rules' weights are zero in
        value, so their networks get no gradient); the update takes about half the CPU.
        With ``keys`` (:meth:`_rule_row_keys`) each distinct row runs once."""
        N, B = self.N, rin.shape[1]
        flat = rin.detach().reshape(N * B, -1)
        if keys is None:
            inverse = torch.arange(N * B, device=rin.device).view(N, B)
            counts = [B] * N
        else:  # sorted distinct keys: node j's rows come before node j + 1's
            uniq, inverse = torch.unique(keys.reshape(-1), sorted=True, return_inverse=True)
            first = first_rows(inverse, uniq.numel())  # row j * B + b
            flat = flat.index_select(0, first)
            counts = torch.bincount(first // B, minlength=N).tolist()
            inverse = inverse.view(N, B)
        h = self._every_rule_hidden(flat)  # [R, rows, D]
        zero = rule - rule.detach()  # [B, N, R], exactly zero; carries the selector gradient
        res, start = [], 0
        for j, y in enumerate(outs):
            with torch.no_grad():
                hj = h[:, start : start + counts[j]]
                y_all = torch.baddbmm(self.out[2 * j + 1], hj, self.out[2 * j])  # [R, U_j, o]
                y_all = y_all.index_select(1, inverse[j] - start)  # [R, B, o]
            start += counts[j]
            res.append(y + torch.einsum("rbo,br->bo", y_all, zero[:, j]))
        return res

    @torch.no_grad()
    def _every_rule_hidden(self, x: Tensor) -> Tensor:
        """Every rule's last hidden layer for every row, ``[R, rows, D]`` (no gradient): the
        biases folded into the matmuls by a column of ones beside each layer's input (no
        bias broadcast copy), the ReLU written straight into the next layer's input, and
        the first layer, whose input all rules share, as one matmul."""
        R, rows = self.R, x.shape[0]
        n = len(self.rule) // 2
        ones = x.new_ones(rows, 1)
        w, b = self.rule[0], self.rule[1]  # [R, in, D], [R, 1, D]
        D = w.shape[-1]
        first = torch.cat([w, b], 1).permute(1, 0, 2).reshape(w.shape[1] + 1, R * D)
        h = torch.mm(torch.cat([x, ones], 1), first).view(rows, R, D).transpose(0, 1)
        for k in range(1, n):
            w, b = self.rule[2 * k], self.rule[2 * k + 1]
            buf = x.new_empty(R, rows, h.shape[-1] + 1)
            buf[..., -1] = 1.0
            torch.clamp_min(h, 0.0, out=buf[..., :-1])
            h = torch.bmm(buf, torch.cat([w, b], 1))
        return h.relu_() if h.is_contiguous() else torch.relu(h)
