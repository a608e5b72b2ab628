"""Library entry points of the environments: make an env by short name, read its spec.

``fcdl_sim.make("chemical", task="test1")`` is ``gymnasium.make("fcdl_sim/Chemical-v0",
task="test1")``; ``fcdl_sim.make_vec("chemical", 10)`` is the batched Chemical env.
Gymnasium 1.x wrappers do not forward attributes, so env attributes are read with
:func:`env_attr` / :func:`factored_spec`, which look through wrappers (and accept the
vectorised envs, which carry the attributes themselves).
"""

from __future__ import annotations

from typing import Any

ENV_IDS = {"chemical": "fcdl_sim/Chemical-v0", "magnetic": "fcdl_sim/Magnetic-v0"}


def env_id(name: str) -> str:
    """Gymnasium id of a short name (``chemical``, ``magnetic``) or of a full id."""
    if name in ENV_IDS:
        return ENV_IDS[name]
    if name in ENV_IDS.values():
        return name
    known = ", ".join([*ENV_IDS, *ENV_IDS.values()])
    raise ValueError(f"unknown environment {name!r} (known: {known})")


def make(name: str, **kwargs: Any) -> Any:
    """A Gymnasium env of this project by short name or id; ``kwargs`` go to the env.

    Chemical: ``rule``, ``task``, ``noise_scale``, ``noisy_nodes``, ``mechanisms`` /
    ``mechanism_seed``, ``max_steps`` (docs/chemical.md). Magnetic: ``task``, ``backend``,
    ... (docs/magnetic.md). Gymnasium's own keywords (``disable_env_checker``, ...) pass too.
    """
    import gymnasium as gym

    import fcdl_sim  # noqa: F401  (registers the ids)

    return gym.make(env_id(name), **kwargs)


def make_vec(name: str, num_envs: int, **kwargs: Any) -> Any:
    """The batched env of ``name`` (``num_envs`` copies, no auto-reset).

    Only Chemical has one (:class:`fcdl_sim.chemical.ChemicalVecEnv`, same keywords as the
    single env); for Magnetic use :func:`make` (the data collector batches a single env).
    """
    if env_id(name) != ENV_IDS["chemical"]:
        raise ValueError(f"make_vec: no vectorised env for {name!r} (only 'chemical')")
    from fcdl_sim.chemical import ChemicalVecEnv

    return ChemicalVecEnv(num_envs, **kwargs)


_MISSING = object()


def env_attr(env: Any, name: str, default: Any = _MISSING) -> Any:
    """Attribute ``name`` of an env, looking through Gymnasium wrappers.

    Works for wrapped Gymnasium envs (``get_wrapper_attr``), bare envs and the vectorised
    envs. Raises ``AttributeError`` naming the attribute unless ``default`` is given.
    """
    if hasattr(env, name):
        return getattr(env, name)
    getter = getattr(env, "get_wrapper_attr", None)
    if getter is not None:
        try:
            return getter(name)
        except AttributeError:
            pass
    unwrapped = getattr(env, "unwrapped", None)
    if unwrapped is not None and unwrapped is not env and hasattr(unwrapped, name):
        return getattr(unwrapped, name)
    if default is not _MISSING:
        return default
    raise AttributeError(f"{type(env).__name__} (and what it wraps) has no attribute {name!r}")


def factored_spec(env: Any) -> Any:
    """The :class:`~fcdl_sim.spec.FactoredSpec` of an env (through wrappers)."""
    from fcdl_sim.spec import FactoredSpec

    spec = env_attr(env, "spec_factored", None)
    if not isinstance(spec, FactoredSpec):
        raise TypeError(
            f"{type(env).__name__} exposes no FactoredSpec: a factored env needs an attribute "
            "'spec_factored' (a fcdl_sim.spec.FactoredSpec)"
        )
    return spec
