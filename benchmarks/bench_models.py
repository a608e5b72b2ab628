#!/usr/bin/env python3
"""Speed of the dynamics models on Chemical, written to benchmarks/results/models.json.

Per model: one training update (``train_step``: loss of a 256 x 3-step batch, backward,
clip, Adam step), one batched prediction of 640 sample-steps, and one eval roll-out of
640 candidates x H = 3 in the CEM layout (10 start states, 64 candidates each). Times are
milliseconds per call: the minimum and the median over repetitions (the minimum is the
least disturbed by other jobs on a shared machine), plus process CPU time per call.

    nice -n 10 .venv/bin/python benchmarks/bench_models.py --threads 1,2
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
for _pkg in ("fcdl_sim", "fcdl_model"):
    sys.path.insert(0, str(ROOT / "ros_ws" / "src" / _pkg))

import torch  # noqa: E402
import torch.nn.functional as Fn  # noqa: E402
from fcdl_model import MODEL_NAMES, SequenceBatch, build_model  # noqa: E402
from fcdl_sim.chemical import chemical_spec  # noqa: E402

ANCHORS = {"fcdl": {"update_ms": 350.0, "predict_ms": 78.0}}  # authors' code, this machine
TARGETS = {"fcdl": {"update_ms": 120.0, "predict_ms": 8.0}}


def _time(fn, reps: int, warmup: int) -> dict[str, float]:  # noqa: ANN001
    for _ in range(warmup):
        fn()
    walls, cpus = [], []
    for _ in range(reps):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        walls.append((time.perf_counter() - w0) * 1000)
        cpus.append((time.process_time() - c0) * 1000)
    return {
        "min_ms": round(min(walls), 2),
        "median_ms": round(statistics.median(walls), 2),
        "cpu_ms": round(statistics.median(cpus), 2),
    }


def _one_hot(idx: torch.Tensor, n: int) -> torch.Tensor:
    return Fn.one_hot(idx, n).float().reshape(*idx.shape[:-1], -1)


def random_batch(gen: torch.Generator, B: int, H: int) -> SequenceBatch:
    """``B`` random clean Chemical sequences of ``H`` steps (one-hot states and actions)."""
    return SequenceBatch(
        _one_hot(torch.randint(0, 5, (B, 10), generator=gen), 5),
        Fn.one_hot(torch.randint(0, 50, (B, H), generator=gen), 50).float(),
        _one_hot(torch.randint(0, 5, (B, H, 10), generator=gen), 5),
    )


def update_gflop(model, batch: SequenceBatch, opt: torch.optim.Optimizer) -> float:  # noqa: ANN001
    """Matmul-class GFLOP of one ``train_step`` (forward, backward, optimizer), counted by
    ``torch.utils.flop_counter.FlopCounterMode``: a floor on the update's time at a given
    GFLOP/s (elementwise work and overhead come on top)."""
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:
        model.train_step(batch, opt)
    return round(counter.get_total_flops() / 1e9, 3)


def bench_model(name: str, reps: int, seed: int = 0) -> dict:
    """Timings of one model (random clean Chemical inputs)."""
    spec = chemical_spec()
    gen = torch.Generator().manual_seed(seed)
    model = build_model(name, spec, seed=seed)
    model.rollout_memo = None  # the same inputs every repeat: time the computation itself
    B, H = 256, 3
    batch = random_batch(gen, B, H)
    opt = model.make_optimizer()
    slow = name == "gnn"
    update = _time(lambda: model.train_step(batch, opt), reps=2 if slow else reps, warmup=1)
    s = _one_hot(torch.randint(0, 5, (640, 10), generator=gen), 5)
    a = Fn.one_hot(torch.randint(0, 50, (640,), generator=gen), 50).float()
    predict = _time(lambda: model.predict(s, a), reps=3 if slow else 3 * reps, warmup=2)
    starts = _one_hot(torch.randint(0, 5, (10, 10), generator=gen), 5).repeat_interleave(64, 0)
    acts = Fn.one_hot(torch.randint(0, 50, (640, 3), generator=gen), 50).float()
    rollout = _time(lambda: model.rollout(starts, acts), reps=3 if slow else 3 * reps, warmup=1)
    out = {
        "parameters": sum(p.numel() for p in model.parameters()),
        "update_gflop": update_gflop(model, batch, opt),
        "update": update,
        "predict_640": predict,
        "rollout_640x3": rollout,
    }
    if name == "gnn":  # before: the per-(sample, pair) edge network at roll-out steps 2-3
        model._grad_table_ok = False
        out["update_direct_steps_2_3"] = _time(lambda: model.train_step(batch, opt), 2, 1)
        model._grad_table_ok = True
    return out


LABELS = {
    "fcdl": "FCDL", "ncd": "NCD", "oracle": "Oracle", "mlp": "MLP", "modular": "Modular",
    "cdl": "CDL (own networks)", "nps": "NPS", "grader": "GRADER (GRU)", "gnn": "GNN",
}  # fmt: skip


def markdown_table(results: dict) -> str:
    """The docs' table of a results file: per model update / predict / roll-out (min wall ms,
    1 / 2 threads), the update's GFLOP and GFLOP/s at one thread, and its ratio to FCDL's."""

    def ms(v: float) -> str:
        return f"{v:,.0f}" if v >= 100 else f"{v:.3g}"

    one, two = results["by_threads"]["1"], results["by_threads"].get("2", {})
    base = one["fcdl"]["update"]["min_ms"] if "fcdl" in one else None
    rows = [
        "| model | update, 1 / 2 threads | predict 640, 1 / 2 threads | rollout 640 × 3, 1 / 2 "
        "threads | update GFLOP (GFLOP/s, 1 thread) | update ÷ FCDL's, 1 thread |",
        "|---|---|---|---|---|---|",
    ]
    for name, r in one.items():
        cells = []
        for key in ("update", "predict_640", "rollout_640x3"):
            t1 = r[key]["min_ms"]
            t2 = two.get(name, {}).get(key, {}).get("min_ms")
            cells.append(ms(t1) + ("" if t2 is None else f" / {ms(t2)}"))
        gf = r.get("update_gflop")
        rate = "—" if gf is None else f"{gf:.1f} ({gf / r['update']['min_ms'] * 1000:.0f})"
        ratio = "—" if base is None else f"{r['update']['min_ms'] / base:.1f}"
        rows.append(f"| {LABELS.get(name, name)} | " + " | ".join([*cells, rate, ratio]) + " |")
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--table", metavar="RESULTS", help="print the docs' markdown table of a results file"
    )
    ap.add_argument("--threads", default="1,2", help="comma-separated torch thread counts")
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--models", default=",".join(MODEL_NAMES))
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "models.json"))
    ap.add_argument(
        "--malloc",
        choices=("keep", "default"),
        default="keep",
        help="keep: fcdl_model.runtime.keep_freed_memory() as every entry point does; "
        "default: glibc's defaults (fresh pages for large tensors)",
    )
    args = ap.parse_args()
    if args.table:
        print(markdown_table(json.loads(Path(args.table).read_text())))
        return
    if args.malloc == "keep":
        from fcdl_model.runtime import keep_freed_memory

        keep_freed_memory()
    from reference import reference

    ref_before = reference()
    by_threads: dict[str, dict] = {}
    loads = {}
    for threads in [int(t) for t in args.threads.split(",")]:
        torch.set_num_threads(threads)
        loads[str(threads)] = {"before": [round(x, 2) for x in os.getloadavg()]}
        results = {}
        for name in args.models.split(","):
            results[name] = bench_model(name, args.reps)
            r = results[name]
            u, p, ro = r["update"], r["predict_640"], r["rollout_640x3"]
            print(
                f"threads {threads} {name:8s} update {u['min_ms']:8.1f} ms  predict "
                f"{p['min_ms']:7.2f} ms  rollout {ro['min_ms']:7.2f} ms (min wall); cpu "
                f"{u['cpu_ms']:.1f} / {p['cpu_ms']:.2f} / {ro['cpu_ms']:.2f}; update "
                f"{r['update_gflop']:.1f} GFLOP",
                flush=True,
            )
        loads[str(threads)]["after"] = [round(x, 2) for x in os.getloadavg()]
        by_threads[str(threads)] = results
    out = {
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "torch": torch.__version__,
        "threads": [int(t) for t in by_threads],
        "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "loadavg": loads,
        "malloc": args.malloc,
        "note": "shared 2-core machine: other jobs ran during the measurement (see loadavg); "
        "min wall is the least disturbed repetition",
        "workload": {
            "update": "train_step on 256 sequences x 3 steps (loss+backward+clip+Adam)",
            "update_gflop": "matmul-class GFLOP of one update (torch FlopCounterMode)",
            "predict_640": "predict() on 640 clean one-hot (state, action) rows, eval mode",
            "rollout_640x3": "rollout() of 640 candidates (10 start states x 64), H = 3",
        },
        "anchors_authors_code": ANCHORS,
        "targets": TARGETS,
        "by_threads": by_threads,
        "reference_before": ref_before,
        "reference_after": reference(),
    }
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
