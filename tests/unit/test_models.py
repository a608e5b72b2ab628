"""Dynamics models: protocol, parameter counts, masks, training, determinism."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as Fn
from fcdl_model import MODEL_NAMES, ConfigError, SequenceBatch, build_model
from fcdl_model.base import param_width
from fcdl_model.graph import EdgeStructure, gumbel_sigmoid_hard
from fcdl_sim.chemical import chemical_spec
from test_models_toydata import (
    SMALL,
    copy_accuracy,
    mixed_spec,
    rollout_accuracy,
    subset,
    toy_batch,
    toy_spec,
)

torch.set_num_threads(1)


def _count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def _random_inputs(spec, B: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:  # noqa: ANN001
    def part(variables):  # noqa: ANN001, ANN202
        cols = []
        for v in variables:
            if v.kind == "categorical":
                idx = torch.randint(0, v.n, (B,), generator=gen)
                cols.append(Fn.one_hot(idx, v.n).float())
            else:
                cols.append(torch.randn(B, v.dim, generator=gen))
        return torch.cat(cols, dim=-1)

    return part(spec.state), part(spec.action)


# ---------------------------------------------------------------- sizes (spec §8)
def test_parameter_counts_chemical() -> None:
    spec = chemical_spec()
    fcdl = build_model("fcdl", spec)
    block_total = _count(fcdl.block)
    consumer = sum(p[..., fcdl.block.N * fcdl.block.H1 :].numel() for p in fcdl.block.sa_w)
    assert consumer == 1408 * 128
    assert block_total - consumer == 2_154_418  # FCDL dynamics
    assert consumer + _count(fcdl.encoder) == 189_840  # VQ encoder incl. BN affine
    assert _count(fcdl.decoder) == 2_061  # VQ decoder incl. BN affine
    assert fcdl.codebook.embed.numel() == 256 and not any(
        p is fcdl.codebook.embed for p in fcdl.parameters()
    )
    assert _count(build_model("oracle", spec)) == 2_154_418
    assert _count(build_model("ncd", spec)) == 2_154_418 + 14_080 + 202_925
    assert _count(build_model("mlp", spec)) == 2_253_874
    assert _count(build_model("gnn", spec)) == 1_892_402
    # CDL: per (head, input) feature nets [128, 128] (first layer per input class),
    # generative [128, 128] per head, per-variable output layer
    first = 10 * (10 * (5 * 128 + 128) + (50 * 128 + 128))
    assert _count(build_model("grader", spec)) == 1_011_378
    assert _count(build_model("nps", spec)) == 2_487_912
    assert _count(build_model("cdl", spec)) == first + 110 * (128 * 128 + 128) + 10 * (
        2 * (128 * 128 + 128) + 128 * 5 + 5
    )
    # Modular design (i): 10 x MLP 100 -> 128 x 4 -> 5
    assert _count(build_model("modular", spec)) == 10 * (
        100 * 128 + 128 + 3 * (128 * 128 + 128) + 128 * 5 + 5
    )


def test_init_bounds_follow_spec() -> None:
    m = build_model("fcdl", chemical_spec())
    b = m.block.requires_grad_(False)
    assert float(b.feat_w[0].abs().max()) <= (6 / 128) ** 0.5
    assert float(b.feat_w[0].abs().max()) > 0.9 * (6 / 128) ** 0.5
    assert float(b.sa_w[0][..., :1280].abs().max()) <= (6 / 128) ** 0.5
    enc = b.sa_w[0][..., 1280:]
    assert float(enc.abs().max()) <= (1.5 / 1408) ** 0.5
    assert float(enc.abs().max()) > 0.9 * (1.5 / 1408) ** 0.5
    assert float(b.out_w_p[0].abs().max()) <= (6 / 640) ** 0.5
    assert float(b.sa_b.abs().max()) <= 1 / 128**0.5


# ---------------------------------------------------------------- the masked block
@pytest.mark.parametrize("mask_kind", ["sample", "shared", "none"])
def test_table_path_equals_dense_path(mask_kind: str) -> None:
    """One-hot lookup tables give the dense computation's values and gradients."""
    spec = toy_spec()
    model = build_model("ncd", spec, SMALL["ncd"]).double()
    block = model.block
    gen = torch.Generator().manual_seed(3)
    s, a = _random_inputs(spec, 9, gen)
    s, a = s.double().requires_grad_(True), a.double()
    mask = {
        "sample": (torch.rand(9, 4, 5, generator=gen) > 0.4).double().requires_grad_(True),
        "shared": (torch.rand(4, 5, generator=gen) > 0.4).double(),
        "none": None,
    }[mask_kind]
    label = torch.rand(9, 4, 5, generator=gen, dtype=torch.double)
    w = torch.randn(9, 12, generator=gen, dtype=torch.double)
    results = []
    for force_dense in (False, True):
        block.zero_grad()
        s.grad = None
        if mask is not None and mask.requires_grad:
            mask.grad = None
        feats = block.features(torch.cat([s * 1.0, a], -1), force_dense=force_dense)
        out = torch.cat([p[0] for p in block.heads(feats, mask, label)], -1)
        loss = (out * w).sum() + (feats.consumer**2).sum()
        loss.backward()
        grads = [p.grad.clone() for p in block.parameters()]
        results.append((out.detach(), s.grad.clone(), grads, None if mask is None else mask.grad))
    (o1, g1, p1, m1), (o2, g2, p2, m2) = results
    assert torch.allclose(o1, o2, atol=1e-12)
    assert torch.allclose(g1, g2, atol=1e-12) and float(g1.abs().max()) > 0
    for x, y in zip(p1, p2):
        assert torch.allclose(x, y, atol=1e-12)
    if m1 is not None:
        assert torch.allclose(m1, m2, atol=1e-12)


