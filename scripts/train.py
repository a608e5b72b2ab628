#!/usr/bin/env python3
"""Run (or resume) the FCDL model-based RL loop on Chemical or Magnetic.

Examples::

    .venv/bin/python scripts/train.py --model fcdl --rule full_fork --seed 1
    .venv/bin/python scripts/train.py --model mlp --steps 3000 --set train.test_freq=500
    .venv/bin/python scripts/train.py --run-dir runs/x --resume      # continue a run
    .venv/bin/python scripts/train.py --env magnetic --model ncd --steps 2000

Config: ros_ws/src/fcdl_planner/config/mbrl_chemical.yaml (defaults; mbrl_magnetic.yaml with
--env magnetic), --config FILE,
--set key.sub=value. Outputs: see docs/training.md.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for pkg in ("fcdl_sim", "fcdl_model", "fcdl_planner"):
    path = str(ROOT / "ros_ws" / "src" / pkg)
    if path not in sys.path:
        sys.path.insert(0, path)

from fcdl_planner.mbrl import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
