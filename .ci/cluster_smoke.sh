#!/usr/bin/env bash
# The cluster paths the unit tests cannot take from inside one process: join an existing `ray start` cluster
# with --address, and run training and a sweep as `ray job submit` jobs. Run by .ci/run inside its network
# namespace.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$PWD/.venv/bin:$PATH" RAY_USAGE_STATS_ENABLED=0
work=$(mktemp -d)
export DEXSAFE_CACHE="$work/cache"  # generated demonstrations stay in the scratch folder
trap 'deploy/local_cluster.sh stop >/dev/null 2>&1 || true; rm -rf "$work"' EXIT

deploy/local_cluster.sh start 2 >"$work/head.log" 2>&1 || { cat "$work/head.log"; exit 1; }
smoke=(smoke --set iterations=1 --set demos.episodes=2 --no-progress)

dexsafe train "${smoke[@]}" --run-dir "$work/joined" --address 127.0.0.1:6379 >"$work/joined.log" 2>&1 \
  || { cat "$work/joined.log"; exit 1; }
test -f "$work/joined/policy.safetensors"
echo "cluster smoke: dexsafe train --address joined the running cluster"

ray job submit --address http://127.0.0.1:8265 -- dexsafe train "${smoke[@]}" --run-dir "$work/job" \
  >"$work/job.log" 2>&1 || { cat "$work/job.log"; exit 1; }
test -f "$work/job/policy.safetensors"
echo "cluster smoke: dexsafe train ran as a ray job submit job"

# The README's cluster sequence for sweeps: the ci sweep as a job, its working directory uploaded; every trial
# must have written its metrics, its policy and its evaluation.
ray job submit --address http://127.0.0.1:8265 --working-dir . -- \
  dexsafe sweep configs/sweeps/ci.yaml --out "$work/sweep" --no-progress >"$work/sweep.log" 2>&1 \
  || { cat "$work/sweep.log"; exit 1; }
trials=$(find "$work/sweep/trials" -mindepth 1 -maxdepth 1 -type d | wc -l)
[ "$trials" = 2 ] || { echo "cluster smoke: expected 2 trials, found $trials"; cat "$work/sweep.log"; exit 1; }
for trial in "$work/sweep/trials"/*/; do
  for f in metrics.csv policy.safetensors evaluation.json; do
    test -s "$trial/$f" || { echo "cluster smoke: $trial has no $f"; cat "$work/sweep.log"; exit 1; }
  done
done
grep -q '^dexsafe sweep: 2/2 trials finished' "$work/sweep.log" || { cat "$work/sweep.log"; exit 1; }
echo "cluster smoke: dexsafe sweep ran its 2 trials on Ray Tune as a ray job submit job"