@pytest.mark.parametrize("masked", [True, False])
def test_modular_lookup_equals_linear_path(masked: bool) -> None:
    spec = toy_spec()
    model = build_model("modular", spec, SMALL["modular"]).double()
    gen = torch.Generator().manual_seed(4)
    s, a = _random_inputs(spec, 7, gen)
    x = torch.cat([s, a], -1).double()
    mask = (torch.rand(7, 4, 5, generator=gen) > 0.5).double() if masked else None
    results = []
    for force_dense in (False, True):
        model.zero_grad()
        feats = model.block.features(x, force_dense=force_dense)
        assert bool(feats.lookups) != force_dense
        out = torch.cat([p[0] for p in model.block.heads(feats, mask)], -1)
        (out**2).sum().backward()
        results.append((out.detach(), [p.grad.clone() for p in model.parameters()]))
    assert torch.allclose(results[0][0], results[1][0], atol=1e-12)
    for g1, g2 in zip(results[0][1], results[1][1]):
        assert torch.allclose(g1, g2, atol=1e-12)


def test_gnn_table_path_equals_direct_path() -> None:
    spec = chemical_spec()
    model = build_model("gnn", spec, SMALL["gnn"]).double()
    gen = torch.Generator().manual_seed(0)
    s, a = _random_inputs(spec, 12, gen)
    x = torch.cat([s, a], -1).double()
    results = []
    for table in (True, False):
        model._table_ok = table
        model.zero_grad()
        out = torch.cat([p[0] for p in model._step(x, train=False).params], -1)
        (out**2).sum().backward()
        results.append((out.detach(), [p.grad.clone() for p in model.parameters()]))
    assert torch.allclose(results[0][0], results[1][0], atol=1e-12)
    for g1, g2 in zip(results[0][1], results[1][1]):
        assert torch.allclose(g1, g2, atol=1e-12)


def test_rollout_grad_option_detaches_later_steps() -> None:
    spec = toy_spec()
    batch = toy_batch(8, 3, torch.Generator().manual_seed(0))
    grads = {}
    for flag in (True, False):
        m = build_model("oracle", spec, {**SMALL["oracle"], "rollout_grad": flag}, seed=0)
        m.loss(batch)[0].backward()
        grads[flag] = m.block.feat_w[0].grad.clone()
    assert not torch.allclose(grads[True], grads[False])


