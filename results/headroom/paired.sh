#!/usr/bin/env bash
# Paired loops at one magnitude on the evaluation seeds 1, 11, 21 (same atmosphere and noise
# per seed): B (the shipped tuned noisy profile), F (the shipped tuned hard filter), S (the soft
# shrinkage under its own tuned profile) and G (the garrote under its own).
#   results/headroom/paired.sh [MAG] [STEPS]     (defaults 15.5, 1000; OUT=DIR for the JSON)
set -euo pipefail
cd "$(dirname "$0")/../.."
out="${OUT:-/tmp/eval21}"
mkdir -p "$out"
bin=./target/release/tetrad
mag=${1:-15.5}; steps=${2:-1000}
run() { # name, then simulate's options
  local name=$1; shift
  "$bin" simulate --mag "$mag" --seed "$s" --iterations "$steps" --discard 200 "$@" \
    --out "$out/${name}_${mag}_${s}.json" 2>/dev/null
}
for s in 1 11 21; do
  run B --tuned sim/presets/vlt-paper-tuned.toml --denoise none
  run F --tuned sim/presets/vlt-paper-tuned.toml --denoise paper
  run S --tuned results/headroom/tuned-soft-15.5.toml --filter-config results/headroom/soft.toml --denoise paper
  run G --tuned results/headroom/tuned-garrote-15.5.toml --filter-config results/headroom/garrote.toml --denoise paper
  python3 - "$out" "$mag" "$s" <<'PY'
import json, sys
out, mag, s = sys.argv[1:]
r = {k: json.load(open(f"{out}/{k}_{mag}_{s}.json"))["sr_marechal_2200nm"] for k in "BFSG"}
d = " ".join(f"{k}-B {100 * (r[k] - r['B']):+.1f}" for k in "FSG")
print(f"mag {mag} seed {s}:", " ".join(f"{k} {100 * v:.1f}" for k, v in r.items()), d)
PY
done
