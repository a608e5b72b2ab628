"""Offline training of a dynamics model on random-policy data: Chemical (issue 4), Magnetic
(issue 7).

``python -m fcdl_model.train_offline --model fcdl --rule full_fork --transitions 20000
--updates 2000 --seed 1 --out runs/fcdl`` collects ``N`` random-policy transitions with the
vectorised Chemical env, trains ``U`` updates (Adam, batch 256, 3-step open-loop loss via
``model.loss``), evaluates periodically (ID / OOD accuracy, SHD, code usage) and writes to
``--out``:

* ``config.json`` — the resolved configuration (defaults < ``--config`` YAML < ``--set``);
* ``metrics.jsonl`` — one JSON line per evaluation; ``metrics.json`` — the final evaluation
  plus run information (wall time, update speed, machine);
* ``checkpoint.pt`` (``fcdl_model.checkpoint``; the model's sampling generator state travels
  with its weights), ``train_state.pt`` (optimizer state and step; tensors only, loaded with
  ``weights_only=True``) and ``replay.npz`` (the buffer) — ``--resume`` continues from them;
* ``code_usage.png`` and ``code_graphs.png`` (models with codes), ``graphs.png`` otherwise.

``--env magnetic`` (``fcdl_sim/Magnetic-v0``, ``--backend mujoco`` by default, or
``robosuite``): random-policy episodes of the train task (uniform actions in [-1, 1]^3) fill the
buffer; ``env.test_transitions`` transitions of the ``test`` task (one object black, box far
away: the paper's OOD setting for Magnetic) are collected once into ``test_replay.npz``. There
is no noisy-node test; the evaluation has ``id`` (3-step roll-out MSE), ``train_task`` /
``test_task`` (one-step prediction MSE per variable; test: also 3-step MSE and SHD), ``shd``
and ``shd_event`` (SHD of the model's graphs vs ``info["local_graph"]`` on magnetic /
non-magnetic transitions), code usage per event and ``event_graphs.png`` (the graphs the model
uses in the two events next to the truth, paper Fig. 5). Magnetic's model defaults
(:data:`fcdl_model.config.ENV_MODEL_DEFAULTS`: ``model.normalize = true`` for every model,
``learn_upper = learn_action = true`` for FCDL / NCD) apply unless ``--set`` overrides them;
the scaling is fitted on the collected train split before the first update.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import platform
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from . import MODEL_NAMES, plots
from . import metrics as M
from .config import ConfigError, env_model_defaults, parse_value
from .magnetic_eval import (
    collect_magnetic,
    evaluate_magnetic,
)
from .replay import EpisodeReplayBuffer

MODELS = MODEL_NAMES
ENVS = ("chemical", "magnetic")

# Every configurable key. Sections other than "model" are validated here; "model" is
# passed to build_model, which rejects unknown keys (the learning rate and gradient clip are
# model keys: model.lr = 1e-4, model.grad_clip_norm = 20000 by default).
DEFAULTS: dict[str, Any] = {
    # num_envs, noise_scale: Chemical; test_transitions: Magnetic test-task batch
    "env": {"num_envs": 10, "noise_scale": 100.0, "test_transitions": 2000},
    "train": {
        "batch_size": 256,
        "n_step": 3,
        "eval_every": 500,
        "checkpoint_every": 500,
        "torch_threads": 1,  # 1: deterministic across machines; 0: torch's default
    },
    "replay": {"capacity": 1_000_000, "train_fraction": 0.9, "max_sample_time": 128},
    "eval": {"id_batch": 256, "ood_batch": 1024, "shd_batch": 1024, "n_step": 3},
    "model": {},
}


# ---------------------------------------------------------------------------------- config
def _merge(base: dict[str, Any], extra: Mapping[str, Any], where: str) -> None:
    for section, values in extra.items():
        if section not in DEFAULTS:
            raise ConfigError(f"{where}: unknown config section {section!r}")
        if not isinstance(values, Mapping):
            raise ConfigError(f"{where}: section {section!r} must be a mapping")
        for key, value in values.items():
            if section != "model":
                if key not in DEFAULTS[section]:
                    raise ConfigError(f"{where}: unknown config key {section}.{key}")
                default = DEFAULTS[section][key]
                if isinstance(default, bool) != isinstance(value, bool) or (
                    isinstance(default, (int, float)) and not isinstance(value, (int, float))
                ):
                    raise ConfigError(
                        f"{where}: {section}.{key} must be like {default!r}, got {value!r}"
                    )
                if isinstance(default, int) and not isinstance(default, bool):
                    if float(value) != int(value):
                        raise ConfigError(f"{where}: {section}.{key} must be an integer")
                    value = int(value)
                elif isinstance(default, float):
                    value = float(value)
            base[section][key] = value


def parse_set(items: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``["train.lr=3e-4", "model.codebook_size=8"]`` -> nested dict (YAML-parsed values)."""
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected section.key=value")
        key, raw = item.split("=", 1)
        if "." not in key:
            raise ConfigError(f"--set {item!r}: key must be section.key (e.g. train.lr)")
        section, name = key.split(".", 1)
        out.setdefault(section.strip(), {})[name.strip()] = parse_value(raw)
    return out


