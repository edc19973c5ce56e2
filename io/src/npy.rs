//! `.npy` input and output: frames `[H, W]` or stacks `[N, H, W]`, f32 or f64 in, f32 out, written
//! atomically (a temporary file in the target folder, renamed into place when complete).
//!
//! # Reading
//!
//! The reader is our own, strict and bounded, and works on bytes in memory
//! ([`read_frames_from_bytes`], [`read_any_f64_from_bytes`]; the path forms read the whole file
//! first), so it can be fuzzed without files:
//!
//! - the preamble must be `\x93NUMPY`, format version 1, 2 or 3, and the header length must fit
//!   in the file and be at most [`MAX_HEADER_LEN`] bytes;
//! - the header must be a Python dict literal with exactly the keys `descr`, `fortran_order` and
//!   `shape`, nested at most [`MAX_NESTING`] deep; shape entries are non-negative integers below
//!   2⁶⁴;
//! - the number of data bytes (product of the shape × the item size, in checked arithmetic) must
//!   equal the bytes left after the header **before** anything is allocated for the values, so a
//!   header claiming a huge shape is an error, not an allocation;
//! - element types: `f4`, `f8` (either byte order), `i1`, `u1`, `b1` (bool bytes must be 0 or 1);
//!   Fortran order is refused for arrays of two or more dimensions.
//!
//! Writing uses `npyz` (little-endian f32, C order).

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use ndarray::{Array2, Array3};
use npyz::WriterBuilder;

pub use crate::{Frames, write_bytes_atomic};

/// The longest `.npy` header accepted, in bytes (numpy itself refuses headers over 10 000 bytes
/// unless told otherwise).
pub const MAX_HEADER_LEN: usize = 65_536;

/// The deepest nesting of brackets accepted in a `.npy` header (a plain array needs 2).
pub const MAX_NESTING: usize = 8;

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

/// Element types the reader knows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    F4,
    F8,
    I1,
    U1,
    B1,
    I2,
    I4,
    I8,
    U2,
    U4,
    U8,
}

impl Kind {
    fn size(self) -> usize {
        match self {
            Kind::F4 => 4,
            Kind::F8 => 8,
            Kind::I1 | Kind::U1 | Kind::B1 => 1,
            Kind::I2 | Kind::U2 => 2,
            Kind::I4 | Kind::U4 => 4,
            Kind::I8 | Kind::U8 => 8,
        }
    }
}

/// A parsed `.npy` header.
struct Header {
    /// The `descr` as written (for messages).
    descr: String,
    /// The element type, when it is one we read.
    kind: Option<Kind>,
    /// Little-endian data (1-byte types: irrelevant).
    little: bool,
    fortran: bool,
    shape: Vec<u64>,
    /// Offset of the first data byte.
    data_offset: usize,
}

fn format_err(path: &Path, reason: impl Into<String>) -> NpyError {
    NpyError::Format {
        path: path.into(),
        reason: reason.into(),
    }
}

/// A value of the Python literal subset found in `.npy` headers.
#[derive(Debug)]
enum Value {
    Str(String),
    Bool(bool),
    /// A non-negative integer (negative ones and ones ≥ 2⁶⁴ are errors when parsed).
    Int(u64),
    Seq(Vec<Value>),
    None,
}

/// A tiny recursive-descent parser for the header dict, bounded in depth.
struct Parser<'a> {
    s: &'a [u8],
    i: usize,
}

