"""What every node reports on ``/diagnostics``, as plain data (no rclpy import).

:data:`DIAGNOSTIC_KEYS` is the one list of the keys each node publishes (``docs/ros.md``
documents the same list, and a test holds the two together). A node collects its values
into a :class:`Health`; :func:`key_values` checks the keys against the list and formats the
values as the strings a ``diagnostic_msgs/KeyValue`` carries. :class:`Window` and
:class:`RateMeter` turn counters into per-period means, maxima and rates.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

# DiagnosticStatus levels (diagnostic_msgs/msg/DiagnosticStatus)
OK, WARN, ERROR = 0, 1, 2

#: ``diagnostics_period`` of every node: seconds between two ``/diagnostics`` arrays.
DIAGNOSTICS_PERIOD = 1.0
DIAGNOSTICS_CHECK = (
    lambda v: v == 0.0 or 0.05 <= v <= 60.0,
    "0 (off) or in [0.05, 60] seconds",
)

#: The keys of each node's ``DiagnosticStatus`` (in this order). Rates, means and maxima
#: are over the last period; counts are since the node started.
DIAGNOSTIC_KEYS: dict[str, tuple[str, ...]] = {
    "sim_node": (
        "env",  # environment name
        "task",
        "episode",  # current episode (-1 before the first reset)
        "step",  # step of the current episode
        "episodes_finished",
        "states_published",
        "state_rate_hz",
        "last_return",  # return of the last finished episode ('' before the first)
        "actions_ignored",  # answers to another (older, duplicate, terminal) state
        "actions_dropped",  # malformed /action messages
        "resets_served",  # /reset requests that started an episode
    ),
    "model_node": (
        "model",  # model name ('' before the model exists)
        "checkpoint",  # path ('' for an untrained model)
        "checkpoint_sha256",  # of the loaded checkpoint file ('' without one)
        "codebook_size",  # K (0 for models without codes)
        "codes_used",  # codes seen at least once on /lcg
        "code_histogram",  # 'code:count' of the codes seen, space-separated
        "lcgs_published",
        "lcg_rate_hz",
        "rollout_requests",
        "rollout_rate_hz",
        "rollout_ms_mean",  # time inside the /rollout callback
        "rollout_ms_max",
        "predict_requests",
        "requests_rejected",
        "memo_hit_rate",  # rows answered by the roll-out memo ('' without memo)
        "online_learning",
        "online_updates",
        "skipped_noisy",  # transitions not learned from (a noisy-sensor state)
        "inputs_dropped",  # malformed /state, /action, /env_spec messages
    ),
    "cem_node": (
        "plans",  # actions published
        "plan_rate_hz",
        "plan_ms_mean",
        "plan_ms_max",
        "rollout_calls",
        "rollout_latency_ms_mean",  # /rollout round trip seen by the planner
        "rollout_latency_ms_max",
        "rollout_timeouts",  # calls that got no answer within service_timeout
        "plan_failures",  # plans retried (timeout, rejection, model absent mid-plan)
        "waiting_for_model",
        "inputs_dropped",  # malformed /state, /env_spec messages
        "horizon",
        "num_candidates",
        "num_iters",
    ),
    "recorder": (
        "output",  # bag directory or .mcap file
        "topics",  # recorded topics
        "messages",  # written so far
        "message_rate_hz",
        "messages_per_topic",  # 'topic=count', space-separated
        "flushes",  # finished, flushed chunks
        "file_bytes",  # size of the MCAP file on disk
    ),
}

#: ``DiagnosticStatus.name`` of each node's status.
STATUS_NAMES = {
    "sim_node": "sim_node: simulator",
    "model_node": "model_node: dynamics model",
    "cem_node": "cem_node: CEM planner",
    "recorder": "recorder: MCAP bag",
}
HARDWARE_ID = "fcdl"


@dataclass
class Health:
    """One node's status: level (``OK``/``WARN``/``ERROR``), a short message, the values."""

    level: int
    message: str
    values: dict[str, object] = field(default_factory=dict)


def format_value(value: object) -> str:
    """The string of a value in a ``KeyValue``: bools ``true``/``false``, floats with 3
    decimals (``nan`` as ''), None as '', sequences space-separated."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:.3f}"
    if isinstance(value, (list, tuple)):
        return " ".join(format_value(v) for v in value)
    return str(value)


def key_values(node: str, values: Mapping[str, object]) -> list[tuple[str, str]]:
    """``(key, text)`` pairs in the documented order; ``ValueError`` unless ``values`` has
    exactly the keys :data:`DIAGNOSTIC_KEYS` lists for ``node``."""
    keys = DIAGNOSTIC_KEYS[node]
    missing = [k for k in keys if k not in values]
    extra = sorted(set(values) - set(keys))
    if missing or extra:
        raise ValueError(f"{node} diagnostics: missing keys {missing}, undocumented {extra}")
    return [(k, format_value(values[k])) for k in keys]


def histogram_text(counts: Sequence[int]) -> str:
    """``'code:count'`` of the non-zero entries, space-separated."""
    return " ".join(f"{k}:{int(n)}" for k, n in enumerate(counts) if n)


class Window:
    """Samples of the current period: count, mean and maximum; :meth:`take` starts anew."""

    def __init__(self) -> None:
        self.count, self.total, self.max = 0, 0.0, 0.0

    def add(self, value: float) -> None:
        self.count += 1
        self.total += float(value)
        self.max = max(self.max, float(value))

    def take(self) -> tuple[int, float, float]:
        """``(count, mean, max)`` of the period (mean and max NaN when empty), then reset."""
        out = (self.count, self.total / self.count if self.count else math.nan,
               self.max if self.count else math.nan)  # fmt: skip
        self.count, self.total, self.max = 0, 0.0, 0.0
        return out


class RateMeter:
    """Rate of a growing counter between two calls of :meth:`rate`."""

    def __init__(self, clock=time.monotonic) -> None:  # noqa: ANN001 - a () -> float
        self._clock = clock
        self._t = clock()
        self._n = 0

    def rate(self, count: int) -> float:
        """Per-second growth of ``count`` since the last call (since creation at first)."""
        now = self._clock()
        dt = now - self._t
        hz = (count - self._n) / dt if dt > 0 else 0.0
        self._t, self._n = now, count
        return hz
