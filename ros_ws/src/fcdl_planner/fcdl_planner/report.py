"""Tables 1-2 of the paper and learning curves, built from committed run records alone.

Input: the records of :mod:`fcdl_planner.records` (``results/<env>/<rule>/<method>/seed<k>/``).
Per run two summaries are reported: the **last evaluation** and the **mean of the last three
evaluations**. Across seeds: mean, sample standard deviation (ddof = 1) and a 95 % Student-t
confidence interval of the mean; for FCDL against each baseline the difference of means with
its 95 % Welch confidence interval and whether that interval excludes zero.

``Train (n = 0)`` is the mean return of the 40 training episodes before the evaluation
(collected with the planner's epsilon = 0.05 exploration), as the release logs it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .records import segment_speeds

FULL_BUDGET = 16_100  # the release's loop steps (1,000 warm-up + 15,100 CEM + update)
LEVELS = (("n2", "test1"), ("n4", "test2"), ("n6", "test3"))
REWARD_COLS = ("train", "test1/return", "test2/return", "test3/return")
ACCURACY_COLS = ("id/accuracy", "ood/test1/accuracy", "ood/test2/accuracy", "ood/test3/accuracy")
SUMMARIES = {"last": "last evaluation", "last3": "mean of the last three evaluations"}
METHOD_ORDER = ("mlp", "modular", "gnn", "nps", "cdl", "grader", "oracle", "ncd", "fcdl")

# Paper Tables 1-2 (ICLR-2024 text, 8 seeds; docs/paper_numbers.md): per rule and method,
# reward (train, n=2, n=4, n=6) and accuracy in % (ID, n=2, n=4, n=6).
PAPER_REWARD: dict[str, dict[str, tuple[float, ...]]] = {
    "full_fork": {
        "mlp": (19.00, 6.49, 5.93, 6.84),
        "modular": (18.55, 6.05, 5.65, 6.43),
        "gnn": (18.60, 6.61, 6.15, 6.95),
        "nps": (7.71, 5.82, 5.75, 5.54),
        "cdl": (18.95, 9.37, 8.23, 9.50),
        "grader": (18.65, 9.27, 8.79, 10.61),
        "oracle": (19.64, 7.83, 8.04, 9.66),
        "ncd": (19.30, 10.95, 9.11, 10.32),
        "fcdl": (19.28, 15.27, 14.73, 13.62),
    },
    "full_chain": {
        "mlp": (17.91, 7.39, 6.63, 6.78),
        "modular": (17.37, 6.61, 7.01, 7.04),
        "gnn": (16.97, 6.89, 6.38, 6.56),
        "nps": (8.20, 6.92, 6.88, 6.80),
        "cdl": (17.95, 8.71, 8.65, 10.23),
        "grader": (17.71, 8.69, 8.75, 10.14),
        "oracle": (17.79, 8.47, 8.85, 10.29),
        "ncd": (18.27, 9.60, 8.86, 10.32),
        "fcdl": (17.22, 13.36, 12.35, 12.00),
    },
}
PAPER_ACCURACY: dict[str, dict[str, tuple[float, ...]]] = {
    "full_fork": {
        "mlp": (88.31, 31.11, 30.44, 32.39),
        "modular": (89.24, 26.53, 24.73, 26.73),
        "gnn": (88.81, 36.29, 25.80, 21.58),
        "nps": (58.34, 40.56, 26.81, 23.02),
        "cdl": (89.22, 35.59, 35.82, 42.22),
        "grader": (87.75, 37.93, 38.94, 45.74),
        "oracle": (89.63, 33.87, 36.48, 42.47),
        "ncd": (90.07, 41.60, 37.47, 42.27),
        "fcdl": (89.46, 66.44, 58.49, 49.09),
    },
    "full_chain": {
        "mlp": (84.38, 28.66, 26.52, 24.15),
        "modular": (85.92, 25.24, 24.94, 25.09),
        "gnn": (85.41, 29.22, 23.28, 20.53),
        "nps": (58.48, 38.73, 27.69, 24.45),
        "cdl": (86.85, 34.90, 36.52, 42.06),
        "grader": (84.24, 36.82, 37.41, 43.48),
        "oracle": (85.76, 34.63, 38.31, 42.87),
        "ncd": (85.63, 40.04, 37.47, 41.19),
        "fcdl": (86.07, 60.34, 56.64, 53.29),
    },
}


# ---------------------------------------------------------------------------------- statistics
@dataclass(frozen=True)
class Stats:
    """Mean, sample std (ddof = 1) and the 95 % t confidence interval of the mean."""

    n: int
    mean: float
    std: float
    lo: float
    hi: float


def t_quantile(df: float, q: float = 0.975) -> float:
    """Student-t quantile (scipy)."""
    from scipy.stats import t

    return float(t.ppf(q, df))


def summarize(values: Iterable[float]) -> Stats | None:
    """:class:`Stats` of the finite values (None when there are none)."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], float)
    if x.size == 0:
        return None
    m = float(x.mean())
    if x.size == 1:
        return Stats(1, m, math.nan, math.nan, math.nan)
    s = float(x.std(ddof=1))
    h = t_quantile(x.size - 1) * s / math.sqrt(x.size)
    return Stats(int(x.size), m, s, m - h, m + h)


