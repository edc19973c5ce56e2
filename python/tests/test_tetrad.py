"""Tests of the tetrad Python module.

Run from anywhere after `pip install ./python` (CI: .ci/run builds the module into a venv):
    python -m pytest python/tests
The bit-for-bit comparisons with the command line need the `tetrad` binary: $TETRAD_BIN, or
<repo>/target/release/tetrad. When TETRAD_BIN is set the binary must exist (CI sets it);
otherwise those tests are skipped where no binary was built.
"""

import os
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import tetrad

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "data" / "oopao-vlt"


def cli():
    env = os.environ.get("TETRAD_BIN")
    if env:
        assert Path(env).is_file(), f"TETRAD_BIN={env} does not exist"
        return env
    p = REPO / "target" / "release" / "tetrad"
    if not p.is_file():
        pytest.skip("no tetrad binary (set TETRAD_BIN or cargo build --release)")
    return str(p)


def run_cli(tmp_path, frames, *args):
    src = tmp_path / "in.npy"
    dst = tmp_path / "out.npy"
    np.save(src, frames)
    subprocess.run([cli(), "denoise", str(src), str(dst), *args], check=True,
                   capture_output=True)
    return np.load(dst)


@pytest.fixture(scope="module")
def sample():
    """20 OOPAO frames at mag 14 (float32, e-)."""
    return np.load(DATA / "sample_mag14_noisy.npy")


@pytest.fixture(scope="module")
def mag16():
    """20 OOPAO frames at mag 16 (stored as int8, returned as float32)."""
    return np.load(DATA / "frames_mag16_noisy_i8.npy")[:20].astype(np.float32)


def bits(a):
    return np.ascontiguousarray(a, dtype=np.float32).view(np.uint32)


# --- equality with the command line -------------------------------------------------------------

def test_stack_equals_cli_bit_for_bit(tmp_path, sample):
    d = tetrad.Denoiser(threads=1)
    out = d.denoise(sample)
    ref = run_cli(tmp_path, sample, "--threads", "1")
    assert out.dtype == np.float32 and out.shape == sample.shape
    assert np.array_equal(bits(out), bits(ref))


def test_single_frame_equals_cli(tmp_path, mag16):
    d = tetrad.Denoiser(alpha=2.5)
    out = d.denoise(mag16[3])
    ref = run_cli(tmp_path, mag16[3], "--alpha", "2.5")
    assert out.shape == (48, 48)
    assert np.array_equal(bits(out), bits(ref))


def test_config_file_and_map_model_equal_cli(tmp_path, mag16):
    cfg = tmp_path / "filter.toml"
    cfg.write_text('noise = "map"\nalpha = 2.0\n[detector]\nron = 1.04\n')
    d = tetrad.Denoiser.from_toml(cfg, threads=2)
    out = d.denoise(mag16[:6])
    ref = run_cli(tmp_path, mag16[:6], "--config", str(cfg))
    assert np.array_equal(bits(out), bits(ref))
    # the same config as keyword arguments
    k = tetrad.Denoiser(noise="map", alpha=2.0, detector={"ron": 1.04})
    assert np.array_equal(bits(k.denoise(mag16[:6])), bits(out))


def test_previous_pilot_time_series_equals_cli(tmp_path, mag16):
    d = tetrad.Denoiser(noise="map", pilot="previous")
    out = d.denoise(mag16[:5])
    ref = run_cli(tmp_path, mag16[:5], "--noise", "map", "--pilot", "previous")
    assert np.array_equal(bits(out), bits(ref))
    # frame by frame with the pilot passed explicitly gives the same bits
    prev = None
    for i in range(5):
        o = d.denoise(mag16[i], pilot=prev)
        assert np.array_equal(bits(o), bits(out[i]))
        prev = o


