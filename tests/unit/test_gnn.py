"""GNN: the one-hot table path with rollout gradients equals the direct per-pair network."""

from __future__ import annotations

import torch
import torch.nn.functional as Fn
from fcdl_model import SequenceBatch, build_model
from fcdl_sim.chemical import chemical_spec
from test_models_toydata import SMALL

torch.set_num_threads(1)


def _batch(B: int, H: int, gen: torch.Generator) -> SequenceBatch:
    def states(*shape: int) -> torch.Tensor:
        idx = torch.randint(0, 5, (*shape, 10), generator=gen)
        return Fn.one_hot(idx, 5).double().reshape(*shape, 50)

    actions = Fn.one_hot(torch.randint(0, 50, (B, H), generator=gen), 50).double()
    return SequenceBatch(states(B), actions, states(B, H))


def _loss_and_grads(model, batch: SequenceBatch) -> tuple[float, list[torch.Tensor]]:  # noqa: ANN001
    model._gen = None  # the same Gumbel noise in every call
    model.zero_grad()
    loss, _ = model.loss(batch)
    loss.backward()
    return float(loss.detach()), [p.grad.clone() for p in model.parameters()]


def test_gradient_table_path_equals_direct_path() -> None:
    """Training loss over 3 steps (straight-through samples at steps 2-3): the table values
    plus the Jacobian term give the per-pair network's loss and every parameter gradient;
    zeroing the Jacobians changes the gradients (the term carries the input gradient)."""
    model = build_model("gnn", chemical_spec(), SMALL["gnn"], seed=0).double()
    batch = _batch(16, 3, torch.Generator().manual_seed(0))
    assert model._grad_table_ok
    table = _loss_and_grads(model, batch)
    model._table_ok = False
    direct = _loss_and_grads(model, batch)
    model._table_ok = True
    assert abs(table[0] - direct[0]) < 1e-12
    for g1, g2 in zip(table[1], direct[1]):
        assert torch.allclose(g1, g2, atol=1e-12)
    real = model._edge_jacobian
    model._edge_jacobian = lambda *args: torch.zeros_like(real(*args))
    wrong = _loss_and_grads(model, batch)
    assert abs(wrong[0] - direct[0]) < 1e-12
    assert not all(torch.allclose(g1, g2) for g1, g2 in zip(wrong[1], direct[1]))