impl Parser<'_> {
    fn ws(&mut self) {
        while self.i < self.s.len() && matches!(self.s[self.i], b' ' | b'\t' | b'\n' | b'\r') {
            self.i += 1;
        }
    }

    fn peek(&self) -> Option<u8> {
        self.s.get(self.i).copied()
    }

    fn expect(&mut self, c: u8) -> Result<(), String> {
        self.ws();
        if self.peek() == Some(c) {
            self.i += 1;
            Ok(())
        } else {
            Err(format!(
                "header: expected '{}' at byte {} of the header",
                c as char, self.i
            ))
        }
    }

    fn string(&mut self) -> Result<String, String> {
        let quote = self.s[self.i];
        self.i += 1;
        let mut out = Vec::new();
        loop {
            match self.peek() {
                None => return Err("header: unterminated string".into()),
                Some(c) if c == quote => {
                    self.i += 1;
                    break;
                }
                Some(b'\\') => {
                    let Some(&next) = self.s.get(self.i + 1) else {
                        return Err("header: unterminated string".into());
                    };
                    out.push(next);
                    self.i += 2;
                }
                Some(c) => {
                    out.push(c);
                    self.i += 1;
                }
            }
        }
        String::from_utf8(out).map_err(|_| "header: a string is not UTF-8".into())
    }

    fn value(&mut self, depth: usize) -> Result<Value, String> {
        if depth > MAX_NESTING {
            return Err(format!("header: nested more than {MAX_NESTING} deep"));
        }
        self.ws();
        match self.peek() {
            None => Err("header: unexpected end".into()),
            Some(b'\'' | b'"') => self.string().map(Value::Str),
            Some(open @ (b'(' | b'[')) => {
                self.i += 1;
                let close = if open == b'(' { b')' } else { b']' };
                let mut items = Vec::new();
                loop {
                    self.ws();
                    if self.peek() == Some(close) {
                        self.i += 1;
                        break;
                    }
                    items.push(self.value(depth + 1)?);
                    self.ws();
                    match self.peek() {
                        Some(b',') => self.i += 1,
                        Some(c) if c == close => {
                            self.i += 1;
                            break;
                        }
                        _ => return Err(format!("header: bad sequence at byte {}", self.i)),
                    }
                }
                Ok(Value::Seq(items))
            }
            Some(b'0'..=b'9') => {
                let mut v: u64 = 0;
                while let Some(c @ b'0'..=b'9') = self.peek() {
                    v = v
                        .checked_mul(10)
                        .and_then(|v| v.checked_add(u64::from(c - b'0')))
                        .ok_or("header: an integer is too large")?;
                    self.i += 1;
                }
                if self.peek() == Some(b'L') {
                    self.i += 1;
                }
                Ok(Value::Int(v))
            }
            Some(b'-') => Err(format!("header: negative number at byte {}", self.i)),
            Some(_) => {
                for (word, v) in [
                    (&b"True"[..], Value::Bool(true)),
                    (b"False", Value::Bool(false)),
                    (b"None", Value::None),
                ] {
                    if self.s[self.i..].starts_with(word) {
                        self.i += word.len();
                        return Ok(v);
                    }
                }
                Err(format!("header: unexpected byte at {}", self.i))
            }
        }
    }

    /// The top-level dict: `(key, value)` pairs.
    fn dict(&mut self) -> Result<Vec<(String, Value)>, String> {
        self.expect(b'{')?;
        let mut out = Vec::new();
        loop {
            self.ws();
            match self.peek() {
                Some(b'}') => {
                    self.i += 1;
                    break;
                }
                Some(b'\'' | b'"') => {}
                _ => return Err("header: expected a string key".into()),
            }
            let key = self.string()?;
            self.expect(b':')?;
            let v = self.value(1)?;
            if out.iter().any(|(k, _)| *k == key) {
                return Err(format!("header: key '{key}' appears twice"));
            }
            out.push((key, v));
            self.ws();
            match self.peek() {
                Some(b',') => self.i += 1,
                Some(b'}') => {
                    self.i += 1;
                    break;
                }
                _ => return Err(format!("header: bad dict at byte {}", self.i)),
            }
        }
        self.ws();
        if self.i != self.s.len() {
            return Err("header: text after the dict".into());
        }
        Ok(out)
    }
}

fn parse_descr(d: &str) -> (Option<Kind>, bool) {
    let native_little = cfg!(target_endian = "little");
    let (little, rest) = match d.as_bytes().first() {
        Some(b'<') => (true, &d[1..]),
        Some(b'>') => (false, &d[1..]),
        Some(b'|') => (true, &d[1..]),
        Some(b'=') => (native_little, &d[1..]),
        _ => (native_little, d),
    };
    let kind = match rest {
        "f4" => Some(Kind::F4),
        "f8" => Some(Kind::F8),
        "i1" => Some(Kind::I1),
        "u1" => Some(Kind::U1),
        "b1" | "?" => Some(Kind::B1),
        "i2" => Some(Kind::I2),
        "i4" => Some(Kind::I4),
        "i8" => Some(Kind::I8),
        "u2" => Some(Kind::U2),
        "u4" => Some(Kind::U4),
        "u8" => Some(Kind::U8),
        _ => None,
    };
    (kind, little)
}

