//! A calibrated system: the optics, the DM and the calibration of a configuration, everything a
//! run needs but the run's own state (see [`crate::closed_loop`]).

use crate::calibration::{self, ModalBasis};
use crate::calibration_cache::{CalibrationCache, CalibrationSource, Stored};
use crate::config::ScaoConfig;
use crate::error::SimError;
use crate::linalg::LeastSquares;
use crate::optics::dm::Dm;
use crate::optics::pyramid::Pyramid;
use crate::slopes::SlopeGeometry;

/// A calibrated system (everything but the run).
pub struct System {
    /// The configuration.
    pub config: ScaoConfig,
    /// Pyramid WFS.
    pub pyramid: Pyramid,
    /// DM.
    pub dm: Dm,
    /// Modes-to-commands `[actuators][modes]` row-major.
    pub m2c: Vec<f64>,
    /// Modes available.
    pub n_modes_available: usize,
    /// Controlled modes.
    pub n_modes: usize,
    /// Slope geometry (valid pixels and reference slopes).
    pub geometry: SlopeGeometry,
    /// Interaction matrix `[slopes][modes]` row-major (controlled modes).
    pub interaction: Vec<f64>,
    /// Reconstructor.
    pub reconstructor: LeastSquares,
    /// Seconds spent calibrating (modal basis, valid pixels, reference, interaction matrix,
    /// reconstructor).
    pub calibration_s: f64,
    /// Seconds of that spent on the push-pull interaction matrix alone.
    pub interaction_matrix_s: f64,
    /// Mean valid-pixel intensity of the flat-wavefront calibration frame per photon (the
    /// `calibrated` slope normalisation).
    pub flat_norm_per_photon: f64,
    /// The pixel-domain WLS measurement of `control.measurement = "pixel-wls"` (about the
    /// flat wavefront, at the run's photons per frame); None for the slopes.
    pub pixel_wls: Option<crate::bounds::PixelWls>,
    /// Where the calibration came from ([`System::new_cached`]).
    pub calibration_source: CalibrationSource,
}

impl System {
    /// Validate, build the optics and calibrate ([`crate::calibration`]: modal basis, valid
    /// pixels and reference slopes, interaction matrix, reconstructor).
    pub fn new(config: ScaoConfig) -> Result<Self, SimError> {
        Self::new_cached(config, None)
    }

    /// [`System::new`] with a calibration cache: the modal basis, the slope geometry and the
    /// interaction matrix read from `cache` when it holds them for this configuration's
    /// calibration key, computed and stored otherwise (bit-identical either way; see
    /// [`crate::calibration_cache`]). [`System::calibration_source`] says which.
    pub fn new_cached(
        config: ScaoConfig,
        cache: Option<&CalibrationCache>,
    ) -> Result<Self, SimError> {
        let t0 = std::time::Instant::now();
        let config = config.check()?;
        let tel = &config.telescope;
        let pyramid = Pyramid::new(&config.pyramid, tel, config.photometry.wavelength);
        let dm = Dm::new(&config.dm, tel);
        let key = cache.map(|c| c.key_of(&config)).transpose()?;
        let stored = cache.zip(key.as_ref()).and_then(|(c, (k, p))| c.load(k, p));
        let mut source = match (cache, &stored) {
            (None, _) => CalibrationSource::Fresh,
            (Some(_), None) => CalibrationSource::Stored,
            (Some(_), Some(_)) => CalibrationSource::Cached,
        };
        let mut cal = match stored {
            Some(s) => s,
            None => {
                let basis = calibration::modal_basis(&config, &dm)?;
                let (geometry, flat_norm_per_photon) =
                    calibration::valid_pixels(&config, &pyramid)?;
                Stored {
                    basis,
                    geometry,
                    flat_norm_per_photon,
                    columns: Vec::new(),
                    factor: None,
                }
            }
        };
        let n_modes = calibration::controlled_modes(&config, cal.basis.n_available)?;
        let t_im = std::time::Instant::now();
        let have = cal.columns.len();
        if n_modes > have {
            if source == CalibrationSource::Cached {
                source = CalibrationSource::Extended { from: have };
            }
            let more = calibration::interaction_columns(
                &pyramid,
                &dm,
                &cal.geometry,
                &cal.basis,
                have..n_modes,
                config.control.push_pull,
            )?;
            cal.columns.extend(more);
        }
        let interaction_matrix_s = t_im.elapsed().as_secs_f64();
        let n_slopes = cal.geometry.reference.len();
        let interaction = calibration::row_major(&cal.columns, n_slopes, n_modes);
        let known = cal.factor.take();
        let reconstructor =
            calibration::reconstructor_from(&interaction, n_slopes, n_modes, known.as_ref())?;
        let known_n = known.as_ref().map_or(0, |c| c.n());
        cal.factor = if n_modes > known_n {
            Some(reconstructor.factor().clone())
        } else {
            known
        };
        if let (Some(c), Some((k, p))) = (cache, &key)
            && (n_modes > have || n_modes > known_n)
        {
            c.store(k, p, &cal)?;
        }
        let Stored {
            basis,
            geometry,
            flat_norm_per_photon,
            ..
        } = cal;
        let ModalBasis { m2c, n_available } = basis;
        let mut system = System {
            config: config.into_inner(),
            pyramid,
            dm,
            m2c,
            n_modes_available: n_available,
            n_modes,
            geometry,
            interaction,
            reconstructor,
            calibration_s: t0.elapsed().as_secs_f64(),
            interaction_matrix_s,
            flat_norm_per_photon,
            pixel_wls: None,
            calibration_source: source,
        };
        if system.config.control.measurement == crate::config::Measurement::PixelWls {
            let res = system.config.telescope.resolution;
            let op = system.operating_point(
                &vec![0.0; res * res],
                system.photons_per_frame(),
                system.n_modes,
            )?;
            system.pixel_wls = Some(crate::bounds::PixelWls::new(&op)?);
            system.calibration_s = t0.elapsed().as_secs_f64();
        }
        Ok(system)
    }

