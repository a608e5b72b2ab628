#!/usr/bin/env bash
# The paper-budget study (issues 18 and 12): one ordered queue of runs (rule, method, seed,
# budget) below, served by STUDY_JOBS workers. A worker takes the first run that is neither
# finished nor held by another worker (a per-run flock, released when its holder dies) and
# runs it as one scripts/reproduce.py call: finished runs are skipped (their records exist),
# interrupted ones resume from their last checkpoint, so rerunning this script continues the
# study, and no core idles while runs are left (no phase barriers). Two workers, one torch
# thread each, nice 10 (measured the fastest layout on 2 cores: docs/results.md, "Speed").
#
# All runs of the study use one commit's code: run this from a git worktree of that commit
# (the records name it; the tables list the commits of their cells):
#
#   git worktree add ../study <commit>          # once; the study commit is in docs/results.md
#   cd ../study && bash scripts/study.sh /path/to/main
#
# Arguments: the checkout whose results/ receives the records (default: this one) and, as
# STUDY_JOBS / STUDY_NICE / STUDY_AUTOGROUP_NICE / STUDY_QUEUE in the environment, the layout
# and the queue. STUDY_DEADLINE (ISO 8601 time or unix seconds; e.g. the end of a session,
# after which the machine's runs/ may be gone): a run that would not finish by then, by its
# method's committed records, is not started (the workers go on down the queue for runs that
# fit), so no run is cut off. STUDY_RUNS: the folder of the run directories (default
# <checkout>/runs/study); a folder outside the checkout outlives a work tree laid anew. `bash scripts/study.sh --status [checkout]` prints every queued run's state
# (done, running, started: its last logged loop step, or queued) and starts nothing.
set -euo pipefail
STATUS=0
if [ "${1:-}" = --status ]; then STATUS=1; shift; fi  # print each queued run's state, run none
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DEST="$(cd "${1:-$ROOT}" && pwd)"
PY="${STUDY_PYTHON:-$DEST/.venv/bin/python}"
RUNS="${STUDY_RUNS:-$DEST/runs/study}"  # the run directories (checkpoints; not committed)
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
run_one() {  # STEPS RULE METHOD SEED
  # Magnetic FCDL/NCD only with the sparsity weight chosen without ground truth: the λ
  # sweep's records (scripts/select_lambda.py) must choose the default; else skipped (76)
  case "$2:${3%%_*}" in
    magnetic:fcdl | magnetic:ncd)
      "$PY" scripts/select_lambda.py --check-default --models "${3%%_*}" \
        --records "$DEST/results/magnetic/lambda" || return 76 ;;
  esac
  "$PY" scripts/reproduce.py --jobs 1 --nice "$NICE" --steps "$1" --rules "$2" \
    --methods "$3" --seeds "$4" --root "$RUNS" --records "$DEST/results" \
    ${STUDY_DEADLINE:+--deadline "$STUDY_DEADLINE"}
}
# The queue, in order: "budget rules methods seeds" per line, expanded to single runs
# (seed-major within a line, so a line's first seeds of every method come first);
# STUDY_QUEUE replaces it (same format).
QUEUE="${STUDY_QUEUE:-
16100 full_fork  fcdl,ncd           1-3
16100 full_fork  mlp,oracle         1-3
16100 full_fork  cdl                1-3
16100 full_chain fcdl,ncd           1-3
16100 full_fork  fcdl,ncd           4-5
16100 full_chain mlp,oracle,cdl     1-3
16100 full_chain fcdl,ncd           4-5
16100 full_fork  fcdl_free,ncd_free 1-3
5000  magnetic   fcdl,ncd,oracle,mlp,modular,cdl,nps,gnn 1-3
16100 full_fork  modular,nps        1-3
16100 full_chain modular,nps        1-3
16100 full_fork  fcdl_k2,fcdl_k4,fcdl_k8,fcdl_k32 1-3
16100 full_fork  fcdl_kmeans,fcdl_revive 1-3
9000  full_fork  grader,gnn         1-3
9000  full_chain grader,gnn         1-3
}"
# Notes on the queue. CDL (own networks), GRADER (GRU), NPS: docs/models.md. Magnetic: every
# column of Table 1 but GRADER's (categorical only) at the Magnetic preset's 5,000 loop steps;
# FCDL's and NCD's sparsity weight is the one chosen without ground truth by
# scripts/select_lambda.py (fcdl_model.config.ENV_MODEL_DEFAULTS). fcdl_k<K>: FCDL with
# codebook size K (the default is 16), the paper's Table 3. fcdl_kmeans / fcdl_revive:
# beyond the paper (k-means codebook initialisation, dead-code revival). GRADER and GNN at a
# reduced budget: one update and five 640-candidate roll-outs take ~2.6 s (GRADER) and ~2.3 s
# (GNN) on one core here (docs/results.md, "Dynamics models"), ~10 h per full-budget run;
# their table (docs/results.md, study-tables-9000) reads every other method's full-budget
# runs at step 9,000.
expand_queue() {  # one "budget rule method seed" line per run
  local steps rules methods seeds seed rule method
  while read -r steps rules methods seeds; do
    [ -n "$steps" ] || continue
    if [[ "$seeds" == *-* ]]; then seeds="$(seq -s, "${seeds%-*}" "${seeds#*-}")"; fi
    for seed in ${seeds//,/ }; do
      for rule in ${rules//,/ }; do
        for method in ${methods//,/ }; do echo "$steps $rule $method $seed"; done
      done
    done
  done <<< "$QUEUE"
}
LOCKS="$RUNS/.locks"
mkdir -p "$LOCKS"
CELLS="$(expand_queue)"
recorded() {  # STEPS RULE METHOD SEED: a record of at least STEPS loop steps is filed
  # (reproduce.py skips a run whose record covers its config: fcdl_planner.sweep.covered)
  local where="$DEST/results/chemical/$2" n
  [ "$2" = magnetic ] && where="$DEST/results/magnetic"
  n="$(grep -o '"finished_step": *[0-9]*' "$where/$3/seed$4/record.json" 2>/dev/null | grep -o '[0-9]*$')"
  [ -n "$n" ] && [ "$n" -ge "$1" ]
}
status() {  # one line per queued run, then the counts
  local steps rule method seed dir state step n_done=0 n_run=0 n_part=0 n_queue=0
  while read -r steps rule method seed; do
    dir="$RUNS/$rule/$method/s${seed}_steps$steps"
    step=""
    [ -f "$dir/train.csv" ] && step="$(tail -n 1 "$dir/train.csv" | cut -d, -f1)"
    [ "$step" = step ] && step=""
    if [ -f "$dir/done.json" ]; then
      state=done; n_done=$((n_done + 1))
    elif recorded "$steps" "$rule" "$method" "$seed"; then
      state="done (committed record)"; n_done=$((n_done + 1))
    elif ! flock -n 8 8> "$LOCKS/$rule.$method.s$seed.$steps.lock"; then
      state="running${step:+ (loop step $step)}"; n_run=$((n_run + 1))
    elif [ -n "$step" ]; then
      state="started (loop step $step)"; n_part=$((n_part + 1))
    else
      state=queued; n_queue=$((n_queue + 1))
    fi
    printf '%-10s %-16s seed %-2s %6s steps  %s\n' "$rule" "$method" "$seed" "$steps" "$state"
  done <<< "$CELLS"
  echo "$n_done done, $n_run running, $n_part started, $n_queue queued"
}
if [ "$STATUS" = 1 ]; then status; exit 0; fi
worker() {
  local steps rule method seed rc
  while read -r steps rule method seed; do
    rc=0
    # the run's lock: held by this subshell and the run's processes (they inherit fd 9),
    # released when they end or die; a run another worker holds is skipped (75)
    (
      flock -n 9 || exit 75
      run_one "$steps" "$rule" "$method" "$seed"
    ) 9> "$LOCKS/$rule.$method.s$seed.$steps.lock" || rc=$?
    if [ "$rc" -eq 76 ]; then
      echo "[study] $rule $method seed $seed skipped: its λ is not chosen yet" >&2
    elif [ "$rc" -ne 0 ] && [ "$rc" -ne 75 ]; then
      echo "[study] $rule $method seed $seed ($steps steps) exited $rc" >&2
    fi
  done <<< "$CELLS"
}
for _ in $(seq "$JOBS"); do worker & done
wait
