"""Run records: provenance segments, the compact record of a finished run, its location;
and the loop-config rules that decide a record's numbers (one lr source, seed streams)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from fcdl_planner.config import ConfigError, load_config
from fcdl_planner.mbrl import _env_seeds, train
from fcdl_planner.records import (
    build_record,
    end_segment,
    export_record,
    load_records,
    record_path,
    start_segment,
)

torch.set_num_threads(1)

TINY = [
    "model.name=fcdl",
    "model.config={feature_dim: 16, head_dims: [16, 16], vq_encode_dims: [16, 8], "
    "vq_decode_dims: [8], code_dim: 4, codebook_size: 4}",
    "model.batch_size=16",
    "env.num_envs=2",
    "env.num_test_envs=2",
    "env.test_tasks=[test1]",
    "train.init_steps=25",
    "train.test_freq=25",
    "train.checkpoint_freq=25",
    "train.eval_batch_size=16",
    "train.ood_batch_size=32",
    "train.progress=false",
    "cem.num_candidates=8",
    "cem.num_elites=4",
    "cem.num_iters=1",
]


def test_moved_optimizer_keys_fail_naming_their_new_place() -> None:
    with pytest.raises(ConfigError, match=r"model\.lr: .*model\.config\.lr"):
        load_config(None, ["model.lr=1e-3"])
    with pytest.raises(ConfigError, match=r"model\.grad_clip: .*model\.config\.grad_clip_norm"):
        load_config(None, ["model.grad_clip=5"])
    cfg = load_config(None, ["model.config={lr: 3e-4}"])
    assert cfg["model"]["config"]["lr"] == 3e-4
    assert cfg["torch_threads"] == 1  # the deterministic default


def test_model_config_lr_reaches_the_loop_optimizer(tmp_path: Path) -> None:
    cfg = load_config(None, [*TINY, "train.total_steps=50"])
    cfg["model"]["config"]["lr"] = 0.5
    train(cfg, tmp_path / "run")
    st = torch.load(
        tmp_path
        / "run"
        / json.loads((tmp_path / "run" / "checkpoint.json").read_text())["dir"]
        / "loop_state.pt",
        weights_only=True,
    )
    assert st["optimizer"]["param_groups"][0]["lr"] == 0.5


def test_training_episodes_never_reuse_the_test_seeds() -> None:
    test = set(_env_seeds(1, 10, 10000))
    assert test == {1 + 10000 * k for k in range(10)}
    for episode in range(0, 7000, 7):
        assert not test & set(_env_seeds(1, 10, 10000, episode))
    assert _env_seeds(1, 2, 10000, 0) != _env_seeds(1, 2, 10000, 1)


def test_record_of_a_finished_run(tmp_path: Path) -> None:
    run = tmp_path / "run"
    with pytest.raises(FileNotFoundError):
        build_record(run)
    # stopped at 50 loop steps, resumed to 75: two provenance segments
    train(load_config(None, [*TINY, "train.total_steps=50"]), run)
    train(load_config(None, [*TINY, "train.total_steps=75"]), run, resume=True)
    path = export_record(run, tmp_path / "results", method="fcdl_tiny")
    assert path == record_path(tmp_path / "results", "chemical", "full_fork", "fcdl_tiny", 1)
    assert path == tmp_path / "results/chemical/full_fork/fcdl_tiny/seed1/record.json"
    rec = json.loads(path.read_text())
    assert rec["method"] == "fcdl_tiny" and rec["seed"] == 1 and rec["total_steps"] == 75
    assert rec["finished_step"] == 75 and rec["updates"] == 50
    assert [e["step"] for e in rec["evals"]] == [25, 50, 75]
    assert rec["evals"][-1]["model"]["ood"]["test1"]["accuracy"] >= 0
    assert [s["step_from"] for s in rec["provenance"]] == [0, 50]
    assert [s["step_to"] for s in rec["provenance"]] == [50, 75]
    assert not any(s.get("cut_off") for s in rec["provenance"])
    seg = rec["provenance"][-1]
    assert seg["versions"]["torch"].split("+")[0] == torch.__version__.split("+")[0]
    assert seg["machine"]["torch_threads"] == 1 and seg["machine"]["cores"] >= 1
    # the host's speed at both ends of every segment (the reference kernel, GFLOP/s)
    for s in rec["provenance"]:
        assert s["reference_gflops_1thread"] > 0 and s["reference_gflops_1thread_end"] > 0
    assert set(rec["timing"]["wall"]) == {"env", "plan", "update", "eval", "checkpoint"}
    assert len(rec["episodes"]["return_mean"]) == 3
    graphs = rec["code_graphs"]
    assert len(graphs) == 4 and len(graphs[0]) == 10 and set("".join(graphs[0])) <= {"0", "1"}
    assert len(graphs[0][0]) == 11
    assert path.stat().st_size < 64_000
    assert load_records(tmp_path / "results") == [rec]


def test_a_killed_segment_ends_at_the_checkpoint_resumed_from(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    start_segment(run, 0)  # a process killed at ~1,300 loop steps: no end_segment
    start_segment(run, 1000)  # resumed from the 1,000-step checkpoint
    start_segment(run, 2000)  # killed again, resumed from 2,000
    end_segment(run, 2500)
    segs = json.loads((run / "provenance.json").read_text())
    assert [(s["step_from"], s["step_to"], s.get("cut_off", False)) for s in segs] == [
        (0, 1000, True), (1000, 2000, True), (2000, 2500, False)
    ]  # fmt: skip
