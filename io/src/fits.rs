//! FITS input and output: `.fits`, `.fit` and (gzip-compressed) `.fits.gz`, `.fit.gz`.
//!
//! # What is read
//!
//! One image: the primary HDU's when its `NAXIS` is not 0, otherwise the first `IMAGE` extension
//! (other extensions before it are skipped; a tile-compressed image — a `BINTABLE` with
//! `ZIMAGE = T` — is an error asking to `funpack` it). `NAXIS` 1, 2 or 3: a 2-D image
//! `[NAXIS2, NAXIS1]` is one frame, a 3-D cube `[NAXIS3, NAXIS2, NAXIS1]` is `NAXIS3` frames
//! (arrays are C order, `NAXIS1` the fastest axis: the layout astropy gives). `BITPIX` 8, 16, 32,
//! 64, -32, -64 (big-endian, as the standard says), `BSCALE`/`BZERO` applied (so unsigned 16-bit
//! data stored as `BITPIX = 16`, `BZERO = 32768` reads as 0…65535). **Integer pixels equal to
//! `BLANK` read as NaN** (as astropy does); `tetrad denoise` then refuses the frame naming the
//! pixel, and a bad-pixel map with one is refused the same way. `BLANK` in a floating-point HDU is
//! ignored (the standard forbids it there; NaN is the blank value of float data).
//!
//! # Strict and bounded
//!
//! - Header bytes must be printable ASCII; the header must end with an `END` card inside the
//!   file; the primary header must start with `SIMPLE = T`, an extension header with `XTENSION`.
//! - `BITPIX`, `NAXIS`, `NAXISn`, `PCOUNT`, `GCOUNT` must be integers in range; `NAXIS` over 3
//!   in the image read, or an axis of length 0, is an error naming the keyword.
//! - The data size `|BITPIX|/8 × GCOUNT × (PCOUNT + NAXIS1 × … × NAXISn)` is computed in checked
//!   arithmetic and must fit in the bytes after the header **before** anything is allocated for
//!   the pixels (the final padding of the last block may be missing, as astropy tolerates).
//! - `.gz`: decompressed in memory into a buffer that grows with the output (nothing is
//!   preallocated from the gzip trailer), stopping with an error past [`GZIP_LIMIT`] bytes of
//!   decompressed data (4 GiB: a stack of 17 000 frames of 120×120 pixels in f64, far over what
//!   tetrad needs; a gzip bomb costs at most that much memory). Concatenated gzip members are
//!   read as one stream; bytes after the last member are an error.
//!
//! Errors name the file, the HDU (0 = primary, 1 = first extension, …) and the keyword.
//!
//! # What is written
//!
//! A primary HDU with f32 pixels (`BITPIX = -32`), `NAXISn` from the shape (last axis =
//! `NAXIS1`), then the cards of a template header (the input's) that still hold: every card but
//! the structural ones (`SIMPLE`, `BITPIX`, `NAXIS*`, `EXTEND`, `BSCALE`, `BZERO`, `BLANK`,
//! `PCOUNT`, `GCOUNT`, `XTENSION`, `END`, `CHECKSUM`, `DATASUM`) and the statistics that no longer
//! do (`DATAMIN`, `DATAMAX`) or are meaningless in a primary HDU (`INHERIT`); `COMMENT` and
//! `HISTORY` are kept, and a `HISTORY` card saying tetrad wrote the file is added. Written
//! atomically (a temporary file in the target folder, renamed into place), gzip-compressed when
//! the path ends in `.gz`.
//!
//! # Why our own code
//!
//! The subset above (one image HDU, five `BITPIX`, scaling, copying cards) is small, and owning it
//! lets us keep it strict, bounded and fuzzed in-process (`io/tests/fuzz_readers.rs`).
//! `fitsio` binds cfitsio, a C library compiled at build time: a memory error in a C parser cannot
//! be caught or hardened from Rust (a fuzzing crash aborts the process) and it adds a C toolchain
//! to the build. `fitsrs` (0.4.x, pure Rust, nom) is a reader only — its documentation describes
//! it as "a fits image parser"/"FITS file reader" and offers no writer — so it would cover half of
//! the job and still need our writer and card handling. Compression uses `flate2` with its pure
//! Rust back end (miniz_oxide).