def test_noisy_inputs_use_dense_path_consistently() -> None:
    """Non-one-hot (noisy) inputs are handled (dense path) and differ from clean ones."""
    spec = chemical_spec()
    model = build_model("fcdl", spec)
    gen = torch.Generator().manual_seed(0)
    s, a = _random_inputs(spec, 16, gen)
    noisy = s * (1 + 0.5 * torch.randn(s.shape, generator=gen))
    p_clean = model.predict(s, a).flat_params()
    p_noisy = model.predict(noisy, a).flat_params()
    assert torch.isfinite(p_noisy).all() and not torch.allclose(p_clean, p_noisy)


def _perturb_input(spec, s: torch.Tensor, a: torch.Tensor, i: int, gen):  # noqa: ANN001, ANN202
    """Copy of (s, a) with input variable i set to another random class."""
    s, a = s.clone(), a.clone()
    variables = list(spec.state) + list(spec.action)
    tgt, sl = (
        (s, spec.state_slices()[i])
        if i < spec.num_state
        else (a, spec.action_slices()[i - spec.num_state])
    )
    n = variables[i].n
    cur = tgt[:, sl].argmax(-1)
    new = (cur + torch.randint(1, n, cur.shape, generator=gen)) % n
    tgt[:, sl] = Fn.one_hot(new, n).float()
    return s, a


@pytest.mark.parametrize("name", ["fcdl", "ncd", "oracle", "modular"])
def test_masks_are_respected(name: str) -> None:
    """Changing an input the head's graph excludes never changes that head's output."""
    spec = chemical_spec()
    config = {"graph": "global"} if name == "modular" else None
    model = build_model(name, spec, config, seed=1)
    gen = torch.Generator().manual_seed(5)
    s, a = _random_inputs(spec, 64, gen)
    base = model.predict(s, a)
    checked = changed_heads = 0
    for i in range(spec.num_state + spec.num_action):
        s2, a2 = _perturb_input(spec, s, a, i, gen)
        pert = model.predict(s2, a2)
        for j in range(spec.num_state):
            # the graph used for head j must be the same in both runs (the code / mask row
            # can depend on the changed input itself)
            same = (base.adjacency[:, j] == pert.adjacency[:, j]).all(-1)
            if model.has_codes:
                same &= base.codes == pert.codes
            excluded = same & ~base.adjacency[:, j, i]
            if excluded.any():
                diff = (base.params[j][0][excluded] - pert.params[j][0][excluded]).abs().max()
                assert float(diff) == 0.0, (name, i, j)
                checked += int(excluded.sum())
            included = same & base.adjacency[:, j, i]
            if included.any():
                d = (base.params[j][0][included] - pert.params[j][0][included]).abs().max()
                changed_heads += int(float(d) > 0)
    assert checked >= 50, checked  # the test really exercised excluded inputs
    assert changed_heads > 0  # and included inputs do matter


def test_oracle_graph_is_global_graph() -> None:
    spec = chemical_spec()
    model = build_model("oracle", spec)
    s, a = _random_inputs(spec, 3, torch.Generator().manual_seed(0))
    codes, adj = model.local_graph(s, a)
    assert (codes == -1).all()
    assert torch.equal(adj[0], torch.as_tensor(spec.global_graph_array()))


