"""Study tables: the statistics, the per-run summaries, and docs/results.md kept equal to what
the committed records give."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from fcdl_planner import report
from fcdl_planner.records import load_records
from scipy import stats as sps

ROOT = Path(__file__).resolve().parents[2]


def test_summary_uses_sample_std_and_t_interval() -> None:
    s = report.summarize([1.0, 2.0, 3.0, None])
    assert s.n == 3 and s.mean == pytest.approx(2.0) and s.std == pytest.approx(1.0)
    half = sps.t.ppf(0.975, 2) / math.sqrt(3)  # 4.303 / sqrt(3)
    assert (s.lo, s.hi) == pytest.approx((2 - half, 2 + half))
    one = report.summarize([5.0])
    assert one.n == 1 and one.mean == 5.0 and math.isnan(one.std)
    assert report.summarize([]) is None


def test_welch_interval_matches_scipy() -> None:
    rng = np.random.default_rng(0)
    a, b = rng.normal(3.0, 1.0, 5), rng.normal(1.0, 2.0, 7)
    d, lo, hi = report.welch_difference(a, b)
    ci = sps.ttest_ind(a, b, equal_var=False).confidence_interval(0.95)
    assert d == pytest.approx(a.mean() - b.mean())
    assert (lo, hi) == pytest.approx((ci.low, ci.high))
    assert report.welch_difference([1.0], [2.0, 3.0]) is None


def _record(seed: int, returns: list[float], ood: list[float]) -> dict:
    evals = []
    for i, (r, o) in enumerate(zip(returns, ood)):
        evals.append(
            {
                "step": 1000 * (i + 1),
                "downstream": {t: {"return": r, "success": 0.0} for t in ("test1", "test2")},
                "model": {"id": {"accuracy": 0.9}, "ood": {"test1": {"accuracy": o}}},
            }
        )
    steps = list(range(25, 25 * 200 + 1, 25))
    return {
        "env": "chemical", "rule": "full_fork", "method": "fcdl", "seed": seed,
        "total_steps": 3000, "finished_step": 3000, "wall_s": 60.0, "provenance": [],
        "evals": evals,
        "episodes": {"step": steps, "return_mean": [float(s) for s in steps]},
    }  # fmt: skip


def test_tables_come_in_the_papers_order_of_rules() -> None:
    """Full-fork before full-chain (the paper's order), not alphabetical."""
    fork = _record(1, [1.0, 2.0, 3.0], [0.1, 0.2, 0.3])
    chain = dict(_record(1, [1.0, 2.0, 3.0], [0.1, 0.2, 0.3]), rule="full_chain")
    md = report.study_markdown([chain, fork], 3000)
    heads = [line for line in md.splitlines() if line.startswith("#### Table 1")]
    assert [h.split(", ")[1] for h in heads] == ["full_fork", "full_chain"] * 2


def test_learning_curves_draw_each_rule_and_magnetic_and_nothing_without_runs(tmp_path) -> None:
    fork = _record(1, [1.0, 2.0, 3.0], [0.1, 0.2, 0.3])
    chain = dict(_record(1, [1.0, 2.0, 3.0], [0.1, 0.2, 0.3]), rule="full_chain")
    mag = dict(_record(1, [1.0, 2.0, 3.0], [0.1, 0.2, 0.3]), env="magnetic", rule="magnetic")
    for ev in mag["evals"]:
        ev["downstream"] = {"test": ev["downstream"]["test1"]}
    rows = report._curve_rows([mag, chain, fork], 3000)
    assert [(rule, [key for key, _, _ in panels]) for _, rule, panels in rows] == [
        ("full_fork", ["test1/return", "ood/test1/accuracy"]),
        ("full_chain", ["test1/return", "ood/test1/accuracy"]),
        ("magnetic", ["test/return"]),
    ]
    png = report.plot_learning_curves([mag], 3000, tmp_path / "c.png")
    assert png is not None and png.stat().st_size > 0
    assert report.plot_learning_curves([mag], 5000, tmp_path / "none.png") is None
    assert not (tmp_path / "none.png").exists()


def test_run_summary_last_and_mean_of_last_three() -> None:
    rec = _record(1, [1.0, 2.0, 3.0, 5.0], [0.1, 0.2, 0.3, 0.6])
    last = report.run_summary(rec, "last")
    assert last["test1/return"] == 5.0 and last["ood/test1/accuracy"] == 0.6
    assert last["ood/test3/accuracy"] is None
    # Train (n = 0): the 40 training episodes up to the evaluation (steps 3,025 .. 4,000)
    assert last["train"] == pytest.approx(np.mean(range(3025, 4001, 25)))
    mean3 = report.run_summary(rec, "last3")
    assert mean3["test1/return"] == pytest.approx(10 / 3)
    assert mean3["ood/test1/accuracy"] == pytest.approx(1.1 / 3)


def test_tables_group_seeds_and_skip_unfinished() -> None:
    recs = [_record(s, [1.0, float(s)], [0.1, 0.1 * s]) for s in (1, 2, 3)]
    recs.append({**_record(4, [9.0], [0.9]), "finished_step": 1000})  # unfinished: left out
    md = report.study_markdown(recs, 3000)
    row = next(x for x in md.splitlines() if x.startswith("| fcdl | 1,2,3 |"))
    assert "2.00 ± 1.00" in row  # n=2 reward of seeds 1, 2, 3 at the last evaluation
    assert "15.27" in row  # the paper's cell beside it
    assert "| fcdl | 1,2,3,4 |" not in md


def test_longer_runs_enter_a_smaller_budget_truncated() -> None:
    long = _record(1, [1.0, 2.0, 3.0, 4.0], [0.1, 0.2, 0.3, 0.4])  # evals at 1,000 .. 4,000
    long["total_steps"] = long["finished_step"] = 4000
    short = {**_record(2, [5.0, 6.0], [0.5, 0.6]), "total_steps": 2000, "finished_step": 2000}
    groups = report.group([long, short], 2000)
    cut = groups[("full_fork", "fcdl")][0]
    assert [e["step"] for e in cut["evals"]] == [1000, 2000]
    assert max(cut["episodes"]["step"]) <= 2000 and cut["truncated_from"] == 4000
    assert report.run_summary(cut, "last")["test1/return"] == 2.0
    assert report.group([long, short], 4000).keys() == {("full_fork", "fcdl")}
    assert len(report.group([long, short], 4000)[("full_fork", "fcdl")]) == 1
    assert report.group([long, short], 3000) == {}  # no run planned at 3,000: no table
    md = report.study_markdown([long, short], 2000)
    assert "Longer runs enter" in md and "full_fork/fcdl (4,000)" in md
    assert "| fcdl | 1,2 |" in md
    assert report.section_name(2000) == "study-tables-2000"
    assert report.section_name(report.FULL_BUDGET) == "study-tables"


def test_global_graph_table_reads_the_recorded_graphs() -> None:
    """SHD at the fixed steps and the last evaluation's SHD / missing / extra, over the seeds
    whose evaluations record a graph; methods without one get no row."""
    recs = []
    for seed, shds in ((1, (20, 12, 8, 6)), (2, (18, 10, 6, 4))):
        r = {**_record(seed, [1.0] * 4, [0.1] * 4), "method": "grader", "total_steps": 9000,
             "finished_step": 9000}  # fmt: skip
        for e, shd, step in zip(r["evals"], shds, (2000, 4000, 8000, 9000)):
            e["step"] = step
            graph = {"shd": shd, "missing": 1, "extra": shd - 1}
            e["model"] = {**e["model"], "global_graph": graph}
        recs.append(r)
    plain = {**_record(3, [1.0] * 4, [0.1] * 4), "total_steps": 9000, "finished_step": 9000}
    for e, step in zip(plain["evals"], (2000, 4000, 8000, 9000)):
        e["step"] = step
    groups = report.group([*recs, plain], 9000)
    rows = report.global_graph_table(groups, "full_fork")
    assert len(rows) == 3 and rows[0].startswith("| method | seeds | SHD at 2,000 |")
    cells = [c.strip() for c in rows[2].split("|")[1:-1]]
    assert cells[:2] == ["grader", "1,2"]
    assert cells[2].startswith("19.00 ± 1.41")  # step 2,000: SHD 20 and 18
    assert cells[4].startswith("7.00 ± 1.41")  # step 8,000
    assert cells[5].startswith("5.00 ± 1.41") and cells[7].startswith("4.00 ± 1.41")
    assert cells[6].startswith("1.00 ± 0.00")
    assert cells[3].startswith("11.00 ± 1.41")  # step 4,000
    assert "The one learned graph" in report.study_markdown([*recs, plain], 9000)


def test_docs_results_tables_equal_the_committed_records() -> None:
    doc = (ROOT / "docs" / "results.md").read_text()
    recs = load_records(ROOT / "results")
    budgets = [report.FULL_BUDGET] + [
        int(b) for b in re.findall(r"<!-- study-tables-(\d+):begin -->", doc)
    ]
    for budget in budgets:
        name = report.section_name(budget)
        assert report.current_section(doc, name) == report.study_markdown(recs, budget), (
            f"docs/results.md is stale: run `python scripts/reproduce.py --tables-only "
            f"--steps {budget} --out docs/results.md`"
        )


def test_reach_table_times_fcdl_and_its_variants_against_the_papers_values() -> None:
    """First evaluation where the seed mean reaches the paper's FCDL cell, the first from
    which it holds to the end, and each seed's first; non-FCDL methods get no row."""
    a = _record(1, [14.0, 16.0, 15.0, 17.0], [0.60, 0.70, 0.65, 0.70])
    b = _record(2, [15.0, 15.0, 16.0, 16.0], [0.50, 0.60, 0.70, 0.70])
    for r in (a, b):
        r["total_steps"] = r["finished_step"] = 4000
    variant = {**_record(1, [1.0] * 4, [0.1] * 4), "method": "fcdl_kmeans", "total_steps": 4000,
               "finished_step": 4000}  # fmt: skip
    other = {**variant, "method": "ncd"}
    groups = report.group([a, b, variant, other], 4000)
    rows = report.reach_table(groups, "full_fork")
    assert len(rows) == 2 + 4  # header, separator, two metrics per FCDL-family method
    cells = [[c.strip() for c in row.split("|")[1:-1]] for row in rows[2:]]
    # reward: means 14.5, 15.5, 15.5, 16.5 against 15.27; seed 1 first at 2,000, seed 2 at 3,000
    assert cells[0] == ["fcdl", "1,2", "test n = 2 reward ≥ 15.27", "2,000", "2,000",
                        "2,000 / 3,000"]  # fmt: skip
    # OOD: means 0.55, 0.65, 0.675, 0.70 against 66.44 %: first (and held) at 3,000
    assert cells[1][3:] == ["3,000", "3,000", "2,000 / 3,000"]
    assert cells[2][0] == "fcdl_kmeans" and cells[2][3:] == ["not by 4,000"] * 2 + ["not by 4,000"]
    assert not any(c[0] == "ncd" for c in cells)
    dip = _record(3, [16.0, 14.0, 16.0, 16.0], [0.7] * 4)
    dip["total_steps"] = dip["finished_step"] = 4000
    row = report.reach_table(report.group([dip], 4000), "full_fork")[2]
    assert [c.strip() for c in row.split("|")[1:-1]][3:5] == ["1,000", "3,000"]
    assert "Loop steps until the paper's FCDL values" in report.study_markdown([a, b], 4000)


def test_provenance_lines_give_the_host_speed_only_where_segments_measured_it() -> None:
    seg = {"commit": "a" * 40, "machine": {"cpu": "X", "cores": 2, "torch_threads": 1}}
    old = {"seed": 1, "wall_s": 600.0, "provenance": [dict(seg)]}
    new = {
        "seed": 2,
        "wall_s": 1200.0,
        "provenance": [
            {**seg, "reference_gflops_1thread": 80.4, "reference_gflops_1thread_end": 33.2},
            {**seg, "reference_gflops_1thread": 50.0},  # cut off: no reading at its end
        ],
    }
    assert not any("host speed" in x for x in report.provenance_lines({("r", "m"): [old]}))
    lines = report.provenance_lines({("r", "m"): [old, new]})
    assert [x for x in lines if "host speed" in x] == [
        "- host speed at segment starts and ends (reference kernel, one thread; "
        "`benchmarks/reference.py`): 33–80 GFLOP/s, 3 readings"
    ]
    assert "- wall time per run: 10–20 min (median 15)" in lines


def test_magnetic_difference_table_compares_train_and_test_returns() -> None:
    """FCDL − each Magnetic method, Welch CI over seeds, for Train and the test task."""

    def mag(method: str, seed: int, test: float) -> dict:
        rec = dict(_record(seed, [0.0, test], [0.1, 0.2]), env="magnetic", rule="magnetic")
        rec["method"] = method
        for ev in rec["evals"]:
            ev["downstream"] = {"test": ev["downstream"]["test1"]}
        eps = rec["episodes"]  # training returns shifted by the test return: same differences
        eps["return_mean"] = [r + test for r in eps["return_mean"]]
        return rec

    recs = [mag("fcdl", s, 4.0 + 0.1 * s) for s in (1, 2, 3)]
    recs += [mag("mlp", s, 1.0 + 0.2 * s) for s in (1, 2, 3)]
    md = report.study_markdown(recs, 3000).splitlines()
    head = md.index(
        "#### FCDL against each method, Magnetic, last evaluation: difference of means "
        "[95 % Welch CI]; bold: the interval excludes 0"
    )
    assert md[head + 2] == "| FCDL − method | Train | Test |"
    d = report.welch_difference([4.1, 4.2, 4.3], [1.2, 1.4, 1.6])
    cell = f"**{d[0]:+.2f} [{d[1]:+.2f}, {d[2]:+.2f}]**"
    assert md[head + 4] == f"| mlp | {cell} | {cell} |"
    # without FCDL records there is nothing to compare
    assert "FCDL against each method, Magnetic" not in report.study_markdown(recs[3:], 3000)


def test_ablation_table_pairs_the_free_variants_and_the_priors_effect() -> None:
    """fcdl_free − ncd_free, fcdl − fcdl_free and ncd − ncd_free, listed only where both sides
    have records, with the same Welch interval as the main difference table."""

    def run(method: str, seed: int, r: float) -> dict:
        return {**_record(seed, [0.0, r], [0.1, r / 20]), "method": method}

    recs = [run("fcdl", s, 14.0 + s) for s in (1, 2, 3)]
    recs += [run("fcdl_free", s, 10.0 + 0.5 * s) for s in (1, 2, 3)]
    recs += [run("ncd_free", s, 6.0 + 0.3 * s) for s in (1, 2, 3)]
    md = report.study_markdown(recs, 3000).splitlines()
    head = next(
        i for i, x in enumerate(md) if x.startswith("#### The fairness ablation, full_fork")
    )
    assert md[head + 2].startswith("| pair | reward n2 |")
    rows = [x for x in md[head + 4 : head + 8] if x.startswith("| ")]
    assert [x.split(" | ")[0] for x in rows] == ["| fcdl_free − ncd_free", "| fcdl − fcdl_free"]
    d = report.welch_difference([10.5, 11.0, 11.5], [6.3, 6.6, 6.9])
    assert rows[0].split(" | ")[1] == f"**{d[0]:+.2f} [{d[1]:+.2f}, {d[2]:+.2f}]**"
    # without a pair of methods there is no ablation section
    only = [r for r in recs if r["method"] != "fcdl_free"]
    assert "fairness ablation" not in report.study_markdown(only, 3000)
