"""Regenerate the replay fixture: ``python tests/replay/make_fixture.py`` (sourced env).

Writes ``fixtures/tiny_fcdl.pt`` (a tiny-trained FCDL Chemical checkpoint, seed 0) and
``fixtures/chemical_test1.mcap`` (one recorded closed-loop episode of the noisy test1 task
with that checkpoint: /env_spec, /state, /action, /lcg). Only needed when the message
definitions or the checkpoint format change.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "integration"))

from rosgraph import Graph, ros_environment, save_tiny_checkpoint  # noqa: E402

FIXTURES = HERE / "fixtures"
CHECKPOINT = FIXTURES / "tiny_fcdl.pt"
MCAP = FIXTURES / "chemical_test1.mcap"
SIM = {"env": "chemical", "rule": "full_fork", "task": "test1", "seed": 4, "mechanism_seed": 0}


def main() -> int:
    FIXTURES.mkdir(parents=True, exist_ok=True)
    save_tiny_checkpoint(CHECKPOINT, seed=0)
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        with ros_environment(tmp / "ros_log") as env:
            g = Graph(env, tmp)
            try:
                g.start("recorder", {"output": str(tmp / "run.mcap"), "compression": "zstd"})
                g.start("model_node", {"checkpoint": str(CHECKPOINT), "min_lcg_subscribers": 1})
                g.start("cem_node", {"seed": 1, "min_subscribers": 3})
                sim = g.start("sim_node", {**SIM, "max_episodes": 1, "min_subscribers": 3})
                sim.wait(timeout=120)
                for key in ("cem_node", "model_node", "recorder"):
                    g.stop(key)
            finally:
                g.close()
        from fcdl_sim.ros.mcap_io import mcap_file

        shutil.copy(mcap_file(tmp / "run.mcap"), MCAP)  # the bag's one MCAP file
    print(f"wrote {CHECKPOINT} ({CHECKPOINT.stat().st_size} B), {MCAP} ({MCAP.stat().st_size} B)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