# ---------------------------------------------------------------- edge structure
def test_edge_structure_default_and_options() -> None:
    es = EdgeStructure(4, 1)
    assert es.num_learned == 6
    learned = torch.arange(1.0, 7.0)[None]
    full = es(learned)[0]
    assert [float(full[j, i]) for j, i in [(1, 0), (2, 0), (2, 1), (3, 0), (3, 1), (3, 2)]] == [
        1.0,
        2.0,
        3.0,
        4.0,
        5.0,
        6.0,
    ]
    assert (full.diagonal() == 100).all() and (full[:, 4] == 100).all()
    assert full[0, 1] == -100 and full[1, 3] == -100
    assert EdgeStructure(10, 1).num_learned == 45
    assert EdgeStructure(10, 1, learn_upper=True).num_learned == 90
    assert EdgeStructure(10, 1, learn_upper=True, learn_action=True).num_learned == 100
    assert EdgeStructure(4, 2, learn_action=True).num_learned == 6 + 8


def test_gumbel_sigmoid_hard_fixed_entries_and_gradient() -> None:
    gen = torch.Generator().manual_seed(0)
    logits = torch.tensor([[100.0, -100.0, 0.0, 2.0]]).repeat(2000, 1).requires_grad_(True)
    y = gumbel_sigmoid_hard(logits, 1.0, gen)
    assert set(y.detach().unique().tolist()) <= {0.0, 1.0}
    assert (y[:, 0] == 1).all() and (y[:, 1] == 0).all()
    assert abs(float(y[:, 2].detach().mean()) - 0.5) < 0.05
    assert abs(float(y[:, 3].detach().mean()) - torch.sigmoid(torch.tensor(2.0)).item()) < 0.05
    y[:, 3].sum().backward()
    assert float(logits.grad[:, 3].abs().sum()) > 0


# ---------------------------------------------------------------- protocol
@pytest.mark.parametrize("name", MODEL_NAMES)
@pytest.mark.parametrize("spec_name", ["chemical", "mixed"])
def test_protocol_shapes(name: str, spec_name: str) -> None:
    spec = chemical_spec() if spec_name == "chemical" else mixed_spec()
    if name == "grader" and spec_name == "mixed":  # chi-square tests need categorical data
        with pytest.raises(ConfigError, match="all-categorical"):
            build_model(name, spec, SMALL[name], seed=0)
        return
    model = build_model(name, spec, SMALL[name], seed=0)
    gen = torch.Generator().manual_seed(1)
    B, H = 6, 3
    s, a = _random_inputs(spec, B, gen)
    pred = model.predict(s, a)
    assert pred.mode().shape == (B, spec.state_width)
    assert pred.flat_params().shape == (B, param_width(spec))
    assert pred.codes.dtype == torch.long and pred.codes.shape == (B,)
    assert pred.adjacency.dtype == torch.bool
    assert pred.adjacency.shape == (B, spec.num_state, spec.num_state + spec.num_action)
    # flat layout: per variable, n logits or dim means then dim stds
    off = 0
    for var, p in zip(spec.state, pred.params):
        for t in p:
            assert torch.equal(pred.flat_params()[:, off : off + t.shape[1]], t)
            off += t.shape[1]
        if var.kind == "continuous":
            assert torch.equal(p[1], torch.ones_like(p[1]))  # learn_std false -> std 1
    actions = torch.stack([_random_inputs(spec, B, gen)[1] for _ in range(H)], dim=1)
    res = model.rollout(s[:1], actions, return_graphs=True)
    assert res.states.shape == (B, H, spec.state_width)
    assert res.codes.shape == (B, H) and res.adjacency.shape[:2] == (B, H)
    assert model.rollout(s, actions).codes is None
    codes, adj = model.local_graph(s, a)
    assert torch.equal(codes, pred.codes) and torch.equal(adj, pred.adjacency)
    next_states = torch.stack([_random_inputs(spec, B, gen)[0] for _ in range(H)], dim=1)
    loss, logs = model.loss(SequenceBatch(s, actions, next_states))
    assert loss.dim() == 0 and torch.isfinite(loss)
    loss.backward()
    assert "pred_loss" in logs and "loss" in logs
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)


