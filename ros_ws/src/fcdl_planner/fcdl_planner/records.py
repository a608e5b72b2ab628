"""Provenance of a run and its compact record (what the repository keeps of a finished run).

A run directory (``runs/...``, not committed) holds weights, replay buffer and full logs. Its
*record* is kilobytes: the resolved config, every provenance segment (commit, dirty flag,
package versions, machine, threads, load and the host's speed by the reference kernel at its
start and end; one segment per start or resume; a segment whose process was killed ends at
the checkpoint the next one resumed from, marked ``cut_off``), wall and CPU time
per loop phase, every evaluation record, per-episode training returns as columns and the final
per-code graphs. Records live under ``results/<env>/<rule>/<method>/seed<k>/record.json``;
the tables and figures of ``docs/results.md`` are built from them alone
(``scripts/reproduce.py --tables-only``).
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

RECORD_SCHEMA = 1
PROVENANCE_FILE = "provenance.json"
_PACKAGES = ("torch", "numpy", "gymnasium", "mujoco", "robosuite")


def code_commit(path: str | Path | None = None) -> dict[str, Any]:
    """``{"commit": sha or None, "dirty": bool or None}`` of the git checkout holding ``path``
    (default: this file). ``FCDL_COMMIT`` overrides (an install without ``.git``)."""
    if os.environ.get("FCDL_COMMIT"):
        return {"commit": os.environ["FCDL_COMMIT"], "dirty": None}
    where = Path(path) if path is not None else Path(__file__).resolve().parent
    try:
        sha = subprocess.run(
            ["git", "-C", str(where), "rev-parse", "HEAD"],
            capture_output=True, text=True, check=True, timeout=10,
        ).stdout.strip()  # fmt: skip
        status = subprocess.run(
            ["git", "-C", str(where), "status", "--porcelain", "--untracked-files=no", "--",
             "ros_ws/src", "scripts"],
            capture_output=True, text=True, check=True, timeout=10,
        ).stdout  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": sha, "dirty": bool(status.strip())}


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def host_speed() -> float:
    """The reference kernel's one-thread GFLOP/s now (:func:`fcdl_model.runtime.reference_gflops`,
    ~0.1 s): how fast the host was when a segment started or ended."""
    from fcdl_model.runtime import reference_gflops

    return round(reference_gflops(1), 2)


def segment_speeds(segment: Mapping[str, Any]) -> list[float]:
    """A run segment's host-speed readings (:func:`host_speed` at its start and end, where
    taken): the provenance keys that :func:`build_record` writes."""
    keys = ("reference_gflops_1thread", "reference_gflops_1thread_end")
    return [float(segment[k]) for k in keys if isinstance(segment.get(k), (int, float))]


def machine_info() -> dict[str, Any]:
    """Platform, CPU model, cores, torch's CPU kernel level and thread counts, load average."""
    import torch

    return {
        "platform": platform.platform(),
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch_threads": torch.get_num_threads(),
        "load_avg": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }


def package_versions() -> dict[str, str | None]:
    """Versions of the packages that decide a run's numbers (None: not installed)."""
    from importlib import metadata

    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def start_segment(run_dir: Path, step: int) -> None:
    """Append a provenance segment (this process's commit, versions, machine) to the run."""
    path = run_dir / PROVENANCE_FILE
    segments = json.loads(path.read_text()) if path.exists() and step > 0 else []
    # a segment that started at or after the checkpoint resumed now left no kept work
    segments = [s for s in segments if s.get("step_from", 0) < step]
    if segments and "step_to" not in segments[-1]:  # killed: its kept work ends here
        segments[-1].update(step_to=int(step), cut_off=True)
    segments.append(
        {
            "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "step_from": int(step),
            **code_commit(),
            "versions": package_versions(),
            "machine": machine_info(),
            "reference_gflops_1thread": host_speed(),
        }
    )
    _write_json(path, segments)


