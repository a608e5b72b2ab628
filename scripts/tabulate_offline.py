#!/usr/bin/env python3
"""Markdown table of offline runs (``train_offline.py`` run directories), grouped by name:
``K2_revive``, ``K2_revive_s2``, ``K2_revive_s3`` -> one row ``K2_revive`` with mean ± std
over the seeds.

Chemical columns: ID accuracy (3-step), OOD accuracy n = 2 / 4 / 6, codes used on the ID and
clean local-context batches, SHD of the learnable entries on local-context transitions,
training seconds. Magnetic (``--env magnetic`` runs): SHD on magnetic / non-magnetic /
test-task transitions, codes used per event (> 2% of its samples), ID 3-step MSE, one-step
test-task MSE of the ball and the end-effector (m²), training seconds.

    python scripts/tabulate_offline.py runs/vq_revival/K2_* runs/vq_revival/K16_*
    python scripts/tabulate_offline.py runs/magnorm/s1/*
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np

CHEMICAL = [("id", 3, "ID acc"), ("ood_test1", 3, "OOD n=2"), ("ood_test2", 3, "OOD n=4"),
            ("ood_test3", 3, "OOD n=6"), ("codes_id", 1, "codes used ID"),
            ("codes_ood", 1, "codes used OOD-clean"), ("shd_local", 1, "SHD local (learnable)"),
            ("train_s", 0, "train s")]  # fmt: skip
MAGNETIC = [("shd_mag", 2, "SHD magnetic"), ("shd_non", 2, "SHD non-magnetic"),
            ("shd_test", 2, "SHD test task"), ("codes_mag", 1, "codes magnetic"),
            ("codes_non", 1, "codes non-magnetic"), ("codes_test", 1, "codes test"),
            ("id_mse", -3, "ID 3-step MSE"), ("test_ball", -2, "test MSE ball"),
            ("test_ee", -2, "test MSE ee"), ("train_s", 0, "train s")]  # fmt: skip


def _used(counts: list[float]) -> float:
    total = float(sum(counts))
    return float(sum(c > 0.02 * total for c in counts)) if total else float("nan")


def magnetic_row(m: dict) -> dict[str, float]:
    usage = m.get("code_usage") or {}
    one = m["test_task"]["one_step"]["mse_per_variable"]
    return {
        "shd_mag": m["shd_event"]["magnetic"],
        "shd_non": m["shd_event"]["non_magnetic"],
        "shd_test": m["test_task"]["shd"]["all"]["mean"],
        **{
            col: _used(usage[k])
            for k, col in (
                ("magnetic", "codes_mag"),
                ("non-magnetic", "codes_non"),
                ("test", "codes_test"),
            )
            if k in usage
        },  # fmt: skip
        "id_mse": m["id"]["mse"],
        "test_ball": one["ball_pos"],
        "test_ee": one["ee_pos"],
        "train_s": m["run"]["train_s"],
    }


def row_of(run: Path) -> dict[str, float] | None:
    """The numbers of one finished run (None without ``metrics.json``)."""
    path = run / "metrics.json"
    if not path.is_file():
        return None
    m = json.loads(path.read_text())
    if "shd_event" in m:
        return magnetic_row(m)
    usage = m.get("code_usage") or {}
    used = {k: float(np.count_nonzero(usage[k])) for k in ("id", "ood") if k in usage}
    return {
        "id": m["id"]["accuracy"],
        **{f"ood_{t}": m["ood"][t]["accuracy"] for t in ("test1", "test2", "test3")},
        "codes_id": used.get("id", float("nan")),
        "codes_ood": used.get("ood", float("nan")),
        "shd_local": m["shd"]["learnable"]["local"],
        "train_s": m["run"]["train_s"],
    }


def _cell(values: list[float], digits: int) -> str:
    """Mean ± std; ``digits < 0``: |digits| significant digits (small errors)."""
    vals = [v for v in values if not np.isnan(v)]
    if not vals:
        return "—"
    fmt = f".{-digits}g" if digits < 0 else f".{digits}f"
    if len(vals) == 1:
        return format(vals[0], fmt)
    return f"{format(np.mean(vals), fmt)} ± {format(np.std(vals), fmt)}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run directories")
    args = ap.parse_args(argv)
    groups: dict[str, list[dict[str, float]]] = {}
    for run in sorted(p for p in args.runs if p.is_dir()):
        row = row_of(run)
        if row is not None:
            groups.setdefault(re.sub(r"_s\d+$", "", run.name), []).append(row)
    if not groups:
        print("no finished runs (metrics.json) among the arguments", file=sys.stderr)
        return 1
    cols = MAGNETIC if "shd_mag" in next(iter(groups.values()))[0] else CHEMICAL
    print("| run | seeds | " + " | ".join(label for _, _, label in cols) + " |")
    print("|---" * (len(cols) + 2) + "|")
    for name, rows in groups.items():
        cells = [_cell([r.get(c, float("nan")) for r in rows], d) for c, d, _ in cols]
        print(f"| {name} | {len(rows)} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
