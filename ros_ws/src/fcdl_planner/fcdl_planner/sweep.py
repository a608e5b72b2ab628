"""Execution of a sweep (methods x rules x seeds): local processes or Ray tasks.

A *job* is ``(label, cfg, out, method)``: one MBRL run of the resolved config ``cfg`` in the
run directory ``out``, whose compact record (``fcdl_planner.records``) is filed under the
label ``method``. Both backends run a job with :func:`run_job` and the driver files the
record it returns, so the record layout does not depend on who ran the run:

* ``local``: in this process (``workers`` = 1) or in a pool of fresh spawned processes;
* ``ray``: one Ray task per run, declaring ``torch_threads`` CPUs (at least one), on a local
  Ray started for the sweep or on an existing cluster (``address``). A task whose worker
  process or node dies is retried (``retries`` times) and resumes from the run's last
  checkpoint; an error raised by the run itself (a bad model config) is not retried.

Idempotent: a job whose on-disk record already covers its config, or whose run directory
has finished, is skipped; an interrupted run directory is resumed. The terminal shows one
bar (runs finished / total); each run writes its output, loop step included, to
``out/run.log`` and one line per start to ``out/attempts.jsonl``.
"""

from __future__ import annotations

import copy
import io
import json
import os
import re
import socket
import sys
import threading
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .config import DEFAULTS
from .records import (
    build_record,
    host_speed,
    load_records,
    record_path,
    segment_speeds,
    write_record,
)

Job = tuple[str, dict[str, Any], Path, str]
LOG_FILE = "run.log"
ATTEMPTS_FILE = "attempts.jsonl"
# keys that decide how a run executes, not its numbers (ignored when records are compared)
EXECUTION_KEYS = (("run_dir",), ("train", "progress"))
_RUN_FILES = ("config.yaml", "metrics.jsonl", "train.csv", "eval.csv")
HEARTBEAT_S = 30.0  # a held run lock is touched this often
LOCK_STALE_S = 300.0  # a lock from another host untouched for this long is stale
_ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")
_LINE_TOKENS = re.compile(r"(\r|\n)")


@dataclass
class Outcome:
    """What became of one job: ``status`` is ``done``, ``skipped`` or ``failed``."""

    label: str
    status: str
    message: str
    record: Path | None = None
    node: str | None = None


# ------------------------------------------------------------------------------ one run
def parse_seeds(text: str) -> list[int]:
    """Seeds from the command line: ``1-3`` (a range, both ends included) or ``1,2,5``."""
    if "-" in text:
        a, b = (int(x) for x in text.split("-", 1))
        return list(range(a, b + 1))
    return [int(s) for s in text.split(",") if s]


def _holder_alive(holder: dict[str, Any], lock: Path) -> bool:
    """Whether the process named by a lock still runs: on this host by its pid, on another
    host by the lock's heartbeat (refreshed every ``HEARTBEAT_S`` while its run goes on)."""
    if holder.get("host") not in (None, socket.gethostname()):
        try:
            return time.time() - lock.stat().st_mtime < LOCK_STALE_S
        except OSError:
            return False
    try:
        os.kill(int(holder["pid"]), 0)
    except (ProcessLookupError, ValueError, KeyError, TypeError):
        return False
    except PermissionError:
        return True
    return True


def _read_lock(lock: Path) -> dict[str, Any]:
    text = lock.read_text().strip()
    if text.isdigit():  # the older plain-pid lock
        return {"pid": int(text), "host": None, "owner": None}
    try:
        return dict(json.loads(text))
    except (ValueError, TypeError):
        return {}


def take_lock(out: Path, owner: str | None = None) -> Path | None:
    """Take ``out/.lock``; None while another live process holds it.

    A lock is stale when its process is gone (same host), when its heartbeat stopped
    (another host), or when it was taken by an earlier attempt of the same ``owner`` (a Ray
    task retried after its worker or node died)."""
    out.mkdir(parents=True, exist_ok=True)
    lock = out / ".lock"
    if lock.exists():
        holder = _read_lock(lock)
        same_task = owner is not None and holder.get("owner") == owner
        if holder and not same_task and _holder_alive(holder, lock):
            return None
        lock.unlink(missing_ok=True)
    try:
        fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return None
    mine = {"host": socket.gethostname(), "pid": os.getpid(), "owner": owner}
    os.write(fd, json.dumps(mine).encode())
    os.close(fd)
    return lock