use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use ndarray::{Array2, Array3};

use crate::Frames;

/// FITS block size in bytes.
pub const BLOCK: usize = 2880;
/// Length of one header card.
pub const CARD: usize = 80;
/// The most decompressed bytes read from a `.gz` file (4 GiB).
pub const GZIP_LIMIT: u64 = 4 << 30;

/// Errors reading or writing FITS files.
#[derive(Debug, thiserror::Error)]
pub enum FitsError {
    /// The file could not be opened, read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A header keyword is missing or wrong.
    #[error("{path}: FITS HDU {hdu}: keyword {keyword}: {reason}")]
    Keyword {
        /// The file.
        path: PathBuf,
        /// The HDU (0 = primary).
        hdu: usize,
        /// The keyword (or `card N` for a card that has none).
        keyword: String,
        /// What is wrong.
        reason: String,
    },
    /// The file's structure is wrong (truncated header or data, no image, …).
    #[error("{path}: not a readable FITS file: HDU {hdu}: {reason}")]
    Format {
        /// The file.
        path: PathBuf,
        /// The HDU (0 = primary).
        hdu: usize,
        /// What is wrong.
        reason: String,
    },
    /// The gzip layer of a `.gz` file is wrong or over [`GZIP_LIMIT`].
    #[error("{path}: gzip: {reason}")]
    Gzip {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The image has the wrong number of dimensions for what is asked.
    #[error("{path}: shape {shape:?} {reason}")]
    Shape {
        /// The file.
        path: PathBuf,
        /// The image's shape, C order (`[NAXIS3, NAXIS2, NAXIS1]`).
        shape: Vec<u64>,
        /// What is wrong.
        reason: String,
    },
    /// Values that cannot be written (count not matching the shape, too many axes).
    #[error("{path}: cannot write FITS: {reason}")]
    Write {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

/// The cards of one HDU's header (80-byte printable-ASCII records, without `END`).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Header {
    cards: Vec<[u8; CARD]>,
}

/// A header value, parsed from a card's value field.
#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    /// A quoted string (trailing blanks removed, `''` unescaped).
    Str(String),
    /// `T` or `F`.
    Logical(bool),
    /// An integer.
    Int(i64),
    /// A finite real number (also written with a `D` exponent).
    Float(f64),
    /// An empty value field.
    Undefined,
}

impl Value {
    /// The value as a real number (integers and reals).
    pub fn as_f64(&self) -> Option<f64> {
        match *self {
            Value::Int(i) => Some(i as f64),
            Value::Float(f) => Some(f),
            _ => None,
        }
    }
}

fn card_keyword(card: &[u8; CARD]) -> &str {
    // cards are checked to be ASCII when read or built
    std::str::from_utf8(&card[..8]).unwrap_or("").trim_end()
}

/// Parse a card's value field (columns 11–80 after `= `); `Err` says why not.
fn parse_value(card: &[u8; CARD]) -> Result<Value, String> {
    if &card[8..10] != b"= " {
        return Err("has no value (no '= ' in columns 9–10)".into());
    }
    let field = std::str::from_utf8(&card[10..]).map_err(|_| "is not ASCII".to_string())?;
    let t = field.trim_start();
    if let Some(rest) = t.strip_prefix('\'') {
        let mut s = String::new();
        let mut chars = rest.chars().peekable();
        loop {
            match chars.next() {
                None => return Err("has an unterminated string".into()),
                Some('\'') if chars.peek() == Some(&'\'') => {
                    chars.next();
                    s.push('\'');
                }
                Some('\'') => break,
                Some(c) => s.push(c),
            }
        }
        let after: String = chars.collect();
        let after = after.trim_start();
        if !(after.is_empty() || after.starts_with('/')) {
            return Err(format!("has text after its string: '{after}'"));
        }
        return Ok(Value::Str(s.trim_end().to_string()));
    }
    let v = t.split('/').next().unwrap_or("").trim();
    if v.is_empty() {
        return Ok(Value::Undefined);
    }
    match v {
        "T" => return Ok(Value::Logical(true)),
        "F" => return Ok(Value::Logical(false)),
        _ => {}
    }
    let digits = v.strip_prefix(['+', '-']).unwrap_or(v);
    if !digits.is_empty() && digits.bytes().all(|b| b.is_ascii_digit()) {
        return v
            .strip_prefix('+')
            .unwrap_or(v)
            .parse::<i64>()
            .map(Value::Int)
            .map_err(|_| format!("integer {v} is out of range"));
    }
    if v.bytes()
        .all(|b| b.is_ascii_digit() || matches!(b, b'+' | b'-' | b'.' | b'E' | b'e' | b'D' | b'd'))
    {
        let f: f64 = v
            .replace(['D', 'd'], "E")
            .parse()
            .map_err(|_| format!("'{v}' is not a number"))?;
        if f.is_finite() {
            return Ok(Value::Float(f));
        }
        return Err(format!("{v} is not finite"));
    }
    Err(format!("'{v}' is not a FITS value"))
}

impl Header {
    /// An empty header.
    pub fn new() -> Self {
        Self::default()
    }

