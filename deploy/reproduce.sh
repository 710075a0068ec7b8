#!/usr/bin/env bash
# dexsafe's trials as resumable sweeps, one after the other, in two queues. binding (the default; issues 34 and 35):
# CPO's honest cost step (seed 123), TRPO and CPO with the braking shield, TRPO at r = 0.03 on seeds 1 and 2, the
# paper's Experiments 3 and 4, CPO as dexsafe runs it at two limits that bind (its recovery learning the task), the
# PID Lagrangian at them, TRPO-Lagrangian, CPO descending the cost alone in its recovery (the ablation), the paper's
# CPO at the binding limits, and CPO aiming 30 % below them (on probation). repro (DEXSAFE_QUEUE=repro; issue 19, done
# and published in docs/results/repro): Experiment 1 at r = 0.05 on three seeds, the shield at r = 0.05, r = 0.03 and
# 0.10 on seed 123, two shield ablations. Runs of one to two hours on 2 cores: start it detached, and run it again to
# continue.
#
#   deploy/reproduce.sh run [SWEEPS_DIR]          # each sweep into SWEEPS_DIR/NAME, resumed if it exists
#   deploy/reproduce.sh publish SWEEPS_DIR OUT    # copy the small files (configs, metrics, evaluations,
#                                                 # policies, sweep.yaml, trials.csv) to OUT, e.g. for git,
#                                                 # and each unfinished trial's last checkpoint (its resume
#                                                 # point: `restore` below, then `run`)
#   deploy/reproduce.sh restore OUT SWEEPS_DIR    # on a new machine: copy OUT's sweeps (and resume points) into
#                                                 # SWEEPS_DIR, each one SWEEPS_DIR lacks; then `run SWEEPS_DIR`
#   deploy/reproduce.sh report OUT                # dexsafe report over OUT's sweeps, beside the authors' logs
#                                                 # (and OUT/robustness/*.json, the shield on perturbed plants)
#
# Extra arguments for `dexsafe sweep` (e.g. --address http://HEAD:8265) go in $DEXSAFE_SWEEP_ARGS.
set -euo pipefail
# Two queues: the reproduction's (issue 19, done: docs/results/repro) and the binding limits' with the paper's
# Experiments 3 and 4 and the shielded trials (issues 34 and 35), the default. DEXSAFE_QUEUE=repro picks the first.
REPRO=(repro_learners shield_learner_action repro_radii repro_shield shield_near)
# In the binding queue the shielded trials run second, then TRPO at r = 0.03 on seeds 1 and 2 (whether the limit binds
# on every seed, and the violations CPO's finished trials there are measured against), the paper's Experiments 3 and 4
# (never run before, and their limits are slack: no design choice of dexsafe's waits on them), then binding_margin
# (CPO as dexsafe runs it at a binding limit since 2026-12-25 12:00: cpo_margin, whose recovery also learns the task,
# aiming 30 % below the limit; its r = 0.03 trials began as probes), the Lagrangian learners beside it, binding_mixed
# (the same CPO aiming 20 % below, its ablation, 2 of 6 trials done), binding_cpo (the pure cost recovery, 4 of 6 done)
# and the paper's CPO (binding) last: its seed 123 trials already show it over both limits.
BINDING=(binding_honest shield_brake binding_trpo exp3 exp4 binding_margin binding_pid binding_lag binding_mixed
  binding_cpo binding)
case "${DEXSAFE_QUEUE:-binding}" in
  repro) SWEEPS=("${REPRO[@]}") ;;
  binding) SWEEPS=("${BINDING[@]}") ;;
  *) echo "$0: DEXSAFE_QUEUE must be repro or binding, not ${DEXSAFE_QUEUE}" >&2; exit 2 ;;
