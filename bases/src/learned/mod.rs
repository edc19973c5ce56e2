//! Learned bases: orthonormal tile bases (PCA of noiseless simulated frames, learned unitary
//! transforms) and overcomplete dictionaries (K-SVD), their training ([`fit`]: checked parameters → fit → model, on the kernels of [`train`]) and
//! their files.
//!
//! ## Basis files
//! A basis is saved as a stored (uncompressed) `.npz` archive that numpy's `np.load` reads:
//!
//! | member | dtype, shape | what |
//! |---|---|---|
//! | `metadata` | u8 `[bytes]` | UTF-8 JSON: [`BasisMetadata`] (format, version, kind, block, frame geometry, tile classes, training config and seed) |
//! | `atoms` | f32 `[classes, atoms, N²]` | atom `a` of class `c` is row `atoms[c, a]`, an N×N tile read row-major |
//! | `keys` | i64 `[classes, 2]` | class key of each matrix (see [`TileClasses::key`]) |
//! | `energy` | f32 `[classes, atoms]` | mean squared coefficient of each atom on the training tiles |
//!
//! Loading checks everything (format name, version, shapes, finiteness, orthonormality of tile
//! bases to 1e-3, unit-norm dictionary atoms) and the filter checks block size and frame geometry
//! at planning time; every failure is a [`BasisError`] naming the file and the problem.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::{Basis, BasisError, BasisKind};

pub mod dict;
pub mod fit;
pub mod frame;
pub mod npz;
pub mod tile;
pub mod train;

pub use dict::{Dictionary, Omp, OmpScratch};
pub use frame::{FrameKl, PixelNoise};
pub use tile::{TileBasis, TileClasses};

/// The format name in every basis file.
pub const FORMAT: &str = "tetrad-basis";
/// The file format version this build reads and writes.
pub const VERSION: u32 = 1;

/// What a basis file holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LearnedKind {
    /// Orthonormal PCA tile basis (second-moment eigenvectors).
    Pca,
    /// Orthonormal tile basis refined by unitary transform learning.
    Otl,
    /// Overcomplete K-SVD dictionary.
    Dict,
}

/// The JSON metadata of a basis file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BasisMetadata {
    /// Always [`FORMAT`].
    pub format: String,
    /// File format version ([`VERSION`]).
    pub version: u32,
    /// Kind of basis.
    pub kind: LearnedKind,
    /// Tile size N.
    pub block: usize,
    /// Frame rows the basis was trained for.
    pub frame_rows: usize,
    /// Frame columns the basis was trained for.
    pub frame_cols: usize,
    /// Tile classes.
    pub classes: TileClasses,
    /// Training configuration (preset, magnitudes, frames, seed, …), free form.
    pub training: serde_json::Value,
    /// Orthonormal tile bases: atoms kept by the filter (the rest are always zeroed, a
    /// projection on the leading atoms); absent = all.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub keep: Option<usize>,
    /// The frame representation the tiles were cut from: absent or `"frame"` = the detector
    /// frame, `"hadamard"` = the cross-pupil Hadamard channels of its four quadrants (the
    /// denoiser's `pupils` key must then match).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pupils: Option<String>,
}

impl BasisMetadata {
    /// The frame representation of the training tiles (`"frame"` when absent).
    pub fn pupils(&self) -> &str {
        self.pupils.as_deref().unwrap_or("frame")
    }
}

/// A learned basis with its metadata.
#[derive(Clone, Debug, PartialEq)]
pub struct LearnedBasis {
    /// Metadata.
    pub metadata: BasisMetadata,
    /// Class keys.
    pub keys: Vec<(usize, usize)>,
    /// Per class, `[atoms][N²]`.
    pub atoms: Vec<Vec<f32>>,
    /// Per class, mean squared training coefficient of each atom.
    pub energy: Vec<Vec<f32>>,
}

impl LearnedBasis {
    /// The basis as a filter plug-in, with `depth_levels` Haar levels along the group depth.
    pub fn to_basis(&self, depth_levels: usize) -> Arc<dyn Basis> {
        let m = &self.metadata;
        let frame = (m.frame_rows, m.frame_cols);
        match m.kind {
            LearnedKind::Pca | LearnedKind::Otl => Arc::new(TileBasis {
                label: format!(
                    "{}{}-{}",
                    if m.kind == LearnedKind::Pca {
                        "pca"
                    } else {
                        "otl"
                    },
                    m.block,
                    m.classes.name()
                ),
                block: m.block,
                frame,
                classes: m.classes,
                keys: self.keys.clone(),
                matrices: self.atoms.clone(),
                depth_levels,
                keep: m.keep.unwrap_or(m.block * m.block),
            }),
            LearnedKind::Dict => Arc::new(Dictionary {
                label: format!(
                    "dict{}x{}",
                    m.block,
                    self.atoms
                        .first()
                        .map_or(0, |a| a.len() / (m.block * m.block))
                ),
                block: m.block,
                frame,
                atoms: self.atoms.first().cloned().unwrap_or_default(),
                depth_levels,
            }),
        }
    }

