"""Invalid parameter values make a node fail at start with exit code 2 and a message naming
the parameter (never a traceback, never a silent stall)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from rosgraph import node_command

pytestmark = pytest.mark.ros

CASES = [
    ("sim_node", {"env": "pinball"}, "'env'"),
    ("sim_node", {"task": "test9"}, "'task'"),
    ("sim_node", {"noise": -1.0}, "'noise'"),
    ("sim_node", {"max_steps": "ten"}, "'max_steps'"),
    ("sim_node", {"env": "magnetic", "backend": "bullet"}, "'backend'"),
    ("sim_node", {"noisy_nodes": [99]}, "'noisy_nodes'"),
    ("sim_node", {"mechanisms": "{tmp}/partial.npz"}, "'mechanisms'"),
    ("sim_node", {"mechanisms": "{tmp}/garbage.npz"}, "'mechanisms'"),
    ("sim_node", {"no_such_param": 1}, "'no_such_param'"),
    ("cem_node", {"num_elites": 100}, "'num_elites'"),
    ("cem_node", {"epsilon": 2.0}, "'epsilon'"),
    ("cem_node", {"horizon": 100}, "'horizon'"),
    ("cem_node", {"num_candidates": 100000}, "'num_candidates'"),
    ("model_node", {"model": "transformer"}, "'model'"),
    ("model_node", {"checkpoint": "/nonexistent/ckpt.pt"}, "'checkpoint'"),
    ("model_node", {"device": "cuda:63"}, "'device'"),
    ("model_node", {"max_request_rows": 0}, "'max_request_rows'"),
    ("sim_node", {"diagnostics_period": -1.0}, "'diagnostics_period'"),
    ("model_node", {"diagnostics_period": 0.001}, "'diagnostics_period'"),
    ("cem_node", {"diagnostics_period": 100.0}, "'diagnostics_period'"),
    ("model_node", {"publish_lcg_image": 3}, "'publish_lcg_image'"),
    ("recorder", {"topics": ["/nope"]}, "'topics'"),
    ("recorder", {"output": "/proc/fcdl_bag"}, "'output'"),
    ("recorder", {"output": "{tmp}/full_dir"}, "'output'"),
    ("recorder", {"output": "{tmp}/full_dir", "layout": "file"}, "'output'"),
]


@pytest.fixture
def files(tmp_path: Path) -> Path:
    """A mechanisms file lacking arrays, a garbage one, and a non-empty directory."""
    np.savez(tmp_path / "partial.npz", w1=np.zeros(3), format_version=np.int64(1))
    (tmp_path / "garbage.npz").write_bytes(b"not an npz")
    (tmp_path / "full_dir").mkdir()
    (tmp_path / "full_dir" / "x").write_text("x")
    return tmp_path


@pytest.mark.parametrize(("node", "params", "name"), CASES, ids=[f"{c[0]}-{c[2]}" for c in CASES])
def test_invalid_parameter_fails_at_start(
    ros_env: dict, files: Path, node: str, params: dict, name: str
):
    params = {k: v.replace("{tmp}", str(files)) if isinstance(v, str) else v
              for k, v in params.items()}  # fmt: skip
    out = subprocess.run(node_command(node, params), env=ros_env, capture_output=True,
                         text=True, timeout=60)  # fmt: skip
    assert out.returncode == 2, (out.returncode, out.stdout, out.stderr)
    assert f"parameter {name}" in out.stderr, out.stderr
    assert "Traceback" not in out.stderr, out.stderr
