#!/usr/bin/env bash
# An installed wheel, run as a new user would, from outside the checkout: the presets must ship with the package
# (issue 16: a non-editable install found none). $1: a virtual environment with only the built wheel installed
# (.ci/run makes it). Run by .ci/run inside its network namespace, so the embedded Ray listens on loopback only.
set -euo pipefail
venv=$(cd "$1" && pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cd "$work"  # no configs/ or sources nearby: everything must come from the installed package
export DEXSAFE_CACHE="$work/cache" RAY_USAGE_STATS_ENABLED=0

"$venv/bin/dexsafe" config --list >"$work/list.txt"
grep -q '^quickstart ' "$work/list.txt" && grep -q '^smoke ' "$work/list.txt" \
  || { echo "wheel smoke: dexsafe config --list misses presets:"; cat "$work/list.txt"; exit 1; }
"$venv/bin/dexsafe" config cpo_shield >/dev/null  # a preset that extends another
"$venv/bin/dexsafe" train smoke --set iterations=1 --set demos.episodes=2 --run-dir "$work/run" --no-progress \
  >"$work/train.log" 2>&1 || { cat "$work/train.log"; exit 1; }
test -f "$work/run/policy.safetensors" && test -f "$work/run/metrics.csv"
echo "wheel smoke: the installed wheel lists $(wc -l <"$work/list.txt") presets and trains smoke from $work"
