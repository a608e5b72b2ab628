"""The simulator logic of ``sim_node`` without ROS: env construction, seeding, episodes.

:class:`SimCore` is shared by the node and by in-process runs (tests, benchmarks), so the
closed loop over ROS and in-process see identical environment streams: the first reset is
seeded with ``seed`` (negative: OS entropy), later resets continue the env's own generator.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

import fcdl_sim
from fcdl_sim.spec import FactoredSpec

from .convert import StateRecord

ENVS = {"chemical": fcdl_sim.CHEMICAL_ID, "magnetic": fcdl_sim.MAGNETIC_ID}


@dataclass
class SimConfig:
    """Simulator parameters (the ``sim_node`` ROS parameters carry the same names)."""

    env: str = "chemical"
    rule: str = "full_fork"
    task: str = "train"
    noise: float = 100.0  # sensor noise scale sigma on the task's noisy nodes
    noisy_nodes: list[int] = field(default_factory=list)  # empty: the task's default
    mechanism_seed: int = 0  # Chemical: seed of the mechanism networks (a run's "world")
    mechanisms: str = ""  # Chemical: path of saved mechanisms (.npz), overrides the seed
    seed: int = 0  # seed of the first reset (negative: OS entropy)
    max_episodes: int = 0  # 0: unlimited
    max_steps: int = 0  # episode length; 0: the env's own (Chemical 25)
    backend: str = "robosuite"  # Magnetic: robosuite (the Panda) or mujoco (same scene, fast)


class ConfigError(ValueError):
    """An invalid :class:`SimConfig` field; ``field`` names it (the node parameter)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


CHEMICAL_TASKS = ("train", "test1", "test2", "test3")
MAGNETIC_TASKS = ("train", "test")


def validate_config(cfg: SimConfig) -> None:
    """Raise :class:`ConfigError` naming the first invalid field (checked before building)."""
    if cfg.env not in ENVS:
        raise ConfigError("env", f"unknown environment {cfg.env!r} (known: {sorted(ENVS)})")
    if cfg.env == "chemical":
        from fcdl_sim.chemical.constants import NUM_NODES

        if cfg.task not in CHEMICAL_TASKS:
            raise ConfigError("task", f"Chemical task {cfg.task!r} not in {CHEMICAL_TASKS}")
        if cfg.rule not in ("full_fork", "full_chain"):
            raise ConfigError("rule", f"Chemical rule {cfg.rule!r}: full_fork or full_chain")
        bad = [i for i in cfg.noisy_nodes if not 0 <= int(i) < NUM_NODES]
        if bad:
            raise ConfigError("noisy_nodes", f"node indices {bad} outside 0..{NUM_NODES - 1}")
        if cfg.mechanisms:
            _check_mechanisms(cfg.mechanisms)
    else:
        if cfg.task not in MAGNETIC_TASKS:
            raise ConfigError("task", f"Magnetic task {cfg.task!r} not in {MAGNETIC_TASKS}")
        if cfg.noisy_nodes:
            raise ConfigError("noisy_nodes", "Magnetic has no noisy sensor (use [-1])")
        if cfg.mechanisms:
            raise ConfigError("mechanisms", "Chemical only (Magnetic has no mechanisms)")


def _check_mechanisms(path: str) -> None:
    """A saved mechanisms file loads (``Mechanisms.load``) and has the Chemical shapes."""
    from fcdl_sim.chemical.mechanisms import Mechanisms

    try:
        Mechanisms.load(path)
    except KeyError as exc:
        raise ConfigError("mechanisms", f"{path!r} lacks the array {exc}") from None
    except (OSError, ValueError, EOFError) as exc:
        raise ConfigError("mechanisms", f"cannot load {path!r}: {exc}") from None


def make_env(cfg: SimConfig, task: str | None = None) -> gym.Env:
    """Build the Gymnasium env of a config (``task`` overrides ``cfg.task``)."""
    if cfg.env not in ENVS:
        raise ValueError(f"env: unknown environment {cfg.env!r} (known: {sorted(ENVS)})")
    task = cfg.task if task is None else task
    kwargs: dict[str, Any] = {"task": task}
    if cfg.env == "chemical":
        kwargs.update(rule=cfg.rule, noise_scale=float(cfg.noise))
        if cfg.max_steps > 0:
            kwargs["max_steps"] = int(cfg.max_steps)
        if cfg.noisy_nodes:
            kwargs["noisy_nodes"] = [int(i) for i in cfg.noisy_nodes]
        if cfg.mechanisms:
            kwargs["mechanisms"] = cfg.mechanisms
        else:
            kwargs["mechanism_seed"] = int(cfg.mechanism_seed)
    else:  # Magnetic: no sensor noise parameter; horizon = episode length
        kwargs["backend"] = cfg.backend
        if cfg.max_steps > 0:
            kwargs["horizon"] = int(cfg.max_steps)
    return fcdl_sim.make(cfg.env, disable_env_checker=True, **kwargs)


