"""NPS: rule / condition selection, exact eval path, learning a one-condition dynamics."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as Fn
from fcdl_model import SequenceBatch, build_model
from fcdl_model.config import config_from_dict, env_model_defaults
from test_models_toydata import SMALL, C, N, toy_batch, toy_spec

torch.set_num_threads(1)


def _bump_batch(B: int, gen: torch.Generator) -> SequenceBatch:
    """One-step data of ``x_j' = x_j + [a == j] mod 3``: one condition (the action)."""
    s = torch.randint(0, C, (B, N), generator=gen)
    a = torch.randint(0, 4, (B,), generator=gen)
    nxt = (s + Fn.one_hot(a, N)) % C

    def enc(x: torch.Tensor) -> torch.Tensor:
        return Fn.one_hot(x, C).float().reshape(B, N * C)

    return SequenceBatch(enc(s), Fn.one_hot(a, 4).float()[:, None], enc(nxt)[:, None])


def test_table6_defaults_and_magnetic_rules() -> None:
    c = config_from_dict("nps", None)
    assert (c.num_rules, c.rule_embed_dim, c.selector_dim) == (20, 128, 128)
    assert c.feature_dims == (128, 128) and c.rule_dims == (128, 128, 128)
    assert env_model_defaults("magnetic", "nps")["num_rules"] == 15


def _all_rules_weighted(model, rin: torch.Tensor, rule: torch.Tensor) -> list[torch.Tensor]:  # noqa: ANN001
    """The reference: every rule on every row, weighted by the (straight-through) choice."""
    N, B, R = model.N, rin.shape[1], model.R
    h = rin.reshape(1, N * B, -1).expand(R, -1, -1)
    for k in range(len(model.rule) // 2):  # every rule's MLP, ReLU after every layer
        h = torch.relu(torch.baddbmm(model.rule[2 * k + 1], h, model.rule[2 * k]))
    h = h.view(R, N, B, -1)
    return [
        torch.einsum(
            "rbo,br->bo",
            torch.baddbmm(model.out[2 * j + 1], h[:, j], model.out[2 * j]),
            rule[:, j],
        )
        for j in range(N)
    ]


@pytest.mark.parametrize("train,distinct", [(True, False), (True, True), (False, False)])
def test_chosen_rules_equal_all_rules_weighted(train: bool, distinct: bool) -> None:
    """Each rule run only on the rows that chose it (plus, in training, the selector's
    straight-through term from every rule's output without gradient) gives the outputs and
    every gradient (parameters, inputs) of weighting all rules' outputs by the choice."""
    model = build_model("nps", toy_spec(), SMALL["nps"], seed=0).double()
    b = toy_batch(64, 1, torch.Generator().manual_seed(0))
    x = torch.cat([b.state, b.actions[:, 0]], -1).double().requires_grad_()
    model.train(train)
    st, sa, rule, cond = model.selections(x, train)
    assert len(torch.unique(rule.argmax(-1))) > 1  # several rules in use
    rin = torch.cat([st, torch.einsum("bnm,mbe->nbe", cond, sa)], dim=-1)
    ours = model._chosen_rule_outputs(rin, rule.argmax(-1))
    if train:  # distinct: every rule runs once per distinct row (keys of the classes)
        keys = model._rule_row_keys(x, cond) if distinct else None
        if distinct:
            assert keys is not None and 0 < torch.unique(keys).numel() < keys.numel()
        ours = model._add_selector_gradient(ours, rin, rule, keys)
    ref = _all_rules_weighted(model, rin, rule)
    wrt = [x, *model.parameters()]
    up = [torch.randn(o.shape, generator=torch.Generator().manual_seed(j), dtype=o.dtype)
          for j, o in enumerate(ref)]  # fmt: skip
    g_ours = torch.autograd.grad(sum((o * u).sum() for o, u in zip(ours, up)), wrt,
                                 retain_graph=True, allow_unused=True)  # fmt: skip
    g_ref = torch.autograd.grad(
        sum((o * u).sum() for o, u in zip(ref, up)), wrt, allow_unused=True
    )
    for o, r in zip(ours, ref):
        assert torch.allclose(o, r, atol=1e-12)
    for g1, g2 in zip(g_ours, g_ref):
        z1 = torch.zeros(()) if g1 is None else g1
        z2 = torch.zeros(()) if g2 is None else g2
        assert torch.allclose(z1, z2, atol=1e-10)
    assert g_ours[0].abs().sum() > 0
    if train:  # the selector's gradient is there (it is what the extra term carries)
        sel = [p for p in model.rule_sel.parameters()]
        assert any(g.abs().sum() > 0 for g, p in zip(g_ours[1:], model.parameters())
                   if any(p is q for q in sel))  # fmt: skip


def test_gradients_reach_every_parameter() -> None:
    model = build_model("nps", toy_spec(), SMALL["nps"], seed=0)
    model.loss(toy_batch(64, 3, torch.Generator().manual_seed(0)))[0].backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.any()]
    assert not missing


def test_learns_a_one_condition_dynamics() -> None:
    """With one context input enough, NPS clearly beats the 'nothing changes' predictor
    (0.75 here; chance 0.33) after 300 small updates (0.85 measured)."""
    model = build_model("nps", toy_spec(), SMALL["nps"], seed=0)
    gen = torch.Generator().manual_seed(1)
    opt = model.make_optimizer()
    for _ in range(300):
        model.train_step(_bump_batch(64, gen), opt)
    held = _bump_batch(512, gen)
    pred = model.predict(held.state, held.actions[:, 0])
    acc = float(pred.correct(held.next_states[:, 0]).float().mean())
    copy = float(
        (held.state.view(-1, N, C).argmax(-1) == held.next_states[:, 0].view(-1, N, C).argmax(-1))
        .float()
        .mean()
    )
    assert copy < 0.8 and acc > copy + 0.07, (acc, copy)
