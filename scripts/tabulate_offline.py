#!/usr/bin/env python3
"""Markdown table of offline Chemical runs (``train_offline.py`` run directories), grouped by
name: ``K2_revive``, ``K2_revive_s2``, ``K2_revive_s3`` -> one row ``K2_revive`` with mean ±
std over the seeds. Columns: ID accuracy (3-step), OOD accuracy n = 2 / 4 / 6, codes used on
the ID and clean local-context batches, SHD of the learnable entries on local-context
transitions, training seconds.

    python scripts/tabulate_offline.py runs/vq_revival/K2_* runs/vq_revival/K16_*
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np


def row_of(run: Path) -> dict[str, float] | None:
    """The numbers of one finished run (None without ``metrics.json``)."""
    path = run / "metrics.json"
    if not path.is_file():
        return None
    m = json.loads(path.read_text())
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
    vals = [v for v in values if not np.isnan(v)]
    if not vals:
        return "—"
    if len(vals) == 1:
        return f"{vals[0]:.{digits}f}"
    return f"{np.mean(vals):.{digits}f} ± {np.std(vals):.{digits}f}"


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
    cols = [("id", 3), ("ood_test1", 3), ("ood_test2", 3), ("ood_test3", 3),
            ("codes_id", 1), ("codes_ood", 1), ("shd_local", 1), ("train_s", 0)]  # fmt: skip
    print("| run | seeds | ID acc | OOD n=2 | OOD n=4 | OOD n=6 | codes used ID | codes used "
          "OOD-clean | SHD local (learnable) | train s |")  # fmt: skip
    print("|---" * 10 + "|")
    for name, rows in groups.items():
        cells = [_cell([r[c] for r in rows], d) for c, d in cols]
        print(f"| {name} | {len(rows)} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
