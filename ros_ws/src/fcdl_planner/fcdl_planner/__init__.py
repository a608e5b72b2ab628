"""fcdl_planner: batched CEM planner, task rewards and the model-based RL loop.

Pure Python + PyTorch (no ROS imports here; only ``cem_node`` imports rclpy).

* :class:`~fcdl_planner.cem.CEMPlanner` / :class:`~fcdl_planner.cem.CEMConfig` — batched CEM
  that sees the model only through ``rollout(states [B, Ds], actions [B, H, Da]) -> [B, H, Ds]``;
* :mod:`fcdl_planner.rewards` — ``ChemicalReward``, ``MagneticReward``, ``make_reward``;
* :mod:`fcdl_planner.mbrl` — the MBRL loop (``train``, console script ``train``);
  ``fcdl_planner.model_rollout(model)`` is its planner view of a model (loaded lazily);
* :mod:`fcdl_planner.config` — YAML config + ``--set`` overrides (``load_config``).
"""

from __future__ import annotations

from fcdl_planner.cem import CEMConfig, CEMPlanner, PlanResult
from fcdl_planner.config import ConfigError, load_config
from fcdl_planner.rewards import ChemicalReward, MagneticReward, make_reward


def __getattr__(name: str) -> object:
    """Lazy ``model_rollout`` (the MBRL loop's adapter; importing the loop is not free)."""
    if name == "model_rollout":
        from fcdl_planner.mbrl import model_rollout

        return model_rollout
    raise AttributeError(f"module 'fcdl_planner' has no attribute {name!r}")


__all__ = [
    "CEMConfig",
    "CEMPlanner",
    "ChemicalReward",
    "ConfigError",
    "MagneticReward",
    "PlanResult",
    "load_config",
    "make_reward",
    "model_rollout",
]