    /// Serialise to `.npz` bytes.
    pub fn to_npz(&self) -> Vec<u8> {
        use npz::NpyArray;
        let n2 = self.metadata.block * self.metadata.block;
        let classes = self.atoms.len();
        let n_atoms = self.atoms.first().map_or(0, |a| a.len() / n2.max(1));
        let mut m = BTreeMap::new();
        let meta = serde_json::to_vec_pretty(&self.metadata).unwrap_or_default();
        m.insert("metadata".to_string(), NpyArray::bytes(meta));
        m.insert(
            "atoms".to_string(),
            NpyArray::f32(vec![classes, n_atoms, n2], self.atoms.concat()),
        );
        m.insert(
            "keys".to_string(),
            NpyArray::i64(
                vec![classes, 2],
                self.keys
                    .iter()
                    .flat_map(|&(a, b)| [a as i64, b as i64])
                    .collect(),
            ),
        );
        m.insert(
            "energy".to_string(),
            NpyArray::f32(vec![classes, n_atoms], self.energy.concat()),
        );
        npz::write_npz(&m)
    }

    /// Parse `.npz` bytes (`source` names the file in errors).
    pub fn from_npz(bytes: &[u8], source: &str) -> Result<Self, BasisError> {
        let bad = |why: String| file_error(source, why);
        let archive = Archive::open(bytes, source)?;
        let get = |name: &str| archive.get(name);
        let probe = archive.metadata()?;
        if probe.get("kind").and_then(|k| k.as_str()) == Some(frame::FRAME_KL_KIND) {
            return Err(BasisError::Mismatch(format!(
                "{source} holds a whole-frame KL basis, not a tile basis; use kl:{source}"
            )));
        }
        let metadata: BasisMetadata =
            serde_json::from_value(probe).map_err(|e| bad(format!("metadata: {e}")))?;
        let n = metadata.block;
        if n == 0 || n > 64 {
            return Err(bad(format!("block size {n} out of range 1..=64")));
        }
        if metadata.frame_rows < n
            || metadata.frame_cols < n
            || !metadata.frame_rows.is_multiple_of(n)
            || !metadata.frame_cols.is_multiple_of(n)
        {
            return Err(bad(format!(
                "frame {}x{} is not a multiple of the block size {n}",
                metadata.frame_rows, metadata.frame_cols
            )));
        }
        let n2 = n * n;
        let atoms_arr = get("atoms")?;
        if atoms_arr.shape.len() != 3
            || atoms_arr.shape[2] != n2
            || atoms_arr.shape[0] == 0
            || atoms_arr.shape[1] == 0
        {
            return Err(bad(format!(
                "atoms has shape {:?}, expected [classes ≥ 1, atoms ≥ 1, {n2}] for block {n}",
                atoms_arr.shape
            )));
        }
        let (classes, n_atoms) = (atoms_arr.shape[0], atoms_arr.shape[1]);
        let flat = atoms_arr.to_f32();
        if let Some(i) = flat.iter().position(|v| !v.is_finite()) {
            return Err(bad(format!("atoms value {i} is not finite")));
        }
        let atoms: Vec<Vec<f32>> = flat.chunks(n_atoms * n2).map(<[f32]>::to_vec).collect();
        let keys_arr = get("keys")?;
        let keys_flat = keys_arr
            .to_i64()
            .ok_or_else(|| bad("keys are not integers".into()))?;
        if keys_arr.shape != [classes, 2] || keys_flat.iter().any(|&k| k < 0) {
            return Err(bad(format!(
                "keys has shape {:?} (expected [{classes}, 2]) or negative values",
                keys_arr.shape
            )));
        }
        let keys = keys_flat
            .chunks(2)
            .map(|k| (k[0] as usize, k[1] as usize))
            .collect();
        let energy = match archive.member("energy") {
            Some(e) if e.shape == [classes, n_atoms] => {
                e.to_f32().chunks(n_atoms).map(<[f32]>::to_vec).collect()
            }
            Some(e) => {
                return Err(bad(format!(
                    "energy has shape {:?}, expected [{classes}, {n_atoms}]",
                    e.shape
                )));
            }
            None => vec![vec![0.0; n_atoms]; classes],
        };
        if let Some((c, i)) = energy
            .iter()
            .enumerate()
            .find_map(|(c, e)| e.iter().position(|v| !v.is_finite()).map(|i| (c, i)))
        {
            return Err(bad(format!(
                "energy of atom {i} of class {c} is not finite"
            )));
        }
        let lb = LearnedBasis {
            metadata,
            keys,
            atoms,
            energy,
        };
        lb.check().map_err(bad)?;
        Ok(lb)
    }

