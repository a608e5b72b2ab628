"""CDL baseline: training modes, CMI graph learning, graph use in prediction."""

from __future__ import annotations

import pytest
import torch
from fcdl_model import ConfigError, build_model
from test_models_toydata import SMALL, N, toy_batch, toy_spec

torch.set_num_threads(1)


def test_cmi_update_keeps_true_edges_and_drops_absent_ones() -> None:
    """On the toy dynamics (x_j' depends on x_j, x_{j-1} and the action) the CMI graph
    keeps every true edge and drops the others (true edges' CMI is 0.5-1 nats here, the
    others' stays below 0.05: the threshold is set between)."""
    spec = toy_spec()
    config = {**SMALL["cdl"], "cmi_every": 5, "cmi_threshold": 0.1}
    model = build_model("cdl", spec, config, seed=0)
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
    assert {"full_pred_loss", "drop_pred_loss", "causal_pred_loss"} <= set(logs)


def test_predictions_use_the_graph() -> None:
    """An input outside the graph never changes a head's prediction."""
    spec = toy_spec()
    model = build_model("cdl", spec, SMALL["cdl"], seed=1)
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


def test_cmi_config_is_checked() -> None:
    with pytest.raises(ConfigError, match="cmi_tau"):
        build_model("cdl", toy_spec(), {"cmi_tau": 1.0})
    with pytest.raises(ConfigError, match="cmi_every"):
        build_model("cdl", toy_spec(), {"cmi_every": 0})
