"""Golden outputs of the tetrad Python module, compared byte for byte with python/tests/golden.txt.

Every output of the module on fixed shipped frames (denoised frames and σ̂ for a set of configs,
the loop mode, several α at once, σ̂ alone, the config text, slopes and flux, modal scores,
score_frames, a trained PCA basis and the frames it denoises) is digested with the 64-bit
FNV-1a (offset 0xcbf29ce484222325, prime 0x100000001b3) of its raw bytes: arrays C order,
little-endian, in their own dtype; a Python float as <f8; text and dicts (json.dumps with
sorted keys; floats are written exactly) as UTF-8; `train_pca`'s .npz as returned. One more
output, `dtypes_and_shapes`, digests the dtype and shape of every array, so that a change of
dtype or shape is caught too.

The digests in golden.txt were taken from commit a5ed3f8 (before the refactor of the library
crates) and must never be regenerated except deliberately, saying why in the commit. Print the
digests of the installed module with
    python python/tests/test_golden.py
"""

import json
import struct
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

import tetrad

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "data" / "oopao-vlt"
LOOP_STACK = REPO / "data" / "loop-vlt" / "frames_mag15_loop200.npy"
GOLDEN = Path(__file__).resolve().parent / "golden.txt"

# the fast loop mode of the binary's golden test (experiments/cli/tests/golden.rs)
FAST_LOOP = dict(temporal=7, loop_rotate=True, loop_refresh=6, loop_sigma_refresh=20)


