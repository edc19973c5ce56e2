//! Training as `Params → check → fit(data) → model`, the pattern of linfa: a trainer's
//! parameters are a plain serde struct (what a command line, a config file or a basis file's
//! metadata holds); [`check`](TrainerParams::check) validates them against the data's geometry
//! and returns the checked type, the only one that fits; `fit` runs on the data and returns the
//! model.
//!
//! | parameters | checked | data | model |
//! |---|---|---|---|
//! | [`PcaParams`] | [`Pca`] | tiles `[count][N²]` | [`TileAtoms`] (orthonormal, by decreasing second moment) |
//! | [`UnitaryParams`] | [`Unitary`] | tiles and a starting orthonormal basis | [`TileAtoms`] |
//! | [`KsvdParams`] | [`Ksvd`] | tiles `[count][N²]` | [`TileAtoms`] (an overcomplete dictionary) |
//! | [`TrainerParams`] | [`Trainer`] | [`TrainingTiles`] with their classes | [`TrainedAtoms`], then a [`LearnedBasis`] |
//!
//! The kernels behind them are the functions of [`super::train`]; the results are theirs bit
//! for bit.

use serde::{Deserialize, Serialize};

use super::train::{TrainingTiles, fit_pca, ksvd, learn_unitary};
use super::{BasisMetadata, FORMAT, LearnedBasis, LearnedKind, TileClasses, VERSION};
use crate::BasisError;

fn training(reason: String) -> BasisError {
    BasisError::Training(reason)
}

/// Atoms `[atoms][N²]` and each atom's mean squared coefficient on the training tiles.
#[derive(Clone, Debug, PartialEq)]
pub struct TileAtoms {
    /// Atoms, `[atoms][N²]` row-major.
    pub atoms: Vec<f32>,
    /// Mean squared coefficient of each atom.
    pub energy: Vec<f32>,
}

/// Parameters of a PCA tile basis: the leading `components` atoms from linfa-reduction, the
/// rest completing the orthonormal basis (see [`fit_pca`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PcaParams {
    /// Leading components from linfa (clamped to 1..=N²).
    pub components: usize,
}

/// [`PcaParams`] checked for tiles of `dim` values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pca {
    params: PcaParams,
    dim: usize,
}

impl PcaParams {
    /// Check for tiles of `dim = N²` values.
    pub fn check(&self, dim: usize) -> Result<Pca, BasisError> {
        if dim == 0 {
            return Err(training("PCA needs tiles of at least one value".into()));
        }
        Ok(Pca { params: *self, dim })
    }
}

impl Pca {
    /// Fit on `tiles` (`[count][dim]`, at least 2 tiles).
    pub fn fit(&self, tiles: &[f32]) -> Result<TileAtoms, BasisError> {
        let (atoms, energy) = fit_pca(tiles, self.dim, self.params.components)?;
        Ok(TileAtoms { atoms, energy })
    }
}

/// Parameters of a learned unitary transform (see [`learn_unitary`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UnitaryParams {
    /// Coefficients kept per tile (1..=N²).
    pub sparsity: usize,
    /// Rounds of sparse coding and Procrustes update.
    pub iterations: usize,
}

/// [`UnitaryParams`] checked for tiles of `dim` values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Unitary {
    params: UnitaryParams,
    dim: usize,
}

impl UnitaryParams {
    /// Check for tiles of `dim = N²` values.
    pub fn check(&self, dim: usize) -> Result<Unitary, BasisError> {
        if dim == 0 || self.sparsity == 0 || self.sparsity > dim {
            return Err(training(format!(
                "unitary learning: sparsity must be in 1..={dim}, got {}",
                self.sparsity
            )));
        }
        Ok(Unitary { params: *self, dim })
    }
}

impl Unitary {
    /// Fit on `tiles` (`[count][dim]`) from the orthonormal rows `init` (`[dim][dim]`, e.g. a
    /// PCA basis); the energy is the new atoms' mean squared coefficient on the tiles.
    pub fn fit(&self, tiles: &[f32], init: &[f32]) -> Result<TileAtoms, BasisError> {
        if init.len() != self.dim * self.dim {
            return Err(training(format!(
                "unitary learning: the starting basis has {} values, expected {}",
                init.len(),
                self.dim * self.dim
            )));
        }
        let atoms = learn_unitary(
            tiles,
            self.dim,
            init,
            self.params.sparsity,
            self.params.iterations,
        )?;
        let energy = mean_square_coefficients(tiles, &atoms, self.dim);
        Ok(TileAtoms { atoms, energy })
    }
}

