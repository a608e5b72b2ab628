"""Test configuration: make the pure-Python cores importable from the source tree."""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]
for pkg in ("fcdl_sim", "fcdl_model", "fcdl_planner"):
    path = str(ROOT / "ros_ws" / "src" / pkg)
    if path not in sys.path:
        sys.path.insert(0, path)


def load_repo_module(relpath: str) -> ModuleType:
    """A script or benchmark of this checkout (``"scripts/select_lambda.py"``) as a module."""
    path = ROOT / relpath
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture
def repo_module():  # noqa: ANN201
    """:func:`load_repo_module`, for tests of the scripts and benchmarks."""
    return load_repo_module


# `make test` (scripts/run_tests.py) sets FCDL_NO_SKIP=1: there the workspace is built and
# sourced, so a skipped test means a broken setup and must fail the run instead of hiding it.
_SKIPPED: list[str] = []


def pytest_runtest_logreport(report) -> None:  # noqa: ANN001
    if report.skipped and os.environ.get("FCDL_NO_SKIP") == "1":
        _SKIPPED.append(report.nodeid)


def pytest_sessionfinish(session, exitstatus) -> None:  # noqa: ANN001
    if _SKIPPED and session.exitstatus == 0:
        print(f"\n{len(_SKIPPED)} test(s) skipped under FCDL_NO_SKIP=1: {_SKIPPED[:5]}")
        session.exitstatus = 1