def run_one(cfg: dict[str, Any], out: Path, owner: str | None = None) -> str:
    """Run, resume or skip one configuration in ``out``; returns what happened."""
    from .mbrl import train

    done = out / "done.json"
    if done.exists() and json.loads(done.read_text())["step"] >= cfg["train"]["total_steps"]:
        return "skipped (finished)"
    lock = take_lock(out, owner)
    if lock is None:
        return "skipped (another process is running it)"
    beat = threading.Event()
    threading.Thread(target=_heartbeat, args=(lock, beat), daemon=True).start()
    try:
        resume = (out / "checkpoint.json").exists()
        if done.exists():
            done.unlink()
        if (out / "config.yaml").exists() and not resume:
            for name in _RUN_FILES:  # started but no checkpoint yet: restart from scratch
                (out / name).unlink(missing_ok=True)
        t0 = time.time()
        train(cfg, out, resume=resume)
        return f"{'resumed' if resume else 'ran'} in {time.time() - t0:.0f} s"
    finally:
        beat.set()
        lock.unlink(missing_ok=True)


def _heartbeat(lock: Path, stop: threading.Event) -> None:
    """Refresh the lock's mtime every ``HEARTBEAT_S`` until ``stop`` is set."""
    while not stop.wait(HEARTBEAT_S):
        try:
            os.utime(lock)
        except OSError:
            return


class LineLog(io.TextIOBase):
    """A text stream into ``path`` that keeps plain lines and turns a progress bar's refreshes
    (carriage returns, cursor moves) into timestamped lines, at most one per ``interval``
    seconds; the latest refresh is always written before the next plain line and on close."""

    def __init__(self, path: Path, interval: float = 10.0) -> None:
        super().__init__()
        self._f = open(path, "a", buffering=1)  # noqa: SIM115 - closed by close()
        self._interval = float(interval)
        self._last = -float("inf")
        self._buf = ""  # the line being written
        self._refresh = False  # that line began with a carriage return (a bar refresh)
        self._status = ""  # latest refresh not yet written

    def writable(self) -> bool:
        return True

    def isatty(self) -> bool:
        return False

    def write(self, s: str) -> int:
        for tok in _LINE_TOKENS.split(_ANSI.sub("", s)):
            if tok == "\r":
                self._end_refresh()
                self._refresh = True
            elif tok == "\n":
                if self._refresh:
                    self._end_refresh()
                elif self._buf.strip():
                    self._status_out(force=True)
                    self._line(self._buf.rstrip())
                self._buf, self._refresh = "", False
            else:
                self._buf += tok
        return len(s)

    def _end_refresh(self) -> None:
        if self._buf.strip():
            self._status = self._buf.strip()
            self._status_out(force=False)
        self._buf = ""

    def _status_out(self, force: bool) -> None:
        now = time.monotonic()
        if self._status and (force or now - self._last >= self._interval):
            self._line(self._status)
            self._status, self._last = "", now

    def _line(self, text: str) -> None:
        self._f.write(f"{time.strftime('%H:%M:%S')} {text}\n")

    def close(self) -> None:
        if not self.closed:
            if self._refresh:
                self._end_refresh()
            elif self._buf.strip():
                self._status_out(force=True)
                self._line(self._buf.rstrip())
            self._status_out(force=True)
            self._f.close()
        super().close()


def run_job(
    cfg: dict[str, Any],
    out: Path,
    method: str,
    want_record: bool,
    owner: str | None = None,
    node: str | None = None,
    log_interval: float = 10.0,
) -> dict[str, Any]:
    """Run one job with its output in ``out/run.log``; returns ``{"message", "record"}``.

    ``record`` is the compact record (a dict) when the run has finished and ``want_record``,
    else None. The run's tqdm bar (its loop step) goes into the log instead of a terminal."""
    out.mkdir(parents=True, exist_ok=True)
    attempt = {
        "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "node": node,
    }
    with open(out / ATTEMPTS_FILE, "a") as f:
        f.write(json.dumps(attempt) + "\n")
    cfg = json.loads(json.dumps(cfg))
    cfg["train"]["progress"] = True  # its bar becomes the log's step lines
    log = LineLog(out / LOG_FILE, log_interval)
    saved = sys.stdout, sys.stderr
    sys.stdout = sys.stderr = log
    try:
        print(f"attempt {json.dumps(attempt)}", flush=True)
        try:
            message = run_one(cfg, out, owner)
        except BaseException:
            log.write(traceback.format_exc())
            raise
        print(message, flush=True)
    finally:
        sys.stdout, sys.stderr = saved
        log.close()
    record = build_record(out, method) if want_record and (out / "done.json").exists() else None
    return {"message": message, "record": record}


