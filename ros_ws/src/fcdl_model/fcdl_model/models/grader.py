"""GRADER (Ding et al., 2022): GRU dynamics on a graph found by independence tests
(spec cdl_baseline.md §2; paper Table 6: feature embedding 128, GRU hidden 128, discovery
every 10 episodes).

Discovery (every ``discover_every`` stored episodes, on every transition stored so far;
the training loop calls :meth:`GRADERModel.observe_data` after adding episodes):
transitions in which no state variable changes are left out; the change of each
next-state variable j (unchanged, or its (old, new) class pair) is tested against the action
and against **every** other current-state variable with a chi-square test of independence
(no variable order assumed: for a pair of variables both directions i -> j and j -> i are
tested); a dependence is oriented from the current to the next time step, since next-state
variables cannot cause current ones. An edge is found when p < ``p_value``; self edges
always are in the graph. Before the first discovery the graph is dense; the first
discovery replaces it, later ones only add edges (the graph grows, as in GRADER).

Dynamics ("GRU-SCM"): every input variable has an embedding ``ReLU(Linear(x_i))``
(``embed_dim``); next-state variable j runs its own GRU (``hidden_dim``) over the
embeddings of its parents in the graph (states, then action, in index order; its own
embedding is the initial hidden state), then ReLU and its own output layer.
Categorical specs only (the chi-square tests; the paper reports GRADER for Chemical only).

Speed (the same function; equal up to float rounding, tested in float64): when every input
is exactly one-hot, an input's embedding and its GRU input-gate pre-activation
``emb_i W_ih[j] + b_ih[j]`` take one of n_i values, so both are tables computed once per
call (in evaluation once per weights: :mod:`fcdl_model.table_cache`) and looked up; that
removes half of the GRU's matmuls. State inputs that need a gradient (straight-through
samples of training roll-outs) add a zero-valued term ``(x - sg(x)) J[c]`` with the
per-class Jacobian, which supplies the exact input gradient (as in :mod:`.cdl_net`).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable

import numpy as np
import torch
from fcdl_sim.spec import FactoredSpec
from torch import Tensor, nn

from .. import table_cache
from ..base import DynamicsModel, SequenceBatch, StepOutput, exact_one_hot
from ..config import ConfigError, GRADERConfig
from .mlp import split_outputs


def chi_square_p_value(x: np.ndarray, y: np.ndarray) -> float:
    """p-value of Pearson's chi-square test of independence of two label arrays."""
    _, xi = np.unique(x, return_inverse=True)
    _, yi = np.unique(y, return_inverse=True)
    r, c = int(xi.max()) + 1, int(yi.max()) + 1
    if r < 2 or c < 2:
        return 1.0  # a constant variable is independent of everything
    table = np.bincount(xi * c + yi, minlength=r * c).reshape(r, c).astype(np.float64)
    expected = table.sum(1, keepdims=True) * table.sum(0, keepdims=True) / table.sum()
    stat = float(((table - expected) ** 2 / expected).sum())
    dof = (r - 1) * (c - 1)
    return float(torch.special.gammaincc(torch.tensor(dof / 2.0), torch.tensor(stat / 2.0)))


def discover_edges(
    states: np.ndarray,
    actions: np.ndarray,
    next_states: np.ndarray,
    n: list[int],
    p_value: float,
    known: np.ndarray | None = None,
) -> np.ndarray:
    """Edges found by the tests, bool ``[N, N+M]`` (self edges not included).

    ``states``/``next_states`` ``[T, N]`` and ``actions`` ``[T, M]`` are class indices;
    ``n[j]`` is the number of classes of state variable j. Every current-state variable
    i != j and every action variable is tested against the change of j, except the entries
    already ``known`` (bool ``[N, N+M]``): they are not tested and come back False (a
    discovery that only adds edges needs no test of an edge it has)."""
    N, M = states.shape[1], actions.shape[1]
    found = np.zeros((N, N + M), dtype=bool)
    todo = ~np.eye(N, N + M, dtype=bool)
    if known is not None:
        todo &= ~known
    moved = (states != next_states).any(axis=1)
    s, a, s2 = states[moved], actions[moved], next_states[moved]
    if len(s) < 2:
        return found
    inputs = np.concatenate([s, a], axis=1)  # column i: state i, then the actions
    for j in np.flatnonzero(todo.any(1)):
        change = np.where(s2[:, j] == s[:, j], 0, 1 + s[:, j] * n[j] + s2[:, j])
        for i in np.flatnonzero(todo[j]):
            found[j, i] = chi_square_p_value(inputs[:, i], change) < p_value
    return found


