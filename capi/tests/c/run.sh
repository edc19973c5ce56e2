#!/usr/bin/env bash
# C test of the tetrad C API, from a clean clone with a Rust toolchain and a C compiler:
#   1. builds libtetrad.a (cargo build --release -p tetrad-capi),
#   2. writes the expected output of the first frames of the shipped OOPAO stack with the Rust
#      library (capi/examples/expected.rs, Denoiser::denoise: the parallel path of the CLI),
#   3. compiles capi/tests/c/test_denoise.c against the static library and runs it: the
#      frames and their sigma bit for bit through the C API, plus error cases,
#   4. compiles and runs the C programs of the documentation (the first ```c block of
#      README.md and of docs/library.md, each a complete program) against the same library,
#   5. compiles capi/tests/c/golden.c and runs it: the digests (FNV-1a of the raw bytes) of the
#      C API's outputs on shipped frames (default config on 1, 2 and pool threads, α 2.5, the
#      map, gat and fit noise models, estimators, bases, the loop mode with and without the
#      fast options, tetrad_reset, the strided and double variants) against
#      capi/tests/c/golden.txt, recorded at commit a5ed3f8 (before the refactor).
# Exits non-zero on any failure. Options by environment: CC (default cc, else gcc),
# TETRAD_C_FRAMES (frames to check, default 5), CARGO_TARGET_DIR.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../../.." && pwd)"
cd "$root"
frames="${TETRAD_C_FRAMES:-5}"
input="data/oopao-vlt/frames_mag14_noisy_i8.npy"
target="${CARGO_TARGET_DIR:-$root/target}"
cc="${CC:-}"
if [ -z "$cc" ]; then
    if command -v cc >/dev/null 2>&1; then cc=cc; else cc=gcc; fi
fi

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

cargo build --release -p tetrad-capi
cargo run --release -q -p tetrad-capi --example expected -- \
    "$input" "$frames" "$work/expected.npy" "$work/sigmas.npy"
"$cc" -std=c11 -O2 -Wall -Wextra -Werror -I capi/include capi/tests/c/test_denoise.c \
    "$target/release/libtetrad.a" -lm -lpthread -ldl -o "$work/test_denoise"
"$work/test_denoise" "$input" "$work/expected.npy" "$work/sigmas.npy" "$frames"
for doc in README.md docs/library.md; do
    name="$(basename "$doc" .md)"
    src="$work/doc_$name.c"
    awk '/^```c[[:space:]]*$/ && !done { on = 1; next } on && /^```/ { on = 0; done = 1 } on' \
        "$doc" > "$src"
    if [ ! -s "$src" ]; then
        echo "capi/tests/c/run.sh: no \`\`\`c block in $doc" >&2
        exit 1
    fi
    "$cc" -std=c11 -O2 -Wall -Wextra -Werror -I capi/include "$src" \
        "$target/release/libtetrad.a" -lm -lpthread -ldl -o "$work/doc_$name"
    echo "$doc: the C example"
    "$work/doc_$name"
done
"$cc" -std=c11 -O2 -Wall -Wextra -Werror -I capi/include capi/tests/c/golden.c \
    "$target/release/libtetrad.a" -lm -lpthread -ldl -o "$work/golden"
"$work/golden" "$input" data/loop-vlt/frames_mag15_loop200.npy capi/tests/c/golden.txt \
    > "$work/golden.out"
tail -n 1 "$work/golden.out"
