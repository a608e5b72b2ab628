"""MBRL loop: a tiny end-to-end run writes every output; --resume continues it exactly;
config errors name the offending key."""

from __future__ import annotations

import csv
import importlib.util
import json
from pathlib import Path

import pytest
import torch
from fcdl_planner.config import ConfigError, load_config
from fcdl_planner.mbrl import EVAL_COLUMNS, TRAIN_COLUMNS, eval_columns, main, train

torch.set_num_threads(1)

TINY = [
    "model.name=mlp",
    "model.config={hidden_dims: [32, 32]}",
    "model.batch_size=32",
    "env.num_envs=2",
    "env.num_test_envs=2",
    "env.test_tasks=[test1, test3]",
    "train.init_steps=50",
    "train.test_freq=50",
    "train.checkpoint_freq=50",
    "train.eval_batch_size=32",
    "train.ood_batch_size=64",
    "train.progress=false",
    "cem.num_candidates=16",
    "cem.num_elites=8",
    "cem.num_iters=2",
    "torch_threads=1",
]


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(f)]


def test_tiny_run_writes_outputs_and_resume_is_exact(tmp_path: Path) -> None:
    full = tmp_path / "full"
    cfg = load_config(None, [*TINY, "train.total_steps=150"])
    summary = train(cfg, full)
    assert summary["step"] == 150 and summary["updates"] == 100 and summary["episodes"] == 6
    for name in ("config.yaml", "metrics.jsonl", "train.csv", "eval.csv", "done.json"):
        assert (full / name).is_file(), name
    ptr = json.loads((full / "checkpoint.json").read_text())
    assert ptr["step"] == 150
    for name in ("replay.npz", "loop_state.pt", "loop_state.json"):
        assert (full / ptr["dir"] / name).is_file(), name
    if importlib.util.find_spec("fcdl_model.checkpoint") is not None:
        from fcdl_model.checkpoint import load_checkpoint

        model, extra = load_checkpoint(full / ptr["dir"] / "model.pt")
        assert extra["step"] == 150
        assert model.name == "mlp"
    assert (full / "plots" / "learning_curves.png").stat().st_size > 0
    train_rows = _rows(full / "train.csv")
    eval_rows = _rows(full / "eval.csv")
    assert [r["step"] for r in train_rows] == [str(25 * k) for k in range(1, 7)]
    assert [r["step"] for r in eval_rows] == ["50", "100", "150"]
    with open(full / "eval.csv") as f:
        assert next(csv.reader(f)) == EVAL_COLUMNS
    with open(full / "train.csv") as f:
        assert next(csv.reader(f)) == TRAIN_COLUMNS
    # model metrics only after the warm-up; downstream returns always
    assert eval_rows[0]["id/accuracy"] == "" and eval_rows[1]["id/accuracy"] != ""
    assert float(eval_rows[2]["ood/test1/accuracy"]) >= 0.0
    assert all(float(r["test1/return"]) > 0 for r in eval_rows)
    assert "ood/test2/accuracy" in eval_rows[0]  # column exists even if the task is skipped
    recs = [json.loads(x) for x in (full / "metrics.jsonl").read_text().splitlines()]
    assert {r["kind"] for r in recs} == {"episode", "eval", "timing"}

    # stop at 75 loop steps (an episode boundary), then resume to 150: identical numbers
    part = tmp_path / "part"
    train(load_config(None, [*TINY, "train.total_steps=75"]), part)
    assert json.loads((part / "checkpoint.json").read_text())["step"] == 75
    with pytest.raises(FileExistsError):
        train(load_config(None, [*TINY, "train.total_steps=150"]), part)
    resumed = train(load_config(None, [*TINY, "train.total_steps=150"]), part, resume=True)
    assert resumed["step"] == 150 and resumed["updates"] == 100
    assert _rows(part / "train.csv") == train_rows
    part_eval = [r for r in _rows(part / "eval.csv") if r["step"] != "75"]
    assert part_eval == eval_rows


