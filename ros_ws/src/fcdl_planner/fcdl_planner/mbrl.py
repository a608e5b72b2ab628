"""Model-based RL loop: random warm-up, CEM acting with one model update per loop step,
periodic downstream tests and ID/OOD prediction accuracy (see docs/training.md).

``python scripts/train.py --model fcdl --rule full_fork --seed 1 [--set key=value ...]``
or the console script ``train``. Outputs of a run directory:

* ``config.yaml`` — the resolved configuration;
* ``metrics.jsonl`` — every record (``kind``: ``episode``, ``eval``, ``timing``);
* ``train.csv`` (one row per finished training episode) and ``eval.csv`` (one row per
  evaluation) — the same numbers as the JSONL, schema in docs/training.md;
* ``checkpoint/`` — ``model.pt`` (``fcdl_model.checkpoint``), ``replay.npz``,
  ``loop_state.pt`` (optimizer, step, RNG states; tensors only, ``weights_only`` load) and
  ``loop_state.json``; written to a fresh directory and switched atomically via
  ``checkpoint.json``; ``--resume`` continues from it exactly;
* ``plots/`` — learning curves, code-usage histograms and per-code LCGs;
* ``done.json`` — final summary (the marker that a run has finished).

Checkpoints are taken at episode boundaries (all envs have fixed-length episodes that end
together), so the env state at a checkpoint is just the RNG state of each env copy.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fcdl_planner.cem import CEMConfig, CEMPlanner
from fcdl_planner.config import (
    ConfigError,
    add_cli_args,
    config_from_args,
    default_run_dir,
    dump_config,
    load_config,
)
from fcdl_planner.tasks import TASKS, ChemicalTask, MagneticTask, make_task

DOWNSTREAM_TASKS = {"chemical": ("test1", "test2", "test3"), "magnetic": ("test",)}


def eval_columns(env: str = "chemical") -> list[str]:
    """The ``eval.csv`` columns of an env's runs."""
    return [
        "step",
        "n_samples",
        "updates",
        "wall_s",
        *[f"{t}/{k}" for t in DOWNSTREAM_TASKS[env] for k in ("return", "success")],
        *TASKS[env].model_columns,
        "train/return_recent",
    ]


EVAL_COLUMNS = eval_columns("chemical")
TRAIN_COLUMNS = [
    "step",
    "episode",
    "n_samples",
    "return_mean",
    "success",
    "explored_frac",
    "pred_loss",
    "grad_norm",
    "wall_s",
]


