#!/usr/bin/env bash
# Start (or stop) a one-node Ray cluster on this machine, token authentication on, usage statistics off, for
# `dexsafe train --address 127.0.0.1:6379` or `RAY_ADDRESS=127.0.0.1:6379 dexsafe train ...`.
#
#   deploy/local_cluster.sh start [NUM_CPUS]    # ray get-auth-token --generate, then ray start --head
#   deploy/local_cluster.sh stop                # stops that cluster, and nothing else
#   deploy/local_cluster.sh status
#   deploy/local_cluster.sh join HOST:PORT [NUM_CPUS]   # another raylet of that cluster (drills, see
#                                                       # deploy/drill_multinode.sh); its own DEXSAFE_CLUSTER_STATE
#
# PORT (default 6379) is the GCS port; the dashboard is on DASHBOARD_PORT (default 8265). Ray 2.61 requires a token
# for every cluster; drivers on this machine read it from ~/.ray/auth_token. Run it inside a network namespace (as
# .ci/run does) to keep the cluster on loopback only.
#
# `ray stop` kills every Ray process of the machine (other users' clusters and drivers too), so this script never
# calls it. `start` runs `ray start` as the leader of a new session (setsid): every process of the cluster, the
# workers raylet forks later included, belongs to that session, and nothing else does. The session id, the start
# time of its leader (so that a recycled id is never mistaken for it) and the session directory go to a state
# file; `stop` signals exactly the processes of that session, TERM then KILL, each wait bounded.
set -euo pipefail
export RAY_USAGE_STATS_ENABLED=0
RAY=${RAY:-ray}
PORT=${PORT:-6379}
DASHBOARD_PORT=${DASHBOARD_PORT:-8265}
STATE=${DEXSAFE_CLUSTER_STATE:-${TMPDIR:-/tmp}/dexsafe-local-cluster-$(id -u)-$PORT.state}
STOP_WAIT_S=${STOP_WAIT_S:-15}
STOP_SIGNAL=${STOP_SIGNAL:-TERM}  # KILL: a node that dies, for drills

die() {
  echo "local_cluster: $*" >&2
  exit 1
}

# PIDs of the processes in session $1 whose start time (clock ticks after boot) is not before $2.
session_pids() {
  local sid=$1 since=$2 stat rest fields
  for stat in /proc/[0-9]*/stat; do
    # builtins only: a fork per process costs seconds on a loaded machine
    { read -r rest <"$stat"; } 2>/dev/null || continue
    # after "pid (comm)": state ppid pgrp session ... field 22 of the whole line is starttime (field 20 of rest)
    read -r -a fields <<<"${rest##*) }"
    if [ "${fields[3]}" = "$sid" ] && [ "${fields[19]}" -ge "$since" ]; then
      echo "${stat//[^0-9]/}"
    fi
  done
}

read_state() {
  [ -f "$STATE" ] || die "no cluster started by this script on port $PORT (no state file $STATE): nothing to stop"
  # shellcheck disable=SC1090
  . "$STATE"
  [ -n "${SID:-}" ] && [ -n "${SINCE:-}" ] || die "state file $STATE is not one this script wrote"
}

