//! `.npy` input and output: frames `[H, W]` or stacks `[N, H, W]`, f32 or f64 in, f32 out, written
//! atomically (a temporary file in the target folder, renamed into place when complete).

use std::fs::File;
use std::io::{BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use ndarray::{Array2, Array3};
use npyz::{DType, NpyFile, TypeChar, WriterBuilder};

/// Errors reading or writing `.npy` files.
#[derive(Debug, thiserror::Error)]
pub enum NpyError {
    /// The file could not be opened or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not a valid `.npy` file (bad header, truncated data, …).
    #[error("{path}: not a readable .npy file: {reason}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// Wrong element type.
    #[error("{path}: dtype {dtype} is not supported here (expected {expected})")]
    DType {
        /// The file.
        path: PathBuf,
        /// Its dtype.
        dtype: String,
        /// What was expected.
        expected: &'static str,
    },
    /// Wrong number of dimensions or an empty axis.
    #[error("{path}: shape {shape:?} {reason}")]
    Shape {
        /// The file.
        path: PathBuf,
        /// Its shape.
        shape: Vec<u64>,
        /// What is wrong.
        reason: String,
    },
}

/// A stack of frames read from a `.npy` file.
#[derive(Clone, Debug, PartialEq)]
pub struct Frames {
    /// `[N, H, W]`.
    pub data: Array3<f32>,
    /// Whether the file held a single `[H, W]` frame.
    pub single: bool,
}

fn open(path: &Path) -> Result<NpyFile<BufReader<File>>, NpyError> {
    let f = File::open(path).map_err(|source| NpyError::Io {
        path: path.into(),
        source,
    })?;
    NpyFile::new(BufReader::new(f)).map_err(|e| NpyError::Format {
        path: path.into(),
        reason: e.to_string(),
    })
}

fn dtype_string(d: &DType) -> String {
    match d {
        DType::Plain(ts) => ts.to_string(),
        other => format!("{other:?}"),
    }
}

fn fortran_error(path: &Path) -> NpyError {
    NpyError::Format {
        path: path.into(),
        reason: "Fortran-order arrays are not supported; save with C order".into(),
    }
}

/// Read frames (f32 or f64, `[H, W]` or `[N, H, W]`, C order).
pub fn read_frames(path: &Path) -> Result<Frames, NpyError> {
    let npy = open(path)?;
    let shape = npy.shape().to_vec();
    if npy.order() == npyz::Order::Fortran && shape.len() > 1 {
        return Err(fortran_error(path));
    }
    let dims: (usize, usize, usize, bool) = match shape.as_slice() {
        [h, w] => (1, *h as usize, *w as usize, true),
        [n, h, w] => (*n as usize, *h as usize, *w as usize, false),
        _ => {
            return Err(NpyError::Shape {
                path: path.into(),
                shape,
                reason: "must be [H, W] (one frame) or [N, H, W] (a stack)".into(),
            });
        }
    };
    if dims.0 == 0 {
        return Err(NpyError::Shape {
            path: path.into(),
            shape,
            reason: "is an empty stack (no frame)".into(),
        });
    }
    if dims.1 == 0 || dims.2 == 0 {
        return Err(NpyError::Shape {
            path: path.into(),
            shape,
            reason: "has an empty frame axis".into(),
        });
    }
    let dtype = npy.dtype();
    let size = match &dtype {
        DType::Plain(ts) if ts.type_char() == TypeChar::Float => ts.size_field(),
        _ => 0,
    };
    let fmt = |e: std::io::Error| NpyError::Format {
        path: path.into(),
        reason: e.to_string(),
    };
    let values: Vec<f32> = match size {
        4 => npy.into_vec::<f32>().map_err(fmt)?,
        8 => npy
            .into_vec::<f64>()
            .map_err(fmt)?
            .into_iter()
            .map(|v| v as f32)
            .collect(),
        _ => {
            return Err(NpyError::DType {
                path: path.into(),
                dtype: dtype_string(&dtype),
                expected: "float32 or float64 (<f4, <f8)",
            });
        }
    };
    let data =
        Array3::from_shape_vec((dims.0, dims.1, dims.2), values).map_err(|e| NpyError::Format {
            path: path.into(),
            reason: e.to_string(),
        })?;
    Ok(Frames {
        data,
        single: dims.3,
    })
}

/// Read any numeric array as f64 with its shape (fixtures: int8, uint8, bool, f32, f64).
pub fn read_any_f64(path: &Path) -> Result<(Vec<usize>, Vec<f64>), NpyError> {
    let npy = open(path)?;
    let shape: Vec<usize> = npy.shape().iter().map(|&s| s as usize).collect();
    if npy.order() == npyz::Order::Fortran && shape.len() > 1 {
        return Err(fortran_error(path));
    }
    let dtype = npy.dtype();
    let fmt = |e: std::io::Error| NpyError::Format {
        path: path.into(),
        reason: e.to_string(),
    };
    let (tc, size) = match &dtype {
        DType::Plain(ts) => (ts.type_char(), ts.size_field()),
        _ => (TypeChar::Object, 0),
    };
    let v: Vec<f64> = match (tc, size) {
        (TypeChar::Float, 4) => npy
            .into_vec::<f32>()
            .map_err(fmt)?
            .into_iter()
            .map(f64::from)
            .collect(),
        (TypeChar::Float, 8) => npy.into_vec::<f64>().map_err(fmt)?,
        (TypeChar::Int, 1) => npy
            .into_vec::<i8>()
            .map_err(fmt)?
            .into_iter()
            .map(f64::from)
            .collect(),
        (TypeChar::Uint, 1) => npy
            .into_vec::<u8>()
            .map_err(fmt)?
            .into_iter()
            .map(f64::from)
            .collect(),
        (TypeChar::Bool, 1) => npy
            .into_vec::<bool>()
            .map_err(fmt)?
            .into_iter()
            .map(|b| b as u8 as f64)
            .collect(),
        _ => {
            return Err(NpyError::DType {
                path: path.into(),
                dtype: dtype_string(&dtype),
                expected: "float32, float64, int8, uint8 or bool",
            });
        }
    };
    Ok((shape, v))
}

/// Read a 2D array of any supported dtype as f64, checking its shape.
pub fn read_2d(path: &Path, expected: Option<(usize, usize)>) -> Result<Array2<f64>, NpyError> {
    let (shape, v) = read_any_f64(path)?;
    let bad = |reason: String| NpyError::Shape {
        path: path.into(),
        shape: shape.iter().map(|&s| s as u64).collect(),
        reason,
    };
    if shape.len() != 2 {
        return Err(bad("must be 2-D".into()));
    }
    if let Some(e) = expected
        && (shape[0], shape[1]) != e
    {
        return Err(bad(format!("expected {e:?}")));
    }
    Array2::from_shape_vec((shape[0], shape[1]), v).map_err(|e| bad(e.to_string()))
}

/// Write f32 frames atomically: `[H, W]` when `single` (and N = 1), else `[N, H, W]`.
pub fn write_frames_atomic(path: &Path, data: &Array3<f32>, single: bool) -> Result<(), NpyError> {
    let (n, h, w) = data.dim();
    let shape: Vec<u64> = if single && n == 1 {
        vec![h as u64, w as u64]
    } else {
        vec![n as u64, h as u64, w as u64]
    };
    write_f32_atomic(path, &shape, data.iter().copied())
}

/// Write an f32 array of any shape atomically.
pub fn write_f32_atomic(
    path: &Path,
    shape: &[u64],
    values: impl Iterator<Item = f32>,
) -> Result<(), NpyError> {
    let io = |source: std::io::Error| NpyError::Io {
        path: path.into(),
        source,
    };
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let tmp = tempfile::NamedTempFile::new_in(&dir).map_err(io)?;
    {
        let mut bw = BufWriter::new(tmp.as_file());
        let mut writer = npyz::WriteOptions::new()
            .default_dtype()
            .shape(shape)
            .writer(&mut bw)
            .begin_nd()
            .map_err(io)?;
        writer.extend(values).map_err(io)?;
        writer.finish().map_err(io)?;
        bw.flush().map_err(io)?;
    }
    tmp.as_file().sync_all().map_err(io)?;
    tmp.persist(path).map_err(|e| io(e.error))?;
    Ok(())
}

/// Write bytes atomically (JSON results, PNG plots).
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let mut tmp = tempfile::NamedTempFile::new_in(dir)?;
    tmp.write_all(bytes)?;
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| e.error)?;
    Ok(())
}
