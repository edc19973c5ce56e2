//! The direct path of block matching: the inner products of a reference block with every
//! candidate of its search window, as sliding inner products register-blocked over 32 and 8
//! window columns (and two or four window rows), each accumulated from 0 by fused multiply-adds
//! in the order of [`direct_dot`]. The kernel is chosen once per matcher ([`InnerKernel`]);
//! the AVX-512 one lives in `x86.rs`.

/// The inner-product kernel of a matcher, chosen when it is planned.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum InnerKernel {
    /// 8×8 blocks with the AVX-512F kernel (CPUs that have it, detected at planning).
    #[cfg(target_arch = "x86_64")]
    Avx512Block8,
    /// 8×8 blocks, portable code with the block size fixed at compile time.
    Block8,
    /// Any block size, given at run time.
    Generic,
}

impl InnerKernel {
    /// The kernel for `block`×`block` blocks on this CPU.
    pub(crate) fn for_block(block: usize) -> Self {
        if block != 8 {
            return InnerKernel::Generic;
        }
        #[cfg(target_arch = "x86_64")]
        if super::has_avx512() {
            return InnerKernel::Avx512Block8;
        }
        InnerKernel::Block8
    }
}

/// The candidates of one reference tile: `my × mx` top-left positions from row `py`, col `px`
/// of the extended frame `ext` (rows `ew` long).
#[derive(Clone, Copy)]
pub(super) struct Window<'a> {
    pub(super) ext: &'a [f32],
    pub(super) ew: usize,
    pub(super) py: usize,
    pub(super) px: usize,
    pub(super) my: usize,
    pub(super) mx: usize,
}

