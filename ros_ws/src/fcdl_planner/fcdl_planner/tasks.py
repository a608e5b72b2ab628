"""Env glue of the MBRL loop: what :mod:`fcdl_planner.mbrl` needs from an environment.

One class per environment (:class:`ChemicalTask`, :class:`MagneticTask`; pick with
:func:`make_task`): the vectorised train/test envs, the planner's reward per task, the clean
states stored in the replay buffer, random and planned actions in the env's and the flat
encoding, the model evaluation of each test and its columns in ``eval.csv``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import torch

from fcdl_planner.cem import PlanResult
from fcdl_planner.rewards import ChemicalReward, MagneticReward, RewardFn


def _np(x: Any) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


class ChemicalTask:
    """Chemical: ``ChemicalVecEnv`` copies, noisy test observations (tests 1-3), match-set
    reward, ID accuracy / OOD accuracy per test level."""

    name = "chemical"
    model_columns = [
        "id/accuracy",
        "id/nll",
        *[f"ood/{t}/accuracy" for t in ("test1", "test2", "test3")],
    ]
    # (eval.csv column, legend label) of the model-metric learning curves
    curves = [
        *[(f"ood/{t}/accuracy", f"OOD {t}") for t in ("test1", "test2", "test3")],
        ("id/accuracy", "ID"),
    ]
    curves_title = "prediction accuracy"

    def __init__(self, cfg: Mapping[str, Any]) -> None:
        from fcdl_sim import chemical

        self.chem = chemical
        self.cfg = cfg
        self.rule = cfg["env"]["rule"]
        self.mechanisms = chemical.Mechanisms.from_seed(int(cfg["seed"]))
        self.spec = chemical.chemical_spec("train")

    def make_env(self, task: str, num_envs: int, noisy: bool) -> Any:
        scale = float(self.cfg["env"]["noise_scale"]) if noisy else 0.0
        return self.chem.ChemicalVecEnv(
            num_envs,
            rule=self.rule,
            task=task,
            noise_scale=scale,
            mechanisms=self.mechanisms,
        )

    @staticmethod
    def episode_length(env: Any) -> int:
        return int(env.max_steps)

    def reward(self, task: str) -> RewardFn:
        return ChemicalReward(self.spec, match=self.chem.match_set(task))

    def clean_states(self, obs: Mapping[str, Any], info: Mapping[str, Any]) -> np.ndarray:
        """Flat one-hot states ``[E, Ds]`` from the env's true colours (never the noisy
        observation)."""
        return self.spec.one_hot_state(np.asarray(info["colors"]))

    def random_actions(self, rng: np.random.Generator, num: int) -> tuple[Any, np.ndarray]:
        """``(env actions, flat actions [E, Da])`` drawn uniformly."""
        idx = rng.integers(0, self.spec.action[0].n, num)
        return idx, self._flat(idx)

    def planned_actions(self, res: PlanResult) -> tuple[Any, np.ndarray]:
        """``(env actions, flat actions)`` of a plan's first step."""
        idx = _np(res.indices[:, 0])
        return idx, self._flat(idx)

    def _flat(self, idx: np.ndarray) -> np.ndarray:
        return np.eye(self.spec.action_width, dtype=np.float32)[idx]

    def noisy_nodes(self, task: str) -> list[int]:
        return list(self.chem.default_noisy_nodes(task))

    def noise_fn(self) -> Callable[..., np.ndarray]:
        spec = self.spec
        n_var, n_cls = spec.num_state, spec.state[0].n

        def fn(flat: np.ndarray, noisy: Sequence[int], scale: float, rng: np.random.Generator):
            colors = np.asarray(flat).reshape(len(flat), n_var, n_cls).argmax(-1)
            out = self.chem.noisy_one_hot(colors, list(noisy), scale, rng)
            return out.reshape(len(flat), -1)

        return fn

    def evaluate_model(
        self, model: Any, buffer: Any, cfg: Mapping[str, Any], step: int
    ) -> dict[str, Any]:
        """ID accuracy (eval split, n-step), OOD accuracy per test level, code usage, SHD."""
        from fcdl_model import metrics as M

        rng = np.random.default_rng([int(cfg["seed"]), 99, step])
        out: dict[str, Any] = {}
        try:
            idm = M.id_metrics(
                model, buffer, cfg["train"]["eval_batch_size"], cfg["model"]["n_step"], "eval", rng
            )
            out["id"] = {"accuracy": idm.get("accuracy"), "nll": idm.get("nll")}
        except RuntimeError as exc:  # no eval-split episode yet
            out["id"] = {"accuracy": None, "nll": None, "error": str(exc)}
        levels = {t: self.noisy_nodes(t) for t in cfg["env"]["test_tasks"]}
        try:
            tr = buffer.sample_transitions(cfg["train"]["ood_batch_size"], True, "all", rng)
        except RuntimeError as exc:
            out["ood"] = {t: {"accuracy": None, "error": str(exc)} for t in levels}
            return out
        ood = M.ood_metrics(
            model, tr, self.spec, self.noise_fn(), levels, cfg["env"]["noise_scale"], rng
        )
        out["ood"] = {t: {"accuracy": v.get("accuracy")} for t, v in ood.items()}
        # code usage: ID = one-step transitions of the eval split (held-out episodes, clean
        # inputs); OOD = the local-context batch with test1's noisy inputs
        idb = buffer.sample_transitions(cfg["train"]["ood_batch_size"], False, "eval", rng)
        usage = {"ID": M.code_usage(model, idb.state, idb.action)}
        if levels:
            first = next(iter(levels))
            noisy = self.noise_fn()(_np(tr.state), levels[first], cfg["env"]["noise_scale"], rng)
            x = torch.as_tensor(np.asarray(noisy, np.float32), device=tr.state.device)
            usage[f"OOD ({first})"] = M.code_usage(model, x, tr.action)
        if all(v is not None for v in usage.values()):
            out["code_usage"] = {k: np.asarray(v).tolist() for k, v in usage.items()}
        true = M.mean_true_graphs(idb)  # edge frequency of the true graphs, by context
        if true:
            out["true_graphs"] = {k: np.asarray(v).tolist() for k, v in true.items()}
        graphs = M.graph_metrics(model, tr, self.spec)
        if graphs is not None:
            out["shd"] = {k: v.get("mean") for k, v in graphs.items() if isinstance(v, dict)}
        found = self.global_graph_record(model)
        if found is not None:
            out["global_graph"] = found
        return out

    def global_graph_record(self, model: Any) -> dict[str, Any] | None:
        """A model's one graph for every sample (Oracle, CDL, GRADER: ``model.graph()``) against
        the true global graph: its rows as "0"/"1" strings, SHD over every entry, and the
        missing and extra edges. None for models without one graph (FCDL, NCD, MLP, ...)."""
        truth = self.spec.global_graph
        if truth is None or not callable(getattr(model, "graph", None)):
            return None
        g = _np(model.graph()).astype(bool)
        t = np.asarray(truth, bool)
        return {
            "edges": ["".join("01"[int(v)] for v in row) for row in g],
            "shd": int((g != t).sum()),
            "missing": int((t & ~g).sum()),
            "extra": int((g & ~t).sum()),
        }

    @staticmethod
    def model_row(model_eval: Mapping[str, Any]) -> dict[str, Any]:
        """The :attr:`model_columns` of one evaluation."""
        row = {
            "id/accuracy": (model_eval.get("id") or {}).get("accuracy"),
            "id/nll": (model_eval.get("id") or {}).get("nll"),
        }
        for t, v in (model_eval.get("ood") or {}).items():
            row[f"ood/{t}/accuracy"] = v.get("accuracy")
        return row

    def close(self) -> None:
        """Nothing to release (vector envs are plain numpy)."""


