"""The clean-encoding test that gates model_node's online learning: clean Chemical states
pass, noisy-sensor readings (the test tasks' corrupted nodes) and non-finite values do not."""

from __future__ import annotations

import numpy as np
import pytest
from fcdl_sim.chemical import ChemicalVecEnv, chemical_spec

pytest.importorskip("fcdl_msgs", reason="source scripts/env.sh")
from fcdl_sim.ros.convert import is_clean_state  # noqa: E402


def test_clean_and_noisy_chemical_states() -> None:
    spec = chemical_spec()
    clean_env = ChemicalVecEnv(4, rule="full_fork", task="train", mechanism_seed=0)
    noisy_env = ChemicalVecEnv(4, rule="full_fork", task="test1", mechanism_seed=0)
    clean = clean_env.reset(seed=1)[0]["state"].reshape(4, -1)
    noisy = noisy_env.reset(seed=1)[0]["state"].reshape(4, -1)
    assert all(is_clean_state(spec, s) for s in clean)
    assert not any(is_clean_state(spec, s) for s in noisy)
    bad = clean[0].copy()
    bad[3] = np.nan
    assert not is_clean_state(spec, bad)
    soft = clean[0].copy()
    soft[:5] = 0.2  # a block that sums to one but is not a one-hot
    assert not is_clean_state(spec, soft)
    assert not is_clean_state(spec, clean[0][:-1])