/// `ip[i][j] = Σ_a Σ_b r[a][b] · ext[py+i+a][px+j+b]` for the `n × n` reference `r` and every
/// candidate of `win`, accumulated from 0 in the order a, b (the per-element order of
/// [`direct_dot`]), with the planned `kernel`.
pub(super) fn inner_products(
    kernel: InnerKernel,
    r: &[f32],
    n: usize,
    win: Window<'_>,
    ip: &mut [f32],
) {
    match kernel {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Avx512Block8` is chosen only when the CPU supports AVX-512F
        // (`InnerKernel::for_block`), the only requirement of the `target_feature` function;
        // it is otherwise safe code (bounds-checked slices).
        InnerKernel::Avx512Block8 => unsafe { super::x86::inner_products_8_avx512(r, win, ip) },
        // the default block size gets constant loop bounds (fully unrolled tap loop)
        InnerKernel::Block8 => inner_products_impl::<8, false>(r, 8, win, ip),
        InnerKernel::Generic => inner_products_impl::<0, false>(r, n, win, ip),
    }
}

/// [`inner_products`] with the block size `N` fixed at compile time (`N` = 0: `n` given at run
/// time); `QUAD`: blocks of four window rows first (for 512-bit vectors).
#[inline(always)]
pub(super) fn inner_products_impl<const N: usize, const QUAD: bool>(
    r: &[f32],
    n: usize,
    win: Window<'_>,
    ip: &mut [f32],
) {
    let Window {
        ext,
        ew,
        py,
        px,
        my,
        mx,
    } = win;
    let n = if N > 0 { N } else { n };
    let mut i = 0;
    // whole window rows of 32-column blocks, four rows at a time
    if QUAD && mx.is_multiple_of(32) {
        while i + 4 <= my {
            for j0 in (0..mx).step_by(32) {
                let (o0, rest) = ip[i * mx..].split_at_mut(mx);
                let (o1, rest) = rest.split_at_mut(mx);
                let (o2, o3) = rest.split_at_mut(mx);
                let outs = [&mut o0[j0..], &mut o1[j0..], &mut o2[j0..], &mut o3[j0..]];
                dot_block4::<32>(r, n, ext, ew, py + i, px + j0, outs);
            }
            i += 4;
        }
    }
    // two rows at a time: 8 independent FMA chains hide the FMA latency
    while i + 2 <= my {
        let mut j0 = 0;
        while j0 + 32 <= mx {
            let (o0, o1) = ip[i * mx..].split_at_mut(mx);
            let outs = [&mut o0[j0..], &mut o1[j0..]];
            dot_block2::<32>(r, n, ext, ew, py + i, px + j0, outs);
            j0 += 32;
        }
        for ii in i..i + 2 {
            let mut j = j0;
            while j + 8 <= mx {
                dot_block::<8>(r, n, ext, ew, py + ii, px + j, &mut ip[ii * mx + j..]);
                j += 8;
            }
            for jj in j..mx {
                ip[ii * mx + jj] = direct_dot(r, n, ext, ew, py + ii, px + jj);
            }
        }
        i += 2;
    }
    for ii in i..my {
        let mut j = 0;
        while j + 8 <= mx {
            dot_block::<8>(r, n, ext, ew, py + ii, px + j, &mut ip[ii * mx + j..]);
            j += 8;
        }
        for jj in j..mx {
            ip[ii * mx + jj] = direct_dot(r, n, ext, ew, py + ii, px + jj);
        }
    }
}

/// [`dot_block`] for two consecutive window rows at once (same per-element arithmetic).
#[inline(always)]
fn dot_block2<const L: usize>(
    r: &[f32],
    n: usize,
    ext: &[f32],
    ew: usize,
    y: usize,
    x: usize,
    [out0, out1]: [&mut [f32]; 2],
) {
    let mut acc0 = [0f32; L];
    let mut acc1 = [0f32; L];
    for a in 0..n {
        // slices of exactly the length read: the per-tap bounds checks fold away
        let ra = &r[a * n..(a + 1) * n];
        let row0 = &ext[(y + a) * ew + x..][..L + n - 1];
        let row1 = &ext[(y + 1 + a) * ew + x..][..L + n - 1];
        for (b, &c) in ra.iter().enumerate() {
            let e0: &[f32; L] = row0[b..b + L].try_into().expect("L values");
            let e1: &[f32; L] = row1[b..b + L].try_into().expect("L values");
            for l in 0..L {
                acc0[l] = c.mul_add(e0[l], acc0[l]);
                acc1[l] = c.mul_add(e1[l], acc1[l]);
            }
        }
    }
    out0[..L].copy_from_slice(&acc0);
    out1[..L].copy_from_slice(&acc1);
}

/// [`dot_block`] for four consecutive window rows at once (same per-element arithmetic).
#[inline(always)]
fn dot_block4<const L: usize>(
    r: &[f32],
    n: usize,
    ext: &[f32],
    ew: usize,
    y: usize,
    x: usize,
    out: [&mut [f32]; 4],
) {
    let (mut acc0, mut acc1, mut acc2, mut acc3) = ([0f32; L], [0f32; L], [0f32; L], [0f32; L]);
    for a in 0..n {
        let ra = &r[a * n..(a + 1) * n];
        let row0 = &ext[(y + a) * ew + x..][..L + n - 1];
        let row1 = &ext[(y + 1 + a) * ew + x..][..L + n - 1];
        let row2 = &ext[(y + 2 + a) * ew + x..][..L + n - 1];
        let row3 = &ext[(y + 3 + a) * ew + x..][..L + n - 1];
        for (b, &c) in ra.iter().enumerate() {
            let e0: &[f32; L] = row0[b..b + L].try_into().expect("L values");
            let e1: &[f32; L] = row1[b..b + L].try_into().expect("L values");
            let e2: &[f32; L] = row2[b..b + L].try_into().expect("L values");
            let e3: &[f32; L] = row3[b..b + L].try_into().expect("L values");
            for l in 0..L {
                acc0[l] = c.mul_add(e0[l], acc0[l]);
                acc1[l] = c.mul_add(e1[l], acc1[l]);
                acc2[l] = c.mul_add(e2[l], acc2[l]);
                acc3[l] = c.mul_add(e3[l], acc3[l]);
            }
        }
    }
    let [o0, o1, o2, o3] = out;
    o0[..L].copy_from_slice(&acc0);
    o1[..L].copy_from_slice(&acc1);
    o2[..L].copy_from_slice(&acc2);
    o3[..L].copy_from_slice(&acc3);
}

/// `L` consecutive inner products held in registers (independent accumulation chains).
#[inline(always)]
fn dot_block<const L: usize>(
    r: &[f32],
    n: usize,
    ext: &[f32],
    ew: usize,
    y: usize,
    x: usize,
    out: &mut [f32],
) {
    let mut acc = [0f32; L];
    for a in 0..n {
        let ra = &r[a * n..(a + 1) * n];
        let row = &ext[(y + a) * ew + x..][..L + n - 1];
        for (b, &c) in ra.iter().enumerate() {
            let e: &[f32; L] = row[b..b + L].try_into().expect("L values");
            for l in 0..L {
                acc[l] = c.mul_add(e[l], acc[l]);
            }
        }
    }
    out[..L].copy_from_slice(&acc);
}

/// One inner product with exactly the arithmetic of [`inner_products`].
pub(super) fn direct_dot(r: &[f32], n: usize, ext: &[f32], ew: usize, y: usize, x: usize) -> f32 {
    let mut s = 0f32;
    for a in 0..n {
        for b in 0..n {
            s = r[a * n + b].mul_add(ext[(y + a) * ew + x + b], s);
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inner_product_kernels_agree_bit_for_bit() {
        // the planned kernel (AVX-512 where the CPU has it), the four-row blocking
        // and the two-row one, against the scalar reference, on a window of 32 × 32 and 5 × 13
        let (n, ew) = (8, 64 + 8 + 16);
        let ext: Vec<f32> = (0..ew * ew)
            .map(|i| ((i * 7919) % 1013) as f32 * 0.0137 - 5.0)
            .collect();
        let r: Vec<f32> = (0..n * n)
            .map(|i| ((i * 31) % 17) as f32 * 0.21 - 1.3)
            .collect();
        for (my, mx) in [(32, 32), (5, 13), (13, 64), (8, 32)] {
            let mut reference = vec![0f32; my * mx];
            for i in 0..my {
                for j in 0..mx {
                    reference[i * mx + j] = direct_dot(&r, n, &ext, ew, 3 + i, 5 + j);
                }
            }
            let win = Window {
                ext: &ext,
                ew,
                py: 3,
                px: 5,
                my,
                mx,
            };
            let mut a = vec![0f32; my * mx];
            inner_products(InnerKernel::for_block(n), &r, n, win, &mut a);
            let mut b = vec![0f32; my * mx];
            inner_products_impl::<8, false>(&r, n, win, &mut b);
            let mut c = vec![0f32; my * mx];
            inner_products_impl::<8, true>(&r, n, win, &mut c);
            let mut d = vec![0f32; my * mx];
            inner_products_impl::<0, false>(&r, n, win, &mut d);
            assert_eq!(a, reference);
            assert_eq!(b, reference);
            assert_eq!(c, reference);
            assert_eq!(d, reference);
        }
    }
}
