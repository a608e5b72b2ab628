#!/usr/bin/env python3
"""GRADER's discovered graph against the true global graph, on random-policy Chemical data.

GRADER (``fcdl_model.models.grader``) learns its graph by chi-square tests every
``discover_every`` stored episodes, without the variables' order (issue 12). This script feeds
the model's own :meth:`~fcdl_model.models.grader.GRADERModel.observe_data` the episodes of a
uniformly random policy, 10 envs at a time as in the loop's warm-up, and records the graph at
a few episode counts against ``spec.global_graph``: edges, missing and extra ones, and the
most parents of any node (the number of GRU steps of every prediction, hence GRADER's cost).
The loop's data after its 1,000 warm-up steps (40 episodes) come from the CEM policy instead;
each study run's evaluations record the graph it actually used (``global_graph``:
docs/metrics.md).

    .venv/bin/python scripts/grader_discovery.py                # writes the record
    .venv/bin/python scripts/grader_discovery.py --tables-only --out docs/results.md

The record (``results/chemical/grader_discovery.json``, committed) holds every count, the
command, commit and machine; the table is rebuilt from it alone.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for pkg in ("fcdl_sim", "fcdl_model", "fcdl_planner"):
    path = str(ROOT / "ros_ws" / "src" / pkg)
    if path not in sys.path:
        sys.path.insert(0, path)

from fcdl_planner import report  # noqa: E402
from fcdl_planner.records import code_commit, machine_info, package_versions  # noqa: E402
from fcdl_planner.sweep import parse_seeds  # noqa: E402

SECTION = "grader-discovery"
RECORD = ROOT / "results" / "chemical" / "grader_discovery.json"
NUM_ENVS = 10  # the loop's training envs (one batched episode = 10 episodes)


def graph_counts(found: np.ndarray, true: np.ndarray) -> dict[str, int]:
    """Edges of ``found`` against ``true`` (bool ``[N, N+M]``, self edges included in both)."""
    n = found.shape[0]
    parents = found.sum(1) - found[np.arange(n), np.arange(n)]
    return {
        "edges": int(found.sum()),
        "missing": int((true & ~found).sum()),
        "extra": int((found & ~true).sum()),
        "max_parents": int(parents.max()),
    }


def discover(rule: str, seed: int, checkpoints: list[int]) -> list[dict[str, int]]:
    """The graph GRADER holds after each of ``checkpoints`` random-policy episodes."""
    import torch
    from fcdl_model.config import GRADERConfig
    from fcdl_model.data import collect_random_episodes
    from fcdl_model.models.grader import GRADERModel
    from fcdl_model.replay import EpisodeReplayBuffer
    from fcdl_sim.chemical.vec_env import ChemicalVecEnv

    torch.set_num_threads(1)
    env = ChemicalVecEnv(NUM_ENVS, rule=rule)
    spec = env.spec_factored
    true = np.array(spec.global_graph, dtype=bool)
    model = GRADERModel(spec, GRADERConfig(), seed=seed)
    buffer = EpisodeReplayBuffer(spec)
    rng = np.random.default_rng(seed)
    rows = []
    for target in checkpoints:
        while buffer.num_episodes < target:
            buffer.add_episodes(**collect_random_episodes(env, NUM_ENVS, rng))
            model.observe_data(buffer)
        found = model.graph().cpu().numpy()
        counts = graph_counts(found, true)
        seen = {"episodes": target, "transitions": int(buffer.num_transitions)}
        rows.append({**seen, "discoveries": int(model.discoveries), **counts})
    return rows


def true_edges(rule: str) -> int:
    from fcdl_sim.chemical.vec_env import ChemicalVecEnv

    return int(np.array(ChemicalVecEnv(1, rule=rule).spec_factored.global_graph).sum())


def build_record(rules: list[str], seeds: list[int], checkpoints: list[int], argv: list) -> dict:
    from fcdl_model.config import GRADERConfig

    cfg = GRADERConfig()
    t0 = time.time()
    runs = [{"rule": r, "seed": s, "graphs": discover(r, s, checkpoints)}
            for r in rules for s in seeds]  # fmt: skip
    return {
        "schema": 1,
        "command": "scripts/grader_discovery.py " + " ".join(argv),
        "discover_every": int(cfg.discover_every),
        "p_value": float(cfg.p_value),
        "policy": "uniform random actions, 10 envs",
        "true_edges": {r: true_edges(r) for r in rules},
        "runs": runs,
        "wall_s": time.time() - t0,
        "provenance": {
            "commit": code_commit(ROOT),
            "machine": machine_info(),
            "packages": package_versions(),
        },  # fmt: skip
    }


def markdown(rec: dict[str, Any]) -> str:
    """The docs section: per rule and episode count, the seed mean [min, max] of each count."""
    lines = [
        f"Command: `{rec['command'].strip()}`; discovery every {rec['discover_every']} stored "
        f"episodes, p < {rec['p_value']:g}; {rec['policy']}. Edges of the true global graph: "
        + ", ".join(f"{r} {n}" for r, n in rec["true_edges"].items())
        + " (of N × (N + M) = 10 × 11 = 110 entries).",
        "",
        "| rule | seeds | episodes (transitions) | edges | missing | extra "
        "| most parents of a node |",
        "|---|---|---|---|---|---|---|",
    ]
    rules = list(dict.fromkeys(r["rule"] for r in rec["runs"]))
    for rule in rules:
        runs = [r for r in rec["runs"] if r["rule"] == rule]
        seeds = ",".join(str(r["seed"]) for r in runs)
        for i, row in enumerate(runs[0]["graphs"]):
            cells = []
            for key in ("edges", "missing", "extra", "max_parents"):
                v = [r["graphs"][i][key] for r in runs]
                cells.append(f"{np.mean(v):.1f} [{min(v)}, {max(v)}]")
            lines.append(f"| {rule} | {seeds} | {row['episodes']} ({row['transitions']:,}) | "
                         + " | ".join(cells) + " |")  # fmt: skip
    commit = (rec["provenance"]["commit"].get("commit") or "?")[:7]
    m = rec["provenance"]["machine"]
    lines += ["", f"Cells: seed mean [min, max]; the paper reports no discovered-graph counts "
              f"for GRADER. Record: `{RECORD.relative_to(ROOT)}`, commit `{commit}`, "
              f"{m['cpu']} {m['cores']} cores, 1-min load {m['load_avg'][0]:.1f} at the end, "
              f"{rec['wall_s']:.0f} s."]  # fmt: skip
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rules", default="full_fork,full_chain")
    p.add_argument("--seeds", default="1-3")
    p.add_argument(
        "--episodes", default="10,40,160,640",
        help="episode counts at which the graph is recorded (40: the loop's warm-up)",
    )  # fmt: skip
    p.add_argument("--record", type=Path, default=RECORD)
    p.add_argument("--tables-only", action="store_true", help="only rebuild the table")
    p.add_argument("--out", type=Path, default=None, help="document with the section markers")
    args = p.parse_args(argv)
    if not args.tables_only:
        checkpoints = sorted(int(e) for e in args.episodes.split(","))
        if checkpoints[0] < 1:
            p.error("--episodes: counts must be >= 1")
        rules, seeds = args.rules.split(","), parse_seeds(args.seeds)
        args.record.parent.mkdir(parents=True, exist_ok=True)
        rec = build_record(rules, seeds, checkpoints, argv)
        args.record.write_text(json.dumps(rec, indent=1) + "\n")
        print(f"wrote {args.record}")
    section = markdown(json.loads(args.record.read_text()))
    if args.out is None:
        print(section, end="")
    else:
        args.out.write_text(report.replace_section(args.out.read_text(), section, SECTION))
        print(f"wrote the {SECTION} section of {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