class GRADERModel(DynamicsModel):
    """Per-variable GRUs over the parents' embeddings in a discovered global graph."""

    name = "grader"
    wants_data = True

    def __init__(self, spec: FactoredSpec, config: GRADERConfig, seed: int = 0) -> None:
        if any(v.kind != "categorical" for v in (*spec.state, *spec.action)):
            raise ConfigError("model 'grader' needs an all-categorical spec (chi-square tests)")
        super().__init__(spec, config, seed)
        gen = torch.Generator().manual_seed(int(seed))
        E, H = int(config.embed_dim), int(config.hidden_dim)
        if E != H:
            raise ConfigError(
                "model 'grader': embed_dim must equal hidden_dim (h0 = own embedding)"
            )
        variables = list(spec.state) + list(spec.action)
        self.widths = [v.width for v in variables]

        def uni(shape: tuple[int, ...], fan: int) -> nn.Parameter:
            p = nn.Parameter(torch.empty(*shape))
            with torch.no_grad():
                p.uniform_(-1 / math.sqrt(fan), 1 / math.sqrt(fan), generator=gen)
            return p

        # input embeddings (PyTorch default Linear init), one per input variable
        self.emb_w = nn.ParameterList(uni((w, E), w) for w in self.widths)
        self.emb_b = nn.ParameterList(uni((E,), w) for w in self.widths)
        # per next-state variable GRU (PyTorch's GRU init U(+-1/sqrt(H)); gates r, z, n)
        N = self.N
        self.w_ih = uni((N, E, 3 * H), H)
        self.w_hh = uni((N, H, 3 * H), H)
        self.b_ih = uni((N, 1, 3 * H), H)
        self.b_hh = uni((N, 1, 3 * H), H)
        self.out_w = nn.ParameterList(
            uni((H, v.n), H) for v in spec.state
        )  # output layers (default Linear init)
        self.out_b = nn.ParameterList(uni((v.n,), H) for v in spec.state)
        dense = torch.ones(N, self.Nin, dtype=torch.bool)
        self.register_buffer("edges", dense)  # before the first discovery: every edge
        self.register_buffer("discoveries", torch.zeros((), dtype=torch.long))
        self._plan: tuple | None = None

    def graph(self) -> Tensor:
        """The current global graph, bool ``[N, N+M]``."""
        return self.edges

    def default_graph(self, B: int, device: torch.device) -> Tensor:
        """The discovered graph, for every sample."""
        return self.edges[None].expand(B, -1, -1)

    def _parents(self) -> tuple[Tensor, list[bool], Tensor, int]:
        """Parent index per (node, position) ``[N, L]`` (padded with 0), whether position t
        is valid for every node (``[L]`` bools), validity ``[N, L]`` and L = the most
        parents (self excluded) of any node."""
        key = self.edges.clone()
        if self._plan is not None and torch.equal(self._plan[0], key):
            return self._plan[1]
        lists = []
        for j in range(self.N):
            row = key[j].clone()
            row[j] = False
            lists.append(row.nonzero().squeeze(1).tolist())
        L = max(1, max(len(p) for p in lists))
        idx = torch.zeros(self.N, L, dtype=torch.long, device=key.device)
        valid = torch.zeros(self.N, L, dtype=torch.bool, device=key.device)
        for j, p in enumerate(lists):
            idx[j, : len(p)] = torch.tensor(p, dtype=torch.long, device=key.device)
            valid[j, : len(p)] = True
        plan = (idx, valid.all(0).tolist(), valid, max(len(p) for p in lists))
        self._plan = (key, plan)
        return plan

    # ------------------------------------------------------------------ tables
    def shared_tables(self, key: tuple | None = None) -> contextlib.AbstractContextManager[None]:
        """Reuse the per-class tables within a call (evaluation: across calls)."""
        return table_cache.shared_tables(self, key)

    def _tables(self) -> dict[str, Tensor]:
        """Per-class tables (class c of input i at row ``offset[i] + c``): ``emb
        [sum n_i, E]`` and ``gate [N, sum n_i, 3H]`` = ``emb W_ih[j] + b_ih[j]``; and,
        detached, their Jacobians w.r.t. the one-hot input of every state variable i, row
        ``c * w + k`` (class c, component k; w = the widest state input, zero-padded):
        ``emb_jac [N, w*w, E]`` and ``gate_jac [N + 1, N, w*w, 3H]`` (parent i, node j;
        entry N is zero, for action parents: actions never carry a gradient). The first GRU
        step's hidden gates ``h0 W_hh[j] + b_hh[j]`` (h0 = node j's own embedding) per own
        class, ``hidden [N, w, 3H]``, and their Jacobian ``hidden_jac [N, w*w, 3H]``."""
        cache = getattr(self, "_cache", None)
        if cache is not None and "grader" in cache:
            return cache["grader"]
        N = self.N
        pre = [w + b for w, b in zip(self.emb_w, self.emb_b)]  # [n_i, E]
        emb = torch.relu(torch.cat(pre))
        gate = torch.baddbmm(self.b_ih, emb[None].expand(N, -1, -1), self.w_ih)
        with torch.no_grad():
            w = max(self.widths[:N])
            jac = emb.new_zeros(N, w * w, emb.shape[1])
            for i, (p, wt) in enumerate(zip(pre[:N], self.emb_w[:N])):
                n = wt.shape[0]
                j = jac[i].view(w, w, -1)
                j[:n, :n] = (p > 0)[:, None, :] * wt[None]
            gate_jac = gate.new_zeros(N + 1, N, w * w, gate.shape[-1])
            gate_jac[:N] = torch.einsum("ire,jeg->ijrg", jac, self.w_ih)
            hidden_jac = torch.bmm(jac, self.w_hh)
        # the first step's hidden gates: node j's own classes (rows of emb), padded with its last
        width = torch.tensor(self.widths[:N], device=emb.device)
        k = torch.arange(int(width.max()), device=emb.device)
        own = (width.cumsum(0) - width)[:, None] + torch.minimum(k[None], width[:, None] - 1)
        hidden = torch.baddbmm(
            self.b_hh, emb.index_select(0, own.view(-1)).view(N, k.numel(), -1), self.w_hh
        )
        tables = {"emb": emb, "gate": gate, "emb_jac": jac, "gate_jac": gate_jac,
                  "hidden": hidden, "hidden_jac": hidden_jac}  # fmt: skip
        if cache is not None:
            cache["grader"] = tables
        return tables

    def _embed(self, inputs: Tensor) -> tuple[Tensor, Callable[[Tensor], Tensor], Tensor]:
        """Input embeddings ``[Nin, B, E]``, ``gate(parents [N]) -> [N, B, 3H]`` (the GRU
        input-gate pre-activations of every node j for its parent ``parents[j]``) and the
        first step's hidden-gate pre-activations ``[N, B, 3H]`` (of the own embeddings)."""
        parts, s = [], 0
        for width in self.widths:
            parts.append(inputs[:, s : s + width])
            s += width
        if all(exact_one_hot(x) for x in parts):
            return self._embed_tables(parts)
        emb = torch.stack([
            torch.relu(torch.addmm(b, x, w)) for x, w, b in zip(parts, self.emb_w, self.emb_b)
        ])  # fmt: skip

        def gate(parents: Tensor) -> Tensor:
            return torch.baddbmm(self.b_ih, emb.index_select(0, parents), self.w_ih)

        return emb, gate, torch.baddbmm(self.b_hh, emb[: self.N], self.w_hh)

    def _embed_tables(
        self, parts: list[Tensor]
    ) -> tuple[Tensor, Callable[[Tensor], Tensor], Tensor]:
        """:meth:`_embed` for exactly one-hot inputs: lookups, plus the zero-valued
        input-gradient terms of state inputs that need a gradient."""
        N, B = self.N, parts[0].shape[0]
        tab = self._tables()
        n = torch.tensor(self.widths, device=parts[0].device)
        cls = torch.stack([x.detach().argmax(-1) for x in parts])  # [Nin, B]
        rows = cls + (n.cumsum(0) - n)[:, None]
        emb = tab["emb"].index_select(0, rows.reshape(-1)).view(len(parts), B, -1)
        node = torch.arange(N, device=rows.device)
        gate_rows = tab["gate"].reshape(-1, tab["gate"].shape[-1])  # row j * R + class row
        R = tab["gate"].shape[1]
        outer = None
        if torch.is_grad_enabled() and any(x.requires_grad for x in parts[:N]):
            w = max(self.widths[:N])  # the Jacobian tables' padded width
            outer = parts[0].new_zeros(N + 1, B, w, w)  # entry N: no gradient (actions)
            for i, x in enumerate(parts[:N]):
                hot = x.detach()  # outer[i, b, c, k] = hot[b, c] * (x - hot)[b, k] = 0
                outer[i, :, : x.shape[1], : x.shape[1]] = hot[:, :, None] * (x - hot)[:, None]
            outer = outer.view(N + 1, B, w * w)
            emb = torch.cat([emb[:N] + torch.bmm(outer[:N], tab["emb_jac"]), emb[N:]])

        def gate(parents: Tensor) -> Tensor:
            g = gate_rows.index_select(0, (rows.index_select(0, parents) + node[:, None] * R)
                                       .view(-1)).view(N, B, -1)  # fmt: skip
            if outer is None:
                return g
            src = torch.where(parents < N, parents, N)
            return g + torch.bmm(outer.index_select(0, src), tab["gate_jac"][src, node])

        hid = tab["hidden"]  # [N, w, 3H]
        first = (
            hid.reshape(-1, hid.shape[-1])
            .index_select(0, (cls[:N] + node[:, None] * hid.shape[1]).view(-1))
            .view(N, B, -1)
        )
        if outer is not None:
            first = first + torch.bmm(outer[:N], tab["hidden_jac"])
        return emb, gate, first

    def _step(self, inputs: Tensor, train: bool) -> StepOutput:
        N = self.N
        emb, gate, first_gh = self._embed(inputs)  # [Nin, B, E]
        idx, all_valid, valid, steps = self._parents()
        h = emb[:N]  # own embedding as the initial hidden state, [N, B, H]
        Hd = h.shape[-1]
        for t in range(steps):
            gi = gate(idx[:, t])
            gh = first_gh if t == 0 else torch.baddbmm(self.b_hh, h, self.w_hh)
            # split, not sliced: a slice's backward zero-fills the whole [N, B, 3H] gradient
            gi_rz, gi_n = gi.split((2 * Hd, Hd), dim=-1)
            gh_rz, gh_n = gh.split((2 * Hd, Hd), dim=-1)
            r, z = torch.sigmoid(gi_rz + gh_rz).split(Hd, dim=-1)
            cand = torch.tanh(gi_n + r * gh_n)
            new = (1 - z) * cand + z * h
            # finished sequences keep h
            h = new if all_valid[t] else torch.where(valid[:, t, None, None], new, h)
        # unbind, not h[j]: one stacking backward instead of a zero-filled [N, B, H] per head
        heads = zip(torch.relu(h).unbind(0), self.out_w, self.out_b)
        y = torch.cat([torch.addmm(b, x, w) for x, w, b in heads], dim=-1)
        c = self.config
        return StepOutput(split_outputs(self.spec, y, False, c.log_std_min, c.log_std_max))

    def loss(self, batch: SequenceBatch) -> tuple[Tensor, dict[str, float]]:
        """The open-loop NLL (as every model here); logs the graph's edge count."""
        total, logs = super().loss(batch)
        logs["edges"] = float(self.edges.sum())
        return total, logs

    @torch.no_grad()
    def observe_data(self, buffer) -> None:  # noqa: ANN001
        """Run a discovery on every stored transition when ``discover_every`` more episodes
        arrived since the last one (``buffer``: an ``EpisodeReplayBuffer``). After the first,
        a discovery only adds edges, so it tests only the entries not in the graph yet (none,
        once the graph is complete)."""
        due = buffer.num_episodes // int(self.config.discover_every)
        if due <= int(self.discoveries):
            return
        first = int(self.discoveries) == 0
        known = None if first else self.edges.cpu().numpy()
        if known is None or not known.all():
            s, a, s2 = buffer.transition_classes("all")
            n = [v.n for v in self.spec.state]
            found = discover_edges(s, a, s2, n, self.config.p_value, known)
            found = torch.as_tensor(found, device=self.edges.device)
            found[:, : self.N] |= torch.eye(self.N, dtype=torch.bool, device=found.device)
            if first:
                self.edges.copy_(found)
            else:
                self.edges.logical_or_(found)
        self.discoveries.fill_(due)