def test_loop_mode_equals_cli(tmp_path, sample):
    # the loop mode is LoopDenoiser's (test_loop.py); a stack given to it is a time series
    per_frame = tetrad.Denoiser().denoise(sample)
    one = tetrad.LoopDenoiser(loop_refresh=1).denoise(sample)
    assert np.array_equal(bits(one), bits(per_frame))
    five = tetrad.LoopDenoiser(loop_refresh=5, threads=2).denoise(sample)
    ref = run_cli(tmp_path, sample, "--loop-mode", "5")
    assert np.array_equal(bits(five), bits(ref))
    same = [np.array_equal(bits(five[i]), bits(per_frame[i])) for i in range(len(sample))]
    assert same == [i % 5 == 0 for i in range(len(sample))]
    with pytest.raises(ValueError, match="loop_refresh"):
        tetrad.LoopDenoiser(loop_refresh=0)
    with pytest.raises(ValueError, match="'noise'"):
        tetrad.LoopDenoiser(loop_refresh=3, noise="map")
    with pytest.raises(ValueError, match="'loop_refresh' is a loop-mode key"):
        tetrad.Denoiser(loop_refresh=3)


def test_temporal_groups_and_rotation_equal_cli(tmp_path, sample):
    kw = dict(temporal=3, loop_rotate=True, loop_refresh=6, loop_sigma_refresh=20)
    one = tetrad.LoopDenoiser(**kw, threads=1).denoise(sample)
    two = tetrad.LoopDenoiser(**kw, threads=2).denoise(sample)
    assert np.array_equal(bits(one), bits(two))
    ref = run_cli(
        tmp_path, sample, "--temporal", "3", "--loop-rotate", "--loop-mode", "6",
        "--loop-sigma-refresh", "20",
    )
    assert np.array_equal(bits(one), bits(ref))
    assert "temporal = 3" in tetrad.LoopDenoiser(**kw).config_toml()
    with pytest.raises(ValueError, match="temporal_positions"):
        tetrad.LoopDenoiser(temporal=1, temporal_positions=9)


def test_soft_shrinkage_equals_cli(tmp_path, sample):
    cfg = tmp_path / "soft.toml"
    cfg.write_text('shrinkage = "soft"\nalpha = 1.0\n')
    out = tetrad.Denoiser(shrinkage="soft", alpha=1.0, threads=1).denoise(sample[:4])
    ref = run_cli(tmp_path, sample[:4], "--config", str(cfg), "--threads", "1")
    assert np.array_equal(bits(out), bits(ref))
    hard = tetrad.Denoiser(alpha=1.0, threads=1).denoise(sample[:4])
    assert not np.array_equal(bits(out), bits(hard))
    with pytest.raises(ValueError, match="shrinkage"):
        tetrad.Denoiser(shrinkage="wiener")


def test_wiener_stage_equals_cli(tmp_path, sample):
    cfg = tmp_path / "wiener.toml"
    cfg.write_text("wiener = true\n")
    out = tetrad.Denoiser(wiener=True, threads=1).denoise(sample[:3])
    ref = run_cli(tmp_path, sample[:3], "--config", str(cfg), "--threads", "1")
    assert np.array_equal(bits(out), bits(ref))
    hard = tetrad.Denoiser(threads=1).denoise(sample[:3])
    assert not np.array_equal(bits(out), bits(hard))
    assert "wiener = true" in tetrad.Denoiser(wiener=True).config_toml()
    with pytest.raises(ValueError, match="wiener"):
        tetrad.LoopDenoiser(wiener=True, temporal=1, loop_refresh=4)


