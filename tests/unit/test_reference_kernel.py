"""benchmarks/reference.py: the per-core reading of the reference kernel (Linux, as the rest)."""

import os


def test_per_core_reading_covers_every_allowed_core_and_restores_the_affinity(
    repo_module,  # noqa: ANN001
) -> None:
    ref = repo_module("benchmarks/reference.py")
    before = os.sched_getaffinity(0)
    out = ref.per_core_gflops(reps=2)
    assert sorted(out) == sorted(before)
    assert all(v > 0 for v in out.values())
    assert os.sched_getaffinity(0) == before
