"""``reindex BAG_DIR``: recover a bag whose recorder was killed (like ``ros2 bag reindex``).

Finishes every unfinished MCAP file of the bag (summary, statistics, indexes; every message
of a complete chunk is kept) and rewrites ``metadata.yaml`` from the files. Exit 0 with one
line per recovered file, 1 when the directory holds no MCAP file.
"""

from __future__ import annotations

import argparse
import sys

from fcdl_sim.ros.bag import reindex


def main(argv: list[str] | None = None) -> int:
    """Entry point (``reindex``)."""
    ap = argparse.ArgumentParser(prog="reindex", description=__doc__.splitlines()[0])
    ap.add_argument("bag", help="bag directory (metadata.yaml + *.mcap)")
    ap.add_argument("--compression", default="zstd", choices=("zstd", "lz4", "none"))
    args = ap.parse_args(argv)
    try:
        recovered = reindex(args.bag, compression=args.compression)
    except (ValueError, OSError) as exc:
        print(f"reindex: {exc}", file=sys.stderr)
        return 1
    for r in recovered:
        state = "cut off" if r.truncated else "not finished"
        print(f"{r.path}: {state}; recovered {r.messages} messages")
    print(f"{args.bag}: metadata.yaml rewritten ({len(recovered)} file(s) recovered)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
