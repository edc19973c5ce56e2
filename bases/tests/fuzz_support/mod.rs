//! Shared machinery of the readers' fuzz tests: a counting global allocator, a
//! harness that runs one input under `catch_unwind` and measures its allocations, and the
//! byte-level and TOML-level mutators.
//!
//! Used by `bases/tests/fuzz_npz.rs`, `denoise/tests/fuzz_config.rs`,
//! `sim/tests/fuzz_config.rs` and `experiments/tests/fuzz_grid.rs` through
//! `#[path = …] mod fuzz_support;`, each of which installs [`Counting`] as its
//! `#[global_allocator]`.
//!
//! **What is measured.** While a case runs (the harness *arms* the allocator), every allocation
//! and reallocation records its size in `MAX_SINGLE` (the largest single request) and the number
//! of live bytes above the level at the start of the case in `PEAK` (the most memory the case
//! held at once). Counters are process-wide atomics, so allocations on other threads (rayon)
//! count too; each fuzz test binary holds one `#[test]` (or serialises them with [`LOCK`]) so
//! that nothing else runs while a case is measured.
//!
//! **Aborts.** A request above [`HARD_LIMIT`] while armed is refused (null): the process then
//! aborts with "memory allocation failed", as it would on a machine without the memory. Before
//! refusing, the allocator prints the case number and the start of the input to stderr without
//! allocating, so the case can be reproduced (the generators are seeded).
#![allow(dead_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::io::Write;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicIsize, AtomicPtr, AtomicU64, AtomicUsize, Ordering};

use rand::RngExt;
use rand_pcg::Pcg64Mcg;

/// Requests above this while a case runs are refused (the process aborts, after printing the
/// case). 1 GiB: far above every documented bound for the inputs of these tests.
pub const HARD_LIMIT: usize = 1 << 30;

static ARMED: AtomicBool = AtomicBool::new(false);
static MAX_SINGLE: AtomicUsize = AtomicUsize::new(0);
static LIVE: AtomicIsize = AtomicIsize::new(0);
static PEAK: AtomicIsize = AtomicIsize::new(0);
static CASE: AtomicU64 = AtomicU64::new(0);
static INPUT_PTR: AtomicPtr<u8> = AtomicPtr::new(std::ptr::null_mut());
static INPUT_LEN: AtomicUsize = AtomicUsize::new(0);

/// Serialises measured sections of tests that share a binary.
pub static LOCK: Mutex<()> = Mutex::new(());

/// The counting allocator (wraps [`System`]).
pub struct Counting;

impl Counting {
    #[inline]
    fn record(size: usize) -> bool {
        if !ARMED.load(Ordering::Relaxed) {
            return true;
        }
        MAX_SINGLE.fetch_max(size, Ordering::Relaxed);
        if size > HARD_LIMIT {
            report_refusal(size);
            return false;
        }
        true
    }

    #[inline]
    fn grew(delta: isize) {
        let now = LIVE.fetch_add(delta, Ordering::Relaxed) + delta;
        if ARMED.load(Ordering::Relaxed) {
            PEAK.fetch_max(now, Ordering::Relaxed);
        }
    }
}

// SAFETY: every method forwards to `System` with the caller's layout; the bookkeeping only
// touches atomics and never allocates or unwinds.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if !Self::record(layout.size()) {
            return std::ptr::null_mut();
        }
        // SAFETY: forwarded contract.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            Self::grew(layout.size() as isize);
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if !Self::record(layout.size()) {
            return std::ptr::null_mut();
        }
        // SAFETY: forwarded contract.
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            Self::grew(layout.size() as isize);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded contract.
        unsafe { System.dealloc(ptr, layout) };
        Self::grew(-(layout.size() as isize));
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if !Self::record(new_size) {
            return std::ptr::null_mut();
        }
        // SAFETY: forwarded contract.
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            Self::grew(new_size as isize - layout.size() as isize);
        }
        p
    }
}