fn parse_header(bytes: &[u8], path: &Path) -> Result<Header, NpyError> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(format_err(path, "no \\x93NUMPY magic string at the start"));
    }
    let (len, start): (usize, usize) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        2 | 3 => return Err(format_err(path, "truncated preamble")),
        v => return Err(format_err(path, format!("unknown format version {v}"))),
    };
    if len > MAX_HEADER_LEN {
        return Err(format_err(
            path,
            format!("header length {len} is over the limit of {MAX_HEADER_LEN} bytes"),
        ));
    }
    let end = start
        .checked_add(len)
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| {
            format_err(
                path,
                format!(
                    "header length {len} runs past the end of the file ({} bytes)",
                    bytes.len()
                ),
            )
        })?;
    let mut p = Parser {
        s: &bytes[start..end],
        i: 0,
    };
    let dict = p.dict().map_err(|r| format_err(path, r))?;
    let (mut descr, mut fortran, mut shape) = (None, None, None);
    for (k, v) in dict {
        match (k.as_str(), v) {
            ("descr", Value::Str(s)) => descr = Some(s),
            ("descr", Value::Seq(_)) => {
                return Err(NpyError::DType {
                    path: path.into(),
                    dtype: "a structured (record) dtype".into(),
                    expected: "a plain numeric dtype",
                });
            }
            ("fortran_order", Value::Bool(b)) => fortran = Some(b),
            ("shape", Value::Seq(items)) => {
                let mut s = Vec::with_capacity(items.len());
                for it in items {
                    match it {
                        Value::Int(n) => s.push(n),
                        _ => return Err(format_err(path, "header: shape holds a non-integer")),
                    }
                }
                shape = Some(s);
            }
            (k @ ("descr" | "fortran_order" | "shape"), v) => {
                return Err(format_err(
                    path,
                    format!("header: '{k}' has the wrong type ({v:?})"),
                ));
            }
            (k, _) => return Err(format_err(path, format!("header: unknown key '{k}'"))),
        }
    }
    let (Some(descr), Some(fortran), Some(shape)) = (descr, fortran, shape) else {
        return Err(format_err(
            path,
            "header: must have the keys 'descr', 'fortran_order' and 'shape'",
        ));
    };
    let (kind, little) = parse_descr(&descr);
    Ok(Header {
        descr,
        kind,
        little,
        fortran,
        shape,
        data_offset: end,
    })
}

fn fortran_error(path: &Path) -> NpyError {
    format_err(
        path,
        "Fortran-order arrays are not supported; save with C order",
    )
}

/// The data bytes of `h` in `bytes`, checked against the header's shape before any allocation.
fn data_bytes<'a>(
    bytes: &'a [u8],
    h: &Header,
    kind: Kind,
    path: &Path,
) -> Result<(&'a [u8], usize), NpyError> {
    let data = &bytes[h.data_offset..];
    let count = h
        .shape
        .iter()
        .try_fold(1u64, |a, &d| a.checked_mul(d))
        .and_then(|c| usize::try_from(c).ok());
    let need = count.and_then(|c| c.checked_mul(kind.size()));
    match (count, need) {
        (Some(c), Some(n)) if n == data.len() => Ok((data, c)),
        (Some(_), Some(n)) if n < data.len() => Err(format_err(
            path,
            format!(
                "{} bytes after the data of shape {:?}",
                data.len() - n,
                h.shape
            ),
        )),
        (Some(_), Some(n)) => Err(format_err(
            path,
            format!(
                "truncated: shape {:?} of {}-byte items needs {n} data bytes, the file has {}",
                h.shape,
                kind.size(),
                data.len()
            ),
        )),
        _ => Err(format_err(
            path,
            format!(
                "shape {:?} is too large for this machine (and this file)",
                h.shape
            ),
        )),
    }
}

fn decode<T>(
    data: &[u8],
    count: usize,
    kind: Kind,
    little: bool,
    path: &Path,
) -> Result<Vec<T>, NpyError>
where
    T: From<f32> + Copy,
    T: FromF64,
{
    let mut out = Vec::with_capacity(count);
    match kind {
        Kind::F4 => out.extend(data.chunks_exact(4).map(|c| {
            let b = [c[0], c[1], c[2], c[3]];
            T::from(if little {
                f32::from_le_bytes(b)
            } else {
                f32::from_be_bytes(b)
            })
        })),
        Kind::F8 => out.extend(data.chunks_exact(8).map(|c| {
            let mut b = [0u8; 8];
            b.copy_from_slice(c);
            T::from_f64(if little {
                f64::from_le_bytes(b)
            } else {
                f64::from_be_bytes(b)
            })
        })),
        Kind::I1 => out.extend(data.iter().map(|&b| T::from(f32::from(b as i8)))),
        Kind::U1 => out.extend(data.iter().map(|&b| T::from(f32::from(b)))),
        Kind::B1 => {
            if let Some(i) = data.iter().position(|&b| b > 1) {
                return Err(format_err(
                    path,
                    format!("bool element {i} is {} (not 0 or 1)", data[i]),
                ));
            }
            out.extend(data.iter().map(|&b| T::from(f32::from(b))))
        }
        Kind::I2 | Kind::I4 | Kind::I8 | Kind::U2 | Kind::U4 | Kind::U8 => {
            let size = kind.size();
            let signed = matches!(kind, Kind::I2 | Kind::I4 | Kind::I8);
            out.extend(data.chunks_exact(size).map(|c| {
                // the bytes in little-endian order, sign-extended for the signed types
                let mut b = [0u8; 8];
                for (k, &x) in c.iter().enumerate() {
                    b[if little { k } else { size - 1 - k }] = x;
                }
                if signed && b[size - 1] & 0x80 != 0 {
                    b[size..].fill(0xff);
                }
                if signed {
                    T::from_i64(i64::from_le_bytes(b))
                } else {
                    T::from_u64(u64::from_le_bytes(b))
                }
            }))
        }
    }
    Ok(out)
}

