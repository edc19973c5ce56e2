//! Training of learned bases from (noiseless) frames.
//!
//! * [`extract_tiles`]: the N×N tiles the filter uses — the tile grid of every frame translation
//!   (0, N/4, N/2 by default), periodic, each frame first scaled to unit mean so that every
//!   magnitude weighs the same — with the class key of each tile ([`TileClasses`]).
//! * [`fit_pca`]: an orthonormal tile basis per class. The filter transforms raw (not
//!   mean-removed) tiles, so the basis is the eigenbasis of the tiles' *second-moment* matrix
//!   (BM3D-SAPCA's choice). The leading `components` eigenvectors come from linfa-reduction's PCA
//!   (LOBPCG truncated SVD) fitted on the symmetrised set {x, −x}, whose mean is exactly zero, so
//!   linfa's centred PCA is the uncentred one; the basis is completed to N² atoms by the
//!   eigenvectors of the second-moment matrix restricted to the orthogonal complement (faer,
//!   sequential). [`pca_faer`] computes the same leading atoms with a faer SVD (cross-check).
//! * [`ksvd`]: a K-SVD dictionary (Aharon, Elad & Bruckstein 2006) initialised with the
//!   overcomplete DCT, sparse coding by OMP with at most `sparsity` atoms, atom updates by a
//!   rank-1 SVD (power iteration) of the restricted residual, unused atoms replaced by the
//!   worst-represented tiles.
//! * [`learn_unitary`]: a learned orthonormal transform (Ravishankar & Bresler 2015): alternate
//!   exact sparse coding `Z = H_s(W X)` and the Procrustes update `W = V Uᵀ` from the SVD of
//!   `X Zᵀ`, started from the PCA basis.
//!
//! All of it is deterministic for a seed and independent of the thread count. These are the
//! kernels; the entry points are the checked parameters of [`super::fit`].

use faer::linalg::evd::{self, ComputeEigenvectors};
use faer::{Mat, Par};
use linfa::DatasetBase;
use linfa::traits::Fit;
use linfa_reduction::Pca;
use ndarray::Array2;

use crate::BasisError;
pub use crate::learned::fit::KsvdParams;
use crate::learned::tile::TileClasses;

/// Tiles for training, `[count][N²]`, with their class keys.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TrainingTiles {
    /// Tile size N.
    pub block: usize,
    /// Tiles, row-major N×N each, concatenated.
    pub tiles: Vec<f32>,
    /// Class key of each tile.
    pub keys: Vec<(usize, usize)>,
}

impl TrainingTiles {
    /// Number of tiles.
    pub fn len(&self) -> usize {
        self.keys.len()
    }
    /// Whether there is no tile.
    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }
    /// N².
    pub fn dim(&self) -> usize {
        self.block * self.block
    }
    /// The tiles of one class key.
    pub fn class(&self, key: (usize, usize)) -> Vec<f32> {
        let d = self.dim();
        self.keys
            .iter()
            .enumerate()
            .filter(|(_, k)| **k == key)
            .flat_map(|(i, _)| self.tiles[i * d..(i + 1) * d].iter().copied())
            .collect()
    }
    /// Distinct class keys in first-seen order.
    pub fn class_keys(&self) -> Vec<(usize, usize)> {
        let mut out: Vec<(usize, usize)> = Vec::new();
        for k in &self.keys {
            if !out.contains(k) {
                out.push(*k);
            }
        }
        out
    }
}

