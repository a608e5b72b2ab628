"""GRADER (Ding et al., 2022) in this framework: the shared masked network with one global
graph found by chi-square independence tests on the stored data (spec cdl_baseline.md §2).

Discovery (every ``discover_every`` stored episodes, on every transition stored so far;
the training loop calls :meth:`observe_data` after adding episodes): transitions in which no
state variable changes are left out; the change of each next-state variable j (unchanged,
or its (old, new) class pair) is tested against the action and against each earlier state
variable i < j (the known topological order of Chemical) with a chi-square test of
independence; an edge is found when p < ``p_value``. Self edges are always in the graph.
Before the first discovery the graph holds every candidate edge; the first discovery
replaces it, later ones only add edges (the graph grows monotonically, as in GRADER).

Deviation (docs/models.md): GRADER's own dynamics is a per-node GRU over its parents'
embeddings; here the graph masks the shared block, as for Oracle and CDL.
Categorical specs only (the paper reports GRADER for Chemical only).
"""

from __future__ import annotations

import numpy as np
import torch
from fcdl_sim.spec import FactoredSpec
from torch import Tensor

from ..config import ConfigError, GRADERConfig
from .common import GlobalGraphModel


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
    ``n[j]`` is the number of classes of state variable j."""
    N, M = states.shape[1], actions.shape[1]
    found = np.zeros((N, N + M), dtype=bool)
    moved = (states != next_states).any(axis=1)
    s, a, s2 = states[moved], actions[moved], next_states[moved]
    if len(s) < 2:
        return found
    for j in range(N):
        change = np.where(s2[:, j] == s[:, j], 0, 1 + s[:, j] * n[j] + s2[:, j])
        for i in range(j):  # earlier variables only (topological order)
            found[j, i] = chi_square_p_value(s[:, i], change) < p_value
        for m in range(M):
            found[j, N + m] = chi_square_p_value(a[:, m], change) < p_value
    return found


class GRADERModel(GlobalGraphModel):
    """Masked heads with a global graph from independence tests."""

    name = "grader"
    wants_data = True

    def __init__(self, spec: FactoredSpec, config: GRADERConfig, seed: int = 0) -> None:
        if any(v.kind != "categorical" for v in (*spec.state, *spec.action)):
            raise ConfigError("model 'grader' needs an all-categorical spec (chi-square tests)")
        super().__init__(spec, config, seed)
        candidates = torch.zeros(self.N, self.Nin, dtype=torch.bool)
        candidates[:, : self.N] = torch.ones(self.N, self.N, dtype=torch.bool).tril()
        candidates[:, self.N :] = True
        self.register_buffer("edges", candidates)  # the initial graph: every candidate
        self.register_buffer("discoveries", torch.zeros((), dtype=torch.long))

    def graph(self) -> Tensor:
        """The current global graph, bool ``[N, N+M]``."""
        return self.edges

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
