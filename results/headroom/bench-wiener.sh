#!/usr/bin/env bash
# 1-thread cost of the filter variants of the headroom work, 3 rounds interleaved, on the 200
# loop frames at magnitude 15 shipped in data/loop-vlt (48 x 48): the hard threshold (α 1), the
# Wiener stage after it, the fast loop mode (temporal 3, rotation, matches kept 6 frames, σ̂
# every 20), the Wiener stage in the loop mode (matches kept 6 frames, rotation), and the
# whole-frame KL basis (400 components; train it first, see README.md).
#   results/headroom/bench-wiener.sh > results/headroom/bench-wiener.csv
set -euo pipefail
cd "$(dirname "$0")/../.."
bin=./target/release/tetrad
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
printf 'alpha = 1.0\n' > "$tmp/hard.toml"
printf 'alpha = 1.0\nwiener = true\n' > "$tmp/wiener.toml"
printf 'temporal = 3\nloop_rotate = true\nloop_refresh = 6\nloop_sigma_refresh = 20\n' > "$tmp/fast-loop.toml"
printf 'alpha = 1.0\nwiener = true\nloop_rotate = true\nloop_refresh = 6\n' > "$tmp/wiener-loop.toml"
cp results/headroom/kl-lmmse.toml "$tmp/kl-lmmse.toml"
echo "round,variant,median_ms_per_frame"
for round in 1 2 3; do
  for v in hard wiener fast-loop wiener-loop kl-lmmse; do
    ms=$("$bin" bench denoise --input data/loop-vlt/frames_mag15_loop200.npy --threads 1 \
      --repeats 5 --config "$tmp/$v.toml" 2>/dev/null \
      | python3 -c 'import json,sys; print(json.load(sys.stdin)["median_ms_per_frame"])')
    echo "$round,$v,$ms"
  done
done
