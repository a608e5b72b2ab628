"""``/diagnostics`` values (``fcdl_sim.ros.health``): the keys each node publishes are the
keys ``docs/ros.md`` documents, values format as documented, and the diagnostics timer turns
every failure into a logged error instead of an exception."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest
from fcdl_sim.ros.health import (
    DIAGNOSTIC_KEYS,
    STATUS_NAMES,
    Health,
    RateMeter,
    Window,
    format_value,
    histogram_text,
    key_values,
)

DOCS = Path(__file__).resolve().parents[2] / "docs" / "ros.md"


def _documented() -> tuple[dict[str, tuple[str, ...]], dict[str, str], set[str]]:
    """Keys per node and status names from the docs' key table, and the explained keys."""
    text = DOCS.read_text()
    section = text.split("### `/diagnostics` keys", 1)[1].split("\n## ", 1)[0]
    keys, names, explained = {}, {}, set()
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if not line.startswith("| `"):
            continue
        if len(cells) == 3:  # node | status name | keys
            node = cells[0].strip("`")
            keys[node] = tuple(re.findall(r"`(\w+)`", cells[2]))
            names[node] = cells[1].strip("`")
        elif len(cells) == 2 and cells[1]:  # key | meaning
            explained.add(cells[0].strip("`"))
    return keys, names, explained


def test_docs_list_exactly_the_published_keys() -> None:
    keys, names, explained = _documented()
    assert keys == DIAGNOSTIC_KEYS
    assert names == STATUS_NAMES
    every = {k for ks in DIAGNOSTIC_KEYS.values() for k in ks}
    assert every <= explained, sorted(every - explained)


def test_key_values_in_documented_order_and_refuses_other_keys() -> None:
    values = {k: i for i, k in enumerate(reversed(DIAGNOSTIC_KEYS["recorder"]))}
    pairs = key_values("recorder", values)
    assert [k for k, _ in pairs] == list(DIAGNOSTIC_KEYS["recorder"])
    with pytest.raises(ValueError, match=r"missing keys \['output'\]"):
        key_values("recorder", {k: 0 for k in DIAGNOSTIC_KEYS["recorder"][1:]})
    with pytest.raises(ValueError, match=r"undocumented \['extra'\]"):
        key_values("recorder", {**values, "extra": 1})


def test_value_formatting() -> None:
    assert [format_value(v) for v in (True, False, None, 3, 2.0 / 3, math.nan, "a b")] == [
        "true", "false", "", "3", "0.667", "", "a b",
    ]  # fmt: skip
    assert format_value(["/state", "/lcg"]) == "/state /lcg"
    assert histogram_text([0, 4, 0, 2]) == "1:4 3:2"


def test_window_and_rate_meter() -> None:
    w = Window()
    assert all(math.isnan(x) for x in w.take()[1:])
    for x in (1.0, 3.0, 2.0):
        w.add(x)
    assert w.take() == (3, 2.0, 3.0)
    assert w.take()[0] == 0
    now = [10.0]
    meter = RateMeter(clock=lambda: now[0])
    now[0] = 12.0
    assert meter.rate(10) == 5.0
    now[0] = 13.0
    assert meter.rate(13) == 3.0
    assert meter.rate(13) == 0.0  # no time passed: no rate


def test_diagnostics_timer_logs_failures_and_publishes_valid_status() -> None:
    rclpy = pytest.importorskip("rclpy", reason="source scripts/env.sh")
    from fcdl_sim.ros.diagnostics import status_msg

    good = Health(1, "slow", {k: 1.5 for k in DIAGNOSTIC_KEYS["cem_node"]})
    msg = status_msg("cem_node", good)
    assert (msg.level, msg.name, msg.message) == (b"\x01", STATUS_NAMES["cem_node"], "slow")
    assert [kv.value for kv in msg.values] == ["1.500"] * len(DIAGNOSTIC_KEYS["cem_node"])

    import domain_coordinator

    ctx = rclpy.Context()
    with domain_coordinator.domain_id() as domain:
        rclpy.init(context=ctx, domain_id=domain)
        try:
            _check_timer(rclpy, ctx, good)
        finally:
            rclpy.shutdown(context=ctx)


def _check_timer(rclpy, ctx, good: Health) -> None:  # noqa: ANN001
    from fcdl_sim.ros.diagnostics import DiagnosticsTimer

    node = rclpy.create_node("diag_probe", context=ctx)
    calls = iter([RuntimeError("boom"), Health(0, "x", {"bad": 1}), good])

    def collect() -> Health:
        item = next(calls)
        if isinstance(item, Exception):
            raise item
        return item

    timer = DiagnosticsTimer(node, "cem_node", collect, period=60.0)
    assert [timer.publish() for _ in range(3)] == [False, False, True]
    assert (timer.errors, timer.published) == (2, 1)
    off = DiagnosticsTimer(node, "cem_node", collect, period=0.0)
    assert off.pub is None and off.publish() is False
    node.destroy_node()
