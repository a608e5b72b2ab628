"""scripts/same_numbers.py's comparison: shared values must be equal; a field only one
checkout records (a new metric) is listed, not a difference; timings are left out."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))
import same_numbers as sn  # noqa: E402


def test_new_fields_are_listed_not_differences() -> None:
    a = [{"kind": "eval", "step": 50, "reward": 1.5, "global_graph": {"shd": 0}}]
    b = [{"kind": "eval", "step": 50, "reward": 1.5}]
    assert sn.first_difference(a, b) == (None, {"global_graph"})


def test_a_changed_value_is_a_difference_and_named() -> None:
    a = [{"kind": "episode", "step": 10, "r": 1.0}, {"kind": "eval", "step": 50, "m": {"x": 1}}]
    b = [{"kind": "episode", "step": 10, "r": 1.0}, {"kind": "eval", "step": 50, "m": {"x": 2}}]
    assert sn.first_difference(a, b) == ("eval record at step 50: m.x", set())
    assert sn.first_difference(a, a[:1])[0] == "2 vs 1 records"


def test_timings_are_not_numbers() -> None:
    rec = {"kind": "eval", "eval_s": 3.2, "wall": 1, "cpu_time": 2, "r": [{"plan_s": 1, "v": 2}]}
    assert sn._numbers(rec) == {"kind": "eval", "r": [{"v": 2}]}
