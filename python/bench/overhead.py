"""Benchmark: the Python module's call overhead over the Rust call, and frames per second.

    python python/bench/overhead.py [--repeats 2000]

1. Overhead (48x48 OOPAO frame, mag 14, default filter, 1 thread): calls of
   `Denoiser.denoise(frame)` timed in Python (perf_counter around the call) are interleaved with
   calls of the same filter timed inside Rust (`Denoiser._rust_call_seconds`, the Rust
   `Denoiser::denoise` in the same 1-thread pool, no Python in the loop). Prints the medians and
   the median of the paired differences (the overhead: argument checks, the copy of the frame,
   releasing and re-taking the GIL, the output array).
2. Throughput: `Denoiser.denoise(stack)` on the 200-frame mag-14 stack at 1 and 2 threads
   (median of 5 runs), in frames per second.
A benchmark prints numbers; nothing here is asserted.
"""

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

import tetrad

DATA = Path(__file__).resolve().parents[2] / "data" / "oopao-vlt"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--repeats", type=int, default=2000)
    ap.add_argument("--runs", type=int, default=5)
    a = ap.parse_args()
    stack = np.load(DATA / "frames_mag14_noisy_i8.npy").astype(np.float32)
    frame = np.ascontiguousarray(stack[0])
    d = tetrad.Denoiser(threads=1)
    for _ in range(50):  # warm-up: plans, buffers, the pool's thread
        d.denoise(frame)
        d._rust_call_seconds(frame, 1)
    py, rs, diff = [], [], []
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        d.denoise(frame)
        t = time.perf_counter() - t0
        r = d._rust_call_seconds(frame, 1)[0]
        py.append(t)
        rs.append(r)
        diff.append(t - r)
    med = statistics.median
    print(f"48x48, 1 thread, {a.repeats} interleaved calls each")
    print(f"  Denoiser.denoise (Python)  median {1e3 * med(py):.4f} ms")
    print(f"  Denoiser::denoise (Rust)   median {1e3 * med(rs):.4f} ms")
    print(f"  overhead: median of paired differences {1e3 * med(diff):.4f} ms "
          f"(difference of medians {1e3 * (med(py) - med(rs)):.4f} ms)")
    for threads in (1, 2):
        d = tetrad.Denoiser(threads=threads)
        d.denoise(stack[:10])
        runs = []
        for _ in range(a.runs):
            t0 = time.perf_counter()
            d.denoise(stack)
            runs.append(time.perf_counter() - t0)
        m = med(runs)
        print(f"  200-frame stack, {threads} thread(s): {len(stack) / m:.0f} frames/s "
              f"({1e3 * m / len(stack):.3f} ms per frame, median of {a.runs})")


if __name__ == "__main__":
    main()
