"""GNN: one round of message passing over the fully connected state graph (spec §7.4).

Node embedder per state variable (Linear -> node_dim, no activation); a shared edge
network on every ordered pair (i, j), i != j, input [emb_i, emb_j]; messages summed per
node i; a shared node network on [emb_i, action, message_i]; a per-variable projector.
The first layer of the edge (node) network is evaluated as a sum of per-part products
(``emb_i W_a + emb_j W_b``), which equals the layer on the concatenation.

One-hot table path (exact): when every state variable is categorical and the state is
exactly one-hot and needs no input gradient (eval, and step 1 of a training roll-out), the
edge network is evaluated once per (i, c_i, j, c_j) combination (90 x 25 rows for
Chemical) instead of once per sample and pair, and each sample's messages are gathered.
When the one-hot state needs an input gradient (the straight-through samples of training
steps 2.., every state variable with the same number of classes), the values still come
from the table and a zero-valued term supplies the exact input gradient from per-combination
Jacobians of the edge network w.r.t. both one-hot inputs (forward mode, once per call):
the edge network then runs on 2,250 rows plus 2,250 x 10 tangents per update instead of
256 x 90 rows per roll-out step.
"""

from __future__ import annotations

import contextlib

import torch
import torch.nn.functional as Fn
from fcdl_sim.spec import FactoredSpec
from torch import Tensor, nn

from .. import table_cache
from ..base import DynamicsModel, StepOutput, exact_one_hot
from ..config import GNNConfig
from .common import default_linear
from .mlp import split_outputs


def exact_one_hot_state(spec: FactoredSpec, state: Tensor) -> bool:
    """True when every (categorical) state block is exactly one-hot."""
    return all(exact_one_hot(state[:, sl]) for sl in spec.state_slices())


def _mlp(n_in: int, dims: tuple[int, ...], n_out: int, gen: torch.Generator) -> nn.ModuleList:
    layers = nn.ModuleList()
    prev = n_in
    for d in (*dims, n_out):
        layers.append(default_linear(prev, d, gen))
        prev = d
    return layers


class _EdgeInputGrad(torch.autograd.Function):
    """Zero-valued messages ``[B, N, E]`` whose gradient w.r.t. ``d = x - sg(x)``
    (``[B, N, n]``, exactly zero) is the exact input gradient of the summed edge-network
    messages at one-hot states: for pair p = (i, j) of sample b with combination row
    ``r = idx[b, p]``, ``dL/dd[b, i, k] += g[b, i] . J[r, k]`` and
    ``dL/dd[b, j, k] += g[b, i] . J[r, n + k]``.

    The rows of pair p are ``base[p] .. base[p] + n * n - 1``: per pair one matmul of every
    sample's ``g`` against all its combinations' Jacobians, then each sample's combination
    is picked (dense work instead of gathering a Jacobian block per sample and pair)."""

    @staticmethod
    def forward(
        ctx, d: Tensor, idx: Tensor, jac: Tensor, pi: Tensor, pj: Tensor, base: Tensor
    ) -> Tensor:  # noqa: ANN001
        ctx.save_for_backward(idx, jac, pi, pj, base)
        return d.new_zeros(d.shape[0], d.shape[1], jac.shape[-1])

    @staticmethod
    def backward(ctx, grad: Tensor):  # noqa: ANN001, ANN205
        idx, jac, pi, pj, base = ctx.saved_tensors
        B, N, E = grad.shape
        P, two_n = pi.numel(), jac.shape[1]
        n, C = two_n // 2, jac.shape[0] // pi.numel()
        g = grad.index_select(1, pi).transpose(0, 1)  # [P, B, E]: the receiving node's
        every = torch.bmm(g, jac.view(P, C * two_n, E).transpose(1, 2))  # [P, B, C * 2n]
        local = (idx - base).t()[:, :, None, None].expand(P, B, 1, two_n)
        val = every.view(P, B, C, two_n).gather(2, local).squeeze(2).transpose(0, 1)
        gd = grad.new_zeros(B, N, n)
        gd.index_add_(1, pi, val[..., :n])
        gd.index_add_(1, pj, val[..., n:])
        return gd, None, None, None, None, None