    /// The cards, 80 characters each, in file order (without `END`).
    pub fn cards(&self) -> impl Iterator<Item = &str> {
        self.cards
            .iter()
            .map(|c| std::str::from_utf8(c).unwrap_or(""))
    }

    /// The number of cards.
    pub fn len(&self) -> usize {
        self.cards.len()
    }

    /// Whether there is no card.
    pub fn is_empty(&self) -> bool {
        self.cards.is_empty()
    }

    /// The value of the first card with this keyword: `None` when there is none, `Some(Err)`
    /// saying why its value field does not parse.
    pub fn get(&self, keyword: &str) -> Option<Result<Value, String>> {
        self.cards
            .iter()
            .find(|c| card_keyword(c) == keyword)
            .map(parse_value)
    }

    /// The text of every `HISTORY` card, in order.
    pub fn history(&self) -> Vec<String> {
        self.commentary("HISTORY")
    }

    /// The text (columns 9–80, trailing blanks removed) of every card with this commentary
    /// keyword (`HISTORY`, `COMMENT`).
    pub fn commentary(&self, keyword: &str) -> Vec<String> {
        self.cards
            .iter()
            .filter(|c| card_keyword(c) == keyword)
            .map(|c| String::from_utf8_lossy(&c[8..]).trim_end().to_string())
            .collect()
    }

    /// Append a card. `text` is padded to 80 characters; it must be printable ASCII, at most 80
    /// characters, and not an `END` card.
    pub fn push_card(&mut self, text: &str) -> Result<(), String> {
        if text.len() > CARD || !text.bytes().all(|b| (0x20..=0x7e).contains(&b)) {
            return Err(format!(
                "a card must be at most 80 printable ASCII characters: {text:?}"
            ));
        }
        let mut c = [b' '; CARD];
        c[..text.len()].copy_from_slice(text.as_bytes());
        if card_keyword(&c) == "END" {
            return Err("END cannot be added as a card".into());
        }
        self.cards.push(c);
        Ok(())
    }

    /// Whether a card with this keyword is copied into a file written from this header.
    pub fn is_kept(keyword: &str) -> bool {
        const DROPPED: [&str; 16] = [
            "SIMPLE", "BITPIX", "NAXIS", "EXTEND", "BSCALE", "BZERO", "BLANK", "PCOUNT", "GCOUNT",
            "XTENSION", "END", "CHECKSUM", "DATASUM", "DATAMIN", "DATAMAX", "INHERIT",
        ];
        let naxis_n = keyword
            .strip_prefix("NAXIS")
            .is_some_and(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()));
        !(naxis_n || DROPPED.contains(&keyword))
    }

    /// The cards that a file written from this header copies (see [`Header::is_kept`]).
    pub fn kept_cards(&self) -> impl Iterator<Item = &str> {
        self.cards
            .iter()
            .filter(|c| Self::is_kept(card_keyword(c)))
            .map(|c| std::str::from_utf8(c).unwrap_or(""))
    }
}

/// An image read from a FITS file.
#[derive(Clone, Debug, PartialEq)]
pub struct Image<T> {
    /// C-order shape: `[NAXIS2, NAXIS1]` or `[NAXIS3, NAXIS2, NAXIS1]` (or `[NAXIS1]`).
    pub shape: Vec<usize>,
    /// The physical values (`BZERO + BSCALE × stored`), C order.
    pub data: Vec<T>,
    /// The header of the HDU the image came from.
    pub header: Header,
    /// That HDU's index (0 = primary).
    pub hdu: usize,
}

