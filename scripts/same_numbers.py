#!/usr/bin/env python3
"""Do two checkouts compute the same loop numbers? A short run per model in each, compared
exactly (every evaluation and training-episode record; wall and CPU times excluded).

The study runs every cell on one commit's numerics (docs/results.md, "One numerics version");
``tests/unit/test_numerics_pin.py`` pins FCDL's. Before a study moves to a later commit, this
checks every model of the study, not only FCDL::

    git worktree add ../study 9b81e25
    .venv/bin/python scripts/same_numbers.py ../study --models fcdl,ncd,mlp,oracle

Prints one line per model (``same`` or the first record whose shared values differ, with
the differing fields; fields only one checkout records, such as a newly added metric, are
listed but are no difference) and exits 1 if any model differs. Each checkout runs its own
``scripts/train.py`` (one torch thread, seed 1, the pin's small sizes and budget: 25 warm-up
and 75 CEM + update loop steps, 2 evaluations).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
COMMON = [
    "model.batch_size=64", "env.num_envs=4", "env.num_test_envs=4", "train.init_steps=25",
    "train.test_freq=50", "train.checkpoint_freq=50", "train.eval_batch_size=64",
    "train.ood_batch_size=128", "train.progress=false", "cem.num_candidates=32",
    "cem.num_elites=16", "cem.num_iters=3", "torch_threads=1",
]  # fmt: skip
SIZES = {
    "fcdl": "{feature_dim: 32, head_dims: [32, 32], vq_encode_dims: [32, 16], "
    "vq_decode_dims: [16], code_dim: 8, codebook_size: 8}",
    "ncd": "{feature_dim: 32, head_dims: [32, 32], aux_dims: [32]}",
    "oracle": "{feature_dim: 32, head_dims: [32, 32]}",
    "mlp": "{hidden_dims: [64, 64]}",
    "modular": "{hidden_dims: [32, 32]}",
    "cdl": "{feature_dims: [32, 32], generative_dims: [32, 32]}",
}


def _numbers(rec: Any) -> Any:
    """A record without its timings (recursively)."""
    if isinstance(rec, dict):
        return {
            k: _numbers(v)
            for k, v in rec.items()
            if not (k.endswith("_s") or "wall" in k or "cpu" in k or k == "true_graphs")
        }
    if isinstance(rec, list):
        return [_numbers(v) for v in rec]
    return rec


def run_numbers(checkout: Path, model: str, out: Path) -> list[dict[str, Any]]:
    """The eval and episode records of the short run of ``model`` in ``checkout``."""
    sets = [*COMMON, f"model.config={SIZES[model]}"] if model in SIZES else COMMON
    argv = [sys.executable, str(checkout / "scripts" / "train.py"), "--model", model,
            "--seed", "1", "--steps", "100", "--run-dir", str(out)]  # fmt: skip
    for s in sets:
        argv += ["--set", s]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": ""}
    subprocess.run(argv, cwd=checkout, env=env, check=True, capture_output=True, text=True)
    recs = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines() if x]
    return [_numbers(r) for r in recs if r.get("kind") in ("eval", "episode")]


def _paths(a: Any, b: Any, at: str = "") -> tuple[list[str], list[str]]:
    """``(paths whose values differ, paths present on one side only)`` of two records."""
    if isinstance(a, dict) and isinstance(b, dict):
        differ: list[str] = []
        one_side = [f"{at}{k}" for k in sorted(set(a) ^ set(b))]
        for k in sorted(set(a) & set(b)):
            d, o = _paths(a[k], b[k], f"{at}{k}.")
            differ += d
            one_side += o
        return differ, one_side
    return ([] if a == b else [at.rstrip(".") or "(value)"]), []


def first_difference(a: list, b: list) -> tuple[str | None, set[str]]:
    """The first record whose shared values differ (``None``: all equal), and the keys
    only one checkout's records have (a new field is not a change of the numbers)."""
    if len(a) != len(b):
        return f"{len(a)} vs {len(b)} records", set()
    one_side: set[str] = set()
    for ra, rb in zip(a, b):
        differ, only = _paths(ra, rb)
        one_side.update(only)
        if differ:
            return (
                f"{ra.get('kind')} record at step {ra.get('step')}: {', '.join(differ[:5])}",
                one_side,
            )
    return None, one_side


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("other", type=Path, help="the other checkout (e.g. a git worktree)")
    p.add_argument("--models", default="fcdl,ncd,mlp,oracle")
    args = p.parse_args(argv)
    other = args.other.resolve()
    differ = 0
    with tempfile.TemporaryDirectory() as tmp:
        for model in args.models.split(","):
            a = run_numbers(ROOT, model, Path(tmp) / f"this_{model}")
            b = run_numbers(other, model, Path(tmp) / f"other_{model}")
            diff, one_side = first_difference(a, b)
            differ += diff is not None
            extra = (
                f"; fields in one checkout only: {', '.join(sorted(one_side))}" if one_side else ""
            )
            verdict = "same" if diff is None else "differs: " + diff
            print(f"{model}: {verdict} ({len(a)} records{extra})")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
