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
#      capi/tests/c/golden.txt, recorded at commit a5ed3f8 (before the refactor),
#   6. compiles the example program of README.md, examples/c/app.c, with the README's two
#      commands (static and shared library; `target/release` becomes "$target/release" and the
#      program goes to the work folder) and runs both on the shipped frames: the 20 OOPAO
#      frames of data/oopao-vlt/sample_mag14_noisy.npy bit for bit the Rust library's output
#      (capi/examples/expected.rs), and with examples/filters/loop-fast.toml the shipped loop
#      stack bit for bit `tetrad denoise --config` (when target/release/tetrad is built, as by
#      CI's `cargo test --release --workspace`; SKIPPED otherwise).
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

# 6. examples/c/app.c, compiled as capi/README.md says
mapfile -t app_cmds < <(grep -E '^cc .*examples/c/app\.c' capi/README.md | sed -e 's/[[:space:]]*#.*$//')
if [ "${#app_cmds[@]}" -ne 2 ]; then
    echo "capi/tests/c/run.sh: expected 2 commands compiling examples/c/app.c in capi/README.md, found ${#app_cmds[@]}" >&2
    exit 1
fi
sample="data/oopao-vlt/sample_mag14_noisy.npy"
cargo run --release -q -p tetrad-capi --example expected -- \
    "$sample" 20 "$work/app_expected.npy" "$work/app_sigmas.npy" > /dev/null
loop_stack="data/loop-vlt/frames_mag15_loop200.npy"
if [ -x "$target/release/tetrad" ]; then
    "$target/release/tetrad" denoise "$loop_stack" "$work/app_loop_cli.npy" \
        --config examples/filters/loop-fast.toml 2> /dev/null
else
    echo "SKIPPED: examples/c/app.c against tetrad denoise (no $target/release/tetrad)"
fi
loop_bytes=$((200 * 48 * 48 * 4))
i=0
for cmd in "${app_cmds[@]}"; do
    i=$((i + 1))
    cmd="$(printf '%s' "$cmd" | sed -e 's#"$PWD/target/release"#@T@#g' -e 's#target/release#@T@#g' \
        -e "s#@T@#$target/release#g" -e "s#^cc #$cc #" -e "s#-o app\$#-o $work/app$i#")"
    eval "$cmd"
    line="$("$work/app$i" "$sample" "$work/app$i.npy")"
    echo "examples/c/app.c ($i): $line"
    case "$line" in
        "20 frames of 48x48 denoised"*) ;;
        *) echo "examples/c/app.c ($i): unexpected output" >&2; exit 1 ;;
    esac
    if ! cmp -s "$work/app$i.npy" "$work/app_expected.npy"; then
        echo "examples/c/app.c ($i): $sample not the Rust library's output bit for bit" >&2
        exit 1
    fi
    if [ -f "$work/app_loop_cli.npy" ]; then
        "$work/app$i" "$loop_stack" "$work/app_loop$i.npy" examples/filters/loop-fast.toml > /dev/null
        if ! cmp -s <(tail -c "$loop_bytes" "$work/app_loop$i.npy") \
            <(tail -c "$loop_bytes" "$work/app_loop_cli.npy"); then
            echo "examples/c/app.c ($i): the loop stack is not tetrad denoise --config's output bit for bit" >&2
            exit 1
        fi
        echo "examples/c/app.c ($i): $loop_stack with examples/filters/loop-fast.toml = tetrad denoise --config, bit for bit"
    fi
    # bad usage and a missing input are exit statuses 2 and 1
    set +e
    "$work/app$i" > /dev/null 2>&1; usage=$?
    "$work/app$i" "$work/missing.npy" "$work/x.npy" > /dev/null 2>&1; missing=$?
    set -e
    if [ "$usage" -ne 2 ] || [ "$missing" -ne 1 ] || [ -e "$work/x.npy" ]; then
        echo "examples/c/app.c ($i): exit statuses $usage (usage), $missing (missing input)" >&2
        exit 1
    fi
done
echo "examples/c/app.c: built with both README commands, bit for bit"
