//! Fuzz test of the learned-basis file reader (`LearnedBasis::from_npz`): at least
//! 100 000 random and mutated inputs derived from valid basis files; each must give an error or
//! a valid basis — never a panic, an abort, or an allocation larger than the input warrants.
//!
//! Inputs (fixed seed, reproducible): the `to_npz()` bytes of small constructed and trained
//! bases (PCA shared / per position, OTL per quarter with `keep` and `pupils`, a K-SVD-style
//! dictionary, a PCA fitted by `fit_pca`) mutated at the byte level (bit flips, byte / u16 /
//! u32 overwrites, truncation, insertion, deletion, duplication), zip header fields set to
//! huge or odd values, members re-packed with correct CRCs after editing their `.npy` header
//! (shape set to huge values, dtype, order, version, header length), their data (truncated,
//! NaN, negative keys) or their metadata JSON (values replaced, keys removed, deep nesting),
//! members dropped / duplicated / renamed / aliased, and random bytes.
//!
//! **Allocation bound.** Everything the reader allocates is decoded from bytes of the input:
//! a member's values (one value per element-size bytes, stored at most as wide as read: f32,
//! f64, u8 and i64 keep their size, so a decoded array holds at most its member's bytes), the
//! metadata JSON tree, the per-class copies of the atoms (again at most the atoms' bytes), and
//! error messages. So the largest single allocation must stay below `2 × input length + 64 KiB`
//! (the constant covers formatting and small fixed-size buffers). Members may not overlap, so
//! the bytes held at once, decoded arrays and copies together, must stay below
//! `8 × input length + 256 KiB`. A valid result is also re-serialised and read back
//! (bit-identical), outside the measured section.

#[path = "fuzz_support/mod.rs"]
mod fuzz_support;

use std::collections::BTreeMap;
use std::time::Instant;

use fuzz_support::{Counting, Report, hex, measure, mutate_bytes, random_bytes};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;
use tetrad_bases::learned::npz::{NpyArray, read_npz};
use tetrad_bases::learned::train::fit_pca;
use tetrad_bases::learned::{
    BasisMetadata, FORMAT, LearnedBasis, LearnedKind, TileClasses, VERSION,
};

#[global_allocator]
static ALLOC: Counting = Counting;

/// Inputs fed to the reader.
const CASES: u64 = 120_000;

/// Largest single allocation allowed for an input of `len` bytes (see the module docs).
fn single_bound(len: usize) -> usize {
    2 * len + (64 << 10)
}

/// Most bytes held at once allowed for an input of `len` bytes (see the module docs).
fn peak_bound(len: usize) -> usize {
    8 * len + (256 << 10)
}

/// `n × n` orthonormal matrix: a signed permutation of a normalised Hadamard matrix (n a power
/// of two), row-major.
fn hadamard(n: usize, rng: &mut Pcg64Mcg) -> Vec<f32> {
    let mut h = vec![1.0f32];
    let mut m = 1;
    while m < n {
        let mut g = vec![0.0; 4 * m * m];
        for r in 0..m {
            for c in 0..m {
                let v = h[r * m + c];
                g[r * 2 * m + c] = v;
                g[r * 2 * m + c + m] = v;
                g[(r + m) * 2 * m + c] = v;
                g[(r + m) * 2 * m + c + m] = -v;
            }
        }
        h = g;
        m *= 2;
    }
    let s = 1.0 / (n as f32).sqrt();
    let mut rows: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        rows.swap(i, rng.random_range(0..=i));
    }
    let mut out = Vec::with_capacity(n * n);
    for &r in &rows {
        let sign = if rng.random_bool(0.5) { -s } else { s };
        out.extend(h[r * n..(r + 1) * n].iter().map(|v| v * sign));
    }
    out
}

fn meta(kind: LearnedKind, block: usize, frame: usize, classes: TileClasses) -> BasisMetadata {
    BasisMetadata {
        format: FORMAT.into(),
        version: VERSION,
        kind,
        block,
        frame_rows: frame,
        frame_cols: frame,
        classes,
        training: serde_json::json!({"preset": "fuzz", "seed": 7, "magnitudes": [10.0, 12.5]}),
        keep: None,
        pupils: None,
    }
}