@pytest.mark.parametrize("name", ["fcdl", "mlp", "ncd"])
def test_rollout_matches_stepwise_predict(name: str) -> None:
    """Roll-out (with its duplicate-row sharing) equals predicting step by step."""
    spec = chemical_spec()
    model = build_model(name, spec, seed=2)
    gen = torch.Generator().manual_seed(0)
    starts, _ = _random_inputs(spec, 4, gen)
    s0 = starts.repeat_interleave(16, 0)  # CEM layout: candidates share start states
    act_idx = torch.randint(0, 50, (64, 3), generator=gen)
    act_idx[::2] = act_idx[1::2]  # duplicate (state, action) rows
    actions = Fn.one_hot(act_idx, 50).float()
    res = model.rollout(s0, actions, return_graphs=True)
    cur = s0
    for t in range(3):
        pred = model.predict(cur, actions[:, t])
        cur = pred.mode()
        assert torch.equal(res.states[:, t], cur)
        assert torch.equal(res.codes[:, t], pred.codes)
        assert torch.equal(res.adjacency[:, t], pred.adjacency)


def test_learn_std_option() -> None:
    spec = mixed_spec()
    model = build_model("fcdl", spec, {**SMALL["fcdl"], "learn_std": True})
    s, a = _random_inputs(spec, 5, torch.Generator().manual_seed(0))
    std = model.predict(s, a).params[1][1]
    assert ((std >= torch.exp(torch.tensor(-10.0))) & (std <= torch.exp(torch.tensor(-5.0)))).all()


def test_fcdl_code_labeling_option() -> None:
    spec = toy_spec()
    model = build_model("fcdl", spec, {**SMALL["fcdl"], "code_labeling": True})
    assert model.block.label_w.shape == (4, 4, 32)
    loss, _ = model.loss(toy_batch(8, 3, torch.Generator().manual_seed(0)))
    loss.backward()
    assert float(model.block.label_w.grad.abs().sum()) > 0


def test_fcdl_learn_upper_and_action_options() -> None:
    spec = toy_spec()
    model = build_model("fcdl", spec, {**SMALL["fcdl"], "learn_upper": True, "learn_action": True})
    assert model.edges.num_learned == 4 * 3 + 4
    assert model.decoder[-1].out_features == 16


# ---------------------------------------------------------------- config
def test_config_errors_name_the_key() -> None:
    spec = toy_spec()
    with pytest.raises(ConfigError, match="'codebok_size'"):
        build_model("fcdl", spec, {"codebok_size": 4})
    with pytest.raises(ConfigError, match="'codebook_size'.*int"):
        build_model("fcdl", spec, {"codebook_size": 2.5})
    with pytest.raises(ConfigError, match="ema_decay"):
        build_model("fcdl", spec, {"ema_decay": 1.5})
    with pytest.raises(ConfigError, match="hidden_dims"):
        build_model("mlp", spec, {"hidden_dims": []})
    with pytest.raises(ConfigError, match="unknown model"):
        build_model("transformer", spec)
    nograph = mixed_spec().__class__(state=spec.state, action=spec.action)
    with pytest.raises(ConfigError, match="global_graph"):
        build_model("oracle", nograph)


