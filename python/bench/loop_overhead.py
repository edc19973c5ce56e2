"""Benchmark: tetrad.LoopDenoiser's call overhead over the Rust call, and its ms per frame.

    python python/bench/loop_overhead.py [--repeats 10]

The fast loop mode (temporal=7, loop_rotate=True, loop_refresh=6, loop_sigma_refresh=20) on
the shipped 200-frame mag-15 loop stack (data/loop-vlt/frames_mag15_loop200.npy), one frame
per call, each repeat a new series from frame 0:

1. Python: `lm.denoise(frame, out=buf)` and `lm.denoise(frame)` (a new output array), each
   call timed by perf_counter around it.
2. Rust: `lm._rust_call_seconds(stack)`: the same series, each `LoopDenoiser::denoise_into`
   call timed inside Rust around exactly the call `denoise` makes (no Python, no copies).

Frame i of a series does the same work in both (the same refreshes, rotation and history),
so the overhead is taken per frame: the median over all frames and repeats of (Python call i −
Rust call i), beside the difference of the medians. ms per frame is the median Python call
and the mean over the series (what a loop pays on average). Repeats alternate Python and Rust
series so that both see the same machine. A benchmark prints numbers; nothing is asserted.
"""

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

import tetrad

STACK = Path(__file__).resolve().parents[2] / "data" / "loop-vlt" / "frames_mag15_loop200.npy"
FAST = dict(temporal=7, loop_rotate=True, loop_refresh=6, loop_sigma_refresh=20)


def series_py(lm, frames, out):
    lm.reset()
    t = []
    for f in frames:
        t0 = time.perf_counter()
        if out is None:
            lm.denoise(f)
        else:
            lm.denoise(f, out=out)
        t.append(time.perf_counter() - t0)
    return t


def series_rust(lm, frames):
    lm.reset()
    return lm._rust_call_seconds(frames)


def stats(xs):
    return (f"min {1e3 * min(xs):.4f}  median {1e3 * statistics.median(xs):.4f}  "
            f"max {1e3 * max(xs):.4f} ms")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10, help="series of 200 frames per kind")
    a = ap.parse_args()
    frames = np.load(STACK)
    lm = tetrad.LoopDenoiser(**FAST)
    buf = np.empty(frames.shape[1:], dtype=np.float32)
    for _ in range(2):  # warm-up: plans, buffers, page faults
        series_py(lm, frames, buf)
        series_rust(lm, frames)
    py_out, py_new, rs = [], [], []
    for _ in range(a.repeats):
        py_out.append(series_py(lm, frames, buf))
        rs.append(series_rust(lm, frames))
        py_new.append(series_py(lm, frames, None))
    flat = lambda xss: [x for xs in xss for x in xs]  # noqa: E731
    d_out = flat([[p - r for p, r in zip(ps, rr)] for ps, rr in zip(py_out, rs)])
    d_new = flat([[p - r for p, r in zip(ps, rr)] for ps, rr in zip(py_new, rs)])
    med = statistics.median
    n = len(frames)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.python_implementation()} "
          f"{platform.python_version()}, numpy {np.__version__}, tetrad {tetrad.__version__}; "
          f"load average {os.getloadavg()[0]:.2f}")
    print(f"fast loop mode, {n}-frame mag-15 series, {a.repeats} repeats of each kind "
          f"({a.repeats * n} calls each)")
    print(f"  Rust LoopDenoiser::denoise_into   {stats(flat(rs))}; "
          f"mean {1e3 * np.mean(flat(rs)):.4f} ms/frame")
    print(f"  LoopDenoiser.denoise(f, out=buf)  {stats(flat(py_out))}; "
          f"mean {1e3 * np.mean(flat(py_out)):.4f} ms/frame")
    print(f"  LoopDenoiser.denoise(f)           {stats(flat(py_new))}; "
          f"mean {1e3 * np.mean(flat(py_new)):.4f} ms/frame")
    print(f"  overhead, out=buf:  paired per frame {stats(d_out)}; "
          f"difference of medians {1e3 * (med(flat(py_out)) - med(flat(rs))):.4f} ms")
    print(f"  overhead, new array: paired per frame {stats(d_new)}; "
          f"difference of medians {1e3 * (med(flat(py_new)) - med(flat(rs))):.4f} ms")
    per_series = [sum(s) / n for s in py_out]
    print(f"  ms per frame over a series (out=buf): min {1e3 * min(per_series):.4f}  median "
          f"{1e3 * med(per_series):.4f}  max {1e3 * max(per_series):.4f} (of {a.repeats} series)")


if __name__ == "__main__":
    main()