/// Print the refused request, the case and the first bytes of its input (hex), without
/// allocating.
fn report_refusal(size: usize) {
    let mut buf = [0u8; 1400];
    let mut cur = std::io::Cursor::new(&mut buf[..]);
    let _ = write!(
        cur,
        "\nFUZZ: refused a {size}-byte allocation in case {} (input of {} bytes, first bytes:",
        CASE.load(Ordering::Relaxed),
        INPUT_LEN.load(Ordering::Relaxed)
    );
    let p = INPUT_PTR.load(Ordering::Relaxed);
    let n = INPUT_LEN.load(Ordering::Relaxed).min(400);
    if !p.is_null() {
        // SAFETY: the harness keeps the input alive while the case is armed.
        let input = unsafe { std::slice::from_raw_parts(p, n) };
        for b in input {
            let _ = write!(cur, "{b:02x}");
        }
    }
    let _ = writeln!(cur, ")");
    let used = cur.position() as usize;
    let _ = std::io::stderr().write_all(&buf[..used]);
}

/// What one case did.
#[derive(Debug)]
pub struct Measured<T> {
    /// The reader's result, or the panic message.
    pub outcome: Result<T, String>,
    /// Largest single allocation request (bytes).
    pub max_single: usize,
    /// Most bytes held at once above the level at the start of the case.
    pub peak: usize,
}

/// Write the input of case `case` to `/tmp/fuzz_case.bin` when the environment variable
/// `FUZZ_DUMP` names that case (to study a reported case).
pub fn dump_if_asked(case: u64, input: &[u8]) {
    if std::env::var("FUZZ_DUMP").is_ok_and(|c| c == case.to_string()) {
        let _ = std::fs::write(std::env::temp_dir().join("fuzz_case.bin"), input);
    }
}

/// Run `f` on one case, measured and under `catch_unwind`.
pub fn measure<T>(case: u64, input: &[u8], f: impl FnOnce() -> T) -> Measured<T> {
    dump_if_asked(case, input);
    CASE.store(case, Ordering::Relaxed);
    INPUT_PTR.store(input.as_ptr() as *mut u8, Ordering::Relaxed);
    INPUT_LEN.store(input.len(), Ordering::Relaxed);
    MAX_SINGLE.store(0, Ordering::Relaxed);
    let base = LIVE.load(Ordering::Relaxed);
    PEAK.store(base, Ordering::Relaxed);
    ARMED.store(true, Ordering::SeqCst);
    let r = catch_unwind(AssertUnwindSafe(f));
    ARMED.store(false, Ordering::SeqCst);
    INPUT_PTR.store(std::ptr::null_mut(), Ordering::Relaxed);
    let max_single = MAX_SINGLE.load(Ordering::Relaxed);
    let peak = (PEAK.load(Ordering::Relaxed) - base).max(0) as usize;
    let outcome = r.map_err(|e| {
        e.downcast_ref::<String>()
            .cloned()
            .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_else(|| "(non-string panic)".into())
    });
    Measured {
        outcome,
        max_single,
        peak,
    }
}

/// Collects failures (at most a few printed in full) and statistics of a fuzz run.
#[derive(Default)]
pub struct Report {
    /// Name of the reader.
    pub reader: String,
    /// Inputs fed.
    pub cases: u64,
    /// Inputs the reader accepted.
    pub accepted: u64,
    /// Failure descriptions.
    pub failures: Vec<String>,
    /// Largest single allocation seen, and the input length of that case.
    pub max_single: (usize, usize),
    /// The case of the largest single allocation.
    pub max_single_case: u64,
    /// Largest peak seen, and the input length of that case.
    pub max_peak: (usize, usize),
    /// Largest ratio single allocation / bound.
    pub worst_ratio: f64,
}

impl Report {
    /// A report for `reader`.
    pub fn new(reader: &str) -> Self {
        Report {
            reader: reader.into(),
            ..Default::default()
        }
    }

