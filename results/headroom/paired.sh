#!/usr/bin/env bash
# Paired loops at one magnitude on the evaluation seeds 1, 11, 21 (same atmosphere and noise
# per seed): B (the shipped tuned noisy profile), F (the shipped tuned denoised profile: the hard
# filter before the retune, the Wiener stage since), S (the soft
# shrinkage under its own tuned profile), G (the garrote under its own) and W (the hard filter
# with BM3D's Wiener stage under its own).
#   results/headroom/paired.sh [MAG] [STEPS]     (defaults 15.5, 1000; OUT=DIR for the JSON)
# SOFT_TUNED=FILE and GARROTE_TUNED=FILE choose the tuned profiles of S and G (GARROTE_TUNED=
# empty: no G), e.g. SOFT_TUNED=results/headroom/tuned-soft-15-16.toml GARROTE_TUNED= for 15, 16;
# WIENER_TUNED=FILE that of W (empty: no W). K, the whole-frame KL basis (kl-lmmse.toml, train
# the basis first, see README.md) under its own tuned profile, runs only when asked (ONLY=K).
# L, the Wiener stage in the loop mode (wiener-loop.toml) under its own profile, likewise
# (ONLY=L). ONLY=W (say) runs B and W only; SEEDS="31 41" other evaluation seeds.
set -euo pipefail
cd "$(dirname "$0")/../.."
out="${OUT:-/tmp/eval21}"
mkdir -p "$out"
bin=./target/release/tetrad
mag=${1:-15.5}; steps=${2:-1000}
soft_tuned="${SOFT_TUNED:-results/headroom/tuned-soft-15.5.toml}"
garrote_tuned="${GARROTE_TUNED-results/headroom/tuned-garrote-15.5.toml}"
wiener_tuned="${WIENER_TUNED-results/headroom/tuned-wiener-15.5.toml}"
kinds=BFS
[ -n "$garrote_tuned" ] && kinds="${kinds}G"
[ -n "$wiener_tuned" ] && kinds="${kinds}W"
[ -n "${ONLY:-}" ] && kinds="B${ONLY}"
has() { [[ "$kinds" == *"$1"* ]]; }
# runs past 2160 steps carry the 20 m/s layer past the end of its 51.2 m screen: the loop
# refuses them unless told the repetition is accepted (the numbers do not change; the reports'
# 3000-step loops were made so)
repeat=()
if [ "$steps" -gt 2160 ]; then repeat=(--config results/headroom/allow-repeat.toml); fi
run() { # name, then simulate's options
  local name=$1; shift
  "$bin" simulate --mag "$mag" --seed "$s" --iterations "$steps" --discard 200 "${repeat[@]}" "$@" \
    --out "$out/${name}_${mag}_${s}.json" 2>/dev/null
}
for s in ${SEEDS:-1 11 21}; do
  run B --tuned sim/presets/vlt-paper-tuned.toml --denoise none
  if has F; then run F --tuned sim/presets/vlt-paper-tuned.toml --denoise paper; fi
  if has S; then
    run S --tuned "$soft_tuned" --filter-config results/headroom/soft.toml --denoise paper
  fi
  if has G; then
    run G --tuned "$garrote_tuned" --filter-config results/headroom/garrote.toml --denoise paper
  fi
  if has W; then
    run W --tuned "$wiener_tuned" --filter-config results/headroom/wiener.toml --denoise paper
  fi
  if [[ "${ONLY:-}" == *L* ]]; then # the Wiener stage in the loop mode, its own profile
    run L --tuned results/headroom/tuned-wiener-loop-15.5.toml \
      --filter-config results/headroom/wiener-loop.toml --denoise paper
  fi
  if [[ "${ONLY:-}" == *K* ]]; then
    run K --tuned results/headroom/tuned-kl-15.5.toml --filter-config results/headroom/kl-lmmse.toml \
      --denoise paper
  fi
  python3 - "$out" "$mag" "$s" "$kinds" <<'PY'
import json, sys
out, mag, s, kinds = sys.argv[1:]
r = {k: json.load(open(f"{out}/{k}_{mag}_{s}.json"))["sr_marechal_2200nm"] for k in kinds}
d = " ".join(f"{k}-B {100 * (r[k] - r['B']):+.1f}" for k in kinds[1:])
print(f"mag {mag} seed {s}:", " ".join(f"{k} {100 * v:.1f}" for k, v in r.items()), d)
PY
done
