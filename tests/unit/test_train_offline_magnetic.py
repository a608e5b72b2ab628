"""Offline training command on Magnetic (issue 7): end to end on a tiny budget (raw-MuJoCo
backend), resume, magnetic model defaults, the single-env collector, and SHD split by event."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import torch
from fcdl_model.base import DynamicsModel, StepOutput
from fcdl_model.data import SingleEnvBatch, collect_random_episodes
from fcdl_model.magnetic_eval import collect_magnetic, evaluate_magnetic, make_magnetic_env
from fcdl_model.replay import EpisodeReplayBuffer
from fcdl_model.train_offline import apply_env_defaults, main, resolve_config
from fcdl_sim.magnetic import global_graph, local_graphs, magnetic_spec
from torch import Tensor, nn

torch.set_num_threads(1)

TINY = [
    "--set", "model.feature_dim=8",
    "--set", "model.head_dims=[8, 8]",
    "--set", "model.vq_encode_dims=[8, 8]",
    "--set", "model.code_dim=4",
    "--set", "model.codebook_size=4",
    "--set", "model.vq_decode_dims=[8]",
    "--set", "eval.id_batch=32",
    "--set", "eval.shd_batch=64",
    "--set", "env.test_transitions=100",
    "--set", "train.batch_size=16",
    "--set", "train.eval_every=2",
    "--set", "train.checkpoint_every=2",
]  # fmt: skip


def _args(out, updates, *extra, model="fcdl"):
    return [
        "--env", "magnetic", "--model", model, "--transitions", "500",
        "--updates", str(updates), "--seed", "2", "--out", str(out), "--no-progress", *extra,
    ]  # fmt: skip


def test_magnetic_end_to_end_writes_every_output(tmp_path):
    out = tmp_path / "run"
    res = main(_args(out, 4, *TINY))
    for name in (
        "config.json", "metrics.json", "metrics.jsonl", "checkpoint.pt", "train_state.pt",
        "replay.npz", "test_replay.npz", "code_usage.png", "code_graphs.png",
        "event_graphs.png",
    ):  # fmt: skip
        assert (out / name).stat().st_size > 0, name
    final = json.loads((out / "metrics.json").read_text())
    run = final["run"]
    assert (run["env"], run["backend"], run["updates"]) == ("magnetic", "mujoco", 4)
    assert run["transitions"] == 500 and run["episodes"] == 20
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["config"]["model"]["learn_upper"] is True
    assert cfg["config"]["model"]["learn_action"] is True
    assert "ood" not in final
    assert final["id"]["mse"] >= 0.0 and 0.0 <= final["id"]["accuracy"] <= 1.0
    ev = final["shd_event"]
    assert 0 < ev["n_magnetic"] < ev["n"] == 64
    assert ev["magnetic"] == final["shd"]["all"]["local"]
    assert ev["non_magnetic"] == final["shd"]["all"]["global"]
    assert 0.0 <= ev["magnetic"] <= 30 and 0.0 <= ev["non_magnetic"] <= 30
    one = final["test_task"]["one_step"]
    assert set(one["mse_per_variable"]) == {"ball_pos", "box_pos", "ee_pos"}
    assert one["mse_local"] is None  # the test task never has the magnetic event
    assert final["test_task"]["shd"]["all"]["n_local"] == 0
    assert final["test_task"]["multi_step"]["mse"] >= 0.0
    assert final["train_task"]["mse"] >= 0.0
    usage = final["code_usage"]
    assert sum(usage["magnetic"]) + sum(usage["non-magnetic"]) == 64
    assert sum(usage["test"]) == 64 and len(usage["id"]) == 4
    assert np.array(final["code_graphs"]).shape == (4, 5, 6)
    steps = [json.loads(x)["step"] for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert steps == [2, 4]
    assert res["shd_event"] == final["shd_event"]


def test_magnetic_resume_matches_an_uninterrupted_run(tmp_path):
    straight = main(_args(tmp_path / "a", 4, *TINY))
    main(_args(tmp_path / "b", 2, *TINY))
    resumed = main(_args(tmp_path / "b", 4, "--resume"))
    assert resumed["run"]["updates"] == 4
    for key in ("id", "shd", "train_task", "test_task", "code_usage"):
        assert resumed[key] == straight[key], key


def test_magnetic_model_defaults_are_overridable():
    cfg = apply_env_defaults(resolve_config(None, []), "magnetic", "ncd")
    magnetic = {"learn_upper": True, "learn_action": True, "normalize": True, "reg_coef": 1.0,
                "head_dims": [128, 128, 128, 128]}  # fmt: skip
    assert cfg["model"] == magnetic  # NCD's λ: scripts/select_lambda.py's choice
    cfg = resolve_config(None, ["model.learn_upper=false", "model.normalize=false"])
    cfg = apply_env_defaults(cfg, "magnetic", "fcdl")
    fcdl = {**magnetic, "reg_coef": 0.1}
    assert cfg["model"] == {**fcdl, "learn_upper": False, "normalize": False}
    assert apply_env_defaults(resolve_config(None, []), "chemical", "fcdl")["model"] == {}
    assert apply_env_defaults(resolve_config(None, []), "magnetic", "mlp")["model"] == {
        "normalize": True,
        "hidden_dims": [512, 512, 512, 512],
    }


def test_single_env_collector_on_magnetic():
    env = make_magnetic_env("train", "mujoco")
    try:
        data = collect_random_episodes(env, 6, np.random.default_rng(0))
        assert SingleEnvBatch(env).spec_factored == magnetic_spec("train")
    finally:
        env.close()
    states, actions = data["states"], data["actions"]
    assert states.shape == (6, 26, 11) and actions.shape == (6, 25, 3)
    assert np.all(np.abs(actions) <= 1.0) and actions.std() > 0.3
    # the stored graphs are the env's ground truth of each transition
    np.testing.assert_array_equal(data["local_graphs"], local_graphs(states[:, :-1]))
    ctx = data["local_context"]
    assert ctx.shape == (6, 26) and np.all(ctx == ctx[:, :1])
    # test task: the magnetic event never occurs and the box is (nearly always) off the table
    _, test = collect_magnetic("test", "mujoco", 100, np.random.default_rng(1))
    assert test["states"].shape == (4, 26, 11) and not test["local_context"].any()
    assert np.abs(test["states"][:, 0, 6:8]).max() > 1.0


@dataclass
class _Cfg:
    codebook_size: int = 2


class GraphToy(DynamicsModel):
    """Predicts "nothing changes"; its graph is the true event graph (``perfect``) or the
    global graph; code = the event."""

    name = "graph_toy"
    has_codes = True

    def __init__(self, spec, perfect: bool) -> None:
        super().__init__(spec, _Cfg(), seed=0)
        self.perfect = perfect
        self.dummy = nn.Parameter(torch.zeros(1))

    def _step(self, inputs: Tensor, train: bool) -> StepOutput:
        s = inputs[:, : self.spec.state_width]
        params = []
        for var, sl in zip(self.spec.state, self.spec.state_slices()):
            x = s[:, sl]
            if var.kind == "categorical":
                params.append((x * 20.0,))
            else:
                params.append((x, torch.ones_like(x)))
        truth = local_graphs(s.numpy())
        graph = truth if self.perfect else np.broadcast_to(global_graph(), truth.shape)
        codes = torch.as_tensor(truth[:, 1, 0].astype(np.int64))
        return StepOutput(params, {}, codes, torch.as_tensor(np.ascontiguousarray(graph)))


def _magnetic_buffers():
    spec, data = collect_magnetic("train", "mujoco", 500, np.random.default_rng(4))
    buf = EpisodeReplayBuffer(spec, train_fraction=0.5, seed=0)
    buf.add_episodes(**data)
    test_spec, test_data = collect_magnetic("test", "mujoco", 100, np.random.default_rng(5))
    test_buf = EpisodeReplayBuffer(test_spec, train_fraction=1.0, seed=0)
    test_buf.add_episodes(**test_data)
    return spec, buf, test_buf


def test_shd_by_event_perfect_graph_is_zero_and_global_graph_counts_three():
    spec, buf, test_buf = _magnetic_buffers()
    cfg = resolve_config(None, ["eval.shd_batch=256", "eval.id_batch=32"])
    perfect = evaluate_magnetic(GraphToy(spec, True), buf, test_buf, cfg, seed=0)
    ev = perfect["shd_event"]
    assert 0 < ev["n_magnetic"] < 256
    assert ev["magnetic"] == 0.0 and ev["non_magnetic"] == 0.0
    assert perfect["test_task"]["shd"]["all"]["mean"] == 0.0
    # the global graph is the magnetic one: on non-magnetic transitions it has 3 extra edges
    # (ball_pos' <- ball_color, box_color, box_pos)
    glob = evaluate_magnetic(GraphToy(spec, False), buf, test_buf, cfg, seed=0)
    assert glob["shd_event"]["magnetic"] == 0.0
    assert glob["shd_event"]["non_magnetic"] == 3.0
    assert glob["test_task"]["shd"]["all"]["mean"] == 3.0
    # "nothing changes": exact for every non-magnetic ball / box, wrong for the arm
    one = perfect["train_task"]
    assert one["mse_per_variable"]["box_pos"] == 0.0 and one["mse_per_variable"]["ee_pos"] > 0
    assert perfect["test_task"]["one_step"]["mse_per_variable"]["ball_pos"] == 0.0
    # per-event usage: the toy's code is the event
    usage = perfect["code_usage"]
    assert usage["magnetic"][0] == 0 and usage["non-magnetic"][1] == 0
    panels = perfect["_event_graphs"]["model"]
    np.testing.assert_array_equal(panels["magnetic"], local_graphs(np.eye(11)[[0, 4]].sum(0)))
