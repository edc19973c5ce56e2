"""The tetrad denoiser inside an OOPAO closed loop (the paper's VLT SCAO system).

What it does
------------
Builds once, with OOPAO (https://github.com/cheritie/OOPAO, tested with 1.0.0, CPU), the
system of the reference data in ``shared/reference/oopao-vlt/README.md``:

* telescope D = 8 m, no central obstruction, pupil 80 x 80 px, 1 kHz;
* atmosphere r0 = 0.15 m at 500 nm, L0 = 25 m, 5 frozen-flow layers at 0/1/5/10/20 km,
  Cn2 45/10/10/25/10 %, wind 10/12/11/15/20 m/s towards 0/72/144/216/288 deg;
* PyWFS with 20 px pupils, 4 px separation, 2 px edge (48 x 48 detector), modulation
  3 lambda/D (20 points), I band, light ratio 0.5, ``slopesMaps`` processing;
* photometry: OOPAO's I-band photon flux is rescaled so that the noise-free flat frame sums to
  35308 e- at mag 10 per 1 ms frame, times 10^(-0.4 (m - 10)) at magnitude m (the scale factor
  is measured on the noise-free flat frame at start-up and printed);
* detector: Poisson photon noise + read-out noise 1 e- (OOPAO's ``readoutNoise``), gain 1;
* DM 21 x 21, pitch D/20, 35 % mechanical coupling (357 valid actuators);
* OOPAO's KL modal basis, a noise-free push-pull (+-1 nm) interaction matrix on it, and the
  reconstructor pinv(IM[:, :n]) on the first n KL modes; integrator gain 0.4 with a two-frame
  delay (the slopes of frame k move the DM seen by frame k + 2, as OOPAO's ``run_cl``).

It calibrates once and then runs, for every seed, two closed loops on the same atmosphere and
noise seeds (paired):

* ``noisy``: OOPAO's own slopes of the noisy detector frame;
* ``denoised``: the same noisy frame -> ``tetrad.Denoiser.denoise`` ->
  ``wfs.signalProcessing(denoised_frame)``;
* with ``--loop-mode``, a third loop ``loop mode``: the frame -> ``tetrad.LoopDenoiser.denoise``
  (the fast loop mode: ``temporal=7, loop_rotate=True, loop_refresh=6,
  loop_sigma_refresh=20``, one frame of the series per iteration; ``reset()`` before each
  loop) -> ``wfs.signalProcessing``.

Before each loop the atmosphere is regenerated with ``atm.generateNewPhaseScreen(seed)``,
numpy's global RNG is reseeded and the detector's photon- and read-noise generators are
replaced by ``RandomState``s derived from the seed. (The read noise is then identical in both
loops; the Poisson draws start from the same state but drift apart once the two loops' frames
differ, because numpy's Poisson sampler uses a value-dependent number of draws.)

Controlled modes: by default the paper's Table 2 at 1 kHz (the row of the nearest tabulated
magnitude at or below: 340 at mag 10, 125 at mag 14, 100 at 14.5, 70 at mag 15, 40 at 15.5,
20 at 16), as the project's own loop does; ``--modes`` overrides it.

Output: for each seed a table with the residual RMS (nm, quadratic mean over the kept
iterations of the residual OPD RMS over the pupil, piston removed), the Strehl ratio
SR = exp(-(2 pi RMS / 2.2 um)^2) (Marechal at 2.2 um, of that RMS), the mean of the
per-iteration Marechal SR, and the denoiser's time per frame; the first ``--discard``
iterations are left out.

How to run
----------
Where OOPAO and tetrad are installed (``pip install oopao`` and ``pip install python/`` from the
repository root), from any directory other than ``python/`` (the source folder would shadow the
installed package)::

    python python/examples/oopao_loop.py --mag 15
    python python/examples/oopao_loop.py --mag 15 --seed 1 2 --iterations 1200
    python python/examples/oopao_loop.py --mag 14 --quick          # 300 iterations, sanity check
    python python/examples/oopao_loop.py --mag 15 --seed 1 2 3 --loop-mode   # + the loop mode

Dependencies: numpy, OOPAO, tetrad (OOPAO itself imports matplotlib and scipy; the Agg backend
is selected so that no display is needed). Not run in CI.
"""

import argparse
import contextlib
import os
import sys
import time

os.environ.setdefault("MPLBACKEND", "Agg")  # OOPAO imports matplotlib.pyplot

import numpy as np