    /// The detector's bad pixels (hot or dead) of a run with this system's seeds, `[d, d]`
    /// (`true` = bad), e.g. for the denoiser's bad-pixel map.
    pub fn bad_pixel_map(&self) -> ndarray::Array2<bool> {
        let d = self.pyramid.detector_size();
        let map = crate::detector::defect_map(&self.config.detector, d, self.config.run.noise_seed);
        ndarray::Array2::from_shape_fn((d, d), |(r, c)| {
            map[r * d + c] != crate::detector::Defect::Good
        })
    }

    /// Photons per frame at the configured magnitude.
    pub fn photons_per_frame(&self) -> f64 {
        self.config
            .photometry
            .photons_per_frame(self.config.run.magnitude, &self.config.telescope)
    }

    /// The slope divisor (mean valid intensity) of a flat wavefront at `photons` per frame.
    pub fn calibrated_norm(&self, photons: f64) -> f64 {
        self.flat_norm_per_photon * photons
    }

    /// The slope normalisation of a run at `photons` per frame, as the loop starts it
    /// (`control.normalisation`).
    pub fn slope_norm(&self, photons: f64) -> crate::slopes::SlopeNorm {
        crate::slopes::SlopeNorm::new(
            self.config.control.normalisation,
            self.calibrated_norm(photons),
        )
    }

    /// The modal measurement of a frame with the loop's slopes and reconstructor, the slopes
    /// divided as `norm` says (the series' state advances).
    pub fn measure_frame(
        &self,
        frame: ndarray::ArrayView2<'_, f32>,
        norm: &mut crate::slopes::SlopeNorm,
    ) -> Result<Vec<f64>, SimError> {
        let s = match norm.update(&self.geometry, frame) {
            None => self.geometry.slopes(frame)?,
            Some(n) => self.geometry.slopes_with_norm(frame, n)?,
        };
        Ok(self.reconstructor.solve(&s))
    }

    /// The OPD (m, on the pupil grid) of each of the first `n` modes of the basis, for
    /// projecting a phase on the modes ([`crate::closed_loop::project`]).
    pub fn mode_opds(&self, n: usize) -> Vec<Vec<f64>> {
        let na = self.dm.n_actuators();
        (0..n)
            .map(|k| {
                let cmd: Vec<f64> = (0..na)
                    .map(|i| self.m2c[i * self.n_modes_available + k])
                    .collect();
                let mut o = vec![0.0; self.dm.opd_len()];
                self.dm.opd_into(&cmd, &mut o);
                o
            })
            .collect()
    }
}
