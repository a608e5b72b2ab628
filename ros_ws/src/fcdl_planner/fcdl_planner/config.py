"""Experiment configuration: YAML file + command-line overrides, validated key by key.

The defaults below equal ``config/mbrl_chemical.yaml`` (the paper's full budget);
``env.name: magnetic`` starts from :data:`ENV_PRESETS` instead (``config/mbrl_magnetic.yaml``).
A YAML file only needs the keys it changes. Overrides use dotted keys, ``--set model.name=ncd``
(the value is parsed as YAML: ``1e-4``, ``true``, ``[1, 2]``), or the shorthands
``--model``, ``--env``, ``--rule``, ``--seed``, ``--steps``, ``--device``, ``--run-dir``.

Every error is a :class:`ConfigError` whose message starts with the offending dotted key.
"""

from __future__ import annotations

import argparse
import copy
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import fcdl_model
import yaml

from fcdl_planner.cem import CEMConfig

MODEL_NAMES = fcdl_model.MODEL_NAMES
RULES = ("full_fork", "full_chain")
TEST_TASKS = ("test1", "test2", "test3")
ENVS = ("chemical", "magnetic")
ENV_TEST_TASKS = {"chemical": TEST_TASKS, "magnetic": ("test",)}
MAGNETIC_BACKENDS = ("robosuite", "mujoco")

# Keys whose value is a free-form mapping passed through to another component.
FREE_KEYS = {"model.config"}

DEFAULTS: dict[str, Any] = {
    "seed": 1,
    "device": "cpu",
    "run_dir": None,  # None: runs/<env>_<rule>_<model>_s<seed>
    # 1: deterministic across machines (the thread count changes float reduction order) and
    # no oversubscription when runs share the cores; 0: torch's default (all cores)
    "torch_threads": 1,
    "env": {
        "name": "chemical",
        "rule": "full_fork",
        "num_envs": 10,
        "test_tasks": list(TEST_TASKS),
        "num_test_envs": 10,
        "noise_scale": 100.0,
        "seed_stride": 10000,  # env k of a vector env is seeded seed + stride * k
        "train_flag_prob": 0.9,  # per-episode train/eval split
        "backend": "robosuite",  # Magnetic only: robosuite (the Panda) or mujoco (fast)
    },
    "model": {
        "name": "fcdl",
        # passed to fcdl_model.build_model; the single source of the optimizer settings too
        # (model.config.lr, model.config.grad_clip_norm)
        "config": {},
        "batch_size": 256,
        "n_step": 3,
    },
    "train": {
        "total_steps": 16100,  # loop steps (each: one step of every env)
        "init_steps": 1000,  # random-action warm-up loop steps (no updates)
        "updates_per_step": 1,
        "test_freq": 1000,  # downstream test + ID/OOD metrics every test_freq loop steps
        "eval_batch_size": 256,
        "ood_batch_size": 1024,
        "checkpoint_freq": 1000,  # loop steps between resumable checkpoints
        # run-directory plots at evaluations every plot_freq loop steps and at the last one
        # (a third of an evaluation's time goes to matplotlib)
        "plot_freq": 4000,
        # plan on a copy of the model while the update runs in a second thread (same
        # numbers as sequential: the update of a loop step never sees that step's plan)
        "overlap": False,
        "progress": True,  # tqdm progress bar
    },
    "replay": {
        "capacity": 1_000_000,
        "max_sample_time": 128,
    },
    "cem": CEMConfig().to_dict(),
}


# Per-env defaults applied over DEFAULTS before the YAML file and the overrides (the env is
# the one they name). Magnetic: the continuous CEM preset (horizon 1, 64 / 32, 5 iterations,
# noise 1e-4), the one downstream test, a budget that fits this machine (docs/training.md).
ENV_PRESETS: dict[str, dict[str, Any]] = {
    "magnetic": {
        "env": {"test_tasks": ["test"]},
        "train": {"total_steps": 5000, "init_steps": 500, "test_freq": 500},
        "cem": CEMConfig.magnetic().to_dict(),
    },
}


# Keys that moved: giving the old one is an error naming the new one (one source per setting).
MOVED_KEYS = {
    "model.lr": "model.config.lr",
    "model.grad_clip": "model.config.grad_clip_norm",
}


class ConfigError(ValueError):
    """Invalid configuration; the message starts with the dotted key."""


