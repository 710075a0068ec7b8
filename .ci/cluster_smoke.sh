#!/usr/bin/env bash
# The cluster paths the unit tests cannot take from inside one process: join an existing `ray start` cluster
# with --address, and run training as a `ray job submit` job. Run by .ci/run inside its network namespace.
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