# --------------------------------------------------------------------------- idempotence
def _without(cfg: dict[str, Any], keys: Sequence[tuple[str, ...]]) -> dict[str, Any]:
    cfg = json.loads(json.dumps(cfg))
    for path in keys:
        node = cfg
        for k in path[:-1]:
            node = node.get(k, {})
        node.pop(path[-1], None)
    return cfg


def job_record_path(cfg: dict[str, Any], method: str, records: Path) -> Path:
    """Where the record of ``cfg`` run as ``method`` lives under ``records``."""
    env = cfg["env"]["name"]
    rule = cfg["env"]["rule"] if env == "chemical" else env
    return record_path(records, env, rule, method, int(cfg["seed"]))


def _absent_as_default(cfg: Mapping[str, Any], defaults: Mapping[str, Any]) -> dict[str, Any]:
    """``cfg`` with every key of ``defaults`` it lacks set to its default: a record written
    before a key existed ran with that key's default (a new key's default keeps the old
    behaviour, and a change of numbers is a named option, off by default)."""
    out = copy.deepcopy(dict(cfg))
    for key, value in defaults.items():
        if key not in out:
            out[key] = copy.deepcopy(value)
        elif isinstance(value, Mapping) and isinstance(out[key], Mapping):
            out[key] = _absent_as_default(out[key], value)
    return out


def record_covers(rec: dict[str, Any], cfg: dict[str, Any]) -> bool:
    """Whether a record holds a finished run of ``cfg`` (the same config apart from execution
    keys and keys added since the record, at their defaults; at least ``cfg``'s budget)."""
    budget = int(cfg["train"]["total_steps"])
    if int(rec.get("finished_step", -1)) < budget or "config" not in rec:
        return False
    keys = (*EXECUTION_KEYS, ("train", "total_steps"))
    recorded = _absent_as_default(rec["config"], DEFAULTS)
    return _without(recorded, keys) == _without(cfg, keys)


def covered(job: Job, records: Path | None) -> Path | None:
    """The on-disk record that already covers ``job`` (None: it has to run)."""
    if records is None:
        return None
    _, cfg, _, method = job
    path = job_record_path(cfg, method, records)
    if not path.exists():
        return None
    try:
        return path if record_covers(json.loads(path.read_text()), cfg) else None
    except (OSError, ValueError):
        return None


def record_host_gflops(rec: Mapping[str, Any]) -> float | None:
    """The mean reference-kernel reading (one thread, GFLOP/s) over a record's run segments,
    taken at each segment's start and end (:func:`fcdl_planner.records.host_speed`); None for a
    record from before the readings were taken."""
    vals = [v for seg in rec.get("provenance") or [] for v in segment_speeds(seg) if v > 0]
    return sum(vals) / len(vals) if vals else None


