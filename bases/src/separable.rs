//! Separable multi-level 3D wavelet transform of a `[depth, rows, cols]` volume, periodised, with
//! Mallat packing (the layout of `pywt.wavedecn` coefficients put back into one array).

use std::sync::Arc;

use crate::wavelet::{
    AxisFilters, AxisGains, Lines, Wavelet, analyze_rows, axis_gains, lifting_lines,
    synthesize_rows,
};
use crate::{Basis, BasisError, VolumeShape, VolumeTransform};

/// A separable 3D wavelet basis: one wavelet on the two spatial axes, another along the group
/// depth, each with its own number of levels (G-BM3D's default is bior1.5 × Haar, 3 levels).
#[derive(Clone, Debug, PartialEq)]
pub struct SeparableWavelet {
    /// Wavelet along rows and columns.
    pub spatial: Wavelet,
    /// Wavelet along the depth (group) axis.
    pub depth: Wavelet,
    /// Decomposition levels along rows and columns.
    pub levels: usize,
    /// Decomposition levels along depth.
    pub depth_levels: usize,
}

impl SeparableWavelet {
    /// `spatial` on rows and columns (`levels` levels) and Haar along depth (`depth_levels`).
    pub fn new(spatial: Wavelet, levels: usize, depth_levels: usize) -> Self {
        SeparableWavelet {
            spatial,
            depth: Wavelet::Haar,
            levels,
            depth_levels,
        }
    }
}

impl Basis for SeparableWavelet {
    fn name(&self) -> String {
        format!(
            "{}x{}-{}x{}",
            self.spatial.name(),
            self.levels,
            self.depth.name(),
            self.depth_levels
        )
    }

    fn spatial_multiple(&self) -> usize {
        1 << self.levels
    }

    fn plan(&self, shape: VolumeShape) -> Result<Arc<dyn VolumeTransform>, BasisError> {
        Ok(Arc::new(SeparablePlan::new(self, shape)?))
    }
}

/// A [`SeparableWavelet`] planned for one volume shape.
#[derive(Debug)]
pub struct SeparablePlan {
    shape: VolumeShape,
    name: String,
    filters: [AxisFilters; 3],
    levels: [usize; 3],
    gains: Vec<f32>,
}

impl SeparablePlan {
    /// Plan `basis` for `shape`; every axis length must be divisible by 2^levels of that axis.
    pub fn new(basis: &SeparableWavelet, shape: VolumeShape) -> Result<Self, BasisError> {
        let levels = [basis.depth_levels, basis.levels, basis.levels];
        let dims = shape.dims();
        let wav = [basis.depth, basis.spatial, basis.spatial];
        for a in 0..3 {
            if dims[a] == 0
                || levels[a] >= usize::BITS as usize
                || !dims[a].is_multiple_of(1 << levels[a])
            {
                return Err(BasisError::Shape {
                    basis: basis.name(),
                    shape,
                    reason: format!(
                        "axis {} ({}) has length {}, which is not a positive multiple of 2^{} = {}",
                        a,
                        ["depth", "rows", "cols"][a],
                        dims[a],
                        levels[a],
                        1usize << levels[a].min(63)
                    ),
                });
            }
        }
        let g: Vec<AxisGains> = (0..3)
            .map(|a| axis_gains(wav[a], dims[a], levels[a]))
            .collect();
        let gains = subband_gains(dims, levels, &g);
        Ok(SeparablePlan {
            shape,
            name: basis.name(),
            filters: [
                AxisFilters::new(wav[0]),
                AxisFilters::new(wav[1]),
                AxisFilters::new(wav[2]),
            ],
            levels,
            gains,
        })
    }

    fn scratch_len(&self) -> usize {
        // transpose buffer + row scratch, each at most the whole volume
        2 * self.shape.len()
    }
}

/// Level of index `i` along an axis of length `n` with `levels` levels: `Some(j)` when `i` is a
/// level-`j` detail coefficient, `None` in the final approximation band.
fn index_level(i: usize, n: usize, levels: usize) -> Option<usize> {
    (1..=levels).find(|&j| i >= n >> j && i < n >> (j - 1))
}

fn subband_gains(dims: [usize; 3], levels: [usize; 3], g: &[AxisGains]) -> Vec<f32> {
    let lev: Vec<Vec<Option<usize>>> = (0..3)
        .map(|a| {
            (0..dims[a])
                .map(|i| index_level(i, dims[a], levels[a]))
                .collect()
        })
        .collect();
    let mut out = Vec::with_capacity(dims.iter().product());
    for z in 0..dims[0] {
        for y in 0..dims[1] {
            for x in 0..dims[2] {
                let idx = [lev[0][z], lev[1][y], lev[2][x]];
                let l = idx.iter().flatten().min().copied();
                let gain = match l {
                    None => 0.0,
                    Some(l) => (0..3)
                        .map(|a| {
                            if idx[a] == Some(l) {
                                g[a].detail[l]
                            } else {
                                g[a].approx[l.min(levels[a])]
                            }
                        })
                        .product::<f64>(),
                };
                out.push(gain as f32);
            }
        }
    }
    out
}

