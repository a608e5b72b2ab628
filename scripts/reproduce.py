#!/usr/bin/env python3
"""Methods x rules x seeds at a chosen budget, then the paper's Tables 1-3 from the records.

Every run is resumable (an interrupted run continues from its last checkpoint when the same
command is run again) and finished runs are skipped. A finished run's compact record goes to
``--records`` (default ``results/``, committed); the tables and learning curves are built from
the records alone (:mod:`fcdl_planner.report`)::

    nice -n 10 .venv/bin/python scripts/reproduce.py --methods fcdl,ncd --rules full_fork \
        --seeds 1-3 --jobs 2 --root runs/study
    .venv/bin/python scripts/reproduce.py --tables-only --out docs/results.md

Method labels: a model name (``fcdl``, ``ncd``, ``oracle``, ``cdl``, ``mlp``, ...) with optional
suffixes ``_k<K>`` (codebook size K, Table 3), ``_free`` (the whole graph learned, no
causal-order prior), ``_kmeans`` and ``_revive`` (FCDL's codebook extras). Tables: Table 1
(Train n = 0 and test n = 2/4/6 reward), Table 2 (ID and OOD n = 2/4/6 accuracy), per rule,
for the last evaluation and the mean of the last three, and FCDL's difference to every other
method with Welch 95 % intervals; Magnetic: Table 1's columns.
The paper's numbers (ICLR-2024 text) stand beside ours.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
for pkg in ("fcdl_sim", "fcdl_model", "fcdl_planner"):
    path = str(ROOT / "ros_ws" / "src" / pkg)
    if path not in sys.path:
        sys.path.insert(0, path)

from fcdl_planner import report  # noqa: E402
from fcdl_planner.config import ConfigError, load_config  # noqa: E402
from fcdl_planner.records import load_records  # noqa: E402
from fcdl_planner.sweep import execute as run_sweep  # noqa: E402
from fcdl_planner.sweep import parse_seeds  # noqa: E402

# Method-label suffixes: a variant of a method under its own row (and record folder).
#   _k<K>  FCDL/NCD with codebook_size K (Table 3);
#   _free  FCDL/NCD learning the whole graph, without the fixed causal-order prior (the upper
#          triangle and the action column learned, as CDL and GRADER do): the fairness ablation.
#   _kmeans  FCDL with k-means initialisation of the codebook on the first training batch;
#   _revive  FCDL re-seeding codes whose usage falls below 1 % (dead-code revival).
VARIANTS = {
    "free": {"learn_upper": True, "learn_action": True},
    "kmeans": {"kmeans_init": True},
    "revive": {"revive_threshold": 0.01},
}


def parse_method(label: str) -> tuple[str, dict[str, Any]]:
    """``fcdl`` -> ("fcdl", {}); ``fcdl_k4`` -> ("fcdl", {"codebook_size": 4});
    ``ncd_free`` -> ("ncd", {"learn_upper": True, "learn_action": True})."""
    name, *suffixes = label.split("_")
    mcfg: dict[str, Any] = {}
    for suf in suffixes:
        if suf in VARIANTS:
            mcfg.update(VARIANTS[suf])
        elif suf.startswith("k") and suf[1:].isdigit():
            mcfg["codebook_size"] = int(suf[1:])
        else:
            raise ConfigError(
                f"method {label!r}: unknown suffix {suf!r} (known: _k<K>, "
                + ", ".join(f"_{v}" for v in VARIANTS)
                + ")"
            )
    return name, mcfg


def run_dir(root: Path, rule: str, method: str, seed: int, steps: int) -> Path:
    return root / rule / method / f"s{seed}_steps{steps}"


def execute(jobs: list[tuple[str, dict[str, Any], Path, str]], workers: int, niceness: int,
            records: Path | None, backend: str = "local", address: str | None = None,
            retries: int = 3, deadline: float | None = None) -> int:  # fmt: skip
    """Run ``(label, cfg, out, method)`` jobs on ``backend`` (``fcdl_planner.sweep``): local
    (in this process, or ``workers`` fresh processes) or Ray; returns the number that failed.
    ``deadline`` (unix time): jobs that would not finish by then are not started."""
    outcomes = run_sweep(
        jobs, backend, workers, niceness, records, address, retries, deadline=deadline
    )
    failed = [o.label for o in outcomes if o.status == "failed"]
    if failed:
        print(f"[reproduce] failed (errors above): {', '.join(failed)}", file=sys.stderr)
    return len(failed)


def parse_deadline(text: str) -> float:
    """``--deadline``: unix seconds, or an ISO 8601 time (``2026-12-21T19:15``, without a zone
    the machine's local time) -> unix seconds."""
    try:
        return float(text)
    except ValueError:
        pass
    try:
        return dt.datetime.fromisoformat(text).timestamp()
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is neither unix seconds nor an ISO 8601 time (e.g. 2026-12-21T19:15)"
        ) from None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--methods", default="fcdl,ncd,oracle,mlp", help="comma-separated")
    p.add_argument("--rules", default="full_fork,full_chain", help="comma-separated")
    p.add_argument("--seeds", default="1,2,3", help="comma-separated or a-b")
    p.add_argument("--steps", type=int, default=16100, help="loop steps per run (budget)")
    p.add_argument("--init-steps", type=int, default=None, help="train.init_steps")
    p.add_argument("--root", default="runs/repro", help="directory of the run directories")
    p.add_argument("--config", "-c", default=None, help="base YAML config")
    p.add_argument("--set", "-s", dest="overrides", action="append", default=[])
    p.add_argument(
        "--out",
        default=None,
        help="markdown file for the tables (its study section, between the study markers, is "
        "replaced; e.g. docs/results.md)",
    )
    p.add_argument(
        "--curves",
        default=None,
        help="learning-curve figure built from the records (default with --out: "
        "<out dir>/results/study_curves.png; none without --out)",
    )
    p.add_argument(
        "--tables-only", action="store_true", help="do not run, only tabulate the records"
    )
    p.add_argument(
        "--jobs", type=int, default=1,
        help="runs side by side (fresh processes; with --backend ray and no --address, the "
        "CPUs of the local Ray)",
    )  # fmt: skip
    p.add_argument(
        "--backend", choices=("local", "ray"), default="local",
        help="local: this machine's processes; ray: one Ray task per run (docs/training.md)",
    )  # fmt: skip
    p.add_argument(
        "--address", default=None,
        help="with --backend ray: join this Ray cluster (e.g. 10.0.0.1:6379 or auto); "
        "default: start a local Ray for the sweep",
    )  # fmt: skip
    p.add_argument(
        "--retries", type=int, default=3,
        help="with --backend ray: retries of a run whose worker process or node died",
    )  # fmt: skip
    p.add_argument("--nice", type=int, default=10, help="niceness of the runs (0: none)")
    p.add_argument(
        "--records",
        default="results",
        help="folder of the compact run records (written as runs finish, read by the tables)",
    )
    p.add_argument(
        "--deadline", type=parse_deadline, default=None,
        help="do not start a run that would not finish by this time (unix seconds or ISO "
        "8601): its expected wall time from the committed records of its method (a variant "
        "without records: its base method's), scaled by the host's speed now against theirs "
        "where they read it (records with readings first: its rule's, else the other Chemical "
        "rule's); 3 h for a method without records; so that no run is cut off when a "
        "session ends",
    )  # fmt: skip
    args = p.parse_args(argv)
    if args.address and args.backend != "ray":
        p.error("--address needs --backend ray")
    if args.retries < 0:
        p.error("--retries: must be >= 0")
    methods = [m for m in args.methods.split(",") if m]
    rules = [r for r in args.rules.split(",") if r]
    seeds = parse_seeds(args.seeds)
    root = Path(args.root)
    records = Path(args.records)
    jobs: list[tuple[str, dict[str, Any], Path, str]] = []
    for rule in rules:  # seed-major: with several jobs, every method's seed 1 comes first
        for seed in seeds:
            for method in methods:
                out = run_dir(root, rule, method, seed, args.steps)
                if args.tables_only:
                    continue
                try:
                    name, mcfg = parse_method(method)
                except ConfigError as exc:
                    print(f"config error: {exc}", file=sys.stderr)
                    return 2
                setting = ["env.name=magnetic"] if rule == "magnetic" else [f"env.rule={rule}"]
                extra = [f"model.name={name}", *setting, f"seed={seed}"]
                extra.append(f"train.total_steps={args.steps}")
                if args.init_steps is not None:
                    extra.append(f"train.init_steps={args.init_steps}")
                try:
                    cfg = load_config(args.config, [*extra, *args.overrides])
                except ConfigError as exc:
                    print(f"config error: {exc}", file=sys.stderr)
                    return 2
                # the variant's keys win over a --set model.config={...} (which replaces it)
                cfg["model"]["config"] = {**cfg["model"]["config"], **mcfg}
                jobs.append((f"{rule} {method} s{seed}", cfg, out, method))
    failed = 0
    if jobs:
        where = f"Ray at {args.address}" if args.address else f"{args.jobs} side by side"
        print(
            f"[reproduce] {len(jobs)} runs, backend {args.backend}, {where}, torch threads per "
            f"run {jobs[0][1]['torch_threads'] or 'default'}, nice {args.nice}; "
            f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}; logs: <run dir>/run.log",
            flush=True,
        )
        failed = execute(
            jobs, args.jobs, args.nice, records, args.backend, args.address, args.retries,
            args.deadline,
        )  # fmt: skip
    recs = load_records(records)
    section = report.study_markdown(recs, args.steps)
    print(section)
    name = report.section_name(args.steps)
    png = "study_curves.png" if args.steps == report.FULL_BUDGET else f"{name}_curves.png"
    curves = args.curves or (Path(args.out).parent / "results" / png if args.out else None)
    if curves:
        drawn = report.plot_learning_curves(recs, args.steps, Path(curves))
        print(f"[reproduce] learning curves: {drawn or 'none (no run at this budget)'}")
    if args.out:
        out = Path(args.out)
        doc = out.read_text() if out.exists() else ""
        begin, end = report.markers(name)
        if begin in doc:
            out.write_text(report.replace_section(doc, section, name))
        else:  # a new section at the end of the document
            out.write_text(f"{doc.rstrip()}\n\n{begin}\n{section}{end}\n".lstrip())
        print(f"[reproduce] tables written to {out}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