def resolve_config(config_path: str | None, sets: Sequence[str]) -> dict[str, Any]:
    """Defaults < YAML file < ``--set`` overrides; raises :class:`ConfigError` on bad keys."""
    cfg = copy.deepcopy(DEFAULTS)
    if config_path:
        with open(config_path) as f:
            data = yaml.safe_load(f) or {}
        if not isinstance(data, Mapping):
            raise ConfigError(f"{config_path}: top level must be a mapping")
        _merge(cfg, data, config_path)
    _merge(cfg, parse_set(sets), "--set")
    return cfg


def apply_env_defaults(cfg: dict[str, Any], env: str, model: str) -> dict[str, Any]:
    """Fill the env's model defaults (:data:`fcdl_model.config.ENV_MODEL_DEFAULTS`) for keys
    the configuration does not set; returns ``cfg`` (modified in place)."""
    for key, value in env_model_defaults(env, model).items():
        cfg["model"].setdefault(key, value)
    return cfg


# ---------------------------------------------------------------------------------- env glue
def make_env(rule: str, num_envs: int, seed: int) -> Any:
    """The vectorised Chemical training env of one run (mechanisms drawn from ``seed``)."""
    import fcdl_sim

    return fcdl_sim.make_vec("chemical", num_envs, rule=rule, task="train", mechanism_seed=seed)


def ood_levels() -> dict[str, list[int]]:
    """Noisy-node sets of the Chemical test tasks (name -> node indices)."""
    from fcdl_sim.chemical import TASKS, default_noisy_nodes

    return {t: list(default_noisy_nodes(t)) for t in TASKS if default_noisy_nodes(t)}


def chemical_noise_fn(spec: Any) -> M.NoiseFn:
    """Adapter: flat Chemical states -> the env's noisy sensor -> flat noisy states."""
    from fcdl_sim.chemical import noisy_one_hot

    def fn(flat: np.ndarray, noisy: Sequence[int], scale: float, rng: np.random.Generator):
        colors = M.categorical_indices(flat, spec)
        out = noisy_one_hot(colors, list(noisy), scale, rng)
        return out.reshape(flat.shape[0], -1)

    return fn


