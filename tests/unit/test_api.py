"""The library API: env helpers, buffers, the Trainer (update identical to the loop's), and a
toy factored env defined here (not shipped) run through the trainer and CEM end to end."""

from __future__ import annotations

import fcdl_sim
import gymnasium as gym
import numpy as np
import pytest
import torch
from fcdl_model import Trainer, build_model, make_buffer, metrics, random_buffer
from fcdl_model.data import collect_random_episodes
from fcdl_planner import CEMConfig, CEMPlanner, model_rollout
from fcdl_sim.spec import FactoredSpec, categorical

torch.set_num_threads(1)

TINY = {
    "fcdl": {"feature_dim": 8, "head_dims": [8, 8], "vq_encode_dims": [8], "code_dim": 4,
             "codebook_size": 4, "vq_decode_dims": [8]},
    "cdl": {"feature_dims": [8, 8], "generative_dims": [8, 8], "cmi_every": 2},
    "mlp": {"hidden_dims": [16]},
}  # fmt: skip


@pytest.fixture(scope="module")
def chem_data():
    env = fcdl_sim.make_vec("chemical", 4, mechanism_seed=5)
    spec = fcdl_sim.factored_spec(env)
    return spec, collect_random_episodes(env, 12, np.random.default_rng(0))


# ------------------------------------------------------------------------------ env helpers
def test_make_and_spec_through_wrappers() -> None:
    env = fcdl_sim.make("chemical", task="test2", mechanism_seed=3)
    assert isinstance(env, gym.Wrapper)  # Gymnasium wraps it: attributes are not forwarded
    assert not hasattr(env, "match_mask")
    spec = fcdl_sim.factored_spec(env)
    assert spec.env == "chemical" and spec.num_state == 10
    assert fcdl_sim.env_attr(env, "noisy_nodes") == (1, 2, 3, 4)
    assert fcdl_sim.env_attr(env, "absent", None) is None
    with pytest.raises(AttributeError, match="absent"):
        fcdl_sim.env_attr(env, "absent")
    same = fcdl_sim.make("fcdl_sim/Chemical-v0", task="test2", mechanism_seed=3)
    assert fcdl_sim.factored_spec(same) == spec
    vec = fcdl_sim.make_vec("chemical", 3, task="test1")
    assert vec.num_envs == 3 and fcdl_sim.factored_spec(vec).task == "test1"
    with pytest.raises(ValueError, match="unknown environment 'chem'"):
        fcdl_sim.make("chem")
    with pytest.raises(ValueError, match="only 'chemical'"):
        fcdl_sim.make_vec("magnetic", 2)
    with pytest.raises(TypeError, match="spec_factored"):
        fcdl_sim.factored_spec(gym.make("CartPole-v1"))


# ------------------------------------------------------------------------------ noisy nodes
def test_custom_noisy_nodes_are_not_scored() -> None:
    env = fcdl_sim.make("chemical", task="test1", noisy_nodes=[3, 7], mechanism_seed=0)
    match = fcdl_sim.env_attr(env, "match_mask")
    assert np.flatnonzero(match).tolist() == [0, 1, 2, 4, 5, 6, 8, 9]
    obs, info = env.reset(seed=0)
    for a in range(0, 50, 7):
        obs, reward, _, _, info = env.step(a)
        hit = info["colors"] == obs["goal"]
        assert reward == pytest.approx(hit[match].mean())
        assert info["success"] == bool(hit[match].all())
    # the task's defaults are unchanged; no noisy node scores every node; all noisy: refused
    assert np.flatnonzero(fcdl_sim.chemical.match_set("test1")).tolist() == [0, *range(3, 10)]
    assert fcdl_sim.chemical.match_set("test3", []).all()
    vec = fcdl_sim.make_vec("chemical", 2, task="train", noisy_nodes=[9])
    assert np.flatnonzero(~vec.match_mask).tolist() == [9]
    with pytest.raises(ValueError, match="no node to score"):
        fcdl_sim.make("chemical", task="test2", noisy_nodes=list(range(10)))