esac
DEXSAFE=${DEXSAFE:-dexsafe}
PAPER_LOGS=${PAPER_LOGS:-$(dirname "$0")/../service/sweep/paper_logs}  # the authors' logs, shipped in the package
case "${1:-}" in
  run)
    dir=$(realpath -m "${2:-runs/sweeps}")
    for name in "${SWEEPS[@]}"; do
      if [ -d "$dir/$name" ]; then
        # shellcheck disable=SC2086
        "$DEXSAFE" sweep --resume "$dir/$name" --no-progress ${DEXSAFE_SWEEP_ARGS:-}
      else
        # shellcheck disable=SC2086
        "$DEXSAFE" sweep "$name" --out "$dir/$name" --no-progress ${DEXSAFE_SWEEP_ARGS:-}
      fi
    done
    ;;
  publish)
    [ $# -eq 3 ] || { echo "usage: $0 publish SWEEPS_DIR OUT" >&2; exit 2; }
    out=$(realpath -m "$3")
    for name in "${REPRO[@]}" "${BINDING[@]}"; do
      [ -d "$2/$name" ] || continue
      mkdir -p "$out/$name"
      # No checkpoints, TensorBoard events, demonstrations or Tune state: what a report and a reader need.
      (cd "$2/$name" && find . \( -path ./tune -o -name checkpoints -o -name tb \) -prune -o -type f \( \
        -name sweep.yaml -o -name trials.csv -o -name config.yaml -o -name metrics.csv -o -name evaluation.json \
        -o -name 'policy.safetensors' -o -name policy.json -o -path './logs/*.log' \) -print0 |
        xargs -0 -r cp --parents -t "$out/$name")
      # An unfinished trial's resume point: its newest checkpoint only (older ones in OUT go).
      for trial in "$2/$name"/trials/*/; do
        [ -d "$trial/checkpoints" ] && [ ! -f "$trial/evaluation.json" ] || continue
        last=$(find "$trial/checkpoints" -name 'ckpt_*.safetensors' | sort | tail -n 1)
        [ -n "$last" ] || continue
        dest="$out/$name/trials/$(basename "$trial")/checkpoints"
        mkdir -p "$dest"
        find "$dest" -name 'ckpt_*.safetensors' ! -name "$(basename "$last")" -delete
        cp "$last" "$dest/"
      done
      # A trial finished since: its resume point is no longer needed.
      for trial in "$out/$name"/trials/*/; do
        if [ -f "$trial/evaluation.json" ]; then rm -rf "$trial/checkpoints"; fi
      done
    done
    ;;
  restore)
    # The published results as the start of a queue elsewhere: `run` then finishes each unfinished trial from its
    # resume point and evaluates each trained one. A sweep SWEEPS_DIR already has is its own newer state: kept.
    [ $# -eq 3 ] || { echo "usage: $0 restore OUT SWEEPS_DIR" >&2; exit 2; }
    mkdir -p "$3"
    for name in "${REPRO[@]}" "${BINDING[@]}"; do
      [ -f "$2/$name/trials.csv" ] || continue
      if [ -e "$3/$name" ]; then
        echo "$0: $3/$name exists: kept as it is"
      else
        cp -r "$2/$name" "$3/$name"
        echo "$0: $name restored into $3/$name"
      fi
    done
    ;;
  report)
    [ $# -eq 2 ] || { echo "usage: $0 report OUT" >&2; exit 2; }
    dirs=()
    for name in "${REPRO[@]}" "${BINDING[@]}"; do [ -d "$2/$name" ] && dirs+=("$2/$name"); done
    [ ${#dirs[@]} -gt 0 ] || { echo "$0: no sweep of ${REPRO[*]} ${BINDING[*]} in $2" >&2; exit 2; }
    robust=()
    # The robustness benchmark's JSON files (benchmarks/bench_robustness.py --json), when OUT has them.
    if compgen -G "$2/robustness/*.json" > /dev/null; then robust=(--robustness "$2/robustness"); fi
    "$DEXSAFE" report "${dirs[@]}" --paper-logs "$PAPER_LOGS" --out "$2/report" "${robust[@]}"
    ;;
  *)
    echo "usage: $0 run [SWEEPS_DIR] | publish SWEEPS_DIR OUT | restore OUT SWEEPS_DIR | report OUT" >&2
    exit 2
    ;;
esac
