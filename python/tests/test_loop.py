"""Tests of tetrad.LoopDenoiser, the loop mode one frame per call.

The series of calls equals `tetrad denoise` with the same loop keys on the stack of those
frames, bit for bit (the binary: $TETRAD_BIN, or <repo>/target/release/tetrad; see
test_tetrad.py). Run with
    python -m pytest python/tests/test_loop.py
"""

import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import tetrad
from tetrad import _tetrad
from test_tetrad import bits, cli, run_cli

REPO = Path(__file__).resolve().parents[2]
LOOP_STACK = REPO / "data" / "loop-vlt" / "frames_mag15_loop200.npy"

# the fast loop mode (README, results/loop-mode)
FAST = dict(temporal=7, loop_rotate=True, loop_refresh=6, loop_sigma_refresh=20)
FAST_CLI = ["--temporal", "7", "--loop-rotate", "--loop-mode", "6", "--loop-sigma-refresh", "20"]
LOOP_KEYS = ["loop_refresh", "loop_sigma_refresh", "loop_rotate", "temporal",
             "temporal_positions"]


@pytest.fixture(scope="module")
def series():
    """The shipped 200 consecutive frames of a mag-15 closed loop (float32, e-)."""
    return np.load(LOOP_STACK)


@pytest.fixture(scope="module")
def fast_cli(series, tmp_path_factory):
    """`tetrad denoise` with the fast loop mode on the 200 frames, at --threads 1 and 2."""
    tmp = tmp_path_factory.mktemp("fast")
    return {t: run_cli(tmp, series, *FAST_CLI, "--threads", str(t)) for t in (1, 2)}


def frame_by_frame(lm, frames):
    return np.stack([lm.denoise(f) for f in frames])


@pytest.mark.parametrize("threads", [1, 2])
def test_fast_loop_frame_by_frame_equals_cli(series, fast_cli, threads):
    lm = tetrad.LoopDenoiser(**FAST, threads=threads)
    out = frame_by_frame(lm, series)
    assert lm.frames == len(series) == 200
    assert out.dtype == np.float32 and out.shape == series.shape
    for t in (1, 2):
        same = [np.array_equal(bits(out[i]), bits(fast_cli[t][i])) for i in range(len(series))]
        assert all(same), f"threads={threads} vs CLI --threads {t}: frames differ: " \
            f"{[i for i, s in enumerate(same) if not s]}"


def test_stack_calls_and_chunks_are_one_series(series, fast_cli):
    lm = tetrad.LoopDenoiser(**FAST)
    whole, sigma = lm.denoise(series, return_sigma=True)
    assert np.array_equal(bits(whole), bits(fast_cli[1]))
    assert sigma.shape == (200,) and sigma.dtype == np.float32
    lm.reset()
    parts = [lm.denoise(series[:7]), lm.denoise(series[7])[None], lm.denoise(series[8:])]
    assert np.array_equal(bits(np.concatenate(parts)), bits(fast_cli[1]))
    # σ̂ of a single frame is that frame's entry of the stack's σ̂
    lm.reset()
    s = [lm.denoise(f, return_sigma=True)[1] for f in series[:25]]
    assert np.array_equal(np.float32(s), sigma[:25])


def test_reset_starts_a_new_series(series, fast_cli, tmp_path):
    lm = tetrad.LoopDenoiser(**FAST)
    frame_by_frame(lm, series[:30])
    assert lm.frames == 30
    lm.reset()
    assert lm.frames == 0
    again = frame_by_frame(lm, series[:30])
    assert np.array_equal(bits(again), bits(fast_cli[1][:30]))
    # reset in the middle: the rest is the CLI's series started at that frame
    lm.reset()
    rest = frame_by_frame(lm, series[50:90])
    ref = run_cli(tmp_path, series[50:90], *FAST_CLI)
    assert np.array_equal(bits(rest), bits(ref))
    # the per-frame keys other than the loop ones, and another loop config, equal the CLI too
    lm = tetrad.LoopDenoiser(loop_refresh=5, alpha=2.0, noise="gat")
    out = frame_by_frame(lm, series[:20])
    ref = run_cli(tmp_path, series[:20], "--loop-mode", "5", "--alpha", "2", "--noise", "gat")
    assert np.array_equal(bits(out), bits(ref))


def test_without_loop_keys_every_frame_is_the_per_frame_filter(series):
    lm = tetrad.LoopDenoiser()
    assert lm.loop_config["refresh"] == 1 and not lm.loop_config["rotate"]
    per_frame = tetrad.Denoiser(threads=1).denoise(series[:6])
    assert np.array_equal(bits(frame_by_frame(lm, series[:6])), bits(per_frame))