# ---------------------------------------------------------------------------------- eval
def evaluate(
    model: Any,
    buffer: EpisodeReplayBuffer,
    cfg: Mapping[str, Any],
    seed: int,
    noise_fn: M.NoiseFn,
    levels: Mapping[str, Sequence[int]],
    with_graphs: bool = True,
) -> dict[str, Any]:
    """All metrics of one evaluation (fixed eval RNG: every evaluation sees the same data)."""
    ev = cfg["eval"]
    spec = buffer.spec
    rng = np.random.default_rng([seed, 2])
    out: dict[str, Any] = {}
    out["id"] = M.id_metrics(model, buffer, ev["id_batch"], ev["n_step"], "eval", rng)
    ood = buffer.sample_transitions(ev["ood_batch"], local_context_only=True, rng=rng)
    out["ood"] = M.ood_metrics(
        model, ood, spec, noise_fn, levels, cfg["env"]["noise_scale"], rng=rng
    )
    out["ood_clean_accuracy"] = M.clean_accuracy(model, ood, spec)
    trans = buffer.sample_transitions(ev["shd_batch"], local_context_only=False, rng=rng)
    out["shd"] = M.graph_metrics(model, trans, spec)
    id_batch = buffer.sample_sequences(ev["id_batch"], 1, "eval", rng=rng)
    usage_id = M.code_usage(model, id_batch.state, id_batch.actions[:, 0])
    if usage_id is None:
        out["code_usage"] = None
    else:
        usage: dict[str, Any] = {"id": usage_id.tolist()}
        usage["ood"] = M.code_usage(model, ood.state, ood.action).tolist()
        for name, noisy in levels.items():  # what the model sees at test time
            x = noise_fn(M._np(ood.state), list(noisy), cfg["env"]["noise_scale"], rng)
            x = torch.as_tensor(np.asarray(x, np.float32), device=ood.state.device)
            usage[f"ood_noisy_{name}"] = M.code_usage(model, x, ood.action).tolist()
        out["code_usage"] = usage
    if with_graphs:
        graphs = M.code_graphs(model)
        out["code_graphs"] = None if graphs is None else graphs.astype(int).tolist()
        out["_true_graphs"] = M.mean_true_graphs(trans)
        with M.eval_mode(model):
            _, adj = model.local_graph(trans.state, trans.action)
        out["_mean_graph"] = {
            "model (mean over batch)": M._np(adj).astype(float).mean(axis=0),
        }
    return out


def _summary(ev: Mapping[str, Any]) -> dict[str, Any]:
    if "test_task" in ev:  # Magnetic
        return {
            "id_mse": ev["id"]["mse"],
            "test_mse": ev["test_task"]["one_step"]["mse"],
            "shd_mag": ev["shd_event"]["magnetic"],
            "shd_non": ev["shd_event"]["non_magnetic"],
        }
    s: dict[str, Any] = {"id_acc": ev["id"]["accuracy"], "id_nll": ev["id"]["nll"]}
    for name, res in ev["ood"].items():
        s[f"ood_{name}"] = res["accuracy"]
    if ev.get("shd"):
        s["shd_learnable"] = ev["shd"]["learnable"]["mean"]
    return s


def write_plots(model_name: str, ev: Mapping[str, Any], spec: Any, out: Path) -> list[str]:
    """Code-usage histogram and per-code LCG heatmaps (or the model's mean graph)."""
    written = []
    usage = ev.get("code_usage")
    if "_event_graphs" in ev:
        return write_magnetic_plots(model_name, ev, spec, out)
    if usage is not None:
        hist = {"ID (eval split)": usage["id"], "OOD local ctx, clean": usage["ood"]}
        noisy = [k for k in usage if k.startswith("ood_noisy_")]
        if noisy:  # the first (mildest) test level, as seen by the model at test time
            hist[f"OOD local ctx, noisy {noisy[0][len('ood_noisy_') :]}"] = usage[noisy[0]]
        p = plots.plot_code_usage(hist, out / "code_usage.png", title=f"{model_name}: code usage")
        written.append(p.name)
    true_graphs = ev.get("_true_graphs") or {}
    if ev.get("code_graphs") is not None:
        p = plots.plot_code_graphs(
            np.array(ev["code_graphs"]),
            out / "code_graphs.png",
            spec.state_names,
            _action_labels(spec),
            true_graphs=true_graphs,
            usage={"ID": usage["id"], "OOD": usage["ood"]} if usage is not None else None,
            title=f"{model_name}: decoded LCG per code (usage: ID batch | clean OOD batch)",
        )
        written.append(p.name)
    else:
        mean = ev["_mean_graph"]["model (mean over batch)"]
        p = plots.plot_code_graphs(
            mean[None],
            out / "graphs.png",
            spec.state_names,
            _action_labels(spec),
            true_graphs=true_graphs,
            title=f"{model_name}: graph used (edge frequency over a batch)",
        )
        written.append(p.name)
    return written