/// Pixel types the reader produces.
pub trait Pixel: Copy + sealed::Sealed {
    /// From a physical value computed in f64.
    fn from_f64(v: f64) -> Self;
    /// From a stored f32 (exact, keeping the bits for f32).
    fn from_f32(v: f32) -> Self;
}
mod sealed {
    pub trait Sealed {}
    impl Sealed for f32 {}
    impl Sealed for f64 {}
}
impl Pixel for f32 {
    fn from_f64(v: f64) -> Self {
        v as f32
    }
    fn from_f32(v: f32) -> Self {
        v
    }
}
impl Pixel for f64 {
    fn from_f64(v: f64) -> Self {
        v
    }
    fn from_f32(v: f32) -> Self {
        f64::from(v)
    }
}

struct Ctx<'a> {
    path: &'a Path,
    hdu: usize,
}

impl Ctx<'_> {
    fn kw(&self, keyword: &str, reason: impl Into<String>) -> FitsError {
        FitsError::Keyword {
            path: self.path.into(),
            hdu: self.hdu,
            keyword: keyword.into(),
            reason: reason.into(),
        }
    }
    fn format(&self, reason: impl Into<String>) -> FitsError {
        FitsError::Format {
            path: self.path.into(),
            hdu: self.hdu,
            reason: reason.into(),
        }
    }

    /// An integer keyword (`default` when absent).
    fn int(&self, h: &Header, keyword: &str, default: Option<i64>) -> Result<i64, FitsError> {
        match h.get(keyword) {
            None => default.ok_or_else(|| self.kw(keyword, "is missing")),
            Some(Ok(Value::Int(i))) => Ok(i),
            Some(Ok(v)) => Err(self.kw(keyword, format!("must be an integer, not {v:?}"))),
            Some(Err(e)) => Err(self.kw(keyword, e)),
        }
    }

    /// A real keyword (`default` when absent).
    fn real(&self, h: &Header, keyword: &str, default: f64) -> Result<f64, FitsError> {
        match h.get(keyword) {
            None => Ok(default),
            Some(Ok(v)) => v
                .as_f64()
                .ok_or_else(|| self.kw(keyword, format!("must be a number, not {v:?}"))),
            Some(Err(e)) => Err(self.kw(keyword, e)),
        }
    }
}

/// Parse the header starting at `offset`; returns it and the offset of its data.
fn parse_header(bytes: &[u8], offset: usize, cx: &Ctx) -> Result<(Header, usize), FitsError> {
    let mut cards = Vec::new();
    let mut at = offset;
    loop {
        let Some(block) = at.checked_add(BLOCK).and_then(|e| bytes.get(at..e)) else {
            return Err(cx.format(format!(
                "header truncated at byte {} (no END card)",
                bytes.len()
            )));
        };
        at += BLOCK;
        for c in block.chunks_exact(CARD) {
            let n = cards.len() + 1;
            let card: [u8; CARD] = c.try_into().unwrap_or([b' '; CARD]);
            if let Some(b) = card.iter().find(|b| !(0x20..=0x7e).contains(*b)) {
                return Err(cx.kw(
                    &format!("card {n}"),
                    format!("byte 0x{b:02x} is not printable ASCII"),
                ));
            }
            if card_keyword(&card) == "END" {
                return Ok((Header { cards }, at));
            }
            cards.push(card);
        }
    }
}

/// Sizes of one HDU.
struct Layout {
    bitpix: i64,
    /// `NAXIS1`, `NAXIS2`, … (FITS order).
    axes: Vec<u64>,
    /// Bytes of data (without padding).
    data_len: u64,
}

