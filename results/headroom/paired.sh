#!/usr/bin/env bash
# Paired evaluation at one magnitude: B (tuned noisy), F (tuned paper filter, hard), S (tuned soft)
set -euo pipefail
cd "$(dirname "$0")/../.."
mkdir -p "${OUT:-/tmp/eval21}"
bin=./target/release/tetrad
mag=${1:-15.5}; steps=${2:-1000}
for s in 1 11 21; do
  $bin simulate --mag $mag --seed $s --iterations $steps --discard 200 --tuned sim/presets/vlt-paper-tuned.toml --denoise none --out ${OUT:-/tmp/eval21}/B_${mag}_${s}.json 2>/dev/null
  $bin simulate --mag $mag --seed $s --iterations $steps --discard 200 --tuned sim/presets/vlt-paper-tuned.toml --denoise paper --out ${OUT:-/tmp/eval21}/F_${mag}_${s}.json 2>/dev/null
  $bin simulate --mag $mag --seed $s --iterations $steps --discard 200 --tuned results/headroom/tuned-soft-15.5.toml --filter-config results/headroom/soft.toml --denoise paper --out ${OUT:-/tmp/eval21}/S_${mag}_${s}.json 2>/dev/null
  python3 -c "
import json,sys
r={k: json.load(open(f'${OUT:-/tmp/eval21}/{k}_${mag}_${s}.json'))['sr_marechal_2200nm'] for k in 'BFS'}
print('mag $mag seed $s', ' '.join(f'{k} {100*v:.1f}' for k,v in r.items()), f'F-B {100*(r[\"F\"]-r[\"B\"]):+.1f} S-B {100*(r[\"S\"]-r[\"B\"]):+.1f}')
"
done