    /// Account one measured case: `bound` is the documented limit of its largest single
    /// allocation, `peak_bound` that of the bytes it held at once; `show` renders the input.
    pub fn check<T>(
        &mut self,
        m: &Measured<T>,
        len: usize,
        bound: usize,
        peak_bound: usize,
        show: impl Fn() -> String,
    ) {
        self.cases += 1;
        if m.max_single > self.max_single.0 {
            self.max_single = (m.max_single, len);
            self.max_single_case = self.cases - 1;
        }
        if m.peak > self.max_peak.0 {
            self.max_peak = (m.peak, len);
        }
        self.worst_ratio = self.worst_ratio.max(m.max_single as f64 / bound as f64);
        let mut why = Vec::new();
        if let Err(p) = &m.outcome {
            why.push(format!("panicked: {p}"));
        }
        if m.max_single > bound {
            why.push(format!(
                "allocated {} bytes at once (bound {bound} for {len} input bytes)",
                m.max_single
            ));
        }
        if m.peak > peak_bound {
            why.push(format!(
                "held {} bytes at once (bound {peak_bound} for {len} input bytes)",
                m.peak
            ));
        }
        if !why.is_empty() {
            let n = self.failures.len();
            if n < 8 {
                self.failures.push(format!(
                    "[{}] case {}: {}\n  input: {}",
                    self.reader,
                    self.cases - 1,
                    why.join("; "),
                    show()
                ));
            } else if n == 8 {
                self.failures.push("… (more failures not shown)".into());
            }
        }
    }

    /// Print the statistics; panic with the failures if any.
    /// Fail unless at least `floor` of the inputs were accepted (about half of what the fixed
    /// seed gives today): mutations that no longer reach valid inputs would fuzz only the
    /// first check of the reader.
    pub fn require_accepted(&self, floor: u64) {
        assert!(
            self.accepted >= floor,
            "[{}] {} of {} inputs accepted, at least {floor} expected",
            self.reader,
            self.accepted,
            self.cases
        );
    }

    pub fn finish(&self, elapsed: std::time::Duration) {
        eprintln!(
            "[{}] {} inputs ({} accepted) in {:.1} s; largest single allocation {} B (case {}, input {} B), \
             largest peak {} B (input {} B), worst single/bound {:.3}",
            self.reader,
            self.cases,
            self.accepted,
            elapsed.as_secs_f64(),
            self.max_single.0,
            self.max_single_case,
            self.max_single.1,
            self.max_peak.0,
            self.max_peak.1,
            self.worst_ratio
        );
        assert!(
            self.failures.is_empty(),
            "{} failing inputs:\n{}",
            self.failures.len(),
            self.failures.join("\n")
        );
    }
}

/// The input as hex (at most 600 bytes shown).
pub fn hex(bytes: &[u8]) -> String {
    let shown: String = bytes.iter().take(600).map(|b| format!("{b:02x}")).collect();
    format!(
        "{} bytes: {shown}{}",
        bytes.len(),
        if bytes.len() > 600 { "…" } else { "" }
    )
}

/// The input as an escaped string (at most 2000 characters shown).
pub fn text(s: &str) -> String {
    let shown: String = s.chars().take(2000).collect();
    format!("{} bytes: {shown:?}", s.len())
}

// ---------------------------------------------------------------------------------------------
// byte-level mutators

/// Interesting 32-bit values for length and offset fields.
pub fn interesting_u32(rng: &mut Pcg64Mcg, len: usize) -> u32 {
    const V: [u32; 14] = [
        0,
        1,
        2,
        0x7F,
        0x80,
        0xFF,
        0xFFFF,
        0x1_0000,
        0x7FFF_FFFF,
        0x8000_0000,
        0xFFFF_FFFE,
        0xFFFF_FFFF,
        0x0010_0000,
        0x4000_0000,
    ];
    match rng.random_range(0..4) {
        0 => len as u32,
        1 => (len as u32).wrapping_add(rng.random_range(0..64)),
        2 => rng.random(),
        _ => V[rng.random_range(0..V.len())],
    }
}

