"""tetrad: full-frame denoising for pyramid wavefront sensor (PyWFS) frames, from numpy.

The Rust implementation of Schwartz et al., "Full frame denoising for pyramid wavefront
sensors" (block matching over the whole 4-pupil frame, one global 3D transform, hard
thresholding at alpha * sigma, cycle spinning, inverse-TV aggregation, translations).

Quick start::

    import numpy as np, tetrad
    d = tetrad.Denoiser(alpha=1.75, threads=1)        # every key of the TOML filter config
    clean = d.denoise(frame)                           # [H, W] or [N, H, W] -> float32
    clean, sigma = d.denoise(frame, return_sigma=True)

Inside a closed loop, one frame per call (the fast loop mode)::

    lm = tetrad.LoopDenoiser(temporal=7, loop_rotate=True, loop_refresh=6, loop_sigma_refresh=20)
    for k in range(n_steps):
        clean = lm.denoise(frame_k)                    # the next frame of the series
    lm.reset()                                         # after a loop reset: a new series

* ``Denoiser(**config, threads=None, bad_pixels=None)`` / ``Denoiser.from_toml(path)``
  (the per-frame filter; loop keys are refused)
* ``LoopDenoiser(**config)`` / ``LoopDenoiser.from_toml(path)``: ``denoise(frame, out=None,
  return_sigma=False)``, ``reset()``, ``frames`` (the loop mode, stateful)
* ``Denoiser.denoise(frame, pilot=None, return_sigma=False)``
* ``Denoiser.denoise_at_alphas(frame, alphas, pilot=None, return_sigma=False)``
* ``Denoiser.estimate_sigma(frame)``
* ``SlopeGeometry(valid_mask, reference_slopes, pupil=20, starts=(2, 26))`` with ``.slopes``
* ``modal_scores(noiseless_slopes, noisy_slopes, denoised_slopes, interaction_matrix, n_modes)``
* ``score_frames(denoiser, noisy_frames, noiseless_slopes, noiseless_valid_flux, geometry,
  interaction_matrix, n_modes, alphas=None)``
* ``train_pca(frames, path=None, block=8, components=12, ...)``
* ``simulate(preset="vlt-paper", config=None, *, processor="noisy", progress=None, psf=False,
  kl_coefficients=False, telemetry=False, threads=None, **options)``: the bundled SCAO loop
  (``tetrad simulate``), with ``processor`` "noisy", "paper" or a callable frame -> frame

Errors are ``ValueError`` (bad values, shapes, pixels), ``TypeError`` (non-numeric arrays) and
``OSError`` (files), with the messages the ``tetrad`` command line prints. The GIL is released
while filtering; results are bit-identical at any thread count.
"""

import tomllib as _tomllib

from ._tetrad import (  # noqa: F401
    Denoiser,
    LoopDenoiser,
    SlopeGeometry,
    __version__,
    modal_scores,
    score_frames,
    simulate,
    train_pca,
)

__all__ = [
    "Denoiser",
    "LoopDenoiser",
    "SlopeGeometry",
    "modal_scores",
    "score_frames",
    "simulate",
    "train_pca",
    "config_dict",
    "__version__",
]


def config_dict(denoiser) -> dict:
    """The denoiser's full filter config (every key, defaults filled in) as a dict."""
    return _tomllib.loads(denoiser.config_toml())