# --- the system ---------------------------------------------------------------------------------
D_TEL = 8.0
PUPIL_PX = 80
SAMPLING_TIME = 1e-3
R0 = 0.15
L0 = 25.0
ALTITUDES = [0.0, 1000.0, 5000.0, 10000.0, 20000.0]
CN2 = [0.45, 0.10, 0.10, 0.25, 0.10]
WIND_SPEED = [10.0, 12.0, 11.0, 15.0, 20.0]
WIND_DIR = [0.0, 72.0, 144.0, 216.0, 288.0]
N_SUBAP = 20
MODULATION = 3.0
LIGHT_RATIO = 0.5
FLUX_MAG10 = 35308.0  # e- in the noise-free flat frame at mag 10, per 1 ms frame
RON = 1.0
LOOP_GAIN = 0.4
SCIENCE_WAVELENGTH = 2.2e-6
STROKE = 1e-9

# The paper's Table 2 (KL modes controlled by magnitude, 1 kHz).
TABLE2_MAGS = [10.0, 12.0, 13.0, 14.0, 14.5, 15.0, 15.5, 16.0, 16.5, 17.0]
TABLE2_MODES_1KHZ = [340, 330, 225, 125, 100, 70, 40, 20, 10, 10]


def table2_modes(mag):
    """Controlled modes of the paper's Table 2 at 1 kHz (row at or below `mag`)."""
    idx = 0
    for i, m in enumerate(TABLE2_MAGS):
        if mag + 1e-9 >= m:
            idx = i
    return TABLE2_MODES_1KHZ[idx]


def marechal(rms_m):
    return np.exp(-(2 * np.pi * np.asarray(rms_m) / SCIENCE_WAVELENGTH) ** 2)


def log(msg):
    print(msg, file=sys.stderr, flush=True)