class MagneticTask:
    """Magnetic: a Gymnasium ``SyncVectorEnv`` of ``MagneticEnv`` copies on ``env.backend``,
    continuous actions, the reaching reward, and the Magnetic model metrics (SHD by event,
    one-step / 3-step errors on the train and test tasks) of
    :func:`fcdl_model.magnetic_eval.evaluate_magnetic`."""

    name = "magnetic"
    model_columns = [
        "id/mse",
        "shd/magnetic",
        "shd/non_magnetic",
        "shd/test",
        "train_task/mse",
        "test_task/mse",
    ]
    curves = [
        ("shd/magnetic", "SHD magnetic"),
        ("shd/non_magnetic", "SHD non-magnetic"),
        ("shd/test", "SHD test task"),
    ]
    curves_title = "SHD of the graphs used (lower is better)"
    test_transitions = 2000  # random-policy test-task transitions for the OOD errors

    def __init__(self, cfg: Mapping[str, Any]) -> None:
        from fcdl_sim.magnetic import magnetic_spec

        self.cfg = cfg
        self.backend = cfg["env"]["backend"]
        self.spec = magnetic_spec("train")
        self.low = np.array([v.low for v in self.spec.action], np.float32).reshape(-1)
        self.high = np.array([v.high for v in self.spec.action], np.float32).reshape(-1)
        self._envs: dict[tuple[str, int], Any] = {}
        self._test_buffer: Any = None

    def make_env(self, task: str, num_envs: int, noisy: bool) -> Any:
        """A cached ``SyncVectorEnv`` of ``num_envs`` Magnetic envs (robosuite envs are slow
        to build; every use resets them with explicit seeds). ``noisy`` has no meaning here."""
        key = (task, int(num_envs))
        if key not in self._envs:
            import gymnasium as gym
            from fcdl_sim.magnetic import MagneticEnv

            fns = [(lambda: MagneticEnv(task=task, backend=self.backend)) for _ in range(num_envs)]
            self._envs[key] = gym.vector.SyncVectorEnv(fns)
        return self._envs[key]

    @staticmethod
    def episode_length(env: Any) -> int:
        return int(env.envs[0].unwrapped.horizon)

    def reward(self, task: str) -> RewardFn:
        return MagneticReward(self.spec)

    def clean_states(self, obs: Mapping[str, Any], info: Mapping[str, Any]) -> np.ndarray:
        """The observed states (Magnetic observations carry no sensor noise)."""
        return np.asarray(obs["state"], np.float32)

    def random_actions(self, rng: np.random.Generator, num: int) -> tuple[Any, np.ndarray]:
        a = rng.uniform(self.low, self.high, (num, self.low.size)).astype(np.float32)
        return a, a

    def planned_actions(self, res: PlanResult) -> tuple[Any, np.ndarray]:
        a = _np(res.actions).astype(np.float32)
        return a, a

    def test_buffer(self) -> Any:
        """Random-policy transitions of the ``test`` task (collected once per run, seeded)."""
        if self._test_buffer is None:
            from fcdl_model.magnetic_eval import collect_magnetic
            from fcdl_model.replay import EpisodeReplayBuffer

            seed = int(self.cfg["seed"])
            spec, data = collect_magnetic(
                "test", self.backend, self.test_transitions, np.random.default_rng([seed, 3])
            )
            buf = EpisodeReplayBuffer(spec, 10**6, 1.0, 0, seed=seed + 2_000_003)
            buf.add_episodes(**data)
            self._test_buffer = buf
        return self._test_buffer

    def evaluate_model(
        self, model: Any, buffer: Any, cfg: Mapping[str, Any], step: int
    ) -> dict[str, Any]:
        """SHD by event, train/test-task prediction errors, code usage (no graphs)."""
        from fcdl_model.magnetic_eval import evaluate_magnetic

        tr = cfg["train"]
        ev_cfg = {
            "eval": {
                "id_batch": tr["eval_batch_size"],
                "n_step": cfg["model"]["n_step"],
                "shd_batch": tr["ood_batch_size"],
            }
        }
        try:
            ev = evaluate_magnetic(
                model, buffer, self.test_buffer(), ev_cfg, int(cfg["seed"]) + step, False
            )
        except RuntimeError as exc:  # no eval-split episode yet
            return {"error": str(exc)}
        usage = ev.get("code_usage")
        out = {
            "id": {"mse": ev["id"].get("mse")},
            "shd": {
                "magnetic": ev["shd_event"]["magnetic"],
                "non_magnetic": ev["shd_event"]["non_magnetic"],
                "test": ev["test_task"]["shd"]["all"]["mean"],
            },
            "train_task": ev["train_task"],
            "test_task": {"one_step": ev["test_task"]["one_step"]},
        }
        if usage:
            names = {"id": "ID", "magnetic": "magnetic", "non-magnetic": "non-magnetic"}
            names["test"] = "test task"
            out["code_usage"] = {names[k]: v for k, v in usage.items() if k in names}
        return out

    @staticmethod
    def model_row(model_eval: Mapping[str, Any]) -> dict[str, Any]:
        shd = model_eval.get("shd") or {}
        return {
            "id/mse": (model_eval.get("id") or {}).get("mse"),
            "shd/magnetic": shd.get("magnetic"),
            "shd/non_magnetic": shd.get("non_magnetic"),
            "shd/test": shd.get("test"),
            "train_task/mse": (model_eval.get("train_task") or {}).get("mse"),
            "test_task/mse": ((model_eval.get("test_task") or {}).get("one_step") or {}).get(
                "mse"
            ),
        }

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()


TASKS: dict[str, type[ChemicalTask] | type[MagneticTask]] = {
    "chemical": ChemicalTask,
    "magnetic": MagneticTask,
}


def make_task(cfg: Mapping[str, Any]) -> ChemicalTask | MagneticTask:
    """The glue of ``cfg["env"]["name"]``."""
    name = cfg["env"]["name"]
    if name not in TASKS:
        raise ValueError(f"env.name: unknown environment {name!r}")
    return TASKS[name](cfg)
