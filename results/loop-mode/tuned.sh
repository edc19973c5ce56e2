#!/usr/bin/env bash
# The loop mode with the control work's tuned loop (issue 11's profile F: OMGI per-mode gains,
# controlled modes, normalisation and α tuned per magnitude on training seeds), paired on the
# evaluation seeds 1, 11, 21 at mag 15, 15.5 and 16, 1000 steps (200 discarded):
#   per-frame   the paper's filter with sim/presets/vlt-paper-tuned.toml (tuned for it)
#   t7rot-F     temporal = 7 + loop_rotate, refresh 6, σ̂ every 20, with the same profile
#   t7rot-own   the same filter with profiles tuned for it on training seeds:
#               tetrad tune --mags 15,15.5,16 --filter-config t7rot.toml --out tuned-t7rot.toml
#   t7-own      temporal = 7 on every translation (no rotation, the rest per frame), with
#               profiles tuned for it the same way (tuned-t7.toml)
# Run from the repository root after `cargo build --release`; writes OUT/NAME-mM-sS.json.
set -euo pipefail
OUT=${1:-target/loop-mode-tuned}
B=target/release/tetrad
mkdir -p "$OUT"
printf 'temporal = 7\nloop_rotate = true\nloop_refresh = 6\nloop_sigma_refresh = 20\n' > "$OUT/t7rot.toml"
printf 'temporal = 7\n' > "$OUT/t7.toml"
for v in t7rot t7; do
  [ -f "$OUT/tuned-$v.toml" ] || "$B" tune --mags 15,15.5,16 --filter-config "$OUT/$v.toml" --out "$OUT/tuned-$v.toml"
done
LOOP="--temporal 7 --loop-rotate --loop-mode 6 --loop-sigma-refresh 20"
for m in 15 15.5 16; do
  for s in 1 11 21; do
    for name in per-frame t7rot-F t7rot-own t7-own; do
      case $name in
        per-frame) args=(--tuned sim/presets/vlt-paper-tuned.toml) ;;
        t7rot-F) args=(--tuned sim/presets/vlt-paper-tuned.toml $LOOP) ;;
        t7rot-own) args=(--tuned "$OUT/tuned-t7rot.toml" $LOOP) ;;
        t7-own) args=(--tuned "$OUT/tuned-t7.toml" --temporal 7) ;;
      esac
      f="$OUT/$name-m$m-s$s.json"
      [ -f "$f" ] || "$B" simulate --mag "$m" --seed "$s" --iterations 1000 --discard 200 \
        --denoise paper --threads 1 "${args[@]}" --out "$f" 2>/dev/null &
      # two loops at once
      while [ "$(jobs -rp | wc -l)" -ge 2 ]; do sleep 0.5; done
    done
  done
done
wait