fn layout(h: &Header, cx: &Ctx) -> Result<Layout, FitsError> {
    let bitpix = cx.int(h, "BITPIX", None)?;
    if ![8, 16, 32, 64, -32, -64].contains(&bitpix) {
        return Err(cx.kw(
            "BITPIX",
            format!("is {bitpix}; FITS allows 8, 16, 32, 64, -32, -64"),
        ));
    }
    let naxis = cx.int(h, "NAXIS", None)?;
    if !(0..=999).contains(&naxis) {
        return Err(cx.kw("NAXIS", format!("is {naxis}; FITS allows 0 to 999")));
    }
    let mut axes = Vec::with_capacity(naxis as usize);
    for n in 1..=naxis {
        let k = format!("NAXIS{n}");
        let v = cx.int(h, &k, None)?;
        let v = u64::try_from(v).map_err(|_| cx.kw(&k, format!("is {v}, negative")))?;
        axes.push(v);
    }
    let pcount = cx.int(h, "PCOUNT", Some(0))?;
    let gcount = cx.int(h, "GCOUNT", Some(1))?;
    let pcount = u64::try_from(pcount).map_err(|_| cx.kw("PCOUNT", "is negative"))?;
    let gcount = u64::try_from(gcount).map_err(|_| cx.kw("GCOUNT", "is negative"))?;
    let too_big = || cx.format("the data size from BITPIX × NAXISn overflows");
    let data_len = if naxis == 0 {
        0
    } else {
        let product = axes
            .iter()
            .try_fold(1u64, |a, &d| a.checked_mul(d))
            .ok_or_else(too_big)?;
        product
            .checked_add(pcount)
            .and_then(|p| p.checked_mul(gcount))
            .and_then(|p| p.checked_mul(bitpix.unsigned_abs() / 8))
            .ok_or_else(too_big)?
    };
    Ok(Layout {
        bitpix,
        axes,
        data_len,
    })
}

/// Locate the image HDU: its header, layout and the offset of its data.
fn find_image(bytes: &[u8], path: &Path) -> Result<(Header, Layout, usize, usize), FitsError> {
    let mut cx = Ctx { path, hdu: 0 };
    if bytes.len() < BLOCK || !bytes.starts_with(b"SIMPLE  =") {
        return Err(cx.format("does not start with a SIMPLE card (not a FITS file)"));
    }
    let (h, data_at) = parse_header(bytes, 0, &cx)?;
    match h.get("SIMPLE") {
        Some(Ok(Value::Logical(true))) => {}
        _ => {
            return Err(cx.kw(
                "SIMPLE",
                "must be T (a file conforming to the FITS standard)",
            ));
        }
    }
    if let Some(Ok(Value::Logical(true))) = h.get("GROUPS") {
        return Err(cx.kw("GROUPS", "random-groups files are not images"));
    }
    let lay = layout(&h, &cx)?;
    if !lay.axes.is_empty() {
        return Ok((h, lay, data_at, 0));
    }
    let mut at = data_at;
    loop {
        cx.hdu += 1;
        if at >= bytes.len() {
            return Err(FitsError::Format {
                path: path.into(),
                hdu: 0,
                reason: "the primary HDU is empty (NAXIS = 0) and no IMAGE extension follows"
                    .into(),
            });
        }
        if !bytes[at..].starts_with(b"XTENSION=") {
            return Err(cx.format("does not start with an XTENSION card"));
        }
        let (h, data_at) = parse_header(bytes, at, &cx)?;
        let xt = match h.get("XTENSION") {
            Some(Ok(Value::Str(s))) => s,
            _ => return Err(cx.kw("XTENSION", "must be a string")),
        };
        let lay = layout(&h, &cx)?;
        if xt == "IMAGE" {
            if cx.int(&h, "PCOUNT", Some(0))? != 0 {
                return Err(cx.kw("PCOUNT", "must be 0 in an IMAGE extension"));
            }
            if cx.int(&h, "GCOUNT", Some(1))? != 1 {
                return Err(cx.kw("GCOUNT", "must be 1 in an IMAGE extension"));
            }
            if lay.axes.is_empty() {
                // an empty image extension: look further
            } else {
                return Ok((h, lay, data_at, cx.hdu));
            }
        }
        if xt == "BINTABLE" && matches!(h.get("ZIMAGE"), Some(Ok(Value::Logical(true)))) {
            return Err(cx.kw(
                "ZIMAGE",
                "a tile-compressed image (fpack) is not supported; decompress it first (funpack)",
            ));
        }
        let padded = lay
            .data_len
            .checked_add(BLOCK as u64 - 1)
            .map(|l| l / BLOCK as u64 * BLOCK as u64)
            .and_then(|l| usize::try_from(l).ok())
            .and_then(|l| data_at.checked_add(l))
            .ok_or_else(|| cx.format("the data size overflows"))?;
        let end = (data_at as u64).checked_add(lay.data_len);
        if end.is_none_or(|e| e > bytes.len() as u64) {
            return Err(cx.format(format!(
                "{xt} extension data truncated ({} bytes needed, {} left)",
                lay.data_len,
                bytes.len() - data_at
            )));
        }
        at = padded;
    }
}

