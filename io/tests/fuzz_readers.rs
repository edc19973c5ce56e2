//! Hardening of the in-memory readers: well over 100 000 random and mutated inputs per reader
//! (`.npy`, FITS, FITS `.gz`), derived from valid files (the astropy fixtures and files written by
//! this crate) by bit flips, byte overwrites, truncation, insertion, deletion, splicing, header
//! value edits (huge, negative, zero, overflowing `NAXISn` / shape / `BITPIX` / header lengths),
//! synthetic headers and random bytes. Every input must give an error or a valid result, never a
//! panic, and no single allocation while parsing it may exceed what the input warrants
//! (8 × its length + 1 MiB; for `.gz`, 8 × the decompressed length + 1 MiB, or 2 × the
//! decompression limit + 1 MiB when decompression fails). A counting global allocator records the
//! largest allocation of the current thread. The generator has a fixed seed: a failure is
//! reproducible, and the failing input is written to the system temporary folder.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::io::Write;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;

use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;
use tetrad_io::{fits, npy};

struct Counting;

thread_local! {
    static PEAK: Cell<usize> = const { Cell::new(0) };
}

fn note(size: usize) {
    let _ = PEAK.try_with(|p| {
        if size > p.get() {
            p.set(size)
        }
    });
}

// SAFETY: forwards to the system allocator; only records sizes in a thread-local Cell (no
// allocation, no destructor).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        note(l.size());
        unsafe { System.alloc(l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        note(l.size());
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
        note(new);
        unsafe { System.realloc(p, l, new) }
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// Run `f`, returning its result (or the panic) and the largest allocation it made.
fn measured<T>(f: impl FnOnce() -> T) -> (std::thread::Result<T>, usize) {
    PEAK.with(|p| p.set(0));
    let r = catch_unwind(AssertUnwindSafe(f));
    (r, PEAK.with(Cell::get))
}

const MIB: usize = 1 << 20;
/// The gzip limit used while fuzzing.
const GZ_LIMIT: u64 = MIB as u64;

fn fixtures(ext: &str) -> Vec<Vec<u8>> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let mut names: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_str().unwrap().ends_with(ext))
        .collect();
    names.sort();
    names.iter().map(|p| std::fs::read(p).unwrap()).collect()
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    e.write_all(bytes).unwrap();
    e.finish().unwrap()
}

/// A `.npy` file from its parts (the header is not checked: it may be invalid on purpose).
fn npy_bytes(version: u8, header: &str, data: &[u8]) -> Vec<u8> {
    let mut out = b"\x93NUMPY".to_vec();
    out.push(version);
    out.push(0);
    if version == 1 {
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    } else {
        out.extend_from_slice(&(header.len() as u32).to_le_bytes());
    }
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(data);
    out
}

/// Numbers that break naive size arithmetic.
const NUMBERS: [&str; 24] = [
    "0",
    "1",
    "2",
    "3",
    "4",
    "8",
    "-1",
    "-32",
    "-64",
    "16",
    "64",
    "999",
    "1000",
    "65535",
    "2147483648",
    "4294967295",
    "4294967296",
    "9223372036854775807",
    "9223372036854775808",
    "18446744073709551615",
    "18446744073709551616",
    "99999999999999999999999999",
    "1.0E300",
    "0.0",
];

fn pick<T: Copy>(rng: &mut Pcg64Mcg, v: &[T]) -> T {
    v[rng.random_range(0..v.len())]
}

fn pick_ref<'a, T>(rng: &mut Pcg64Mcg, v: &'a [T]) -> &'a T {
    &v[rng.random_range(0..v.len())]
}

/// A random synthetic `.npy`: plausible or absurd dtype, shape and data length.
fn synthetic_npy(rng: &mut Pcg64Mcg) -> Vec<u8> {
    let descr = pick(
        rng,
        &[
            "<f4", "<f8", ">f4", ">f8", "|u1", "|i1", "|b1", "<i4", "f4", "=f8", "<c16", "", "<f",
        ],
    );
    let rank = rng.random_range(0..5);
    let shape: Vec<String> = (0..rank)
        .map(|_| {
            if rng.random_bool(0.5) {
                rng.random_range(0..20u32).to_string()
            } else {
                pick(rng, &NUMBERS).to_string()
            }
        })
        .collect();
    let shape = if rank == 1 {
        format!("({},)", shape[0])
    } else {
        format!("({})", shape.join(", "))
    };
    let fortran = if rng.random_bool(0.9) {
        "False"
    } else {
        "True"
    };
    let header =
        format!("{{'descr': '{descr}', 'fortran_order': {fortran}, 'shape': {shape}, }}\n");
    let n = if rng.random_bool(0.5) {
        rng.random_range(0..4096)
    } else {
        rng.random_range(0..64)
    };
    let data: Vec<u8> = (0..n).map(|_| rng.random()).collect();
    npy_bytes(pick(rng, &[1, 2, 3]), &header, &data)
}