def test_cli_resume_of_finished_run_is_a_no_op(tmp_path: Path, capsys) -> None:
    d = tmp_path / "cli"
    args = ["--run-dir", str(d), "--steps", "30", *sum((["--set", x] for x in TINY), [])]
    args += ["--set", "train.init_steps=25", "--set", "train.test_freq=1000"]
    assert main(args) == 0
    assert (d / "done.json").exists()
    assert main([*args, "--resume"]) == 0
    assert "already finished" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("train.totl_steps=5", "train.totl_steps"),
        ("cem.horizon=abc", "cem.horizon"),
        ("cem.num_elites=100", "cem.num_elites"),
        ("model.name=transformer", "model.name"),
        ("env.rule=full_tree", "env.rule"),
        ("env.name=maze", "env.name"),
        ("env.backend=bullet", "env.backend"),
        ("env.test_tasks=[test]", "env.test_tasks"),  # a Magnetic task on Chemical
        ("train.init_steps=20000", "train.init_steps"),
        ("model.config=3", "model.config"),
        ("replay=5", "replay"),
        ("nonsense", "nonsense"),
    ],
)
def test_config_errors_name_the_key(override: str, key: str) -> None:
    with pytest.raises(ConfigError) as exc:
        load_config(None, [override])
    assert str(exc.value).startswith(key)