# ---------------------------------------------------------------- learning + determinism
@pytest.mark.parametrize("name", MODEL_NAMES)
def test_model_learns_toy_dynamics(name: str) -> None:
    """A few hundred small updates reach high 3-step ID accuracy on held-out data, well
    above both chance (1/3) and the 'nothing changes' baseline."""
    spec = toy_spec()
    gen = torch.Generator().manual_seed(0)
    train, held_out = toy_batch(512, 3, gen), toy_batch(256, 3, gen)
    model = build_model(name, spec, SMALL[name], seed=0)
    before = rollout_accuracy(model, held_out)
    opt = model.make_optimizer()
    for _ in range(300):
        logs = model.train_step(subset(train, torch.randint(0, 512, (64,), generator=gen)), opt)
    acc = rollout_accuracy(model, held_out)
    baseline = copy_accuracy(held_out)
    assert baseline < 0.5
    if name == "nps":  # one context input per slot: x_j' needs x_j, x_{j-1} and the action;
        # it plateaus by ~150 updates at 0.53-0.65 by seed (seeds 0-3: 0.53, 0.53, 0.65, 0.60;
        # 'nothing changes' 0.44, untrained 0.34)
        assert acc > baseline + 0.05 and acc > before + 0.15, (name, before, acc, logs)
        return
    assert acc >= 0.85 and acc > baseline + 0.3, (name, before, acc, logs)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_same_seed_same_parameters_and_loss(name: str) -> None:
    spec = toy_spec()
    batch = toy_batch(16, 3, torch.Generator().manual_seed(0))

    def run(seed: int) -> tuple[list[torch.Tensor], list[float]]:
        m = build_model(name, spec, SMALL[name], seed=seed)
        params = [p.detach().clone() for p in m.parameters()]
        opt = m.make_optimizer()
        losses = [m.train_step(batch, opt)["loss"] for _ in range(3)]
        return params, losses

    p1, l1 = run(7)
    p2, l2 = run(7)
    p3, _ = run(8)
    assert all(torch.equal(x, y) for x, y in zip(p1, p2))
    assert l1 == l2
    assert not all(torch.equal(x, y) for x, y in zip(p1, p3))


# ---------------------------------------------------------------- continuous normalisation
def _mixed_data(B: int, gen: torch.Generator) -> tuple[torch.Tensor, ...]:
    """Mixed-spec transitions: p in metres around 5, moved by 5 mm * u; colours kept."""
    spec = mixed_spec()
    s, a = _random_inputs(spec, B, gen)
    s[:, 3:5] = 5.0 + 0.2 * s[:, 3:5]
    nxt = s.clone()
    nxt[:, 3:5] = s[:, 3:5] + 5e-3 * a[:, :1]
    return s, a, nxt


@pytest.mark.parametrize("name", ["fcdl", "ncd", "oracle", "mlp"])
def test_normalize_predicts_scaled_changes_in_data_units(name: str) -> None:
    spec = mixed_spec()
    s, a, nxt = _mixed_data(512, torch.Generator().manual_seed(0))
    model = build_model(name, spec, {**SMALL[name], "normalize": True}, seed=0)
    assert model.normalizing
    model.fit_normalization(s, a, nxt)
    assert torch.allclose(model._in_shift[3:5], s[:, 3:5].mean(0))
    assert torch.allclose(model._in_scale[3:5], s[:, 3:5].std(0))
    assert torch.equal(model._in_scale[:3], torch.ones(3))  # categorical columns unscaled
    change_std = (nxt - s)[:, 3:5].std(0)  # above the floor of 1% of the input std
    assert torch.allclose(model._delta_scale[3:5], change_std)
    # the head's output is a change in units of delta_scale around the current position
    mean, std = model.predict(s, a).params[1]
    assert (mean - s[:, 3:5]).abs().max() < 20 * change_std.max()
    assert torch.allclose(std, change_std.expand_as(std))
    # ... so a few hundred updates learn a 5 mm motion that the raw loss barely sees
    opt = model.make_optimizer()
    for g in range(300):
        s2, a2, n2 = _mixed_data(128, torch.Generator().manual_seed(100 + g))
        model.train_step(SequenceBatch(s2, a2[:, None], n2[:, None]), opt)
    st, at, nt = _mixed_data(256, torch.Generator().manual_seed(7))
    err = (model.predict(st, at).mode() - nt)[:, 3:5].pow(2).mean()
    assert err < 0.25 * (nt - st)[:, 3:5].pow(2).mean()  # beats "stays put" by 4x


