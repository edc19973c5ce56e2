"""Type stubs of the compiled module tetrad._tetrad (re-exported by the package tetrad)."""

from os import PathLike
from typing import Any, Callable, Literal, Sequence, overload

import numpy as np
import numpy.typing as npt

__version__: str

ArrayLike = npt.ArrayLike
F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

class Denoiser:
    """The full-frame PyWFS denoiser (block matching + one global 3D transform).

    ``Denoiser(**config, threads=None, bad_pixels=None)``: every key of the filter's TOML config
    is a keyword argument (``alpha``, ``block``, ``search_window``, ``group_size``, ``basis``
    — "bior1.5", "bior4.4", "haar", "dct", "pca:FILE.npz", "dict:FILE.npz" —, ``levels``,
    ``depth_levels``, ``alpha_scheme`` (dict), ``cycle_spin``, ``clip_negative``,
    ``translations``, ``tv_epsilon``, ``sine_window``, ``matching``, ``estimator``, ``sigma``,
    ``noise`` ("global", "map", "gat", "fit"), ``pilot`` ("smooth", "previous", "mean"),
    ``pilot_smoothing``, ``detector`` (dict:
    gain, excess_factor, ron, dark, background, quantization_step), ``pupils`` ("frame",
    "hadamard")). ``threads``: workers of the
    denoiser's own pool (default: all cores; results do not depend on it). ``bad_pixels``: a
    2-D map, non-zero = bad.

    The loop keys (``loop_refresh``, ``loop_sigma_refresh``, ``loop_rotate``, ``temporal``,
    ``temporal_positions``) are refused: they belong to :class:`LoopDenoiser`.

    Raises ValueError for an unknown key or a value out of range (the message names the key),
    TypeError for a value of an unsupported type, OSError (FileNotFoundError, ...) for a basis
    file that cannot be read.
    """

    def __init__(
        self,
        threads: int | None = None,
        bad_pixels: ArrayLike | None = None,
        **config: Any,
    ) -> None: ...
    @staticmethod
    def from_toml(
        path: str | PathLike[str],
        threads: int | None = None,
        bad_pixels: ArrayLike | None = None,
    ) -> Denoiser:
        """The config from a TOML file (the CLI's --config format)."""
    @overload
    def denoise(
        self, frame: ArrayLike, pilot: ArrayLike | None = None, return_sigma: Literal[False] = False
    ) -> F32: ...
    @overload
    def denoise(
        self, frame: ArrayLike, pilot: ArrayLike | None = None, *, return_sigma: Literal[True]
    ) -> tuple[F32, float | F32]: ...
    def denoise(
        self, frame: ArrayLike, pilot: ArrayLike | None = None, return_sigma: bool = False
    ) -> F32 | tuple[F32, float | F32]:
        """Denoise a frame [H, W] or a stack [N, H, W] (any real dtype, any memory layout).

        Returns float32 of the same shape; with ``return_sigma`` also σ̂ (a float for a frame,
        float32 [N] for a stack). ``pilot``: the signal estimate of the ``map`` / ``fit`` noise
        models (same shape as ``frame``), e.g. the previous denoised frame of a loop. A stack
        with the ``previous`` or ``mean`` pilot and no ``pilot`` is a time series, filtered in
        order; other stacks are filtered frame-parallel.
        """
    def denoise_at_alphas(
        self,
        frame: ArrayLike,
        alphas: Sequence[float],
        pilot: ArrayLike | None = None,
        return_sigma: bool = False,
    ) -> F32 | tuple[F32, float | F32]:
        """Denoise at several α at once: float32 [len(alphas), *frame.shape]."""
    def estimate_sigma(self, frame: ArrayLike) -> float | F32:
        """σ̂ of the configured noise model (a float, or float32 [N] for a stack)."""
    def config_toml(self) -> str:
        """The full filter config as TOML text."""
    @property
    def threads(self) -> int:
        """Workers of the denoiser's thread pool."""
    def _rust_call_seconds(self, frame: ArrayLike, repeats: int) -> list[float]:
        """Benchmark helper: seconds per Rust filter call, timed in Rust."""

