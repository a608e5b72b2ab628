#!/usr/bin/env python3
"""The main job: a Chemical full-fork FCDL model driving the closed loop over ROS 2.

``make demo`` (or ``python scripts/demo.py`` in a sourced env):

1. trains a default-architecture FCDL model on random-policy Chemical data with the offline
   trainer (progress bar; a few minutes on 2 cores), or loads the cached one from
   ``runs/demo/<key>/checkpoint.pt`` (also copied to ``runs/demo/model.pt``);
2. starts recorder, model_node, cem_node and sim_node as processes on a free ROS domain and
   runs ``--episodes`` episodes, printing each episode's reward as it ends;
3. prints the MCAP path, draws the code-usage histogram and per-code LCGs from it, writes
   the recorded ``/lcg/image`` of the last step (and ``/lcg/codes/image``) as PNGs with
   the message's pixels, and prints the ``ros2`` commands to look at the run.

Options: ``--episodes 3 --task train|test1|test2|test3 --updates 200 --transitions 10000
--batch-size 64 --seed 1 --checkpoint PATH`` (skip training) ``--retrain``.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
INSTALL = ROOT / "ros_ws" / "install"
for pkg in ("fcdl_sim", "fcdl_model", "fcdl_planner"):
    sys.path.insert(0, str(ROOT / "ros_ws" / "src" / pkg))


def ensure_setup() -> None:
    """Build the workspace on first use; re-exec inside the sourced environment if needed."""
    if not (INSTALL / "setup.bash").exists():
        subprocess.run(["bash", str(ROOT / "scripts" / "setup.sh")], check=True)
    try:
        import fcdl_msgs.msg  # noqa: F401
        from ament_index_python.packages import get_package_prefix

        get_package_prefix("fcdl_sim")
    except Exception:  # noqa: BLE001 - not sourced: run again under scripts/env.sh
        if os.environ.get("FCDL_DEMO_REEXEC"):
            raise
        cmd = f'source "{ROOT}/scripts/env.sh" && exec python "{__file__}" "$@"'
        env = dict(os.environ, FCDL_DEMO_REEXEC="1")
        code = subprocess.call(["bash", "-c", cmd, "demo", *sys.argv[1:]], env=env)
        raise SystemExit(code) from None


def train_or_load(args: argparse.Namespace) -> Path:
    """The demo checkpoint: given, cached, or trained now (offline trainer, tqdm bar)."""
    if args.checkpoint:
        return Path(args.checkpoint)
    key = f"fcdl_full_fork_s{args.seed}_t{args.transitions}_u{args.updates}_b{args.batch_size}"
    run_dir = ROOT / "runs" / "demo" / key
    ckpt = run_dir / "checkpoint.pt"
    if ckpt.exists() and not args.retrain:
        print(f"[demo] using the cached model {ckpt}")
    else:
        if run_dir.exists():
            shutil.rmtree(run_dir)
        print(
            f"[demo] training FCDL (full_fork, {args.transitions} random transitions, "
            f"{args.updates} updates of batch {args.batch_size}) -> {run_dir}",
            flush=True,
        )
        import torch
        from fcdl_model import train_offline

        torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))
        t0 = time.time()
        metrics = train_offline.main(
            [
                "--model",
                "fcdl",
                "--rule",
                "full_fork",
                "--seed",
                str(args.seed),
                "--transitions",
                str(args.transitions),
                "--updates",
                str(args.updates),
                "--out",
                str(run_dir),
                "--set",
                f"train.batch_size={args.batch_size}",
                "--set",
                f"train.eval_every={args.updates}",
                "--set",
                f"train.checkpoint_every={args.updates}",
            ]
        )
        acc = (metrics.get("id") or {}).get("accuracy")
        print(
            f"[demo] trained in {time.time() - t0:.0f} s"
            + (f" (ID accuracy {acc:.3f})" if isinstance(acc, float) else "")
        )
    shutil.copy(ckpt, ROOT / "runs" / "demo" / "model.pt")
    return ckpt


def run_graph(args: argparse.Namespace, ckpt: Path, domain: int) -> Path:
    """Run the closed loop over ROS; prints episode rewards while it runs."""
    from fcdl_sim.tools.launch_graph import Graph

    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    mcap = ROOT / "runs" / "demo" / f"run_{stamp}.mcap"
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    g = Graph(log_dir=mcap.with_name(mcap.stem + "_logs"), env=env)
    sim_params = {
        "max_episodes": str(args.episodes),
        "min_subscribers": "3",
        "task": args.task,
        "rule": "full_fork",
        "mechanism_seed": str(args.seed),
        "seed": str(args.seed),
    }
    print(
        f"[demo] closed loop over ROS 2 (domain {domain}): {args.episodes} episodes of "
        f"{args.task}",
        flush=True,
    )
    ok = False
    try:
        g.start("recorder", {"output": str(mcap)})
        g.start("model_node", {"checkpoint": str(ckpt), "min_lcg_subscribers": "1"})
        g.start("cem_node", {"min_subscribers": "3", "seed": str(args.seed)})
        sim = g.start("sim_node", sim_params)
        seen = 0
        t0 = time.time()
        while True:
            lines = re.findall(
                r"episode (\d+) return ([-\d.]+) success (\w+)", g.log_text("sim_node")
            )
            for ep, ret, succ in lines[seen:]:
                print(
                    f"  episode {ep}: reward {float(ret):6.3f} (mean {float(ret) / 25:.3f}"
                    f" per step), success {succ}",
                    flush=True,
                )
            seen = len(lines)
            if sim.poll() is not None:
                break
            dead = [n for n, p in g.procs.items() if p.poll() is not None]
            if dead or time.time() - t0 > args.timeout:
                print(f"[demo] stopping early: {dead or 'timeout'}", file=sys.stderr)
                break
            time.sleep(0.2)
        ok = sim.returncode == 0
    finally:
        codes = g.stop_all(["sim_node", "cem_node", "model_node", "recorder"])
    if not ok or any(c != 0 for c in codes.values()):
        print(f"[demo] exit codes {codes}; logs in {g.log_dir}", file=sys.stderr)
        raise SystemExit(1)
    print(f"[demo] done in {time.time() - t0:.1f} s; process logs in {g.log_dir}")
    return mcap


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--task", default="train", choices=("train", "test1", "test2", "test3"))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--transitions", type=int, default=20_000)
    ap.add_argument("--updates", type=int, default=1000)
    ap.add_argument("--batch-size", type=int, default=256)
    ap.add_argument("--checkpoint", default="", help="use this checkpoint (no training)")
    ap.add_argument("--retrain", action="store_true", help="ignore the cached model")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds for the ROS run")
    args = ap.parse_args(argv)
    ensure_setup()
    import domain_coordinator

    ckpt = train_or_load(args)
    with domain_coordinator.domain_id() as domain:
        mcap = run_graph(args, ckpt, domain)

    from fcdl_model.tools.plot_mcap import plot_run
    from fcdl_sim.ros.mcap_io import summarize

    s = summarize(mcap)
    print(f"[demo] episode rewards (from the MCAP): {[round(r, 3) for r in s['returns']]}")
    print(f"[demo] recorded {mcap}  ({s['counts']})")
    from fcdl_model.tools.lcg_png import write_pngs

    plots = mcap.with_name(mcap.stem + "_plots")
    files = plot_run(mcap, plots)
    for name, path in files.items():
        print(f"[demo] {name}: {path}")
    for topic, path in write_pngs(mcap, plots).items():
        print(f"[demo] {topic} (as recorded): {path}")
    rel = os.path.relpath(mcap, Path.cwd())
    print("\nLook at the run (in a shell: source scripts/env.sh):")
    print(f"  what was recorded:  ros2 bag info {rel}")
    print(f"  replay it:          ros2 bag play {rel}")
    print("  the LCG, live:      ros2 topic echo /lcg --once   (while it plays)")
    print("  as an image:        ros2 topic echo /lcg/image --once --no-arr  (any image viewer)")
    print("  the state's rate:   ros2 topic hz /state          (while it plays)")
    print("  node health:        ros2 topic echo /diagnostics  (while the graph runs)")
    print(f"  plot the run:       ros2 run fcdl_model plot_run {rel}")
    print(
        "  run it again:       python -m fcdl_sim.tools.launch_graph --episodes 3 "
        f"--checkpoint {os.path.relpath(ckpt, Path.cwd())} --record runs/demo/again.mcap"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
