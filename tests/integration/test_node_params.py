"""Invalid parameter values make a node fail at start with a message naming the parameter."""

from __future__ import annotations

import subprocess

import pytest
from rosgraph import node_command

pytestmark = pytest.mark.ros

CASES = [
    ("sim_node", {"env": "pinball"}, "'env'"),
    ("sim_node", {"task": "test9"}, "'task'"),
    ("sim_node", {"noise": -1.0}, "'noise'"),
    ("sim_node", {"max_steps": "ten"}, "'max_steps'"),
    ("sim_node", {"env": "magnetic", "backend": "bullet"}, "'backend'"),
    ("cem_node", {"num_elites": 100}, "'num_elites'"),
    ("cem_node", {"epsilon": 2.0}, "'epsilon'"),
    ("model_node", {"model": "transformer"}, "'model'"),
    ("model_node", {"checkpoint": "/nonexistent/ckpt.pt"}, "'checkpoint'"),
    ("recorder", {"topics": ["/nope"]}, "'topics'"),
]


@pytest.mark.parametrize(("node", "params", "name"), CASES, ids=[f"{c[0]}-{c[2]}" for c in CASES])
def test_invalid_parameter_fails_at_start(ros_env: dict, node: str, params: dict, name: str):
    out = subprocess.run(node_command(node, params), env=ros_env, capture_output=True,
                         text=True, timeout=60)  # fmt: skip
    assert out.returncode == 2, (out.returncode, out.stdout, out.stderr)
    assert f"parameter {name}" in out.stderr, out.stderr
