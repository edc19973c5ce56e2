"""Tests of tetrad.simulate, the bundled closed loop from Python.

Each case runs the same short loop (magnitude 15, 60 steps, 20 discarded) with `tetrad
simulate` (the binary: $TETRAD_BIN, or <repo>/target/release/tetrad; see test_tetrad.py) and
with `tetrad.simulate`, and compares the results: every value of the result JSON, bit for bit,
but the wall-clock timings (ms_per_iteration_median, calibration_s, interaction_matrix_s) and
the build's commit (the module and the binary may be built from different checkouts). Run with
    python -m pytest python/tests/test_simulate.py
"""

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

import tetrad
from test_tetrad import cli

REPO = Path(__file__).resolve().parents[2]
TUNED = REPO / "sim" / "presets" / "vlt-paper-tuned.toml"
SHORT = dict(mag=15, iterations=60, discard=20)
SHORT_CLI = ["--mag", "15", "--iterations", "60", "--discard", "20"]
TIMINGS = ("ms_per_iteration_median", "calibration_s", "interaction_matrix_s")
FAST = dict(temporal=7, loop_rotate=True, loop_refresh=6, loop_sigma_refresh=20)
FAST_CLI = ["--temporal", "7", "--loop-rotate", "--loop-mode", "6", "--loop-sigma-refresh", "20"]


def run_cli(tmp_path, *args):
    out = tmp_path / "run.json"
    subprocess.run([cli(), "simulate", *args, "--out", str(out)], check=True,
                   capture_output=True, cwd=tmp_path)
    return json.loads(out.read_text())


def comparable(doc, processor=True):
    """The result without timings and commit; arrays as lists (their float64 values)."""
    d = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in doc.items()
         if k not in TIMINGS and k not in ("psf", "kl_coefficients", "telemetry", "notes")}
    d["tetrad"] = {"version": d["tetrad"]["version"]}
    if not processor:
        d.pop("processor")
    return d


def assert_same(py, ref):
    a, b = comparable(py), comparable(ref)
    assert a.keys() == b.keys()
    different = [k for k in a if a[k] != b[k]]
    assert not different, f"differ: {different}"
    # the per-step residual as a float64 array, the values of the JSON list exactly
    r = py["residual_rms_nm_per_step"]
    assert isinstance(r, np.ndarray) and r.dtype == np.float64 and r.shape == (60,)
    assert np.array_equal(r.view(np.uint64),
                          np.array(ref["residual_rms_nm_per_step"]).view(np.uint64))


@pytest.fixture(scope="module")
def noisy(tmp_path_factory):
    """The noisy loop from the CLI, with its PSF and modal coefficients files."""
    tmp = tmp_path_factory.mktemp("noisy")
    doc = run_cli(tmp, *SHORT_CLI, "--threads", "1", "--psf", str(tmp / "psf.npy"),
                  "--kl-coefficients", str(tmp / "kl.npy"))
    return doc, np.load(tmp / "psf.npy"), np.load(tmp / "kl.npy")


def test_noisy_equals_cli_with_psf_and_recordings(noisy):
    doc, psf, kl = noisy
    steps = []
    r = tetrad.simulate(**SHORT, threads=1, psf=True, kl_coefficients=True, telemetry=True,
                        progress=lambda step, n: steps.append((step, n)))
    assert_same(r, doc)
    assert r["processor"] == "none" and "sr_long_exposure_k_peak" in r
    # the PSF in float64 (the CLI's file holds it rounded to float32)
    assert r["psf"].dtype == np.float64 and r["psf"].shape == psf.shape
    assert np.array_equal(r["psf"].astype(np.float32), psf)
    assert r["psf"].max() == doc["sr_long_exposure_k_peak"]
    assert r["kl_coefficients"].dtype == np.float32 and np.array_equal(r["kl_coefficients"], kl)
    t = r["telemetry"]
    n = doc["modes"]
    assert t["n_modes"] == n
    for k in ("pol", "residual", "measurement"):
        assert t[k].shape == (60, n) and t[k].dtype == np.float64 and np.isfinite(t[k]).all()
    assert steps == [(i, 60) for i in range(1, 61)]


def test_paper_filter_equals_cli_at_any_thread_count(tmp_path):
    doc = run_cli(tmp_path, *SHORT_CLI, "--denoise", "paper", "--threads", "1")
    for threads in (1, 2):
        r = tetrad.simulate(**SHORT, processor="paper", threads=threads)
        assert_same(r, doc)
    assert r["processor"] == "paper(alpha=1.75)"
    assert r["denoise"]["alpha"] == 1.75


def test_tuned_profile_equals_cli(tmp_path):
    # a relative path from the repository root, as the README gives it
    doc = run_cli(tmp_path, *SHORT_CLI, "--denoise", "paper", "--tuned", str(TUNED))
    r = tetrad.simulate(**SHORT, processor="paper", tuned=TUNED)
    assert_same(r, doc)
    assert r["notes"] and r["notes"][0].startswith("tuned profile of magnitude 15")
    noisy_doc = run_cli(tmp_path, *SHORT_CLI, "--tuned", str(TUNED), "--seed", "3")
    assert_same(tetrad.simulate(**SHORT, tuned=str(TUNED), seed=3), noisy_doc)