def test_frame_kl_basis_written_by_numpy_equals_cli(tmp_path, sample):
    import json

    h, w = sample.shape[1:]
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.standard_normal((h * w, 20)))
    mean = np.abs(sample.astype(np.float64)).mean(0).ravel()
    mean /= mean.sum()
    meta = json.dumps({"format": "tetrad-basis", "version": 1, "kind": "framekl",
                       "frame_rows": h, "frame_cols": w, "training": {"numpy": True}})
    path = tmp_path / "kl.npz"
    np.savez(path, metadata=np.frombuffer(meta.encode(), dtype=np.uint8),
             mean=mean.astype(np.float32),
             components=np.ascontiguousarray(q.T, dtype=np.float32),
             eigenvalues=np.geomspace(1e-4, 1e-7, 20).astype(np.float32))
    d = tetrad.Denoiser(basis=f"kl:{path}", alpha=1.0, sigma=2.0, threads=1)
    out = d.denoise(sample[:3])
    cfg = tmp_path / "kl.toml"
    cfg.write_text(f'basis = "kl:{path}"\nalpha = 1.0\nsigma = 2.0\n')
    ref = run_cli(tmp_path, sample[:3], "--config", str(cfg), "--threads", "1")
    assert np.array_equal(bits(out), bits(ref))
    # the estimate lies in the mean + the span of the components, at the frame's flux
    f = sample[0].astype(np.float64).sum()
    r = out[0].astype(np.float64).ravel() / f - mean
    assert np.abs(r - q @ (q.T @ r)).max() < 1e-5 * np.abs(mean).max()
    with pytest.raises(OSError):
        tetrad.Denoiser(basis=f"kl:{tmp_path / 'missing.npz'}")
    # numpy's default for a transposed array is Fortran order, which the reader refuses by name
    np.savez(tmp_path / "fortran.npz", metadata=np.frombuffer(meta.encode(), dtype=np.uint8),
             mean=mean.astype(np.float32), components=q.T.astype(np.float32),
             eigenvalues=np.geomspace(1e-4, 1e-7, 20).astype(np.float32))
    with pytest.raises(ValueError, match="components.npy: Fortran-order"):
        tetrad.Denoiser(basis=f"kl:{tmp_path / 'fortran.npz'}")
    with pytest.raises(ValueError, match="pupils"):
        tetrad.Denoiser(basis=f"kl:{path}", pupils="hadamard")


def test_bad_pixels_equal_cli(tmp_path, sample):
    bad = np.zeros((48, 48), dtype=bool)
    bad[10, 12] = bad[30, 40] = True
    np.save(tmp_path / "bad.npy", bad)
    d = tetrad.Denoiser(bad_pixels=bad)
    out = d.denoise(sample[:3])
    ref = run_cli(tmp_path, sample[:3], "--bad-pixels", str(tmp_path / "bad.npy"))
    assert np.array_equal(bits(out), bits(ref))


# --- arrays: dtypes, layouts, shapes ---------------------------------------------------------------

def test_dtypes_and_layouts_give_the_same_bits(sample):
    d = tetrad.Denoiser(threads=1)
    f = sample[0]
    ref = d.denoise(f)
    big = np.zeros((60, 70), dtype=np.float32)
    big[5:53, 7:55] = f
    variants = {
        "float64": f.astype(np.float64),
        "fortran": np.asfortranarray(f),
        "transposed view": np.ascontiguousarray(f.T).T,
        "strided slice": big[5:53, 7:55],
        "every other column": np.repeat(f, 2, axis=1)[:, ::2],
        "big-endian f4": f.astype(">f4"),
        "big-endian f8": f.astype(">f8"),
        "list": f.tolist(),
    }
    for name, v in variants.items():
        assert np.array_equal(bits(d.denoise(v)), bits(ref)), name
    # integer frames are converted exactly (these frames are integers already)
    ints = np.load(DATA / "frames_mag16_noisy_i8.npy")[0]
    assert np.array_equal(bits(d.denoise(ints)), bits(d.denoise(ints.astype(np.float32))))
    assert np.array_equal(bits(d.denoise(ints.astype(np.int16))),
                          bits(d.denoise(ints.astype(np.float32))))


def test_stack_layouts(sample):
    d = tetrad.Denoiser()
    ref = d.denoise(sample[:4])
    assert np.array_equal(bits(d.denoise(np.asfortranarray(sample[:4]))), bits(ref))
    sub = sample[:8:2]  # a strided view of the stack
    assert np.array_equal(bits(d.denoise(sub)), bits(d.denoise(np.ascontiguousarray(sub))))
    assert np.array_equal(bits(d.denoise(sample[:4].astype(">f8"))), bits(ref))


