//! A small, strict reader and writer for the `.npz` files learned bases are stored in: a zip
//! archive of `.npy` members, written *stored* (uncompressed), as `numpy.savez` does. numpy reads
//! these files with `np.load`, and files made by `np.savez` (not `savez_compressed`) load here.
//!
//! Only what basis files need is supported: little-endian `f4`, `f8`, `u1`, `i8`, `u8` arrays in C
//! order. Everything else is an error naming the member and the reason, never a panic.

use std::collections::BTreeMap;

use crate::BasisError;

/// One array of an archive: shape and values (converted to f64, exact for every supported type
/// except 64-bit integers above 2^53, which basis files never hold).
#[derive(Clone, Debug, PartialEq)]
pub struct NpyArray {
    /// Shape, C order.
    pub shape: Vec<usize>,
    /// Values, C order.
    pub data: NpyData,
}

/// The values of an [`NpyArray`].
#[derive(Clone, Debug, PartialEq)]
pub enum NpyData {
    /// `<f4`.
    F32(Vec<f32>),
    /// `<f8`.
    F64(Vec<f64>),
    /// `|u1` (also used for UTF-8 text such as the metadata JSON).
    U8(Vec<u8>),
    /// `<i8`.
    I64(Vec<i64>),
}

impl NpyArray {
    /// An f32 array.
    pub fn f32(shape: Vec<usize>, data: Vec<f32>) -> Self {
        NpyArray {
            shape,
            data: NpyData::F32(data),
        }
    }

    /// Bytes as a 1-D `u8` array.
    pub fn bytes(data: Vec<u8>) -> Self {
        NpyArray {
            shape: vec![data.len()],
            data: NpyData::U8(data),
        }
    }

    /// An i64 array.
    pub fn i64(shape: Vec<usize>, data: Vec<i64>) -> Self {
        NpyArray {
            shape,
            data: NpyData::I64(data),
        }
    }

    /// Number of values.
    pub fn len(&self) -> usize {
        match &self.data {
            NpyData::F32(v) => v.len(),
            NpyData::F64(v) => v.len(),
            NpyData::U8(v) => v.len(),
            NpyData::I64(v) => v.len(),
        }
    }

    /// Whether the array has no value.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Values as f32 (f64 rounded).
    pub fn to_f32(&self) -> Vec<f32> {
        match &self.data {
            NpyData::F32(v) => v.clone(),
            NpyData::F64(v) => v.iter().map(|&x| x as f32).collect(),
            NpyData::U8(v) => v.iter().map(|&x| f32::from(x)).collect(),
            NpyData::I64(v) => v.iter().map(|&x| x as f32).collect(),
        }
    }

    /// Values as i64 (floats must be integral).
    pub fn to_i64(&self) -> Option<Vec<i64>> {
        let f = |x: f64| (x.fract() == 0.0 && x.is_finite()).then_some(x as i64);
        match &self.data {
            NpyData::I64(v) => Some(v.clone()),
            NpyData::U8(v) => Some(v.iter().map(|&x| i64::from(x)).collect()),
            NpyData::F32(v) => v.iter().map(|&x| f(f64::from(x))).collect(),
            NpyData::F64(v) => v.iter().map(|&x| f(x)).collect(),
        }
    }

