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
"""

from __future__ import annotations

import math

import numpy as np
import torch
from fcdl_sim.spec import FactoredSpec
from torch import Tensor, nn

from ..base import DynamicsModel, SequenceBatch, StepOutput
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
    states: np.ndarray, actions: np.ndarray, next_states: np.ndarray, n: list[int], p_value: float
) -> np.ndarray:
    """Edges found by the tests, bool ``[N, N+M]`` (self edges not included).

    ``states``/``next_states`` ``[T, N]`` and ``actions`` ``[T, M]`` are class indices;
    ``n[j]`` is the number of classes of state variable j. Every current-state variable
    i != j and every action variable is tested against the change of j."""
    N, M = states.shape[1], actions.shape[1]
    found = np.zeros((N, N + M), dtype=bool)
    moved = (states != next_states).any(axis=1)
    s, a, s2 = states[moved], actions[moved], next_states[moved]
    if len(s) < 2:
        return found
    for j in range(N):
        change = np.where(s2[:, j] == s[:, j], 0, 1 + s[:, j] * n[j] + s2[:, j])
        for i in range(N):
            if i != j:
                found[j, i] = chi_square_p_value(s[:, i], change) < p_value
        for m in range(M):
            found[j, N + m] = chi_square_p_value(a[:, m], change) < p_value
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

    def _parents(self) -> tuple[Tensor, Tensor, int]:
        """Parent index per (node, position) ``[N, L]`` (padded with 0), validity ``[N, L]``
        and L = the most parents (self excluded) of any node."""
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
        plan = (idx, valid, max(len(p) for p in lists))
        self._plan = (key, plan)
        return plan

    def _step(self, inputs: Tensor, train: bool) -> StepOutput:
        N = self.N
        emb, s = [], 0
        for w, b, width in zip(self.emb_w, self.emb_b, self.widths):
            emb.append(torch.relu(torch.addmm(b, inputs[:, s : s + width], w)))
            s += width
        emb = torch.stack(emb)  # [Nin, B, E]
        idx, valid, steps = self._parents()
        h = emb[:N]  # own embedding as the initial hidden state, [N, B, H]
        Hd = h.shape[-1]
        for t in range(steps):
            x = emb.index_select(0, idx[:, t])  # [N, B, E]
            gi = torch.baddbmm(self.b_ih, x, self.w_ih)
            gh = torch.baddbmm(self.b_hh, h, self.w_hh)
            # split, not sliced: a slice's backward zero-fills the whole [N, B, 3H] gradient
            gi_rz, gi_n = gi.split((2 * Hd, Hd), dim=-1)
            gh_rz, gh_n = gh.split((2 * Hd, Hd), dim=-1)
            r, z = torch.sigmoid(gi_rz + gh_rz).split(Hd, dim=-1)
            cand = torch.tanh(gi_n + r * gh_n)
            new = (1 - z) * cand + z * h
            h = torch.where(valid[:, t, None, None], new, h)  # finished sequences keep h
        h = torch.relu(h)
        heads = zip(self.out_w, self.out_b)
        y = torch.cat([torch.addmm(b, h[j], w) for j, (w, b) in enumerate(heads)], dim=-1)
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
        arrived since the last one (``buffer``: an ``EpisodeReplayBuffer``)."""
        due = buffer.num_episodes // int(self.config.discover_every)
        if due <= int(self.discoveries):
            return
        s, a, s2 = buffer.transition_classes("all")
        found = discover_edges(s, a, s2, [v.n for v in self.spec.state], self.config.p_value)
        found = torch.as_tensor(found, device=self.edges.device)
        found[:, : self.N] |= torch.eye(self.N, dtype=torch.bool, device=found.device)
        if int(self.discoveries) == 0:
            self.edges.copy_(found)
        else:
            self.edges.logical_or_(found)
        self.discoveries.fill_(due)