# ------------------------------------------------------------------------------ buffers
def test_make_buffer_from_arrays_and_from_an_env(chem_data) -> None:
    spec, data = chem_data
    a, b = make_buffer(spec, data, seed=4), make_buffer(spec, data, seed=4)
    assert a.num_episodes == 12 and np.array_equal(a.episode_split(), b.episode_split())
    sa, sb = a.sample_sequences(8, 3), b.sample_sequences(8, 3)
    assert torch.equal(sa.actions, sb.actions) and torch.equal(sa.next_states, sb.next_states)
    with pytest.raises(ValueError, match="unknown keys \\['rewards'\\]"):
        make_buffer(spec, {**data, "rewards": None})
    with pytest.raises(ValueError, match="'states' and 'actions'"):
        make_buffer(spec, {"states": data["states"]})
    single = random_buffer(fcdl_sim.make("chemical", max_steps=5), 3, seed=1)
    assert single.num_episodes == 3 and single.num_transitions == 15


# ------------------------------------------------------------------------------ trainer
def _loop_update(model, buffer, opt, params, batch_size, n_step, held_batch, updates) -> None:
    """The MBRL loop's update, written out as in fcdl_planner.mbrl (the reference)."""
    batch = buffer.sample_sequences(batch_size, n_step, "train")
    loss, _logs = model.loss(batch)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(params, model.config.grad_clip_norm)
    opt.step()
    if model.held_out_every and updates % model.held_out_every == 0:
        model.observe_held_out(buffer.sample_sequences(held_batch, n_step, "eval"))


@pytest.mark.parametrize("name", ["fcdl", "cdl", "mlp"])
def test_update_is_bit_identical_to_the_loop_update(chem_data, name) -> None:
    spec, data = chem_data
    cfg = {**TINY[name], "grad_clip_norm": 0.05, "lr": 1e-3}  # a clip that acts
    ref = build_model(name, spec, cfg, seed=2)
    ref_buf = make_buffer(spec, data, seed=9)
    opt, params = ref.make_optimizer(), ref.trainable_parameters()
    ref.train()
    for k in range(1, 6):
        _loop_update(ref, ref_buf, opt, params, 16, 3, 24, k)
    model = build_model(name, spec, cfg, seed=2)
    trainer = Trainer(
        model, make_buffer(spec, data, seed=9), batch_size=16, held_out_batch_size=24
    )
    for _ in range(5):
        logs = trainer.update()
    assert trainer.step == 5 and {"loss", "grad_norm"} <= set(logs)
    for (key, p), q in zip(ref.state_dict().items(), model.state_dict().values()):
        assert torch.equal(p, q), key
    assert logs["grad_norm"] > cfg["grad_clip_norm"]  # the clip did act


def test_same_seed_same_batches_and_digest(chem_data) -> None:
    spec, data = chem_data

    def digest(seed: int, buffer_seed: int = 1) -> str:
        model = build_model("mlp", spec, TINY["mlp"], seed=0)
        t = Trainer(model, make_buffer(spec, data, seed=buffer_seed), batch_size=8, seed=seed,
                    track_batches=True)  # fmt: skip
        t.train(3)
        return t.batch_digest

    assert digest(7) == digest(7)
    assert digest(7) != digest(8)
    with pytest.raises(RuntimeError, match="track_batches"):
        _ = Trainer(build_model("mlp", spec, TINY["mlp"]), make_buffer(spec, data)).batch_digest


def test_train_schedule_checkpoints_and_resume(chem_data, tmp_path) -> None:
    spec, data = chem_data

    def fresh(seed: int = 3) -> Trainer:
        model = build_model("fcdl", spec, TINY["fcdl"], seed=0)
        return Trainer(model, make_buffer(spec, data, seed=1), batch_size=8, seed=seed)

    evals, saved = [], []
    t = fresh()
    hist = t.train(
        7,
        eval_every=3,
        eval_fn=lambda tr: evals.append(tr.step) or {"acc": 0.5, "note": "x"},
        checkpoint_every=3,
        checkpoint_fn=lambda tr: saved.append(tr.step),
    )
    assert evals == [3, 6, 7] and saved == [3, 6, 7]
    assert [h["step"] for h in hist] == [3, 6, 7] and hist[0]["acc"] == 0.5
    assert t.history == hist and t.timing["train_s"] > 0

    straight = fresh()
    straight.train(6)
    part = fresh()
    part.train(4, checkpoint_dir=tmp_path / "ck")
    resumed = Trainer.load(tmp_path / "ck", batch_size=8)
    assert resumed.step == 4 and resumed.buffer.num_episodes == 12
    resumed.train(2)
    for p, q in zip(straight.model.state_dict().values(), resumed.model.state_dict().values()):
        assert torch.equal(p, q)
    with pytest.raises(ValueError, match="not both"):
        part.train(1, checkpoint_dir=tmp_path, checkpoint_fn=lambda tr: None)