def plot_event_graphs(
    panels: Mapping[str, np.ndarray],
    path: Path,
    state_names: Sequence[str],
    action_names: Sequence[str],
    title: str,
) -> Path:
    """One row of ``[N, N+M]`` heatmaps (edge frequency in [0, 1]), labels on the first."""
    import matplotlib.pyplot as plt

    names = list(panels)
    fig, axes = plt.subplots(1, len(names), figsize=(1.75 * len(names) + 1.6, 2.6), squeeze=False)
    cols = list(state_names) + list(action_names)
    for k, (ax, name) in enumerate(zip(axes[0], names)):
        g = np.asarray(panels[name], dtype=float)
        image = ax.imshow(g, cmap="Greys", vmin=0.0, vmax=1.0, interpolation="nearest")
        ax.set_title(name, fontsize=7, fontweight="bold" if name.startswith("true") else None)
        ax.set_xticks(np.arange(len(cols)))
        ax.set_xticklabels(cols, fontsize=6, rotation=90)
        ax.set_yticks(np.arange(len(state_names)))
        ax.set_yticklabels([f"{s}'" for s in state_names] if k == 0 else [], fontsize=6)
        ax.axvline(len(state_names) - 0.5, color="tab:orange", lw=0.8)
    fig.colorbar(image, ax=axes.ravel().tolist(), shrink=0.7, label="edge frequency")
    fig.suptitle(title + " (rows: next state, columns: inputs)", fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return path


def write_magnetic_plots(
    model_name: str, ev: Mapping[str, Any], spec: Any, out: Path
) -> list[str]:
    """Magnetic: ``event_graphs.png`` (truth and the model's graph per event, paper Fig. 5),
    plus ``code_usage.png`` / ``code_graphs.png`` for models with codes."""
    written = []
    eg = ev["_event_graphs"]
    panels: dict[str, np.ndarray] = {}
    for name in ("magnetic", "non-magnetic"):
        if name in eg["truth"]:
            panels[f"true: {name}"] = eg["truth"][name]
            panels[f"{model_name}: {name}"] = eg["model"][name]
    if "test" in eg["model"]:
        panels[f"{model_name}: test task"] = eg["model"]["test"]
    p = plot_event_graphs(
        panels,
        out / "event_graphs.png",
        spec.state_names,
        _action_labels(spec),
        title=f"{model_name}: LCG used per event (edge frequency over the samples)",
    )
    written.append(p.name)
    usage = ev.get("code_usage")
    if usage is not None:
        names = {"id": "ID (eval split)", "magnetic": "magnetic", "non-magnetic": "non-magnetic"}
        names["test"] = "test task (OOD)"
        hist = {label: usage[k] for k, label in names.items() if k in usage}
        p = plots.plot_code_usage(hist, out / "code_usage.png", title=f"{model_name}: code usage")
        written.append(p.name)
    if ev.get("code_graphs") is not None:
        p = plots.plot_code_graphs(
            np.array(ev["code_graphs"]),
            out / "code_graphs.png",
            spec.state_names,
            _action_labels(spec),
            true_graphs=ev.get("_true_graphs") or {},
            usage={k: usage[k] for k in ("magnetic", "non-magnetic") if k in usage}
            if usage is not None
            else None,
            title=f"{model_name}: decoded LCG per code (usage: magnetic | non-magnetic)",
        )
        written.append(p.name)
    return written


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} logical cpus, torch {torch.__version__}"


def _action_labels(spec: Any) -> list[str]:
    return ["a"] if spec.num_action == 1 else list(spec.action_names)


def _jsonable(ev: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in ev.items() if not k.startswith("_")}


