#!/usr/bin/env python3
"""Methods x rules x seeds at a chosen budget, then the paper's Tables 1-3 (markdown) + plots.

Runs go one after the other; each is resumable (an interrupted run continues from its last
checkpoint when the same command is run again) and finished runs are skipped. Example::

    nice -n 10 .venv/bin/python scripts/reproduce.py --methods fcdl,mlp --rules full_fork \
        --seeds 1 --steps 3000 --root runs/repro
    .venv/bin/python scripts/reproduce.py --tables-only --root runs/repro --out docs/tables.md

Tables (per run: the last evaluation; Train (n = 0) = mean return of the last 40 training
episodes before it, collected with epsilon = 0.05 exploration; mean +- std over seeds):

* Table 1 — downstream reward: Train (n = 0), Test n = 2 / 4 / 6, per rule;
* Table 2 — prediction accuracy: ID (n = 0), OOD n = 2 / 4 / 6, per rule;
* Magnetic (``--rules magnetic``): Table 1's Train / Test columns and the model metrics
  (SHD by event, one-step MSE on the train and test tasks);
* Table 3 — codebook-size ablation (full_fork downstream reward n = 2 / 4 / 6), for the
  methods ``fcdl_k<K>`` (FCDL with codebook_size K) and the baselines present.

Paper numbers (docs/paper_numbers.md, ICLR-2024 version) are printed next to ours; cells
without a paper value are "—".
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
for pkg in ("fcdl_sim", "fcdl_model", "fcdl_planner"):
    path = str(ROOT / "ros_ws" / "src" / pkg)
    if path not in sys.path:
        sys.path.insert(0, path)

import numpy as np  # noqa: E402
from fcdl_planner.config import ConfigError, load_config  # noqa: E402
from fcdl_planner.mbrl import RunFiles, flatten_eval  # noqa: E402
from fcdl_planner.sweep import execute as run_sweep  # noqa: E402

# Paper values from docs/paper_numbers.md (ICLR-2024 submission version of the paper, read by a
# teammate; its std assignment is partly uncertain, see that file). The issue text quotes the
# full-fork n=2 cells (reward FCDL 15.27, NCD 10.95, CDL 9.37, MLP 6.49; OOD accuracy FCDL 66%,
# NCD ~41%, MLP ~31%), which agree. Cells not listed print as "—".
_R_FORK = {
    "mlp": ("19.00", "6.49", "5.93", "6.84"),
    "modular": ("18.55", "6.05", "5.65", "6.43"),
    "gnn": ("18.60", "6.61", "6.15", "6.95"),
    "nps": ("7.71", "5.82", "5.75", "5.54"),
    "cdl": ("18.95", "9.37", "8.23", "9.50"),
    "grader": ("18.65", "9.27", "8.79", "10.61"),
    "oracle": ("19.64", "7.83", "8.04", "9.66"),
    "ncd": ("19.30", "10.95", "9.11", "10.32"),
    "fcdl": ("19.28", "15.27", "14.73", "13.62"),
}
_R_CHAIN = {
    "mlp": ("17.91", "7.39", "6.63", "6.78"),
    "modular": ("17.37", "6.61", "7.01", "7.04"),
    "gnn": ("16.97", "6.89", "6.38", "6.56"),
    "nps": ("8.20", "6.92", "6.88", "6.80"),
    "cdl": ("17.95", "8.71", "8.65", "10.23"),
    "grader": ("17.71", "8.69", "8.75", "10.14"),
    "oracle": ("17.79", "8.47", "8.85", "10.29"),
    "ncd": ("18.27", "9.60", "8.86", "10.32"),
    "fcdl": ("17.22", "13.36", "12.35", "12.00"),
}
_A_FORK = {
    "mlp": ("88.31", "31.11", "30.44", "32.39"),
    "modular": ("89.24", "26.53", "24.73", "26.73"),
    "gnn": ("88.81", "36.29", "25.80", "21.58"),
    "nps": ("58.34", "40.56", "26.81", "23.02"),
    "cdl": ("89.22", "35.59", "35.82", "42.22"),
    "grader": ("87.75", "37.93", "38.94", "45.74"),
    "oracle": ("89.63", "33.87", "36.48", "42.47"),
    "ncd": ("90.07", "41.60", "37.47", "42.27"),
    "fcdl": ("89.46", "66.44", "58.49", "49.09"),
}
_A_CHAIN = {
    "mlp": ("84.38", "28.66", "26.52", "24.15"),
    "modular": ("85.92", "25.24", "24.94", "25.09"),
    "gnn": ("85.41", "29.22", "23.28", "20.53"),
    "nps": ("58.48", "38.73", "27.69", "24.45"),
    "cdl": ("86.85", "34.90", "36.52", "42.06"),
    "grader": ("84.24", "36.82", "37.41", "43.48"),
    "oracle": ("85.76", "34.63", "38.31", "42.87"),
    "ncd": ("85.63", "40.04", "37.47", "41.19"),
    "fcdl": ("86.07", "60.34", "56.64", "53.29"),
}
# Table 3 (ICLR version): codebook-size ablation, full-fork downstream reward n = 2/4/6
_K_ABLATION = {
    "fcdl_k2": ("13.44", "12.86", "12.99"),
    "fcdl_k4": ("15.73", "16.50", "12.40"),
    "fcdl_k8": ("14.95", "15.03", "13.42"),
    "fcdl": ("15.27", "14.73", "13.62"),
    "fcdl_k16": ("15.27", "14.73", "13.62"),
    "fcdl_k32": ("16.12", "14.35", "14.79"),
    "cdl": ("9.37", "8.23", "9.50"),
    "oracle": ("7.83", "8.04", "9.66"),
    "ncd": ("10.95", "9.11", "10.32"),
}
# Magnetic (Train, Test)
_R_MAGNETIC = {
    "mlp": ("8.37", "0.86"),
    "modular": ("8.45", "0.88"),
    "gnn": ("8.53", "0.92"),
    "nps": ("3.13", "0.91"),
    "cdl": ("8.75", "1.10"),
    "oracle": ("8.42", "0.95"),
    "ncd": ("8.48", "1.31"),
    "fcdl": ("8.52", "4.81"),
}
_COLS = ("train", "n2", "n4", "n6")
PAPER: dict[tuple[str, str, str, str], str] = {}
for _table, _rule, _src, _cols in (
    ("reward", "full_fork", _R_FORK, _COLS),
    ("reward", "full_chain", _R_CHAIN, _COLS),
    ("accuracy", "full_fork", _A_FORK, ("id", "n2", "n4", "n6")),
    ("accuracy", "full_chain", _A_CHAIN, ("id", "n2", "n4", "n6")),
    ("k_ablation", "full_fork", _K_ABLATION, ("n2", "n4", "n6")),
    ("reward", "magnetic", _R_MAGNETIC, ("train", "test")),
):
    for _m, _vals in _src.items():
        for _c, _v in zip(_cols, _vals):
            PAPER[(_table, _rule, _m, _c)] = _v + ("%" if _table == "accuracy" else "")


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


LEVELS = (("n2", "test1"), ("n4", "test2"), ("n6", "test3"))


def run_dir(root: Path, rule: str, method: str, seed: int, steps: int) -> Path:
    return root / rule / method / f"s{seed}_steps{steps}"


def collect(out: Path) -> dict[str, Any] | None:
    """Final numbers of one run directory (None if it has no evaluation yet)."""
    files = RunFiles(out)  # (the eval records name their env; flatten_eval follows it)
    evals = files.read("eval")
    if not evals:
        return None
    last = evals[-1]
    row = flatten_eval(last)
    eps = [e for e in files.read("episode") if e["step"] <= last["step"]]
    row["train"] = float(np.mean([e["return_mean"] for e in eps[-40:]])) if eps else None
    row["finished"] = (out / "done.json").exists()
    return row


def _cell(values: list[float | None], pct: bool) -> str:
    vals = [v for v in values if v is not None]
    if not vals:
        return "—"
    m, s = float(np.mean(vals)), float(np.std(vals))
    if pct:
        return f"{100 * m:.1f} ± {100 * s:.1f}%" if len(vals) > 1 else f"{100 * m:.1f}%"
    return f"{m:.2f} ± {s:.2f}" if len(vals) > 1 else f"{m:.2f}"


def tables(results: dict[tuple[str, str], list[dict[str, Any]]], methods, rules) -> str:
    """Markdown of Tables 1-3 from ``results[(rule, method)] = [row per seed]``."""
    lines: list[str] = []

    def paper(table: str, rule: str, method: str, col: str) -> str:
        return PAPER.get((table, rule, method, col), "—")

    lines.append("### Table 1 — downstream reward (ours / paper)\n")
    if "magnetic" in rules:
        lines.extend(_magnetic_tables(results, methods, paper))
    chem_rules = [r for r in rules if r != "magnetic"]
    for r in chem_rules:
        lines.append(f"**{r}**\n")
        lines.append("| method | Train (n=0) | Test n=2 | Test n=4 | Test n=6 | runs |")
        lines.append("|---|---|---|---|---|---|")
        for m in methods:
            rows = results.get((r, m), [])
            cells = [
                f"{_cell([x['train'] for x in rows], False)} / {paper('reward', r, m, 'train')}"
            ]
            for col, task in LEVELS:
                ours = _cell([x.get(f"{task}/return") for x in rows], False)
                cells.append(f"{ours} / {paper('reward', r, m, col)}")
            lines.append(f"| {m} | " + " | ".join(cells) + f" | {len(rows)} |")
        lines.append("")
    if not chem_rules:
        return "\n".join(lines) + "\n"
    lines.append("### Table 2 — prediction accuracy (ours / paper)\n")
    for r in chem_rules:
        lines.append(f"**{r}**\n")
        lines.append("| method | ID (n=0) | OOD n=2 | OOD n=4 | OOD n=6 | runs |")
        lines.append("|---|---|---|---|---|---|")
        for m in methods:
            rows = results.get((r, m), [])
            ours_id = _cell([x.get("id/accuracy") for x in rows], True)
            cells = [f"{ours_id} / {paper('accuracy', r, m, 'id')}"]
            for col, task in LEVELS:
                ours = _cell([x.get(f"ood/{task}/accuracy") for x in rows], True)
                cells.append(f"{ours} / {paper('accuracy', r, m, col)}")
            lines.append(f"| {m} | " + " | ".join(cells) + f" | {len(rows)} |")
        lines.append("")
    k_methods = [m for m in methods if (("k_ablation", "full_fork", m, "n2") in PAPER)]
    if "full_fork" in rules and any(m.startswith("fcdl_k") for m in methods):
        lines.append("### Table 3 — codebook size K, full_fork downstream reward (ours / paper)\n")
        lines.append("| method | Test n=2 | Test n=4 | Test n=6 | runs |")
        lines.append("|---|---|---|---|---|")
        for m in k_methods:
            rows = results.get(("full_fork", m), [])
            cells = []
            for col, task in LEVELS:
                ours = _cell([x.get(f"{task}/return") for x in rows], False)
                cells.append(f"{ours} / {paper('k_ablation', 'full_fork', m, col)}")
            lines.append(f"| {m} | " + " | ".join(cells) + f" | {len(rows)} |")
    else:
        lines.append(
            "Table 3 (codebook-size ablation) needs `--methods fcdl_k2,fcdl_k4,...`; not run."
        )
    return "\n".join(lines) + "\n"


def _magnetic_tables(results, methods, paper) -> list[str]:
    """Magnetic columns of Table 1 and the model metrics of the same runs."""
    lines = ["**magnetic**\n", "| method | Train | Test | runs |", "|---|---|---|---|"]
    for m in methods:
        rows = results.get(("magnetic", m), [])
        train = _cell([x["train"] for x in rows], False)
        test = _cell([x.get("test/return") for x in rows], False)
        lines.append(
            f"| {m} | {train} / {paper('reward', 'magnetic', m, 'train')} | "
            f"{test} / {paper('reward', 'magnetic', m, 'test')} | {len(rows)} |"
        )
    lines += [
        "",
        "Magnetic model metrics at the same evaluation (SHD of the graph used vs the true "
        "local graph; one-step MSE in m² on held-out train-task and on test-task transitions)\n",
        "| method | SHD magnetic | SHD non-magnetic | SHD test task | MSE train task "
        "| MSE test task | runs |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in methods:
        rows = results.get(("magnetic", m), [])
        cells = [
            _cell([x.get(k) for x in rows], False)
            for k in ("shd/magnetic", "shd/non_magnetic", "shd/test")
        ]
        for k in ("train_task/mse", "test_task/mse"):
            vals = [x.get(k) for x in rows if x.get(k) is not None]
            cells.append(
                f"{np.mean(vals):.3g} ± {np.std(vals):.2g}" if len(vals) > 1 else
                (f"{vals[0]:.3g}" if vals else "—")
            )  # fmt: skip
        lines.append(f"| {m} | " + " | ".join(cells) + f" | {len(rows)} |")
    lines.append("")
    return lines


def plot_comparison(root: Path, runs: dict[tuple[str, str], list[Path]], path: Path) -> None:
    """Test-1 return and OOD n=2 accuracy vs loop step, mean over seeds, per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rules = sorted({r for r, _ in runs})
    fig, axes = plt.subplots(len(rules), 2, figsize=(10, 3.3 * len(rules)), squeeze=False)
    for i, rule in enumerate(rules):
        for (r, m), dirs in sorted(runs.items()):
            if r != rule:
                continue
            keys = ("test/return", "shd/test") if rule == "magnetic" else (
                "test1/return", "ood/test1/accuracy"
            )  # fmt: skip
            for j, key in enumerate(keys):
                series: dict[int, list[float]] = {}
                for d in dirs:
                    for e in RunFiles(d).read("eval"):
                        v = flatten_eval(e).get(key)
                        if v is not None:
                            series.setdefault(e["step"], []).append(v)
                if series:
                    xs = sorted(series)
                    axes[i, j].plot(xs, [np.mean(series[x]) for x in xs], marker="o", label=m)
        if rule == "magnetic":
            axes[i, 0].set_title("magnetic: test return")
            axes[i, 1].set_title("magnetic: SHD on test-task samples")
        else:
            axes[i, 0].set_title(f"{rule}: test n=2 return")
            axes[i, 1].set_title(f"{rule}: OOD n=2 accuracy")
        for ax in axes[i]:
            ax.set_xlabel("loop step")
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def execute(jobs: list[tuple[str, dict[str, Any], Path, str]], workers: int, niceness: int,
            records: Path | None, backend: str = "local", address: str | None = None,
            retries: int = 3) -> int:  # fmt: skip
    """Run ``(label, cfg, out, method)`` jobs on ``backend`` (``fcdl_planner.sweep``): local
    (in this process, or ``workers`` fresh processes) or Ray; returns the number that failed."""
    outcomes = run_sweep(jobs, backend, workers, niceness, records, address, retries)
    failed = [o.label for o in outcomes if o.status == "failed"]
    if failed:
        print(f"[reproduce] failed (errors above): {', '.join(failed)}", file=sys.stderr)
    return len(failed)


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
    p.add_argument("--out", default=None, help="markdown file for the tables")
    p.add_argument("--tables-only", action="store_true", help="do not run, only tabulate")
    p.add_argument(
        "--finished-only", action="store_true", help="tabulate finished runs only (done.json)"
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
        default=None,
        help="write each finished run's compact record under this folder (e.g. results)",
    )
    args = p.parse_args(argv)
    if args.address and args.backend != "ray":
        p.error("--address needs --backend ray")
    if args.retries < 0:
        p.error("--retries: must be >= 0")
    methods = [m for m in args.methods.split(",") if m]
    rules = [r for r in args.rules.split(",") if r]
    if "-" in args.seeds:
        a, b = (int(x) for x in args.seeds.split("-"))
        seeds = list(range(a, b + 1))
    else:
        seeds = [int(s) for s in args.seeds.split(",") if s]
    root = Path(args.root)
    records = Path(args.records) if args.records else None
    runs: dict[tuple[str, str], list[Path]] = {}
    jobs: list[tuple[str, dict[str, Any], Path, str]] = []
    for rule in rules:  # seed-major: with several jobs, every method's seed 1 comes first
        for seed in seeds:
            for method in methods:
                out = run_dir(root, rule, method, seed, args.steps)
                runs.setdefault((rule, method), []).append(out)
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
            jobs, args.jobs, args.nice, records, args.backend, args.address, args.retries
        )
    results: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for key, dirs in runs.items():
        for d in dirs:
            row = collect(d)
            if row is not None and (row["finished"] or not args.finished_only):
                row["seed"] = d.name
                results.setdefault(key, []).append(row)
    md = [
        f"Budget: {args.steps} loop steps per run; seeds {seeds}; root `{root}`.",
        "Per run: the last evaluation"
        + (
            " (finished runs only).\n"
            if args.finished_only
            else " (unfinished runs count with their latest one).\n"
        ),
        tables(results, methods, rules),
    ]
    for (rule, method), rows in sorted(results.items()):
        for x in rows:
            md.append(
                f"- {rule} {method} {x['seed']}: step {x['step']}, wall {x['wall_s']:.0f} s, "
                f"{'finished' if x['finished'] else 'unfinished'}"
            )
    text = "\n".join(md) + "\n"
    print(text)
    if args.out:
        Path(args.out).write_text(text)
    if results:
        plot_comparison(root, runs, root / "comparison.png")
    if failed:
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