/// K-SVD parameters (see [`ksvd`]).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KsvdParams {
    /// Atoms (≥ N²).
    pub atoms: usize,
    /// Atoms per tile in the training sparse coding (≥ 1).
    pub sparsity: usize,
    /// K-SVD iterations.
    pub iterations: usize,
}

/// [`KsvdParams`] checked for N×N tiles.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Ksvd {
    params: KsvdParams,
    block: usize,
}

impl KsvdParams {
    /// Check for `block × block` tiles.
    pub fn check(&self, block: usize) -> Result<Ksvd, BasisError> {
        let dim = block * block;
        if block == 0 || self.atoms < dim || self.sparsity == 0 {
            return Err(training(format!(
                "K-SVD needs atoms ≥ N² = {dim} and sparsity ≥ 1 (atoms {}, sparsity {})",
                self.atoms, self.sparsity
            )));
        }
        Ok(Ksvd {
            params: self.clone(),
            block,
        })
    }
}

impl Ksvd {
    /// Fit on `tiles` (`[count][N²]`, at least as many tiles as atoms); `progress(iteration)`
    /// after each iteration.
    pub fn fit(&self, tiles: &[f32], progress: impl FnMut(usize)) -> Result<TileAtoms, BasisError> {
        let (atoms, energy) = ksvd(tiles, self.block, &self.params, progress)?;
        Ok(TileAtoms { atoms, energy })
    }
}

/// What `tetrad train-pca` and `train-dict` train (serialised as the `trainer` of a basis
/// file's training metadata).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum TrainerParams {
    /// PCA with `components` leading atoms from linfa, then `unitary_iterations` rounds of
    /// unitary transform learning at `sparsity` (0 rounds: plain PCA), one basis per class.
    Tile {
        /// Tile classes.
        classes: TileClasses,
        /// Leading PCA components from linfa.
        components: usize,
        /// Unitary-learning rounds.
        unitary_iterations: usize,
        /// Kept coefficients per tile in unitary learning.
        sparsity: usize,
    },
    /// K-SVD, one dictionary for every tile.
    Dict {
        /// Atoms.
        atoms: usize,
        /// Training sparsity.
        sparsity: usize,
        /// Iterations.
        iterations: usize,
        /// At most this many tiles (an evenly spaced subset).
        max_tiles: usize,
    },
}

/// [`TrainerParams`] checked for N×N tiles.
#[derive(Clone, Debug, PartialEq)]
pub struct Trainer {
    params: TrainerParams,
    block: usize,
}

impl TrainerParams {
    /// The tile classes the trainer fits one basis each for.
    pub fn classes(&self) -> TileClasses {
        match self {
            TrainerParams::Tile { classes, .. } => *classes,
            TrainerParams::Dict { .. } => TileClasses::Shared,
        }
    }

    /// Check for `block × block` tiles (`block` in 1..=64).
    pub fn check(&self, block: usize) -> Result<Trainer, BasisError> {
        if block == 0 || block > 64 {
            return Err(training(format!("block must be in 1..=64, got {block}")));
        }
        let dim = block * block;
        match self {
            TrainerParams::Tile {
                components,
                unitary_iterations,
                sparsity,
                ..
            } => {
                PcaParams {
                    components: *components,
                }
                .check(dim)?;
                if *unitary_iterations > 0 {
                    UnitaryParams {
                        sparsity: *sparsity,
                        iterations: *unitary_iterations,
                    }
                    .check(dim)?;
                }
            }
            TrainerParams::Dict {
                atoms,
                sparsity,
                iterations,
                ..
            } => {
                KsvdParams {
                    atoms: *atoms,
                    sparsity: *sparsity,
                    iterations: *iterations,
                }
                .check(block)?;
            }
        }
        Ok(Trainer {
            params: self.clone(),
            block,
        })
    }
}

/// The atoms of every class a [`Trainer`] fitted.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainedAtoms {
    /// What was trained.
    pub kind: LearnedKind,
    /// Tile classes.
    pub classes: TileClasses,
    /// Class key of each atom set.
    pub keys: Vec<(usize, usize)>,
    /// Atoms of each class, `[atoms][N²]`.
    pub atoms: Vec<Vec<f32>>,
    /// Mean squared coefficient of each atom of each class.
    pub energy: Vec<Vec<f32>>,
}

impl Trainer {
    /// The parameters.
    pub fn params(&self) -> &TrainerParams {
        &self.params
    }