/// The valid bases every input derives from.
fn valid_bases() -> Vec<LearnedBasis> {
    let mut rng = Pcg64Mcg::seed_from_u64(13);
    let mut out = Vec::new();
    // PCA, block 2, one class
    out.push(LearnedBasis {
        metadata: meta(LearnedKind::Pca, 2, 4, TileClasses::Shared),
        keys: vec![(0, 0)],
        atoms: vec![hadamard(4, &mut rng)],
        energy: vec![vec![4.0, 2.0, 1.0, 0.5]],
    });
    // PCA, block 2, one class per tile position of a 4x4 frame
    let keys = vec![(0, 0), (0, 2), (2, 0), (2, 2)];
    out.push(LearnedBasis {
        metadata: meta(LearnedKind::Pca, 2, 4, TileClasses::Position),
        atoms: keys.iter().map(|_| hadamard(4, &mut rng)).collect(),
        energy: keys.iter().map(|_| vec![3.0, 1.0, 0.25, 0.0]).collect(),
        keys,
    });
    // OTL, block 4, one class per quarter, keep and pupils set
    let mut m = meta(LearnedKind::Otl, 4, 8, TileClasses::Quarter);
    m.keep = Some(5);
    m.pupils = Some("hadamard".into());
    let keys = vec![(0, 0), (0, 1), (1, 0), (1, 1)];
    out.push(LearnedBasis {
        metadata: m,
        atoms: keys.iter().map(|_| hadamard(16, &mut rng)).collect(),
        energy: keys
            .iter()
            .map(|_| (0..16).map(|i| 16.0 - i as f32).collect())
            .collect(),
        keys,
    });
    // dictionary, block 2, 6 unit-norm atoms
    let mut atoms = Vec::new();
    for _ in 0..6 {
        let a: Vec<f32> = (0..4).map(|_| rng.random::<f32>() - 0.5).collect();
        let n = a.iter().map(|v| v * v).sum::<f32>().sqrt();
        atoms.extend(a.iter().map(|v| v / n));
    }
    let mut m = meta(LearnedKind::Dict, 2, 2, TileClasses::Shared);
    m.training = serde_json::json!({"ksvd": {"iterations": 3, "sparsity": 2}, "note": "é€"});
    out.push(LearnedBasis {
        metadata: m,
        keys: vec![(0, 0)],
        atoms: vec![atoms],
        energy: vec![vec![1.0; 6]],
    });
    // PCA fitted on random 4x4 tiles (a trained basis)
    let tiles: Vec<f32> = (0..16 * 200)
        .map(|i| (i % 16) as f32 * 0.3 + rng.random::<f32>())
        .collect();
    let (a, e) = fit_pca(&tiles, 16, 3).expect("fit_pca");
    out.push(LearnedBasis {
        metadata: meta(LearnedKind::Pca, 4, 8, TileClasses::Shared),
        keys: vec![(0, 0)],
        atoms: vec![a],
        energy: vec![e],
    });
    out
}