def welch_difference(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float] | None:
    """``(mean(a) - mean(b), lo, hi)``: the 95 % Welch (unequal variances) interval; None when
    either side has fewer than two values or both have zero variance."""
    x, y = np.asarray(a, float), np.asarray(b, float)
    if x.size < 2 or y.size < 2:
        return None
    vx, vy = x.var(ddof=1) / x.size, y.var(ddof=1) / y.size
    d = float(x.mean() - y.mean())
    if vx + vy == 0:
        return None
    df = (vx + vy) ** 2 / (vx**2 / (x.size - 1) + vy**2 / (y.size - 1))
    h = t_quantile(df) * math.sqrt(vx + vy)
    return d, d - h, d + h


# ---------------------------------------------------------------------------------- per run
def _flat(ev: Mapping[str, Any]) -> dict[str, float | None]:
    model = ev.get("model") or {}
    row: dict[str, float | None] = {}
    for task, v in (ev.get("downstream") or {}).items():
        row[f"{task}/return"] = v["return"]
    row["id/accuracy"] = (model.get("id") or {}).get("accuracy")
    for task, v in (model.get("ood") or {}).items():
        row[f"ood/{task}/accuracy"] = v.get("accuracy")
    return row


def _train_return(rec: Mapping[str, Any], step: int) -> float | None:
    eps = rec["episodes"]
    vals = [r for s, r in zip(eps["step"], eps["return_mean"]) if s <= step][-40:]
    return float(np.mean(vals)) if vals else None


def run_summary(rec: Mapping[str, Any], how: str = "last") -> dict[str, float | None]:
    """The table metrics of one record: its last evaluation (``how="last"``) or the mean of its
    last three evaluations (``"last3"``; ID/OOD accuracy exist only after the warm-up)."""
    evals = rec["evals"]
    if not evals:
        return {}
    chosen = evals[-1:] if how == "last" else evals[-3:]
    rows = [{**_flat(e), "train": _train_return(rec, e["step"])} for e in chosen]
    out: dict[str, float | None] = {}
    for key in (*REWARD_COLS, *ACCURACY_COLS, "test/return"):
        vals = [r.get(key) for r in rows if r.get(key) is not None]
        out[key] = float(np.mean(vals)) if vals else None
    return out


# ---------------------------------------------------------------------------------- tables
def truncated(rec: Mapping[str, Any], step: int) -> dict[str, Any]:
    """``rec`` as if its run had stopped at loop step ``step``: evaluations and training
    episodes up to ``step``. Exact, since a run's numbers up to a step do not depend on its
    total budget (the loop's schedule has no budget-dependent part; ``tests/unit/test_mbrl.py``
    checks that a shorter run resumed to the longer budget equals the longer run)."""
    eps = rec["episodes"]
    keep = [i for i, s in enumerate(eps["step"]) if s <= step]
    return {
        **rec,
        "evals": [e for e in rec["evals"] if e["step"] <= step],
        "episodes": {k: [v[i] for i in keep] for k, v in eps.items()},
        "total_steps": step,
        "finished_step": step,
        "truncated_from": rec["total_steps"],
    }