def test_yaml_file_and_cli_errors(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("train:\n  test_freq: 0\n")
    with pytest.raises(ConfigError, match=r"^train\.test_freq"):
        load_config(bad)
    bad.write_text("env:\n  ruel: full_fork\n")
    with pytest.raises(ConfigError, match=r"^env\.ruel"):
        load_config(bad)
    assert main(["--config", str(bad)]) == 2
    assert "env.ruel" in capsys.readouterr().err
    default = Path(__file__).resolve().parents[2] / "ros_ws/src/fcdl_planner/config"
    cfg = load_config(default / "mbrl_chemical.yaml")
    assert cfg == load_config(None)  # the YAML file and the built-in defaults agree
    assert cfg["train"]["total_steps"] == 16100 and cfg["cem"]["num_candidates"] == 64
    assert load_config(None, ["model.name=ncd"], {"seed": 4})["seed"] == 4


# the Chemical TINY run with a small FCDL on Magnetic's raw-MuJoCo backend
MAGNETIC_TINY = [
    *(x for x in TINY if not x.startswith(("model.name", "model.config", "env.test_tasks"))),
    "env.name=magnetic",
    "env.backend=mujoco",
    "model.name=fcdl",
    "model.config={feature_dim: 16, head_dims: [16, 16], vq_encode_dims: [16], codebook_size: 4}",
]


def test_magnetic_preset_and_model_defaults() -> None:
    cfg = load_config(None, ["env.name=magnetic", "model.name=ncd"])
    assert cfg["cem"]["horizon"] == 1 and cfg["cem"]["action_noise"] == 1e-4
    assert cfg["env"]["test_tasks"] == ["test"] and cfg["train"]["total_steps"] == 5000
    assert cfg["model"]["config"] == {
        "normalize": True,
        "head_dims": [128, 128, 128, 128],  # Table 6: 5 hidden layers on Magnetic
        "learn_upper": True,
        "learn_action": True,
        "reg_coef": 1.0,  # NCD's λ chosen by scripts/select_lambda.py (FCDL: 0.1)
    }
    mlp = load_config(None, ["env.name=magnetic", "model.name=mlp"])["model"]["config"]
    assert mlp["hidden_dims"] == [512, 512, 512, 512]
    cdl = load_config(None, ["env.name=magnetic", "model.name=cdl"])["model"]["config"]
    assert cdl["cmi_tau"] == 0.99
    # explicit keys win over the preset and the model defaults
    cfg = load_config(
        None, ["env.name=magnetic", "cem.horizon=2", "model.config={normalize: false}"]
    )
    assert cfg["cem"]["horizon"] == 2 and cfg["model"]["config"]["normalize"] is False
    default = Path(__file__).resolve().parents[2] / "ros_ws/src/fcdl_planner/config"
    assert load_config(default / "mbrl_magnetic.yaml") == load_config(None, ["env.name=magnetic"])
    assert load_config(None)["model"]["config"] == {}  # Chemical: no model defaults


@pytest.mark.parametrize("name", ["ncd", "oracle", "cdl", "mlp", "modular", "nps", "gnn"])
def test_every_magnetic_column_runs_in_the_loop(name: str, tmp_path: Path) -> None:
    """Table 1's Magnetic columns (all but GRADER, categorical only): each model, small,
    through warm-up, updates and one evaluation on Magnetic's raw-MuJoCo backend."""
    from test_models_toydata import SMALL

    small = json.dumps({k: v for k, v in SMALL[name].items() if k != "lr"})
    cfg = [x for x in MAGNETIC_TINY if not x.startswith(("model.name", "model.config"))]
    cfg += [f"model.name={name}", f"model.config={small}", "train.total_steps=75"]
    summary = train(load_config(None, cfg), tmp_path)
    assert summary["step"] == 75 and summary["updates"] == 25
    rows = _rows(tmp_path / "eval.csv")
    assert [r["step"] for r in rows] == ["50", "75"]
    assert 0.0 <= float(rows[-1]["test/return"]) <= 25.0


def test_magnetic_loop_runs_and_resumes_exactly(tmp_path: Path) -> None:
    """The loop on Magnetic (raw-MuJoCo backend): continuous actions within bounds, the
    Magnetic eval columns, the normalisation fitted once and restored on resume."""
    full = tmp_path / "full"
    summary = train(load_config(None, [*MAGNETIC_TINY, "train.total_steps=100"]), full)
    assert summary["step"] == 100 and summary["updates"] == 50
    with open(full / "eval.csv") as f:
        assert next(csv.reader(f)) == eval_columns("magnetic")
    rows = _rows(full / "eval.csv")
    assert [r["step"] for r in rows] == ["50", "100"]
    assert rows[0]["shd/magnetic"] == "" and float(rows[1]["shd/non_magnetic"]) >= 0
    assert 0.0 <= float(rows[1]["test/return"]) <= 25.0
    ptr = json.loads((full / "checkpoint.json").read_text())
    from fcdl_model.checkpoint import load_checkpoint
    from fcdl_model.replay import EpisodeReplayBuffer

    model, _ = load_checkpoint(full / ptr["dir"] / "model.pt")
    assert model.normalizing and float(model._in_scale[2]) != 1.0  # ball x was scaled
    buf = EpisodeReplayBuffer.load(full / ptr["dir"] / "replay.npz")
    acts = buf.sample_transitions(200, False).action
    assert float(acts.abs().max()) <= 1.0 and float(acts.std()) > 0.1
    part = tmp_path / "part"
    train(load_config(None, [*MAGNETIC_TINY, "train.total_steps=75"]), part)
    train(load_config(None, [*MAGNETIC_TINY, "train.total_steps=100"]), part, resume=True)
    assert [r for r in _rows(part / "eval.csv") if r["step"] != "75"] == rows
    assert _rows(part / "train.csv") == _rows(full / "train.csv")


def test_cdl_gets_held_out_batches_in_the_loop_and_resumes_exactly(tmp_path: Path) -> None:
    """CDL's CMI graph changes during a loop run (a held-out batch every cmi_every updates)
    and a resumed run ends with the same graph estimates."""
    from fcdl_model.checkpoint import load_checkpoint

    cdl = [
        *TINY,
        "model.name=cdl",
        "model.config={feature_dims: [16, 16], generative_dims: [16, 16], cmi_every: 5}",
    ]

    def final_cmi(run: Path) -> torch.Tensor:
        ptr = json.loads((run / "checkpoint.json").read_text())
        return load_checkpoint(run / ptr["dir"] / "model.pt")[0].cmi

    full = tmp_path / "full"
    train(load_config(None, [*cdl, "train.total_steps=100"]), full)
    cmi = final_cmi(full)
    assert not torch.allclose(cmi, torch.full_like(cmi, 1e-3))  # 10 CMI updates happened
    part = tmp_path / "part"
    train(load_config(None, [*cdl, "train.total_steps=75"]), part)
    train(load_config(None, [*cdl, "train.total_steps=100"]), part, resume=True)
    assert torch.equal(final_cmi(part), cmi)


def test_grader_discovers_in_the_loop_and_resumes_exactly(tmp_path: Path) -> None:
    """GRADER runs its discovery as episodes arrive; a resumed run ends with the same graph."""
    from fcdl_model.checkpoint import load_checkpoint

    grader = [
        *TINY,
        "model.name=grader",
        "model.config={embed_dim: 16, hidden_dim: 16, discover_every: 2}",
    ]

    def final_model(run: Path):  # noqa: ANN202
        ptr = json.loads((run / "checkpoint.json").read_text())
        return load_checkpoint(run / ptr["dir"] / "model.pt")[0]

    full = tmp_path / "full"
    train(load_config(None, [*grader, "train.total_steps=100"]), full)
    model = final_model(full)
    assert int(model.discoveries) == 4  # 8 episodes of 2 envs, one discovery per 2 episodes
    # every evaluation records the discovered graph against the true global graph
    evals = [json.loads(x) for x in (full / "metrics.jsonl").read_text().splitlines()]
    g = [e["model"]["global_graph"] for e in evals if e["kind"] == "eval" and e["model"]][-1]
    edges = torch.tensor([[c == "1" for c in row] for row in g["edges"]])
    assert torch.equal(edges, model.edges)
    assert g["shd"] == g["missing"] + g["extra"]
    part = tmp_path / "part"
    train(load_config(None, [*grader, "train.total_steps=75"]), part)
    train(load_config(None, [*grader, "train.total_steps=100"]), part, resume=True)
    assert torch.equal(final_model(part).edges, model.edges)


# tiny sizes of every model the tests above don't run in the loop
LOOP_MODELS = {
    "fcdl": "{feature_dim: 16, head_dims: [16, 16], vq_encode_dims: [16], code_dim: 4, "
    "codebook_size: 4, vq_decode_dims: [8]}",
    "ncd": "{feature_dim: 16, head_dims: [16, 16], aux_dims: [16]}",
    "oracle": "{feature_dim: 16, head_dims: [16, 16]}",
    "modular": "{hidden_dims: [16, 16]}",
    "nps": "{num_rules: 3, rule_embed_dim: 8, selector_dim: 8, feature_dims: [16], "
    "rule_dims: [16, 16]}",
    "gnn": "{node_dim: 16, edge_dim: 16, edge_dims: [16, 16], node_dims: [16, 16]}",
}


@pytest.mark.parametrize("name", sorted(LOOP_MODELS))
def test_every_model_learns_in_the_loop(name: str, tmp_path: Path) -> None:
    """Each model trains in the MBRL loop (CEM acting on it, one update per loop step), its
    evaluations carry finite model metrics, its weights move away from the initial ones, and
    no random number comes from torch's global stream (every draw has its own generator)."""
    from fcdl_model import build_model
    from fcdl_model.checkpoint import load_checkpoint

    cfg = load_config(
        None, [*TINY, f"model.name={name}", f"model.config={LOOP_MODELS[name]}",
               "train.total_steps=100"],
    )  # fmt: skip
    global_rng = torch.random.get_rng_state()
    summary = train(cfg, tmp_path / name)
    assert torch.equal(torch.random.get_rng_state(), global_rng)
    assert summary["updates"] == 50
    rows = _rows(tmp_path / name / "eval.csv")
    acc = float(rows[-1]["id/accuracy"])
    assert 0.0 <= acc <= 1.0 and float(rows[-1]["ood/test1/accuracy"]) >= 0.0
    assert all(float(r["test1/return"]) > 0 for r in rows)
    ptr = json.loads((tmp_path / name / "checkpoint.json").read_text())
    trained, _ = load_checkpoint(tmp_path / name / ptr["dir"] / "model.pt")
    fresh = build_model(name, trained.spec, cfg["model"]["config"], seed=cfg["seed"])
    moved = [
        not torch.equal(p, q)
        for p, q in zip(trained.state_dict().values(), fresh.state_dict().values())
        if p.is_floating_point()
    ]
    assert moved and sum(moved) >= len(moved) // 2
    evals = [json.loads(x) for x in (tmp_path / name / "metrics.jsonl").read_text().splitlines()]
    found = [e["model"].get("global_graph") for e in evals if e["kind"] == "eval" and e["model"]]
    if name == "oracle":  # one graph for every sample: the true global graph
        assert found and all(g["shd"] == 0 and g["missing"] == g["extra"] == 0 for g in found)
    else:  # local graphs (FCDL, NCD) or none (MLP, Modular, NPS, GNN)
        assert found and all(g is None for g in found)


OVERLAP_MODELS = {
    **LOOP_MODELS,
    "cdl": "{feature_dims: [16, 16], generative_dims: [16, 16], cmi_every: 5}",
    "grader": "{embed_dim: 16, hidden_dim: 16, discover_every: 2}",
}


@pytest.mark.parametrize("name", ["cdl", "grader", "ncd"])
def test_overlapped_loop_equals_the_sequential_one(name: str, tmp_path: Path) -> None:
    """``train.overlap`` (update in a second thread beside the plan, the planner on a synced
    copy) gives every number of the sequential loop, also for models whose state changes
    outside the optimizer (CDL's CMI graph from held-out batches, GRADER's discovery)."""
    base = [*TINY, f"model.name={name}", f"model.config={OVERLAP_MODELS[name]}",
            "train.total_steps=100"]  # fmt: skip
    train(load_config(None, base), tmp_path / "seq")
    train(load_config(None, [*base, "train.overlap=true"]), tmp_path / "ovl")
    for f in ("train.csv", "eval.csv"):
        assert _rows(tmp_path / "ovl" / f) == _rows(tmp_path / "seq" / f), f