impl VolumeTransform for SeparablePlan {
    fn shape(&self) -> VolumeShape {
        self.shape
    }

    fn name(&self) -> &str {
        &self.name
    }

    fn forward_unchecked(&self, data: &mut [f32], scratch: &mut Vec<f32>) {
        scratch.resize(self.scratch_len(), 0.0);
        let [_, rr, cc] = self.shape.dims();
        let plane = rr * cc;
        let max_l = *self.levels.iter().max().unwrap_or(&0);
        for l in 1..=max_l {
            let sub = self.sub_box(l - 1);
            self.level_pass(l, sub, plane, cc, data, scratch, true);
        }
    }

    fn inverse_unchecked(&self, data: &mut [f32], scratch: &mut Vec<f32>) {
        scratch.resize(self.scratch_len(), 0.0);
        let [_, rr, cc] = self.shape.dims();
        let plane = rr * cc;
        let max_l = *self.levels.iter().max().unwrap_or(&0);
        for l in (1..=max_l).rev() {
            let sub = self.sub_box(l - 1);
            self.level_pass(l, sub, plane, cc, data, scratch, false);
        }
    }

    fn noise_gains(&self) -> &[f32] {
        &self.gains
    }
}

impl SeparablePlan {
    /// Size of the approximation sub-box after `done` levels.
    fn sub_box(&self, done: usize) -> [usize; 3] {
        let d = self.shape.dims();
        [
            d[0] >> done.min(self.levels[0]),
            d[1] >> done.min(self.levels[1]),
            d[2] >> done.min(self.levels[2]),
        ]
    }

    #[allow(clippy::too_many_arguments)]
    fn level_pass(
        &self,
        l: usize,
        [dz, dy, dx]: [usize; 3],
        plane: usize,
        cc: usize,
        data: &mut [f32],
        scratch: &mut [f32],
        forward: bool,
    ) {
        let axes: [usize; 3] = if forward { [0, 1, 2] } else { [2, 1, 0] };
        for a in axes {
            if l > self.levels[a] {
                continue;
            }
            let f = &self.filters[a];
            match a {
                0 => {
                    let lines = Lines {
                        n: dz,
                        stride: plane,
                        width: dx,
                        groups: dy,
                        group_stride: cc,
                    };
                    if forward {
                        analyze_rows(f, data, lines, scratch)
                    } else {
                        synthesize_rows(f, data, lines, scratch)
                    }
                }
                1 => {
                    let lines = Lines {
                        n: dy,
                        stride: cc,
                        width: dx,
                        groups: dz,
                        group_stride: plane,
                    };
                    if forward {
                        analyze_rows(f, data, lines, scratch)
                    } else {
                        synthesize_rows(f, data, lines, scratch)
                    }
                }
                _ if f.lifting.is_some() => {
                    let c = f.lifting.unwrap_or((0.0, 0.0));
                    for z in 0..dz {
                        lifting_lines(c, &mut data[z * plane..], dx, dy, cc, scratch, forward);
                    }
                }
                _ => {
                    // The last axis is contiguous: transpose the sub-box to [x][z][y] so that
                    // the transform runs as row operations over dz·dy contiguous values.
                    let width = dz * dy;
                    let (t, rest) = scratch.split_at_mut(dx * width);
                    for z in 0..dz {
                        let slab = &data[z * plane..];
                        for x in 0..dx {
                            let dst = &mut t[x * width + z * dy..x * width + z * dy + dy];
                            for (y, v) in dst.iter_mut().enumerate() {
                                *v = slab[y * cc + x];
                            }
                        }
                    }
                    let lines = Lines {
                        n: dx,
                        stride: width,
                        width,
                        groups: 1,
                        group_stride: 0,
                    };
                    if forward {
                        analyze_rows(f, t, lines, rest)
                    } else {
                        synthesize_rows(f, t, lines, rest)
                    }
                    for z in 0..dz {
                        for y in 0..dy {
                            let dst = &mut data[z * plane + y * cc..z * plane + y * cc + dx];
                            for (x, v) in dst.iter_mut().enumerate() {
                                *v = t[x * width + z * dy + y];
                            }
                        }
                    }
                }
            }
        }
    }
}