def group(
    records: Iterable[Mapping[str, Any]], budget: int, env: str = "chemical"
) -> dict[tuple[str, str], list]:
    """Finished records of ``env`` with at least ``budget`` loop steps by ``(rule, method)``,
    seed order (Magnetic's rule is ``magnetic``). Longer runs enter :func:`truncated` to
    ``budget``, when some run of ``env`` has exactly that budget (a table exists for it)."""
    records = [r for r in records if r["env"] == env]
    if not any(r["total_steps"] == budget for r in records):
        return {}
    out: dict[tuple[str, str], list] = {}
    for r in records:
        if r["total_steps"] >= budget and r["finished_step"] >= budget:
            rec = r if r["total_steps"] == budget else truncated(r, budget)
            out.setdefault((r["rule"], r["method"]), []).append(rec)
    for v in out.values():
        v.sort(key=lambda r: r["seed"])
    return out


def _rules(groups: Mapping[tuple[str, str], list]) -> list[str]:
    """The Chemical rules present in ``groups``, in the paper's order (full-fork first)."""
    order = {rule: i for i, rule in enumerate(PAPER_REWARD)}
    return sorted({r for r, _ in groups}, key=lambda r: (order.get(r, len(order)), r))


def _methods(groups: Mapping[tuple[str, str], list], rule: str) -> list[str]:
    present = {m for r, m in groups if r == rule}

    def order(m: str) -> tuple[int, str]:
        base = m.split("_")[0]
        return (METHOD_ORDER.index(base) if base in METHOD_ORDER else -1, m)

    return sorted(present, key=order)


def _fmt(s: Stats | None, pct: bool) -> str:
    if s is None:
        return "—"
    k = 100.0 if pct else 1.0
    if s.n == 1:
        return f"{k * s.mean:.1f}" if pct else f"{s.mean:.2f}"
    if pct:
        return f"{k * s.mean:.1f} ± {k * s.std:.1f} [{k * s.lo:.1f}, {k * s.hi:.1f}]"
    return f"{s.mean:.2f} ± {s.std:.2f} [{s.lo:.2f}, {s.hi:.2f}]"


# Table 3 (ICLR text): codebook-size ablation, full-fork downstream reward n = 2 / 4 / 6
PAPER_K_ABLATION = {
    2: (13.44, 12.86, 12.99),
    4: (15.73, 16.50, 12.40),
    8: (14.95, 15.03, 13.42),
    16: (15.27, 14.73, 13.62),
    32: (16.12, 14.35, 14.79),
}
PAPER_MAGNETIC = {  # Table 1, Magnetic (train, test)
    "mlp": (8.37, 0.86),
    "modular": (8.45, 0.88),
    "gnn": (8.53, 0.92),
    "nps": (3.13, 0.91),
    "cdl": (8.75, 1.10),
    "oracle": (8.42, 0.95),
    "ncd": (8.48, 1.31),
    "fcdl": (8.52, 4.81),
}


def _paper(table: Mapping[str, Mapping[str, tuple[float, ...]]], rule: str, m: str, i: int):
    """The paper's value for method label ``m`` (variants ``_free`` have none; ``fcdl_k<K>``
    takes Table 3's reward cells)."""
    vals = table.get(rule, {}).get(m)
    if vals is None and m.startswith("fcdl_k") and table is PAPER_REWARD and i > 0:
        k = m[len("fcdl_k") :]
        if rule == "full_fork" and k.isdigit() and int(k) in PAPER_K_ABLATION:
            return f"{PAPER_K_ABLATION[int(k)][i - 1]:.2f}"
    return "—" if vals is None else f"{vals[i]:.2f}"


def _values(recs: list, how: str, key: str) -> list[float]:
    return [v for v in (run_summary(r, how).get(key) for r in recs) if v is not None]


def _seeds(recs: list) -> str:
    return ",".join(str(r["seed"]) for r in recs)


def results_table(groups, rule: str, how: str, which: str) -> list[str]:
    """Markdown rows of Table 1 (``which="reward"``) or Table 2 (``"accuracy"``)."""
    cols, paper = (
        (REWARD_COLS, PAPER_REWARD) if which == "reward" else (ACCURACY_COLS, PAPER_ACCURACY)
    )
    heads = ("Train (n=0)", "n=2", "n=4", "n=6")
    if which == "accuracy":
        heads = ("ID (n=0)", "OOD n=2", "OOD n=4", "OOD n=6")
    lines = [
        "| method | seeds | " + " | ".join(f"{h} | paper" for h in heads) + " |",
        "|---|---|" + "---|---|" * len(heads),
    ]
    for m in _methods(groups, rule):
        recs = groups[(rule, m)]
        cells = []
        for i, key in enumerate(cols):
            cells.append(_fmt(summarize(_values(recs, how, key)), which == "accuracy"))
            cells.append(_paper(paper, rule, m, i))
        lines.append(f"| {m} | {_seeds(recs)} | " + " | ".join(cells) + " |")
    return lines


