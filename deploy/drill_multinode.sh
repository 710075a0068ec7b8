#!/usr/bin/env bash
# The multi-node fault drill, longer than CI's (tests/cluster/test_multinode.py), on one machine: a head and two
# worker nodes as `ray start` raylets (deploy/local_cluster.sh start / join), `dexsafe train` joined with
# --address; then one worker node killed mid-run, a new node joining, the driver killed, and `--resume`. At the
# end, the run's nodes lines and cluster/* columns, and whether its metrics equal an uninterrupted run's.
#
#   unshare -n sh -c 'ip link set lo up && deploy/drill_multinode.sh [ITERATIONS]'   # loopback only (as root)
#
# It stops every node it started, by session (never `ray stop`), whatever happens.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$PWD/.venv/bin:$PATH" RAY_USAGE_STATS_ENABLED=0
iterations=${1:-12}
work=$(mktemp -d)
export DEXSAFE_CACHE=${DEXSAFE_CACHE:-$work/cache} PORT=${PORT:-6390} DASHBOARD_PORT=${DASHBOARD_PORT:-8290}
address=127.0.0.1:$PORT
limit_s=${LIMIT_S:-1800}
driver=""

node() {  # node NAME start|join|stop ...: one raylet, its state in the drill's folder
  DEXSAFE_CLUSTER_STATE="$work/$1.state" bash deploy/local_cluster.sh "${@:2}"
}
cleanup() {
  if [ -n "$driver" ]; then kill -KILL -- "-$driver" 2>/dev/null || true; fi
  for state in "$work"/*.state; do
    [ -f "$state" ] || continue
    DEXSAFE_CLUSTER_STATE=$state STOP_SIGNAL=KILL bash deploy/local_cluster.sh stop >/dev/null 2>&1 || true
  done
  rm -rf "$work"
}
trap cleanup EXIT

rows() { local n; n=$( { wc -l <"$work/run/metrics.csv"; } 2>/dev/null || echo 1); echo $((n > 0 ? n - 1 : 0)); }
wait_rows() {  # wait_rows N: until the run has N metrics rows (the driver must stay alive meanwhile)
  local deadline=$((SECONDS + limit_s))
  while [ "$(rows)" -lt "$1" ]; do
    kill -0 "$driver" 2>/dev/null || { cat "$work/driver.log"; echo "drill: the driver ended early" >&2; exit 1; }
    [ "$SECONDS" -lt "$deadline" ] || { echo "drill: no metrics row $1 after ${limit_s} s" >&2; exit 1; }
    sleep 0.2
  done
}

train=(smoke --set "iterations=$iterations" --set checkpoint_every=2 --set rollout.num_workers=3
  --set rollout.episodes_per_iteration=24 --set demos.episodes=2 --address "$address" --no-progress)

node head start 1 >"$work/head.log" 2>&1 || { cat "$work/head.log"; exit 1; }
node a join "$address" 1 >"$work/a.log" 2>&1 || { cat "$work/a.log"; exit 1; }
node b join "$address" 1 >"$work/b.log" 2>&1 || { cat "$work/b.log"; exit 1; }
echo "drill: 3 raylets of 1 CPU on $address; training 3 workers for $iterations iterations"

setsid dexsafe train "${train[@]}" --run-dir "$work/run" >"$work/driver.log" 2>&1 &
driver=$!
wait_rows 2
STOP_SIGNAL=KILL node a stop
echo "drill: node a killed after iteration $(rows)"
wait_rows 4
node c join "$address" 1 >"$work/c.log" 2>&1 || { cat "$work/c.log"; exit 1; }
echo "drill: node c joined after iteration $(rows)"
wait_rows 7
kill -KILL -- "-$driver"
wait "$driver" 2>/dev/null || true
driver=""
echo "drill: driver killed after iteration $(rows); resuming"
dexsafe train --resume "$work/run" --address "$address" --no-progress >>"$work/driver.log" 2>&1 \
  || { cat "$work/driver.log"; exit 1; }
echo "drill: the uninterrupted run, for comparison"
dexsafe train "${train[@]}" --run-dir "$work/straight" >"$work/straight.log" 2>&1 \
  || { cat "$work/straight.log"; exit 1; }

grep -E "episodes per node|lost" "$work/driver.log" || true
python - "$work/run" "$work/straight" <<'PY'
import sys
from service.training import runs

cut, straight = (runs.read_metrics(p) for p in sys.argv[1:])
print("iteration  nodes_alive  nodes_used  nodes_lost  busiest_node  worker_failures")
for r in cut:
    print(f"{r['iteration']:>9}  {r['cluster/nodes_alive']:>11}  {r['cluster/nodes_used']:>10}  "
          f"{r['cluster/nodes_lost']:>10}  {r['cluster/episodes_busiest_node']:>12}  {r['rollout/worker_failures']:>15}")
skip = ("time/", "rollout/steps_per_s", "cluster/", "rollout/worker_failures", "rollout/episodes_rerun")
same = [{k: v for k, v in r.items() if not k.startswith(skip)} for r in cut] == [
    {k: v for k, v in r.items() if not k.startswith(skip)} for r in straight
]
print(f"drill: {len(cut)} iterations; metrics equal to the uninterrupted run's: {'yes' if same else 'NO'}")
sys.exit(0 if same else 1)
PY
