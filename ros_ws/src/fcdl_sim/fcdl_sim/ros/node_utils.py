"""Shared node plumbing: validated parameters, a service-wait loop and a safe main loop."""

from __future__ import annotations

import contextlib
import faulthandler
import signal
import sys
import time
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import rclpy
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterUninitializedException,
)
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

try:  # RCLError moved between releases; it is what a callback raises on a dead context
    from rclpy._rclpy_pybind11 import RCLError
except ImportError:  # pragma: no cover
    RCLError = RuntimeError  # type: ignore[misc, assignment]

Check = Callable[[Any], bool]


class ParameterError(ValueError):
    """An invalid parameter value; the message starts with the parameter's name."""


def declare(
    node: Node,
    defaults: Mapping[str, Any],
    checks: Mapping[str, tuple[Check, str]] | None = None,
) -> dict[str, Any]:
    """Declare parameters with defaults, read them and validate them.

    ``checks`` maps a name to ``(predicate, requirement text)``. Raises :class:`ParameterError`
    naming the parameter on a wrong type or a failed check.
    """
    values: dict[str, Any] = {}
    overrides = getattr(node, "_parameter_overrides", {}) or {}
    unknown = sorted(set(overrides) - set(defaults) - {"use_sim_time"})
    if unknown:
        raise ParameterError(
            f"parameter '{unknown[0]}': unknown parameter of {node.get_name()} "
            f"(known: {', '.join(sorted(defaults))})"
        )
    for name, default in defaults.items():
        try:
            node.declare_parameter(name, default)
            values[name] = node.get_parameter(name).value
        except (
            InvalidParameterTypeException,
            InvalidParameterValueException,
            ParameterUninitializedException,
        ) as exc:
            raise ParameterError(
                f"parameter '{name}': wrong type or value ({exc}); expected "
                f"{type(default).__name__} like {default!r}"
            ) from None
    for name, (ok, requirement) in (checks or {}).items():
        try:
            good = bool(ok(values[name]))
        except Exception:  # noqa: BLE001 - a check that raises is a failed check
            good = False
        if not good:
            raise ParameterError(
                f"parameter '{name}': invalid value {values[name]!r} ({requirement})"
            )
    return values


def wait_future(executor: SingleThreadedExecutor, future: Any, timeout: float | None) -> bool:
    """Spin until ``future`` is done (fast ``spin_once`` loop); False on timeout."""
    deadline = None if timeout is None else time.monotonic() + timeout
    while not future.done():
        left = 0.1 if deadline is None else deadline - time.monotonic()
        if left <= 0:
            return False
        # the answer wakes spin_once at once; a long timeout avoids busy polling that would
        # steal CPU from the node computing the answer on a small machine
        executor.spin_once(timeout_sec=min(left, 0.1))
    return True


def _linger(node: Node, timeout: float = 1.0) -> None:
    """Give reliable publishers a moment to get their last samples acknowledged."""
    from rclpy.duration import Duration

    if not rclpy.ok(context=node.context):
        return
    for pub in list(node.publishers):
        with contextlib.suppress(Exception):
            pub.wait_for_all_acked(Duration(seconds=timeout))


class FatalError(ParameterError):
    """A fatal condition found while running (e.g. a checkpoint whose spec does not match the
    live ``/env_spec``): the node stops with exit code 2; the message names the parameter."""


def _ignore_signals() -> None:
    """From here on a repeated SIGINT/SIGTERM must not interrupt finishing files."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(ValueError, OSError):  # not the main thread
            signal.signal(sig, signal.SIG_IGN)


@contextlib.contextmanager
def ending_quietly() -> Iterator[None]:
    """A spinning block that Ctrl-C or an external shutdown ends quietly; an RCL error once
    the context is gone (a callback racing the shutdown) is ignored."""
    try:
        yield
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        if rclpy.ok():
            raise


@contextlib.contextmanager
def tool_session(node: Node) -> Iterator[None]:
    """The body of a command-line tool's node (``echo``, ``play``): :func:`ending_quietly`,
    and the node and the context shut down however it ends."""
    try:
        with ending_quietly():
            yield
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def run_node(make_node: Callable[[], Node], args: list[str] | None = None) -> int:
    """Init rclpy, build a node and spin it; exit code 0 on SIGINT/SIGTERM (also a second
    one while closing), 2 on a bad parameter. ``make_node`` or a ``tick()`` may raise
    :class:`ParameterError`; a callback reports a fatal condition by setting the node's
    ``fatal`` attribute to a :class:`FatalError` (the loop then ends with exit code 2). The
    loop ends when the node sets ``finished``; a node method ``tick()`` is called after every
    ``spin_once``."""
    # ``kill -USR1 <pid>`` prints every thread's Python stack to stderr (a stuck node says where)
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    rclpy.init(args=args if args is not None else sys.argv)
    # rclpy's default signal handlers (SIGINT and SIGTERM) shut the context down; the loop
    # below then ends through ExternalShutdownException or rclpy.ok() turning false.
    node: Node | None = None
    code = 0
    try:
        with ending_quietly():
            node = make_node()
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            tick = getattr(node, "tick", None)
            while rclpy.ok() and not getattr(node, "finished", False):
                executor.spin_once(timeout_sec=0.05 if callable(tick) else 0.1)
                fatal = getattr(node, "fatal", None)
                if fatal is not None:
                    raise fatal
                if callable(tick):
                    tick()  # outside any callback: may wait on service futures with spin_once
    except ParameterError as exc:
        print(f"[fatal] {exc}", file=sys.stderr, flush=True)
        code = 2
    finally:
        _ignore_signals()
        if node is not None:
            _linger(node)
            close = getattr(node, "close", None)
            if callable(close):
                close()
            with contextlib.suppress(Exception):  # the context may be gone already
                node.destroy_node()
        rclpy.try_shutdown()
    return code