def magnetic_table(groups, how: str) -> list[str]:
    """Table 1's Magnetic columns: training return and the test task's return."""
    lines = ["| method | seeds | Train | paper | Test | paper |", "|---|---|---|---|---|---|"]
    for m in _methods(groups, "magnetic"):
        recs = groups[("magnetic", m)]
        paper = PAPER_MAGNETIC.get(m)
        cells = []
        for i, key in enumerate(("train", "test/return")):
            cells.append(_fmt(summarize(_values(recs, how, key)), False))
            cells.append("—" if paper is None else f"{paper[i]:.2f}")
        lines.append(f"| {m} | {_seeds(recs)} | " + " | ".join(cells) + " |")
    return lines


# the difference table's columns: (heading, run_summary key, a fraction shown in %)
CHEMICAL_DIFFERENCES = (
    *((f"reward {lvl}", f"{t}/return", False) for lvl, t in LEVELS),
    *((f"OOD acc. {lvl}", f"ood/{t}/accuracy", True) for lvl, t in LEVELS),
)
MAGNETIC_DIFFERENCES = (("Train", "train", False), ("Test", "test/return", False))


def _difference_cells(
    a: list, b: list, how: str, columns: Sequence[tuple[str, str, bool]]
) -> list[str]:
    """One table row's cells: mean of ``a`` minus mean of ``b`` [Welch 95 % CI] per column,
    bold where the interval excludes 0; "—" where a side has fewer than two seeds."""
    cells = []
    for _, key, pct in columns:
        d = welch_difference(_values(a, how, key), _values(b, how, key))
        if d is None:
            cells.append("—")
            continue
        k = 100.0 if pct else 1.0
        sig = "**" if d[1] > 0 or d[2] < 0 else ""
        cells.append(f"{sig}{k * d[0]:+.2f} [{k * d[1]:+.2f}, {k * d[2]:+.2f}]{sig}")
    return cells


def _header(first: str, columns: Sequence[tuple[str, str, bool]]) -> list[str]:
    return [
        f"| {first} | " + " | ".join(head for head, _, _ in columns) + " |",
        "|---|" + "---|" * len(columns),
    ]


def difference_table(
    groups, rule: str, how: str, columns: Sequence[tuple[str, str, bool]] = CHEMICAL_DIFFERENCES
) -> list[str]:
    """FCDL minus each other method, Welch 95 % CI, per column (Chemical: test reward and OOD
    accuracy per level; Magnetic, rule ``"magnetic"``: :data:`MAGNETIC_DIFFERENCES`)."""
    if (rule, "fcdl") not in groups:
        return []
    ours = groups[(rule, "fcdl")]
    lines = _header("FCDL − method", columns)
    for m in _methods(groups, rule):
        if m != "fcdl":
            cells = _difference_cells(ours, groups[(rule, m)], how, columns)
            lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return lines


def ablation_table(
    groups, rule: str, how: str, columns: Sequence[tuple[str, str, bool]] = CHEMICAL_DIFFERENCES
) -> list[str]:
    """The fairness ablation (``_free``: no causal-order prior) as pairs of runs: FCDL against
    NCD when both learn without the prior, and what the prior changes for each of them. A pair
    is listed when both of its methods have records."""
    pairs = [("fcdl_free", "ncd_free"), ("fcdl", "fcdl_free"), ("ncd", "ncd_free")]
    rows = [
        f"| {a} − {b} | "
        + " | ".join(_difference_cells(groups[(rule, a)], groups[(rule, b)], how, columns))
        + " |"
        for a, b in pairs
        if (rule, a) in groups and (rule, b) in groups
    ]
    return _header("pair", columns) + rows if rows else []


# loop steps of the global-graph table's SHD columns (2,000: the first model evaluation, the
# one at 1,000 comes before any update)
GRAPH_STEPS = (2000, 4000, 8000)


def _global_graph(ev: Mapping[str, Any]) -> Mapping[str, Any] | None:
    return (ev.get("model") or {}).get("global_graph")