fn card(k: &str, v: &str) -> [u8; 80] {
    let s = format!("{k:<8}= {v:>20}");
    let mut c = [b' '; 80];
    let n = s.len().min(80);
    c[..n].copy_from_slice(&s.as_bytes()[..n]);
    c
}

/// A random synthetic FITS file: primary header (maybe empty), maybe extensions, random data.
fn synthetic_fits(rng: &mut Pcg64Mcg) -> Vec<u8> {
    let mut out = Vec::new();
    let hdus = rng.random_range(1..4);
    for h in 0..hdus {
        let mut cards = vec![if h == 0 {
            card("SIMPLE", "T")
        } else {
            card(
                "XTENSION",
                pick(rng, &["'IMAGE   '", "'BINTABLE'", "'TABLE'", "IMAGE"]),
            )
        }];
        let bitpix = pick(rng, &["8", "16", "32", "64", "-32", "-64", "12", "0", "-8"]);
        cards.push(card("BITPIX", bitpix));
        let naxis = if h == 0 && hdus > 1 {
            0
        } else {
            rng.random_range(0..6)
        };
        cards.push(card("NAXIS", &naxis.to_string()));
        for i in 1..=naxis {
            let v = if rng.random_bool(0.6) {
                rng.random_range(0..12u32).to_string()
            } else {
                pick(rng, &NUMBERS).to_string()
            };
            cards.push(card(&format!("NAXIS{i}"), &v));
        }
        if h > 0 {
            cards.push(card("PCOUNT", pick(rng, &NUMBERS)));
            cards.push(card("GCOUNT", pick(rng, &["1", "1", "0", "2", "-1"])));
            if rng.random_bool(0.2) {
                cards.push(card("ZIMAGE", "T"));
            }
        }
        for (k, p) in [("BSCALE", 0.2), ("BZERO", 0.3), ("BLANK", 0.2)] {
            if rng.random_bool(p) {
                cards.push(card(k, pick(rng, &NUMBERS)));
            }
        }
        if rng.random_bool(0.95) {
            cards.push(card("END", "").map(|b| if b == b'=' { b' ' } else { b }));
        }
        for c in &cards {
            out.extend_from_slice(c);
        }
        out.resize(out.len().div_ceil(2880) * 2880, b' ');
        let n = rng.random_range(0..6000);
        out.extend((0..n).map(|_| rng.random::<u8>()));
        if rng.random_bool(0.7) {
            out.resize(out.len().div_ceil(2880) * 2880, 0);
        }
    }
    out
}

/// Replace the value of a structural card (80-column aligned) with an edge-case number.
fn fits_value_edit(rng: &mut Pcg64Mcg, b: &mut [u8]) {
    const KEYS: [&str; 14] = [
        "BITPIX  ", "NAXIS   ", "NAXIS1  ", "NAXIS2  ", "NAXIS3  ", "BSCALE  ", "BZERO   ",
        "BLANK   ", "PCOUNT  ", "GCOUNT  ", "SIMPLE  ", "XTENSION", "EXTEND  ", "END     ",
    ];
    let cards: Vec<usize> = (0..b.len() / 80)
        .map(|i| i * 80)
        .filter(|&o| KEYS.iter().any(|k| b[o..].starts_with(k.as_bytes())))
        .collect();
    if cards.is_empty() {
        return;
    }
    let o = pick(rng, &cards);
    let key = String::from_utf8_lossy(&b[o..o + 8]).trim_end().to_string();
    let new = match rng.random_range(0..4) {
        0 => card(&key, pick(rng, &NUMBERS)),
        1 => card(
            pick(rng, &["NAXIS", "NAXIS4", "END", "BITPIX", "XTENSION"]),
            &key,
        ),
        2 => card(
            &key,
            pick(
                rng,
                &[
                    "'IMAGE   '",
                    "T",
                    "F",
                    "'unterminated",
                    "",
                    "1D9999",
                    "+-3",
                    "NaN",
                ],
            ),
        ),
        _ => {
            let mut c = [b' '; 80];
            c[..key.len()].copy_from_slice(key.as_bytes());
            c
        }
    };
    b[o..o + 80].copy_from_slice(&new);
}