def end_segment(run_dir: Path, step: int) -> None:
    """Close the last provenance segment: its final loop step and the load at the end."""
    path = run_dir / PROVENANCE_FILE
    if not path.exists():
        return
    segments = json.loads(path.read_text())
    if segments:
        segments[-1]["step_to"] = int(step)
        segments[-1]["load_avg_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
        segments[-1]["reference_gflops_1thread_end"] = host_speed()
    _write_json(path, segments)


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    os.replace(tmp, path)


def _episodes(records: list[Mapping[str, Any]]) -> dict[str, list[Any]]:
    cols = ("step", "return_mean", "success", "pred_loss")
    return {c: [r.get(c) for r in records] for c in cols}


def build_record(run_dir: str | Path, method: str | None = None) -> dict[str, Any]:
    """The compact record of a finished run directory (raises if it has not finished)."""
    from .mbrl import RunFiles

    run_dir = Path(run_dir)
    done_path = run_dir / "done.json"
    if not done_path.exists():
        raise FileNotFoundError(f"{run_dir}: not finished (no done.json)")
    done = json.loads(done_path.read_text())
    cfg = done["config"]
    env = cfg["env"]["name"]
    files = RunFiles(run_dir, env)
    evals = files.read("eval")
    for rec in evals[:-1]:  # the ground truth is the same at every evaluation: keep it once
        (rec.get("model") or {}).pop("true_graphs", None)
    prov = run_dir / PROVENANCE_FILE
    graphs = None
    ptr = run_dir / "checkpoint.json"
    if ptr.exists():
        from fcdl_model.checkpoint import load_checkpoint
        from fcdl_model.metrics import code_graphs

        model, _ = load_checkpoint(run_dir / json.loads(ptr.read_text())["dir"] / "model.pt")
        adj = code_graphs(model)
        graphs = (
            None
            if adj is None
            else [["".join("01"[int(v)] for v in row) for row in k] for k in adj]
        )
    return {
        "schema": RECORD_SCHEMA,
        "env": env,
        "rule": cfg["env"]["rule"] if env == "chemical" else env,
        "method": method or cfg["model"]["name"],
        "seed": int(cfg["seed"]),
        "total_steps": int(cfg["train"]["total_steps"]),
        "finished_step": int(done["step"]),
        "updates": int(done["updates"]),
        "wall_s": float(done["wall_s"]),
        "timing": {"wall": done["timing_total_s"], "cpu": done["cpu_total_s"]},
        "provenance": json.loads(prov.read_text()) if prov.exists() else [],
        "config": cfg,
        "evals": evals,
        "episodes": _episodes(files.read("episode")),
        "code_graphs": graphs,  # final eval adjacency: per code, N strings of N+M "0"/"1"
    }


def record_path(root: str | Path, env: str, rule: str, method: str, seed: int) -> Path:
    """``root/<env>/<rule>/<method>/seed<k>/record.json`` (Magnetic: rule = ``magnetic``)."""
    parts = [env] if env == rule else [env, rule]
    return Path(root).joinpath(*parts, method, f"seed{seed}", "record.json")


def write_record(rec: Mapping[str, Any], root: str | Path) -> Path:
    """File a record (from :func:`build_record`) at its place under ``root``; returns the path."""
    path = record_path(root, rec["env"], rec["rule"], rec["method"], rec["seed"])
    path.parent.mkdir(parents=True, exist_ok=True)
    _write_json(path, rec)
    return path


def export_record(run_dir: str | Path, root: str | Path, method: str | None = None) -> Path:
    """Write the record of a finished run under ``root``; returns its path."""
    return write_record(build_record(run_dir, method), root)


def load_records(root: str | Path) -> list[dict[str, Any]]:
    """Every ``record.json`` under ``root``, sorted by (env, rule, method, seed)."""
    recs = [json.loads(p.read_text()) for p in Path(root).rglob("record.json")]
    return sorted(recs, key=lambda r: (r["env"], r["rule"], r["method"], r["seed"]))