def expected_wall_s(
    job: Job, records: Path | None, host_gflops: float | None = None
) -> float | None:
    """Wall seconds ``job`` still needs: the committed records' wall time per loop step of its
    method (its rule's records, else any of its env's; a variant such as ``fcdl_free`` with no
    record of its own goes by its base method's) times the loop steps left (a started run
    continues from its last checkpoint). None: no record of the method to go by.

    A record that read the host's speed (:func:`record_host_gflops`) is scaled by it against
    ``host_gflops`` (the reading now): a record from a host half as fast counts half its time
    per loop step. Given a reading now, records with readings come first: the rule's, else
    the env's other rules' (a Chemical rule changes the graph, not the sizes a loop step
    computes with), and only then the rule's records without readings.
    The records were timed in the layout they ran in (the study's: two runs side by side), so
    the estimate holds for that layout."""
    if records is None or not Path(records).is_dir():
        return None
    _, cfg, out, method = job
    env = cfg["env"]["name"]
    rule = cfg["env"]["rule"] if env == "chemical" else env
    recs = [r for r in load_records(records) if r["env"] == env]
    same = [r for r in recs if r["method"] == method] or [
        r for r in recs if r["method"] == method.split("_")[0]
    ]
    mine = [r for r in same if r["rule"] == rule] or same
    if host_gflops:
        read = [r for r in mine if record_host_gflops(r)]
        mine = read or [r for r in same if record_host_gflops(r)] or mine

    def pace(rec: Mapping[str, Any]) -> float:
        then = record_host_gflops(rec)
        scale = then / host_gflops if then and host_gflops else 1.0
        return rec["wall_s"] / rec["finished_step"] * scale

    per_step = sorted(pace(r) for r in mine if r.get("finished_step"))
    if not per_step:
        return None
    done = 0
    state = Path(out) / "checkpoint.json"
    if state.exists():
        try:
            done = int(json.loads(state.read_text())["step"])
        except (OSError, ValueError, KeyError):
            done = 0
    left = max(int(cfg["train"]["total_steps"]) - done, 0)
    return per_step[len(per_step) // 2] * left  # the median run's pace


def deferral(
    job: Job,
    records: Path | None,
    deadline: float,
    unknown_s: float,
    now: float | None = None,
    host_gflops: float | None = None,
) -> str | None:
    """Why ``job`` should not start before the ``deadline`` (unix time), or None if it would
    finish by then: its expected wall time (:func:`expected_wall_s` on a host reading
    ``host_gflops``, with a 10 % margin; a method without records is taken to need
    ``unknown_s``) exceeds the time left. A run not started cannot be lost when the session
    running it ends."""
    left = deadline - (time.time() if now is None else now)
    need = expected_wall_s(job, records, host_gflops)
    basis = "from its method's records"
    if need is None:
        need, basis = unknown_s, "no record of its method: assumed"
    else:
        need *= 1.1
    if need <= left:
        return None
    return (
        f"not started: needs ~{need / 60:.0f} min ({basis}), "
        f"{max(left, 0) / 60:.0f} min left before the deadline"
    )


def record_numbers(rec: dict[str, Any]) -> dict[str, Any]:
    """A record without what depends on the machine or the run's history (provenance, wall
    and CPU times, execution keys): equal for two runs of one config and seed."""
    rec = json.loads(json.dumps(rec))
    for key in ("provenance", "wall_s", "timing"):
        rec.pop(key, None)
    for ev in rec.get("evals", []):
        ev.pop("wall_s", None)
    rec["config"] = _without(rec.get("config", {}), EXECUTION_KEYS)
    return rec


# ------------------------------------------------------------------------------ backends
def _set_nice(niceness: int) -> None:
    """Set this process's niceness to ``niceness`` (absolute; a lower one is kept)."""
    if niceness and hasattr(os, "setpriority"):
        try:
            if os.getpriority(os.PRIO_PROCESS, 0) < niceness:
                os.setpriority(os.PRIO_PROCESS, 0, niceness)
        except OSError:
            pass


def _local_job(cfg: dict[str, Any], out: Path, method: str, want: bool, nice: int) -> dict:
    _set_nice(nice)
    return run_job(cfg, out, method, want)


def _bar(total: int) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc="sweep", unit="run", dynamic_ncols=True, file=sys.stderr)


def _file(result: dict[str, Any], records: Path | None) -> Path | None:
    rec = result.get("record")
    if records is None or rec is None:
        return None
    return write_record(rec, records)


def execute(
    jobs: Sequence[Job],
    backend: str = "local",
    workers: int = 1,
    niceness: int = 0,
    records: Path | None = None,
    address: str | None = None,
    retries: int = 3,
    report: Callable[[str], None] | None = None,
    deadline: float | None = None,
    unknown_s: float = 3 * 3600.0,
) -> list[Outcome]:
    """Run ``jobs`` on ``backend`` (``local`` or ``ray``); returns one :class:`Outcome` each.

    ``workers``: runs side by side (local processes, or the CPUs of a local Ray started for
    the sweep; ignored with ``address``, where the cluster's CPUs decide). ``records``: file
    each finished run's record there and skip jobs whose record already covers them.
    ``deadline`` (unix time): skip jobs that would not finish by then (:func:`deferral`,
    judged for each job as if it started now, with the records' paces scaled by the host's
    speed now)."""
    if backend not in ("local", "ray"):
        raise ValueError(f"backend: {backend!r} is not one of local, ray")
    if retries < 0:
        raise ValueError(f"retries: must be >= 0, got {retries}")
    jobs = [(label, cfg, Path(out).resolve(), method) for label, cfg, out, method in jobs]
    outcomes: list[Outcome] = []
    todo: list[Job] = []
    bar = _bar(len(jobs))
    say = report or bar.write
    host = host_speed() if deadline is not None else None  # the records' paces scale by it
    for job in jobs:
        have = covered(job, records)
        why = (
            None
            if have or deadline is None
            else deferral(job, records, deadline, unknown_s, host_gflops=host)
        )
        if have is not None or why is not None:
            msg = f"skipped (record {have})" if have else f"skipped ({why})"
            outcomes.append(Outcome(job[0], "skipped", msg, have))
            say(f"[{job[0]}] {msg}")
            bar.update(1)
        else:
            todo.append(job)
    try:
        if backend == "ray":
            outcomes += _execute_ray(todo, workers, niceness, records, address, retries, bar, say)
        else:
            outcomes += _execute_local(todo, workers, niceness, records, bar, say)
    finally:
        bar.close()
    return outcomes


