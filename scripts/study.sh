#!/usr/bin/env bash
# The paper-budget Chemical study (issue 18), in the order its phases should finish. Every
# phase is one scripts/reproduce.py call: finished runs are skipped (their records exist),
# interrupted ones resume from their last checkpoint, so rerunning this script continues the
# study. Two runs side by side, one torch thread each, nice 10 (measured the fastest layout on
# 2 cores: docs/results.md, "Thread layout").
#
# All runs of the study use one commit's code: run this from a git worktree of that commit
# (the records name it; the tables list the commits of their cells):
#
#   git worktree add ../study <commit>          # once; the study commit is in docs/results.md
#   cd ../study && bash scripts/study.sh /path/to/main
#
# Arguments: the checkout whose results/ receives the records (default: this one) and, as
# STUDY_JOBS / STUDY_NICE / STUDY_AUTOGROUP_NICE in the environment, the layout.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DEST="$(cd "${1:-$ROOT}" && pwd)"
PY="${STUDY_PYTHON:-$DEST/.venv/bin/python}"
JOBS="${STUDY_JOBS:-2}"
NICE="${STUDY_NICE:-10}"
cd "$ROOT"
# Linux's autogroup scheduler (kernel.sched_autogroup_enabled = 1) shares the CPU between
# sessions first, so a process's nice acts only against its own session: a study started with
# setsid then gets no more CPU than one test run of another session. STUDY_AUTOGROUP_NICE sets
# this session's group niceness against the others (e.g. -5 to keep the study ahead; root only
# below 0).
if [ -n "${STUDY_AUTOGROUP_NICE:-}" ] && [ -w /proc/$$/autogroup ]; then
  echo "$STUDY_AUTOGROUP_NICE" > /proc/$$/autogroup
fi
run() {
  "$PY" scripts/reproduce.py --jobs "$JOBS" --nice "$NICE" --steps "${STEPS:-16100}" \
    --root "$DEST/runs/study" --records "$DEST/results" "$@"
}
# 1. full-fork: the headline comparison first, seeds interleaved
run --rules full_fork --methods fcdl,ncd --seeds 1-3
run --rules full_fork --methods mlp,oracle --seeds 1-3
run --rules full_fork --methods fcdl,ncd --seeds 4-5
# 2. full-chain
run --rules full_chain --methods fcdl,ncd --seeds 1-3
run --rules full_chain --methods mlp,oracle --seeds 1-3
run --rules full_chain --methods fcdl,ncd --seeds 4-5
# 3. fairness ablation: FCDL and NCD without the causal-order prior
run --rules full_fork --methods fcdl_free,ncd_free --seeds 1-3
# 4. the rewritten baselines (CDL's own networks, GRADER's GRU, NPS) and Modular: from a commit
#    that has them (any commit whose tests/unit/test_numerics_pin.py passes unchanged computes
#    the same FCDL numbers)
run --rules full_fork,full_chain --methods cdl,grader,nps,modular --seeds 1-3
# 5. Magnetic, every column of Table 1 but GRADER's (categorical only), at the Magnetic
#    preset's 5,000 loop steps; FCDL's and NCD's sparsity weight is the one chosen without
#    ground truth by scripts/select_lambda.py (fcdl_model.config.ENV_MODEL_DEFAULTS)
STEPS=5000 run --rules magnetic --methods mlp,modular,gnn,nps,cdl,oracle,ncd,fcdl --seeds 1-3
# 6. beyond the paper: FCDL with k-means codebook initialisation and with dead-code revival
run --rules full_fork --methods fcdl_kmeans,fcdl_revive --seeds 1-3
# 7. GNN at a reduced budget: at the paper's sizes one update takes 1.31 s and one CEM roll-out
#    of 640 candidates 0.17 s (x 5 iterations) on one core here (benchmarks/results/models.json),
#    ~2.2 s per loop step, so the full budget would need ~9 h per run; 9,000 loop steps
#    (~5 h) is the largest that fits the ~6 h a run may take. Its table (docs/results.md,
#    section study-tables-9000) reads every other method's full-budget runs at step 9,000.
STEPS=9000 run --rules full_fork,full_chain --methods gnn --seeds 1-3