class System:
    """The OOPAO objects, built and calibrated once."""

    def __init__(self, mag, wfs_jobs, verbose=False):
        from OOPAO.Atmosphere import Atmosphere
        from OOPAO.DeformableMirror import DeformableMirror
        from OOPAO.Pyramid import Pyramid
        from OOPAO.Source import Source
        from OOPAO.Telescope import Telescope

        t0 = time.perf_counter()
        self.tel = Telescope(resolution=PUPIL_PX, diameter=D_TEL, samplingTime=SAMPLING_TIME,
                             centralObstruction=0.0)
        self.ngs = Source(optBand="I", magnitude=10.0)
        self.ngs * self.tel
        self.atm = Atmosphere(telescope=self.tel, r0=R0, L0=L0, windSpeed=WIND_SPEED,
                              fractionalR0=CN2, windDirection=WIND_DIR, altitude=ALTITUDES)
        self.atm.initializeAtmosphere(self.tel)
        self.dm = DeformableMirror(telescope=self.tel, nSubap=N_SUBAP, mechCoupling=0.35)
        self.ngs ** self.tel
        self.wfs = Pyramid(nSubap=N_SUBAP, telescope=self.tel, modulation=MODULATION,
                           lightRatio=LIGHT_RATIO, n_pix_separation=4, n_pix_edge=2,
                           postProcessing="slopesMaps")
        self.wfs.nJobs = max(1, wfs_jobs)
        self.wfs.compute_focal_plane = False
        self.pupil = self.tel.pupil.astype(bool)

        # photometry: scale OOPAO's flux to 35308 e- per noise-free flat frame at mag 10
        cam = self.wfs.cam
        cam.photonNoise = False
        cam.readoutNoise = 0
        self.dm.coefs = np.zeros(self.dm.nValidAct)
        self.ngs ** self.tel * self.wfs
        sum_oopao_mag10 = float(np.sum(cam.frame))
        self.flux_scale = FLUX_MAG10 / sum_oopao_mag10
        self.nphoton_mag10 = self.ngs.nPhoton * self.flux_scale
        self.mag = mag
        self.ngs.nPhoton = self.nphoton_mag10 * 10 ** (-0.4 * (mag - 10.0))
        self.ngs ** self.tel * self.wfs
        self.flat_sum = float(np.sum(cam.frame))
        log(f"photometry: OOPAO flat frame at mag 10 sums to {sum_oopao_mag10:.1f} e-; "
            f"flux x {self.flux_scale:.5f}; flat frame at mag {mag:g}: {self.flat_sum:.2f} e-")

        # KL modal basis and the noise-free push-pull interaction matrix on it
        from OOPAO.calibration.compute_KL_modal_basis import compute_KL_basis
        from OOPAO.calibration.InteractionMatrix import InteractionMatrix

        t1 = time.perf_counter()
        self.M2C = np.asarray(compute_KL_basis(self.tel, self.atm, self.dm, lim=1e-3))
        log(f"KL basis: {self.M2C.shape[1]} modes on {self.M2C.shape[0]} actuators "
            f"({time.perf_counter() - t1:.1f} s)")
        t1 = time.perf_counter()
        self.tel.isPaired = False
        calib = InteractionMatrix(ngs=self.ngs, tel=self.tel, dm=self.dm, wfs=self.wfs,
                                  M2C=self.M2C, stroke=STROKE, nMeasurements=25, noise="off",
                                  invert=False, single_pass=False, display=False)
        self.IM = np.asarray(calib.D)
        self.dm.coefs = np.zeros(self.dm.nValidAct)
        log(f"interaction matrix: {self.IM.shape} ({time.perf_counter() - t1:.1f} s)")

        # detector noise on for the loops
        cam.photonNoise = True
        cam.readoutNoise = RON
        cam.gain = 1
        log(f"system: {self.dm.nValidAct} valid actuators, {self.wfs.nSignal} slopes, "
            f"{int(self.wfs.validI4Q.sum())} valid px per pupil, detector "
            f"{cam.frame.shape}; built in {time.perf_counter() - t0:.1f} s")

    def reconstructor(self, n_modes):
        """Command matrix: M2C[:, :n] @ pinv(IM[:, :n]) (actuators x slopes)."""
        return self.M2C[:, :n_modes] @ np.linalg.pinv(self.IM[:, :n_modes])

    def run_loop(self, rec, seed, n_iter, denoiser=None, label=""):
        """One closed loop; returns per-iteration residual RMS (m) and denoiser times (s)."""
        tel, ngs, atm, dm, wfs = self.tel, self.ngs, self.atm, self.dm, self.wfs
        cam = wfs.cam
        # the same atmosphere and noise seeds for every loop of this seed
        atm.generateNewPhaseScreen(seed)
        np.random.seed(seed)
        cam.random_state_photon_noise = np.random.RandomState(seed + 1_000_003)
        cam.random_state_readout_noise = np.random.RandomState(seed + 2_000_003)
        dm.coefs = np.zeros(dm.nValidAct)
        if denoiser is not None and hasattr(denoiser, "reset"):
            denoiser.reset()  # a LoopDenoiser: a new loop is a new series
        s_prev = np.zeros(wfs.nSignal)
        residual = np.zeros(n_iter)
        times = []
        guarded = 0
        t_start = time.perf_counter()
        for k in range(n_iter):
            atm.update()
            ngs ** atm * tel * dm * wfs
            residual[k] = np.std(tel.OPD[self.pupil])
            if denoiser is None:
                s = np.array(wfs.signal, dtype=np.float64)
            else:
                frame = np.asarray(cam.frame, dtype=np.float32)
                t0 = time.perf_counter()
                clean = denoiser.denoise(frame)
                times.append(time.perf_counter() - t0)
                _, s = wfs.signalProcessing(np.asarray(clean, dtype=np.float64))
                s = np.array(s, dtype=np.float64)
            # guard: a non-positive normalisation (very faint star) gives NaN/inf slopes
            if not (np.isfinite(wfs.norma) and wfs.norma > 0) or not np.all(np.isfinite(s)):
                s = np.zeros(wfs.nSignal)
                guarded += 1
            # integrator, two-frame delay: the slopes of frame k-1 update the command of k+1
            dm.coefs = dm.coefs - LOOP_GAIN * (rec @ s_prev)
            s_prev = s
            if (k + 1) % 100 == 0:
                el = time.perf_counter() - t_start
                log(f"  [{label} seed {seed}] {k + 1}/{n_iter}  residual {residual[k] * 1e9:7.1f} nm"
                    f"  ({el / (k + 1) * 1e3:.0f} ms/iteration)")
        wall = time.perf_counter() - t_start
        if guarded:
            log(f"  [{label} seed {seed}] {guarded} frame(s) with zero/NaN normalisation: slopes set to 0")
        return residual, np.asarray(times), wall, guarded


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--mag", type=float, default=15.0, help="guide-star magnitude (default 15)")
    p.add_argument("--iterations", type=int, default=1200, help="loop iterations (default 1200)")
    p.add_argument("--discard", type=int, default=200, help="first iterations left out (default 200)")
    p.add_argument("--quick", action="store_true", help="300 iterations (100 discarded)")
    p.add_argument("--modes", type=int, default=None,
                   help="controlled KL modes (default: the paper's Table 2 at 1 kHz, 70 at mag 15)")
    p.add_argument("--alpha", type=float, default=1.75, help="denoiser threshold alpha (default 1.75)")
    p.add_argument("--seed", type=int, nargs="+", default=[1],
                   help="seed(s) of the atmosphere and the noise (default 1); several: one pair of loops each")
    p.add_argument("--threads", type=int, default=1, help="denoiser threads (default 1)")
    p.add_argument("--wfs-jobs", type=int, default=min(2, os.cpu_count() or 1),
                   help="OOPAO pyramid FFT threads (default min(2, cores))")
    p.add_argument("--no-denoised", action="store_true",
                   help="no loop with the per-frame denoiser")
    p.add_argument("--loop-mode", action="store_true",
                   help="also a loop with tetrad.LoopDenoiser, the fast loop mode (temporal 7, "
                        "rotation, matches every 6 frames, sigma every 20)")
    args = p.parse_args(argv)
    if args.quick:
        args.iterations, args.discard = 300, 100
    if args.discard >= args.iterations:
        p.error("--discard must be below --iterations")
    n_modes = args.modes if args.modes is not None else table2_modes(args.mag)

    import tetrad

    # OOPAO prints its progress on stdout: send it to stderr, keep stdout for the results
    quiet = contextlib.redirect_stdout(sys.stderr)
    with quiet:
        system = System(args.mag, args.wfs_jobs)
    if not 1 <= n_modes <= system.IM.shape[1]:
        p.error(f"--modes must be in 1..{system.IM.shape[1]}")
    rec = system.reconstructor(n_modes)
    denoiser = tetrad.Denoiser(alpha=args.alpha, threads=args.threads)

    print(f"OOPAO closed loop, VLT SCAO system: mag {args.mag:g} "
          f"({FLUX_MAG10 * 10 ** (-0.4 * (args.mag - 10)):.1f} e-/frame), {n_modes} KL modes, "
          f"gain {LOOP_GAIN}, 2-frame delay, RON {RON:g} e-; {args.iterations} iterations, "
          f"first {args.discard} discarded; tetrad {tetrad.__version__} alpha {args.alpha:g}")
    cases = [("noisy", None)] + ([] if args.no_denoised else [("denoised", denoiser)])
    if args.loop_mode:
        lm = tetrad.LoopDenoiser(alpha=args.alpha, temporal=7, loop_rotate=True,
                                 loop_refresh=6, loop_sigma_refresh=20)
        cases.append(("loop mode", lm))
    summary = {}
    for seed in args.seed:
        rows = []
        for name, den in cases:
            with contextlib.redirect_stdout(sys.stderr):
                res, times, wall, guarded = system.run_loop(rec, seed, args.iterations, den, name)
            kept = res[args.discard:]
            rms = float(np.sqrt(np.mean(kept ** 2)))
            sr = float(marechal(rms))
            sr_mean = float(np.mean(marechal(kept)))
            ms = float(np.mean(times) * 1e3) if len(times) else float("nan")
            rows.append((name, rms, sr, sr_mean, ms, wall, guarded))
            summary.setdefault(name, []).append((rms, sr))
        print(f"\nseed {seed}")
        print(f"| case      | residual RMS (nm) | SR (%) | mean per-frame SR (%) | denoiser ms/frame | loop wall (s) |")
        print(f"|-----------|-------------------|--------|-----------------------|-------------------|---------------|")
        for name, rms, sr, sr_mean, ms, wall, guarded in rows:
            ms_s = "-" if np.isnan(ms) else f"{ms:.2f}"
            g = f" ({guarded} guarded)" if guarded else ""
            print(f"| {name:<9} | {rms * 1e9:17.1f} | {sr * 100:6.1f} | {sr_mean * 100:21.1f} | "
                  f"{ms_s:>17} | {wall:13.0f} |{g}")
        for row in rows[1:]:
            print(f"paired: {row[0]} - noisy = {(row[2] - rows[0][2]) * 100:+.1f} SR points, "
                  f"{(row[1] - rows[0][1]) * 1e9:+.1f} nm")
        sys.stdout.flush()
    if len(args.seed) > 1:
        print(f"\nmean over seeds {args.seed}")
        for name, vals in summary.items():
            v = np.asarray(vals)
            print(f"  {name:<9}: residual {np.mean(v[:, 0]) * 1e9:.1f} nm, SR {np.mean(v[:, 1]) * 100:.1f} % "
                  f"(range {np.min(v[:, 1]) * 100:.1f}-{np.max(v[:, 1]) * 100:.1f})")


if __name__ == "__main__":
    main()