class GNNModel(DynamicsModel):
    """Fully connected graph network (dense graph)."""

    name = "gnn"

    def __init__(self, spec: FactoredSpec, config: GNNConfig, seed: int = 0) -> None:
        super().__init__(spec, config, seed)
        gen = torch.Generator().manual_seed(int(seed))
        c = config
        D = c.node_dim
        self.embed = nn.ModuleList(default_linear(v.width, D, gen) for v in spec.state)
        self.edge_net = _mlp(2 * D, tuple(c.edge_dims), c.edge_dim, gen)
        self.node_net = _mlp(D + spec.action_width + c.edge_dim, tuple(c.node_dims), D, gen)
        self.project = nn.ModuleList(
            default_linear(
                D, v.n if v.kind == "categorical" else v.dim * (2 if c.learn_std else 1), gen
            )
            for v in spec.state
        )
        N = self.N
        off = [i * N + j for i in range(N) for j in range(N) if i != j]
        self.register_buffer("_off", torch.tensor(off, dtype=torch.long), persistent=False)
        self._cache: dict | None = None
        self._table_ok = all(v.kind == "categorical" for v in spec.state) and N > 1
        # the gradient-table path (training steps 2..) needs one class count for all
        self._grad_table_ok = self._table_ok and len({v.n for v in spec.state}) == 1
        if self._table_ok:
            ns = [v.n for v in spec.state]
            starts = [sum(ns[:i]) for i in range(N)]
            ri, rj, base, pi, pj, nj = [], [], [], [], [], []
            for i in range(N):
                for j in range(N):
                    if i == j:
                        continue
                    base.append(len(ri))
                    pi.append(i)
                    pj.append(j)
                    nj.append(ns[j])
                    for ci in range(ns[i]):
                        for cj in range(ns[j]):
                            ri.append(starts[i] + ci)
                            rj.append(starts[j] + cj)
            for name, vals in (
                ("_ri", ri),
                ("_rj", rj),
                ("_base", base),
                ("_pi", pi),
                ("_pj", pj),
                ("_nj", nj),
            ):
                self.register_buffer(name, torch.tensor(vals, dtype=torch.long), persistent=False)

    def _edge_table(self, wa: Tensor, wb: Tensor, b1: Tensor) -> tuple[Tensor, Tensor]:
        """Embeddings of every (variable, class) ``[sum n, D]`` (Linear of a one-hot =
        column + bias) and the edge network's output for every pair combination."""
        emb_tab = torch.cat([lin.weight.t() + lin.bias for lin in self.embed], dim=0)
        x = torch.relu((emb_tab @ wa.t())[self._ri] + (emb_tab @ wb.t() + b1)[self._rj])
        for k, lin in enumerate(self.edge_net[1:]):
            x = lin(x)
            if k < len(self.edge_net) - 2:
                x = torch.relu(x)
        return emb_tab, x

    @torch.no_grad()
    def _edge_jacobian(self, wa: Tensor, wb: Tensor, b1: Tensor) -> Tensor:
        """Per pair combination row, the edge output's derivative along each one-hot
        component of the sender and the receiver: ``[rows, 2n, E]`` (forward mode)."""
        emb_tab = torch.cat([lin.weight.t() + lin.bias for lin in self.embed], dim=0)
        pre = (emb_tab @ wa.t())[self._ri] + (emb_tab @ wb.t() + b1)[self._rj]  # [R, E1]
        n = self.spec.state[0].n
        # d emb_i / d x_i[k] = W_emb_i[:, k]; through the first layer's two halves
        ta = torch.stack([lin.weight.t() @ wa.t() for lin in self.embed])  # [N, n, E1]
        tb = torch.stack([lin.weight.t() @ wb.t() for lin in self.embed])
        row_i = self._ri // n  # the row's variables
        row_j = self._rj // n
        t = torch.cat([ta[row_i], tb[row_j]], dim=1) * (pre > 0)[:, None, :]  # [R, 2n, E1]
        h = torch.relu(pre)
        for k, lin in enumerate(self.edge_net[1:]):
            t = t @ lin.weight.t()
            if k < len(self.edge_net) - 2:
                pre = lin(h)
                on = pre > 0
                h = pre * on
                t = t * on[:, None, :]
        return t

    def shared_tables(self, key: tuple | None = None) -> contextlib.AbstractContextManager[None]:
        """Reuse the edge table across the steps of one loss call, or across evaluation
        calls until the weights change (:mod:`fcdl_model.table_cache`)."""
        return table_cache.shared_tables(self, key)

    def _step(self, inputs: Tensor, train: bool) -> StepOutput:
        c, N = self.config, self.N
        D = c.node_dim
        B = inputs.shape[0]
        state, action = inputs[:, : self.spec.state_width], inputs[:, self.spec.state_width :]
        first = self.edge_net[0]
        wa, wb = first.weight[:, :D], first.weight[:, D:]
        needs_grad = state.requires_grad and torch.is_grad_enabled()
        use_table = (
            self._table_ok
            and (not needs_grad or self._grad_table_ok)
            and exact_one_hot_state(self.spec, state)
        )
        if use_table:
            cache = self._cache
            if cache is not None and "edge" in cache:
                emb_tab, x = cache["edge"]
            else:
                emb_tab, x = self._edge_table(wa, wb, first.bias)
                if cache is not None:
                    cache["edge"] = (emb_tab, x)
            cls = torch.stack(
                [state[:, sl].argmax(-1) for sl in self.spec.state_slices()], dim=1
            )  # [B, N]
            flat = cls + torch.tensor(
                [sl.start for sl in self.spec.state_slices()], device=cls.device
            )
            emb = Fn.embedding(flat, emb_tab)  # [B, N, D]
            idx = self._base + cls[:, self._pi] * self._nj + cls[:, self._pj]  # [B, P]
            # sum over j != i of the pair rows: one bag of N-1 rows per (sample, node)
            msg = Fn.embedding_bag(idx.view(B * N, N - 1), x, mode="sum").view(B, N, -1)
            if needs_grad:
                jac = cache.get("jac") if cache is not None else None
                if jac is None:
                    jac = self._edge_jacobian(wa, wb, first.bias)
                    if cache is not None:
                        cache["jac"] = jac
                d = (state - state.detach()).view(B, N, -1)
                msg = msg + _EdgeInputGrad.apply(d, idx, jac, self._pi, self._pj, self._base)
                # the node network sees the embeddings: a Linear of the one-hot (exact)
                emb = torch.stack(
                    [lin(state[:, sl]) for lin, sl in zip(self.embed, self.spec.state_slices())],
                    dim=1,
                )
        else:
            emb = torch.stack(
                [lin(state[:, sl]) for lin, sl in zip(self.embed, self.spec.state_slices())],
                dim=1,
            )  # [B, N, D]
        if use_table:
            pass
        elif N > 1:
            pre_i = emb @ wa.t()  # [B, N, E1]
            pre_j = emb @ wb.t() + first.bias
            pre = (pre_i[:, :, None, :] + pre_j[:, None, :, :]).reshape(B, N * N, -1)
            x = torch.relu(pre.index_select(1, self._off))  # [B, N(N-1), E1]
            for k, lin in enumerate(self.edge_net[1:]):
                x = lin(x)
                if k < len(self.edge_net) - 2:
                    x = torch.relu(x)
            msg = x.reshape(B, N, N - 1, -1).sum(2)  # sum over j != i
        else:
            msg = emb.new_zeros(B, N, c.edge_dim)
        n0 = self.node_net[0]
        Da = self.spec.action_width
        w_e, w_a, w_m = n0.weight[:, :D], n0.weight[:, D : D + Da], n0.weight[:, D + Da :]
        y = emb @ w_e.t() + (action @ w_a.t() + n0.bias)[:, None, :] + msg @ w_m.t()
        y = torch.relu(y)
        for k, lin in enumerate(self.node_net[1:]):
            y = lin(y)
            if k < len(self.node_net) - 2:
                y = torch.relu(y)
        out = torch.cat([p(y[:, j]) for j, p in enumerate(self.project)], dim=-1)
        return StepOutput(split_outputs(self.spec, out, c.learn_std, c.log_std_min, c.log_std_max))
