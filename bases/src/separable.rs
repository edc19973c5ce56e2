//! Separable multi-level 3D wavelet transform of a volume stored `[row][col][depth]` (depth
//! contiguous, see [`crate::VolumeShape`]), periodised, with Mallat packing (the layout of
//! `pywt.wavedecn` coefficients put back into one array).
//!
//! With depth contiguous, both spatial axes run as row operations over contiguous runs of depth
//! values (vectorised), and the depth axis (Haar by default) runs along short contiguous lines.

use std::sync::Arc;

use crate::wavelet::{
    AxisFilters, AxisGains, Lines, Wavelet, analyze_rows, axis_gains, haar_analyse,
    haar_synthesise, lift_update_row, lifting_lines, lifting_rows_into, synthesize_rows,
    update_rows,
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
    /// Levels 2.. run on the approximation sub-box gathered into a compact volume, so that every
    /// level works on packed rows (long contiguous runs).
    inner: Option<Box<SeparablePlan>>,
    /// Wavelets per axis (depth, rows, cols) and the variance propagation, built on first use.
    wavelets: [Wavelet; 3],
    variance: std::sync::OnceLock<crate::variance::SeparableVariance>,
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
        Ok(Self::build(shape, basis.name(), wav, levels, gains))
    }

    /// The plan without gains for the inner levels.
    fn build(
        shape: VolumeShape,
        name: String,
        wav: [Wavelet; 3],
        levels: [usize; 3],
        gains: Vec<f32>,
    ) -> Self {
        let inner = (levels.iter().max().copied().unwrap_or(0) > 1).then(|| {
            let d = shape.dims();
            let sub = VolumeShape {
                depth: d[0] >> levels[0].min(1),
                rows: d[1] >> levels[1].min(1),
                cols: d[2] >> levels[2].min(1),
            };
            let lv = levels.map(|l| l.saturating_sub(1));
            Box::new(Self::build(sub, name.clone(), wav, lv, Vec::new()))
        });
        SeparablePlan {
            shape,
            name,
            filters: [
                AxisFilters::new(wav[0]),
                AxisFilters::new(wav[1]),
                AxisFilters::new(wav[2]),
            ],
            levels,
            gains,
            inner,
            wavelets: wav,
            variance: std::sync::OnceLock::new(),
        }
    }

    /// Scratch of one level: a volume plus 8 values, then (for [`SeparablePlan::fused_level`])
    /// one volume row and the line scratch of the depth axis.
    fn level_scratch(&self) -> usize {
        let [kk, _, cc] = self.shape.dims();
        self.shape.len() + 8 + cc * kk + 2 * kk + 8
    }

    fn scratch_values(&self) -> usize {
        // row operations need n·width ≤ the volume, lines n + 4; then the compact inner volume
        // and its own scratch
        self.level_scratch()
            + self
                .inner
                .as_ref()
                .map_or(0, |i| i.shape.len() + i.scratch_values())
    }

    /// Whether [`SeparablePlan::fused_level`] applies: a first level on every axis, lifting
    /// forms on all of them, the same one on rows and cols.
    fn fusable(&self) -> Option<((f32, f32), (f32, f32))> {
        if self.levels.contains(&0) {
            return None;
        }
        let depth = self.filters[0].lifting?;
        let rows = self.filters[1].lifting?;
        (self.filters[2].lifting == Some(rows)).then_some((depth, rows))
    }

    /// The first level on all three axes (depth, rows, cols; reversed for the inverse) in two
    /// sweeps over the volume instead of five, the per-row work staying in cache: every value
    /// goes through exactly the operations of [`SeparablePlan::level_pass`] with lifting
    /// ([`lifting_lines`] along depth, the Haar step and [`lift_update_row`] along rows, and
    /// [`lifting_rows_into`] along the cols of one row), so the results are identical.
    ///
    /// Forward: (1) each pair of rows 2o, 2o+1 is transformed along depth (in place) and split
    /// into the rows' low and high parts in `scratch`; (2) each low row gets its update, then
    /// both rows o of the low and high halves are transformed along cols into `data`.
    /// Inverse: (1) every row is synthesised along cols into `scratch`; (2) each low row's
    /// update is undone, rows 2o, 2o+1 are synthesised into `data` and then along depth.
    ///
    /// `skip_depth`: the forward depth step was already applied by the caller, or the inverse
    /// one is left to the caller (see [`VolumeTransform::leading_depth_haar`]).
    fn fused_level(
        &self,
        (cd, c): ((f32, f32), (f32, f32)),
        data: &mut [f32],
        scratch: &mut [f32],
        forward: bool,
        skip_depth: bool,
    ) {
        let [kk, rr, cc] = self.shape.dims();
        let row = cc * kk;
        let len = self.shape.len();
        let m = rr / 2;
        let (dst, rest) = scratch.split_at_mut(len);
        let (t0, ls) = rest.split_at_mut(row);
        // the cols of one row: `cc` samples, each the depth run of one pixel
        let cols = Lines {
            n: cc,
            stride: kk,
            width: kk,
            groups: 1,
            group_stride: 0,
        };
        let (dst_lo, dst_hi) = dst.split_at_mut(m * row);
        if forward {
            for o in 0..m {
                // along depth in place: `data` is overwritten by the second sweep anyway
                let (even, odd) = data[2 * o * row..][..2 * row].split_at_mut(row);
                if !skip_depth {
                    lifting_lines(cd, even, kk, cc, kk, ls, true);
                    lifting_lines(cd, odd, kk, cc, kk, ls, true);
                }
                haar_analyse(
                    even,
                    odd,
                    &mut dst_lo[o * row..][..row],
                    &mut dst_hi[o * row..][..row],
                );
            }
            let (data_lo, data_hi) = data.split_at_mut(m * row);
            for o in 0..m {
                let r = update_rows(o, m).map(|j| &dst_hi[j * row..][..row]);
                lift_update_row(t0, &dst_lo[o * row..][..row], r, c, 1.0);
                lifting_rows_into(c, t0, &mut data_lo[o * row..][..row], cols, true);
                // (the forward pass leaves its source unchanged)
                let hi = &mut dst_hi[o * row..][..row];
                lifting_rows_into(c, hi, &mut data_hi[o * row..][..row], cols, true);
            }
        } else {
            for (src, out) in data.chunks_exact_mut(row).zip(
                dst_lo
                    .chunks_exact_mut(row)
                    .chain(dst_hi.chunks_exact_mut(row)),
            ) {
                lifting_rows_into(c, src, out, cols, false);
            }
            for o in 0..m {
                let r = update_rows(o, m).map(|j| &dst_hi[j * row..][..row]);
                lift_update_row(t0, &dst_lo[o * row..][..row], r, c, -1.0);
                let (even, odd) = data[2 * o * row..][..2 * row].split_at_mut(row);
                haar_synthesise(t0, &dst_hi[o * row..][..row], even, odd);
                if !skip_depth {
                    lifting_lines(cd, even, kk, cc, kk, ls, false);
                    lifting_lines(cd, odd, kk, cc, kk, ls, false);
                }
            }
        }
    }

    /// Level 1 of this plan: [`SeparablePlan::fused_level`] where it applies, else
    /// [`SeparablePlan::level_pass`].
    /// `skip_depth`: see [`SeparablePlan::fused_level`] (only with [`Self::leading_haar`]).
    fn first_level(&self, data: &mut [f32], scratch: &mut [f32], forward: bool, skip_depth: bool) {
        if let Some(c) = self.fusable() {
            self.fused_level(c, data, scratch, forward, skip_depth);
        } else if self.levels.iter().any(|&l| l > 0) {
            self.level_pass(1, self.shape.dims(), data, scratch, forward);
        }
    }

    /// Whether level 1 starts with a plain Haar step along the whole depth (in the fused pass).
    fn leading_haar(&self) -> bool {
        self.fusable().is_some_and(|(cd, _)| cd == (0.0, 0.0))
    }

    fn forward_in(&self, data: &mut [f32], scratch: &mut [f32], skip_depth: bool) {
        let (rows, rest) = scratch.split_at_mut(self.level_scratch());
        self.first_level(data, rows, true, skip_depth);
        if let Some(inner) = &self.inner {
            let (compact, inner_scratch) = rest.split_at_mut(inner.shape.len());
            self.gather(data, compact, inner.shape);
            inner.forward_in(compact, inner_scratch, false);
            self.scatter(compact, data, inner.shape);
        }
    }

    fn inverse_in(&self, data: &mut [f32], scratch: &mut [f32], skip_depth: bool) {
        let (rows, rest) = scratch.split_at_mut(self.level_scratch());
        if let Some(inner) = &self.inner {
            let (compact, inner_scratch) = rest.split_at_mut(inner.shape.len());
            self.gather(data, compact, inner.shape);
            inner.inverse_in(compact, inner_scratch, false);
            self.scatter(compact, data, inner.shape);
        }
        self.first_level(data, rows, false, skip_depth);
    }

    /// Copy the approximation sub-box of `data` into a compact volume of shape `sub`.
    fn gather(&self, data: &[f32], compact: &mut [f32], sub: VolumeShape) {
        let (kk, cc) = (self.shape.depth, self.shape.cols);
        let sd = sub.depth;
        for y in 0..sub.rows {
            let src = data[y * cc * kk..][..sub.cols * kk].chunks_exact(kk);
            let dst = compact[y * sub.cols * sd..][..sub.cols * sd].chunks_exact_mut(sd);
            copy_runs(src, dst, sd);
        }
    }

    /// Inverse of [`SeparablePlan::gather`].
    fn scatter(&self, compact: &[f32], data: &mut [f32], sub: VolumeShape) {
        let (kk, cc) = (self.shape.depth, self.shape.cols);
        let sd = sub.depth;
        for y in 0..sub.rows {
            let src = compact[y * sub.cols * sd..][..sub.cols * sd].chunks_exact(sd);
            let dst = data[y * cc * kk..][..sub.cols * kk].chunks_exact_mut(kk);
            copy_runs(src, dst, sd);
        }
    }
}