def global_graph_table(groups, rule: str) -> list[str]:
    """The learned graph of the methods with one graph for every sample (CDL, GRADER; Oracle
    as the check: its graph is the true one) against the true global graph: SHD over every
    entry at the loop steps of ``GRAPH_STEPS`` and at the last evaluation, and the last
    evaluation's missing and extra edges, over the seeds whose evaluations record it."""
    lines: list[str] = []
    for m in _methods(groups, rule):
        recs = [r for r in groups[(rule, m)] if any(_global_graph(e) for e in r["evals"])]
        if not recs:
            continue
        cells = []
        for step in GRAPH_STEPS:
            vals = [g["shd"] for r in recs for e in r["evals"]
                    if e["step"] == step and (g := _global_graph(e))]  # fmt: skip
            cells.append(_fmt(summarize(vals), False))
        last = [g for r in recs if (g := _global_graph(r["evals"][-1]))]
        for key in ("shd", "missing", "extra"):
            cells.append(_fmt(summarize([g[key] for g in last]), False))
        lines.append(f"| {m} | {_seeds(recs)} | " + " | ".join(cells) + " |")
    if not lines:
        return []
    steps = " | ".join(f"SHD at {s:,}" for s in GRAPH_STEPS)
    head = f"| method | seeds | {steps} | SHD, last | missing, last | extra, last |"
    return [head, "|---|---|" + "---|" * (len(GRAPH_STEPS) + 3), *lines]


# the paper's FCDL cells (Tables 1-2) that FCDL and its variants are timed against:
# (label, record column, paper table, index in the table's row, accuracy)
REACH_METRICS = (
    ("test n = 2 reward", "test1/return", PAPER_REWARD, 1, False),
    ("OOD n = 2 accuracy", "ood/test1/accuracy", PAPER_ACCURACY, 1, True),
)


def _curve(rec: Mapping[str, Any], key: str) -> dict[int, float]:
    """One record's evaluations of column ``key`` by loop step."""
    return {e["step"]: v for e in rec["evals"] if (v := _flat(e).get(key)) is not None}


def _step_cell(step: int | None, last: int) -> str:
    return f"{step:,}" if step is not None else f"not by {last:,}"


def reach_table(groups, rule: str) -> list[str]:
    """When FCDL and its variants (``fcdl_*``) reach the paper's FCDL values of test n = 2
    reward and OOD n = 2 accuracy: the first evaluation at which the mean over the seeds is
    at least the paper's value, the first from which it stays there to the last evaluation,
    and each seed's first such evaluation (the seed mean at the steps every seed evaluated)."""
    lines: list[str] = []
    for m in _methods(groups, rule):
        if m.split("_")[0] != "fcdl" or "fcdl" not in PAPER_REWARD.get(rule, {}):
            continue
        recs = groups[(rule, m)]
        for label, key, table, i, pct in REACH_METRICS:
            paper = table[rule]["fcdl"][i]
            target = paper / 100.0 if pct else paper
            curves = [_curve(r, key) for r in recs]
            steps = sorted(set.intersection(*(set(c) for c in curves)))
            if not steps:
                continue
            mean = {t: float(np.mean([c[t] for c in curves])) for t in steps}
            first = next((t for t in steps if mean[t] >= target), None)
            held = next(
                (t for k, t in enumerate(steps) if all(mean[u] >= target for u in steps[k:])),
                None,
            )
            each = " / ".join(
                _step_cell(next((t for t in sorted(c) if c[t] >= target), None), max(c))
                for c in curves
            )
            lines.append(
                f"| {m} | {_seeds(recs)} | {label} ≥ {paper:.2f} | {_step_cell(first, steps[-1])} "
                f"| {_step_cell(held, steps[-1])} | {each} |"
            )
    if not lines:
        return []
    head = (
        "| method | seeds | paper's FCDL value | seed mean first reaches it | seed mean holds "
        "it from | each seed first reaches it |"
    )
    return [head, "|---|---|---|---|---|---|", *lines]