def test_normalize_is_a_no_op_without_continuous_state_and_round_trips(tmp_path) -> None:
    from fcdl_model.checkpoint import load_checkpoint, save_checkpoint

    chem = build_model("fcdl", chemical_spec(), {**SMALL["fcdl"], "normalize": True}, seed=0)
    assert not chem.normalizing and "_in_shift" not in chem.state_dict()
    spec = mixed_spec()
    s, a, nxt = _mixed_data(256, torch.Generator().manual_seed(3))
    model = build_model("fcdl", spec, {**SMALL["fcdl"], "normalize": True}, seed=0)
    model.fit_normalization(s, a, nxt)
    save_checkpoint(tmp_path / "m.pt", model)
    loaded, _ = load_checkpoint(tmp_path / "m.pt")
    for key in ("_in_shift", "_in_scale", "_delta_scale"):
        assert torch.equal(getattr(loaded, key), getattr(model, key)), key
    assert torch.equal(loaded.predict(s, a).mode(), model.predict(s, a).mode())


# ---------------------------------------------------------------- eval table cache
@pytest.mark.parametrize("name", ["fcdl", "oracle", "gnn"])
def test_eval_tables_follow_weight_changes(name: str) -> None:
    """Lookup tables kept between eval calls are rebuilt after an optimizer step (fused
    Adam bumps no version counter), an in-place edit and load_state_dict."""
    spec = chemical_spec()
    model = build_model(name, spec, SMALL[name], seed=0)
    twin = build_model(name, spec, SMALL[name], seed=0)
    gen = torch.Generator().manual_seed(5)
    s, a = _random_inputs(spec, 32, gen)

    def agrees() -> bool:
        twin.load_state_dict(model.state_dict())
        twin._eval_tables = None  # a fresh cache: tables from the current weights
        for mod in twin.modules():
            mod._eval_tables = None
        return torch.equal(model.predict(s, a).flat_params(), twin.predict(s, a).flat_params())

    first = model.predict(s, a).flat_params()
    assert torch.equal(model.predict(s, a).flat_params(), first)  # cached tables: same result
    batch = SequenceBatch(s, torch.stack([a] * 2, 1), torch.stack([s] * 2, 1))
    opt = model.make_optimizer()
    model.train_step(batch, opt)
    model.eval()
    assert not torch.equal(model.predict(s, a).flat_params(), first) and agrees()
    before = model.predict(s, a).flat_params()
    for p in model.parameters():  # a step with no training-mode forward in between
        p.grad = torch.ones_like(p)
    opt.step()
    assert not torch.equal(model.predict(s, a).flat_params(), before) and agrees()
    with torch.no_grad():
        for p in model.parameters():
            p.mul_(1.5)
    assert agrees()
    saved = {k for k, _ in model.named_buffers() if k in model.state_dict()}
    with torch.no_grad():  # buffers too: the codebook (EMA) and BatchNorm statistics
        for k, b in model.named_buffers():
            if k in saved and b.is_floating_point():
                b.mul_(1.25)
    assert agrees()
    model.load_state_dict(build_model(name, spec, SMALL[name], seed=9).state_dict())
    assert agrees()


def test_weights_key_sees_parameters_buffers_and_optimizer_steps() -> None:
    from fcdl_model.table_cache import weights_key

    model = build_model("fcdl", chemical_spec(), SMALL["fcdl"], seed=0)
    key = weights_key(model)
    assert weights_key(model) == key
    with torch.no_grad():
        model.codebook.embed.mul_(2.0)  # a buffer (EMA codebook), changed in place
    assert weights_key(model) != key
    key = weights_key(model)
    opt = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=0.1)  # any optimizer
    opt.step()
    assert weights_key(model) != key


def test_command_line_values_read_exponents_as_numbers() -> None:
    from fcdl_model.config import parse_value

    assert parse_value("1e-3") == 1e-3 and parse_value("-2E+1") == -20.0
    assert parse_value("{lr: 1e-4, dims: [128, 1e2]}") == {"lr": 1e-4, "dims": [128, 100.0]}
    assert parse_value("true") is True and parse_value("abc") == "abc"
    assert parse_value("[1, 2]") == [1, 2] and parse_value("1e") == "1e"