def test_threads_give_identical_bits(sample):
    one = tetrad.Denoiser(threads=1)
    two = tetrad.Denoiser(threads=2)
    assert one.threads == 1 and two.threads == 2
    a = one.denoise(sample)
    b = two.denoise(sample)
    assert np.array_equal(bits(a), bits(b))
    assert np.array_equal(bits(one.denoise(sample[5])), bits(two.denoise(sample[5])))


def test_sigma_and_alphas(sample):
    d = tetrad.Denoiser(alpha=1.75)
    out, s = d.denoise(sample[:3], return_sigma=True)
    assert s.shape == (3,) and s.dtype == np.float32 and np.all(s > 0)
    one, s0 = d.denoise(sample[0], return_sigma=True)
    assert isinstance(s0, float) and s0 == float(s[0])
    assert d.estimate_sigma(sample[0]) == s0
    assert np.array_equal(d.estimate_sigma(sample[:3]), s)
    many = d.denoise_at_alphas(sample[0], [1.0, 1.75, 3.0])
    assert many.shape == (3, 48, 48)
    assert np.array_equal(bits(many[1]), bits(one))
    stack = d.denoise_at_alphas(sample[:3], [1.75, 3.0])
    assert stack.shape == (2, 3, 48, 48)
    assert np.array_equal(bits(stack[0]), bits(out))
    # the CLI's --alpha 3 equals the α = 3 slice
    d3 = tetrad.Denoiser(alpha=3.0)
    assert np.array_equal(bits(stack[1]), bits(d3.denoise(sample[:3])))


def test_config_roundtrip(tmp_path):
    d = tetrad.Denoiser(alpha=2.25, block=8, translations=[0.0, 0.5], cycle_spin=False,
                        detector={"ron": 0.5, "gain": 1.0}, sigma=None)
    c = tetrad.config_dict(d)
    assert c["alpha"] == 2.25 and c["translations"] == [0.0, 0.5] and c["cycle_spin"] is False
    assert c["detector"]["ron"] == 0.5
    p = tmp_path / "c.toml"
    p.write_text(d.config_toml())
    assert tetrad.config_dict(tetrad.Denoiser.from_toml(p)) == c
    assert tetrad.config_dict(tetrad.Denoiser(alpha=np.float64(2.25), block=np.int64(8),
                                              translations=(0.0, 0.5), cycle_spin=False,
                                              detector={"ron": 0.5})) == c


def test_gil_is_released_while_filtering(sample):
    d = tetrad.Denoiser(threads=1)
    stack = np.concatenate([sample] * 3)
    span = {}

    def work():
        span["start"] = time.perf_counter()
        d.denoise(stack)
        span["end"] = time.perf_counter()

    t = threading.Thread(target=work)
    ticks = []
    t.start()
    while t.is_alive():
        ticks.append(time.perf_counter())
        time.sleep(0.001)
    t.join()
    inside = [x for x in ticks if span["start"] < x < span["end"]]
    assert len(inside) > 0, "the main thread never ran while the filter was running"


# --- bad input ------------------------------------------------------------------------------------

