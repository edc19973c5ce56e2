#!/usr/bin/env bash
# ms per frame of every processor of `tetrad experiment loop-mode`, from `tetrad bench denoise`
# on the shipped 200 consecutive loop frames at 1 and 2 threads: 3 rounds, in each of which
# every variant and thread count runs once in turn (10 passes each); prints, per variant and
# thread count, the medians of the 3 rounds (min / median / max). Run from the repository root
# after `cargo build --release`.
set -euo pipefail
B=target/release/tetrad
S=data/loop-vlt/frames_mag15_loop200.npy
declare -A V=(
  [per-frame]=""
  [reuse-5]="--loop-mode 5"
  [reuse-20]="--loop-mode 20"
  [rotate-6]="--loop-rotate --loop-mode 6 --loop-sigma-refresh 20"
  [temporal-1]="--temporal 1"
  [temporal-3]="--temporal 3"
  [temporal-7]="--temporal 7"
  [temporal-3-rotate-6]="--temporal 3 --loop-rotate --loop-mode 6 --loop-sigma-refresh 20"
  [temporal-7-rotate-6]="--temporal 7 --loop-rotate --loop-mode 6 --loop-sigma-refresh 20"
)
ORDER="per-frame reuse-5 reuse-20 rotate-6 temporal-1 temporal-3 temporal-7 temporal-3-rotate-6 temporal-7-rotate-6"
declare -A R
for round in 1 2 3; do
  for v in $ORDER; do
    for t in 1 2; do
      # shellcheck disable=SC2086
      m=$("$B" bench denoise --input "$S" --threads "$t" --repeats 10 ${V[$v]} 2>/dev/null \
        | grep '"median_ms_per_frame"' | sed 's/.*: *//; s/,//')
      R[$v,$t]="${R[$v,$t]:-} $m"
    done
  done
done
echo "| processor | ms/frame, 1 thread | ms/frame, 2 threads |"
echo "|---|---|---|"
for v in $ORDER; do
  row="| \`$v\`"
  for t in 1 2; do
    row="$row | $(echo ${R[$v,$t]} | tr ' ' '\n' | sort -g | awk '{a[NR]=$1} END {printf "%.3f / %.3f / %.3f", a[1], a[2], a[3]}')"
  done
  echo "$row |"
done
