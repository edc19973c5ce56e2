#!/usr/bin/env bash
# Reproduces results/predictive: the predictive profiles (frozen flow: the shipped
# sim/presets/vlt-paper-predictive.toml; boiling 0.99 and 0.999 per ms: this folder's files),
# all from the training seeds 1000 and 1010-1030, and the control experiment with K and L at each
# level on the evaluation seeds 1, 11, 21. From the repository root, after
# `cargo build --release`: bash results/predictive/run.sh   (about 110 min on 2 cores)
# SKIP_TUNE=1 reuses the committed profiles.
set -euo pipefail
T=${TETRAD:-target/release/tetrad}
OUT=${OUT:-results/predictive}
FROZEN_MAGS=14,15,15.5,16,16.5,17
# the magnitudes around each level's SR-30 % point (boiling 0.99 crosses it near 15)
boil_mags() { if [ "$1" = 0.99 ]; then echo 14,15,15.5,16,16.5; else echo 15,15.5,16; fi; }
# every level is validated on 3 seeds (1010, 1020, 1030): on one, the candidates' SRs were
# closer than the seed's scatter, and chosen controllers lost on the evaluation seeds
validation_seeds() { echo 3; }
tune_mags() { if [ "$1" = 0.99 ]; then echo 14,15,15.5,16,16.5; else echo 15,15.5,16,16.5; fi; }
if [ "${SKIP_TUNE:-0}" != 1 ]; then
  "$T" tune --predictive-from sim/presets/vlt-paper-tuned.toml --validation-seeds 3 \
    --out sim/presets/vlt-paper-predictive.toml
  for a in 0.99 0.999; do
    "$T" tune --predictive-from sim/presets/vlt-paper-tuned.toml --mags "$(tune_mags $a)" \
      --config "$OUT/boiling-$a.toml" --validation-seeds "$(validation_seeds $a)" \
      --out "$OUT/predictive-boiling-$a.toml"
  done
  # the online (RLS) predictor against the batch one where the predictor won (boiling 0.99)
  "$T" tune --predictive-from sim/presets/vlt-paper-tuned.toml --mags 15.5,16 \
    --config "$OUT/boiling-0.99.toml" --predictive predictor-32,predictor-32-online \
    --validation-seeds 3 --out "$OUT/online-boiling-0.99.toml"
fi
"$T" experiment control --mags "$FROZEN_MAGS" --predictive sim/presets/vlt-paper-predictive.toml \
  --out "$OUT/frozen"
for a in 0.99 0.999; do
  "$T" experiment control --mags "$(boil_mags $a)" --config "$OUT/boiling-$a.toml" \
    --predictive "$OUT/predictive-boiling-$a.toml" --out "$OUT/boiling-$a"
done