/// Conversion from f64 (a cast for f32, the identity for f64) and from integers (one rounding
/// to the nearest value, as numpy's `astype`: integer frames convert as the Python module and
/// the C API convert them).
trait FromF64 {
    fn from_f64(v: f64) -> Self;
    fn from_i64(v: i64) -> Self;
    fn from_u64(v: u64) -> Self;
}
impl FromF64 for f32 {
    fn from_f64(v: f64) -> Self {
        v as f32
    }
    fn from_i64(v: i64) -> Self {
        v as f32
    }
    fn from_u64(v: u64) -> Self {
        v as f32
    }
}
impl FromF64 for f64 {
    fn from_f64(v: f64) -> Self {
        v
    }
    fn from_i64(v: i64) -> Self {
        v as f64
    }
    fn from_u64(v: u64) -> Self {
        v as f64
    }
}

fn read_file(path: &Path) -> Result<Vec<u8>, NpyError> {
    std::fs::read(path).map_err(|source| NpyError::Io {
        path: path.into(),
        source,
    })
}

/// Read frames (f32, f64 or integers of any width, converted to f32 as numpy's `astype`;
/// `[H, W]` or `[N, H, W]`, C order).
pub fn read_frames(path: &Path) -> Result<Frames, NpyError> {
    read_frames_from_bytes(&read_file(path)?, path)
}