/// Extract the filter's tiles from `frames` (`count` frames of `rows × cols`, concatenated):
/// for every translation `t` in `shifts`, the tiles with top-left pixels `(i·N + t, j·N + t)`,
/// periodic. With `normalise`, each frame is first divided by its mean (frames with mean ≤ 0 are
/// skipped).
pub fn extract_tiles(
    frames: &[f32],
    (rows, cols): (usize, usize),
    block: usize,
    shifts: &[usize],
    classes: TileClasses,
    normalise: bool,
) -> Result<TrainingTiles, BasisError> {
    let n = block;
    let px = rows * cols;
    if n == 0
        || !rows.is_multiple_of(n)
        || !cols.is_multiple_of(n)
        || px == 0
        || !frames.len().is_multiple_of(px)
    {
        return Err(BasisError::Mismatch(format!(
            "frames of {rows}x{cols} ({} values) cannot be cut into {n}x{n} tiles",
            frames.len()
        )));
    }
    if let Some(i) = frames.iter().position(|v| !v.is_finite()) {
        return Err(BasisError::Mismatch(format!(
            "training frame {} has a non-finite pixel at ({}, {})",
            i / px,
            (i % px) / cols,
            i % cols
        )));
    }
    let mut out = TrainingTiles {
        block,
        ..Default::default()
    };
    for f in frames.chunks_exact(px) {
        let scale = if normalise {
            let mean = f.iter().map(|&v| f64::from(v)).sum::<f64>() / px as f64;
            if mean <= 0.0 {
                continue;
            }
            (1.0 / mean) as f32
        } else {
            1.0
        };
        for &t in shifts {
            for ty in 0..rows / n {
                for tx in 0..cols / n {
                    let (y0, x0) = (ty * n + t, tx * n + t);
                    for a in 0..n {
                        for b in 0..n {
                            out.tiles
                                .push(f[((y0 + a) % rows) * cols + (x0 + b) % cols] * scale);
                        }
                    }
                    out.keys
                        .push(classes.key((y0 % rows, x0 % cols), (rows, cols)));
                }
            }
        }
    }
    Ok(out)
}

/// Symmetric eigen-decomposition (faer, sequential): eigenvalues ascending, eigenvectors as the
/// columns of a row-major `n × n` matrix.
pub(crate) fn symmetric_eigen(a: &[f64], n: usize) -> Result<(Vec<f64>, Vec<f64>), BasisError> {
    let m = Mat::<f64>::from_fn(n, n, |i, j| a[i * n + j]);
    let mut s = faer::diag::Diag::<f64>::zeros(n);
    let mut u = Mat::<f64>::zeros(n, n);
    let par = Par::Seq;
    let req =
        evd::self_adjoint_evd_scratch::<f64>(n, ComputeEigenvectors::Yes, par, Default::default());
    let mut buf = faer::dyn_stack::MemBuffer::new(req);
    let stack = faer::dyn_stack::MemStack::new(&mut buf);
    evd::self_adjoint_evd(
        m.as_ref(),
        s.as_mut(),
        Some(u.as_mut()),
        par,
        stack,
        Default::default(),
    )
    .map_err(|e| BasisError::Mismatch(format!("eigen-decomposition failed: {e:?}")))?;
    Ok((
        (0..n).map(|i| s[i]).collect(),
        (0..n * n).map(|k| u[(k / n, k % n)]).collect(),
    ))
}

/// Thin SVD `(U, V)` of a square matrix (faer, sequential: the same bits at any thread count).
fn svd_seq(a: &Mat<f64>) -> Result<(Mat<f64>, Mat<f64>), BasisError> {
    use faer::linalg::svd::{self, ComputeSvdVectors};
    let n = a.nrows();
    let mut s = faer::diag::Diag::<f64>::zeros(n);
    let mut u = Mat::<f64>::zeros(n, n);
    let mut v = Mat::<f64>::zeros(n, n);
    let req = svd::svd_scratch::<f64>(
        n,
        n,
        ComputeSvdVectors::Thin,
        ComputeSvdVectors::Thin,
        Par::Seq,
        Default::default(),
    );
    let mut buf = faer::dyn_stack::MemBuffer::new(req);
    let stack = faer::dyn_stack::MemStack::new(&mut buf);
    svd::svd(
        a.as_ref(),
        s.as_mut(),
        Some(u.as_mut()),
        Some(v.as_mut()),
        Par::Seq,
        stack,
        Default::default(),
    )
    .map_err(|e| BasisError::Mismatch(format!("faer SVD failed: {e:?}")))?;
    Ok((u, v))
}

/// Second-moment matrix `XᵀX / count` of `count` rows of `dim` values.
fn second_moment(x: &[f32], dim: usize) -> Vec<f64> {
    let count = x.len() / dim;
    let mut m = vec![0f64; dim * dim];
    for row in x.chunks_exact(dim) {
        for i in 0..dim {
            let ri = f64::from(row[i]);
            for j in 0..=i {
                m[i * dim + j] += ri * f64::from(row[j]);
            }
        }
    }
    for i in 0..dim {
        for j in 0..=i {
            let v = m[i * dim + j] / count.max(1) as f64;
            m[i * dim + j] = v;
            m[j * dim + i] = v;
        }
    }
    m
}