# ---------------------------------------------------------------- roll-out memo
def _cem_like_calls(spec, gen: torch.Generator, calls: int = 4) -> list[tuple]:  # noqa: ANN001
    """Roll-out requests sharing a start state, with overlapping action prefixes."""
    start, _ = _random_inputs(spec, 1, gen)
    base = torch.randint(0, 50, (64, 3), generator=gen)
    out = []
    for _ in range(calls):
        idx = base.clone()
        idx[32:] = torch.randint(0, 50, (32, 3), generator=gen)  # half new, half repeated
        out.append((start, Fn.one_hot(idx, 50).float()))
    return out


@pytest.mark.parametrize("name", ["fcdl", "mlp", "oracle"])
def test_rollout_memo_is_exact_and_follows_weight_changes(name: str) -> None:
    """Roll-outs answered partly from the memo equal step-by-step predictions, and the memo
    starts over after a weight change (never a stale next state)."""
    spec = chemical_spec()
    model = build_model(name, spec, SMALL[name], seed=3)
    gen = torch.Generator().manual_seed(1)
    calls = _cem_like_calls(spec, gen)

    def stepwise(s0: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        cur, out = s0.expand(actions.shape[0], -1), []
        for t in range(actions.shape[1]):
            cur = model.predict(cur, actions[:, t]).mode()
            out.append(cur)
        return torch.stack(out, dim=1)

    for s0, actions in calls:
        assert torch.equal(model.rollout(s0, actions).states, stepwise(s0, actions))
    assert model.rollout_memo.hits > 0 and len(model.rollout_memo) > 0
    with torch.no_grad():
        for p in model.parameters():
            p.mul_(-1.0)
    s0, actions = calls[0]
    misses = model.rollout_memo.misses
    assert torch.equal(model.rollout(s0, actions).states, stepwise(s0, actions))
    assert len(model.rollout_memo) == model.rollout_memo.misses - misses  # rows of new weights


def test_rollout_memo_capacity_bounds_memory() -> None:
    from fcdl_model.rollout_memo import RolloutMemo

    spec = chemical_spec()
    model = build_model("fcdl", spec, SMALL["fcdl"], seed=0)
    model.rollout_memo = RolloutMemo(capacity=100)
    gen = torch.Generator().manual_seed(2)
    for s0, actions in _cem_like_calls(spec, gen, calls=6):
        ref = model.rollout(s0, actions, return_graphs=True).states  # graphs: no memo
        assert torch.equal(model.rollout(s0, actions).states, ref)
        assert len(model.rollout_memo) <= 100
    big = Fn.one_hot(torch.randint(0, 50, (300, 1), generator=gen), 50).float()
    s0 = _random_inputs(spec, 1, gen)[0]
    ref = model.rollout(s0, big, return_graphs=True).states
    assert torch.equal(model.rollout(s0, big).states, ref)  # more rows than fit: no memo
    model.rollout_memo = None  # off
    assert torch.equal(model.rollout(s0, big).states, ref)


def test_rollout_memo_store_lookup_and_limits() -> None:
    from fcdl_model.rollout_memo import RolloutMemo

    with pytest.raises(ValueError, match="capacity"):
        RolloutMemo(capacity=0)
    memo = RolloutMemo(capacity=600)
    memo.sync(("w", 1))
    keys = torch.arange(300) * 7
    vals = torch.randn(300, 4)
    assert memo.lookup(keys) == ([-1] * 300, list(range(300)))
    slots = memo.store(keys, vals)  # grows its storage past the first 256 rows
    found, miss = memo.lookup(keys[[5, 299]])
    assert not miss and torch.equal(memo.values(torch.tensor(found)), vals[[5, 299]])
    with pytest.raises(ValueError, match="dtype"):
        memo.store(torch.tensor([1]), torch.zeros(1, 4, dtype=torch.float64))
    memo.sync(("w", 1))
    assert len(memo) == 300  # same key: kept
    assert memo.lookup(torch.arange(400) + 10_000)[1] == list(range(400))  # would overflow:
    assert len(memo) == 0  # started over
    memo.store(keys, vals)
    memo.sync(("w", 2))
    assert len(memo) == 0 and slots == list(range(300))