class LoopDenoiser:
    """The loop mode: a time series of frames, one call per frame (stateful).

    ``LoopDenoiser(**config, threads=None, bad_pixels=None)``: the keys of :class:`Denoiser`
    plus the loop keys ``loop_refresh`` (R: a translation's block matches reused while
    younger than R frames), ``loop_sigma_refresh`` (σ̂ re-estimated every S frames),
    ``loop_rotate`` (one translation per frame, in turn), ``temporal`` (L: spatio-temporal
    groups with the previous L frames) and ``temporal_positions`` (P). The fast configuration:
    ``LoopDenoiser(temporal=7, loop_rotate=True, loop_refresh=6, loop_sigma_refresh=20)``.
    Successive ``denoise`` calls are one series, bit for bit ``tetrad denoise`` with the same
    keys on the stack of those frames. The filter runs on the calling thread (``threads`` is
    accepted and changes nothing), with the GIL released; no Rust heap allocation per frame
    once warm. Outside the loop mode's scope (noise models other than global and gat,
    Hadamard pupils, a bad-pixel map) is a ValueError naming the key.
    """

    def __init__(
        self,
        threads: int | None = None,
        bad_pixels: ArrayLike | None = None,
        **config: Any,
    ) -> None: ...
    @staticmethod
    def from_toml(
        path: str | PathLike[str],
        threads: int | None = None,
        bad_pixels: ArrayLike | None = None,
    ) -> LoopDenoiser:
        """The config from a TOML file (the CLI's --config format)."""
    @overload
    def denoise(
        self, frame: ArrayLike, out: F32 | None = None, return_sigma: Literal[False] = False
    ) -> F32: ...
    @overload
    def denoise(
        self, frame: ArrayLike, out: F32 | None = None, *, return_sigma: Literal[True]
    ) -> tuple[F32, float | F32]: ...
    def denoise(
        self, frame: ArrayLike, out: F32 | None = None, return_sigma: bool = False
    ) -> F32 | tuple[F32, float | F32]:
        """Denoise the next frame [H, W] of the series (or the next N frames of [N, H, W]).

        Returns float32 of the same shape (written into ``out`` when given: a writeable
        float32 array of that shape), with ``return_sigma`` also σ̂ (a float, or float32 [N]).
        A frame with a non-finite pixel is refused and leaves the series as it was.
        """
    def reset(self) -> None:
        """Start a new series (drop the kept matches, σ̂ and history), e.g. after a loop reset."""
    @property
    def frames(self) -> int:
        """Frames filtered since construction or the last reset()."""
    @property
    def loop_config(self) -> dict[str, Any]:
        """refresh, sigma_refresh, rotate, temporal, temporal_positions."""
    @property
    def threads(self) -> int: ...
    def config_toml(self) -> str:
        """The filter config as TOML text."""
    def _rust_call_seconds(self, frames: ArrayLike) -> list[float]: ...

class SlopeGeometry:
    """Slopes of a 4-pupil frame in OOPAO's slopes-maps convention.

    ``SlopeGeometry(valid_mask, reference_slopes, pupil=20, starts=(2, 26))``: the valid-pixel
    mask [H, W] (the same pattern in the four windows), the flat frame's [2·pupil, pupil] slopes
    map (Sx rows, then Sy). Windows: I1 = F[a:a+p, a:a+p], I2 = F[a:a+p, b:b+p],
    I3 = F[b:b+p, b:b+p], I4 = F[b:b+p, a:a+p]; Sx = (I1 − I2 + I4 − I3)/norm,
    Sy = (I1 − I4 + I2 − I3)/norm, norm = mean valid 4-pupil intensity.
    """

    def __init__(
        self,
        valid_mask: ArrayLike,
        reference_slopes: ArrayLike,
        pupil: int = 20,
        starts: tuple[int, int] = (2, 26),
    ) -> None: ...
    @property
    def n_slopes(self) -> int: ...
    def slopes(self, frames: ArrayLike) -> F64:
        """Reference-subtracted slopes: [S] for a frame, [N, S] for a stack."""
    def valid_flux(self, frames: ArrayLike) -> float | F64:
        """Flux summed over the valid pixels."""