/// Read the image of a FITS file's bytes in memory; `source` names it in errors.
pub fn read_image_from_bytes<T: Pixel>(bytes: &[u8], source: &Path) -> Result<Image<T>, FitsError> {
    let path = source;
    let (header, lay, data_at, hdu) = find_image(bytes, path)?;
    let cx = Ctx { path, hdu };
    if lay.axes.len() > 3 {
        return Err(cx.kw(
            "NAXIS",
            format!(
                "is {}; tetrad reads 2-D images and 3-D cubes (NAXIS3 = frames)",
                lay.axes.len()
            ),
        ));
    }
    if let Some(i) = lay.axes.iter().position(|&a| a == 0) {
        return Err(cx.kw(&format!("NAXIS{}", i + 1), "is 0 (an empty axis)"));
    }
    let left = bytes.len() - data_at;
    let len = usize::try_from(lay.data_len)
        .ok()
        .filter(|&l| l <= left)
        .ok_or_else(|| {
            cx.format(format!(
                "data truncated: BITPIX {} × NAXISn {:?} needs {} bytes, {left} left",
                lay.bitpix, lay.axes, lay.data_len
            ))
        })?;
    let raw = &bytes[data_at..data_at + len];
    let scale = cx.real(&header, "BSCALE", 1.0)?;
    let zero = cx.real(&header, "BZERO", 0.0)?;
    if scale == 0.0 {
        return Err(cx.kw("BSCALE", "is 0"));
    }
    let blank = if lay.bitpix > 0 {
        match header.get("BLANK") {
            None => None,
            Some(_) => Some(cx.int(&header, "BLANK", None)?),
        }
    } else {
        None
    };
    let data = decode::<T>(raw, lay.bitpix, scale, zero, blank);
    // the sizes were checked against the data, so each axis fits in usize
    let shape = lay.axes.iter().rev().map(|&a| a as usize).collect();
    Ok(Image {
        shape,
        data,
        header,
        hdu,
    })
}

fn decode<T: Pixel>(raw: &[u8], bitpix: i64, scale: f64, zero: f64, blank: Option<i64>) -> Vec<T> {
    let unscaled = scale == 1.0 && zero == 0.0;
    let phys = |v: i64| -> T {
        if blank == Some(v) {
            T::from_f64(f64::NAN)
        } else if unscaled {
            T::from_f64(v as f64)
        } else {
            T::from_f64(zero + scale * v as f64)
        }
    };
    let n = raw.len() / (bitpix.unsigned_abs() as usize / 8);
    let mut out = Vec::with_capacity(n);
    match bitpix {
        8 => out.extend(raw.iter().map(|&b| phys(i64::from(b)))),
        16 => out.extend(
            raw.chunks_exact(2)
                .map(|c| phys(i64::from(i16::from_be_bytes([c[0], c[1]])))),
        ),
        32 => out.extend(
            raw.chunks_exact(4)
                .map(|c| phys(i64::from(i32::from_be_bytes([c[0], c[1], c[2], c[3]])))),
        ),
        64 => out.extend(raw.chunks_exact(8).map(|c| {
            let mut b = [0u8; 8];
            b.copy_from_slice(c);
            phys(i64::from_be_bytes(b))
        })),
        -32 => out.extend(raw.chunks_exact(4).map(|c| {
            let v = f32::from_be_bytes([c[0], c[1], c[2], c[3]]);
            if unscaled {
                T::from_f32(v)
            } else {
                T::from_f64(zero + scale * f64::from(v))
            }
        })),
        _ => out.extend(raw.chunks_exact(8).map(|c| {
            let mut b = [0u8; 8];
            b.copy_from_slice(c);
            let v = f64::from_be_bytes(b);
            T::from_f64(if unscaled { v } else { zero + scale * v })
        })),
    }
    out
}