# ---------------------------------------------------------------------------------- helpers
def model_rollout(model: Any) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """The planner's view of a model: eval-mode, no-grad ``rollout(states, actions) -> states``."""

    def fn(states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        was = bool(getattr(model, "training", False))
        model.eval()
        try:
            with torch.no_grad():
                return model.rollout(states, actions).states
        finally:
            if was:
                model.train()

    return fn


def chemical_true_rollout(
    mechanisms: Any, rule: str, spec: Any, mode: str = "argmax", seed: int = 0
) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """A rollout callable that uses the env's true mechanisms (``step_colors``).

    ``mode="argmax"``: deterministic most-likely-colour dynamics (what the planner tests use);
    ``"sample"``: stochastic, from a Generator seeded with ``seed``.
    """
    from fcdl_sim.chemical import step_colors

    n_var = spec.num_state
    n_cls = spec.state[0].n
    rng = np.random.default_rng(seed) if mode == "sample" else None

    def fn(states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        colors = states.reshape(states.shape[0], n_var, n_cls).argmax(-1).cpu().numpy()
        acts = actions.argmax(-1).cpu().numpy()  # [B, H]
        out = []
        for h in range(acts.shape[1]):
            colors = step_colors(colors, acts[:, h], mechanisms, rule, rng, mode=mode)
            out.append(colors)
        idx = torch.as_tensor(np.stack(out, axis=1), device=states.device)
        return torch.nn.functional.one_hot(idx, n_cls).float().reshape(*idx.shape[:2], -1)

    return fn


def _np(x: Any) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def _jsonable(x: Any) -> Any:
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, torch.Tensor):
        return x.tolist()
    return x


def _env_seeds(seed: int, num: int, stride: int, episode: int | None = None) -> list[int]:
    """Per-copy reset seeds: two streams that never meet for fewer than 100 copies.

    Test envs (``episode=None``) use ``seed + stride * k``, the reference's per-copy seeds, at
    every evaluation. Training episode ``e`` (from 0) adds ``10**6 * (e + 1)``, so no training
    episode starts from a test episode's initial state and goal."""
    offset = 0 if episode is None else 1_000_000 * (int(episode) + 1)
    return [int(seed + stride * k + offset) for k in range(num)]


def _obs(obs: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """``(state [E, Ds], goal [E, Ds or N])`` float tensors from a vector-env observation."""
    state = np.asarray(obs["state"], np.float32)
    return (
        torch.as_tensor(state.reshape(state.shape[0], -1)),
        torch.as_tensor(np.asarray(obs["goal"], np.float32)),
    )


# ---------------------------------------------------------------------------------- eval
def evaluate_downstream(
    task_glue: ChemicalTask | MagneticTask,
    rollout: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    cfg: Mapping[str, Any],
    device: torch.device,
) -> dict[str, dict[str, float]]:
    """One episode per test env and task; deterministic CEM on the test observations
    (Chemical: noisy).

    Test envs are re-created with the same seeds (``seed + stride * k``) and the planner with
    the same seed at every call, so every evaluation sees identical initial states/targets.
    """
    env_cfg = cfg["env"]
    out: dict[str, dict[str, float]] = {}
    spec = task_glue.spec
    for task in env_cfg["test_tasks"]:
        env = task_glue.make_env(task, env_cfg["num_test_envs"], noisy=True)
        planner = CEMPlanner(
            spec,
            rollout,
            task_glue.reward(task),
            CEMConfig.from_dict(cfg["cem"]),
            seed=int(cfg["seed"]) + 7_777,
            device=device,
        )
        seeds = _env_seeds(int(cfg["seed"]), env_cfg["num_test_envs"], env_cfg["seed_stride"])
        obs, info = env.reset(seed=seeds)
        ret = np.zeros(env_cfg["num_test_envs"])
        success = np.zeros(env_cfg["num_test_envs"], bool)
        done = False
        while not done:
            s, g = _obs(obs)
            res = planner.plan(s.to(device), g.to(device), deterministic=True)
            actions, _ = task_glue.planned_actions(res)
            obs, r, term, trunc, info = env.step(actions)
            ret += np.asarray(r, float)
            success |= np.asarray(info["success"], bool)
            done = bool(np.all(np.asarray(term) | np.asarray(trunc)))
        out[task] = {"return": float(ret.mean()), "success": float(success.mean())}
    return out


# ---------------------------------------------------------------------------------- outputs
class RunFiles:
    """Metrics files of a run directory (JSONL + two CSVs), truncatable on resume."""

    def __init__(self, run_dir: Path, env: str = "chemical") -> None:
        self.dir = run_dir
        self.env = env
        self.eval_cols = eval_columns(env)
        self.jsonl = run_dir / "metrics.jsonl"
        self.train_csv = run_dir / "train.csv"
        self.eval_csv = run_dir / "eval.csv"

    def start(self) -> None:
        self.jsonl.write_text("")
        for path, cols in ((self.train_csv, TRAIN_COLUMNS), (self.eval_csv, self.eval_cols)):
            with open(path, "w", newline="") as f:
                csv.writer(f).writerow(cols)

    def truncate(self, step: int) -> None:
        """Drop records written after the checkpoint at loop step ``step`` (crash recovery)."""
        if self.jsonl.exists():
            keep = [
                line
                for line in self.jsonl.read_text().splitlines()
                if line.strip() and json.loads(line).get("step", 0) <= step
            ]
            self.jsonl.write_text("".join(x + "\n" for x in keep))
        for path, cols in ((self.train_csv, TRAIN_COLUMNS), (self.eval_csv, self.eval_cols)):
            rows = []
            if path.exists():
                with open(path, newline="") as f:
                    rows = [r for r in csv.DictReader(f) if int(r["step"]) <= step]
            with open(path, "w", newline="") as f:
                w = csv.DictWriter(f, cols)
                w.writeheader()
                w.writerows(rows)

    def record(self, rec: Mapping[str, Any]) -> None:
        with open(self.jsonl, "a") as f:
            f.write(json.dumps(_jsonable(rec)) + "\n")
        if rec["kind"] == "episode":
            self._csv(self.train_csv, TRAIN_COLUMNS, rec)
        elif rec["kind"] == "eval":
            self._csv(self.eval_csv, self.eval_cols, flatten_eval(rec))

    @staticmethod
    def _csv(path: Path, cols: Sequence[str], rec: Mapping[str, Any]) -> None:
        with open(path, "a", newline="") as f:
            csv.writer(f).writerow(["" if rec.get(c) is None else rec.get(c) for c in cols])

    def read(self, kind: str) -> list[dict[str, Any]]:
        if not self.jsonl.exists():
            return []
        recs = [json.loads(x) for x in self.jsonl.read_text().splitlines() if x.strip()]
        return [r for r in recs if r.get("kind") == kind]


def flatten_eval(rec: Mapping[str, Any]) -> dict[str, Any]:
    """An ``eval`` record as one flat row (the ``eval.csv`` columns)."""
    row: dict[str, Any] = {k: rec.get(k) for k in ("step", "n_samples", "updates", "wall_s")}
    for t, v in rec.get("downstream", {}).items():
        row[f"{t}/return"] = v["return"]
        row[f"{t}/success"] = v["success"]
    row.update(TASKS[rec.get("env", "chemical")].model_row(rec.get("model") or {}))
    row["train/return_recent"] = rec.get("train_return_recent")
    return row


def write_plots(run_dir: Path, files: RunFiles, spec: Any, last_model_eval: Any, model: Any):
    """Learning curves, code-usage histograms and per-code LCGs under ``run_dir/plots``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from fcdl_model import metrics as M
    from fcdl_model import plots

    pdir = run_dir / "plots"
    pdir.mkdir(exist_ok=True)
    evals = [flatten_eval(r) for r in files.read("eval")]
    eps = files.read("episode")
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.4))
    if eps:
        axes[0].plot([e["step"] for e in eps], [e["return_mean"] for e in eps], lw=0.8)
    axes[0].set_title("training return")
    for t in DOWNSTREAM_TASKS[files.env]:
        pts = [(e["step"], e[f"{t}/return"]) for e in evals if e.get(f"{t}/return") is not None]
        if pts:
            axes[1].plot(*zip(*pts), marker="o", label=t)
    glue = TASKS[files.env]
    for col, label in glue.curves:
        pts = [(e["step"], e[col]) for e in evals if e.get(col) is not None]
        if pts:
            axes[2].plot(*zip(*pts), marker="o", label=label)
    axes[1].set_title("downstream return")
    axes[2].set_title(glue.curves_title)
    for ax in axes:
        ax.set_xlabel("loop step")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(pdir / "learning_curves.png", dpi=90)
    plt.close(fig)
    written = [pdir / "learning_curves.png"]
    usage = (last_model_eval or {}).get("code_usage")
    if usage:
        written.append(plots.plot_code_usage(usage, pdir / "code_usage.png"))
    graphs = M.code_graphs(model)
    if graphs is not None:
        written.append(
            plots.plot_code_graphs(
                graphs,
                pdir / "code_graphs.png",
                spec.state_names,
                spec.action_names,
                true_graphs={
                    k: np.asarray(v)
                    for k, v in ((last_model_eval or {}).get("true_graphs") or {}).items()
                },
                usage=(usage or {}).get("ID"),
            )
        )
    return written


class PhaseClock:
    """Wall-clock and process-CPU seconds per loop phase (CPU time is robust to other
    processes on a shared machine; with one torch thread it approximates unloaded wall time)."""

    PHASES = ("env", "plan", "update", "eval", "checkpoint")

    def __init__(self, state: Mapping[str, Any] | None = None) -> None:
        self.wall = dict.fromkeys(self.PHASES, 0.0)
        self.cpu = dict.fromkeys(self.PHASES, 0.0)
        if state:
            if "wall" in state:
                self.wall.update(state["wall"])
                self.cpu.update(state.get("cpu", {}))
            else:  # flat {phase: wall seconds}
                self.wall.update(state)

    @staticmethod
    def mark() -> tuple[float, float]:
        return time.perf_counter(), time.process_time()

    def add(self, phase: str, since: tuple[float, float]) -> tuple[float, float]:
        now = self.mark()
        self.wall[phase] += now[0] - since[0]
        self.cpu[phase] += now[1] - since[1]
        return now

    def state(self) -> dict[str, dict[str, float]]:
        return {"wall": dict(self.wall), "cpu": dict(self.cpu)}


# ---------------------------------------------------------------------------------- checkpoints
def _save_checkpoint(run_dir: Path, state: dict[str, Any], model: Any, buffer: Any) -> None:
    """Write a complete checkpoint into a fresh directory, then switch ``checkpoint.json``.

    The loop resumes from ``loop_state.pt`` (model + optimizer state dicts, RNG states);
    ``model.pt`` is the portable model checkpoint of ``fcdl_model.checkpoint`` (spec, config,
    version) for the model node and offline tools.
    """
    from fcdl_model.checkpoint import save_checkpoint

    step = int(state["json"]["step"])
    target = run_dir / f"checkpoint-{step:07d}"
    if target.exists():
        shutil.rmtree(target)
    target.mkdir()
    save_checkpoint(target / "model.pt", model, extra={"step": step})
    buffer.save(target / "replay.npz")
    torch.save(state["tensors"], target / "loop_state.pt")
    (target / "loop_state.json").write_text(json.dumps(_jsonable(state["json"])))
    ptr = run_dir / "checkpoint.json"
    tmp = run_dir / "checkpoint.json.tmp"
    tmp.write_text(json.dumps({"dir": target.name, "step": step}))
    os.replace(tmp, ptr)
    for old in run_dir.glob("checkpoint-*"):
        if old.is_dir() and old.name != target.name:
            shutil.rmtree(old, ignore_errors=True)


def _latest_checkpoint(run_dir: Path) -> Path | None:
    ptr = run_dir / "checkpoint.json"
    if not ptr.exists():
        return None
    return run_dir / json.loads(ptr.read_text())["dir"]


# ---------------------------------------------------------------------------------- loop
class MBRLLoop:
    """The MBRL loop of one run, its phases found by name: :meth:`act` (warm-up random
    actions, then CEM), :meth:`update` (one loop step's gradient updates), :meth:`evaluate`
    (downstream tests + ID/OOD metrics + plots), :meth:`checkpoint`, :meth:`run_episode` and
    :meth:`run`. Construction builds (or, with ``resume``, restores) everything a run holds."""

    def __init__(
        self, cfg: dict[str, Any], run_dir: str | Path | None = None, resume: bool = False
    ) -> None:
        from fcdl_model import build_model
        from fcdl_model.runtime import keep_freed_memory, thread_layout
        from fcdl_model.trainer import Trainer

        keep_freed_memory()
        run_dir = Path(run_dir) if run_dir is not None else default_run_dir(cfg)
        ckpt = _latest_checkpoint(run_dir) if resume else None
        if resume and (run_dir / "config.yaml").exists():
            saved = load_config(run_dir / "config.yaml")
            budget = cfg["train"]["total_steps"]
            cfg = saved
            cfg["train"]["total_steps"] = max(budget, saved["train"]["total_steps"])
        elif not resume and (run_dir / "config.yaml").exists():
            raise FileExistsError(f"{run_dir} already holds a run; pass --resume or another dir")
        run_dir.mkdir(parents=True, exist_ok=True)
        dump_config(cfg, run_dir / "config.yaml")
        if cfg["torch_threads"]:
            torch.set_num_threads(int(cfg["torch_threads"]))
        print(thread_layout(cfg["torch_threads"]), file=sys.stderr, flush=True)
        self.cfg, self.run_dir = cfg, run_dir
        self.seed = seed = int(cfg["seed"])
        self.device = device = torch.device(cfg["device"])
        self.E = int(cfg["env"]["num_envs"])
        self.tr_cfg = cfg["train"]
        self.total, self.init = int(self.tr_cfg["total_steps"]), int(self.tr_cfg["init_steps"])
        self.stride = int(cfg["env"]["seed_stride"])

        self.glue = glue = make_task(cfg)
        self.spec = glue.spec
        self.env = glue.make_env("train", self.E, noisy=False)
        self.T = glue.episode_length(self.env)
        build = (cfg["model"]["name"], self.spec, cfg["model"]["config"], str(device), seed)
        self.model = build_model(*build)
        # train.overlap: the planner works on a copy, synchronised before every update, so
        # that the update can run beside the plan in a second thread
        self.overlap = bool(cfg["train"]["overlap"])
        self.plan_model = build_model(*build) if self.overlap else self.model
        self._updater = ThreadPoolExecutor(1, "update") if self.overlap else None
        self.files = RunFiles(run_dir, glue.name)
        self.planner = CEMPlanner(
            self.spec,
            model_rollout(self.plan_model),
            glue.reward("train"),
            CEMConfig.from_dict(cfg["cem"]),
            seed=seed + 1,
            device=device,
        )
        self.act_rng = np.random.default_rng([seed, 2])
        self.step = self.episode = self.updates = 0
        self.clock = PhaseClock()
        self.wall0 = 0.0
        self.last_model_eval: dict[str, Any] | None = None
        self.recent: list[float] = []
        self.opt = self.model.make_optimizer()  # model.config.lr; None without parameters
        if ckpt is not None:
            self._restore(ckpt)
        else:
            self.buffer = self._new_buffer()
            self.files.start()
        self.trainer = Trainer(  # the project's one update (fcdl_model.trainer)
            self.model,
            self.buffer,
            batch_size=cfg["model"]["batch_size"],
            n_step=cfg["model"]["n_step"],
            held_out_batch_size=self.tr_cfg["eval_batch_size"],
            optimizer=self.opt,
        )
        self.trainer.step = self.updates

    # ------------------------------------------------------------------ state
    def _new_buffer(self) -> Any:
        from fcdl_model.replay import EpisodeReplayBuffer

        cfg = self.cfg
        return EpisodeReplayBuffer(
            self.spec,
            capacity=cfg["replay"]["capacity"],
            train_fraction=cfg["env"]["train_flag_prob"],
            max_sample_time=cfg["replay"]["max_sample_time"],
            seed=self.seed + 3,
            device=self.device,
        )

    def _restore(self, ckpt: Path) -> None:
        from fcdl_model.replay import EpisodeReplayBuffer

        st = torch.load(ckpt / "loop_state.pt", map_location="cpu", weights_only=True)
        self.model.load_state_dict(st["model"])
        self.buffer = EpisodeReplayBuffer.load(ckpt / "replay.npz", device=self.device)
        js = json.loads((ckpt / "loop_state.json").read_text())
        if self.opt is not None and st.get("optimizer") is not None:
            self.opt.load_state_dict(st["optimizer"])
        torch.set_rng_state(st["torch_rng"])
        self.planner.load_state_dict({"gen": st["planner_gen"], "prev": None})
        self.act_rng.bit_generator.state = js["act_rng"]
        self.step, self.episode, self.updates = js["step"], js["episode"], js["updates"]
        self.clock, self.wall0 = PhaseClock(js["timing"]), js["wall_s"]
        self.last_model_eval = js.get("last_model_eval")
        self.recent = list(js.get("recent", []))
        self.files.truncate(self.step)

    def _wall(self) -> float:
        return self.wall0 + time.time() - self.t_start

    # ------------------------------------------------------------------ phases
    def act(self, s: torch.Tensor, g: torch.Tensor) -> tuple[Any, np.ndarray, bool]:
        """``(env actions, flat actions, explored)`` for the current states: uniform random
        during the warm-up, CEM with epsilon-exploration after it."""
        if self.step < self.init:
            env_a, flat_a = self.glue.random_actions(self.act_rng, self.E)
            return env_a, flat_a, False
        self.plan_model.eval()
        res = self.planner.plan(s.to(self.device), g.to(self.device), deterministic=False)
        env_a, flat_a = self.glue.planned_actions(res)
        return env_a, flat_a, bool(res.explored)

    def update(self) -> list[dict[str, float]]:
        """The gradient updates of one loop step (``train.updates_per_step`` calls of
        :meth:`fcdl_model.trainer.Trainer.update`: a batch of train-split sequences, loss,
        clip, Adam; CDL's held-out batch when due); the logs of each."""
        model, buffer = self.model, self.buffer
        if self.updates == 0 and getattr(model, "normalizing", False):
            # scale the continuous variables from the warm-up data (once; restored with the
            # weights on --resume)
            rng = np.random.default_rng([self.seed, 5])
            fit = buffer.sample_transitions(20_000, False, "train", rng)
            model.fit_normalization(fit.state, fit.action, fit.next_state)
        model.train()
        logs_out = [dict(self.trainer.update()) for _ in range(self.tr_cfg["updates_per_step"])]
        self.updates = self.trainer.step
        return logs_out

    def _sync_plan_model(self) -> None:
        """Overlap: the planner's copy takes the model's weights and buffers (codebook,
        scales, graphs): those before this loop step's update, as in the sequential loop."""
        if self.plan_model is not self.model:
            self.plan_model.load_state_dict(self.model.state_dict())

    def evaluate(self) -> dict[str, dict[str, float]]:
        """Downstream tests, ID/OOD model metrics (after the warm-up), the ``eval`` record and
        the plots; returns the downstream results."""
        m = self.clock.mark()
        model, step = self.model, self.step
        model.eval()
        down = evaluate_downstream(self.glue, model_rollout(model), self.cfg, self.device)
        meval = (
            self.glue.evaluate_model(model, self.buffer, self.cfg, step)
            if step > self.init
            else None
        )
        if meval is not None:
            self.last_model_eval = meval
        recent = self.recent
        self.files.record(
            {
                "kind": "eval",
                "env": self.glue.name,
                "step": step,
                "n_samples": step * self.E,
                "updates": self.updates,
                "wall_s": self._wall(),
                "downstream": down,
                "model": meval,
                "train_return_recent": float(np.mean(recent[-40:])) if recent else None,
            }
        )
        if step % self.tr_cfg["plot_freq"] == 0 or step >= self.total:
            write_plots(self.run_dir, self.files, self.spec, self.last_model_eval, model)
        model.train()
        self.clock.add("eval", m)
        return down

    def checkpoint(self) -> None:
        """A complete, atomically switched checkpoint (resume continues exactly from it)."""
        m = self.clock.mark()
        tensors = {
            "model": self.model.state_dict(),
            "optimizer": self.opt.state_dict() if self.opt is not None else None,
            "torch_rng": torch.get_rng_state(),
            "planner_gen": self.planner.gen.get_state(),
        }
        js = {
            "step": self.step,
            "episode": self.episode,
            "updates": self.updates,
            "act_rng": self.act_rng.bit_generator.state,
            "timing": self.clock.state(),
            "wall_s": self._wall(),
            "last_model_eval": self.last_model_eval,
            "recent": self.recent[-40:],
        }
        _save_checkpoint(self.run_dir, {"tensors": tensors, "json": js}, self.model, self.buffer)
        self.clock.add("checkpoint", m)

    def run_episode(self, bar: Any) -> None:
        """One episode of every training env (they start and end together): act, step, store
        the episode, update, and evaluate / checkpoint when due."""
        glue, clock, E, T = self.glue, self.clock, self.E, self.T
        spec = self.spec
        Ds, Da = spec.state_width, spec.action_width
        N, NM = spec.num_state, spec.num_state + spec.num_action
        m = clock.mark()
        obs, info = self.env.reset(seed=_env_seeds(self.seed, E, self.stride, self.episode))
        clock.add("env", m)
        ep_states = np.zeros((E, T + 1, Ds), np.float32)
        ep_actions = np.zeros((E, T, Da), np.float32)
        ep_graphs = np.zeros((E, T, N, NM), bool)
        ep_ctx = np.zeros((E, T + 1), bool)
        s, g = _obs(obs)
        ep_states[:, 0] = glue.clean_states(obs, info)
        ep_ctx[:, 0] = np.asarray(info["local_context"], bool)
        ret = np.zeros(E)
        explored = 0
        losses: list[dict[str, float]] = []
        self.planner.reset()
        for t in range(T):
            m = clock.mark()
            updating = self.step >= self.init and self.opt is not None
            if self.step >= self.init:
                self._sync_plan_model()  # the plan of step t uses the weights after t - 1
            # overlap: this step's update (it samples finished episodes only: the same batch
            # as after the plan) runs beside the plan; at an episode's last step it waits for
            # the episode to be stored, as in the sequential order
            pending = (
                self._updater.submit(self.update)
                if self._updater is not None and updating and t < T - 1
                else None
            )
            env_a, flat_a, expl = self.act(s, g)
            explored += int(expl)
            m = clock.add("plan", m)
            obs, r, term, trunc, info = self.env.step(env_a)
            s, g = _obs(obs)
            ep_states[:, t + 1] = glue.clean_states(obs, info)
            ep_actions[:, t] = flat_a
            ep_graphs[:, t] = np.asarray(info["local_graph"], bool)
            ep_ctx[:, t + 1] = np.asarray(info["local_context"], bool)
            ret += np.asarray(r, float)
            m = clock.add("env", m)
            if t == T - 1:
                self.buffer.add_episodes(ep_states, ep_actions, ep_graphs, ep_ctx)
                if self.model.wants_data:
                    self.model.observe_data(self.buffer)  # GRADER's graph discovery
                final_success = float(np.mean(np.asarray(info["success"], bool)))
            if pending is not None:
                losses.extend(pending.result())  # overlap: the wait beside the plan
            elif updating:
                losses.extend(self.update())
            clock.add("update", m)
            self.step += 1
            bar.update(1)
            if t == T - 1:
                self.episode += 1
                self._record_episode(ret, final_success, explored, losses)
            if self.step % self.tr_cfg["test_freq"] == 0 or self.step == self.total:
                down = self.evaluate()
                bar.set_postfix(
                    {f"R{k[-1]}": round(v["return"], 2) for k, v in down.items()}, refresh=False
                )
            if t == T - 1 and (
                self.step - self.last_ckpt >= self.tr_cfg["checkpoint_freq"]
                or self.step >= self.total
            ):
                self.checkpoint()
                self.last_ckpt = self.step
            if self.step >= self.total:
                break

    def _record_episode(
        self, ret: np.ndarray, success: float, explored: int, losses: list[dict[str, float]]
    ) -> None:
        self.recent.append(float(ret.mean()))
        mean_logs = {
            k: float(np.mean([x[k] for x in losses if k in x]))
            for k in (losses[0] if losses else {})
        }
        self.files.record(
            {
                "kind": "episode",
                "step": self.step,
                "episode": self.episode,
                "n_samples": self.step * self.E,
                "return_mean": float(ret.mean()),
                "success": success,
                "explored_frac": explored / self.T,
                "pred_loss": mean_logs.get("pred_loss", mean_logs.get("loss")),
                "grad_norm": mean_logs.get("grad_norm"),
                "logs": mean_logs,
                "wall_s": self._wall(),
            }
        )

    def run(self) -> dict[str, Any]:
        """Episodes until the budget is spent; writes ``done.json`` and returns the summary."""
        from tqdm import tqdm

        from fcdl_planner.records import end_segment, start_segment

        cfg, glue = self.cfg, self.glue
        start_segment(self.run_dir, self.step)
        self.t_start = time.time()
        setting = cfg["env"]["rule"] if glue.name == "chemical" else glue.name
        bar = tqdm(
            total=self.total,
            initial=self.step,
            disable=not self.tr_cfg["progress"],
            desc=f"{cfg['model']['name']}/{setting}/s{self.seed}",
            unit="step",
            dynamic_ncols=True,
            file=sys.stderr,
        )
        self.last_ckpt = self.step
        self.model.train()
        try:
            while self.step < self.total:
                self.run_episode(bar)
        finally:
            if self._updater is not None:
                self._updater.shutdown()
        bar.close()
        glue.close()
        end_segment(self.run_dir, self.step)
        return self._finish()

    def _finish(self) -> dict[str, Any]:
        clock, step = self.clock, self.step
        timing = clock.wall
        evals = self.files.read("eval")
        summary = {
            "kind": "done",
            "step": step,
            "updates": self.updates,
            "episodes": self.episode,
            "wall_s": self._wall(),
            "timing_total_s": timing,
            "timing_per_step_s": {k: v / max(step, 1) for k, v in timing.items()},
            "cpu_total_s": clock.cpu,
            "final_eval": evals[-1] if evals else None,
            "config": self.cfg,
        }
        self.files.record(
            {
                "kind": "timing",
                "step": step,
                **{f"{k}_s": v for k, v in clock.wall.items()},
                **{f"{k}_cpu_s": v for k, v in clock.cpu.items()},
            }
        )
        (self.run_dir / "done.json").write_text(json.dumps(_jsonable(summary), indent=1))
        return summary


def train(cfg: dict[str, Any], run_dir: str | Path | None = None, resume: bool = False):
    """Run (or resume) the MBRL loop of ``cfg`` in ``run_dir``; returns the final summary."""
    return MBRLLoop(cfg, run_dir, resume).run()


# ---------------------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description="FCDL model-based RL loop (Chemical, Magnetic).")
    add_cli_args(p)
    p.add_argument("--resume", action="store_true", help="continue the run in --run-dir")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point ``train``."""
    args = build_parser().parse_args(argv)
    try:
        cfg = config_from_args(args)
    except ConfigError as exc:
        print(f"config error: {exc}", file=sys.stderr)
        return 2
    run_dir = default_run_dir(cfg)
    if args.resume and (run_dir / "done.json").exists():
        done = json.loads((run_dir / "done.json").read_text())
        if done["step"] >= cfg["train"]["total_steps"]:
            print(f"{run_dir}: already finished ({done['step']} steps)")
            return 0
        (run_dir / "done.json").unlink()
    summary = train(cfg, run_dir, resume=args.resume)
    fe = summary.get("final_eval") or {}
    print(json.dumps(_jsonable({"run_dir": str(run_dir), "step": summary["step"],
                                "wall_s": round(summary["wall_s"], 1),
                                "final": flatten_eval(fe) if fe else None})))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
