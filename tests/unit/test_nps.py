"""NPS: rule / condition selection, exact eval path, learning a one-condition dynamics."""

from __future__ import annotations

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


def test_eval_path_equals_all_rules_weighted() -> None:
    """Evaluation (each rule on its own rows) equals computing every rule and weighting by
    the one-hot choice (the training path without Gumbel noise)."""
    model = build_model("nps", toy_spec(), SMALL["nps"], seed=0)
    b = toy_batch(64, 1, torch.Generator().manual_seed(0))
    x = torch.cat([b.state, b.actions[:, 0]], -1)
    model.eval()
    with torch.no_grad():
        fast = model._step(x, train=False).params
    with torch.enable_grad():
        full = model._step(x, train=False).params
    rules = model.selections(x, train=False)[2].argmax(-1)
    assert len(torch.unique(rules)) > 1  # several rules in use: the grouping is exercised
    for p, q in zip(fast, full):
        assert torch.allclose(p[0], q[0], atol=1e-6)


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