/// Decompress gzip data in memory, at most `limit` bytes of output.
pub fn gunzip(bytes: &[u8], source: &Path, limit: u64) -> Result<Vec<u8>, FitsError> {
    let gz = |reason: String| FitsError::Gzip {
        path: source.into(),
        reason,
    };
    if !bytes.starts_with(&[0x1f, 0x8b]) {
        return Err(gz("no gzip magic bytes (1f 8b) at the start".into()));
    }
    let mut out = Vec::new();
    let mut dec = flate2::read::MultiGzDecoder::new(bytes).take(limit.saturating_add(1));
    dec.read_to_end(&mut out).map_err(|e| gz(e.to_string()))?;
    if out.len() as u64 > limit {
        return Err(gz(format!(
            "decompresses to more than {limit} bytes (the limit)"
        )));
    }
    Ok(out)
}

/// Whether a path names a gzip-compressed FITS file (ends in `.gz`, any case).
pub fn is_gz(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("gz"))
}

fn read_file(path: &Path) -> Result<Vec<u8>, FitsError> {
    let bytes = std::fs::read(path).map_err(|source| FitsError::Io {
        path: path.into(),
        source,
    })?;
    if is_gz(path) {
        gunzip(&bytes, path, GZIP_LIMIT)
    } else {
        Ok(bytes)
    }
}

/// Read the image of a FITS file (`.gz`: decompressed first).
pub fn read_image<T: Pixel>(path: &Path) -> Result<Image<T>, FitsError> {
    read_image_from_bytes(&read_file(path)?, path)
}

fn frames_of(img: Image<f32>, path: &Path) -> Result<(Frames, Header), FitsError> {
    let shape: Vec<u64> = img.shape.iter().map(|&s| s as u64).collect();
    let (dims, single) = match img.shape.as_slice() {
        [h, w] => ((1, *h, *w), true),
        [n, h, w] => ((*n, *h, *w), false),
        _ => {
            return Err(FitsError::Shape {
                path: path.into(),
                shape,
                reason: "must be [H, W] (NAXIS = 2: one frame) or [N, H, W] (NAXIS = 3: a stack)"
                    .into(),
            });
        }
    };
    let data = Array3::from_shape_vec(dims, img.data).map_err(|e| FitsError::Shape {
        path: path.into(),
        shape,
        reason: e.to_string(),
    })?;
    Ok((Frames { data, single }, img.header))
}

/// Read frames and the image's header from a FITS file.
pub fn read_frames(path: &Path) -> Result<(Frames, Header), FitsError> {
    frames_of(read_image(path)?, path)
}

/// [`read_frames`] of a (not compressed) FITS file's bytes in memory.
pub fn read_frames_from_bytes(bytes: &[u8], source: &Path) -> Result<(Frames, Header), FitsError> {
    frames_of(read_image_from_bytes(bytes, source)?, source)
}

/// [`read_frames`] of a `.fits.gz` file's bytes in memory, decompressing at most `limit` bytes.
pub fn read_frames_from_gz_bytes(
    bytes: &[u8],
    source: &Path,
    limit: u64,
) -> Result<(Frames, Header), FitsError> {
    read_frames_from_bytes(&gunzip(bytes, source, limit)?, source)
}

/// Read the image as f64 with its C-order shape.
pub fn read_any_f64(path: &Path) -> Result<(Vec<usize>, Vec<f64>), FitsError> {
    let img = read_image::<f64>(path)?;
    Ok((img.shape, img.data))
}

/// [`read_any_f64`] of a (not compressed) FITS file's bytes in memory.
pub fn read_any_f64_from_bytes(
    bytes: &[u8],
    source: &Path,
) -> Result<(Vec<usize>, Vec<f64>), FitsError> {
    let img = read_image_from_bytes::<f64>(bytes, source)?;
    Ok((img.shape, img.data))
}