def provenance_lines(groups) -> list[str]:
    """Commits, machines, thread counts, loads and wall times of the runs in the tables."""
    commits: dict[str, list[str]] = {}
    machines, walls, loads, loads_end, speeds = set(), [], [], [], []
    for (rule, m), recs in sorted(groups.items()):
        for r in recs:
            for seg in r["provenance"]:
                tag = (seg.get("commit") or "unknown")[:10] + (
                    " (dirty)" if seg.get("dirty") else ""
                )
                commits.setdefault(tag, []).append(f"{rule}/{m}/s{r['seed']}")
                mc = seg.get("machine") or {}
                machines.add(f"{mc.get('cpu')}, {mc.get('cores')} cores, "
                             f"{mc.get('torch_threads')} torch thread(s)")  # fmt: skip
                if mc.get("load_avg"):
                    loads.append(mc["load_avg"][0])
                if seg.get("load_avg_end"):
                    loads_end.append(seg["load_avg_end"][0])
                speeds += [v for v in segment_speeds(seg) if v]
            walls.append(r["wall_s"] / 60)
    out = [f"- commit `{tag}`: {len(runs)} run segment(s)" for tag, runs in commits.items()]
    out.append("- machine: " + "; ".join(sorted(machines)))
    if walls:
        out.append(
            f"- wall time per run: {min(walls):.0f}–{max(walls):.0f} min (median "
            f"{float(np.median(walls)):.0f})"
            + (
                f"; 1-min load average at segment starts {min(loads):.1f}–{max(loads):.1f}"
                if loads
                else ""
            )
            + (f", at segment ends {min(loads_end):.1f}–{max(loads_end):.1f}" if loads_end else "")
        )
    if speeds:
        out.append(
            f"- host speed at segment starts and ends (reference kernel, one thread; "
            f"`benchmarks/reference.py`): {min(speeds):.0f}–{max(speeds):.0f} GFLOP/s, "
            f"{len(speeds)} readings"
        )
    return out


def truncation_lines(groups, budget: int) -> list[str]:
    """Which cells come from longer runs, read at step ``budget`` (:func:`truncated`)."""
    longer = sorted({
        f"{rule}/{m} ({r['truncated_from']:,})"
        for (rule, m), recs in groups.items() for r in recs if "truncated_from" in r
    })  # fmt: skip
    if not longer:
        return []
    return [
        f"Longer runs enter with their evaluations up to loop step {budget:,} (a run's numbers "
        "up to a step do not depend on its total budget): " + ", ".join(longer) + ".",
        "",
    ]


def section_name(budget: int) -> str:
    """The docs/results.md section of the study tables at ``budget`` loop steps."""
    return "study-tables" if budget == FULL_BUDGET else f"study-tables-{budget}"


def _section(table: list[str], heading: str) -> list[str]:
    """A table under its heading; nothing without a table."""
    return [heading, "", *table, ""] if table else []


def _difference_heading(where: str, title: str) -> str:
    return (
        f"#### FCDL against each method, {where}, {title}: difference of means "
        "[95 % Welch CI]; bold: the interval excludes 0"
    )


def study_markdown(records: Sequence[Mapping[str, Any]], budget: int) -> str:
    """The whole generated study section of docs/results.md."""
    groups = group(records, budget)
    magnetic = group(records, budget, "magnetic")
    lines = [
        f"Budget: {budget:,} loop steps per run"
        + (" (the release's schedule)" if budget == FULL_BUDGET else "")
        + ". Cells: mean ± sample "
        "std (ddof = 1) [95 % t confidence interval of the mean] over the seeds listed; one "
        "seed: its value. Paper: ICLR-2024 text, 8 seeds. Built by "
        "`python scripts/reproduce.py --tables-only "
        + ("" if budget == FULL_BUDGET else f"--steps {budget} ")
        + "--records results --out docs/results.md` "
        "from the records under `results/`.",
        "",
        *truncation_lines({**groups, **magnetic}, budget),
        *provenance_lines({**groups, **magnetic}),
        "",
    ]
    if not groups and not magnetic:
        lines.append("No finished run at this budget yet.")
        return "\n".join(lines) + "\n"
    for how, title in SUMMARIES.items():
        for rule in _rules(groups):
            lines += [f"#### Table 1 — downstream reward, {rule}, {title}", ""]
            lines += results_table(groups, rule, how, "reward") + [""]
            lines += [f"#### Table 2 — prediction accuracy (%), {rule}, {title}", ""]
            lines += results_table(groups, rule, how, "accuracy") + [""]
            diff = difference_table(groups, rule, how)
            lines += _section(diff, _difference_heading(rule, title))
            ablation_heading = (
                f"#### The fairness ablation, {rule}, {title}: difference of means "
                "[95 % Welch CI] per pair (`_free`: the whole graph learned, no causal-order "
                "prior); bold: the interval excludes 0"
            )
            lines += _section(ablation_table(groups, rule, how), ablation_heading)
        if magnetic:
            lines += [f"#### Table 1 — Magnetic, {title}", "", *magnetic_table(magnetic, how), ""]
            diff = difference_table(magnetic, "magnetic", how, MAGNETIC_DIFFERENCES)
            lines += _section(diff, _difference_heading("Magnetic", title))
    for rule in _rules(groups):
        reach = reach_table(groups, rule)
        if reach:
            lines += [
                f"#### Loop steps until the paper's FCDL values, {rule} (evaluations every "
                "1,000 loop steps; the seed mean against the paper's 8-seed mean)",
                "",
                *reach,
                "",
            ]
        graphs = global_graph_table(groups, rule)
        if graphs:
            lines += [
                f"#### The one learned graph against the true global graph, {rule} "
                "(methods with one graph for every sample)",
                "",
                *graphs,
                "",
            ]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------- curves
