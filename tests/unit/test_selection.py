"""Regularisation weight chosen without ground truth: the paired one-SE rule, and the
Magnetic λ table in docs/results.md kept equal to what the committed records give."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from fcdl_model.selection import one_se_choice
from fcdl_planner import report

ROOT = Path(__file__).resolve().parents[2]


def test_picks_the_largest_value_not_measurably_worse_than_the_best() -> None:
    # seed offsets (different data) are much larger than the differences between values
    offset = {1: 0.0, 2: 5.0, 3: -4.0}
    losses = {
        0.01: {s: 1.00 + o for s, o in offset.items()},
        0.1: {s: 1.00 + o + e for (s, o), e in zip(offset.items(), (0.01, -0.01, 0.005))},
        1.0: {s: 1.00 + o + 0.3 for s, o in offset.items()},  # clearly worse on every seed
    }
    c = one_se_choice(losses)
    assert c.best == 0.01
    assert c.excess[0.1][0] == pytest.approx(0.005 / 3)
    assert c.chosen == 0.1
    # unpaired, the seed spread (std ~4.5) would hide the 0.3 excess of λ = 1 entirely
    assert c.excess[1.0] == pytest.approx((0.3, 0.0), abs=1e-12)


def test_the_best_value_is_chosen_when_every_stronger_one_is_worse() -> None:
    losses = {0.01: {1: 2.0, 2: 3.0}, 0.1: {1: 1.0, 2: 2.0}, 1.0: {1: 1.5, 2: 2.6}}
    c = one_se_choice(losses)
    assert (c.best, c.chosen) == (0.1, 0.1)


def test_rejects_unpaired_or_single_seed_candidates() -> None:
    with pytest.raises(ValueError, match="same seeds"):
        one_se_choice({0.1: {1: 1.0, 2: 1.0}, 1.0: {1: 1.0, 3: 1.0}})
    with pytest.raises(ValueError, match="at least 2"):
        one_se_choice({0.1: {1: 1.0}, 1.0: {1: 2.0}})
    with pytest.raises(ValueError, match="non-finite"):
        one_se_choice({0.1: {1: 1.0, 2: float("nan")}})


def test_check_default_passes_only_for_a_complete_sweep_choosing_the_default(
    capsys,  # noqa: ANN001
    repo_module,  # noqa: ANN001
) -> None:
    """``--check-default`` (the study's gate before Magnetic FCDL/NCD runs): 3 until every λ
    has the planned seeds, 3 while the choice differs from ENV_MODEL_DEFAULTS, else 0."""
    from fcdl_model.config import env_model_defaults

    mod = repo_module("scripts/select_lambda.py")
    default = float(env_model_defaults("magnetic", "fcdl")["reg_coef"])
    other = default * 10

    def rec(lam: float, seed: int, nll: float) -> dict:
        return {"model": "fcdl", "reg_coef": lam, "seed": seed, "criterion": {"id_nll": nll}}

    # the default clearly best on every seed: chosen; the other clearly worse
    recs = [rec(default, s, -1.0 - s) for s in (1, 2, 3)]
    recs += [rec(other, s, -0.5 - s) for s in (1, 2)]
    assert mod.check_default(recs, ["fcdl"], [1, 2, 3]) == 3  # λ other lacks seed 3
    assert "no λ chosen yet" in capsys.readouterr().err
    recs.append(rec(other, 3, -3.5))
    assert mod.check_default(recs, ["fcdl"], [1, 2, 3]) == 0
    flipped = [{**r, "criterion": {"id_nll": -r["criterion"]["id_nll"]}} for r in recs]
    assert mod.check_default(flipped, ["fcdl"], [1, 2, 3]) == 3  # now λ other is chosen
    assert "set it first" in capsys.readouterr().err


def test_docs_lambda_table_equals_the_records(repo_module) -> None:  # noqa: ANN001
    mod = repo_module("scripts/select_lambda.py")
    built = mod.markdown(mod.load(ROOT / "results" / "magnetic" / "lambda"))
    doc = (ROOT / "docs" / "results.md").read_text()
    assert report.current_section(doc, mod.SECTION) == built, (
        "docs/results.md is stale: run `python scripts/select_lambda.py --tables-only "
        "--out docs/results.md`"
    )


def test_an_interrupted_run_resumes_with_its_own_config(
    tmp_path,  # noqa: ANN001
    monkeypatch,  # noqa: ANN001
    repo_module,  # noqa: ANN001
) -> None:
    """A λ run cut off by a session's end continues: the resumed call carries the run's
    identity and ``--resume`` but none of the ``--set`` overrides (train_offline refuses
    those and takes them from the run's config.json)."""
    import argparse

    from fcdl_model import train_offline
    from fcdl_model.config import ConfigError

    mod = repo_module("scripts/select_lambda.py")
    calls: list = []
    monkeypatch.setattr(train_offline, "run", lambda a, cfg: calls.append((a, cfg)) or {})
    args = argparse.Namespace(transitions=500, updates=4, id_batch=16, checkpoint_every=2)
    out = tmp_path / "run"
    argv = mod.offline_argv(args, "fcdl", "0.1", 2, out)
    train_offline.main(argv)
    ((a, cfg),) = calls
    assert cfg["model"]["reg_coef"] == 0.1 and not a.resume
    out.mkdir()
    keys = ("model", "env", "backend", "rule", "transitions", "seed", "updates")
    run = {k: getattr(a, k) for k in keys}
    (out / "config.json").write_text(json.dumps({"run": run, "config": cfg}))
    with pytest.raises(ConfigError, match="drop --config/--set"):
        train_offline.main([*argv, "--resume"])
    train_offline.main(mod.resume_argv(argv))
    resumed, saved = calls[-1]
    assert resumed.resume and saved == cfg and str(resumed.out) == str(out)
