"""scripts/study.sh: every queued run is started exactly once across the workers, in queue
order per worker, runs side by side, and a run another worker holds is skipped, not waited
for (a fake interpreter stands in for scripts/reproduce.py, skipping finished runs as it
does: a worker reaching a run another one just finished finds it done)."""

from __future__ import annotations

import fcntl
import os
import subprocess
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _fake_python(tmp: Path) -> Path:
    fake = tmp / "fake_python"
    fake.write_text(textwrap.dedent("""\
        #!/usr/bin/env bash
        if [ "$1" = scripts/select_lambda.py ]; then  # --check-default --models M --records D
          echo "check $4" >> "$FAKE_LOG"
          exit "${FAKE_LAMBDA_RC:-3}"
        fi
        # scripts/reproduce.py --jobs 1 --nice N --steps S --rules R --methods M --seeds K ...
        done="$FAKE_LOG.$9.${11}.${13}.done"
        [ -e "$done" ] && exit 0  # like reproduce.py: a finished run is skipped
        echo "start $(date +%s.%N) $9 ${11} ${13} $7" >> "$FAKE_LOG"
        sleep 1
        touch "$done"
        echo "end $(date +%s.%N) $9 ${11} ${13}" >> "$FAKE_LOG"
        """))  # fmt: skip
    fake.chmod(0o755)
    return fake


def test_every_run_once_two_side_by_side(tmp_path: Path) -> None:
    log = tmp_path / "runs.log"
    queue = "\n100 full_fork fcdl,ncd 1-2\n50 magnetic mlp 3\n"
    env = {
        **os.environ,
        "STUDY_PYTHON": str(_fake_python(tmp_path)),
        "STUDY_QUEUE": queue,
        "STUDY_JOBS": "2",
        "FAKE_LOG": str(log),
    }
    dest = tmp_path / "dest"
    dest.mkdir()
    subprocess.run(["bash", str(ROOT / "scripts/study.sh"), str(dest)], env=env, check=True,
                   timeout=60)  # fmt: skip
    lines = [ln.split() for ln in log.read_text().splitlines()]
    starts = [(float(t), (r, m, s)) for kind, t, r, m, s, *_ in lines if kind == "start"]
    runs = [run for _, run in sorted(starts)]
    expected = {("full_fork", "fcdl", "1"), ("full_fork", "ncd", "1"), ("full_fork", "fcdl", "2"),
                ("full_fork", "ncd", "2"), ("magnetic", "mlp", "3")}  # fmt: skip
    assert sorted(runs) == sorted(expected)  # each once
    assert runs[:2] and set(runs[:2]) == {("full_fork", "fcdl", "1"), ("full_fork", "ncd", "1")}
    assert runs[-1] == ("magnetic", "mlp", "3")  # queue order
    steps = {tuple(x[2:5]): x[5] for x in lines if x[0] == "start"}
    assert steps[("magnetic", "mlp", "3")] == "50" and steps[("full_fork", "fcdl", "1")] == "100"
    ends = sorted(float(t) for kind, t, *_ in lines if kind == "end")
    assert sorted(t for t, _ in starts)[1] < ends[0]  # two side by side
    assert (dest / "runs/study/.locks").is_dir()


def test_magnetic_fcdl_and_ncd_wait_for_the_lambda_choice(tmp_path: Path) -> None:
    """Magnetic FCDL/NCD runs start only when the λ sweep's records choose the default
    (``select_lambda.py --check-default``); until then they are skipped with a message and
    the other runs go on."""
    dest = tmp_path / "dest"
    dest.mkdir()
    for rc, started in (("3", {"mlp"}), ("0", {"mlp", "fcdl", "ncd_free"})):
        log = tmp_path / f"runs{rc}.log"
        env = {**os.environ, "STUDY_PYTHON": str(_fake_python(tmp_path)), "STUDY_JOBS": "1",
               "STUDY_QUEUE": "\n50 magnetic fcdl,mlp,ncd_free 1\n", "FAKE_LOG": str(log),
               "FAKE_LAMBDA_RC": rc}  # fmt: skip
        res = subprocess.run(["bash", str(ROOT / "scripts/study.sh"), str(dest)], env=env,
                             check=True, timeout=60, capture_output=True, text=True)  # fmt: skip
        lines = [ln.split() for ln in log.read_text().splitlines()]
        assert {x[3] for x in lines if x[0] == "start"} == started
        assert sorted(x[1] for x in lines if x[0] == "check") == ["fcdl", "ncd"]
        skipped = "skipped: its λ is not chosen yet" in res.stderr
        assert skipped == (rc == "3")


def test_status_names_each_runs_state_and_starts_nothing(tmp_path: Path) -> None:
    """``study.sh --status``: done (done.json), running (its lock held), started (a loop step
    logged, no lock), queued; the counts; and no run started."""
    dest = tmp_path / "dest"
    runs = dest / "runs/study/full_fork"
    (runs / "fcdl/s1_steps100").mkdir(parents=True)
    (runs / "fcdl/s1_steps100/done.json").write_text("{}")
    for method, step in (("ncd", 75), ("fcdl", 50)):
        seed = 1 if method == "ncd" else 2
        d = runs / f"{method}/s{seed}_steps100"
        d.mkdir(parents=True)
        (d / "train.csv").write_text(f"step,episode\n25,1\n{step},2\n")
    locks = dest / "runs/study/.locks"
    locks.mkdir(parents=True)
    log = tmp_path / "runs.log"
    env = {**os.environ, "STUDY_PYTHON": str(_fake_python(tmp_path)), "FAKE_LOG": str(log),
           "STUDY_QUEUE": "\n100 full_fork fcdl,ncd 1-3\n"}  # fmt: skip
    with open(locks / "full_fork.ncd.s1.100.lock", "w") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)  # another worker runs ncd seed 1
        out = subprocess.run(["bash", str(ROOT / "scripts/study.sh"), "--status", str(dest)],
                             env=env, check=True, capture_output=True, text=True,
                             timeout=60).stdout.splitlines()  # fmt: skip
    # "rule  method  seed K  STEPS steps  state"
    state = {(x[0], x[3], x[1]): ln.split(" steps ", 1)[1].strip()
             for ln in out[:-1] if (x := ln.split())}  # fmt: skip
    assert state == {
        ("full_fork", "1", "fcdl"): "done",
        ("full_fork", "1", "ncd"): "running (loop step 75)",
        ("full_fork", "2", "fcdl"): "started (loop step 50)",
        ("full_fork", "2", "ncd"): "queued",
        ("full_fork", "3", "fcdl"): "queued",
        ("full_fork", "3", "ncd"): "queued",
    }
    assert out[-1] == "1 done, 1 running, 1 started, 3 queued"
    assert not log.exists()  # nothing ran