case "${1:-start}" in
  start | join)
    if [ "${1:-start}" = join ]; then
      [ -n "${2:-}" ] || die "join needs the head's address, HOST:PORT"
      ray_start=(start --address="$2" --num-cpus="${3:-$(nproc)}" --disable-usage-stats)
    else
      # The dashboard (loopback only) serves `ray job submit --address http://127.0.0.1:8265`.
      ray_start=(start --head --port="$PORT" --num-cpus="${2:-$(nproc)}" --dashboard-host=127.0.0.1
        --dashboard-port="$DASHBOARD_PORT" --disable-usage-stats)
    fi
    if [ -f "$STATE" ]; then
      read_state
      if [ -n "$(session_pids "$SID" "$SINCE")" ]; then
        die "a cluster started by this script is still running (session $SID, $STATE): stop it first"
      fi
      rm -f "$STATE"
    fi
    "$RAY" get-auth-token --generate >/dev/null
    mkdir -p "$(dirname "$STATE")"
    # `ray start` points a bare ray.init() of this machine at the new cluster (in this file): put back the address
    # another cluster had written, so that its users' drivers keep finding theirs (dexsafe always names its address).
    address_file=/tmp/ray/ray_current_cluster
    previous_address=$( { cat "$address_file"; } 2>/dev/null || true)
    # setsid makes the inner shell a session leader (forking first if it already leads a group); it writes its
    # own id and start time before it becomes `ray start`.
    # shellcheck disable=SC2016  # expanded by the inner shell
    setsid bash -c '
      read -r -a f <<<"$(sed "s/.*) //" /proc/$$/stat)"
      printf "SID=%s\nSINCE=%s\n" "$$" "${f[19]}" >"$1.tmp"
      shift
      exec "$@"' _ "$STATE" "$RAY" "${ray_start[@]}" </dev/null || { status=$?; rm -f "$STATE.tmp"; exit "$status"; }
    if [ -n "$previous_address" ]; then printf '%s' "$previous_address" >"$address_file"; fi
    # shellcheck disable=SC1090
    . "$STATE.tmp"
    session_dir=""
    for pid in $(session_pids "$SID" "$SINCE"); do
      { mapfile -d '' args <"/proc/$pid/cmdline"; } 2>/dev/null || continue
      for arg in "${args[@]}"; do
        if [ "${arg#--session-dir=}" != "$arg" ]; then session_dir=${arg#--session-dir=}; fi
      done
      [ -z "$session_dir" ] || break
    done
    printf "SID=%s\nSINCE=%s\nPORT=%s\nSESSION_DIR=%s\n" "$SID" "$SINCE" "$PORT" "$session_dir" >"$STATE"
    rm -f "$STATE.tmp"
    echo "local_cluster: started session $SID ($(session_pids "$SID" "$SINCE" | wc -l) processes, $session_dir); state in $STATE"
    ;;
  stop)
    read_state
    pids=$(session_pids "$SID" "$SINCE")
    if [ -z "$pids" ]; then
      rm -f "$STATE"
      echo "local_cluster: the cluster of session $SID had already stopped"
      exit 0
    fi
    # shellcheck disable=SC2086
    kill "-$STOP_SIGNAL" $pids 2>/dev/null || true
    for signal in TERM KILL; do
      deadline=$((SECONDS + STOP_WAIT_S))
      while [ -n "$(session_pids "$SID" "$SINCE")" ] && [ "$SECONDS" -lt "$deadline" ]; do
        sleep 0.2
      done
      pids=$(session_pids "$SID" "$SINCE")
      [ -z "$pids" ] && break
      if [ "$signal" = TERM ]; then
        echo "local_cluster: $(echo "$pids" | wc -l) processes outlived SIGTERM by ${STOP_WAIT_S} s: SIGKILL" >&2
        # shellcheck disable=SC2086
        kill -KILL $pids 2>/dev/null || true
      fi
    done
    [ -z "$pids" ] || die "processes ${pids//$'\n'/ } of session $SID still run after SIGKILL"
    rm -f "$STATE"
    echo "local_cluster: stopped the cluster of session $SID"
    ;;
  status)
    read_state
    pids=$(session_pids "$SID" "$SINCE")
    [ -n "$pids" ] || die "the cluster of session $SID is not running (stale state file $STATE)"
    echo "local_cluster: session $SID, $(echo "$pids" | wc -l) processes, port $PORT, ${SESSION_DIR:-}"
    ;;
  *)
    echo "usage: $0 start [NUM_CPUS] | stop | status | join HOST:PORT [NUM_CPUS]" >&2
    exit 2
    ;;
esac
