//! Stages 3–4 of the filter of §2.1 (G-BM3D) on the filter's side: the hard threshold at
//! α·σ̂·(subband noise gain), or α times each coefficient's own σ with a per-pixel noise model, is
//! `VolumeTransform::shrink` of `tetrad-bases`, called by the translation pass with the
//! coefficients' noise (`CoefficientNoise`); cycle spinning is done here: the filtered volume of
//! the (1, 1, 1)-shifted pass is un-shifted and averaged with the plain one, then clipped to ≥ 0
//! (switchable), one pixel's depth run at a time as aggregation reads it
//! ([`unshift_average_pixel`]).

#[cfg(test)]
use tetrad_bases::VolumeShape;

/// `est = (est + unshift(c)) / 2`, where `c` is a volume shifted by (1, 1, 1) (what aggregation
/// does per group, as a whole-volume pass).
#[cfg(test)]
fn average_unshifted(est: &mut [f32], c: &[f32], shape: VolumeShape) {
    let [k, h, w] = shape.dims();
    for y in 0..h {
        let ys = (y + 1) % h;
        for x in 0..w {
            let xs = (x + 1) % w;
            let e = &mut est[(y * w + x) * k..(y * w + x + 1) * k];
            let s = &c[(ys * w + xs) * k..(ys * w + xs + 1) * k];
            let mut out = vec![0f32; k];
            unshift_average_pixel(e, s, false, &mut out);
            e.copy_from_slice(&out);
        }
    }
}

/// One pixel's depth run of the filtered estimate: `out = (e + unshift(s)) / 2` (`s` the run
/// of the (1, 1, 1)-shifted volume at the pixel (y + 1, x + 1), whose depth index is one
/// ahead), then clipped to ≥ 0 if `clip`.
#[inline(always)]
pub(crate) fn unshift_average_pixel(e: &[f32], s: &[f32], clip: bool, out: &mut [f32]) {
    let k = e.len();
    for ((o, ez), sz) in out[..k - 1].iter_mut().zip(&e[..k - 1]).zip(&s[1..]) {
        *o = (*ez + sz) * 0.5;
    }
    out[k - 1] = (e[k - 1] + s[0]) * 0.5;
    if clip {
        for o in out.iter_mut() {
            *o = o.max(0.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filter::assembly::{Grid, assemble_generic, roll2_into, tests::index};
    use crate::matching::Matches;

    #[test]
    fn cycle_spin_assembly_and_unshift_are_inverse() {
        // a fake one-tile frame: the volume of shift 1 averaged back onto shift 0 is unchanged
        let (h, w, n, k) = (8, 8, 8, 4);
        let g: Vec<f32> = (0..h * w).map(|i| i as f32).collect();
        let m = Matches {
            k,
            tiles: (1, 1),
            positions: vec![(0, 0), (1, 2), (3, 5), (7, 7)],
        };
        let shape = VolumeShape {
            depth: k,
            rows: h,
            cols: w,
        };
        let mut v0 = vec![0f32; shape.len()];
        let mut v1 = vec![0f32; shape.len()];
        let grid = Grid { h, w, n, k };
        let bi = index(&m, grid);
        let mut idx = Default::default();
        assemble_generic(&g, grid, &m, &bi, &mut v0, 0, &mut idx);
        assemble_generic(&g, grid, &m, &bi, &mut v1, 1, &mut idx);
        assert_ne!(v0, v1);
        // voxel (z, y, x) of the plain volume sits at (z+1, y+1, x+1) in the shifted one
        assert_eq!(v1[(w + 1) * k + 1], v0[0]);
        let mut e = v0.clone();
        average_unshifted(&mut e, &v1, shape);
        assert_eq!(e, v0);
        let (mut r, mut back) = (Vec::new(), Vec::new());
        roll2_into(&g, h, w, 3, 5, &mut r);
        roll2_into(&r, h, w, h - 3, w - 5, &mut back);
        assert_eq!(back, g);
        assert_eq!(r[0], g[3 * w + 5]);
    }
}
