#!/usr/bin/env python3
"""Magnetic's sparsity weight λ (``model.reg_coef``) chosen without ground truth (issue 12).

For every model × λ × seed, an offline run (``fcdl_model.train_offline --env magnetic``) on
random-policy data of the train task; the **criterion** is the held-out prediction loss: the
model's own per-step NLL of 3-step open-loop roll-outs on the eval split of the train task's
data (episodes never trained on; ``eval.id_batch`` sequences). λ is chosen per model by the
paired one-standard-error rule (:mod:`fcdl_model.selection`): the largest λ whose held-out
loss in excess of the best λ's, paired by seed, is at most its standard error. The SHD
against the true local graphs is written beside it **only as a diagnostic**: it takes no part
in the choice.

Each finished run leaves a compact record (kilobytes) under ``--records``
(``results/magnetic/lambda/<model>/reg<λ>/seed<k>.json``, committed); the table is rebuilt
from the records alone::

    nice -n 10 .venv/bin/python scripts/select_lambda.py --models fcdl,ncd \\
        --lambdas 0.001,0.01,0.1,0.3,1 --seeds 1-3
    .venv/bin/python scripts/select_lambda.py --tables-only --out docs/results.md

Runs are resumable (an interrupted run continues from its last checkpoint) and finished ones
(record present) are skipped.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
for pkg in ("fcdl_sim", "fcdl_model", "fcdl_planner"):
    path = str(ROOT / "ros_ws" / "src" / pkg)
    if path not in sys.path:
        sys.path.insert(0, path)

from fcdl_model.config import env_model_defaults  # noqa: E402
from fcdl_model.selection import OneSEChoice, one_se_choice  # noqa: E402
from fcdl_planner import report  # noqa: E402
from fcdl_planner.records import code_commit, machine_info, package_versions  # noqa: E402
from fcdl_planner.sweep import parse_seeds  # noqa: E402

SECTION = "lambda-selection"
RECORD_SCHEMA = 1


def _lam(text: str) -> str:
    """λ as written in folder names and tables (``0.1``, ``0.001``, ``1``)."""
    return f"{float(text):g}"


def record_path(records: Path, model: str, lam: str, seed: int) -> Path:
    return records / model / f"reg{lam}" / f"seed{seed}.json"


def offline_argv(args: argparse.Namespace, model: str, lam: str, seed: int, out: Path) -> list:
    """The ``train_offline`` arguments of one run."""
    argv = [
        "--model", model, "--env", "magnetic", "--backend", "mujoco",
        "--transitions", str(args.transitions), "--updates", str(args.updates),
        "--seed", str(seed), "--out", str(out), "--no-progress",
        "--set", f"model.reg_coef={lam}", "--set", "train.torch_threads=1",
        "--set", f"eval.id_batch={args.id_batch}",
        "--set", f"train.eval_every={args.updates}",
        "--set", f"train.checkpoint_every={args.checkpoint_every}",
    ]  # fmt: skip
    return argv


def resume_argv(argv: list) -> list:
    """The arguments that continue an interrupted run: its identity without the ``--set``
    overrides (``train_offline --resume`` takes those from the run's own config.json)."""
    out, skip = [], False
    for arg in argv:
        if skip:
            skip = False
        elif arg == "--set":
            skip = True
        else:
            out.append(arg)
    return [*out, "--resume"]


def build_record(metrics: dict[str, Any], model: str, lam: str, seed: int, argv: list) -> dict:
    """The compact record of a finished run: criterion, diagnostics, provenance."""
    run, idm, shd = metrics["run"], metrics["id"], metrics["shd_event"]
    return {
        "schema": RECORD_SCHEMA,
        "env": "magnetic",
        "model": model,
        "reg_coef": float(lam),
        "seed": seed,
        "updates": run["updates"],
        "transitions": run["transitions"],
        "argv": argv,
        "criterion": {"id_nll": idm["nll"], "id_mse": idm["mse"]},
        "held_out_one_step_mse": metrics["train_task"]["mse"],
        "diagnostic_shd": {
            "magnetic": shd["magnetic"],
            "non_magnetic": shd["non_magnetic"],
            "test_task": metrics["test_task"]["shd"]["all"]["global"],
        },
        "wall_s": run["wall_s"],
        "train_s": run["train_s"],
        "provenance": {
            "commit": code_commit(ROOT),
            "machine": machine_info(),
            "packages": package_versions(),
        },
    }


def run_all(args: argparse.Namespace) -> None:
    from fcdl_model import train_offline

    if args.nice:
        os.setpriority(os.PRIO_PROCESS, 0, max(args.nice, os.getpriority(os.PRIO_PROCESS, 0)))
    for seed in parse_seeds(args.seeds):
        for lam in [_lam(x) for x in args.lambdas.split(",")]:
            for model in args.models.split(","):
                rec_path = record_path(args.records, model, lam, seed)
                if rec_path.exists():
                    continue
                out = args.root / model / f"reg{lam}" / f"s{seed}"
                argv = offline_argv(args, model, lam, seed, out)
                resume = (out / "train_state.pt").exists()
                print(f"[lambda] {model} λ={lam} seed {seed} -> {out}"
                      + (" (resumed)" if resume else ""), flush=True)  # fmt: skip
                metrics = train_offline.main(resume_argv(argv) if resume else argv)
                rec = build_record(metrics, model, lam, seed, argv)
                rec_path.parent.mkdir(parents=True, exist_ok=True)
                rec_path.write_text(json.dumps(rec, indent=1) + "\n")
                print(f"[lambda] record {rec_path}", flush=True)


def load(records: Path) -> list[dict[str, Any]]:
    recs = [json.loads(p.read_text()) for p in sorted(records.rglob("seed*.json"))]
    return sorted(recs, key=lambda r: (r["model"], r["reg_coef"], r["seed"]))


def _cell(values: list[float], fmt: str) -> str:
    s = report.summarize(values)
    if s is None:
        return "—"
    if s.n == 1:
        return format(s.mean, fmt)
    return f"{s.mean:{fmt}} ± {s.std:{fmt}} [{s.lo:{fmt}}, {s.hi:{fmt}}]"


def model_choice(recs: list[dict[str, Any]], model: str) -> tuple[OneSEChoice | None, set[int]]:
    """The paired one-SE choice of ``model``'s records (None until every λ has the same two
    or more seeds) and those seeds."""
    mine = [r for r in recs if r["model"] == model]
    lams = sorted({r["reg_coef"] for r in mine})
    by = {lam: {r["seed"]: r["criterion"]["id_nll"] for r in mine if r["reg_coef"] == lam}
          for lam in lams}  # fmt: skip
    seed_sets = {frozenset(per_seed) for per_seed in by.values()}
    if len(seed_sets) != 1 or len(next(iter(seed_sets))) < 2:
        return None, set()
    return one_se_choice(by), set(next(iter(seed_sets)))


def check_default(recs: list[dict[str, Any]], models: list[str], seeds: list[int]) -> int:
    """0 when, for every model, the records of all ``seeds`` give a choice and it is the
    Magnetic default of ``ENV_MODEL_DEFAULTS`` (what a Magnetic run of the study would use);
    else 3, with the reason on stderr."""
    for model in models:
        choice, have = model_choice(recs, model)
        default = float(env_model_defaults("magnetic", model)["reg_coef"])
        if choice is None or not set(seeds) <= have:
            print(f"[lambda] {model}: no λ chosen yet (the choice needs records of seeds "
                  f"{seeds} for every λ); Magnetic runs would use the default {default:g}, "
                  "chosen on ground truth", file=sys.stderr)  # fmt: skip
            return 3
        if choice.chosen != default:
            print(f"[lambda] {model}: the records choose λ = {choice.chosen:g} but "
                  f"ENV_MODEL_DEFAULTS['magnetic'] has {default:g}: set it first",
                  file=sys.stderr)  # fmt: skip
            return 3
        print(f"[lambda] {model}: λ = {default:g}, the records' choice (seeds {sorted(have)})")
    return 0


def markdown(recs: list[dict[str, Any]]) -> str:
    """The λ-selection tables (one per model) and each model's choice."""
    if not recs:
        return "_No λ-selection records yet._\n"
    lines: list[str] = []
    for model in sorted({r["model"] for r in recs}):
        mine = [r for r in recs if r["model"] == model]
        lams = sorted({r["reg_coef"] for r in mine})
        by = {lam: [r for r in mine if r["reg_coef"] == lam] for lam in lams}
        budgets = sorted({(r["transitions"], r["updates"]) for r in mine})
        budget = "; ".join(f"{t:,} transitions, {u:,} updates" for t, u in budgets)
        lines += [
            f"**{model}** ({budget}; mean ± sample std [95 % t interval] over the seeds):",
            "",
            "| λ | seeds | held-out 3-step NLL (criterion) | held-out 3-step MSE (m²) "
            "| SHD magnetic (diagnostic) | SHD non-magnetic (diagnostic) "
            "| SHD test task (diagnostic) |",
            "|---|---|---|---|---|---|---|",
        ]
        for lam in lams:
            rs = by[lam]
            seeds = ",".join(str(r["seed"]) for r in rs)
            lines.append(
                f"| {lam:g} | {seeds} | {_cell([r['criterion']['id_nll'] for r in rs], '.4f')} "
                f"| {_cell([r['criterion']['id_mse'] for r in rs], '.3g')} "
                f"| {_cell([r['diagnostic_shd']['magnetic'] for r in rs], '.2f')} "
                f"| {_cell([r['diagnostic_shd']['non_magnetic'] for r in rs], '.2f')} "
                f"| {_cell([r['diagnostic_shd']['test_task'] for r in rs], '.2f')} |"
            )
        lines.append("")
        choice, _ = model_choice(recs, model)
        if choice is not None:
            excess = ", ".join(
                f"λ {lam:g}: {m:+.4f} ± {se:.4f}" for lam, (m, se) in choice.excess.items()
            )
            shd_mean = {
                lam: sum(r["diagnostic_shd"]["magnetic"] for r in by[lam]) / len(by[lam])
                for lam in lams
            }
            lines += [
                f"Held-out NLL in excess of the best λ ({choice.best:g}), paired by seed, mean ± "
                f"standard error: {excess}.",
                f"Chosen by the paired one-SE rule: **λ = {choice.chosen:g}**. Lowest mean SHD on "
                f"magnetic samples (ground truth; a diagnostic, not used): "
                f"λ = {min(lams, key=lambda lam: shd_mean[lam]):g}.",
            ]
        else:
            lines.append("No choice yet: the rule needs the same two or more seeds for every λ.")
        lines.append("")
    commits = sorted({(r["provenance"]["commit"].get("commit") or "?")[:7] for r in recs})
    lines.append(f"Records: {len(recs)} runs, code commit(s) {', '.join(commits)}.")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--models", default="fcdl,ncd")
    p.add_argument("--lambdas", default="0.001,0.01,0.1,0.3,1")
    p.add_argument("--seeds", default="1-3")
    p.add_argument("--transitions", type=int, default=20_000)
    p.add_argument("--updates", type=int, default=1_500)
    p.add_argument("--id-batch", type=int, default=2_048, help="held-out sequences (criterion)")
    p.add_argument("--checkpoint-every", type=int, default=500)
    p.add_argument("--root", type=Path, default=ROOT / "runs" / "lambda")
    p.add_argument("--records", type=Path, default=ROOT / "results" / "magnetic" / "lambda")
    p.add_argument("--nice", type=int, default=10)
    p.add_argument("--tables-only", action="store_true", help="only rebuild the tables")
    p.add_argument("--out", type=Path, default=None, help="document with the section markers")
    p.add_argument(
        "--check-default",
        action="store_true",
        help="exit 0 only if the records of --seeds choose, for every model, the Magnetic "
        "default reg_coef (scripts/study.sh runs no Magnetic FCDL/NCD before)",
    )
    args = p.parse_args(argv)
    if args.check_default:
        seeds = parse_seeds(args.seeds)
        return check_default(load(args.records), args.models.split(","), seeds)
    if not args.tables_only:
        run_all(args)
    section = markdown(load(args.records))
    if args.out is None:
        print(section, end="")
    else:
        args.out.write_text(report.replace_section(args.out.read_text(), section, SECTION))
        print(f"wrote the {SECTION} section of {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
