"""Tiny hand-written categorical dynamics for the model tests (a helper module, no tests).

State: 4 categorical variables with 3 classes; action: one categorical variable with 4
values ("bump variable a"). Deterministic transition (synchronous):
``s'_j = (s_j + [a == j] + [j > 0 and s_{j-1} == 2]) mod 3``, so variable j depends on
itself, on its predecessor and on the action: the known global graph is the lower
triangle including the diagonal plus the action column.
"""

from __future__ import annotations

import torch
import torch.nn.functional as Fn
from fcdl_model import SequenceBatch
from fcdl_sim.spec import FactoredSpec, categorical, continuous

N, C, A = 4, 3, 4

SMALL = {
    "fcdl": dict(
        feature_dim=32,
        head_dims=[32, 32],
        vq_encode_dims=[32, 16],
        code_dim=4,
        codebook_size=4,
        vq_decode_dims=[16],
        lr=3e-3,
    ),
    "ncd": dict(feature_dim=32, head_dims=[32, 32], aux_dims=[32, 32], lr=3e-3),
    "oracle": dict(feature_dim=32, head_dims=[32, 32], lr=3e-3),
    "cdl": dict(feature_dims=[32, 32], generative_dims=[32], lr=3e-3),
    "cdl_masked": dict(feature_dim=32, head_dims=[32, 32], lr=3e-3),
    "grader": dict(embed_dim=32, hidden_dim=32, lr=3e-3),
    "mlp": dict(hidden_dims=[64, 64], lr=3e-3),
    "modular": dict(hidden_dims=[32, 32], lr=3e-3),
    "nps": dict(
        num_rules=4,
        rule_embed_dim=16,
        selector_dim=16,
        feature_dims=[32, 32],
        rule_dims=[32, 32],
        lr=3e-3,
    ),
    "gnn": dict(node_dim=32, edge_dim=32, edge_dims=[32], node_dims=[32], lr=3e-3),
}


def toy_spec() -> FactoredSpec:
    """Spec of the toy dynamics (with its global graph)."""
    graph = tuple(tuple(i <= j or i == N for i in range(N + 1)) for j in range(N))
    return FactoredSpec(
        state=tuple(categorical(f"x{i}", C) for i in range(N)),
        action=(categorical("a", A),),
        env="toy",
        global_graph=graph,
    )


def mixed_spec() -> FactoredSpec:
    """Categorical and continuous state variables, continuous action."""
    graph = tuple(tuple(True for _ in range(4)) for _ in range(3))
    return FactoredSpec(
        state=(categorical("c0", 3), continuous("p", 2), categorical("c1", 4)),
        action=(continuous("u", 1),),
        env="mixed",
        global_graph=graph,
    )


def toy_step(s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """Next class indices ``[B, N]`` from classes ``s [B, N]`` and actions ``a [B]``."""
    bump = Fn.one_hot(a, N)
    carry = torch.zeros_like(s)
    carry[:, 1:] = (s[:, :-1] == 2).long()
    return (s + bump + carry) % C


def toy_batch(B: int, H: int, gen: torch.Generator) -> SequenceBatch:
    """B random sequences of H steps of the toy dynamics (flat one-hot encoding)."""
    s = torch.randint(0, C, (B, N), generator=gen)
    a = torch.randint(0, A, (B, H), generator=gen)
    states = [s]
    for t in range(H):
        states.append(toy_step(states[-1], a[:, t]))

    def enc(x: torch.Tensor) -> torch.Tensor:
        return Fn.one_hot(x, C).float().reshape(*x.shape[:-1], N * C)

    nxt = torch.stack([enc(x) for x in states[1:]], dim=1)
    return SequenceBatch(enc(s), Fn.one_hot(a, A).float(), nxt)


def subset(batch: SequenceBatch, idx: torch.Tensor) -> SequenceBatch:
    """Rows ``idx`` of a batch."""
    return SequenceBatch(batch.state[idx], batch.actions[idx], batch.next_states[idx])


def rollout_accuracy(model, batch: SequenceBatch) -> float:  # noqa: ANN001
    """3-step open-loop ID accuracy over all variables and steps (spec §6.1)."""
    pred = model.rollout(batch.state, batch.actions).states
    B, H = pred.shape[:2]
    p = pred.reshape(B, H, N, C).argmax(-1)
    t = batch.next_states.reshape(B, H, N, C).argmax(-1)
    return float((p == t).float().mean())


def copy_accuracy(batch: SequenceBatch) -> float:
    """Accuracy of predicting 'nothing changes' (a baseline a model must beat)."""
    B, H = batch.actions.shape[:2]
    s = batch.state.reshape(B, 1, N, C).argmax(-1)
    t = batch.next_states.reshape(B, H, N, C).argmax(-1)
    return float((s == t).float().mean())