def _curve_rows(records: Sequence[Mapping[str, Any]], budget: int) -> list[tuple]:
    """``(groups, rule, [(eval key, title, scale), ...])`` per row of the curves figure:
    test n = 2 reward and OOD n = 2 accuracy per Chemical rule, the test reward on Magnetic."""
    chem, mag = group(records, budget), group(records, budget, "magnetic")
    rows = [
        (chem, rule, [("test1/return", f"{rule}: test n=2 reward", 1.0),
                      ("ood/test1/accuracy", f"{rule}: OOD n=2 accuracy (%)", 100.0)])
        for rule in _rules(chem)
    ]  # fmt: skip
    if mag:
        rows.append((mag, "magnetic", [("test/return", "magnetic: test reward", 1.0)]))
    return rows


def plot_learning_curves(
    records: Sequence[Mapping[str, Any]], budget: int, path: Path
) -> Path | None:
    """Mean and 95 % CI band per method against loop step: test n = 2 reward and OOD n = 2
    accuracy, one row per Chemical rule, and Magnetic's test reward. None (nothing drawn)
    when no run has this budget."""
    rows = _curve_rows(records, budget)
    if not rows:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(rows), 2, figsize=(11, 3.6 * len(rows)), squeeze=False)
    for i, (groups, rule, panels) in enumerate(rows):
        for m in _methods(groups, rule):
            seeds = len(groups[(rule, m)])
            label = f"{m} ({seeds} seed{'s' if seeds > 1 else ''})"
            for j, (key, _, k) in enumerate(panels):
                series: dict[int, list[float]] = {}
                for r in groups[(rule, m)]:
                    for e in r["evals"]:
                        v = _flat(e).get(key)
                        if v is not None:
                            series.setdefault(e["step"], []).append(v)
                xs = sorted(series)
                st = [summarize(series[x]) for x in xs]
                (line,) = axes[i, j].plot(xs, [k * s.mean for s in st], marker=".", label=label)
                lo = [k * (s.lo if s.n > 1 else s.mean) for s in st]
                hi = [k * (s.hi if s.n > 1 else s.mean) for s in st]
                axes[i, j].fill_between(xs, lo, hi, color=line.get_color(), alpha=0.15)
        for j, ax in enumerate(axes[i]):
            if j >= len(panels):
                ax.set_axis_off()
                continue
            ax.set_title(panels[j][1])
            ax.set_xlabel("loop step")
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def markers(name: str) -> tuple[str, str]:
    """The begin/end comments that delimit the generated section ``name`` of a document."""
    return f"<!-- {name}:begin -->", f"<!-- {name}:end -->"


def replace_section(doc: str, section: str, name: str = "study-tables") -> str:
    """``doc`` with the text between the markers of section ``name`` replaced by ``section``."""
    begin, end = markers(name)
    if begin not in doc or end not in doc:
        raise ValueError(f"the document lacks the markers {begin} ... {end}")
    head, rest = doc.split(begin, 1)
    _, tail = rest.split(end, 1)
    return f"{head}{begin}\n{section}{end}{tail}"


def current_section(doc: str, name: str = "study-tables") -> str:
    """The text between the markers of section ``name`` of ``doc``."""
    begin, end = markers(name)
    return doc.split(begin, 1)[1].split(end, 1)[0].lstrip("\n")