/// CRC-32 (IEEE), as zip uses it.
fn crc32(data: &[u8]) -> u32 {
    let mut crc = 0xFFFF_FFFFu32;
    for &b in data {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                0xEDB8_8320 ^ (crc >> 1)
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// A member of a hand-built archive.
struct Member {
    name: Vec<u8>,
    body: Vec<u8>,
}

/// A stored zip archive of `members` (correct CRCs and sizes unless edited afterwards);
/// `alias` makes central entries point at the local header of an earlier one.
fn zip(members: &[Member], alias: &[(usize, usize)]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut central = Vec::new();
    let mut offsets = Vec::new();
    for m in members {
        let crc = crc32(&m.body);
        offsets.push(out.len() as u32);
        let common = |v: &mut Vec<u8>| {
            v.extend_from_slice(&20u16.to_le_bytes());
            v.extend_from_slice(&0u16.to_le_bytes());
            v.extend_from_slice(&0u16.to_le_bytes());
            v.extend_from_slice(&0u16.to_le_bytes());
            v.extend_from_slice(&0x21u16.to_le_bytes());
            v.extend_from_slice(&crc.to_le_bytes());
            v.extend_from_slice(&(m.body.len() as u32).to_le_bytes());
            v.extend_from_slice(&(m.body.len() as u32).to_le_bytes());
            v.extend_from_slice(&(m.name.len() as u16).to_le_bytes());
            v.extend_from_slice(&0u16.to_le_bytes());
        };
        out.extend_from_slice(&0x0403_4b50u32.to_le_bytes());
        common(&mut out);
        out.extend_from_slice(&m.name);
        out.extend_from_slice(&m.body);
    }
    let mut entries = 0u16;
    let mut emit = |i: usize, target: usize, name: &[u8]| {
        let m = &members[target];
        central.extend_from_slice(&0x0201_4b50u32.to_le_bytes());
        central.extend_from_slice(&20u16.to_le_bytes());
        central.extend_from_slice(&20u16.to_le_bytes());
        central.extend_from_slice(&0u16.to_le_bytes());
        central.extend_from_slice(&0u16.to_le_bytes());
        central.extend_from_slice(&0u16.to_le_bytes());
        central.extend_from_slice(&0x21u16.to_le_bytes());
        central.extend_from_slice(&crc32(&m.body).to_le_bytes());
        central.extend_from_slice(&(m.body.len() as u32).to_le_bytes());
        central.extend_from_slice(&(m.body.len() as u32).to_le_bytes());
        central.extend_from_slice(&(name.len() as u16).to_le_bytes());
        central.extend_from_slice(&0u16.to_le_bytes());
        central.extend_from_slice(&[0u8; 6]);
        central.extend_from_slice(&0u32.to_le_bytes());
        central.extend_from_slice(&offsets[target].to_le_bytes());
        central.extend_from_slice(name);
        let _ = i;
        entries = entries.wrapping_add(1);
    };
    for (i, m) in members.iter().enumerate() {
        emit(i, i, &m.name);
    }
    for (k, &(_, target)) in alias.iter().enumerate() {
        if members.is_empty() {
            break;
        }
        let name = format!("alias{k}.npy");
        emit(members.len() + k, target % members.len(), name.as_bytes());
    }
    let cd_offset = out.len() as u32;
    out.extend_from_slice(&central);
    out.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
    out.extend_from_slice(&[0u8; 4]);
    out.extend_from_slice(&entries.to_le_bytes());
    out.extend_from_slice(&entries.to_le_bytes());
    out.extend_from_slice(&(central.len() as u32).to_le_bytes());
    out.extend_from_slice(&cd_offset.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    out
}

/// The members of a valid basis file, as `.npy` bytes.
fn members_of(lb: &LearnedBasis) -> Vec<Member> {
    let arrays: BTreeMap<String, NpyArray> = read_npz(&lb.to_npz()).expect("valid file");
    arrays
        .into_iter()
        .map(|(k, a)| Member {
            name: format!("{k}.npy").into_bytes(),
            body: a.to_npy(),
        })
        .collect()
}

/// Shapes written into `.npy` headers.
const SHAPES: [&str; 22] = [
    // products that wrap to 0 bytes in 64 bits (with the data dropped, a wrapping size check
    // would accept them)
    "(4611686018427387904,)",
    "(2305843009213693952,)",
    "(1152921504606846976, 1, 4)",
    "(1152921504606846976, 2)",
    "(1, 1152921504606846976, 4)",
    "(1, 4611686018427387904)",
    "(18446744073709551615,)",
    "(18446744073709551616,)",
    "(4294967296, 4294967296, 4)",
    "(4611686018427387904, 4)",
    "(2305843009213693952, 1, 4)",
    "(1, 0, 4)",
    "(0, 0, 4)",
    "(0, 4, 4)",
    "(1, 4, 0)",
    "()",
    "(-1,)",
    "(1, 2",
    "(1,, 2)",
    "(1, 1, 1, 1, 1, 1, 1, 1, 1, 1)",
    "(3000000000, 2)",
    "(1, 18446744073709551615, 4)",
];

/// Edit the header of a `.npy` member (shape, dtype, order, version, header length).
fn edit_npy_header(rng: &mut Pcg64Mcg, body: &mut Vec<u8>) {
    if body.len() < 10 {
        return;
    }
    let hlen = u16::from_le_bytes([body[8], body[9]]) as usize;
    let end = (10 + hlen).min(body.len());
    let header = String::from_utf8_lossy(&body[10..end]).into_owned();
    let data = if rng.random_ratio(1, 3) {
        Vec::new()
    } else {
        body[end..].to_vec()
    };
    let new_header = match rng.random_range(0..7) {
        0..=2 => {
            let shape = SHAPES[rng.random_range(0..SHAPES.len())];
            match (header.find("'shape': "), header.rfind(')')) {
                (Some(a), Some(b)) if b > a => {
                    format!("{}{}{}", &header[..a + 9], shape, &header[b + 1..])
                }
                _ => header,
            }
        }
        3 => {
            let d =
                ["<f8", "<i8", "|u1", ">f4", "<c8", "|b1", "", "<f4' '"][rng.random_range(0..8)];
            match header.find("'descr': '") {
                Some(a) => {
                    let rest = &header[a + 10..];
                    let q = rest.find('\'').unwrap_or(0);
                    format!("{}{}{}", &header[..a + 10], d, &rest[q..])
                }
                None => header,
            }
        }
        4 => header.replace("False", "True"),
        5 => {
            // a key removed
            let k = ["'descr'", "'fortran_order'", "'shape'"][rng.random_range(0..3)];
            header.replace(k, "'x'")
        }
        _ => {
            // version 2/3 with a 4-byte (possibly huge) header length
            let mut b = body[..8].to_vec();
            b[6] = rng.random_range(2..=3);
            let len: u32 = if rng.random_bool(0.5) {
                hlen as u32
            } else {
                fuzz_support::interesting_u32(rng, body.len())
            };
            b.extend_from_slice(&len.to_le_bytes());
            b.extend_from_slice(header.as_bytes());
            b.extend_from_slice(&data);
            *body = b;
            return;
        }
    };
    let mut b = body[..8].to_vec();
    let hl = if rng.random_ratio(1, 8) {
        rng.random::<u16>()
    } else {
        new_header.len() as u16
    };
    b.extend_from_slice(&hl.to_le_bytes());
    b.extend_from_slice(new_header.as_bytes());
    b.extend_from_slice(&data);
    *body = b;
}

/// Edit the data of a `.npy` member: NaN / inf / negative / huge values, truncation, extension.
fn edit_npy_data(rng: &mut Pcg64Mcg, body: &mut Vec<u8>) {
    if body.len() < 10 {
        return;
    }
    let start = 10 + u16::from_le_bytes([body[8], body[9]]) as usize;
    if start >= body.len() {
        return;
    }
    let n = body.len() - start;
    match rng.random_range(0..5) {
        0 => body.truncate(start + rng.random_range(0..n)),
        1 => {
            let k = rng.random_range(1..64);
            body.extend((0..k).map(|_| rng.random::<u8>()));
        }
        2 if n >= 4 => {
            let i = start + rng.random_range(0..n / 4) * 4;
            let v = [f32::NAN, f32::INFINITY, -1e38, 0.0, 1e-45][rng.random_range(0..5)];
            body[i..i + 4].copy_from_slice(&v.to_le_bytes());
        }
        3 if n >= 8 => {
            let i = start + rng.random_range(0..n / 8) * 8;
            let v = [i64::MIN, -1, i64::MAX, 1 << 40][rng.random_range(0..4)];
            body[i..i + 8].copy_from_slice(&v.to_le_bytes());
        }
        _ => {
            let i = start + rng.random_range(0..n);
            body[i] = rng.random();
        }
    }
}

/// Edit the metadata JSON: values replaced, keys removed or added, deep nesting, raw bytes.
fn edit_metadata(rng: &mut Pcg64Mcg, body: &mut Vec<u8>) {
    let start = 10 + u16::from_le_bytes([body[8], body[9]]) as usize;
    let json = &body[start.min(body.len())..];
    let Ok(mut v) = serde_json::from_slice::<serde_json::Value>(json) else {
        return;
    };
    let keys = [
        "format",
        "version",
        "kind",
        "block",
        "frame_rows",
        "frame_cols",
        "classes",
        "training",
        "keep",
        "pupils",
    ];
    let replacements = [
        serde_json::json!(0),
        serde_json::json!(-1),
        serde_json::json!(65),
        serde_json::json!(64),
        serde_json::json!(1u64 << 63),
        serde_json::json!(u64::MAX),
        serde_json::json!(1e300),
        serde_json::json!(2.5),
        serde_json::json!("x"),
        serde_json::json!(""),
        serde_json::json!(null),
        serde_json::json!([]),
        serde_json::json!({}),
        serde_json::json!("pca"),
        serde_json::json!("dict"),
        serde_json::json!("otl"),
        serde_json::json!("position"),
        serde_json::json!("quarter"),
        serde_json::json!("quadrant"),
        serde_json::json!(FORMAT),
        serde_json::json!(1),
        serde_json::json!(2),
        serde_json::json!(4),
        serde_json::json!(8),
    ];
    let obj = v.as_object_mut();
    let text = match (rng.random_range(0..5), obj) {
        (0..=2, Some(o)) => {
            let k = keys[rng.random_range(0..keys.len())];
            o.insert(
                k.into(),
                replacements[rng.random_range(0..replacements.len())].clone(),
            );
            serde_json::to_vec(&v).unwrap_or_default()
        }
        (3, Some(o)) => {
            if rng.random_bool(0.5) {
                o.remove(keys[rng.random_range(0..keys.len())]);
            } else {
                o.insert("unknown".into(), serde_json::json!(1));
            }
            serde_json::to_vec(&v).unwrap_or_default()
        }
        _ => {
            let mut t = json.to_vec();
            if rng.random_bool(0.5) {
                // deep nesting in the free-form training value
                let depth = rng.random_range(100..3000);
                let deep = format!("{}{}", "[".repeat(depth), "]".repeat(depth));
                let s = String::from_utf8_lossy(&t).replace(
                    "\"training\": {",
                    &format!("\"training\": {{\"deep\": {deep}, "),
                );
                s.into_bytes()
            } else {
                mutate_bytes(rng, &mut t);
                t
            }
        }
    };
    body.truncate(start.min(body.len()));
    let arr = NpyArray::bytes(text);
    *body = arr.to_npy();
}

/// Set zip header fields of a valid archive to interesting values.
fn edit_zip_fields(rng: &mut Pcg64Mcg, b: &mut [u8]) {
    let find = |sig: u32| -> Vec<usize> {
        let s = sig.to_le_bytes();
        (0..b.len().saturating_sub(3))
            .filter(|&i| b[i..i + 4] == s)
            .collect()
    };
    let locals = find(0x0403_4b50);
    let centrals = find(0x0201_4b50);
    let eocd = find(0x0605_4b50);
    // (record start, field offset, width)
    let mut fields: Vec<(usize, usize, usize)> = Vec::new();
    for &l in &locals {
        for (off, w) in [(8, 2), (14, 4), (18, 4), (22, 4), (26, 2), (28, 2)] {
            fields.push((l, off, w));
        }
    }
    for &c in &centrals {
        for (off, w) in [
            (10, 2),
            (16, 4),
            (20, 4),
            (24, 4),
            (28, 2),
            (30, 2),
            (32, 2),
            (42, 4),
        ] {
            fields.push((c, off, w));
        }
    }
    for &e in &eocd {
        for (off, w) in [(8, 2), (10, 2), (12, 4), (16, 4), (20, 2)] {
            fields.push((e, off, w));
        }
    }
    let len = b.len();
    for _ in 0..rng.random_range(1..=3) {
        let Some(&(r, off, w)) = fields.get(rng.random_range(0..fields.len().max(1))) else {
            return;
        };
        let v = fuzz_support::interesting_u32(rng, len);
        if r + off + w <= len {
            b[r + off..r + off + w].copy_from_slice(&v.to_le_bytes()[..w]);
        }
    }
}

/// A `.npy` member with a hand-written shape.
fn npy(descr: &str, shape: &str, data: &[u8]) -> Vec<u8> {
    let mut h = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    while (11 + h.len()) % 64 != 0 {
        h.push(' ');
    }
    h.push('\n');
    let mut b = b"\x93NUMPY\x01\x00".to_vec();
    b.extend_from_slice(&(h.len() as u16).to_le_bytes());
    b.extend_from_slice(h.as_bytes());
    b.extend_from_slice(data);
    b
}

/// Hand-made inputs aimed at the size arithmetic and the archive structure.
fn crafted(bases: &[LearnedBasis]) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    let with = |base: &LearnedBasis, edits: &[(&str, Option<Vec<u8>>)]| {
        let mut ms = members_of(base);
        for (name, body) in edits {
            let name = format!("{name}.npy").into_bytes();
            ms.retain(|m| m.name != name);
            if let Some(b) = body {
                ms.push(Member {
                    name,
                    body: b.clone(),
                });
            }
        }
        zip(&ms, &[])
    };
    let keys1 = npy("<i8", "(1, 2)", &[0u8; 16]);
    for base in [&bases[0], &bases[3]] {
        // no atom at all
        out.push(with(
            base,
            &[
                ("atoms", Some(npy("<f4", "(1, 0, 4)", &[]))),
                ("energy", Some(npy("<f4", "(1, 0)", &[]))),
            ],
        ));
        out.push(with(
            base,
            &[
                ("atoms", Some(npy("<f4", "(1, 0, 4)", &[]))),
                ("energy", None),
            ],
        ));
        // sizes whose byte count wraps to 0
        out.push(with(
            base,
            &[
                (
                    "atoms",
                    Some(npy("<f4", "(1, 1152921504606846976, 4)", &[])),
                ),
                ("keys", Some(keys1.clone())),
                ("energy", None),
            ],
        ));
        out.push(with(
            base,
            &[
                (
                    "atoms",
                    Some(npy("<f4", "(1152921504606846976, 1, 4)", &[])),
                ),
                ("keys", Some(npy("<i8", "(1152921504606846976, 2)", &[]))),
                ("energy", None),
            ],
        ));
        out.push(with(
            base,
            &[("energy", Some(npy("<f4", "(1, 4611686018427387904)", &[])))],
        ));
    }
    // the same member twice, with different contents
    let mut ms = members_of(&bases[0]);
    let atoms = ms
        .iter()
        .find(|m| m.name == b"atoms.npy")
        .map(|m| m.body.clone());
    if let Some(a) = atoms {
        let mut b = a.clone();
        let n = b.len();
        b[n - 1] ^= 0x40;
        ms.push(Member {
            name: b"atoms.npy".to_vec(),
            body: b,
        });
    }
    out.push(zip(&ms, &[]));
    // non-finite energy
    let mut nan = bases[0].clone();
    nan.energy[0][1] = f32::NAN;
    out.push(nan.to_npz());
    out
}

/// One input derived from the valid files.
fn generate(rng: &mut Pcg64Mcg, files: &[Vec<u8>], bases: &[LearnedBasis]) -> Vec<u8> {
    let which = rng.random_range(0..files.len());
    match rng.random_range(0..20) {
        // byte-level mutations of a whole file
        0..=5 => {
            let mut b = files[which].clone();
            for _ in 0..rng.random_range(1..=3) {
                mutate_bytes(rng, &mut b);
            }
            b
        }
        // zip header fields
        6..=8 => {
            let mut b = files[which].clone();
            edit_zip_fields(rng, &mut b);
            b
        }
        // members re-packed with correct CRCs after edits
        9..=17 => {
            let mut members = members_of(&bases[which]);
            let mut alias = Vec::new();
            for _ in 0..rng.random_range(1..=2) {
                let i = rng.random_range(0..members.len());
                match rng.random_range(0..10) {
                    0..=2 => edit_npy_header(rng, &mut members[i].body),
                    3..=4 => edit_npy_data(rng, &mut members[i].body),
                    5..=6 => {
                        if let Some(m) = members.iter_mut().find(|m| m.name == b"metadata.npy") {
                            edit_metadata(rng, &mut m.body);
                        }
                    }
                    7 => {
                        let _ = members.remove(i);
                        if members.is_empty() {
                            break;
                        }
                    }
                    8 => {
                        // duplicate, renamed or same name
                        let mut m = Member {
                            name: members[i].name.clone(),
                            body: members[i].body.clone(),
                        };
                        if rng.random_bool(0.5) {
                            m.name = [&b"x"[..], &m.name].concat();
                        }
                        members.push(m);
                    }
                    _ => {
                        // central entries aliasing one member (many names, one body)
                        let n = rng.random_range(1..200);
                        alias.extend((0..n).map(|k| (k, i)));
                    }
                }
            }
            let mut z = zip(&members, &alias);
            if rng.random_ratio(1, 6) {
                mutate_bytes(rng, &mut z);
            }
            z
        }
        // random bytes, optionally behind a zip signature
        18 => {
            let mut b = random_bytes(rng, 2048);
            if rng.random_bool(0.5) && b.len() >= 22 {
                let i = b.len() - 22;
                b[i..i + 4].copy_from_slice(&0x0605_4b50u32.to_le_bytes());
            }
            b
        }
        // two files spliced
        _ => {
            let other = &files[rng.random_range(0..files.len())];
            let a = rng.random_range(0..=files[which].len());
            let c = rng.random_range(0..=other.len());
            [&files[which][..a], &other[c..]].concat()
        }
    }
}

#[test]
fn basis_file_reader_survives_mutated_and_random_inputs() {
    let t0 = Instant::now();
    let bases = valid_bases();
    let files: Vec<Vec<u8>> = bases.iter().map(LearnedBasis::to_npz).collect();
    for (b, f) in bases.iter().zip(&files) {
        let back = LearnedBasis::from_npz(f, "seed").expect("seed files are valid");
        assert_eq!(&back, b);
    }
    // the aliasing attack at full size: one 64 KiB member named 3000 times
    let mut members = members_of(&bases[2]);
    members.push(Member {
        name: b"big.npy".to_vec(),
        body: NpyArray::f32(vec![16384], vec![0.5; 16384]).to_npy(),
    });
    let big = members.len() - 1;
    let alias_attack = zip(&members, &(0..3000).map(|k| (k, big)).collect::<Vec<_>>());

    let mut fixed = vec![alias_attack];
    fixed.extend(files.iter().cloned());
    fixed.extend(crafted(&bases));
    let mut rng = Pcg64Mcg::seed_from_u64(0x1340);
    let mut report = Report::new("LearnedBasis::from_npz");
    for case in 0..CASES {
        let input = if (case as usize) < fixed.len() {
            fixed[case as usize].clone()
        } else {
            generate(&mut rng, &files, &bases)
        };
        let m = measure(case, &input, || LearnedBasis::from_npz(&input, "fuzz.npz"));
        if let Ok(Ok(lb)) = &m.outcome {
            report.accepted += 1;
            // a valid result round-trips bit for bit and builds a plug-in (not measured: the
            // pretty-printed metadata of a deeply nested `training` value is the writer's size)
            let rt = std::panic::catch_unwind(|| {
                let again = lb.to_npz();
                let back = LearnedBasis::from_npz(&again, "again").map_err(|e| e.to_string())?;
                let _ = lb.to_basis(1).name();
                if back.to_npz() == again {
                    Ok(())
                } else {
                    Err("re-read file differs".to_string())
                }
            });
            match rt {
                Ok(Ok(())) => {}
                Ok(Err(e)) => report
                    .failures
                    .push(format!("case {case}: round trip: {e}")),
                Err(_) => report
                    .failures
                    .push(format!("case {case}: round trip panicked")),
            }
        }
        report.check(
            &m,
            input.len(),
            single_bound(input.len()),
            peak_bound(input.len()),
            || hex(&input),
        );
    }
    report.finish(t0.elapsed());
    report.require_accepted(4_500);
    // the hand-made inputs are errors that say what is wrong
    let err = |b: &[u8]| LearnedBasis::from_npz(b, "c").unwrap_err().to_string();
    assert!(err(&fixed[0]).contains("overlaps"), "{}", err(&fixed[0]));
    let crafted = crafted(&bases);
    let want = [
        "atoms has shape",
        "atoms has shape",
        "overflows",
        "overflows",
        "overflows",
    ];
    for (i, c) in crafted.iter().enumerate() {
        let e = err(c);
        let w = match i {
            10 => "appears twice",
            11 => "energy",
            _ => want[i % 5],
        };
        assert!(e.contains(w), "crafted input {i}: {e}");
    }
}