/// Edit the header-length field of a `.npy` file.
fn npy_len_edit(rng: &mut Pcg64Mcg, b: &mut [u8]) {
    if b.len() >= 12 {
        let v: u32 = pick(rng, &[0, 1, 10, 65535, 65536, 0x7fff_ffff, u32::MAX]);
        if b[6] == 1 || rng.random_bool(0.3) {
            b[8..10].copy_from_slice(&(v as u16).to_le_bytes());
        } else {
            b[8..12].copy_from_slice(&v.to_le_bytes());
        }
        if rng.random_bool(0.3) {
            b[6] = pick(rng, &[0, 1, 2, 3, 4, 255]);
        }
    }
}

/// Replace a run of digits (in the first 4 KiB) with an edge-case number.
fn digit_edit(rng: &mut Pcg64Mcg, b: &mut Vec<u8>) {
    let lim = b.len().min(4096);
    let runs: Vec<(usize, usize)> = {
        let mut v = Vec::new();
        let mut i = 0;
        while i < lim {
            if b[i].is_ascii_digit() {
                let s = i;
                while i < lim && b[i].is_ascii_digit() {
                    i += 1;
                }
                v.push((s, i));
            }
            i += 1;
        }
        v
    };
    if let Some(&(s, e)) = runs.get(rng.random_range(0..runs.len().max(1))) {
        let n = pick(rng, &NUMBERS).as_bytes().to_vec();
        b.splice(s..e, n);
    }
}

/// A position, biased towards the header (first two blocks).
fn pos(rng: &mut Pcg64Mcg, len: usize) -> usize {
    if len == 0 {
        0
    } else if rng.random_bool(0.7) {
        rng.random_range(0..len.min(5760))
    } else {
        rng.random_range(0..len)
    }
}

/// One random mutation of `b` (`other`: another seed for splicing).
fn mutate(rng: &mut Pcg64Mcg, b: &mut Vec<u8>, other: &[u8], fits_like: bool) {
    const INTERESTING: [u8; 10] = [0, 0xff, 0x7f, 0x80, b' ', b'9', b'-', b'=', b'\'', b'('];
    match rng.random_range(0..10) {
        0 => {
            for _ in 0..rng.random_range(1..9) {
                if !b.is_empty() {
                    let i = pos(rng, b.len());
                    b[i] ^= 1 << rng.random_range(0..8);
                }
            }
        }
        1 => {
            for _ in 0..rng.random_range(1..9) {
                if !b.is_empty() {
                    let i = pos(rng, b.len());
                    b[i] = if rng.random_bool(0.5) {
                        pick(rng, &INTERESTING)
                    } else {
                        rng.random()
                    };
                }
            }
        }
        2 => {
            let n = rng.random_range(0..=b.len());
            b.truncate(n);
        }
        3 => {
            let i = pos(rng, b.len()).min(b.len());
            let n = rng.random_range(1..80);
            let ins: Vec<u8> = (0..n).map(|_| rng.random()).collect();
            b.splice(i..i, ins);
        }
        4 => {
            if !b.is_empty() {
                let i = pos(rng, b.len());
                let e = (i + rng.random_range(1..200)).min(b.len());
                b.drain(i..e);
            }
        }
        5 => {
            let cut = rng.random_range(0..=b.len());
            let from = rng.random_range(0..=other.len());
            b.truncate(cut);
            b.extend_from_slice(&other[from..]);
        }
        6 => digit_edit(rng, b),
        7 if fits_like => fits_value_edit(rng, b),
        7 => npy_len_edit(rng, b),
        8 if fits_like => fits_value_edit(rng, b),
        8 => digit_edit(rng, b),
        _ => {
            let n = rng.random_range(0..=b.len().min(8192));
            let i = rng.random_range(0..=b.len() - n);
            for x in &mut b[i..i + n] {
                *x = rng.random();
            }
        }
    }
}