/// Fix the sign of an atom: its largest-magnitude entry positive (a canonical, reproducible
/// choice).
fn canonical_sign(v: &mut [f64]) {
    let i = v
        .iter()
        .enumerate()
        .fold(0, |b, (i, x)| if x.abs() > v[b].abs() { i } else { b });
    if v[i] < 0.0 {
        v.iter_mut().for_each(|x| *x = -*x);
    }
}

/// Whether LOBPCG can be trusted with `k` components: the second-moment matrix must have at
/// least `k + 1` eigenvalues clearly above zero (degenerate classes — e.g. tiles of the dark
/// inter-pupil background — go to the faer eigenbasis).
fn linfa_can_fit(m: &[f64], dim: usize, k: usize) -> Result<bool, BasisError> {
    let (vals, _) = symmetric_eigen(m, dim)?;
    let top = vals.iter().copied().fold(0f64, f64::max);
    if !top.is_finite() || top <= 0.0 {
        return Ok(false);
    }
    let significant = vals.iter().filter(|&&v| v > 1e-8 * top).count();
    Ok(significant > k)
}

/// An orthonormal PCA basis of `tiles` (`[count][dim]`): `dim` atoms `[dim][dim]` by decreasing
/// second moment, and each atom's mean squared coefficient. The first `components` atoms come
/// from linfa-reduction (see the module docs), the rest complete the basis. A class whose
/// second-moment matrix has rank ≤ `components` (LOBPCG breaks down there) gets its whole basis
/// from the faer eigen-decomposition.
pub fn fit_pca(
    tiles: &[f32],
    dim: usize,
    components: usize,
) -> Result<(Vec<f32>, Vec<f32>), BasisError> {
    let count = tiles.len() / dim.max(1);
    if dim == 0 || count < 2 {
        return Err(BasisError::Mismatch(format!(
            "PCA needs at least 2 tiles, got {count}"
        )));
    }
    let k = components.clamp(1, dim);
    let m = second_moment(tiles, dim);
    let mut atoms: Vec<Vec<f64>> = Vec::with_capacity(dim);
    if linfa_can_fit(&m, dim, k)? {
        // {x} ∪ {−x}: zero mean, covariance = the second-moment matrix
        let sym = Array2::from_shape_fn((2 * count, dim), |(r, c)| {
            let v = f64::from(tiles[(r % count) * dim + c]);
            if r < count { v } else { -v }
        });
        let ds = DatasetBase::from(sym);
        // linfa-linalg's LOBPCG panics on some degenerate inputs instead of returning an error;
        // a panic or an error leaves the class to the faer eigenbasis below
        // (the panic message is silenced while it runs: the panic hook is process-wide)
        let hook = std::panic::take_hook();
        std::panic::set_hook(Box::new(|_| {}));
        let fitted =
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| Pca::params(k).fit(&ds)));
        std::panic::set_hook(hook);
        if let Ok(Ok(pca)) = fitted {
            let comps = pca.components();
            for r in 0..comps.nrows().min(k) {
                let mut v: Vec<f64> = comps.row(r).to_vec();
                if v.iter().any(|x| !x.is_finite()) {
                    break;
                }
                // re-orthonormalise against the previous atoms (LOBPCG tolerance)
                for a in &atoms {
                    let d: f64 = a.iter().zip(&v).map(|(x, y)| x * y).sum();
                    v.iter_mut().zip(a).for_each(|(y, x)| *y -= d * x);
                }
                let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
                if norm < 1e-6 {
                    break;
                }
                v.iter_mut().for_each(|x| *x /= norm);
                canonical_sign(&mut v);
                atoms.push(v);
            }
        }
    }
    // completion: eigenvectors of Q M Q, Q = I − Σ aaᵀ, keeping those orthogonal to the atoms
    if atoms.len() < dim {
        let mut q = vec![0f64; dim * dim];
        for i in 0..dim {
            q[i * dim + i] = 1.0;
        }
        for a in &atoms {
            for i in 0..dim {
                for j in 0..dim {
                    q[i * dim + j] -= a[i] * a[j];
                }
            }
        }
        let mut qm = vec![0f64; dim * dim];
        for i in 0..dim {
            for j in 0..dim {
                qm[i * dim + j] = (0..dim).map(|l| q[i * dim + l] * m[l * dim + j]).sum();
            }
        }
        let mut qmq = vec![0f64; dim * dim];
        for i in 0..dim {
            for j in 0..dim {
                qmq[i * dim + j] = (0..dim).map(|l| qm[i * dim + l] * q[l * dim + j]).sum();
            }
        }
        // symmetrise against rounding, and lift the kept subspace (eigenvalue +big) out of the way
        for i in 0..dim {
            for j in 0..i {
                let v = 0.5 * (qmq[i * dim + j] + qmq[j * dim + i]);
                qmq[i * dim + j] = v;
                qmq[j * dim + i] = v;
            }
        }
        let (_, vecs) = symmetric_eigen(&qmq, dim)?;
        // columns by decreasing eigenvalue; skip directions inside the span of the atoms
        for c in (0..dim).rev() {
            if atoms.len() == dim {
                break;
            }
            let mut v: Vec<f64> = (0..dim).map(|r| vecs[r * dim + c]).collect();
            for _ in 0..2 {
                for a in &atoms {
                    let d: f64 = a.iter().zip(&v).map(|(x, y)| x * y).sum();
                    v.iter_mut().zip(a).for_each(|(y, x)| *y -= d * x);
                }
            }
            let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            if norm < 0.5 {
                continue;
            }
            v.iter_mut().for_each(|x| *x /= norm);
            canonical_sign(&mut v);
            atoms.push(v);
        }
    }
    if atoms.len() != dim {
        return Err(BasisError::Mismatch(format!(
            "could not complete the PCA basis ({} of {dim} atoms)",
            atoms.len()
        )));
    }
    let energy = atoms
        .iter()
        .map(|a| {
            let mut e = 0f64;
            for i in 0..dim {
                for j in 0..dim {
                    e += a[i] * m[i * dim + j] * a[j];
                }
            }
            e as f32
        })
        .collect();
    Ok((
        atoms.into_iter().flatten().map(|x| x as f32).collect(),
        energy,
    ))
}

