"""`scripts/reproduce.py --backend ray --address ...` on a real two-node Ray cluster on this
machine (a head and a worker node, `ray start` each, one CPU each): a 2 methods x 2 seeds
sweep runs across both nodes and files every record; with the worker node killed mid-sweep it
still finishes (a replacement node joins), the killed run resumed from its checkpoint, with
records equal to the clean sweep's; the local backend gives the same records; a run with a
bad model config fails once, with its error, and is not retried."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from fcdl_planner.records import load_records
from fcdl_planner.sweep import ATTEMPTS_FILE, LOG_FILE, record_numbers
from ray_cluster import LocalCluster, session_pids

ROOT = Path(__file__).resolve().parents[2]
STEPS = 50
TINY = [
    "model.config={feature_dim: 16, head_dims: [16, 16]}",
    "model.batch_size=16",
    "env.num_envs=2",
    "env.num_test_envs=2",
    "env.test_tasks=[test1]",
    "train.init_steps=25",
    "train.test_freq=50",
    "train.checkpoint_freq=25",  # a checkpoint at step 25: the killed run resumes from it
    "train.eval_batch_size=16",
    "train.ood_batch_size=32",
    "cem.num_candidates=8",
    "cem.num_elites=4",
    "cem.num_iters=1",
    "torch_threads=1",
]


def _cmd(root: Path, *extra: str, methods: str = "fcdl,ncd", seeds: str = "1-2") -> list[str]:
    sets = sum((["--set", s] for s in TINY), [])
    return [
        sys.executable, str(ROOT / "scripts" / "reproduce.py"), "--methods", methods,
        "--rules", "full_fork", "--seeds", seeds, "--steps", str(STEPS), "--nice", "0",
        "--root", str(root), "--records", str(root / "records"), *sets, *extra,
    ]  # fmt: skip


def _run(cmd: list[str], env: dict[str, str], timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)


def _attempts(root: Path) -> dict[str, list[dict]]:
    """Run directory name (method/seed) -> the attempts it logged."""
    out = {}
    for f in sorted(root.glob(f"full_fork/*/*/{ATTEMPTS_FILE}")):
        key = f"{f.parent.parent.name}/{f.parent.name}"
        out[key] = [json.loads(line) for line in f.read_text().splitlines()]
    return out


def _check_records(root: Path) -> list[dict]:
    recs = load_records(root / "records")
    assert [(r["method"], r["seed"]) for r in recs] == [
        ("fcdl", 1), ("fcdl", 2), ("ncd", 1), ("ncd", 2)
    ]  # fmt: skip
    for r in recs:
        assert r["finished_step"] == r["total_steps"] == STEPS
        assert r["updates"] == STEPS - 25
        assert [e["step"] for e in r["evals"]] == [STEPS]
        assert r["evals"][-1]["model"]["id"]["accuracy"] is not None
        assert len(r["episodes"]["step"]) == STEPS // 25
        assert r["provenance"] and r["provenance"][-1]["step_to"] == STEPS
    assert all(g is not None for g in [r["code_graphs"] for r in recs if r["method"] == "fcdl"])
    return recs


@pytest.fixture(scope="module")
def cluster():
    c = LocalCluster(num_cpus=1)
    try:
        yield c
    finally:
        c.close()


@pytest.fixture(scope="module")
def clean(cluster: LocalCluster, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The clean sweep on head + worker node (the worker node is ended afterwards)."""
    node = cluster.add_node(num_cpus=1)
    root = tmp_path_factory.mktemp("clean")
    cmd = _cmd(root, "--backend", "ray", "--address", cluster.address)
    res = _run([*cluster.prefix, *cmd], cluster.env)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert cluster.addresses() == {"127.0.0.1"}  # every node on loopback
    cluster.kill_node(node)
    return root


