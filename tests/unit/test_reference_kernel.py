"""benchmarks/reference.py: the per-core reading of the reference kernel."""

import importlib.util
import os
from pathlib import Path

import pytest


def _reference():  # noqa: ANN202
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "reference.py"
    spec = importlib.util.spec_from_file_location("reference", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux only")
def test_per_core_reading_covers_every_allowed_core_and_restores_the_affinity() -> None:
    ref = _reference()
    before = os.sched_getaffinity(0)
    out = ref.per_core_gflops(reps=2)
    assert sorted(out) == sorted(before)
    assert all(v > 0 for v in out.values())
    assert os.sched_getaffinity(0) == before