/// The leading `components` second-moment eigenvectors of `tiles` from a faer thin SVD of the
/// tile matrix (rows = tiles), with their mean squared coefficients `s²/count`: the independent
/// cross-check of [`fit_pca`].
pub fn pca_faer(
    tiles: &[f32],
    dim: usize,
    components: usize,
) -> Result<(Vec<f32>, Vec<f32>), BasisError> {
    let count = tiles.len() / dim.max(1);
    let x = Mat::<f64>::from_fn(count, dim, |r, c| f64::from(tiles[r * dim + c]));
    let svd = x
        .thin_svd()
        .map_err(|e| BasisError::Mismatch(format!("faer SVD failed: {e:?}")))?;
    let (v, s) = (svd.V(), svd.S());
    let k = components.min(dim);
    let mut atoms = Vec::with_capacity(k * dim);
    let mut energy = Vec::with_capacity(k);
    for c in 0..k {
        let mut a: Vec<f64> = (0..dim).map(|r| v[(r, c)]).collect();
        canonical_sign(&mut a);
        atoms.extend(a.iter().map(|&x| x as f32));
        let sv = s.column_vector()[c];
        energy.push((sv * sv / count as f64) as f32);
    }
    Ok((atoms, energy))
}

/// The overcomplete separable DCT dictionary (`atoms ≥ N²`, rounded to a square): Elad & Aharon's
/// initialisation. Atoms unit norm, `[atoms][N²]`.
pub fn overcomplete_dct(block: usize, atoms: usize) -> Vec<f32> {
    let p = (atoms as f64).sqrt().ceil().max(block as f64) as usize;
    let mut d1 = vec![0f64; block * p];
    for k in 0..p {
        for x in 0..block {
            d1[x * p + k] = (std::f64::consts::PI * x as f64 * k as f64 / p as f64).cos();
        }
        if k > 0 {
            let mean = (0..block).map(|x| d1[x * p + k]).sum::<f64>() / block as f64;
            for x in 0..block {
                d1[x * p + k] -= mean;
            }
        }
    }
    let mut out = Vec::with_capacity(p * p * block * block);
    for ky in 0..p {
        for kx in 0..p {
            let mut a: Vec<f64> = (0..block * block)
                .map(|i| d1[(i / block) * p + ky] * d1[(i % block) * p + kx])
                .collect();
            let norm = a.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-12);
            a.iter_mut().for_each(|v| *v /= norm);
            out.extend(a.iter().map(|&v| v as f32));
        }
    }
    out.truncate(atoms.max(1) * block * block);
    out
}

