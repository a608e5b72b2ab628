"""How long model_node's callback needs for the largest legal /rollout request.

``python benchmarks/bench_request_limit.py [--rows 192,1024,4096,16384,65536] [--repeats 3]``
(sourced env) writes ``benchmarks/results/request_limit.json``: for each request size (rows =
batch_size x horizon, horizon 64 except below 64 rows, random distinct start states, random
one-hot actions) the time of ``serve.parse_rollout`` + ``serve.rollout`` with the default-size
FCDL (untrained; the compute does not depend on the weights, the memo is off so every row is
computed) on one torch thread: what one request costs model_node's single executor thread,
to size ``max_request_rows`` well under cem_node's 2 s ``service_timeout``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for pkg in ("fcdl_sim", "fcdl_model", "fcdl_planner"):
    sys.path.insert(0, str(ROOT / "ros_ws" / "src" / pkg))


def main() -> None:
    """Run the measurement and write the JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", default="192,1024,4096,16384,65536")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/request_limit.json"))
    args = ap.parse_args()

    import torch
    from fcdl_model import build_model
    from fcdl_model.ros import serve
    from fcdl_sim.chemical import chemical_spec

    torch.set_num_threads(1)
    spec = chemical_spec()
    model = build_model("fcdl", spec, seed=0)
    model.eval()
    model.rollout_memo = None
    rng = np.random.default_rng(0)
    results = []
    for rows in (int(r) for r in args.rows.split(",")):
        H = 64 if rows >= 64 else rows
        B = rows // H
        idx = rng.integers(0, 5, size=(B, spec.num_state))
        states = spec.one_hot_state(idx).ravel()
        acts = np.eye(spec.action_width, dtype=np.float32)[rng.integers(0, 50, size=(B, H))]
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            s, a = serve.parse_rollout(spec, B, H, states, acts.ravel(), max_rows=1 << 20)
            serve.rollout(model, s, a)
            times.append(time.perf_counter() - t0)
        results.append({"rows": B * H, "batch_size": B, "horizon": H,
                        "seconds": times, "median_s": float(np.median(times))})  # fmt: skip
        print(f"{B * H:6d} rows (B={B}, H={H}): median {np.median(times):.3f} s", flush=True)
    out = {
        "command": " ".join(sys.argv),
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "load_avg_before": os.getloadavg()[0],
        },  # fmt: skip
        "model": "fcdl default size, untrained, memo off, 1 torch thread",
        "default_max_request_rows": serve.MAX_ROWS,
        "results": results,
    }
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