# ---------------------------------------------------------------------------------- main
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="train_offline", description="Offline dynamics-model training on random data."
    )
    p.add_argument("--model", choices=MODELS, required=True)
    p.add_argument("--env", choices=ENVS, default="chemical")
    p.add_argument("--backend", choices=("mujoco", "robosuite"), default="mujoco",
                   help="Magnetic simulator backend (ignored for Chemical)")  # fmt: skip
    p.add_argument("--rule", choices=("full_fork", "full_chain"), default="full_fork")
    p.add_argument("--transitions", type=int, default=20_000, help="random-policy transitions")
    p.add_argument("--updates", type=int, default=2_000, help="gradient updates in total")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--device", default="cpu")
    p.add_argument("--config", default=None, help="YAML file with config overrides")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override one key, e.g. --set train.lr=3e-4 (repeatable)")  # fmt: skip
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--no-progress", action="store_true", help="disable the tqdm bar")
    return p


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Entry point; returns the final metrics dict (also written to ``metrics.json``)."""
    args = build_parser().parse_args(argv)
    out = Path(args.out)
    run_keys = ("model", "env", "backend", "rule", "transitions", "seed")
    if args.resume:
        saved = json.loads((out / "config.json").read_text())
        for k in run_keys:
            # runs written before --env existed are Chemical runs
            was = saved["run"].get(k, build_parser().get_default(k))
            if was != getattr(args, k):
                raise ConfigError(
                    f"--resume: --{k} {getattr(args, k)!r} differs from the run's {was!r}"
                )
        cfg = saved["config"]
        if args.config or args.sets:
            raise ConfigError("--resume takes the run's config.json; drop --config/--set")
    else:
        cfg = apply_env_defaults(resolve_config(args.config, args.sets), args.env, args.model)
        if (out / "checkpoint.pt").exists():
            raise FileExistsError(f"{out} already holds a run; use --resume or a new --out")
    return run(args, cfg)


def run(args: argparse.Namespace, cfg: dict[str, Any]) -> dict[str, Any]:
    """Train and evaluate (see module docstring); updates go through :class:`Trainer`."""
    from . import build_model
    from .buffers import make_buffer
    from .runtime import keep_freed_memory, thread_layout
    from .trainer import Trainer

    keep_freed_memory()
    t_start = time.time()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tr = cfg["train"]
    if tr["torch_threads"]:
        torch.set_num_threads(int(tr["torch_threads"]))
    print(thread_layout(tr["torch_threads"]), file=sys.stderr, flush=True)
    device = torch.device(args.device)

    magnetic = args.env == "magnetic"
    if magnetic:
        from fcdl_sim.magnetic import magnetic_spec

        env, spec = None, magnetic_spec("train")
    else:
        env = make_env(args.rule, cfg["env"]["num_envs"], args.seed)
        spec = env.spec_factored
    # build the model first: a bad model.* key fails before any data is collected
    model = build_model(args.model, spec, config=cfg["model"], device=args.device, seed=args.seed)
    trainer_kw = {
        "batch_size": tr["batch_size"],
        "n_step": tr["n_step"],
        "held_out_batch_size": cfg["eval"]["id_batch"],
        "held_out_n_step": cfg["eval"]["n_step"],
    }
    timing = {"collect_s": 0.0, "train_s": 0.0, "eval_s": 0.0}
    if args.resume:
        trainer = Trainer.load(out, spec=spec, device=args.device, **trainer_kw)
        model, buffer = trainer.model, trainer.buffer
        timing = json.loads((out / "timing.json").read_text())
        if magnetic:
            test_buffer = EpisodeReplayBuffer.load(out / "test_replay.npz", device=device)
        # drop evaluations written after the checkpoint (an interrupted run redoes them)
        lines = (out / "metrics.jsonl").read_text().splitlines()
        kept = [x for x in lines if x.strip() and json.loads(x)["step"] <= trainer.step]
        (out / "metrics.jsonl").write_text("".join(x + "\n" for x in kept))
    else:
        (out / "config.json").write_text(
            json.dumps(
                {
                    "run": {
                        k: getattr(args, k)
                        for k in (
                            "model",
                            "env",
                            "backend",
                            "rule",
                            "transitions",
                            "seed",
                            "updates",
                        )  # fmt: skip
                    },
                    "config": cfg,
                },
                indent=1,
            )  # fmt: skip
        )
        (out / "metrics.jsonl").write_text("")
        t0 = time.time()
        from .data import collect_random_episodes

        rp = cfg["replay"]
        buffer_kw = {
            "capacity": rp["capacity"],
            "train_fraction": rp["train_fraction"],
            "max_sample_time": rp["max_sample_time"],
            "device": device,
        }
        if magnetic:
            _, data = collect_magnetic(
                "train", args.backend, args.transitions, np.random.default_rng([args.seed, 1])
            )
            test_spec, test_data = collect_magnetic(
                "test",
                args.backend,
                cfg["env"]["test_transitions"],
                np.random.default_rng([args.seed, 3]),
            )
            test_kw = {**buffer_kw, "train_fraction": 1.0}
            test_buffer = make_buffer(test_spec, test_data, seed=args.seed + 2_000_003, **test_kw)
            test_buffer.save(out / "test_replay.npz")
        else:
            n_eps = math.ceil(args.transitions / env.max_steps)
            data = collect_random_episodes(env, n_eps, np.random.default_rng([args.seed, 1]))
        buffer = make_buffer(spec, data, seed=args.seed + 1_000_003, **buffer_kw)
        trainer = Trainer(model, buffer, **trainer_kw)
        # input scaling (normalize only) and GRADER's one discovery on the whole data set
        trainer.prepare(np.random.default_rng([args.seed, 4]))
        timing["collect_s"] = time.time() - t0
    trainer.timing["train_s"] = timing["train_s"]
    trainer.timing["eval_s"] = timing["eval_s"]

    if magnetic:

        def evaluate_run(with_graphs: bool) -> dict[str, Any]:
            return evaluate_magnetic(model, buffer, test_buffer, cfg, args.seed, with_graphs)
    else:
        noise_fn = chemical_noise_fn(spec)
        levels = ood_levels()

        def evaluate_run(with_graphs: bool) -> dict[str, Any]:
            return evaluate(model, buffer, cfg, args.seed, noise_fn, levels, with_graphs)

    def save(trainer: Trainer) -> None:
        trainer.save(out)  # checkpoint.pt, train_state.pt, replay.npz
        timing.update(train_s=trainer.timing["train_s"], eval_s=trainer.timing["eval_s"])
        (out / "timing.json").write_text(json.dumps(timing))

    def do_eval(trainer: Trainer) -> dict[str, Any]:
        ev = evaluate_run(with_graphs=False)
        ev["step"] = trainer.step
        with open(out / "metrics.jsonl", "a") as f:
            f.write(json.dumps(_jsonable(ev)) + "\n")
        return _summary(ev)  # shown on the progress bar

    trainer.train(
        max(0, args.updates - trainer.step),
        eval_every=tr["eval_every"],
        eval_fn=do_eval,
        checkpoint_every=tr["checkpoint_every"],
        checkpoint_fn=save,
        progress=not args.no_progress,
        desc=args.model,
    )
    step, logs = trainer.step, trainer.last_logs
    timing.update(train_s=trainer.timing["train_s"], eval_s=trainer.timing["eval_s"])

    final = evaluate_run(with_graphs=True)
    final["step"] = step
    written = write_plots(args.model, final, spec, out)
    run_info = {
        "model": args.model,
        "env": args.env,
        "backend": args.backend if magnetic else None,
        "rule": args.rule if not magnetic else None,
        "transitions": buffer.num_transitions,
        "episodes": buffer.num_episodes,
        "updates": step,
        "seed": args.seed,
        "device": str(device),
        "torch_threads": torch.get_num_threads(),
        "machine": _machine(),
        "collect_s": round(timing["collect_s"], 2),
        "train_s": round(timing["train_s"], 2),
        "eval_s": round(timing["eval_s"], 2),
        "updates_per_s": round(step / timing["train_s"], 3) if timing["train_s"] > 0 else None,
        "wall_s": round(timing.get("wall_s", 0.0) + time.time() - t_start, 2),
        "last_train_logs": {k: float(v) for k, v in logs.items()},
        "plots": written,
    }
    timing["wall_s"] = run_info["wall_s"]  # summed over invocations (--resume)
    (out / "timing.json").write_text(json.dumps(timing))
    result = {"run": run_info, **_jsonable(final)}
    (out / "metrics.json").write_text(json.dumps(result, indent=1))
    return result


def cli(argv: Sequence[str] | None = None) -> int:
    """Command-line wrapper: configuration errors exit with status 2 and name the key."""
    try:
        main(argv)
    except (ConfigError, FileExistsError) as exc:
        print(f"train_offline: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(cli())