def test_bad_inputs_raise(sample, tmp_path):
    d = tetrad.Denoiser()
    nan = sample[0].copy()
    nan[7, 9] = np.nan
    with pytest.raises(ValueError, match=r"pixel \(row 7, col 9\) is not finite"):
        d.denoise(nan)
    stack = sample[:3].copy()
    stack[2, 1, 1] = np.inf
    with pytest.raises(ValueError, match=r"frame 2: pixel \(row 1, col 1\) is not finite"):
        d.denoise(stack)
    with pytest.raises(ValueError, match="smaller than one 8x8 block"):
        d.denoise(np.ones((4, 40), dtype=np.float32))
    with pytest.raises(ValueError, match="2-D frame"):
        d.denoise(np.ones(48, dtype=np.float32))
    with pytest.raises(ValueError, match="2-D frame"):
        d.denoise(np.ones((1, 1, 48, 48), dtype=np.float32))
    with pytest.raises(ValueError, match="2-D frame"):
        d.denoise(np.float32(3.0))
    with pytest.raises(ValueError, match="empty axis"):
        d.denoise(np.ones((0, 48, 48), dtype=np.float32))
    with pytest.raises(TypeError, match="not a real number type"):
        d.denoise(np.ones((48, 48), dtype=np.complex64))
    with pytest.raises(TypeError, match="not a real number type"):
        d.denoise(np.array([["a"] * 48] * 48))
    with pytest.raises((TypeError, ValueError)):
        d.denoise(np.array([object()] * 4))
    with pytest.raises(ValueError):
        d.denoise([[1.0, 2.0], [3.0]])
    with pytest.raises(ValueError, match="pilot has shape"):
        d.denoise(sample[0], pilot=np.ones((40, 40)))
    with pytest.raises(ValueError, match="at least one"):
        d.denoise_at_alphas(sample[0], [])
    with pytest.raises(ValueError, match="alpha"):
        d.denoise_at_alphas(sample[0], [1.0, -2.0])
    with pytest.raises(ValueError, match="alpha"):
        d.denoise_at_alphas(sample[0], [float("nan")])
    bad = tetrad.Denoiser(bad_pixels=np.zeros((40, 40)))
    with pytest.raises(ValueError, match="bad-pixel map is 40x40 but the frame is 48x48"):
        bad.denoise(sample[0])
    with pytest.raises(ValueError, match="bad-pixel map: pixel"):
        tetrad.Denoiser(bad_pixels=np.full((48, 48), np.nan))