def test_loop_mode_and_config_overrides_equal_cli(tmp_path):
    cfg = tmp_path / "short.toml"
    cfg.write_text("[run]\niterations = 60\ndiscard = 20\nmagnitude = 15.0\n")
    doc = run_cli(tmp_path, "--config", str(cfg), "--denoise", "paper", *FAST_CLI,
                  "--alpha", "2")
    r = tetrad.simulate(config=cfg, processor="paper", alpha=2.0, **FAST)
    assert_same(r, doc)
    assert "loop refresh 6, sigma every 20, rotate, temporal 7 x 2" in r["processor"]
    # the overrides as a path string and as TOML text
    for c in (str(cfg), cfg.read_text()):
        assert_same(tetrad.simulate(config=c, processor="paper", alpha=2.0, **FAST), doc)


def test_a_callable_returning_its_input_is_the_noisy_loop(noisy):
    doc, psf, _ = noisy
    seen = []

    def identity(frame):
        seen.append((frame.dtype, frame.shape))
        return frame

    r = tetrad.simulate(**SHORT, processor=identity, threads=1, psf=True)
    assert r["processor"] == "python:test_a_callable_returning_its_input_is_the_noisy_loop." \
        "<locals>.identity"
    assert comparable(r, processor=False) == comparable(doc, processor=False)
    assert np.array_equal(r["residual_rms_nm_per_step"],
                          np.array(doc["residual_rms_nm_per_step"]))
    assert np.array_equal(r["psf"].astype(np.float32), psf)
    assert len(seen) == 60 and seen[0] == (np.float32, (48, 48))
    # any real dtype back (float64 of the frame is the same frame)
    r64 = tetrad.simulate(**SHORT, processor=lambda f: f.astype(np.float64), psf=True)
    assert comparable(r64, processor=False) == comparable(doc, processor=False)
    # the user's denoiser in our loop: the per-frame filter as a callable is processor="paper"
    # (the global noise model does not read the detector keys the loop sets)
    mine = tetrad.simulate(**SHORT, processor=tetrad.Denoiser(threads=1).denoise)
    paper = tetrad.simulate(**SHORT, processor="paper")
    assert mine["processor"] == "python:Denoiser.denoise" and mine["denoise"] is None
    assert mine["sr_marechal_2200nm"] != doc["sr_marechal_2200nm"]
    assert comparable(mine, processor=False) | {"denoise": None} == \
        comparable(paper, processor=False) | {"denoise": None}


def test_errors_raise(tmp_path):
    with pytest.raises(ValueError, match=r"alpha sets the denoiser: use it with processor=\"paper\""):
        tetrad.simulate(alpha=2.0)
    with pytest.raises(ValueError, match="loop_refresh/.*sets the denoiser"):
        tetrad.simulate(temporal=7)
    with pytest.raises(ValueError, match="not with a processor of your own"):
        tetrad.simulate(processor=lambda f: f, alpha=2.0)
    with pytest.raises(ValueError, match="tuned profile .* not with a processor of your own"):
        tetrad.simulate(processor=lambda f: f, tuned=TUNED)
    with pytest.raises(ValueError, match="omgi .* not with a processor of your own"):
        tetrad.simulate(processor=lambda f: f, controller="omgi")
    with pytest.raises(ValueError, match="unknown processor 'bm3d'"):
        tetrad.simulate(processor="bm3d")
    with pytest.raises(TypeError):
        tetrad.simulate(processor=3)
    with pytest.raises(TypeError, match="unexpected keyword argument 'alhpa'"):
        tetrad.simulate(alhpa=2.0)
    with pytest.raises(ValueError, match="unknown preset 'vlt'"):
        tetrad.simulate("vlt")
    # a short run without a discard keeps the preset's share (200 of 1200); an explicit one is
    # checked
    with pytest.raises(ValueError, match=r"--discard \(60\) must be smaller"):
        tetrad.simulate(iterations=60, discard=60)
    with pytest.raises(ValueError, match="config key 'noise'"):
        tetrad.simulate(processor="paper", noise="map", temporal=7, iterations=30, discard=5)
    with pytest.raises(FileNotFoundError, match="missing.toml"):
        tetrad.simulate(config=str(tmp_path / "missing.toml"))
    with pytest.raises(FileNotFoundError):
        tetrad.simulate(tuned=tmp_path / "missing-tuned.toml", iterations=30, discard=5)
    with pytest.raises(ValueError, match="unknown field"):
        tetrad.simulate(config="[run]\nnope = 1\n")
    short = dict(iterations=20, discard=5)
    with pytest.raises(ZeroDivisionError):
        tetrad.simulate(**short, processor=lambda f: 1 / 0)
    with pytest.raises(ValueError, match=r"processor output has shape \[4, 4\]"):
        tetrad.simulate(**short, processor=lambda f: np.zeros((4, 4)))

    def stop(step, n):
        if step == 3:
            raise KeyboardInterrupt("stop")

    with pytest.raises(KeyboardInterrupt, match="stop"):
        tetrad.simulate(**short, progress=stop)


def test_the_loop_object_as_processor_is_the_loop_mode(tmp_path):
    doc = run_cli(tmp_path, *SHORT_CLI, "--denoise", "paper", *FAST_CLI)
    lm = tetrad.LoopDenoiser(**FAST)
    r = tetrad.simulate(**SHORT, processor=lm.denoise)
    assert lm.frames == 60 and r["processor"] == "python:LoopDenoiser.denoise"
    assert comparable(r, processor=False) | {"denoise": None} == \
        comparable(doc, processor=False) | {"denoise": None}