class SimCore:
    """One env, its episode/step counters and the current observed state."""

    def __init__(self, cfg: SimConfig) -> None:
        self.cfg = cfg
        self.task = cfg.task
        self.env = make_env(cfg)
        self.episode = -1  # becomes 0 at the first reset
        self.step_count = 0
        self.current: StateRecord | None = None
        self.returns: list[float] = []  # return of every finished episode
        self._return = 0.0
        self._seeded = False

    # ----------------------------------------------------------------- properties
    @property
    def spec(self) -> FactoredSpec:
        return fcdl_sim.factored_spec(self.env)

    @property
    def rule(self) -> str:
        return str(getattr(self.env.unwrapped, "rule", "")) if self.cfg.env == "chemical" else ""

    @property
    def goal_width(self) -> int:
        space = self.env.observation_space["goal"]
        return int(np.prod(space.shape))

    def match_indices(self) -> np.ndarray:
        mask = getattr(self.env.unwrapped, "match_mask", None)
        if mask is None:
            return np.arange(self.spec.num_state)
        return np.flatnonzero(np.asarray(mask, dtype=bool))

    @property
    def finished(self) -> bool:
        """True when ``max_episodes`` episodes have ended."""
        return self.cfg.max_episodes > 0 and len(self.returns) >= self.cfg.max_episodes

    @property
    def started_all(self) -> bool:
        return self.cfg.max_episodes > 0 and self.episode + 1 >= self.cfg.max_episodes

    # ----------------------------------------------------------------- episodes
    def reset(self, seed: int | None = None, task: str | None = None) -> StateRecord:
        """Start the next episode (``seed``/``task`` as in the ResetEnv service)."""
        if task and task != self.task:
            env = make_env(self.cfg, task)  # may raise: keep the old env until this worked
            self.env.close()
            self.env, self.task = env, task
            self._seeded = False
        if seed is None and not self._seeded and self.cfg.seed >= 0:
            seed = int(self.cfg.seed)
        obs, _info = self.env.reset(seed=seed)
        self._seeded = True
        self.episode += 1
        self.step_count = 0
        self._return = 0.0
        self.current = self._record(obs, 0.0, False, False, bool(_info.get("success", False)))
        return self.current

    def step(self, env_action: Any) -> StateRecord:
        """Apply one action; the returned record says whether the episode ended."""
        obs, reward, terminated, truncated, info = self.env.step(env_action)
        self.step_count += 1
        self._return += float(reward)
        if self.cfg.max_steps > 0 and self.step_count >= self.cfg.max_steps:
            truncated = True
        done = bool(terminated or truncated)
        self.current = self._record(obs, float(reward), bool(terminated), bool(truncated),
                                    bool(info.get("success", False)))  # fmt: skip
        if done:
            self.returns.append(self._return)
        return self.current

    def env_action(self, flat_action: np.ndarray) -> Any:
        """Flat action ``[Da]`` -> what ``env.step`` takes (class index or float vector)."""
        spec = self.spec
        parts: list[Any] = []
        for var, sl in zip(spec.action, spec.action_slices()):
            block = flat_action[sl]
            parts.append(int(np.argmax(block)) if var.kind == "categorical" else block)
        if len(parts) == 1:
            return parts[0]
        if all(v.kind == "continuous" for v in spec.action):
            return np.concatenate(parts).astype(np.float32)
        return tuple(parts)

    def _record(self, obs: dict, reward: float, terminated: bool, truncated: bool,
                success: bool) -> StateRecord:  # fmt: skip
        return StateRecord(
            episode=self.episode,
            step=self.step_count,
            state=np.asarray(obs["state"], dtype=np.float32).ravel(),
            goal=np.asarray(obs["goal"], dtype=np.float32).ravel(),
            match=self.match_indices(),
            reward=reward,
            terminated=terminated,
            truncated=truncated,
            success=success,
        )

    def close(self) -> None:
        self.env.close()