def test_sweep_runs_across_both_nodes_and_files_every_record(clean: Path) -> None:
    _check_records(clean)
    attempts = _attempts(clean)
    runs = [f"{m}/s{s}_steps{STEPS}" for m in ("fcdl", "ncd") for s in (1, 2)]
    assert sorted(attempts) == runs
    assert all(len(a) == 1 for a in attempts.values())  # no retries in a clean sweep
    nodes = {a[0]["node"] for a in attempts.values()}
    assert len(nodes) == 2 and None not in nodes  # both nodes ran runs
    log = (clean / "full_fork" / "ncd" / "s1_steps50" / LOG_FILE).read_text()
    assert f"{STEPS}/{STEPS}" in log  # the run's loop step, in its log


def test_local_backend_gives_identical_records(clean: Path, tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    res = _run(_cmd(tmp_path, "--backend", "local", "--jobs", "1"), env)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    local = _check_records(tmp_path)
    ray_recs = load_records(clean / "records")
    for a, b in zip(local, ray_recs):
        assert record_numbers(a) == record_numbers(b), (a["method"], a["seed"])
    # and a rerun is a no-op: every run is skipped by its record
    res = _run(_cmd(tmp_path, "--backend", "local"), env)
    assert res.returncode == 0 and res.stdout.count("skipped (record") == 4, res.stdout[-2000:]


def test_killed_worker_node_mid_sweep_still_finishes_with_equal_records(
    cluster: LocalCluster, clean: Path, tmp_path: Path
) -> None:
    node = cluster.add_node(num_cpus=1)
    proc = subprocess.Popen(
        [*cluster.prefix,
         *_cmd(tmp_path, "--backend", "ray", "--address", cluster.address, "--retries", "2")],
        env=cluster.env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    killed = None
    try:
        deadline = time.monotonic() + 150
        while killed is None and proc.poll() is None and time.monotonic() < deadline:
            on_node = set(session_pids(node))
            for key, tries in _attempts(tmp_path).items():
                run = tmp_path / "full_fork" / key
                if (
                    tries[-1]["pid"] in on_node
                    and (run / "checkpoint.json").exists()
                    and not (run / "done.json").exists()
                ):
                    cluster.kill_node(node)  # raylet, its agents and the run's worker
                    killed = key
                    break
            time.sleep(0.05)
        if killed is not None:
            cluster.add_node(num_cpus=1)  # a replacement node joins while the sweep goes on
        out, _ = proc.communicate(timeout=200)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert killed is not None, "no run was caught on the worker node after its checkpoint"
    assert proc.returncode == 0, out[-4000:]
    recs = _check_records(tmp_path)
    for a, b in zip(recs, load_records(clean / "records")):
        assert record_numbers(a) == record_numbers(b), (a["method"], a["seed"])
    tries = _attempts(tmp_path)[killed]
    assert len(tries) == 2 and tries[1]["node"] != tries[0]["node"]  # retried elsewhere
    rec = next(r for r in recs if f"{r['method']}/s{r['seed']}_steps{STEPS}" == killed)
    # the retry resumed from the step-25 checkpoint: a second provenance segment from there
    assert [s["step_from"] for s in rec["provenance"]] == [0, 25]


def test_a_run_that_fails_by_itself_is_reported_once_and_not_retried(
    cluster: LocalCluster, tmp_path: Path
) -> None:
    bad = ["--set", "model.config={feature_dim: 16, no_such_key: 1}"]
    res = _run(
        [*cluster.prefix, *_cmd(tmp_path, "--backend", "ray", "--address", cluster.address,
                                *bad, methods="ncd", seeds="1")],
        cluster.env,
    )  # fmt: skip
    assert res.returncode == 1, res.stdout[-2000:] + res.stderr[-2000:]
    text = res.stdout + res.stderr
    assert text.count("[full_fork ncd s1] failed:") == 1 and "no_such_key" in text, text[-3000:]
    assert len(_attempts(tmp_path)["ncd/s1_steps50"]) == 1  # not retried
    assert "no_such_key" in (tmp_path / "full_fork" / "ncd" / "s1_steps50" / LOG_FILE).read_text()
    assert not (tmp_path / "records").exists()
