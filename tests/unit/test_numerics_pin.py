"""The loop's numbers are pinned: a short FCDL run must give exactly the committed records.

The study's tables compare runs made on one commit; a float-level change anywhere on the hot
path (a reordered sum, another kernel) moves a seed's rewards by points after thousands of loop
steps. This test makes such a change visible: it reruns a short loop and compares every
evaluation and training-episode number with ``data/numerics_pin.json`` *exactly*. A change
that is meant to alter the numerics regenerates the file (``python
tests/unit/test_numerics_pin.py --write``) and says so in its commit and in docs/results.md
(study runs from before it are then of another numerics version).

Exact float results depend on the CPU kernels (torch version, CPU capability, CPU model); on
another platform the test checks that two runs of the same seed are identical instead.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import torch

GOLDEN = Path(__file__).with_name("data") / "numerics_pin.json"
CONFIG = [
    "model.name=fcdl",
    "model.config={feature_dim: 32, head_dims: [32, 32], vq_encode_dims: [32, 16], "
    "vq_decode_dims: [16], code_dim: 8, codebook_size: 8}",
    "model.batch_size=64",
    "env.num_envs=4",
    "env.num_test_envs=4",
    "train.init_steps=25",
    "train.total_steps=100",
    "train.test_freq=50",
    "train.checkpoint_freq=50",
    "train.eval_batch_size=64",
    "train.ood_batch_size=128",
    "train.progress=false",
    "cem.num_candidates=32",
    "cem.num_elites=16",
    "cem.num_iters=3",
    "torch_threads=1",
]


def platform_key() -> dict[str, str]:
    from fcdl_planner.records import machine_info

    m = machine_info()
    return {"torch": torch.__version__, "cpu_capability": m["cpu_capability"], "cpu": m["cpu"]}


def run_numbers(run_dir: Path, extra: tuple[str, ...] = ()) -> dict[str, Any]:
    """Every number of a short run that a table could use (wall times excluded)."""
    from fcdl_planner.config import load_config
    from fcdl_planner.mbrl import RunFiles, train

    train(load_config(None, [*CONFIG, *extra]), run_dir)
    files = RunFiles(run_dir)
    evals = []
    for rec in files.read("eval"):
        model = dict(rec.get("model") or {})
        model.pop("true_graphs", None)
        evals.append({"step": rec["step"], "downstream": rec["downstream"], "model": model})
    episodes = [
        {k: e[k] for k in ("step", "return_mean", "success", "explored_frac", "logs")}
        for e in files.read("episode")
    ]
    return {"evals": evals, "episodes": episodes}


def test_short_run_reproduces_the_pinned_numbers(tmp_path: Path) -> None:
    golden = json.loads(GOLDEN.read_text())
    numbers = run_numbers(tmp_path / "a")
    if golden["platform"] == platform_key():
        assert numbers == golden["numbers"], (
            "the loop's numbers changed: if intended, regenerate with "
            "`python tests/unit/test_numerics_pin.py --write` and note it in docs/results.md"
        )
    else:  # other kernels: exact equality with the pin is not expected; determinism is
        assert numbers == run_numbers(tmp_path / "b")
    assert len(numbers["evals"]) == 2 and len(numbers["episodes"]) == 4


def test_overlapped_plan_and_update_give_the_same_numbers(tmp_path: Path) -> None:
    """``train.overlap``: the update runs in a second thread beside the plan, on another copy
    of the model; every number equals the sequential loop's."""
    golden = json.loads(GOLDEN.read_text())
    overlapped = run_numbers(tmp_path / "overlap", ("train.overlap=true",))
    if golden["platform"] == platform_key():
        assert overlapped == golden["numbers"]
    else:
        assert overlapped == run_numbers(tmp_path / "sequential")


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python tests/unit/test_numerics_pin.py --write")
    import tempfile

    root = Path(__file__).resolve().parents[2]
    for pkg in ("fcdl_sim", "fcdl_model", "fcdl_planner"):
        sys.path.insert(0, str(root / "ros_ws" / "src" / pkg))
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        data = {"platform": platform_key(), "numbers": run_numbers(Path(tmp) / "run")}
    GOLDEN.parent.mkdir(exist_ok=True)
    GOLDEN.write_text(json.dumps(data, indent=1) + "\n")
    print(f"wrote {GOLDEN}")
