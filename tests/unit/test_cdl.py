"""CDL baseline (``cdl``: CDL's own networks; ``cdl_masked``: the shared masked block):
training modes, CMI graph learning, graph use in prediction, the exact table path."""

from __future__ import annotations

import pytest
import torch
from fcdl_model import ConfigError, SequenceBatch, build_model
from test_models_toydata import SMALL, N, toy_batch, toy_spec

torch.set_num_threads(1)


@pytest.mark.parametrize("name", ["cdl", "cdl_masked"])
def test_cmi_update_keeps_true_edges_and_drops_absent_ones(name: str) -> None:
    """On the toy dynamics (x_j' depends on x_j, x_{j-1} and the action) the CMI graph
    keeps every true edge and drops the others (true edges' CMI is 0.5-1 nats here, the
    others' stays below 0.05: the threshold is set between)."""
    spec = toy_spec()
    config = {**SMALL[name], "cmi_every": 5, "cmi_threshold": 0.1}
    model = build_model(name, spec, config, seed=0)
    gen = torch.Generator().manual_seed(0)
    opt = model.make_optimizer()
    held_out = toy_batch(256, 2, gen)
    assert bool(model.graph().all())  # every edge starts present
    for step in range(1, 401):
        logs = model.train_step(toy_batch(128, 2, gen), opt)
        if step % model.held_out_every == 0:
            model.observe_held_out(held_out)
    graph = model.graph()
    for j in range(N):
        assert graph[j, j] and graph[j, N], f"self or action edge of x{j} lost"
        if j > 0:
            assert graph[j, j - 1], f"x{j - 1} -> x{j} lost"
    far = [(j, i) for j in range(N) for i in range(N) if i not in (j, j - 1)]
    assert not any(bool(graph[j, i]) for j, i in far), model.cmi
    assert logs["edges"] == float(graph.sum())
    drop = "masked" if name == "cdl" else "drop"
    assert {"full_pred_loss", f"{drop}_pred_loss", "causal_pred_loss"} <= set(logs)


@pytest.mark.parametrize("name", ["cdl", "cdl_masked"])
def test_predictions_use_the_graph(name: str) -> None:
    """An input outside the graph never changes a head's prediction."""
    spec = toy_spec()
    model = build_model(name, spec, SMALL[name], seed=1)
    with torch.no_grad():
        model.cmi.fill_(1.0)
        model.cmi[0, 3] = -1.0  # x3 -> x0 removed
    gen = torch.Generator().manual_seed(3)
    batch = toy_batch(64, 1, gen)
    s, a = batch.state.clone(), batch.actions[:, 0]
    other = s.clone()
    other[:, 9:12] = other[:, 9:12].roll(1, dims=1)  # x3 changes class
    p0 = model.predict(s, a).params[0][0]
    assert torch.equal(p0, model.predict(other, a).params[0][0])
    assert not torch.equal(model.predict(s, a).params[1][0], model.predict(other, a).params[1][0])
    adj = model.local_graph(s, a)[1]
    assert not adj[:, 0, 3].any() and adj[:, 1, 3].all()


@pytest.mark.parametrize("name", ["cdl", "cdl_masked"])
def test_cmi_config_is_checked(name: str) -> None:
    with pytest.raises(ConfigError, match="cmi_tau"):
        build_model(name, toy_spec(), {"cmi_tau": 1.0})
    with pytest.raises(ConfigError, match="cmi_every"):
        build_model(name, toy_spec(), {"cmi_every": 0})
    if name == "cdl":
        with pytest.raises(ConfigError, match="feature_dims"):
            build_model(name, toy_spec(), {"feature_dims": []})


def _double(batch: SequenceBatch) -> SequenceBatch:
    return SequenceBatch(batch.state.double(), batch.actions.double(), batch.next_states.double())


def _loss_and_grads(model, batch: SequenceBatch) -> tuple[float, list[torch.Tensor]]:  # noqa: ANN001
    model.zero_grad()
    model._gen = None  # same sampling noise for every call
    model.updates.zero_()
    loss, _ = model.loss(batch)
    loss.backward()
    return float(loss.detach()), [p.grad.clone() for p in model.parameters()]