def test_bad_configs_raise(tmp_path):
    with pytest.raises(ValueError, match="unknown field `alpah`"):
        tetrad.Denoiser(alpah=1.0)
    with pytest.raises(ValueError, match="config key 'alpha': must be finite and ≥ 0"):
        tetrad.Denoiser(alpha=-1.0)
    with pytest.raises(ValueError, match="config key 'block'"):
        tetrad.Denoiser(block=0)
    with pytest.raises(ValueError, match="depth_levels"):
        tetrad.Denoiser(group_size=12)
    with pytest.raises(ValueError, match="invalid type"):
        tetrad.Denoiser(block="eight")
    with pytest.raises(ValueError, match="integer out of range"):
        tetrad.Denoiser(block=2**70)
    with pytest.raises(ValueError, match="unknown variant `poisson`"):
        tetrad.Denoiser(noise="poisson")
    with pytest.raises(ValueError, match="detector.ron"):
        tetrad.Denoiser(noise="map", detector={"ron": -1.0})
    with pytest.raises(ValueError, match="unknown field `nope`"):
        tetrad.Denoiser(detector={"nope": 1.0})
    with pytest.raises(TypeError, match="unsupported value"):
        tetrad.Denoiser(alpha=object())
    with pytest.raises(ValueError, match="threads must be ≥ 1"):
        tetrad.Denoiser(threads=0)
    with pytest.raises(FileNotFoundError, match="basis file: .*missing.npz"):
        tetrad.Denoiser(basis="pca:" + str(tmp_path / "missing.npz"))
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="junk.npz"):
        tetrad.Denoiser(basis="pca:" + str(junk))
    with pytest.raises(FileNotFoundError, match="reading config"):
        tetrad.Denoiser.from_toml(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("alpha = [1\n")
    with pytest.raises(ValueError, match="config file .*bad.toml"):
        tetrad.Denoiser.from_toml(bad)
    with pytest.raises((IsADirectoryError, OSError)):
        tetrad.Denoiser.from_toml(tmp_path)


# --- scores, slopes and training ------------------------------------------------------------------

@pytest.fixture(scope="module")
def geometry():
    mask = np.load(DATA / "valid_pixel_mask_48x48.npy")
    ref = np.load(DATA / "reference_slopes_2D.npy")
    return tetrad.SlopeGeometry(mask, ref)


def test_slopes_match_oopao(geometry, sample):
    ours = geometry.slopes(sample)
    oopao = np.load(DATA / "slopes_mag14_noisy_first20.npy").astype(np.float64)
    assert ours.shape == oopao.shape == (20, geometry.n_slopes)
    assert np.max(np.abs(ours - oopao)) < 1e-5 * np.max(np.abs(oopao))
    assert np.array_equal(geometry.slopes(sample[4]), ours[4])


def numpy_scores(s0, sn, sd, im, n):
    a = im[:, :n]
    m = lambda s: np.linalg.lstsq(a, s.T, rcond=None)[0].T  # noqa: E731
    m0, mn, md = m(s0), m(sn), m(sd)
    return {
        "modal_error_ratio": np.sum((md - m0) ** 2) / np.sum((mn - m0) ** 2),
        "modal_gain": np.sum(md * m0) / np.sum(m0 * m0),
        "modal_gain_noisy": np.sum(mn * m0) / np.sum(m0 * m0),
        "modal_snr_median": np.median(snr(md, m0)),
        "modal_snr_median_noisy": np.median(snr(mn, m0)),
    }


def snr(m, e):
    """Per mode γ² Σe² / Σ(m − γe)², γ = Σme / Σe² (sums over frames)."""
    g = np.sum(m * e, axis=0) / np.sum(e * e, axis=0)
    return g * g * np.sum(e * e, axis=0) / np.sum((m - g * e) ** 2, axis=0)


def test_modal_scores_match_numpy(geometry, sample):
    im = np.load(DATA / "interaction_matrix_KL125.npy").astype(np.float64)
    s0 = np.load(DATA / "slopes_mag14_noiseless.npy")[:20].astype(np.float64)
    sn = geometry.slopes(sample)
    sd = geometry.slopes(tetrad.Denoiser().denoise(sample))
    got = tetrad.modal_scores(s0, sn, sd, im, 125)
    want = numpy_scores(s0, sn, sd, im, 125)
    for k, v in want.items():
        assert abs(got[k] - v) < 1e-9 * max(1.0, abs(v)), k
    assert got["frames"] == 20 and got["modal_gain"] < got["modal_gain_noisy"]
    same = tetrad.modal_scores(s0, sn, sn, im, 50)
    assert abs(same["modal_error_ratio"] - 1.0) < 1e-12
    with pytest.raises(ValueError, match="modes requested"):
        tetrad.modal_scores(s0, sn, sd, im, 500)
    with pytest.raises(ValueError, match="denoised_slopes is"):
        tetrad.modal_scores(s0, sn, sd[:5], im, 10)
    with pytest.raises(ValueError, match="interaction_matrix has"):
        tetrad.modal_scores(s0, sn, sd, im[:100], 10)


def test_score_frames_agrees_with_modal_scores(geometry, sample):
    im = np.load(DATA / "interaction_matrix_KL125.npy").astype(np.float64)
    s0 = np.load(DATA / "slopes_mag14_noiseless.npy")[:20].astype(np.float64)
    flux = np.load(DATA / "valid_flux_noiseless_mag14.npy")[:20]
    d = tetrad.Denoiser(threads=2)
    scores = tetrad.score_frames(d, sample, s0, flux, geometry, im, 125, alphas=[1.75, 3.0],
                                 mag=14)
    assert [s["alpha"] for s in scores] == [1.75, 3.0]
    direct = tetrad.modal_scores(s0, geometry.slopes(sample),
                                 geometry.slopes(d.denoise(sample)), im, 125)
    assert abs(scores[0]["modal_gain"] - direct["modal_gain"]) < 1e-12
    assert abs(scores[0]["modal_error_ratio"] - direct["modal_error_ratio"]) < 1e-12


def test_train_pca_gives_a_usable_basis(tmp_path, sample):
    path = tmp_path / "pca.npz"
    assert tetrad.train_pca(sample, path, components=8) is None
    data = tetrad.train_pca(sample, components=8)
    assert isinstance(data, bytes) and path.read_bytes() == data
    d = tetrad.Denoiser(basis=f"pca:{path}")
    out = d.denoise(sample[0])
    assert out.shape == (48, 48) and np.all(np.isfinite(out))
    with pytest.raises(ValueError, match="training tiles"):
        tetrad.train_pca(sample[:1], components=8)
    with pytest.raises(ValueError, match="classes"):
        tetrad.train_pca(sample, classes="nope")
    with pytest.raises(ValueError, match="block"):
        tetrad.train_pca(sample, block=0)
    with pytest.raises(ValueError, match="not finite"):
        bad = sample.copy()
        bad[3, 4, 5] = np.nan
        tetrad.train_pca(bad)


def test_train_pca_equals_cli(tmp_path, sample):
    np.save(tmp_path / "frames.npy", sample)
    out = tmp_path / "cli.npz"
    subprocess.run([cli(), "train-pca", "--frames-from", str(tmp_path / "frames.npy"),
                    "--components", "8", "--threads", "1", "--out", str(out)],
                   check=True, capture_output=True)
    ours = tmp_path / "py.npz"
    tetrad.train_pca(sample, ours, components=8, threads=1)
    a = tetrad.Denoiser(basis=f"pca:{out}").denoise(sample[:2])
    b = tetrad.Denoiser(basis=f"pca:{ours}").denoise(sample[:2])
    assert np.array_equal(bits(a), bits(b))


def test_random_inputs_raise_or_work():
    """Random shapes, dtypes, values and config values: a result or a Python exception, never
    a crash of the interpreter (which would end this test run)."""
    rng = np.random.default_rng(1000)
    d = tetrad.Denoiser(threads=1, translations=[0.0], cycle_spin=False)
    dtypes = [np.float32, np.float64, np.float16, np.int8, np.uint16, np.int64, bool,
              np.complex64, ">f4", "<f8", "U3", object]
    outcomes = {"ok": 0, "error": 0}
    for _ in range(300):
        nd = int(rng.integers(0, 5))
        shape = tuple(int(rng.choice([0, 1, 7, 8, 9, 16, 24])) for _ in range(nd))
        dt = dtypes[int(rng.integers(len(dtypes)))]
        try:
            a = np.asarray(rng.normal(5, 3, size=shape) * 10).astype(dt)
        except (TypeError, ValueError):
            continue
        if a.size and rng.random() < 0.2 and a.dtype.kind == "f":
            a.flat[int(rng.integers(a.size))] = rng.choice([np.nan, np.inf, -np.inf])
        try:
            out = d.denoise(a, return_sigma=bool(rng.random() < 0.5))
            outcomes["ok"] += 1
            o = out[0] if isinstance(out, tuple) else out
            assert o.shape == a.shape and o.dtype == np.float32
        except (ValueError, TypeError):
            outcomes["error"] += 1
    keys = ["alpha", "block", "group_size", "levels", "depth_levels", "search_window",
            "translations", "sigma", "noise", "pilot", "detector", "basis", "tv_epsilon"]
    values = [0, 1, -1, 3, 2**40, -2**62, 0.5, float("nan"), float("inf"), "x", "bior1.5",
              [0.0, 1e9], [], {}, {"ron": -3.0}, None, True, (1, 2)]
    for _ in range(300):
        kw = {str(rng.choice(keys)): values[int(rng.integers(len(values)))]
              for _ in range(int(rng.integers(1, 4)))}
        try:
            tetrad.Denoiser(threads=1, **kw).denoise(np.ones((16, 16), dtype=np.float32))
            outcomes["ok"] += 1
        except (ValueError, TypeError, OSError):
            outcomes["error"] += 1
    assert outcomes["ok"] > 0 and outcomes["error"] > 0