def fnv1a(data: bytes) -> int:
    h = 0xCBF29CE484222325
    for b in data:
        h ^= b
        h = (h * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def raw_bytes(value):
    """The bytes digested for one output, and its (dtype, shape) for arrays."""
    if isinstance(value, np.ndarray):
        a = np.ascontiguousarray(value)
        le = a.astype(a.dtype.newbyteorder("<"), copy=False)
        return le.tobytes(), (a.dtype.name, a.shape)
    if isinstance(value, bytes):
        return value, None
    if isinstance(value, str):
        return value.encode("utf-8"), None
    if isinstance(value, float):
        return struct.pack("<d", value), None
    if isinstance(value, (dict, list)):
        return json.dumps(value, sort_keys=True).encode("utf-8"), None
    raise TypeError(f"no digest for {type(value).__name__}")


def outputs():
    """{name: value} of every output of the module on the shipped frames."""
    frames_i8 = np.load(DATA / "frames_mag14_noisy_i8.npy")[:5]
    f = frames_i8.astype(np.float32)
    loop = np.load(LOOP_STACK)
    stack = loop[:20]
    out = {}

    def stack_case(name, frames=f, pilot_frames=None, threads=1, bad_pixels=None, **config):
        d = tetrad.Denoiser(threads=threads, bad_pixels=bad_pixels, **config)
        frames_out, sigma = d.denoise(frames, pilot=pilot_frames, return_sigma=True)
        out[f"{name}_frames"] = frames_out
        out[f"{name}_sigma"] = sigma
        return frames_out

    def loop_case(name, frames=f, threads=1, **config):
        # the loop mode: LoopDenoiser since the per-frame Denoiser refuses loop keys (the same
        # bits as the Denoiser's stack path of commit a5ed3f8)
        d = tetrad.LoopDenoiser(threads=threads, **config)
        frames_out, sigma = d.denoise(frames, return_sigma=True)
        out[f"{name}_frames"] = frames_out
        out[f"{name}_sigma"] = sigma
        return frames_out

    default = stack_case("default")
    stack_case("default_threads2", threads=2)
    stack_case("default_int8_input", frames=frames_i8)
    d = tetrad.Denoiser(threads=1)
    one, s = d.denoise(f[3], return_sigma=True)
    out["single_frame_frames"] = one
    out["single_frame_sigma"] = s
    stack_case("alpha2.5", alpha=2.5)
    stack_case("map", noise="map")
    stack_case("map_ron", noise="map", alpha=2.0, detector={"ron": 1.04})
    stack_case("map_previous", noise="map", pilot="previous")
    stack_case("map_mean", noise="map", pilot="mean")
    stack_case("map_explicit_pilot", pilot_frames=default, noise="map")
    stack_case("gat", noise="gat")
    stack_case("fit", noise="fit")
    stack_case("fit_explicit_pilot", pilot_frames=default, noise="fit")
    stack_case("estimator_chen", estimator="chen")
    stack_case("estimator_mad", estimator="mad")
    stack_case("sigma3.5", sigma=3.5)
    stack_case("basis_haar", basis="haar")
    stack_case("basis_dct", basis="dct")
    stack_case("basis_bior4.4", basis="bior4.4")
    stack_case("pupils_hadamard", pupils="hadamard")
    stack_case("no_cycle_spin", cycle_spin=False, translations=[0.0])
    bad = np.zeros((48, 48), dtype=bool)
    bad[10, 12] = bad[30, 40] = True
    stack_case("bad_pixels", bad_pixels=bad)
    loop_case("loop_fast", **FAST_LOOP)
    loop_case("loop_fast_threads2", threads=2, **FAST_LOOP)
    loop_case("loop_fast_stack20", frames=stack, **FAST_LOOP)
    loop_case("loop_refresh5_stack20", frames=stack, loop_refresh=5)
    stack_case("default_stack20", frames=stack)

    alphas = [1.0, 1.75, 2.5, 3.0]
    many, s = d.denoise_at_alphas(f, alphas, return_sigma=True)
    out["alphas_frames"] = many
    out["alphas_sigma"] = s
    many, s = d.denoise_at_alphas(f[2], [1.0, 2.5], return_sigma=True)
    out["alphas_single_frame_frames"] = many
    out["alphas_single_frame_sigma"] = s
    m = tetrad.Denoiser(threads=1, noise="map")
    out["alphas_map_explicit_pilot_frames"] = m.denoise_at_alphas(f, [1.5, 2.5], pilot=default)

    out["estimate_sigma_default"] = d.estimate_sigma(f)
    out["estimate_sigma_single_frame"] = d.estimate_sigma(f[0])
    out["estimate_sigma_map"] = m.estimate_sigma(f)
    out["estimate_sigma_chen"] = tetrad.Denoiser(estimator="chen").estimate_sigma(f)

    out["config_toml_default"] = d.config_toml()
    out["config_toml_fast_loop"] = tetrad.LoopDenoiser(**FAST_LOOP).config_toml()
    out["config_dict_map_ron"] = tetrad.config_dict(
        tetrad.Denoiser(noise="map", alpha=2.0, detector={"ron": 1.04})
    )

    g = tetrad.SlopeGeometry(
        np.load(DATA / "valid_pixel_mask_48x48.npy"), np.load(DATA / "reference_slopes_2D.npy")
    )
    out["n_slopes"] = float(g.n_slopes)
    noisy_slopes = g.slopes(f)
    denoised_slopes = g.slopes(default)
    out["slopes_noisy"] = noisy_slopes
    out["slopes_denoised"] = denoised_slopes
    out["slopes_single_frame"] = g.slopes(f[1])
    out["valid_flux"] = g.valid_flux(f)
    out["valid_flux_single_frame"] = g.valid_flux(f[1])

    im = np.load(DATA / "interaction_matrix_KL125.npy").astype(np.float64)
    s0 = np.load(DATA / "slopes_mag14_noiseless.npy")[:5].astype(np.float64)
    flux = np.load(DATA / "valid_flux_noiseless_mag14.npy")[:5]
    out["modal_scores_125"] = without_added(
        tetrad.modal_scores(s0, noisy_slopes, denoised_slopes, im, 125))
    out["modal_scores_50"] = without_added(
        tetrad.modal_scores(s0, noisy_slopes, denoised_slopes, im, 50))
    out["score_frames"] = without_added(tetrad.score_frames(
        tetrad.Denoiser(threads=2), f, s0, flux, g, im, 125, alphas=[1.75, 2.5], mag=14
    ))
    out["score_frames_default_alpha"] = without_added(
        tetrad.score_frames(d, f, s0, flux, g, im, 125))

    pca = tetrad.train_pca(f, components=8, threads=1)
    out["train_pca_npz"] = pca
    out["train_pca_quadrant_npz"] = tetrad.train_pca(
        loop[:40], components=6, classes="quadrant", unitary_iterations=2, threads=1
    )
    out["train_pca_keep_npz"] = tetrad.train_pca(
        stack, components=6, unitary_iterations=2, keep=6, threads=1
    )
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "pca.npz"
        path.write_bytes(pca)
        stack_case("basis_pca", basis=f"pca:{path}")

    out["dtypes_and_shapes"] = "\n".join(
        f"{name} {meta[0]} {meta[1]}"
        for name, meta in ((n, raw_bytes(v)[1]) for n, v in sorted(out.items()))
        if meta is not None
    )
    return out


# Keys added to the score dicts after the digests were taken (the modal SNR medians of issue
# 21, tested in test_tetrad.py): left out before digesting, so that every key the digests cover
# still guards its bytes.
ADDED_KEYS = ("modal_snr_median", "modal_snr_median_noisy")


def without_added(v):
    """The score dict (or list of dicts) without ADDED_KEYS."""
    if isinstance(v, list):
        return [without_added(x) for x in v]
    return {k: x for k, x in v.items() if k not in ADDED_KEYS}


def digests():
    return {name: f"{fnv1a(raw_bytes(v)[0]):016x}" for name, v in outputs().items()}


def golden():
    """{name: digest} recorded in golden.txt ('#' lines are comments)."""
    table = {}
    for line in GOLDEN.read_text(encoding="utf-8").splitlines():
        if line.strip() and not line.startswith("#"):
            name, digest = line.split()
            table[name] = digest
    return table


@pytest.fixture(scope="module")
def computed():
    return digests()


def test_the_same_outputs_as_recorded(computed):
    recorded = golden()
    assert sorted(computed) == sorted(recorded), (
        f"outputs not in golden.txt: {sorted(set(computed) - set(recorded))}; "
        f"recorded but not produced: {sorted(set(recorded) - set(computed))}"
    )


# the names at collection; without golden.txt test_the_same_outputs_as_recorded fails
@pytest.mark.parametrize("name", sorted(golden()) if GOLDEN.is_file() else [])
def test_output_is_byte_identical(name, computed):
    want = golden()[name]
    got = computed.get(name)
    assert got == want, (
        f"output {name}: digest {got}, golden {want} (python/tests/golden.txt, from a5ed3f8)"
    )


if __name__ == "__main__":
    for name, digest in digests().items():
        sys.stdout.write(f"{name} {digest}\n")