/// One random byte-level mutation of `b` (bit flips, byte, u16 and u32 overwrites, truncation,
/// insertion, deletion, duplication of a range).
pub fn mutate_bytes(rng: &mut Pcg64Mcg, b: &mut Vec<u8>) {
    let len = b.len();
    match rng.random_range(0..10) {
        0 | 1 if len > 0 => {
            for _ in 0..rng.random_range(1..=8) {
                let i = rng.random_range(0..len);
                b[i] ^= 1 << rng.random_range(0..8);
            }
        }
        2 if len > 0 => {
            const V: [u8; 8] = [0, 1, 0x7F, 0x80, 0xFF, b'\'', b')', b','];
            for _ in 0..rng.random_range(1..=4) {
                let i = rng.random_range(0..len);
                b[i] = if rng.random_bool(0.5) {
                    rng.random()
                } else {
                    V[rng.random_range(0..V.len())]
                };
            }
        }
        3 if len >= 2 => {
            let i = rng.random_range(0..len - 1);
            let v = interesting_u32(rng, len) as u16;
            b[i..i + 2].copy_from_slice(&v.to_le_bytes());
        }
        4 if len >= 4 => {
            let i = rng.random_range(0..len - 3);
            let v = interesting_u32(rng, len);
            b[i..i + 4].copy_from_slice(&v.to_le_bytes());
        }
        5 => {
            let at = rng.random_range(0..=len);
            b.truncate(at);
        }
        6 => {
            let at = rng.random_range(0..=len);
            let n = rng.random_range(1..=64);
            let ins: Vec<u8> = (0..n).map(|_| rng.random()).collect();
            b.splice(at..at, ins);
        }
        7 if len > 0 => {
            let at = rng.random_range(0..len);
            let n = rng.random_range(1..=(len - at).min(128));
            b.drain(at..at + n);
        }
        8 if len > 0 => {
            let at = rng.random_range(0..len);
            let n = rng.random_range(1..=(len - at).min(256));
            let dup: Vec<u8> = b[at..at + n].to_vec();
            let to = rng.random_range(0..=len);
            b.splice(to..to, dup);
        }
        _ => {
            // overwrite a run with random bytes
            if len > 0 {
                let at = rng.random_range(0..len);
                let n = rng.random_range(1..=(len - at).min(32));
                for x in &mut b[at..at + n] {
                    *x = rng.random();
                }
            } else {
                b.push(rng.random());
            }
        }
    }
}

/// Random bytes (0..=max bytes).
pub fn random_bytes(rng: &mut Pcg64Mcg, max: usize) -> Vec<u8> {
    let n = rng.random_range(0..=max);
    (0..n).map(|_| rng.random()).collect()
}

// ---------------------------------------------------------------------------------------------
// TOML-level mutators

/// Replacement numbers: huge, negative, non-finite, zero, overflowing, odd syntax.
pub const NUMBERS: [&str; 30] = [
    "0",
    "-1",
    "1",
    "2",
    "-0.0",
    "0.0",
    "1e308",
    "-1e308",
    "1e-320",
    "nan",
    "-nan",
    "inf",
    "-inf",
    "+inf",
    "9223372036854775807",
    "-9223372036854775808",
    "18446744073709551615",
    "99999999999999999999999",
    "4294967296",
    "4294967295",
    "65536",
    "1025",
    "257",
    "1_000_000",
    "0x7fffffffffffffff",
    "1e9",
    "3.5",
    "1e400",
    "0o777",
    "1000000000000",
];

/// Replacement values of any type.
pub const VALUES: [&str; 16] = [
    "[]",
    "{}",
    "true",
    "false",
    "\"\"",
    "\"x\"",
    "[[1, 2], [3, 4]]",
    "[1, \"a\"]",
    "{ kind = \"x\" }",
    "1979-05-27T07:32:00Z",
    "'''\nmulti\n'''",
    "\"pca:/nonexistent/tetrad-fuzz.npz\"",
    "\"dict:\"",
    "[nan, inf]",
    "[0.0]",
    "{ from = 0, to = 1e300, step = 1e-300 }",
];

/// Characters to insert (multi-byte, control, TOML syntax).
const CHARS: [&str; 24] = [
    "=", "[", "]", "[[", "]]", "{", "}", "\"", "'", ",", ".", "#", "\n", "\r\n", "\t", "\0", "\\",
    "\u{7f}", "é", "€", "𝄞", "\u{feff}", "\u{202e}", "\u{fffd}",
];