/// [`read_frames`] of a `.npy` file's bytes already in memory; `source` names it in errors.
pub fn read_frames_from_bytes(bytes: &[u8], source: &Path) -> Result<Frames, NpyError> {
    let path = source;
    let h = parse_header(bytes, path)?;
    let shape = h.shape.clone();
    if h.fortran && shape.len() > 1 {
        return Err(fortran_error(path));
    }
    let dims = match shape.as_slice() {
        [hh, w] => (1, *hh, *w, true),
        [n, hh, w] => (*n, *hh, *w, false),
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
    let kind = match h.kind {
        Some(k @ (Kind::F4 | Kind::F8)) => k,
        // detector counts: integers of any width (converted to f32)
        Some(
            k @ (Kind::I1
            | Kind::U1
            | Kind::I2
            | Kind::U2
            | Kind::I4
            | Kind::U4
            | Kind::I8
            | Kind::U8),
        ) => k,
        _ => {
            return Err(NpyError::DType {
                path: path.into(),
                dtype: h.descr,
                expected: "float32, float64 or integers (<f4, <f8, i1, u1, <i2, <u2, <i4, <u4, <i8, <u8)",
            });
        }
    };
    let (data, count) = data_bytes(bytes, &h, kind, path)?;
    let values: Vec<f32> = decode(data, count, kind, h.little, path)?;
    // the sizes were checked against the data above, so they fit in usize
    let data = Array3::from_shape_vec((dims.0 as usize, dims.1 as usize, dims.2 as usize), values)
        .map_err(|e| format_err(path, e.to_string()))?;
    Ok(Frames {
        data,
        single: dims.3,
    })
}

/// Read any numeric array as f64 with its shape (f32, f64, integers of any width, bool).
pub fn read_any_f64(path: &Path) -> Result<(Vec<usize>, Vec<f64>), NpyError> {
    read_any_f64_from_bytes(&read_file(path)?, path)
}

/// [`read_any_f64`] of a `.npy` file's bytes already in memory; `source` names it in errors.
pub fn read_any_f64_from_bytes(
    bytes: &[u8],
    source: &Path,
) -> Result<(Vec<usize>, Vec<f64>), NpyError> {
    let path = source;
    let h = parse_header(bytes, path)?;
    if h.fortran && h.shape.len() > 1 {
        return Err(fortran_error(path));
    }
    let Some(kind) = h.kind else {
        return Err(NpyError::DType {
            path: path.into(),
            dtype: h.descr,
            expected: "float32, float64, an integer type or bool",
        });
    };
    let (data, count) = data_bytes(bytes, &h, kind, path)?;
    // every dimension divides a count that fits in usize
    let shape: Vec<usize> = h.shape.iter().map(|&s| s as usize).collect();
    Ok((shape, decode(data, count, kind, h.little, path)?))
}

/// Read a 2D array of any supported dtype as f64, checking its shape.
pub fn read_2d(path: &Path, expected: Option<(usize, usize)>) -> Result<Array2<f64>, NpyError> {
    let (shape, v) = read_any_f64(path)?;
    shape_2d(path, shape, v, expected)
}

/// The 2-D check of [`read_2d`].
fn shape_2d(
    path: &Path,
    shape: Vec<usize>,
    v: Vec<f64>,
    expected: Option<(usize, usize)>,
) -> Result<Array2<f64>, NpyError> {
    let bad = |reason: String| NpyError::Shape {
        path: path.into(),
        shape: shape.iter().map(|&s| s as u64).collect(),
        reason,
    };
    crate::into_2d(&shape, v, expected, bad)
}

/// Write f32 frames atomically: `[H, W]` when `single` (and N = 1), else `[N, H, W]`.
pub fn write_frames_atomic(path: &Path, data: &Array3<f32>, single: bool) -> Result<(), NpyError> {
    write_f32_atomic(
        path,
        &crate::frames_shape(data, single),
        data.iter().copied(),
    )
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
    let mut tmp = crate::AtomicFile::create(path).map_err(io)?;
    {
        let mut bw = BufWriter::new(tmp.file());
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
    tmp.commit().map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(descr: &str, shape: &str, data: &[u8]) -> Vec<u8> {
        let mut h = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
        while (10 + h.len() + 1) % 64 != 0 {
            h.push(' ');
        }
        h.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(h.len() as u16).to_le_bytes());
        out.extend_from_slice(h.as_bytes());
        out.extend_from_slice(data);
        out
    }

    /// Integer frames of every width and both byte orders read as the values they hold,
    /// converted to f32 with one rounding (as numpy's `astype(float32)`): detector counts
    /// (uint16, int16, int32) and the shipped int8 stacks go through the CLI as through Python
    /// and C.
    #[test]
    fn integer_frames_of_every_width_read_as_their_values() {
        let values: [i64; 4] = [-3, 0, 1000, 40_000];
        let src = Path::new("t.npy");
        for (descr, size, signed) in [
            ("<i2", 2usize, true),
            (">i2", 2, true),
            ("<i4", 4, true),
            (">i4", 4, true),
            ("<i8", 8, true),
            ("<u2", 2, false),
            (">u2", 2, false),
            ("<u4", 4, false),
            ("<u8", 8, false),
        ] {
            let mut data = Vec::new();
            let mut expect = Vec::new();
            for &v in &values {
                // what the type holds of v (wrapping as numpy's astype would)
                let bits = (v as u64)
                    & if size == 8 {
                        u64::MAX
                    } else {
                        (1u64 << (8 * size)) - 1
                    };
                let held: f64 = if !signed {
                    bits as f64
                } else if size < 8 && bits >> (8 * size - 1) == 1 {
                    (bits as i64 - (1i64 << (8 * size))) as f64
                } else {
                    bits as i64 as f64
                };
                // every value here is exact in f64, and f32 rounds it once
                expect.push(held);
                let le = bits.to_le_bytes();
                if descr.starts_with('>') {
                    data.extend(le[..size].iter().rev());
                } else {
                    data.extend(&le[..size]);
                }
            }
            let f = read_frames_from_bytes(&npy(descr, "(2, 2)", &data), src).unwrap();
            assert!(f.single);
            let e32: Vec<f32> = expect.iter().map(|&x| x as f32).collect();
            assert_eq!(f.data.iter().copied().collect::<Vec<_>>(), e32, "{descr}");
            let (shape, any) = read_any_f64_from_bytes(&npy(descr, "(2, 2)", &data), src).unwrap();
            assert_eq!(shape, vec![2, 2]);
            assert_eq!(any, expect, "{descr}");
        }
        // one rounding to f32: 2^24 + 1 is not an f32 and rounds to even, as numpy
        let v: i64 = (1 << 24) + 1;
        let f = read_frames_from_bytes(&npy("<i8", "(1, 1)", &v.to_le_bytes()), src).unwrap();
        assert_eq!(f.data[[0, 0, 0]], 16_777_216.0);
        // bool is not a frame type
        assert!(read_frames_from_bytes(&npy("|b1", "(1, 1)", &[1]), src).is_err());
    }
}