/// Copy the first `len` values of every `src` run into the matching `dst` run (runs of the
/// usual lengths as fixed-size moves, not one `memcpy` call each).
fn copy_runs<'a>(
    src: impl Iterator<Item = &'a [f32]>,
    dst: impl Iterator<Item = &'a mut [f32]>,
    len: usize,
) {
    fn fixed<'a, const L: usize>(
        src: impl Iterator<Item = &'a [f32]>,
        dst: impl Iterator<Item = &'a mut [f32]>,
    ) {
        for (d, s) in dst.zip(src) {
            let s: &[f32; L] = s[..L].try_into().expect("L values");
            let d: &mut [f32; L] = (&mut d[..L]).try_into().expect("L values");
            *d = *s;
        }
    }
    match len {
        8 => fixed::<8>(src, dst),
        4 => fixed::<4>(src, dst),
        2 => fixed::<2>(src, dst),
        16 => fixed::<16>(src, dst),
        _ => {
            for (d, s) in dst.zip(src) {
                d[..len].copy_from_slice(&s[..len]);
            }
        }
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
    for y in 0..dims[1] {
        for x in 0..dims[2] {
            for z in 0..dims[0] {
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
        scratch.resize(self.scratch_values(), 0.0);
        self.forward_in(data, scratch, false);
    }

    fn leading_depth_haar(&self) -> bool {
        self.leading_haar()
    }

    fn forward_after_depth_haar_unchecked(&self, data: &mut [f32], scratch: &mut Vec<f32>) {
        scratch.resize(self.scratch_values(), 0.0);
        let skip = self.leading_haar();
        if !skip {
            // not this transform's first step: undone, as the trait's default does
            crate::undo_depth_haar(data, self.shape.depth);
        }
        self.forward_in(data, scratch, skip);
    }

    fn inverse_unchecked(&self, data: &mut [f32], scratch: &mut Vec<f32>) {
        scratch.resize(self.scratch_values(), 0.0);
        self.inverse_in(data, scratch, false);
    }

    fn inverse_before_depth_haar_unchecked(&self, data: &mut [f32], scratch: &mut Vec<f32>) {
        scratch.resize(self.scratch_values(), 0.0);
        let skip = self.leading_haar();
        self.inverse_in(data, scratch, skip);
        if !skip {
            // not this transform's last step: applied, as the trait's default does
            crate::apply_depth_haar(data, self.shape.depth);
        }
    }

    fn noise_gains(&self) -> &[f32] {
        &self.gains
    }

    fn scratch_len(&self) -> usize {
        self.scratch_values()
    }

    fn coefficient_variance(
        &self,
        voxel_variance: &[f32],
        out: &mut [f32],
    ) -> Result<(), BasisError> {
        self.variance
            .get_or_init(|| {
                crate::variance::SeparableVariance::new(self.shape, self.wavelets, self.levels)
            })
            .propagate(voxel_variance, out)
    }
}

impl SeparablePlan {
    /// One level on the sub-box `[dz, dy, dx]` (depth, rows, cols), axes in the order depth,
    /// rows, cols (reversed for the inverse).
    ///
    /// `scratch` holds at least a volume plus 8 values. A lifting pass along rows or cols that
    /// covers the whole volume writes its result into the other of `data` / `scratch` (no copy
    /// back); the result is copied back to `data` only if it ends in `scratch`, or before a pass
    /// that works in place.
    fn level_pass(
        &self,
        l: usize,
        [dz, dy, dx]: [usize; 3],
        data: &mut [f32],
        scratch: &mut [f32],
        forward: bool,
    ) {
        let [kk, _, cc] = self.shape.dims();
        let len = self.shape.len();
        let row = cc * kk; // stride between rows
        let axes: [usize; 3] = if forward { [0, 1, 2] } else { [2, 1, 0] };
        // whether the current values are in scratch[..len] rather than in data
        let mut in_scratch = false;
        for a in axes {
            if l > self.levels[a] {
                continue;
            }
            let f = &self.filters[a];
            let lines = match a {
                0 => {
                    if in_scratch {
                        data.copy_from_slice(&scratch[..len]);
                        in_scratch = false;
                    }
                    // depth: contiguous lines of dz values, one per (row, col) of the sub-box
                    for y in 0..dy {
                        let slab = &mut data[y * row..];
                        line_pass(f, slab, dz, dx, kk, scratch, forward);
                    }
                    continue;
                }
                // rows: each sample is the run of (col, depth) values of one row
                1 if dz == kk => Lines {
                    n: dy,
                    stride: row,
                    width: dx * kk,
                    groups: 1,
                    group_stride: 0,
                },
                1 => Lines {
                    n: dy,
                    stride: row,
                    width: dz,
                    groups: dx,
                    group_stride: kk,
                },
                // cols: each sample is the depth run at one (row, col)
                _ => Lines {
                    n: dx,
                    stride: kk,
                    width: dz,
                    groups: dy,
                    group_stride: row,
                },
            };
            let packed = lines.stride == lines.width;
            let whole = if lines.groups == 1 {
                lines.n * lines.width == len
            } else {
                lines.group_stride == lines.n * lines.width
                    && lines.groups * lines.group_stride == len
            };
            match f.lifting {
                Some(c) if packed && whole => {
                    let other = &mut scratch[..len];
                    if in_scratch {
                        lifting_rows_into(c, other, data, lines, forward);
                    } else {
                        lifting_rows_into(c, data, other, lines, forward);
                    }
                    in_scratch = !in_scratch;
                }
                _ => {
                    if in_scratch {
                        data.copy_from_slice(&scratch[..len]);
                        in_scratch = false;
                    }
                    row_pass(f, data, lines, scratch, forward);
                }
            }
        }
        if in_scratch {
            data.copy_from_slice(&scratch[..len]);
        }
    }
}

fn row_pass(f: &AxisFilters, data: &mut [f32], lines: Lines, scratch: &mut [f32], forward: bool) {
    if forward {
        analyze_rows(f, data, lines, scratch)
    } else {
        synthesize_rows(f, data, lines, scratch)
    }
}

/// A transform level along contiguous lines: lifting when the wavelet has a lifting form, else
/// the filter bank one line at a time (as rows of width 1).
fn line_pass(
    f: &AxisFilters,
    data: &mut [f32],
    n: usize,
    lines: usize,
    stride: usize,
    scratch: &mut [f32],
    forward: bool,
) {
    match f.lifting {
        Some(c) => lifting_lines(c, data, n, lines, stride, scratch, forward),
        None => {
            for j in 0..lines {
                let l = Lines {
                    n,
                    stride: 1,
                    width: 1,
                    groups: 1,
                    group_stride: 0,
                };
                row_pass(f, &mut data[j * stride..], l, scratch, forward);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fused_first_level_equals_the_level_pass() {
        // the default geometry, a small one (periodic wrap on every update row) and a lifting
        // wavelet along depth too
        let cases = [
            (Wavelet::Bior15, Wavelet::Haar, [16, 48, 48]),
            (Wavelet::Bior15, Wavelet::Haar, [4, 6, 8]),
            (Wavelet::Haar, Wavelet::Haar, [8, 12, 4]),
            (Wavelet::Bior15, Wavelet::Bior15, [8, 16, 20]),
        ];
        for (spatial, depth, [dz, dy, dx]) in cases {
            let basis = SeparableWavelet {
                spatial,
                depth,
                levels: 1,
                depth_levels: 1,
            };
            let shape = VolumeShape {
                depth: dz,
                rows: dy,
                cols: dx,
            };
            let plan = SeparablePlan::new(&basis, shape).unwrap();
            let c = plan.fusable().expect("lifting on every axis");
            let v: Vec<f32> = (0..shape.len())
                .map(|i| ((i * 37 + 11) % 101) as f32 * 0.173 - 4.0)
                .collect();
            let mut scratch = vec![0f32; plan.scratch_values()];
            for forward in [true, false] {
                let (mut fused, mut plain) = (v.clone(), v.clone());
                plan.fused_level(c, &mut fused, &mut scratch, forward, false);
                plan.level_pass(1, shape.dims(), &mut plain, &mut scratch, forward);
                assert_eq!(
                    fused, plain,
                    "{spatial:?} {depth:?} {shape} forward {forward}"
                );
            }
        }
    }
}