    fn descr(&self) -> &'static str {
        match &self.data {
            NpyData::F32(_) => "<f4",
            NpyData::F64(_) => "<f8",
            NpyData::U8(_) => "|u1",
            NpyData::I64(_) => "<i8",
        }
    }

    /// Serialise as a version 1.0 `.npy` file.
    pub fn to_npy(&self) -> Vec<u8> {
        let shape = match self.shape.len() {
            1 => format!("({},)", self.shape[0]),
            _ => format!(
                "({})",
                self.shape
                    .iter()
                    .map(|d| d.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        };
        let mut header = format!(
            "{{'descr': '{}', 'fortran_order': False, 'shape': {}, }}",
            self.descr(),
            shape
        );
        // magic (6) + version (2) + length (2) + header + '\n' is a multiple of 64
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut out = Vec::with_capacity(10 + header.len() + self.len() * 8);
        out.extend_from_slice(b"\x93NUMPY\x01\x00");
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        match &self.data {
            NpyData::F32(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
            NpyData::F64(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
            NpyData::U8(v) => out.extend_from_slice(v),
            NpyData::I64(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        }
        out
    }

    /// Parse a `.npy` file (`member` names it in errors).
    pub fn from_npy(bytes: &[u8], member: &str) -> Result<Self, BasisError> {
        let bad = |why: String| BasisError::File(format!("member {member}: {why}"));
        if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
            return Err(bad("not a .npy array (bad magic)".into()));
        }
        let (hlen, start) = match bytes[6] {
            1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
            2 | 3 if bytes.len() >= 12 => (
                u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
                12,
            ),
            v => return Err(bad(format!("unsupported .npy version {v}"))),
        };
        let header = bytes
            .get(start..start + hlen)
            .and_then(|h| std::str::from_utf8(h).ok())
            .ok_or_else(|| bad("truncated or non-UTF-8 header".into()))?;
        let field = |key: &str| -> Result<&str, BasisError> {
            let k = format!("'{key}':");
            let i = header
                .find(&k)
                .ok_or_else(|| bad(format!("header lacks '{key}'")))?;
            Ok(header[i + k.len()..].trim_start())
        };
        let descr = field("descr")?;
        let descr = descr
            .strip_prefix('\'')
            .and_then(|d| d.split('\'').next())
            .ok_or_else(|| bad("unreadable descr".into()))?;
        if !field("fortran_order")?.starts_with("False") {
            return Err(bad("Fortran-order arrays are not supported".into()));
        }
        let shape_txt = field("shape")?;
        let shape_txt = shape_txt
            .strip_prefix('(')
            .and_then(|s| s.split(')').next())
            .ok_or_else(|| bad("unreadable shape".into()))?;
        let shape = shape_txt
            .split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(|s| s.parse::<usize>())
            .collect::<Result<Vec<_>, _>>()
            .map_err(|_| bad(format!("unreadable shape ({shape_txt})")))?;
        let n = shape
            .iter()
            .try_fold(1usize, |a, &d| a.checked_mul(d))
            .ok_or_else(|| bad("shape overflows".into()))?;
        let body = &bytes[start + hlen..];
        let size = match descr {
            "<f4" => 4,
            "<f8" | "<i8" => 8,
            "|u1" | "<u1" => 1,
            other => return Err(bad(format!("unsupported dtype '{other}'"))),
        };
        // checked: a shape whose byte count wraps around (e.g. 2^62 f4 values = 2^64 bytes)
        // must not pass for an empty array
        let expected = n
            .checked_mul(size)
            .ok_or_else(|| bad(format!("shape {shape:?} overflows")))?;
        if body.len() != expected {
            return Err(bad(format!(
                "holds {} bytes of data for shape {shape:?} ({expected} expected): truncated or corrupt",
                body.len(),
            )));
        }
        let data = match descr {
            "<f4" => NpyData::F32(
                body.chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect(),
            ),
            "<f8" => NpyData::F64(
                body.chunks_exact(8)
                    .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
                    .collect(),
            ),
            "<i8" => NpyData::I64(
                body.chunks_exact(8)
                    .map(|c| i64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
                    .collect(),
            ),
            _ => NpyData::U8(body.to_vec()),
        };
        Ok(NpyArray { shape, data })
    }
}

/// CRC-32 (IEEE, as zip uses it).
fn crc32(data: &[u8]) -> u32 {
    let mut table = [0u32; 256];
    for (i, t) in table.iter_mut().enumerate() {
        let mut c = i as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
        *t = c;
    }
    let mut crc = 0xFFFF_FFFFu32;
    for &b in data {
        crc = table[((crc ^ u32::from(b)) & 0xFF) as usize] ^ (crc >> 8);
    }
    !crc
}

/// Serialise arrays as a stored `.npz` archive (members `NAME.npy`, in name order).
pub fn write_npz(arrays: &BTreeMap<String, NpyArray>) -> Vec<u8> {
    let mut out = Vec::new();
    let mut central = Vec::new();
    for (name, arr) in arrays {
        let fname = format!("{name}.npy");
        let body = arr.to_npy();
        let crc = crc32(&body);
        let offset = out.len() as u32;
        let common = |v: &mut Vec<u8>| {
            v.extend_from_slice(&20u16.to_le_bytes()); // version needed
            v.extend_from_slice(&0u16.to_le_bytes()); // flags
            v.extend_from_slice(&0u16.to_le_bytes()); // stored
            v.extend_from_slice(&0u16.to_le_bytes()); // time
            v.extend_from_slice(&0x21u16.to_le_bytes()); // date 1980-01-01
            v.extend_from_slice(&crc.to_le_bytes());
            v.extend_from_slice(&(body.len() as u32).to_le_bytes());
            v.extend_from_slice(&(body.len() as u32).to_le_bytes());
            v.extend_from_slice(&(fname.len() as u16).to_le_bytes());
            v.extend_from_slice(&0u16.to_le_bytes()); // extra
        };
        out.extend_from_slice(&0x0403_4b50u32.to_le_bytes());
        common(&mut out);
        out.extend_from_slice(fname.as_bytes());
        out.extend_from_slice(&body);
        central.extend_from_slice(&0x0201_4b50u32.to_le_bytes());
        central.extend_from_slice(&20u16.to_le_bytes()); // made by
        common(&mut central);
        central.extend_from_slice(&[0u8; 6]); // comment length, disk, internal attr
        central.extend_from_slice(&0u32.to_le_bytes()); // external attr
        central.extend_from_slice(&offset.to_le_bytes());
        central.extend_from_slice(fname.as_bytes());
    }
    let cd_offset = out.len() as u32;
    out.extend_from_slice(&central);
    out.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
    out.extend_from_slice(&[0u8; 4]);
    out.extend_from_slice(&(arrays.len() as u16).to_le_bytes());
    out.extend_from_slice(&(arrays.len() as u16).to_le_bytes());
    out.extend_from_slice(&(central.len() as u32).to_le_bytes());
    out.extend_from_slice(&cd_offset.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    out
}

/// Parse a stored `.npz` archive into its arrays (member names without `.npy`).
pub fn read_npz(bytes: &[u8]) -> Result<BTreeMap<String, NpyArray>, BasisError> {
    let bad = |why: &str| BasisError::File(format!("not a readable .npz archive: {why}"));
    let u16_at = |i: usize| -> Result<usize, BasisError> {
        bytes
            .get(i..i + 2)
            .map(|b| u16::from_le_bytes([b[0], b[1]]) as usize)
            .ok_or_else(|| bad("truncated"))
    };
    let u32_at = |i: usize| -> Result<usize, BasisError> {
        bytes
            .get(i..i + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
            .ok_or_else(|| bad("truncated"))
    };
    if bytes.len() < 22 {
        return Err(bad("too short"));
    }
    // end of central directory: scan back over a possible comment
    let lo = bytes.len().saturating_sub(22 + 65_535);
    let eocd = (lo..=bytes.len() - 22)
        .rev()
        .find(|&i| bytes[i..i + 4] == 0x0605_4b50u32.to_le_bytes())
        .ok_or_else(|| bad("no end-of-central-directory record (truncated?)"))?;
    let entries = u16_at(eocd + 10)?;
    let mut p = u32_at(eocd + 16)?;
    let mut out = BTreeMap::new();
    // bytes of member data read so far: members may not overlap, so their sum cannot exceed
    // the archive (central entries pointing at one member under many names would otherwise
    // make a small file decode to many copies of it)
    let mut member_bytes = 0usize;
    for _ in 0..entries {
        if u32_at(p)? != 0x0201_4b50 {
            return Err(bad("corrupt central directory"));
        }
        let method = u16_at(p + 10)?;
        let crc = u32_at(p + 16)? as u32;
        let csize = u32_at(p + 20)?;
        let nlen = u16_at(p + 28)?;
        let elen = u16_at(p + 30)?;
        let clen = u16_at(p + 32)?;
        let local = u32_at(p + 42)?;
        let name = bytes
            .get(p + 46..p + 46 + nlen)
            .and_then(|n| std::str::from_utf8(n).ok())
            .ok_or_else(|| bad("unreadable member name"))?
            .to_string();
        p += 46 + nlen + elen + clen;
        if method != 0 {
            return Err(BasisError::File(format!(
                "member {name} is compressed (method {method}); save with numpy.savez, not savez_compressed"
            )));
        }
        if u32_at(local)? != 0x0403_4b50 {
            return Err(bad("corrupt local header"));
        }
        let start = local + 30 + u16_at(local + 26)? + u16_at(local + 28)?;
        let body = bytes
            .get(start..start + csize)
            .ok_or_else(|| BasisError::File(format!("member {name} is truncated")))?;
        if crc32(body) != crc {
            return Err(BasisError::File(format!(
                "member {name} fails its CRC check (corrupt file)"
            )));
        }
        member_bytes = member_bytes.saturating_add(30 + csize);
        if member_bytes > bytes.len() {
            return Err(BasisError::File(format!(
                "member {name} overlaps another member (the members hold more bytes than the archive)"
            )));
        }
        let key = name.strip_suffix(".npy").unwrap_or(&name).to_string();
        if out.contains_key(&key) {
            return Err(BasisError::File(format!(
                "member {name} appears twice in the archive"
            )));
        }
        let arr = NpyArray::from_npy(body, &name)?;
        out.insert(key, arr);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_of_known_string() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }

    #[test]
    fn round_trip_and_corruption() {
        let mut m = BTreeMap::new();
        m.insert(
            "a".to_string(),
            NpyArray::f32(vec![2, 3], vec![1.0, -2.5, 3.0, 4.0, 5.0, 6.25]),
        );
        m.insert("meta".to_string(), NpyArray::bytes(b"{\"x\": 1}".to_vec()));
        m.insert("i".to_string(), NpyArray::i64(vec![2], vec![-3, 7]));
        let bytes = write_npz(&m);
        assert_eq!(read_npz(&bytes).unwrap(), m);
        // flipping one data byte breaks the CRC; truncation is detected
        let mut bad = bytes.clone();
        bad[100] ^= 0xFF;
        assert!(read_npz(&bad).is_err());
        assert!(read_npz(&bytes[..bytes.len() / 2]).is_err());
        assert!(read_npz(b"hello").is_err());
    }
}