def modal_scores(
    noiseless_slopes: ArrayLike,
    noisy_slopes: ArrayLike,
    denoised_slopes: ArrayLike,
    interaction_matrix: ArrayLike,
    n_modes: int,
) -> dict[str, float]:
    """Modal error ratio, modal gain (denoised and noisy) and the two floors, with
    m = pinv(IM[:, :n_modes]) s. Keys: modal_error_ratio, modal_gain, modal_gain_noisy,
    zero_signal_ratio, oracle_wiener_ratio, frames, n_modes."""

def score_frames(
    denoiser: Denoiser,
    noisy_frames: ArrayLike,
    noiseless_slopes: ArrayLike,
    noiseless_valid_flux: Sequence[float],
    geometry: SlopeGeometry,
    interaction_matrix: ArrayLike,
    n_modes: int,
    alphas: Sequence[float] | None = None,
    mag: int = 0,
) -> list[dict[str, float]]:
    """Denoise every frame at each α and score it as `tetrad evaluate` does (one dict per α)."""

def train_pca(
    frames: ArrayLike,
    path: str | PathLike[str] | None = None,
    block: int = 8,
    components: int = 12,
    classes: str = "shared",
    unitary_iterations: int = 0,
    sparsity: int = 8,
    keep: int | None = None,
    pupils: str = "frame",
    threads: int | None = None,
) -> bytes | None:
    """Train a PCA tile basis on noiseless frames [N, H, W] (as `tetrad train-pca
    --frames-from`); writes the .npz to ``path`` (atomically) or returns its bytes."""

def simulate(
    preset: str = "vlt-paper",
    config: str | PathLike[str] | None = None,
    *,
    processor: Literal["noisy", "none", "paper"] | Callable[[F32], ArrayLike] | None = None,
    progress: Callable[[int, int], object] | None = None,
    psf: bool = False,
    kl_coefficients: bool = False,
    telemetry: bool = False,
    threads: int | None = None,
    mag: float | None = None,
    freq: float | None = None,
    ron: float | None = None,
    modes: int | None = None,
    modulation: float | None = None,
    r0: float | None = None,
    iterations: int | None = None,
    discard: int | None = None,
    seed: int | None = None,
    alpha: float | None = None,
    loop_refresh: int | None = None,
    loop_sigma_refresh: int | None = None,
    loop_rotate: bool = False,
    temporal: int | None = None,
    temporal_positions: int | None = None,
    pupils: str | None = None,
    basis: str | None = None,
    noise: str | None = None,
    estimator: str | None = None,
    sigma: float | None = None,
    pilot: str | None = None,
    alpha_scheme: str | None = None,
    filter_config: str | PathLike[str] | None = None,
    controller: str | None = None,
    normalisation: str | None = None,
    measurement: str | None = None,
    tuned: str | PathLike[str] | None = None,
) -> dict[str, Any]:
    """The bundled SCAO closed loop, as ``tetrad simulate`` (the same result, bit for bit).

    ``preset`` and ``config`` (a TOML file — a path, or a str ending in ``.toml`` — or TOML
    text: any subset of the preset's keys), then the options of ``tetrad simulate`` as keyword
    arguments (``mag``, ``iterations``, ``seed``, ..., ``controller``, ``tuned``; the filter
    options ``alpha``, the loop keys, ``basis``, ``noise``, ... with ``processor="paper"``).
    ``processor``: "noisy" (default), "paper" (the denoiser, per frame or its loop mode with a
    loop key), or a callable ``processor(frame) -> frame`` (float32 [H, W] in e-, a fresh copy
    each step; any real array of that shape back) run in the loop in place of ours.
    ``progress(step, iterations)`` is called after each step. ``psf``, ``kl_coefficients``,
    ``telemetry``: also record the long-exposure K-band PSF (float64 [side, side]), the
    residual's coefficients on every mode (float32 [steps, modes]) and the modal telemetry
    (dict of float64 [steps, n_modes]: pol, residual, measurement).

    Returns the result JSON of ``tetrad simulate --out`` as a dict, with
    ``residual_rms_nm_per_step`` as a float64 array, the recordings asked for and ``notes``
    (what the CLI prints: the tuned profile chosen, ...). The GIL is released while the loop
    runs (a Python processor or progress callback takes it for its call). An exception raised
    by either (or a KeyboardInterrupt, checked every step) stops the loop at the next frame and
    is raised as it was.
    """