/// Inputs derived from `seeds`: mutated copies (1–4 stacked mutations), synthetic files and
/// random bytes.
fn input(rng: &mut Pcg64Mcg, seeds: &[Vec<u8>], fits_like: bool) -> Vec<u8> {
    let r = rng.random_range(0..100);
    if r < 4 {
        let n = rng.random_range(0..4096);
        return (0..n).map(|_| rng.random()).collect();
    }
    if r < 7 {
        let prefix: &[u8] = if fits_like {
            b"SIMPLE  ="
        } else {
            b"\x93NUMPY\x01\x00"
        };
        let n = rng.random_range(0..6000);
        let mut v = prefix.to_vec();
        v.extend((0..n).map(|_| rng.random::<u8>()));
        return v;
    }
    let mut b = if r < 25 {
        if fits_like {
            synthetic_fits(rng)
        } else {
            synthetic_npy(rng)
        }
    } else {
        pick_ref(rng, seeds).clone()
    };
    if r >= 20 || rng.random_bool(0.3) {
        let other = pick_ref(rng, seeds).clone();
        for _ in 0..rng.random_range(1..5) {
            mutate(rng, &mut b, &other, fits_like);
        }
    }
    b
}

#[derive(Default, Debug)]
struct Tally {
    inputs: usize,
    ok: usize,
    err: usize,
    panics: Vec<String>,
    over: Vec<String>,
}

impl Tally {
    fn record<T, E: std::fmt::Display>(
        &mut self,
        what: &str,
        i: usize,
        input: &[u8],
        (r, peak): (std::thread::Result<Result<T, E>>, usize),
        bound: usize,
        valid: impl FnOnce(&T) -> bool,
    ) {
        let save = |kind: &str| {
            let p = std::env::temp_dir().join(format!("tetrad-fuzz-{what}-{kind}-{i}.bin"));
            let _ = std::fs::write(&p, input);
            format!(
                "{what} input {i} ({} bytes, saved to {})",
                input.len(),
                p.display()
            )
        };
        match r {
            Err(_) => self.panics.push(save("panic")),
            Ok(Ok(v)) => {
                assert!(valid(&v), "{}: invalid result", save("invalid"));
                self.ok += 1;
            }
            Ok(Err(e)) => {
                // errors must name the source
                assert!(e.to_string().starts_with("fuzz"), "{}: {e}", save("noname"));
                self.err += 1;
            }
        }
        if peak > bound {
            self.over.push(format!(
                "{}: allocated {peak} bytes, bound {bound}",
                save("alloc")
            ));
        }
    }

    /// No panic, no allocation over its bound, and a floor on the inputs that read (`min_ok`,
    /// about half of what the fixed seed gives today): mutations that stop reaching a valid
    /// file would make the fuzzing vacuous.
    fn check(&self, what: &str, min_ok: usize) {
        eprintln!(
            "{what}: {} inputs, {} read, {} errors, {} panics, {} over the allocation bound",
            self.inputs,
            self.ok,
            self.err,
            self.panics.len(),
            self.over.len()
        );
        assert!(
            self.panics.is_empty(),
            "{what} panicked: {:#?}",
            &self.panics[..self.panics.len().min(10)]
        );
        assert!(
            self.over.is_empty(),
            "{what}: {:#?}",
            &self.over[..self.over.len().min(10)]
        );
        assert!(
            self.ok >= min_ok && self.err > 0,
            "{what}: degenerate fuzzing ({} read, at least {min_ok} expected; {} errors)",
            self.ok,
            self.err
        );
    }
}

const N: usize = 110_000;

fn frames_ok(f: &tetrad_io::Frames) -> bool {
    let (n, h, w) = f.data.dim();
    n > 0 && h > 0 && w > 0 && (!f.single || n == 1)
}

fn any_ok((shape, v): &(Vec<usize>, Vec<f64>)) -> bool {
    shape.iter().product::<usize>() == v.len()
}

