#!/usr/bin/env bash
# Multi-host run on one machine: twin, controller, optimiser and viewer each in its own
# network namespace (its own "host", own interface and address), joined by veth links to a
# bridge in a fifth namespace (the factory switch). Runs the optimiser on a task and checks
# that records arrived. Needs root and iproute2; cleans up after itself.
#
#   deploy/netns/run.sh BIN_DIR [TASK] [RUNS]
#     BIN_DIR  directory with the octotwin-* binaries (e.g. $CARGO_TARGET_DIR/release)
set -euo pipefail
bin=${1:?usage: run.sh BIN_DIR [TASK] [RUNS]}
task=${2:-peg-in-hole}
runs=${3:-4}
tag=${OCTOTWIN_NETNS_TAG:-$$}
net=10.77.$((tag % 250)).0
hosts=(twin ctl opt view)
work=$(mktemp -d)
cleanup() {
  for pid in $(jobs -p); do kill "$pid" 2>/dev/null || true; done
  for h in "${hosts[@]}" sw; do ip netns del "octo$tag-$h" 2>/dev/null || true; done
  rm -rf "$work"
}
trap cleanup EXIT
# Leftovers of an earlier run that was killed before its clean-up.
for h in "${hosts[@]}" sw; do ip netns del "octo$tag-$h" 2>/dev/null || true; done
for h in "${hosts[@]}"; do ip link del "v$tag$h" 2>/dev/null || true; done

ip netns add "octo$tag-sw"
ip -n "octo$tag-sw" link add br0 type bridge
ip -n "octo$tag-sw" link set br0 up
i=1
for h in "${hosts[@]}"; do
  ns="octo$tag-$h"
  ip netns add "$ns"
  ip link add "v$tag$h" type veth peer name eth0 netns "$ns"
  ip link set "v$tag$h" netns "octo$tag-sw"
  ip -n "octo$tag-sw" link set "v$tag$h" master br0 up
  ip -n "$ns" addr add "${net%.0}.$i/24" dev eth0
  ip -n "$ns" link set eth0 up
  ip -n "$ns" link set lo up
  i=$((i + 1))
done
addr() { echo "${net%.0}.$1"; }
twin="tcp/$(addr 1):7451"
ctl="tcp/$(addr 2):7452"
cell="netns$tag"
export RUST_LOG=${RUST_LOG:-warn}
cd "$work"
ip netns exec "octo$tag-twin" "$bin/octotwin-twin" --cell "$cell" -l "$twin" &
ip netns exec "octo$tag-ctl" "$bin/octotwin-controller" --cell "$cell" -l "$ctl" -e "$twin" --runs-dir "$work/runs" &
ip netns exec "octo$tag-view" "$bin/octotwin-viewer" --cell "$cell" -l "tcp/$(addr 4):7454" -e "$twin" -e "$ctl" \
  --save "$work/netns.rrd" --exit-with controller &
ip netns exec "octo$tag-opt" "$bin/octotwin-optimizer" --cell "$cell" -l "tcp/$(addr 3):7453" -e "$twin" -e "$ctl" \
  --task "$task" --max-runs "$runs" --journal "$work/journal.jsonl" --out "$work/best.json"
records=$(ls "$work"/runs/*.json | wc -l)
iterations=$(($(wc -l < "$work/journal.jsonl") - 1))
echo "netns: $records run records on the controller host, $iterations optimiser iterations"
[ "$records" -ge "$runs" ] && [ "$iterations" -eq "$runs" ] && [ -s "$work/best.json" ]
echo "netns: OK"
