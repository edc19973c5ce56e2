#!/usr/bin/env bash
# Speed of two builds of the tetrad binary, interleaved round by round on the same machine:
#   results/house/bench.sh BEFORE_BINARY AFTER_BINARY [ROUNDS] > timings.csv
# Per round and binary: `bench denoise` at 1 thread on the shipped 200-frame loop stack, the
# per-frame filter and the fast loop mode (median ms per frame), and `simulate` at mag 15
# (600 steps, 2 threads), noisy and with the paper's filter (median ms per loop step).
# Prints one CSV row per measurement: round,binary,what,ms.
set -euo pipefail
before="$1"; after="$2"; rounds="${3:-3}"
cd "$(dirname "$0")/../.."
stack=data/loop-vlt/frames_mag15_loop200.npy
fast=(--temporal 7 --loop-rotate --loop-mode 6 --loop-sigma-refresh 20)
tmp="$(mktemp -d)"; trap 'rm -rf "$tmp"' EXIT
json() { python3 -c "import json,sys; print(json.load(open(sys.argv[1]))[sys.argv[2]])" "$@"; }
median() { python3 -c "import json,sys; print(json.load(sys.stdin)['median_ms_per_frame'])"; }
echo "round,binary,what,ms"
for r in $(seq 1 "$rounds"); do
  for which in before after; do
    bin="$before"; [ "$which" = after ] && bin="$after"
    echo "$r,$which,denoise per-frame (1 thread),$("$bin" bench denoise --input "$stack" --threads 1 | median)"
    echo "$r,$which,denoise fast loop mode (1 thread),$("$bin" bench denoise --input "$stack" --threads 1 "${fast[@]}" | median)"
    for p in none paper; do
      "$bin" simulate --mag 15 --iterations 600 --discard 100 --seed 3 --threads 2 --denoise "$p" \
        --out "$tmp/s.json" 2>/dev/null
      echo "$r,$which,simulate $p (ms per step),$(json "$tmp/s.json" ms_per_iteration_median)"
    done
  done
done