def test_inputs_outputs_and_out_argument(series, fast_cli):
    lm = tetrad.LoopDenoiser(**FAST)
    buf = np.empty((48, 48), dtype=np.float32)
    outs = []
    for i in range(12):
        f = series[i]
        # any dtype and layout: float64, a Fortran-ordered copy, a strided view
        x = [f.astype(np.float64), np.asfortranarray(f), np.repeat(f, 2, axis=1)[:, ::2]][i % 3]
        r = lm.denoise(x, out=buf)
        assert r is buf
        outs.append(buf.copy())
    assert np.array_equal(bits(np.stack(outs)), bits(fast_cli[1][:12]))
    stack_buf = np.empty((3, 48, 48), dtype=np.float32)
    assert lm.denoise(series[12:15], out=stack_buf) is stack_buf
    assert np.array_equal(bits(stack_buf), bits(fast_cli[1][12:15]))
    with pytest.raises(ValueError, match=r"out has shape \[40, 40\]"):
        lm.denoise(series[15], out=np.empty((40, 40), dtype=np.float32))
    with pytest.raises(TypeError, match="out: expected a float32"):
        lm.denoise(series[15], out=np.empty((48, 48)))
    ro = np.empty((48, 48), dtype=np.float32)
    ro.flags.writeable = False
    with pytest.raises(ValueError, match="read-only"):
        lm.denoise(series[15], out=ro)
    assert lm.frames == 15  # refused calls leave the series as it was


def test_bad_frames_leave_the_series_as_it_was(series, fast_cli):
    lm = tetrad.LoopDenoiser(**FAST)
    frame_by_frame(lm, series[:5])
    nan = series[5].copy()
    nan[3, 4] = np.nan
    with pytest.raises(ValueError, match=r"pixel \(row 3, col 4\) is not finite"):
        lm.denoise(nan)
    stack = series[5:8].copy()
    stack[2, 1, 1] = np.inf
    with pytest.raises(ValueError, match=r"frame 2: pixel \(row 1, col 1\) is not finite"):
        lm.denoise(stack)
    with pytest.raises(ValueError, match="smaller than one 8x8 block"):
        lm.denoise(np.ones((4, 40), dtype=np.float32))
    with pytest.raises(ValueError, match="2-D frame"):
        lm.denoise(np.ones(48, dtype=np.float32))
    with pytest.raises(TypeError, match="not a real number type"):
        lm.denoise(np.ones((48, 48), dtype=np.complex64))
    assert lm.frames == 5
    out = frame_by_frame(lm, series[5:20])
    assert np.array_equal(bits(out), bits(fast_cli[1][5:20]))


@pytest.mark.parametrize("key", LOOP_KEYS)
def test_per_frame_denoiser_refuses_loop_keys(key, tmp_path):
    value = {"loop_rotate": True}.get(key, 2)
    with pytest.raises(ValueError, match=f"config key '{key}' is a loop-mode key.*LoopDenoiser"):
        tetrad.Denoiser(**{key: value})
    cfg = tmp_path / "loop.toml"
    cfg.write_text(f"{key} = {str(value).lower()}\n")
    with pytest.raises(ValueError, match=f"config file .*loop.toml: config key '{key}'.*LoopDenoiser"):
        tetrad.Denoiser.from_toml(cfg)
    # the same keys are the loop object's (temporal_positions needs temporal)
    kw = {key: value} if key != "temporal_positions" else {key: value, "temporal": 3}
    cfg.write_text("".join(f"{k} = {str(v).lower()}\n" for k, v in kw.items()))
    lm = tetrad.LoopDenoiser(**kw)
    assert tetrad.LoopDenoiser.from_toml(cfg).config_toml() == lm.config_toml()
    assert lm.frames == 0
    # loop_rotate = false is the default, not a loop key
    assert tetrad.Denoiser(loop_rotate=False).config_toml() == tetrad.Denoiser().config_toml()