/// Train a K-SVD dictionary on `tiles` (`[count][N²]`). `progress(iteration)` is called after
/// each iteration. Returns the atoms `[atoms][N²]` (unit norm) and each atom's mean squared
/// coefficient over the training tiles.
pub fn ksvd(
    tiles: &[f32],
    block: usize,
    params: &KsvdParams,
    mut progress: impl FnMut(usize),
) -> Result<(Vec<f32>, Vec<f32>), BasisError> {
    use crate::learned::dict::{Omp, OmpScratch};
    let dim = block * block;
    let count = tiles.len() / dim.max(1);
    let na = params.atoms;
    if count < na || na < dim || params.sparsity == 0 {
        return Err(BasisError::Mismatch(format!(
            "K-SVD needs atoms ≥ N² = {dim}, sparsity ≥ 1 and at least as many tiles as atoms \
             (atoms {na}, tiles {count})"
        )));
    }
    let mut d = overcomplete_dct(block, na);
    let mut codes: Vec<(Vec<usize>, Vec<f32>)> = vec![(Vec::new(), Vec::new()); count];
    let mut approx = vec![0f32; dim];
    for it in 0..params.iterations {
        // sparse coding (tiny error target: the tiles are noiseless)
        let omp = Omp::new(&d, dim);
        let mut scratch = OmpScratch::default();
        let mut err = vec![0f32; count];
        for (i, y) in tiles.chunks_exact(dim).enumerate() {
            let e2 = 1e-6 * y.iter().map(|v| v * v).sum::<f32>();
            omp.code(y, e2, params.sparsity, &mut scratch, &mut approx);
            codes[i] = (scratch.support().to_vec(), scratch.gamma().to_vec());
            err[i] = y.iter().zip(&approx).map(|(a, b)| (a - b).powi(2)).sum();
        }
        // users of each atom
        let mut users: Vec<Vec<(usize, usize)>> = vec![Vec::new(); na];
        for (i, (sup, _)) in codes.iter().enumerate() {
            for (p, &a) in sup.iter().enumerate() {
                users[a].push((i, p));
            }
        }
        // worst-represented tiles, for replacing unused atoms
        let mut worst: Vec<usize> = (0..count).collect();
        worst.sort_by(|&a, &b| err[b].total_cmp(&err[a]).then(a.cmp(&b)));
        let mut next_worst = 0;
        for a in 0..na {
            if users[a].is_empty() {
                // replace with the worst-represented tile
                while next_worst < count {
                    let t = worst[next_worst];
                    next_worst += 1;
                    let y = &tiles[t * dim..(t + 1) * dim];
                    let norm = y.iter().map(|v| v * v).sum::<f32>().sqrt();
                    if norm > 1e-12 {
                        for (o, v) in d[a * dim..(a + 1) * dim].iter_mut().zip(y) {
                            *o = v / norm;
                        }
                        break;
                    }
                }
                continue;
            }
            // residual without atom a on its users: E = Y − Σ_{j≠a} d_j γ_j
            let mut e = vec![0f32; users[a].len() * dim];
            for (u, &(i, _)) in users[a].iter().enumerate() {
                let row = &mut e[u * dim..(u + 1) * dim];
                row.copy_from_slice(&tiles[i * dim..(i + 1) * dim]);
                let (sup, gam) = &codes[i];
                for (&j, &g) in sup.iter().zip(gam) {
                    if j != a {
                        for (o, v) in row.iter_mut().zip(&d[j * dim..(j + 1) * dim]) {
                            *o -= g * v;
                        }
                    }
                }
            }
            // rank-1 SVD by power iteration from the current atom
            let mut atom: Vec<f64> = d[a * dim..(a + 1) * dim]
                .iter()
                .map(|&v| f64::from(v))
                .collect();
            let mut coef = vec![0f64; users[a].len()];
            for _ in 0..8 {
                for (u, c) in coef.iter_mut().enumerate() {
                    *c = e[u * dim..(u + 1) * dim]
                        .iter()
                        .zip(&atom)
                        .map(|(&x, y)| f64::from(x) * y)
                        .sum();
                }
                let mut next = vec![0f64; dim];
                for (u, &c) in coef.iter().enumerate() {
                    for (o, &x) in next.iter_mut().zip(&e[u * dim..(u + 1) * dim]) {
                        *o += c * f64::from(x);
                    }
                }
                let norm = next.iter().map(|v| v * v).sum::<f64>().sqrt();
                if norm < 1e-12 {
                    break;
                }
                atom = next.into_iter().map(|v| v / norm).collect();
            }
            for (u, c) in coef.iter_mut().enumerate() {
                *c = e[u * dim..(u + 1) * dim]
                    .iter()
                    .zip(&atom)
                    .map(|(&x, y)| f64::from(x) * y)
                    .sum();
            }
            for (o, v) in d[a * dim..(a + 1) * dim].iter_mut().zip(&atom) {
                *o = *v as f32;
            }
            for (&(i, p), &c) in users[a].iter().zip(&coef) {
                codes[i].1[p] = c as f32;
            }
        }
        progress(it + 1);
    }
    // energy of each atom under the final dictionary
    let omp = Omp::new(&d, dim);
    let mut scratch = OmpScratch::default();
    let mut energy = vec![0f64; na];
    for y in tiles.chunks_exact(dim) {
        let e2 = 1e-6 * y.iter().map(|v| v * v).sum::<f32>();
        omp.code(y, e2, params.sparsity, &mut scratch, &mut approx);
        for (&a, &g) in scratch.support().iter().zip(scratch.gamma()) {
            energy[a] += f64::from(g) * f64::from(g);
        }
    }
    Ok((
        d,
        energy.iter().map(|e| (e / count as f64) as f32).collect(),
    ))
}