#[test]
fn npy_readers_never_panic_nor_overallocate() {
    let mut seeds = fixtures(".npy");
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("s.npy");
    npy::write_f32_atomic(&p, &[2, 3, 4], (0..24).map(|i| i as f32)).unwrap();
    seeds.push(std::fs::read(&p).unwrap());
    for (d, data) in [
        ("|u1", vec![1u8; 12]),
        ("|b1", vec![1u8; 12]),
        ("|i1", vec![0xffu8; 12]),
        ("<i2", vec![0x81u8; 24]),
        (">u2", vec![0x7fu8; 24]),
        ("<i4", vec![0xfeu8; 48]),
        ("<u8", vec![0x03u8; 96]),
    ] {
        let h = format!("{{'descr': '{d}', 'fortran_order': False, 'shape': (3, 4), }}\n");
        seeds.push(npy_bytes(1, &h, &data));
    }
    let h = "{'descr': '>f8', 'fortran_order': False, 'shape': (1, 2, 2), }\n";
    seeds.push(npy_bytes(2, h, &[0x40; 32]));
    let src = Path::new("fuzz.npy");
    let mut rng = Pcg64Mcg::seed_from_u64(0x7e7a_d001);
    let (mut frames, mut any) = (Tally::default(), Tally::default());
    for i in 0..N {
        let b = input(&mut rng, &seeds, false);
        let bound = 8 * b.len() + MIB;
        frames.inputs += 1;
        let m = measured(|| npy::read_frames_from_bytes(&b, src));
        frames.record("npy-frames", i, &b, m, bound, frames_ok);
        any.inputs += 1;
        let m = measured(|| npy::read_any_f64_from_bytes(&b, src));
        any.record("npy-any", i, &b, m, bound, any_ok);
    }
    frames.check("npy read_frames_from_bytes", 3_000);
    any.check("npy read_any_f64_from_bytes", 3_000);
}

fn fits_seeds() -> Vec<Vec<u8>> {
    let mut seeds = fixtures(".fits");
    let h =
        fits::read_frames(&Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/cube.fits"))
            .unwrap()
            .1;
    seeds.push(
        fits::to_bytes(
            &[2, 3, 4],
            (0..24).map(|i| i as f32),
            Some(&h),
            Path::new("s"),
        )
        .unwrap(),
    );
    seeds
}

#[test]
fn fits_readers_never_panic_nor_overallocate() {
    let seeds = fits_seeds();
    let src = Path::new("fuzz.fits");
    let mut rng = Pcg64Mcg::seed_from_u64(0x7e7a_d002);
    let (mut frames, mut any) = (Tally::default(), Tally::default());
    for i in 0..N {
        let b = input(&mut rng, &seeds, true);
        let bound = 8 * b.len() + MIB;
        frames.inputs += 1;
        let m = measured(|| fits::read_frames_from_bytes(&b, src));
        frames.record("fits-frames", i, &b, m, bound, |(f, _)| frames_ok(f));
        any.inputs += 1;
        let m = measured(|| fits::read_any_f64_from_bytes(&b, src));
        any.record("fits-any", i, &b, m, bound, any_ok);
    }
    frames.check("fits read_frames_from_bytes", 12_000);
    any.check("fits read_any_f64_from_bytes", 12_000);
}

#[test]
fn fits_gz_reader_never_panics_nor_overallocates() {
    let plain = fits_seeds();
    let mut seeds: Vec<Vec<u8>> = plain.iter().map(|b| gzip(b)).collect();
    seeds.extend(fixtures(".fits.gz"));
    let src = Path::new("fuzz.fits.gz");
    let mut rng = Pcg64Mcg::seed_from_u64(0x7e7a_d003);
    let mut t = Tally::default();
    // a gzip bomb: 64 MiB of zeros, far over the limit
    let bomb = gzip(&vec![0u8; 64 * MIB]);
    let mut extra = vec![bomb];
    // two members, the second a bomb, and trailing garbage
    extra.push([seeds[0].clone(), extra[0].clone()].concat());
    extra.push([seeds[0].clone(), b"trailing".to_vec()].concat());
    for i in 0..N + extra.len() {
        let b = if i < extra.len() {
            extra[i].clone()
        } else if rng.random_bool(0.5) {
            // mutate the FITS inside, then compress: reaches the FITS parser through gzip
            gzip(&input(&mut rng, &plain, true))
        } else {
            input(&mut rng, &seeds, true)
        };
        let bound = match fits::gunzip(&b, src, GZ_LIMIT) {
            Ok(d) => 8 * d.len() + MIB,
            Err(_) => 2 * GZ_LIMIT as usize + MIB,
        };
        t.inputs += 1;
        let (r, peak) = measured(|| fits::read_frames_from_gz_bytes(&b, src, GZ_LIMIT));
        if i < extra.len() {
            assert!(
                matches!(r, Ok(Err(fits::FitsError::Gzip { .. }))),
                "extra input {i}"
            );
        }
        t.record("fits-gz", i, &b, (r, peak), bound, |(f, _)| frames_ok(f));
    }
    t.check("fits read_frames_from_gz_bytes", 7_000);
}