/// Read a 2-D image as f64, checking its shape (`[rows, cols]` = `[NAXIS2, NAXIS1]`).
pub fn read_2d(path: &Path, expected: Option<(usize, usize)>) -> Result<Array2<f64>, FitsError> {
    let (shape, v) = read_any_f64(path)?;
    let bad = |reason: String| FitsError::Shape {
        path: path.into(),
        shape: shape.iter().map(|&s| s as u64).collect(),
        reason,
    };
    crate::into_2d(&shape, v, expected, bad)
}

fn push_fixed(out: &mut Vec<u8>, key: &str, value: &str) {
    let s = format!("{key:<8}= {value:>20}");
    push_text(out, &s);
}

fn push_text(out: &mut Vec<u8>, s: &str) {
    let mut c = [b' '; CARD];
    let n = s.len().min(CARD);
    c[..n].copy_from_slice(&s.as_bytes()[..n]);
    out.extend_from_slice(&c);
}

fn pad(out: &mut Vec<u8>, byte: u8) {
    let r = out.len() % BLOCK;
    if r != 0 {
        out.resize(out.len() + BLOCK - r, byte);
    }
}

/// The bytes of a FITS file holding f32 `values` of C-order `shape` (last axis = `NAXIS1`), with
/// the kept cards of `template` (see the module docs).
pub fn to_bytes(
    shape: &[u64],
    values: impl Iterator<Item = f32>,
    template: Option<&Header>,
    source: &Path,
) -> Result<Vec<u8>, FitsError> {
    let bad = |reason: String| FitsError::Write {
        path: source.into(),
        reason,
    };
    if shape.len() > 999 {
        return Err(bad(format!("{} axes (FITS allows 999)", shape.len())));
    }
    let count = shape
        .iter()
        .try_fold(1u64, |a, &d| a.checked_mul(d))
        .filter(|&c| c.checked_mul(4).is_some_and(|b| b <= i64::MAX as u64))
        .ok_or_else(|| bad(format!("shape {shape:?} is too large")))?;
    let mut out = Vec::new();
    push_fixed(&mut out, "SIMPLE", "T");
    push_fixed(&mut out, "BITPIX", "-32");
    push_fixed(&mut out, "NAXIS", &shape.len().to_string());
    for (i, d) in shape.iter().rev().enumerate() {
        push_fixed(&mut out, &format!("NAXIS{}", i + 1), &d.to_string());
    }
    if let Some(h) = template {
        for c in h.kept_cards() {
            push_text(&mut out, c);
        }
    }
    push_text(
        &mut out,
        &format!(
            "HISTORY tetrad {} wrote this file (f32 pixels)",
            env!("CARGO_PKG_VERSION")
        ),
    );
    push_text(&mut out, "END");
    pad(&mut out, b' ');
    let start = out.len();
    for v in values {
        out.extend_from_slice(&v.to_be_bytes());
    }
    let written = ((out.len() - start) / 4) as u64;
    if written != count {
        return Err(bad(format!(
            "{written} values for shape {shape:?} ({count} expected)"
        )));
    }
    pad(&mut out, 0);
    Ok(out)
}

/// Write f32 values of C-order `shape` atomically, with the kept cards of `template`;
/// gzip-compressed when the path ends in `.gz`.
pub fn write_f32_atomic(
    path: &Path,
    shape: &[u64],
    values: impl Iterator<Item = f32>,
    template: Option<&Header>,
) -> Result<(), FitsError> {
    let io = |source: std::io::Error| FitsError::Io {
        path: path.into(),
        source,
    };
    let mut bytes = to_bytes(shape, values, template, path)?;
    if is_gz(path) {
        let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        enc.write_all(&bytes).map_err(io)?;
        bytes = enc.finish().map_err(io)?;
    }
    crate::write_bytes_atomic(path, &bytes).map_err(io)
}

/// Write f32 frames atomically: `[H, W]` (NAXIS = 2) when `single` (and N = 1), else
/// `[N, H, W]` (NAXIS = 3), with the kept cards of `template`.
pub fn write_frames_atomic(
    path: &Path,
    data: &Array3<f32>,
    single: bool,
    template: Option<&Header>,
) -> Result<(), FitsError> {
    write_f32_atomic(
        path,
        &crate::frames_shape(data, single),
        data.iter().copied(),
        template,
    )
}