def test_trainer_refuses_bad_input(chem_data) -> None:
    spec, data = chem_data
    model = build_model("mlp", spec, TINY["mlp"])
    buffer = make_buffer(spec, data)
    with pytest.raises(ValueError, match="batch_size"):
        Trainer(model, buffer, batch_size=0)
    with pytest.raises(ValueError, match="seed or rng"):
        Trainer(model, buffer, seed=1, rng=np.random.default_rng(1))
    other = FactoredSpec(state=(categorical("x", 3),), action=(categorical("a", 2),), env="toy")
    with pytest.raises(ValueError, match="specs differ"):
        Trainer(build_model("mlp", other, TINY["mlp"]), buffer)
    with pytest.raises(ValueError, match="updates"):
        Trainer(model, buffer).train(-1)


# ------------------------------------------------------------------------------ toy env
class Dial(gym.Env):
    """Toy factored env (test only): two dials with 4 positions; action 0/1 turns dial 0/1
    up, 2/3 turns it down, 4 waits. The goal is a random position of both dials."""

    spec_factored = FactoredSpec(
        state=(categorical("dial0", 4), categorical("dial1", 4)),
        action=(categorical("turn", 5),),
        env="dial",
    )

    def __init__(self, steps: int = 6) -> None:
        self.steps = steps
        self.observation_space = gym.spaces.Dict(
            {
                "state": gym.spaces.Box(0, 1, (8,), np.float32),
                "goal": gym.spaces.MultiDiscrete([4, 4]),
            }
        )
        self.action_space = gym.spaces.Discrete(5)

    def _obs(self) -> dict:
        return {"state": np.eye(4, dtype=np.float32)[self.pos].reshape(-1), "goal": self.goal}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = self.np_random.integers(0, 4, 2)
        self.goal = self.np_random.integers(0, 4, 2)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        a = int(action)
        if a < 4:
            self.pos[a % 2] = np.clip(self.pos[a % 2] + (1 if a < 2 else -1), 0, 3)
        self.t += 1
        success = bool((self.pos == self.goal).all())
        return self._obs(), float(success), False, self.t >= self.steps, {"success": success}


def dial_reward(states: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    pos = states.reshape(*states.shape[:-1], 2, 4).argmax(-1)
    return -(pos - goal[:, None]).abs().sum(-1).float()


def test_toy_env_trainer_and_cem_end_to_end() -> None:
    buffer = random_buffer(Dial(), 60, seed=0)
    assert buffer.spec == Dial.spec_factored
    model = build_model("mlp", Dial.spec_factored, {"hidden_dims": [64, 64], "lr": 3e-3}, seed=0)
    trainer = Trainer(model, buffer, batch_size=64, seed=0)
    first = trainer.update()["loss"]
    trainer.train(150)
    assert trainer.last_logs["loss"] < 0.5 * first
    acc = metrics.id_metrics(model, buffer, 128, 3, "eval", np.random.default_rng(0))["accuracy"]
    assert acc > 0.95
    planner = CEMPlanner(
        Dial.spec_factored, model_rollout(model), dial_reward,
        CEMConfig(horizon=3, num_candidates=64, num_elites=8, num_iters=3), seed=0,
    )  # fmt: skip
    env, solved = Dial(), 0
    for episode in range(6):
        obs, _ = env.reset(seed=100 + episode)
        done = False
        while not done:
            s, g = torch.as_tensor(obs["state"][None]), torch.as_tensor(obs["goal"][None])
            act = int(planner.plan(s, g, deterministic=True).indices[0, 0])
            obs, _, term, trunc, info = env.step(act)
            done = term or trunc
        solved += info["success"]  # 6 steps always suffice (at most 3 + 3 turns)
    assert solved >= 5