def test_table_path_equals_dense_path_with_rollout_gradients() -> None:
    """One-hot lookups (with the zero-valued Jacobian term for the straight-through
    samples of steps 2-3) give the dense network's loss and every parameter gradient;
    without the Jacobian term the gradients differ (so the term matters)."""
    spec = toy_spec()
    model = build_model("cdl", spec, SMALL["cdl"], seed=0).double()
    batch = _double(toy_batch(8, 3, torch.Generator().manual_seed(0)))
    table = _loss_and_grads(model, batch)
    features = model.net.features
    model.net.features = lambda x, force_dense=False: features(x, True)
    dense = _loss_and_grads(model, batch)
    assert table[0] == pytest.approx(dense[0], abs=1e-12)
    for g1, g2 in zip(table[1], dense[1]):
        assert torch.allclose(g1, g2, atol=1e-12)
    model.net.features = features
    real_table = model.net._table

    def no_jacobian(i: int, with_jacobian: bool) -> tuple:
        t, j = real_table(i, with_jacobian)
        return t, None if j is None else torch.zeros_like(j)

    model.net._table = no_jacobian
    wrong = _loss_and_grads(model, batch)
    model.net._table = real_table
    assert wrong[0] == pytest.approx(dense[0], abs=1e-12)  # the term is zero-valued
    assert not all(torch.allclose(g1, g2) for g1, g2 in zip(wrong[1], dense[1]))
    detached = build_model("cdl", spec, {**SMALL["cdl"], "rollout_grad": False}, seed=0).double()
    cut = _loss_and_grads(detached, batch)
    assert not all(torch.allclose(g1, g2) for g1, g2 in zip(cut[1], dense[1]))


def test_causal_term_left_out_on_cmi_update_steps() -> None:
    spec = toy_spec()
    model = build_model("cdl", spec, {**SMALL["cdl"], "cmi_every": 3}, seed=0)
    batch = toy_batch(16, 2, torch.Generator().manual_seed(0))
    flags = [model.loss(batch)[1]["causal_term"] for _ in range(6)]
    assert flags == [1.0, 1.0, 0.0, 1.0, 1.0, 0.0]
    _, logs = model.loss(batch)
    sums = sum(logs[f"{m}_pred_loss"] for m in ("full", "masked", "causal")) * 2 * N
    assert logs["loss"] == pytest.approx(sums, rel=1e-5)  # summed over variables and steps


def test_every_parameter_gets_a_gradient() -> None:
    spec = toy_spec()
    model = build_model("cdl", spec, SMALL["cdl"], seed=0)
    model.loss(toy_batch(32, 3, torch.Generator().manual_seed(0)))[0].backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.any()]
    assert not missing


@pytest.mark.parametrize("per_sample", [False, True])
def test_masked_max_equals_the_dense_masked_amax(per_sample: bool) -> None:
    """The running masked max gives ``amax`` over the allowed inputs of the stacked
    ``-inf``-filled features, and the same gradient for every input (no ties here)."""
    from fcdl_model.models.cdl_net import masked_max

    gen = torch.Generator().manual_seed(0)
    B, n_out, n_in, F = 6, 4, 5, 3
    feats = [torch.randn(B, n_out, F, generator=gen, dtype=torch.double) for _ in range(n_in)]
    feats = [f.requires_grad_() for f in feats]
    allowed = torch.rand(B if per_sample else 1, n_out, n_in, generator=gen) < 0.5
    allowed[..., 0] = True  # every head keeps one input
    allowed[..., 1] = True  # an input every head may use (the unmasked branch)
    upstream = torch.randn(B, n_out, F, generator=gen, dtype=torch.double)
    ours = masked_max(allowed, feats)
    grads = torch.autograd.grad((ours * upstream).sum(), feats)
    keep = allowed.transpose(1, 2)[..., None]  # [B|1, n_in, n_out, 1]
    ref = torch.stack(feats, dim=1).masked_fill(~keep, float("-inf")).amax(dim=1)
    ref_grads = torch.autograd.grad((ref * upstream).sum(), feats)
    assert torch.equal(ours, ref)
    for g, r in zip(grads, ref_grads):
        assert torch.equal(g, r)
    assert all(g.abs().sum() > 0 for g in grads[:3])  # several inputs win somewhere


def test_masked_mode_features_take_only_the_heads_own_pair_from_the_roll_out() -> None:
    """Input i's masked-mode features: head i's pair from this roll-out, every other head's
    (and, for an action input, every head's) from the full roll-out; gradients likewise."""
    from fcdl_model.models.cdl import _own_head

    gen = torch.Generator().manual_seed(0)
    B, N, F = 5, 4, 3
    for i in (0, 2, N - 1, N):  # N: an action input
        feat = torch.randn(B, N, F, generator=gen, dtype=torch.double, requires_grad=True)
        base = torch.randn(B, N, F, generator=gen, dtype=torch.double, requires_grad=True)
        own = (torch.arange(N) == i)[None, :, None]
        ours = _own_head(feat, base, i)
        assert torch.equal(ours, torch.where(own, feat, base))
        upstream = torch.randn(B, N, F, generator=gen, dtype=torch.double)
        g_feat, g_base = torch.autograd.grad((ours * upstream).sum(), (feat, base),
                                             allow_unused=True)  # fmt: skip
        assert torch.equal(g_base, torch.where(own, 0.0, upstream))
        if i < N:
            assert torch.equal(g_feat, torch.where(own, upstream, 0.0))
        else:
            assert g_feat is None