    /// Consistency of the atoms with the kind.
    fn check(&self) -> Result<(), String> {
        let n2 = self.metadata.block * self.metadata.block;
        if let Some(k) = self.metadata.keep
            && (k == 0 || k > n2)
        {
            return Err(format!("metadata.keep = {k} is outside 1..={n2}"));
        }
        match self.metadata.kind {
            LearnedKind::Pca | LearnedKind::Otl => {
                if self.atoms.iter().any(|a| a.len() != n2 * n2) {
                    return Err(format!(
                        "an orthonormal tile basis needs {n2} atoms per class"
                    ));
                }
                let e = tile::orthonormality_error(&self.atoms, n2);
                if e > 1e-3 {
                    return Err(format!(
                        "atoms are not orthonormal (max |PPᵀ − I| = {e:.2e})"
                    ));
                }
            }
            LearnedKind::Dict => {
                if self.atoms.len() != 1 {
                    return Err("a dictionary has exactly one class".into());
                }
                for (i, a) in self.atoms[0].chunks(n2).enumerate() {
                    let norm: f32 = a.iter().map(|v| v * v).sum::<f32>().sqrt();
                    if (norm - 1.0).abs() > 1e-3 {
                        return Err(format!("atom {i} has norm {norm}, expected 1"));
                    }
                }
            }
        }
        Ok(())
    }

    /// Load a basis file.
    pub fn load(path: &Path) -> Result<Self, BasisError> {
        let bytes = std::fs::read(path)
            .map_err(|e| BasisError::File(format!("{}: {e}", path.display())))?;
        Self::from_npz(&bytes, &path.display().to_string())
    }
}

/// A basis file's error: `source` (the file) and what is wrong with it.
pub(crate) fn file_error(source: &str, why: String) -> BasisError {
    BasisError::File(format!("{source}: {why}"))
}

/// The members of a basis file's archive, read once, with errors that name the file.
pub(crate) struct Archive<'a> {
    arrays: BTreeMap<String, npz::NpyArray>,
    source: &'a str,
}

impl<'a> Archive<'a> {
    /// Read the archive of `bytes` (`source` names the file in errors).
    pub(crate) fn open(bytes: &[u8], source: &'a str) -> Result<Self, BasisError> {
        let arrays = npz::read_npz(bytes).map_err(|e| match e {
            // the archive's own message, without a second "basis file:"
            BasisError::File(m) => file_error(source, m),
            other => file_error(source, other.to_string()),
        })?;
        Ok(Archive { arrays, source })
    }

    /// A member, if present.
    pub(crate) fn member(&self, name: &str) -> Option<&npz::NpyArray> {
        self.arrays.get(name)
    }

    /// A member that must be present.
    pub(crate) fn get(&self, name: &str) -> Result<&npz::NpyArray, BasisError> {
        self.member(name)
            .ok_or_else(|| file_error(self.source, format!("member '{name}.npy' is missing")))
    }

    /// The metadata member as JSON, its format name and version checked.
    pub(crate) fn metadata(&self) -> Result<serde_json::Value, BasisError> {
        metadata_json(self.get("metadata")?).map_err(|why| file_error(self.source, why))
    }
}

/// The metadata member of a basis file as JSON, its format name and version checked (the
/// message of the error, without the file's name).
fn metadata_json(member: &npz::NpyArray) -> Result<serde_json::Value, String> {
    let npz::NpyData::U8(bytes) = &member.data else {
        return Err("metadata is not a u8 array".into());
    };
    let probe: serde_json::Value =
        serde_json::from_slice(bytes).map_err(|e| format!("metadata is not JSON: {e}"))?;
    if probe.get("format").and_then(|f| f.as_str()) != Some(FORMAT) {
        return Err(format!("not a {FORMAT} file (metadata.format)"));
    }
    let version = probe.get("version").and_then(|v| v.as_u64());
    if version != Some(u64::from(VERSION)) {
        return Err(format!(
            "file format version {} but this build reads version {VERSION}",
            version.map_or("?".to_string(), |v| v.to_string())
        ));
    }
    Ok(probe)
}

/// Error unless the filter's (padded) frame `shape` is the frame geometry `frame` a learned
/// basis was trained for.
pub(crate) fn check_trained_frame(
    basis: &str,
    frame: (usize, usize),
    shape: crate::VolumeShape,
) -> Result<(), BasisError> {
    if (shape.rows, shape.cols) != frame {
        return Err(BasisError::Mismatch(format!(
            "basis {basis} was trained for {}x{} frames, the filter's frame is {}x{}",
            frame.0, frame.1, shape.rows, shape.cols
        )));
    }
    Ok(())
}

