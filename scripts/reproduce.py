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
suffixes ``_k<K>`` (codebook size K, Table 3) and ``_free`` (the whole graph learned, no
causal-order prior). Tables: Table 1 (Train n = 0 and test n = 2/4/6 reward), Table 2 (ID and
OOD n = 2/4/6 accuracy), per rule, for the last evaluation and the mean of the last three, and
FCDL's difference to every other method with Welch 95 % intervals; Magnetic: Table 1's columns.
The paper's numbers (ICLR-2024 text) stand beside ours.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
for pkg in ("fcdl_sim", "fcdl_model", "fcdl_planner"):
    path = str(ROOT / "ros_ws" / "src" / pkg)
    if path not in sys.path:
        sys.path.insert(0, path)

from fcdl_planner import report  # noqa: E402
from fcdl_planner.config import ConfigError, load_config  # noqa: E402
from fcdl_planner.mbrl import train  # noqa: E402
from fcdl_planner.records import export_record, load_records  # noqa: E402

# Method-label suffixes: a variant of a method under its own row (and record folder).
#   _k<K>  FCDL/NCD with codebook_size K (Table 3);
#   _free  FCDL/NCD learning the whole graph, without the fixed causal-order prior (the upper
#          triangle and the action column learned, as CDL and GRADER do): the fairness ablation.
VARIANTS = {"free": {"learn_upper": True, "learn_action": True}}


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


def _lock(out: Path) -> Path | None:
    """Take ``out/.lock`` (holds the pid); None when another live process holds it."""
    out.mkdir(parents=True, exist_ok=True)
    lock = out / ".lock"
    if lock.exists():
        try:
            os.kill(int(lock.read_text().strip() or 0), 0)
            return None  # holder alive
        except (ProcessLookupError, ValueError):
            lock.unlink(missing_ok=True)  # stale
        except PermissionError:
            return None
    try:
        fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return None
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    return lock


def run_one(cfg: dict[str, Any], out: Path) -> str:
    """Run, resume or skip one configuration; returns what happened."""
    done = out / "done.json"
    if done.exists() and json.loads(done.read_text())["step"] >= cfg["train"]["total_steps"]:
        return "skipped (finished)"
    lock = _lock(out)
    if lock is None:
        return "skipped (another process is running it)"
    try:
        resume = (out / "checkpoint.json").exists()
        if done.exists():
            done.unlink()
        if (out / "config.yaml").exists() and not resume:
            # started but no checkpoint yet: restart from scratch
            for name in ("config.yaml", "metrics.jsonl", "train.csv", "eval.csv"):
                (out / name).unlink(missing_ok=True)
        t0 = time.time()
        train(cfg, out, resume=resume)
        return f"{'resumed' if resume else 'ran'} in {time.time() - t0:.0f} s"
    finally:
        lock.unlink(missing_ok=True)


def _job(cfg: dict[str, Any], out: Path, method: str, records: Path | None) -> str:
    """Run one configuration (:func:`run_one`), then export its record once it has finished."""
    msg = run_one(cfg, out)
    if records is not None and (out / "done.json").exists():
        msg += f"; record {export_record(out, records, method)}"
    return msg


def _nice(niceness: int) -> None:
    if niceness:
        os.nice(niceness)


def execute(jobs: list[tuple[str, dict[str, Any], Path, str]], workers: int, niceness: int,
            records: Path | None) -> None:  # fmt: skip
    """Run ``(label, cfg, out, method)`` jobs: in this process (``workers`` = 1) or in a pool
    of ``workers`` fresh processes (one per run, ``nice``-d by ``niceness``)."""
    if workers <= 1:
        _nice(niceness)
        for label, cfg, out, method in jobs:
            print(f"[{label}] {_job(cfg, out, method, records)}", flush=True)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=_nice, initargs=(niceness,), max_tasks_per_child=1
    ) as pool:
        futures = {
            pool.submit(_job, cfg, out, method, records): label for label, cfg, out, method in jobs
        }
        for fut in as_completed(futures):
            try:
                print(f"[{futures[fut]}] {fut.result()}", flush=True)
            except Exception as exc:  # noqa: BLE001 - report and go on with the other runs
                print(f"[{futures[fut]}] failed: {exc!r}", flush=True)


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
        default="docs/results/study_curves.png",
        help="learning-curve figure built from the records",
    )
    p.add_argument(
        "--tables-only", action="store_true", help="do not run, only tabulate the records"
    )
    p.add_argument("--jobs", type=int, default=1, help="runs side by side (fresh processes)")
    p.add_argument("--nice", type=int, default=10, help="niceness of the runs (0: none)")
    p.add_argument(
        "--records",
        default="results",
        help="folder of the compact run records (written as runs finish, read by the tables)",
    )
    args = p.parse_args(argv)
    methods = [m for m in args.methods.split(",") if m]
    rules = [r for r in args.rules.split(",") if r]
    if "-" in args.seeds:
        a, b = (int(x) for x in args.seeds.split("-"))
        seeds = list(range(a, b + 1))
    else:
        seeds = [int(s) for s in args.seeds.split(",") if s]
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
                if args.jobs > 1:
                    cfg["train"]["progress"] = False  # one bar per run would interleave
                jobs.append((f"{rule} {method} s{seed}", cfg, out, method))
    if jobs:
        print(
            f"[reproduce] {len(jobs)} runs, {args.jobs} side by side, torch threads per run "
            f"{jobs[0][1]['torch_threads'] or 'default'}, nice {args.nice}; "
            f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}",
            flush=True,
        )
        execute(jobs, args.jobs, args.nice, records)
    recs = load_records(records)
    section = report.study_markdown(recs, args.steps)
    curves = report.plot_learning_curves(recs, args.steps, Path(args.curves))
    print(section)
    print(f"[reproduce] learning curves: {curves}")
    if args.out:
        out = Path(args.out)
        doc = out.read_text() if out.exists() else ""
        if report.BEGIN in doc:
            out.write_text(report.replace_section(doc, section))
        else:
            out.write_text(f"{report.BEGIN}\n{section}{report.END}\n")
        print(f"[reproduce] tables written to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