/// Learned unitary transform (see the module docs): start from `init` (`[dim][dim]` orthonormal
/// rows, e.g. the PCA basis), keep the `sparsity` largest coefficients of every tile, update by
/// orthogonal Procrustes; `iterations` rounds. Returns the new `[dim][dim]` rows.
pub fn learn_unitary(
    tiles: &[f32],
    dim: usize,
    init: &[f32],
    sparsity: usize,
    iterations: usize,
) -> Result<Vec<f32>, BasisError> {
    let count = tiles.len() / dim.max(1);
    let mut w: Vec<f64> = init.iter().map(|&v| f64::from(v)).collect();
    let mut z = vec![0f64; dim];
    for _ in 0..iterations {
        // M = Σ x zᵀ (dim × dim), z = H_s(W x)
        let mut m = vec![0f64; dim * dim];
        for x in tiles.chunks_exact(dim) {
            for (u, zu) in z.iter_mut().enumerate() {
                *zu = w[u * dim..(u + 1) * dim]
                    .iter()
                    .zip(x)
                    .map(|(a, &b)| a * f64::from(b))
                    .sum();
            }
            let mut order: Vec<usize> = (0..dim).collect();
            order.sort_by(|&a, &b| z[b].abs().total_cmp(&z[a].abs()).then(a.cmp(&b)));
            for &u in &order[sparsity.min(dim)..] {
                z[u] = 0.0;
            }
            for (i, &xi) in x.iter().enumerate() {
                for (j, &zj) in z.iter().enumerate() {
                    if zj != 0.0 {
                        m[i * dim + j] += f64::from(xi) * zj;
                    }
                }
            }
        }
        // W = V Uᵀ with M = U Σ Vᵀ
        let mm = Mat::<f64>::from_fn(dim, dim, |i, j| m[i * dim + j] / count.max(1) as f64);
        let (u, v) = svd_seq(&mm)?;
        for r in 0..dim {
            for c in 0..dim {
                w[r * dim + c] = (0..dim).map(|l| v[(r, l)] * u[(c, l)]).sum();
            }
        }
    }
    Ok(w.into_iter().map(|v| v as f32).collect())
}