/// A basis as named in a config or on the command line: a built-in name (`bior1.5`, `bior4.4`,
/// `haar`, `dct`) or a learned basis file (`pca:FILE.npz` for orthonormal tile bases — PCA or
/// learned unitary —, `dict:FILE.npz` for dictionaries, `kl:FILE.npz` for a whole-frame KL
/// basis).
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub enum BasisSpec {
    /// A built-in basis.
    Builtin(BasisKind),
    /// An orthonormal tile basis file.
    Tile(PathBuf),
    /// A dictionary file.
    Dict(PathBuf),
    /// A whole-frame KL basis file (`kl:FILE.npz`, [`frame`]): not a tile basis; the
    /// denoiser applies it to the whole frame in place of the collaborative filter.
    Frame(PathBuf),
}

impl Default for BasisSpec {
    fn default() -> Self {
        BasisSpec::Builtin(BasisKind::default())
    }
}

impl From<BasisKind> for BasisSpec {
    fn from(k: BasisKind) -> Self {
        BasisSpec::Builtin(k)
    }
}

impl PartialEq<BasisKind> for BasisSpec {
    fn eq(&self, other: &BasisKind) -> bool {
        matches!(self, BasisSpec::Builtin(k) if k == other)
    }
}

impl std::fmt::Display for BasisSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BasisSpec::Builtin(k) => f.write_str(k.name()),
            BasisSpec::Tile(p) => write!(f, "pca:{}", p.display()),
            BasisSpec::Dict(p) => write!(f, "dict:{}", p.display()),
            BasisSpec::Frame(p) => write!(f, "kl:{}", p.display()),
        }
    }
}

impl std::str::FromStr for BasisSpec {
    type Err = BasisError;
    fn from_str(s: &str) -> Result<Self, BasisError> {
        if let Some(p) = s.strip_prefix("pca:") {
            Ok(BasisSpec::Tile(PathBuf::from(p)))
        } else if let Some(p) = s.strip_prefix("dict:") {
            Ok(BasisSpec::Dict(PathBuf::from(p)))
        } else if let Some(p) = s.strip_prefix("kl:") {
            Ok(BasisSpec::Frame(PathBuf::from(p)))
        } else {
            Ok(BasisSpec::Builtin(s.parse()?))
        }
    }
}

impl Serialize for BasisSpec {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_string())
    }
}

impl<'de> Deserialize<'de> for BasisSpec {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

impl BasisSpec {
    /// The built-in kind, if any.
    pub fn builtin(&self) -> Option<BasisKind> {
        match self {
            BasisSpec::Builtin(k) => Some(*k),
            _ => None,
        }
    }

    /// Build the basis for block size `block`: built-ins as [`BasisKind::build`], files loaded
    /// and checked (kind and block size).
    pub fn build(
        &self,
        block: usize,
        levels: usize,
        depth_levels: usize,
    ) -> Result<Arc<dyn Basis>, BasisError> {
        self.build_for(block, levels, depth_levels, None)
    }

    /// [`BasisSpec::build`], and for a learned basis also check that it was trained on the
    /// frame representation `pupils` (`"frame"` or `"hadamard"`, see
    /// [`BasisMetadata::pupils`]); None skips that check.
    pub fn build_for(
        &self,
        block: usize,
        levels: usize,
        depth_levels: usize,
        pupils: Option<&str>,
    ) -> Result<Arc<dyn Basis>, BasisError> {
        let (path, want_dict) = match self {
            BasisSpec::Builtin(k) => return Ok(k.build(block, levels, depth_levels)),
            BasisSpec::Tile(p) => (p, false),
            BasisSpec::Dict(p) => (p, true),
            BasisSpec::Frame(p) => {
                return Err(BasisError::Mismatch(format!(
                    "kl:{} is a whole-frame KL basis, applied to the whole frame by the \
                     denoiser, not a tile basis",
                    p.display()
                )));
            }
        };
        let lb = LearnedBasis::load(path)?;
        let is_dict = lb.metadata.kind == LearnedKind::Dict;
        if is_dict != want_dict {
            return Err(BasisError::Mismatch(format!(
                "{} holds a {:?} basis; use {}:{}",
                path.display(),
                lb.metadata.kind,
                if is_dict { "dict" } else { "pca" },
                path.display()
            )));
        }
        if lb.metadata.block != block {
            return Err(BasisError::Mismatch(format!(
                "{} was trained for {}x{} tiles but the filter's block is {block}",
                path.display(),
                lb.metadata.block,
                lb.metadata.block
            )));
        }
        if let Some(want) = pupils
            && lb.metadata.pupils() != want
        {
            return Err(BasisError::Mismatch(format!(
                "{} was trained on '{}' tiles but the filter's pupils setting is '{want}'",
                path.display(),
                lb.metadata.pupils()
            )));
        }
        Ok(lb.to_basis(depth_levels))
    }
}
