#!/usr/bin/env bash
# Start (or stop) a one-node Ray cluster on this machine, token authentication on, usage statistics off, for
# `dexsafe train --address 127.0.0.1:6379` or `RAY_ADDRESS=127.0.0.1:6379 dexsafe train ...`.
#
#   deploy/local_cluster.sh start [NUM_CPUS]    # ray get-auth-token --generate, then ray start --head
#   deploy/local_cluster.sh stop
#
# Ray 2.61 requires a token for every cluster; drivers on this machine read it from ~/.ray/auth_token.
# Run it inside a network namespace (as .ci/run does) to keep the cluster on loopback only.
set -euo pipefail
export RAY_USAGE_STATS_ENABLED=0
RAY=${RAY:-ray}
case "${1:-start}" in
  start)
    "$RAY" get-auth-token --generate >/dev/null
    # The dashboard (loopback only) serves `ray job submit --address http://127.0.0.1:8265`.
    "$RAY" start --head --port=6379 --num-cpus="${2:-$(nproc)}" --dashboard-host=127.0.0.1 --disable-usage-stats
    ;;
  stop)
    "$RAY" stop --force
    ;;
  *)
    echo "usage: $0 start [NUM_CPUS] | stop" >&2
    exit 2
    ;;
esac
