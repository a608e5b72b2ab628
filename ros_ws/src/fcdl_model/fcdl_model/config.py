"""Model configuration dataclasses with validation that names the offending key.

Defaults are the released FCDL values (shared/spec/numbers.md §3-4). ``config_from_dict``
accepts plain dicts (YAML/JSON) and rejects unknown keys, wrong types and bad ranges.
"""

from __future__ import annotations

import re
import typing
from dataclasses import dataclass, fields
from typing import Any

import yaml


class ConfigError(ValueError):
    """Invalid model configuration; the message names the key."""


_FLOAT = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)[eE][+-]?\d+$")


def parse_value(raw: str) -> Any:
    """A command-line value parsed as YAML, except that exponent numbers without a dot
    (``1e-3``, which YAML 1.1 reads as a string) are floats, also inside lists/mappings."""
    return _exponents_as_floats(yaml.safe_load(raw))


def _exponents_as_floats(value: Any) -> Any:
    if isinstance(value, str) and _FLOAT.match(value.strip()):
        return float(value)
    if isinstance(value, dict):
        return {k: _exponents_as_floats(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_exponents_as_floats(v) for v in value]
    return value


# Per-env model defaults, applied for keys a configuration does not set. Magnetic: the whole
# graph (upper triangle and action column) is learned (the release's notes for Magnetic),
# continuous variables are scaled (``normalize``) and the sparsity weight (the release: 1e-3)
# is the one scripts/select_lambda.py chooses without ground truth, by held-out NLL: FCDL 0.1,
# NCD 1 (docs/results.md, "Magnetic: the sparsity weight λ chosen without ground truth"); the
# paper's Table 6 sizes: 5 hidden layers of 128 for the masked block (input features + 4
# head layers; Chemical: 4), MLP 512 x 4, CDL's CMI EMA 0.99, NPS 15 rules.
_MAGNETIC_BLOCK = {"head_dims": [128, 128, 128, 128]}
_MAGNETIC_GRAPH = {**_MAGNETIC_BLOCK, "learn_upper": True, "learn_action": True}
ENV_MODEL_DEFAULTS: dict[str, dict[str, dict[str, Any]]] = {
    "magnetic": {
        "*": {"normalize": True},
        "fcdl": {**_MAGNETIC_GRAPH, "reg_coef": 0.1},
        "ncd": {**_MAGNETIC_GRAPH, "reg_coef": 1.0},
        "oracle": _MAGNETIC_BLOCK,
        "mlp": {"hidden_dims": [512, 512, 512, 512]},
        "cdl": {"cmi_tau": 0.99},
        "nps": {"num_rules": 15},
    },
}


def env_model_defaults(env: str, model: str) -> dict[str, Any]:
    """The model-config defaults of ``env`` for ``model`` (empty for Chemical)."""
    table = ENV_MODEL_DEFAULTS.get(env, {})
    return {**table.get("*", {}), **table.get(model, {})}


@dataclass
class CommonConfig:
    """Keys shared by every model."""

    lr: float = 1e-4
    grad_clip_norm: float = 20000.0
    learn_std: bool = False
    log_std_min: float = -10.0
    log_std_max: float = -5.0
    rollout_tau: float = 1.0  # Gumbel-softmax temperature of training roll-outs
    # gradients through the training roll-out's own samples (spec §2). False (not the
    # release behaviour) detaches steps 2.. inputs: cheaper, e.g. for the GNN's table path
    rollout_grad: bool = True
    # continuous variables only (no effect on all-categorical specs such as Chemical; not in
    # the release): standardised continuous inputs and Gaussian heads that predict the
    # one-step change in units of its data std (``DynamicsModel.fit_normalization``)
    normalize: bool = False

    def check(self) -> None:
        """Range checks (raise ConfigError naming the key)."""
        _positive(self, "lr", "grad_clip_norm", "rollout_tau")
        if self.log_std_min > self.log_std_max:
            raise ConfigError("log_std_min must be <= log_std_max")

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dict (tuples become lists)."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out


@dataclass
class MaskedNetConfig(CommonConfig):
    """The shared masked network (per-input features, per-variable heads)."""

    feature_dim: int = 128
    head_dims: tuple[int, ...] = (128, 128, 128)  # masked "sa" layer, then generative layers

    def check(self) -> None:
        super().check()
        _positive(self, "feature_dim")
        _positive_dims(self, "head_dims")


@dataclass
class GraphConfig(MaskedNetConfig):
    """Learned sample-specific graphs (fixed structure, Gumbel-sigmoid masks)."""

    reg_coef: float = 1e-3
    learn_upper: bool = False
    learn_action: bool = False
    mask_tau: float = 1.0

    def check(self) -> None:
        super().check()
        _positive(self, "mask_tau")
        _non_negative(self, "reg_coef")


@dataclass
class FCDLConfig(GraphConfig):
    """FCDL (VQ codebook of events -> per-code local causal graphs)."""

    vq_encode_dims: tuple[int, ...] = (128, 64)
    code_dim: int = 16
    codebook_size: int = 16
    vq_decode_dims: tuple[int, ...] = (32,)
    ema_decay: float = 0.99
    ema_eps: float = 1e-5
    commit_coef: float = 0.25
    code_labeling: bool = False
    revive_threshold: float = 0.0  # 0 = off (release behaviour)
    revive_warmup: int = 100
    kmeans_init: bool = False
    kmeans_iters: int = 20

    def check(self) -> None:
        super().check()
        _positive(self, "code_dim", "codebook_size", "ema_eps")
        _positive_dims(self, "vq_encode_dims", allow_empty=False)
        _positive_dims(self, "vq_decode_dims", allow_empty=False)
        if not 0.0 < self.ema_decay < 1.0:
            raise ConfigError("ema_decay must be in (0, 1)")
        if not 0.0 <= self.revive_threshold < 1.0:
            raise ConfigError("revive_threshold must be in [0, 1)")
        _non_negative(self, "commit_coef", "revive_warmup", "kmeans_iters")


@dataclass
class NCDConfig(GraphConfig):
    """NCD (auxiliary network -> sample-specific graph), code labeling of the mask row."""

    aux_dims: tuple[int, ...] = (128, 128)
    code_labeling: bool = True

    def check(self) -> None:
        super().check()
        _positive_dims(self, "aux_dims", allow_empty=False)


@dataclass
class OracleConfig(MaskedNetConfig):
    """Oracle: the masked network with the spec's known global graph."""


def _check_cmi(cfg: Any) -> None:
    _positive(cfg, "cmi_every")
    _non_negative(cfg, "cmi_threshold")
    if not 0.0 <= cfg.cmi_tau < 1.0:
        raise ConfigError("cmi_tau must be in [0, 1)")


@dataclass
class CDLConfig(CommonConfig):
    """CDL with its own networks: per (output, input) feature networks, element-wise max,
    per-variable generative heads (paper Table 6 for Chemical: hidden 128, 4 hidden layers,
    CMI threshold 0.001, EMA 0.9, a CMI update every 10 updates)."""

    feature_dims: tuple[int, ...] = (128, 128)
    generative_dims: tuple[int, ...] = (128, 128)
    cmi_threshold: float = 1e-3
    cmi_tau: float = 0.9
    cmi_every: int = 10

    def check(self) -> None:
        super().check()
        _positive_dims(self, "feature_dims")
        _positive_dims(self, "generative_dims")
        _check_cmi(self)


@dataclass
class CDLMaskedConfig(MaskedNetConfig):
    """Variant ``cdl_masked``: the shared masked network with a global graph from CMI
    estimates (same CMI settings as ``cdl``)."""

    cmi_threshold: float = 1e-3
    cmi_tau: float = 0.9
    cmi_every: int = 10

    def check(self) -> None:
        super().check()
        _check_cmi(self)


@dataclass
class GRADERConfig(CommonConfig):
    """GRADER: per-variable GRUs over the parents' embeddings in a global graph from
    chi-square tests on the stored data (paper Table 6: embedding 128, GRU hidden 128;
    discovery every 10 episodes, p < 0.01: GRADER's defaults)."""

    embed_dim: int = 128
    hidden_dim: int = 128
    discover_every: int = 10
    p_value: float = 0.01

    def check(self) -> None:
        super().check()
        _positive(self, "discover_every", "embed_dim", "hidden_dim")
        if not 0.0 < self.p_value < 1.0:
            raise ConfigError("p_value must be in (0, 1)")


@dataclass
class NPSConfig(CommonConfig):
    """NPS (neural production systems; paper Table 6: 20 rules for Chemical, 15 for
    Magnetic, selector / rule-embedding dims 128, feature encoder 128 x 2 layers, rule
    networks 128 x 3 layers)."""

    num_rules: int = 20
    rule_embed_dim: int = 128
    selector_dim: int = 128
    feature_dims: tuple[int, ...] = (128, 128)
    rule_dims: tuple[int, ...] = (128, 128, 128)

    def check(self) -> None:
        super().check()
        _positive(self, "num_rules", "rule_embed_dim", "selector_dim")
        _positive_dims(self, "feature_dims")
        _positive_dims(self, "rule_dims")


@dataclass
class ModularConfig(CommonConfig):
    """Modular, design (i): one independent MLP per next-state variable."""

    hidden_dims: tuple[int, ...] = (128, 128, 128, 128)
    graph: str = "dense"  # "dense" (all inputs) or "global" (spec.global_graph)

    def check(self) -> None:
        super().check()
        _positive_dims(self, "hidden_dims", allow_empty=False)
        if self.graph not in ("dense", "global"):
            raise ConfigError("graph must be 'dense' or 'global'")


@dataclass
class MLPConfig(CommonConfig):
    """Monolithic MLP."""

    hidden_dims: tuple[int, ...] = (1024, 1024, 1024)

    def check(self) -> None:
        super().check()
        _positive_dims(self, "hidden_dims", allow_empty=False)


@dataclass
class GNNConfig(CommonConfig):
    """Fully connected one-round GNN (Kipf-style)."""

    node_dim: int = 256
    edge_dim: int = 256
    edge_dims: tuple[int, ...] = (512, 512, 512)
    node_dims: tuple[int, ...] = (512, 512, 512)

    def check(self) -> None:
        super().check()
        _positive(self, "node_dim", "edge_dim")
        _positive_dims(self, "edge_dims")
        _positive_dims(self, "node_dims")


CONFIGS: dict[str, type[CommonConfig]] = {
    "fcdl": FCDLConfig,
    "ncd": NCDConfig,
    "oracle": OracleConfig,
    "cdl": CDLConfig,
    "cdl_masked": CDLMaskedConfig,
    "grader": GRADERConfig,
    "mlp": MLPConfig,
    "modular": ModularConfig,
    "gnn": GNNConfig,
    "nps": NPSConfig,
}


def config_from_dict(name: str, d: dict[str, Any] | None = None) -> CommonConfig:
    """Validated config of model ``name`` from a plain dict (missing keys: defaults)."""
    if name not in CONFIGS:
        raise ConfigError(f"unknown model {name!r} (known: {', '.join(CONFIGS)})")
    cls = CONFIGS[name]
    d = dict(d or {})
    hints = typing.get_type_hints(cls)
    known = {f.name for f in fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in d.items():
        if key not in known:
            raise ConfigError(
                f"model {name!r}: unknown config key {key!r} (known: {', '.join(sorted(known))})"
            )
        kwargs[key] = _coerce(name, key, hints[key], value)
    cfg = cls(**kwargs)
    try:
        cfg.check()
    except ConfigError as exc:
        raise ConfigError(f"model {name!r}: {exc}") from None
    return cfg


def _coerce(model: str, key: str, hint: Any, value: Any) -> Any:
    where = f"model {model!r}: config key {key!r}"
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be a bool, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an int, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where} must be a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        return value
    if typing.get_origin(hint) is tuple:
        if not isinstance(value, list | tuple) or any(
            isinstance(v, bool) or not isinstance(v, int) for v in value
        ):
            raise ConfigError(f"{where} must be a list of ints, got {value!r}")
        return tuple(value)
    raise ConfigError(f"{where}: unsupported type")  # pragma: no cover


def _positive(cfg: Any, *keys: str) -> None:
    for k in keys:
        if not getattr(cfg, k) > 0:
            raise ConfigError(f"{k} must be > 0, got {getattr(cfg, k)!r}")


def _non_negative(cfg: Any, *keys: str) -> None:
    for k in keys:
        if getattr(cfg, k) < 0:
            raise ConfigError(f"{k} must be >= 0, got {getattr(cfg, k)!r}")


def _positive_dims(cfg: Any, key: str, allow_empty: bool = False) -> None:
    dims = getattr(cfg, key)
    if (not dims and not allow_empty) or any(d <= 0 for d in dims):
        raise ConfigError(f"{key} must be a non-empty list of positive ints, got {list(dims)!r}")
