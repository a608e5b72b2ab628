"""Sweep execution without Ray: run locks (stale, live, a retried task's own), the run log's
step lines, record-based skipping, deadline-based deferral, the local backend's records and its
error reports."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from fcdl_planner.config import load_config
from fcdl_planner.records import write_record
from fcdl_planner.sweep import (
    ATTEMPTS_FILE,
    LOCK_STALE_S,
    LOG_FILE,
    LineLog,
    covered,
    deferral,
    execute,
    expected_wall_s,
    record_covers,
    record_numbers,
    take_lock,
)

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[2]

TINY = [
    "model.name=mlp",
    "model.config={hidden_dims: [16, 16]}",
    "model.batch_size=16",
    "env.num_envs=2",
    "env.num_test_envs=2",
    "env.test_tasks=[test1]",
    "train.total_steps=50",
    "train.init_steps=25",
    "train.test_freq=50",
    "train.checkpoint_freq=25",
    "train.eval_batch_size=16",
    "train.ood_batch_size=32",
    "train.progress=false",
    "cem.num_candidates=8",
    "cem.num_elites=4",
    "cem.num_iters=1",
]


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_lock_blocks_while_its_holder_lives_and_is_taken_over_when_stale(tmp_path: Path) -> None:
    lock = take_lock(tmp_path)
    assert lock is not None and json.loads(lock.read_text())["pid"] == os.getpid()
    assert take_lock(tmp_path) is None  # held by this live process
    lock.write_text(str(_dead_pid()))  # the older plain-pid format, holder gone
    assert take_lock(tmp_path) is not None


def test_lock_on_another_host_is_kept_unless_it_is_this_tasks_earlier_attempt(
    tmp_path: Path,
) -> None:
    (tmp_path / ".lock").write_text(json.dumps({"host": "elsewhere", "pid": 1, "owner": "t1"}))
    assert take_lock(tmp_path) is None  # cannot see that host's processes: assume alive
    assert take_lock(tmp_path, owner="t2") is None  # another task's lock
    lock = take_lock(tmp_path, owner="t1")  # a retry of the task whose node died
    assert lock is not None and json.loads(lock.read_text())["owner"] == "t1"
    lock.write_text(json.dumps({"host": "elsewhere", "pid": 1, "owner": "t3"}))
    old = time.time() - LOCK_STALE_S - 1
    os.utime(lock, (old, old))  # its heartbeat stopped: the holder's node is gone
    assert take_lock(tmp_path, owner="t2") is not None


def test_line_log_turns_bar_refreshes_into_throttled_lines(tmp_path: Path) -> None:
    log = LineLog(tmp_path / "x.log", interval=3600.0)
    log.write("[threads] torch 1\n")
    for i in range(1, 6):
        log.write(f"\r\x1b[Arun: {i}/5 steps")  # a bar refresh with a cursor move
    log.write("\n")
    print("ran in 1 s", file=log)
    log.close()
    lines = [line.split(" ", 1)[1] for line in (tmp_path / "x.log").read_text().splitlines()]
    # the first refresh at once, then none within the interval, the latest before the next line
    assert lines == ["[threads] torch 1", "run: 1/5 steps", "run: 5/5 steps", "ran in 1 s"]


def test_record_covers_the_same_config_at_its_budget_only() -> None:
    cfg = load_config(None, TINY)
    rec = {"finished_step": 50, "config": {**cfg, "train": {**cfg["train"], "progress": True}}}
    assert record_covers(rec, cfg)  # execution keys do not count
    assert not record_covers({**rec, "finished_step": 25}, cfg)
    longer = load_config(None, [*TINY, "train.total_steps=75"])
    assert not record_covers(rec, longer)
    other = load_config(None, [*TINY, "cem.num_iters=2"])
    assert not record_covers(rec, other)


def test_a_record_from_before_a_key_existed_covers_the_key_at_its_default_only() -> None:
    cfg = load_config(None, TINY)
    older = {**cfg, "train": {k: v for k, v in cfg["train"].items() if k != "overlap"}}
    rec = {"finished_step": 50, "config": older}
    assert record_covers(rec, cfg)  # the record's run had no overlap: the default
    assert not record_covers(rec, load_config(None, [*TINY, "train.overlap=true"]))


def test_a_run_is_not_started_when_its_methods_records_say_it_ends_after_the_deadline(
    tmp_path: Path,
) -> None:
    cfg = load_config(None, TINY)  # mlp, full_fork, 50 loop steps
    job = ("mlp s1", cfg, tmp_path / "run", "mlp")
    records = tmp_path / "records"
    assert deferral(job, records, deadline=100.0, unknown_s=20.0, now=0.0) is None
    assert "no record" in deferral(job, records, deadline=10.0, unknown_s=20.0, now=0.0)
    # an earlier mlp run: 2 s per loop step -> 100 s for 50 steps, 110 s with the margin
    done = {"env": "chemical", "rule": "full_fork", "method": "mlp", "seed": 2}
    write_record({**done, "wall_s": 100.0, "finished_step": 50}, records)
    write_record({**done, "method": "fcdl", "wall_s": 1.0, "finished_step": 50}, records)
    assert "needs ~2 min" in deferral(job, records, deadline=100.0, unknown_s=0.0, now=0.0)
    assert deferral(job, records, deadline=120.0, unknown_s=0.0, now=0.0) is None
    (tmp_path / "run").mkdir()  # started: 25 of 50 steps left -> 55 s
    (tmp_path / "run" / "checkpoint.json").write_text(json.dumps({"step": 25}))
    assert deferral(job, records, deadline=60.0, unknown_s=0.0, now=0.0) is None
    # the sweep does not start it
    out = execute([job], "local", records=records, deadline=time.time() + 30.0)
    assert out[0].status == "skipped" and "not started" in out[0].message
    assert not (tmp_path / "run" / "config.yaml").exists()


def test_deferral_scales_records_by_host_speed_and_lets_a_variant_use_its_base(
    tmp_path: Path,
) -> None:
    cfg = load_config(None, TINY)  # 50 loop steps
    records = tmp_path / "records"
    done = {"env": "chemical", "rule": "full_fork", "method": "fcdl", "seed": 1}
    # 2 s per loop step on a host that read 40 and 60 GFLOP/s (mean 50) over its segment
    seg = {"reference_gflops_1thread": 40.0, "reference_gflops_1thread_end": 60.0}
    write_record({**done, "wall_s": 100.0, "finished_step": 50, "provenance": [seg]}, records)
    job = ("fcdl s2", cfg, tmp_path / "run", "fcdl")
    assert expected_wall_s(job, records) == pytest.approx(100.0)  # no reading now: as recorded
    assert expected_wall_s(job, records, host_gflops=100.0) == pytest.approx(50.0)
    assert expected_wall_s(job, records, host_gflops=25.0) == pytest.approx(200.0)
    # 110 s with the margin on a host as fast as the record's; 55 s on one twice as fast
    assert deferral(job, records, deadline=100.0, unknown_s=0.0, now=0.0, host_gflops=50.0)
    assert deferral(job, records, 100.0, 0.0, now=0.0, host_gflops=100.0) is None
    # a record without readings is taken as it is, and with a reading now only where no
    # record has one
    write_record({**done, "seed": 2, "wall_s": 100.0, "finished_step": 50}, records)
    assert expected_wall_s(job, records) == pytest.approx(100.0)
    assert expected_wall_s(job, records, host_gflops=100.0) == pytest.approx(50.0)  # seed 1's
    # fcdl_free has no record: its base method's pace; ncd_free none at all
    free = ("fcdl_free s1", cfg, tmp_path / "free", "fcdl_free")
    assert expected_wall_s(free, records) == pytest.approx(100.0)
    assert expected_wall_s(("ncd_free s1", cfg, tmp_path / "n", "ncd_free"), records) is None
    write_record({**done, "method": "fcdl_free", "wall_s": 10.0, "finished_step": 50}, records)
    assert expected_wall_s(free, records) == pytest.approx(10.0)  # its own, once it has one
    # full_chain's only record has no reading: with a reading now, full_fork's scaled records
    # (the same sizes per loop step) go first; without one, the rule's own record
    chain = load_config(None, [*TINY, "env.rule=full_chain"])
    cjob = ("fcdl chain", chain, tmp_path / "chain", "fcdl")
    write_record({**done, "rule": "full_chain", "wall_s": 400.0, "finished_step": 50}, records)
    assert expected_wall_s(cjob, records) == pytest.approx(400.0)
    assert expected_wall_s(cjob, records, host_gflops=100.0) == pytest.approx(50.0)


def test_local_sweep_files_records_skips_them_and_reports_a_bad_run_once(tmp_path: Path) -> None:
    cfg = load_config(None, TINY)
    bad = load_config(None, [*TINY, "model.config={no_such_key: 1}", "seed=2"])
    jobs = [("mlp s1", cfg, tmp_path / "s1", "mlp"), ("mlp s2", bad, tmp_path / "s2", "mlp")]
    said: list[str] = []
    out = execute(jobs, "local", records=tmp_path / "records", report=said.append)
    assert [o.status for o in out] == ["done", "failed"]
    assert "no_such_key" in out[1].message and sum("mlp s2" in s for s in said) == 1
    assert "no_such_key" in (tmp_path / "s2" / LOG_FILE).read_text()
    rec_path = tmp_path / "records" / "chemical" / "full_fork" / "mlp" / "seed1" / "record.json"
    assert out[0].record == rec_path and covered(jobs[0], tmp_path / "records") == rec_path
    log = (tmp_path / "s1" / LOG_FILE).read_text()
    assert "50/50" in log and "ran in" in log  # the loop step is in the run's log
    assert len((tmp_path / "s1" / ATTEMPTS_FILE).read_text().splitlines()) == 1
    first = json.loads(rec_path.read_text())
    # a second sweep skips the run by its record, even with its run directory gone
    (tmp_path / "s1" / "done.json").unlink()
    again = execute(jobs[:1], "local", records=tmp_path / "records", report=said.append)
    assert again[0].status == "skipped" and "record" in again[0].message
    assert record_numbers(json.loads(rec_path.read_text())) == record_numbers(first)


def test_bad_backend_and_retries_are_refused() -> None:
    with pytest.raises(ValueError, match="backend"):
        execute([], "slurm")
    with pytest.raises(ValueError, match="retries"):
        execute([], "ray", retries=-1)


def test_reproduce_refuses_address_without_ray_backend() -> None:
    res = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "reproduce.py"), "--address", "auto"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert res.returncode == 2 and "--address needs --backend ray" in res.stderr


def test_a_running_run_keeps_its_lock_fresh_and_drops_it_at_the_end(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import fcdl_planner.mbrl as mbrl
    import fcdl_planner.sweep as sweep

    monkeypatch.setattr(sweep, "HEARTBEAT_S", 0.05)
    fresh: list[bool] = []

    def fake_train(cfg: dict, out: Path, resume: bool) -> None:
        lock = out / ".lock"
        old = time.time() - 1000
        os.utime(lock, (old, old))
        time.sleep(0.5)
        fresh.append(lock.stat().st_mtime > old + 500)

    monkeypatch.setattr(mbrl, "train", fake_train)
    assert sweep.run_one({"train": {"total_steps": 1}}, tmp_path).startswith("ran")
    assert fresh == [True] and not (tmp_path / ".lock").exists()