def _merge(base: dict[str, Any], update: Mapping[str, Any], prefix: str = "") -> None:
    for key, value in update.items():
        dotted = f"{prefix}{key}"
        if dotted in MOVED_KEYS:
            raise ConfigError(f"{dotted}: no longer a key; set {MOVED_KEYS[dotted]} instead")
        if key not in base:
            raise ConfigError(f"{dotted}: unknown key (known: {sorted(base)})")
        if dotted in FREE_KEYS:
            if value is None:
                value = {}
            if not isinstance(value, Mapping):
                raise ConfigError(f"{dotted}: expected a mapping, got {value!r}")
            base[key] = copy.deepcopy(dict(value))
        elif isinstance(base[key], dict):
            if not isinstance(value, Mapping):
                raise ConfigError(f"{dotted}: expected a mapping, got {value!r}")
            _merge(base[key], value, dotted + ".")
        else:
            base[key] = _coerce(dotted, base[key], value, DEFAULT_TYPES.get(dotted))


def _flat_types(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict) and f"{prefix}{k}" not in FREE_KEYS:
            out.update(_flat_types(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


DEFAULT_TYPES = {k: type(v) for k, v in _flat_types(DEFAULTS).items() if v is not None}
NULLABLE = {"run_dir", "cem.init_std", "cem.dedup"}
DEFAULT_TYPES["run_dir"] = str
DEFAULT_TYPES["cem.init_std"] = float
DEFAULT_TYPES["cem.dedup"] = bool


def _coerce(key: str, old: Any, value: Any, typ: type | None) -> Any:
    if value is None:
        if key in NULLABLE:
            return None
        raise ConfigError(f"{key}: must not be null")
    if typ is None:
        return value
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true/false, got {value!r}")
        return value
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        return float(value)
    if typ is str:
        if not isinstance(value, (str, Path)):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return str(value)
    if typ is list:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        return list(value)
    return value


def validate(cfg: dict[str, Any]) -> dict[str, Any]:
    """Check value ranges and cross-key constraints; returns ``cfg``."""

    def need(ok: bool, key: str, msg: str) -> None:
        if not ok:
            raise ConfigError(f"{key}: {msg}")

    env, model, train, cem = cfg["env"], cfg["model"], cfg["train"], cfg["cem"]
    need(env["name"] in ENVS, "env.name", f"must be one of {ENVS}, got {env['name']!r}")
    need(env["rule"] in RULES, "env.rule", f"must be one of {RULES}, got {env['rule']!r}")
    need(
        env["backend"] in MAGNETIC_BACKENDS,
        "env.backend",
        f"must be one of {MAGNETIC_BACKENDS}, got {env['backend']!r}",
    )
    need(env["num_envs"] >= 1, "env.num_envs", "must be >= 1")
    need(env["num_test_envs"] >= 1, "env.num_test_envs", "must be >= 1")
    known = ENV_TEST_TASKS[env["name"]]
    bad = [t for t in env["test_tasks"] if t not in known]
    need(not bad, "env.test_tasks", f"unknown tasks {bad} for {env['name']} (known: {known})")
    need(env["noise_scale"] >= 0, "env.noise_scale", "must be >= 0")
    need(env["seed_stride"] >= 1, "env.seed_stride", "must be >= 1")
    need(0.0 <= env["train_flag_prob"] <= 1.0, "env.train_flag_prob", "must be in [0, 1]")
    need(model["name"] in MODEL_NAMES, "model.name", f"must be one of {MODEL_NAMES}")
    need(model["batch_size"] >= 1, "model.batch_size", "must be >= 1")
    need(model["n_step"] >= 1, "model.n_step", "must be >= 1")
    need(train["total_steps"] >= 1, "train.total_steps", "must be >= 1")
    need(
        0 <= train["init_steps"] < train["total_steps"],
        "train.init_steps",
        f"must be in [0, train.total_steps={train['total_steps']})",
    )
    need(train["updates_per_step"] >= 0, "train.updates_per_step", "must be >= 0")
    need(train["test_freq"] >= 1, "train.test_freq", "must be >= 1")
    need(train["eval_batch_size"] >= 1, "train.eval_batch_size", "must be >= 1")
    need(train["ood_batch_size"] >= 1, "train.ood_batch_size", "must be >= 1")
    need(train["checkpoint_freq"] >= 1, "train.checkpoint_freq", "must be >= 1")
    need(train["plot_freq"] >= 1, "train.plot_freq", "must be >= 1")
    need(cfg["replay"]["capacity"] >= 1, "replay.capacity", "must be >= 1")
    need(cfg["replay"]["max_sample_time"] >= 0, "replay.max_sample_time", "must be >= 0")
    need(cfg["torch_threads"] >= 0, "torch_threads", "must be >= 0")
    try:
        CEMConfig.from_dict(cem)
    except (TypeError, ValueError) as exc:
        raise ConfigError(str(exc)) from None
    return cfg


def load_config(
    path: str | Path | None = None,
    overrides: Iterable[str] = (),
    updates: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Defaults <- env preset (:data:`ENV_PRESETS`, for the env the sources name) <- YAML file
    <- ``updates`` (nested dict) <- ``overrides`` (``a.b=value``); then the env's model
    defaults (``fcdl_model.config.env_model_defaults``) fill keys ``model.config`` lacks."""
    from fcdl_model.config import env_model_defaults, parse_value

    data: Mapping[str, Any] = {}
    if path is not None:
        with open(path) as f:
            data = yaml.safe_load(f) or {}
        if not isinstance(data, Mapping):
            raise ConfigError(f"<root>: {path} must hold a mapping")
    parsed = []
    for item in overrides:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"{item or '<empty>'}: override must look like key.sub=value")
        parsed.append(_nest(key, parse_value(raw) if raw.strip() else None))
    sources = [data, *([updates] if updates else []), *parsed]

    def build(preset: Mapping[str, Any] | None) -> dict[str, Any]:
        cfg = copy.deepcopy(DEFAULTS)
        if preset:
            _merge(cfg, preset)
        for src in sources:
            _merge(cfg, src)
        return cfg

    cfg = build(None)
    if cfg["env"]["name"] in ENV_PRESETS:
        cfg = build(ENV_PRESETS[cfg["env"]["name"]])
    if cfg["env"]["name"] in ENVS and cfg["model"]["name"] in MODEL_NAMES:
        defaults = env_model_defaults(cfg["env"]["name"], cfg["model"]["name"])
        cfg["model"]["config"] = {**defaults, **cfg["model"]["config"]}
    return validate(cfg)


def _nest(dotted: str, value: Any) -> dict[str, Any]:
    parts = dotted.split(".")
    out: dict[str, Any] = {}
    cur = out
    for p in parts[:-1]:
        cur[p] = {}
        cur = cur[p]
    cur[parts[-1]] = value
    return out


def dump_config(cfg: Mapping[str, Any], path: str | Path) -> None:
    """Write ``cfg`` as YAML (what a run directory's ``config.yaml`` holds)."""
    with open(path, "w") as f:
        yaml.safe_dump(dict(cfg), f, sort_keys=False)


def add_cli_args(parser: argparse.ArgumentParser) -> None:
    """Shared command-line options of the experiment scripts."""
    parser.add_argument("--config", "-c", default=None, help="YAML config file")
    parser.add_argument(
        "--set",
        "-s",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config key, e.g. --set model.name=ncd (repeatable)",
    )
    parser.add_argument("--model", default=None, help="shorthand for --set model.name=...")
    parser.add_argument("--env", default=None, help="shorthand for --set env.name=...")
    parser.add_argument("--rule", default=None, help="shorthand for --set env.rule=...")
    parser.add_argument("--seed", type=int, default=None, help="shorthand for --set seed=...")
    parser.add_argument("--steps", type=int, default=None, help="train.total_steps")
    parser.add_argument("--device", default=None, help="torch device (default cpu)")
    parser.add_argument("--run-dir", default=None, help="output directory of the run")


def config_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """Build the config from :func:`add_cli_args` options."""
    short = []
    for flag, key in (
        ("model", "model.name"),
        ("env", "env.name"),
        ("rule", "env.rule"),
        ("seed", "seed"),
        ("steps", "train.total_steps"),
        ("device", "device"),
        ("run_dir", "run_dir"),
    ):
        value = getattr(args, flag, None)
        if value is not None:
            short.append(f"{key}={value}")
    return load_config(args.config, [*short, *args.overrides])


def default_run_dir(cfg: Mapping[str, Any], root: str | Path = "runs") -> Path:
    """``runs/<env>_<rule>_<model>_s<seed>`` (Magnetic: ``runs/magnetic_<model>_s<seed>``)
    unless ``run_dir`` is set."""
    if cfg.get("run_dir"):
        return Path(cfg["run_dir"])
    env = cfg["env"]
    setting = env["name"] if env["name"] != "chemical" else f"{env['name']}_{env['rule']}"
    return Path(root) / f"{setting}_{cfg['model']['name']}_s{cfg['seed']}"