/// Byte ranges of the number tokens of `s`.
fn number_spans(s: &str) -> Vec<(usize, usize)> {
    let b = s.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        let starts = b[i].is_ascii_digit()
            || ((b[i] == b'-' || b[i] == b'+') && b.get(i + 1).is_some_and(u8::is_ascii_digit));
        let prev_ok = i == 0 || !(b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_');
        if starts && prev_ok {
            let mut j = i + 1;
            while j < b.len()
                && (b[j].is_ascii_alphanumeric() || matches!(b[j], b'.' | b'_' | b'+' | b'-'))
            {
                j += 1;
            }
            out.push((i, j));
            i = j;
        } else {
            i += 1;
        }
    }
    out
}

/// Byte ranges of the values (after `=` up to the end of the line) of `s`.
fn value_spans(s: &str) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut off = 0;
    for line in s.split_inclusive('\n') {
        if let Some(eq) = line.find('=') {
            let end = line.trim_end_matches(['\n', '\r']).len();
            if eq < end {
                out.push((off + eq + 1, off + end));
            }
        }
        off += line.len();
    }
    out
}

/// Byte ranges of the string literals `"…"` of `s` (contents only).
fn string_spans(s: &str) -> Vec<(usize, usize)> {
    let b = s.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'"'
            && let Some(k) = b[i + 1..].iter().position(|&c| c == b'"' || c == b'\n')
        {
            if b[i + 1 + k] == b'"' {
                out.push((i + 1, i + 1 + k));
            }
            i += k + 2;
            continue;
        }
        i += 1;
    }
    out
}

fn pick<'a, T>(rng: &mut Pcg64Mcg, v: &'a [T]) -> Option<&'a T> {
    (!v.is_empty()).then(|| &v[rng.random_range(0..v.len())])
}

/// A char boundary at or before `i`.
fn floor_char(s: &str, mut i: usize) -> usize {
    i = i.min(s.len());
    while !s.is_char_boundary(i) {
        i -= 1;
    }
    i
}

/// One random token- or line-level mutation of a TOML text.
pub fn mutate_toml_once(rng: &mut Pcg64Mcg, s: &mut String, extra_strings: &[String]) {
    let lines: Vec<&str> = s.split_inclusive('\n').collect();
    match rng.random_range(0..12) {
        0..=2 => {
            // a number replaced
            if let Some(&(a, b)) = pick(rng, &number_spans(s)) {
                let with = NUMBERS[rng.random_range(0..NUMBERS.len())];
                s.replace_range(a..b, with);
            }
        }
        3 => {
            // a whole value replaced
            if let Some(&(a, b)) = pick(rng, &value_spans(s)) {
                let with = if rng.random_bool(0.7) {
                    format!(" {}", VALUES[rng.random_range(0..VALUES.len())])
                } else {
                    format!(" {}", NUMBERS[rng.random_range(0..NUMBERS.len())])
                };
                s.replace_range(a..b, &with);
            }
        }
        4 => {
            // a string's contents replaced
            if let Some(&(a, b)) = pick(rng, &string_spans(s)) {
                let with: String = match rng.random_range(0..4) {
                    0 => String::new(),
                    1 if !extra_strings.is_empty() => {
                        extra_strings[rng.random_range(0..extra_strings.len())].clone()
                    }
                    2 => s[a..b].chars().rev().collect(),
                    _ => (0..rng.random_range(1..12))
                        .map(|_| CHARS[rng.random_range(0..CHARS.len())])
                        .collect(),
                };
                s.replace_range(a..b, &with);
            }
        }
        5 if !lines.is_empty() => {
            // a line (a key) deleted
            let i = rng.random_range(0..lines.len());
            *s = lines
                .iter()
                .enumerate()
                .filter(|(k, _)| *k != i)
                .map(|(_, l)| *l)
                .collect();
        }
        6 if !lines.is_empty() => {
            // a line duplicated (a duplicate key or table), here or elsewhere
            let i = rng.random_range(0..lines.len());
            let to = rng.random_range(0..=lines.len());
            let mut v: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
            let mut l = v[i].clone();
            if !l.ends_with('\n') {
                l.push('\n');
            }
            v.insert(to, l);
            *s = v.concat();
        }
        7 if lines.len() >= 2 => {
            // two lines swapped
            let (i, j) = (
                rng.random_range(0..lines.len()),
                rng.random_range(0..lines.len()),
            );
            let mut v: Vec<String> = lines
                .iter()
                .map(|l| {
                    let mut l = l.to_string();
                    if !l.ends_with('\n') {
                        l.push('\n');
                    }
                    l
                })
                .collect();
            v.swap(i, j);
            *s = v.concat();
        }
        8 => {
            // syntax or odd characters inserted
            let at = floor_char(s, rng.random_range(0..=s.len()));
            let c = CHARS[rng.random_range(0..CHARS.len())];
            s.insert_str(at, c);
        }
        9 => {
            // random Unicode
            let at = floor_char(s, rng.random_range(0..=s.len()));
            let n = rng.random_range(1..8);
            let ins: String = (0..n)
                .map(|_| char::from_u32(rng.random_range(0..0x11_0000)).unwrap_or('\u{fffd}'))
                .collect();
            s.insert_str(at, &ins);
        }
        10 => {
            // a key renamed (one character changed)
            if let Some(&(a, _)) = pick(rng, &value_spans(s)) {
                let key_end = a - 1;
                let line_start = s[..key_end].rfind('\n').map_or(0, |p| p + 1);
                if key_end > line_start {
                    let at = floor_char(s, rng.random_range(line_start..key_end));
                    if let Some(ch) = s[at..].chars().next() {
                        let new = if ch == '_' { 'x' } else { '_' };
                        s.replace_range(at..at + ch.len_utf8(), new.encode_utf8(&mut [0; 4]));
                    }
                }
            }
        }
        _ => {
            // a range of the text deleted or duplicated
            if !s.is_empty() {
                let a = floor_char(s, rng.random_range(0..s.len()));
                let b = floor_char(s, (a + rng.random_range(1..64)).min(s.len()));
                if rng.random_bool(0.5) {
                    s.replace_range(a..b, "");
                } else {
                    let dup = s[a..b].to_string();
                    let to = floor_char(s, rng.random_range(0..=s.len()));
                    s.insert_str(to, &dup);
                }
            }
        }
    }
}