    /// Fit on `tiles` (cut with the trainer's [`TrainerParams::classes`]);
    /// `progress(done, total)` after each class (tile trainers) or iteration (K-SVD).
    pub fn fit(
        &self,
        tiles: &TrainingTiles,
        mut progress: impl FnMut(usize, usize),
    ) -> Result<TrainedAtoms, BasisError> {
        if tiles.is_empty() {
            return Err(training("no training tile (all frames empty?)".into()));
        }
        let block = self.block;
        let dim = block * block;
        let mut keys = Vec::new();
        let mut atoms = Vec::new();
        let mut energy = Vec::new();
        let kind = match &self.params {
            TrainerParams::Tile {
                components,
                unitary_iterations,
                sparsity,
                ..
            } => {
                let pca = PcaParams {
                    components: *components,
                }
                .check(dim)?;
                let unitary = UnitaryParams {
                    sparsity: *sparsity,
                    iterations: *unitary_iterations,
                };
                let class_keys = tiles.class_keys();
                for (ci, &k) in class_keys.iter().enumerate() {
                    let t = tiles.class(k);
                    if t.len() / dim < 2 * dim {
                        return Err(training(format!(
                            "class {k:?} has only {} training tiles for {dim} dimensions; use \
                             more frames or fewer classes",
                            t.len() / dim
                        )));
                    }
                    let mut fit = pca.fit(&t)?;
                    if *unitary_iterations > 0 {
                        fit = unitary.check(dim)?.fit(&t, &fit.atoms)?;
                    }
                    keys.push(k);
                    atoms.push(fit.atoms);
                    energy.push(fit.energy);
                    progress(ci + 1, class_keys.len());
                }
                if *unitary_iterations > 0 {
                    LearnedKind::Otl
                } else {
                    LearnedKind::Pca
                }
            }
            TrainerParams::Dict {
                atoms: na,
                sparsity,
                iterations,
                max_tiles,
            } => {
                let sub = subsample(tiles, *max_tiles);
                let fit = KsvdParams {
                    atoms: *na,
                    sparsity: *sparsity,
                    iterations: *iterations,
                }
                .check(block)?
                .fit(&sub.tiles, |it| progress(it, *iterations))?;
                keys.push((0, 0));
                atoms.push(fit.atoms);
                energy.push(fit.energy);
                LearnedKind::Dict
            }
        };
        Ok(TrainedAtoms {
            kind,
            classes: self.params.classes(),
            keys,
            atoms,
            energy,
        })
    }
}

impl TrainedAtoms {
    /// The basis file's content: these atoms for `block × block` tiles of `rows × cols` frames,
    /// with `training` (JSON: the frames and the trainer) as its training metadata.
    pub fn into_basis(
        self,
        block: usize,
        (rows, cols): (usize, usize),
        training: serde_json::Value,
    ) -> LearnedBasis {
        LearnedBasis {
            metadata: BasisMetadata {
                format: FORMAT.into(),
                version: VERSION,
                kind: self.kind,
                block,
                frame_rows: rows,
                frame_cols: cols,
                classes: self.classes,
                training,
                keep: None,
                pupils: None,
            },
            keys: self.keys,
            atoms: self.atoms,
            energy: self.energy,
        }
    }
}

/// An evenly spaced subset of at most `max` tiles.
fn subsample(t: &TrainingTiles, max: usize) -> TrainingTiles {
    let n = t.len();
    if n <= max || max == 0 {
        return t.clone();
    }
    let d = t.dim();
    let mut out = TrainingTiles {
        block: t.block,
        ..Default::default()
    };
    for j in 0..max {
        let i = j * n / max;
        out.tiles.extend_from_slice(&t.tiles[i * d..(i + 1) * d]);
        out.keys.push(t.keys[i]);
    }
    out
}

/// Mean squared coefficient of each atom (`[atoms][dim]`) over `tiles` (`[count][dim]`).
fn mean_square_coefficients(tiles: &[f32], atoms: &[f32], dim: usize) -> Vec<f32> {
    let count = (tiles.len() / dim).max(1);
    let mut e = vec![0f64; atoms.len() / dim];
    for x in tiles.chunks_exact(dim) {
        for (u, eu) in e.iter_mut().enumerate() {
            let c: f64 = atoms[u * dim..(u + 1) * dim]
                .iter()
                .zip(x)
                .map(|(a, b)| f64::from(*a) * f64::from(*b))
                .sum();
            *eu += c * c;
        }
    }
    e.iter().map(|v| (v / count as f64) as f32).collect()
}