# (LoopDenoiser keyword arguments, the equivalent `tetrad denoise` options, the key named)
REFUSED = [
    (dict(temporal=7, noise="map"), ["--temporal", "7", "--noise", "map"], "noise"),
    (dict(loop_refresh=3, noise="fit"), ["--loop-mode", "3", "--noise", "fit"], "noise"),
    (dict(loop_rotate=True, pupils="hadamard"), ["--loop-rotate", "--pupils", "hadamard"],
     "pupils"),
    (dict(loop_refresh=0), ["--loop-mode", "0"], "loop_refresh"),
    (dict(loop_refresh=2, loop_sigma_refresh=0), ["--loop-mode", "2", "--loop-sigma-refresh", "0"],
     "loop_sigma_refresh"),
    (dict(temporal=1, temporal_positions=9), ["--temporal", "1", "--temporal-positions", "9"],
     "temporal_positions"),
    (dict(temporal_positions=2), ["--temporal-positions", "2"], "temporal_positions"),
    (dict(temporal=16), ["--temporal", "16"], "temporal"),
    (dict(temporal=3, block=16), ["--temporal", "3", "--block", "16"], "temporal"),
]


@pytest.mark.parametrize("kw,args,key", REFUSED, ids=[c[2] + str(i) for i, c in enumerate(REFUSED)])
def test_refuses_what_the_cli_refuses(kw, args, key, series, tmp_path):
    np.save(tmp_path / "in.npy", series[:3])
    p = subprocess.run([cli(), "denoise", str(tmp_path / "in.npy"), str(tmp_path / "out.npy"),
                        *args], capture_output=True, text=True)
    assert p.returncode != 0, p.stderr
    with pytest.raises(ValueError, match=f"config key '{key}'") as e:
        tetrad.LoopDenoiser(**kw)
    # the CLI prints the library's message, the object raises it
    assert str(e.value) in p.stderr, (str(e.value), p.stderr)


def test_refuses_a_bad_pixel_map_as_the_cli(series, tmp_path):
    bad = np.zeros((48, 48), dtype=np.float32)
    bad[3, 3] = 1
    np.save(tmp_path / "bad.npy", bad)
    np.save(tmp_path / "in.npy", series[:3])
    p = subprocess.run([cli(), "denoise", str(tmp_path / "in.npy"), str(tmp_path / "out.npy"),
                        "--loop-mode", "4", "--bad-pixels", str(tmp_path / "bad.npy")],
                       capture_output=True, text=True)
    assert p.returncode != 0
    with pytest.raises(ValueError, match="config key 'bad_pixels'") as e:
        tetrad.LoopDenoiser(loop_refresh=4, bad_pixels=bad)
    assert str(e.value) in p.stderr
    with pytest.raises(ValueError, match="threads must be ≥ 1"):
        tetrad.LoopDenoiser(threads=0)
    with pytest.raises(ValueError, match="unknown field `temporl`"):
        tetrad.LoopDenoiser(temporl=3)


def test_no_rust_allocation_per_frame_once_warm(series):
    """The object's Rust code allocates nothing per frame once warm (as the C handle), counted
    by the module's allocator on this thread; the output array is numpy's (not counted)."""
    lm = tetrad.LoopDenoiser(**FAST)
    buf = np.empty((48, 48), dtype=np.float32)
    frame_by_frame(lm, series[:40])  # warm: a full history, every rotation and refresh
    counts = {}
    for name, call in [("new output", lambda f: lm.denoise(f)),
                       ("out=", lambda f: lm.denoise(f, out=buf)),
                       ("sigma", lambda f: lm.denoise(f, return_sigma=True))]:
        before = _tetrad._rust_allocations()
        for f in series[40:80]:
            call(f)
        counts[name] = _tetrad._rust_allocations() - before
        lm.reset()
        frame_by_frame(lm, series[:40])
    assert counts == {"new output": 0, "out=": 0, "sigma": 0}, counts
    # the counter does count: a stack call allocates its output in Rust
    before = _tetrad._rust_allocations()
    lm.denoise(series[:3])
    assert _tetrad._rust_allocations() > before


def test_gil_is_released_and_calls_are_serialised(series, fast_cli):
    lm = tetrad.LoopDenoiser(**FAST)
    span = {}

    def work():
        span["start"] = time.perf_counter()
        for _ in range(3):
            lm.denoise(series)
        span["end"] = time.perf_counter()

    t = threading.Thread(target=work)
    ticks = []
    t.start()
    while t.is_alive():
        ticks.append(time.perf_counter())
        time.sleep(0.001)
    t.join()
    assert [x for x in ticks if span["start"] < x < span["end"]], "the GIL was never released"
    # two threads on one object: every call runs whole, one at a time
    lm.reset()
    errors = []

    def frames(lo, hi):
        try:
            for f in series[lo:hi]:
                lm.denoise(f)
        except Exception as e:  # pragma: no cover - reported below
            errors.append(e)

    ts = [threading.Thread(target=frames, args=(a, a + 50)) for a in (0, 50)]
    for x in ts:
        x.start()
    for x in ts:
        x.join()
    assert not errors and lm.frames == 100