def _finish(
    job: Job, result: dict[str, Any], records: Path | None, node: str | None = None
) -> Outcome:
    label = job[0]
    path = _file(result, records)
    status = "skipped" if result["message"].startswith("skipped") else "done"
    msg = result["message"] + (f"; record {path}" if path else "")
    return Outcome(label, status, msg, path, node)


def _execute_local(jobs, workers, niceness, records, bar, say) -> list[Outcome]:  # noqa: ANN001
    outcomes: list[Outcome] = []
    want = records is not None
    if workers <= 1:
        _set_nice(niceness)
        for job in jobs:
            label, cfg, out, method = job
            try:
                outcomes.append(_finish(job, run_job(cfg, out, method, want), records))
            except Exception as exc:  # noqa: BLE001 - report and go on with the other runs
                outcomes.append(Outcome(label, "failed", f"failed: {exc!r}"))
            say(f"[{label}] {outcomes[-1].message}")
            bar.update(1)
        return outcomes
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(workers, mp_context=ctx, max_tasks_per_child=1) as pool:
        futures = {
            pool.submit(_local_job, cfg, out, method, want, niceness): (label, cfg, out, method)
            for label, cfg, out, method in jobs
        }
        for fut in as_completed(futures):
            job = futures[fut]
            try:
                outcomes.append(_finish(job, fut.result(), records))
            except Exception as exc:  # noqa: BLE001
                outcomes.append(Outcome(job[0], "failed", f"failed: {exc!r}"))
            say(f"[{job[0]}] {outcomes[-1].message}")
            bar.update(1)
    return outcomes


def _source_paths() -> list[str]:
    """The source folders of the pure-Python cores (so Ray workers can import them)."""
    src = Path(__file__).resolve().parents[2]
    return [str(src / pkg) for pkg in ("fcdl_sim", "fcdl_model", "fcdl_planner")]


def _ray_task(
    cfg: dict[str, Any], out: str, method: str, want: bool, niceness: int
) -> dict[str, Any]:
    """Body of one Ray task: the run, on whichever node Ray placed it."""
    import ray

    ctx = ray.get_runtime_context()
    _set_nice(niceness)
    node = ctx.get_node_id()
    result = run_job(cfg, Path(out), method, want, owner=ctx.get_task_id(), node=node)
    return {**result, "node": node}


def _describe(exc: BaseException) -> str:
    """One line naming a Ray failure: the run's own exception, or the lost worker or node."""
    cause = getattr(exc, "cause", None)
    if isinstance(cause, BaseException):
        return f"{type(cause).__name__}: {cause}"
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}"


def _execute_ray(jobs, workers, niceness, records, address, retries, bar, say):  # noqa: ANN001
    try:
        import ray
    except ImportError as exc:
        raise RuntimeError(
            "the Ray backend needs Ray: pip install -r requirements-ray.txt "
            "(scripts/setup.sh installs it unless FCDL_RAY=0)"
        ) from exc
    path = os.pathsep.join([*_source_paths(), *filter(None, [os.environ.get("PYTHONPATH")])])
    runtime_env = {"env_vars": {"PYTHONPATH": path}}
    kwargs: dict[str, Any] = {"runtime_env": runtime_env, "log_to_driver": False}
    if address:
        ray.init(address=address, **kwargs)
    else:
        ray.init(num_cpus=max(1, workers), include_dashboard=False, **kwargs)
    try:
        task = ray.remote(max_calls=1, max_retries=retries, retry_exceptions=False)(_ray_task)
        refs = {}
        for job in jobs:
            _, cfg, out, method = job
            cpus = max(1, int(cfg.get("torch_threads") or 1))
            ref = task.options(num_cpus=cpus, name=f"run {job[0]}").remote(
                cfg, str(out), method, records is not None, niceness
            )
            refs[ref] = job
        outcomes: list[Outcome] = []
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            job = refs[ready[0]]
            try:
                result = ray.get(ready[0])
                outcomes.append(_finish(job, result, records, result.get("node")))
            except Exception as exc:  # noqa: BLE001 - a run's own error: reported once
                outcomes.append(Outcome(job[0], "failed", f"failed: {_describe(exc)}"))
            node = outcomes[-1].node
            say(f"[{job[0]}] {outcomes[-1].message}" + (f" (node {node[:8]})" if node else ""))
            bar.update(1)
        return outcomes
    finally:
        ray.shutdown()