/// A mutated TOML text derived from `seed`: 1–4 token/line-level mutations, or byte-level
/// mutations (invalid UTF-8 included) converted lossily, or random bytes/UTF-8.
pub fn mutate_toml(rng: &mut Pcg64Mcg, seed: &str, extra_strings: &[String]) -> String {
    match rng.random_range(0..10) {
        0..=5 => {
            let mut s = seed.to_string();
            for _ in 0..rng.random_range(1..=4) {
                mutate_toml_once(rng, &mut s, extra_strings);
            }
            s
        }
        6..=8 => {
            let mut b = seed.as_bytes().to_vec();
            for _ in 0..rng.random_range(1..=4) {
                mutate_bytes(rng, &mut b);
            }
            String::from_utf8_lossy(&b).into_owned()
        }
        _ => {
            if rng.random_bool(0.5) {
                String::from_utf8_lossy(&random_bytes(rng, 512)).into_owned()
            } else {
                let n = rng.random_range(0..256);
                (0..n)
                    .map(|_| {
                        if rng.random_bool(0.5) {
                            CHARS[rng.random_range(0..CHARS.len())].to_string()
                        } else {
                            char::from(rng.random_range(0x20u8..0x7f)).to_string()
                        }
                    })
                    .collect()
            }
        }
    }
}

/// Input `case` of a TOML fuzz run: the `fixed` inputs first, then the unmutated `seeds`, then
/// a random seed mutated by [`mutate_toml`].
#[allow(dead_code)]
pub fn toml_case(
    rng: &mut Pcg64Mcg,
    case: u64,
    fixed: &[String],
    seeds: &[String],
    extra_strings: &[String],
) -> String {
    let i = case as usize;
    if i < fixed.len() {
        fixed[i].clone()
    } else if i < fixed.len() + seeds.len() {
        seeds[i - fixed.len()].clone()
    } else {
        let seed = &seeds[rng.random_range(0..seeds.len())];
        mutate_toml(rng, seed, extra_strings)
    }
}
