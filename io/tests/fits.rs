//! FITS reading against files written by astropy (`tests/fixtures/make_fixtures.py`), writing and
//! reading back, and the errors of bad files.

use std::path::{Path, PathBuf};

use ndarray::Array3;
use tetrad_io::fits::{self, FitsError, Header, Value};
use tetrad_io::{Format, IoError, npy};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

const IMAGES: [&str; 13] = [
    "u8.fits",
    "u16.fits",
    "i16.fits",
    "i32.fits",
    "f32.fits",
    "f64.fits",
    "scaled.fits",
    "blank.fits",
    "cube.fits",
    "ext.fits",
    "tab_ext.fits",
    "f32gz.fits.gz",
    "frame48.fits",
];

fn companion(name: &str) -> PathBuf {
    let stem = name.split('.').next().unwrap();
    fixture(&format!("{stem}.npy"))
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn astropy_fixtures_read_exactly_as_their_npy_values() {
    for name in IMAGES {
        let (shape, v) = tetrad_io::read_any_f64(&fixture(name)).unwrap();
        let (rshape, rv) = npy::read_any_f64(&companion(name)).unwrap();
        assert_eq!(shape, rshape, "{name}");
        assert_eq!(bits(&v), bits(&rv), "{name}");
    }
    // the edge values are there (not a vacuous comparison)
    let (_, u16v) = tetrad_io::read_any_f64(&fixture("u16.fits")).unwrap();
    assert_eq!(&u16v[..3], &[0.0, 32768.0, 65535.0]);
    let (_, blank) = tetrad_io::read_any_f64(&fixture("blank.fits")).unwrap();
    assert_eq!(blank.iter().filter(|v| v.is_nan()).count(), 2);
    assert!(blank[5].is_nan() && blank[100].is_nan());
    let (_, f32v) = tetrad_io::read_any_f64(&fixture("f32.fits")).unwrap();
    assert_eq!(f32v[0].to_bits(), (-0.0f64).to_bits());
    assert!(f32v[3].is_nan());
}

#[test]
fn frames_from_images_cubes_and_extensions() {
    for (name, n, single) in [
        ("f32.fits", 1, true),
        ("cube.fits", 3, false),
        ("ext.fits", 1, true),
        ("tab_ext.fits", 1, true),
        ("f32gz.fits.gz", 1, true),
        ("u16.fits", 1, true),
    ] {
        let f = tetrad_io::read_frames(&fixture(name)).unwrap();
        assert_eq!(f.data.dim(), (n, 16, 24), "{name}");
        assert_eq!(f.single, single, "{name}");
        let (_, rv) = npy::read_any_f64(&companion(name)).unwrap();
        let want: Vec<u32> = rv.iter().map(|&v| (v as f32).to_bits()).collect();
        let got: Vec<u32> = f.data.iter().map(|v| v.to_bits()).collect();
        assert_eq!(got, want, "{name}");
    }
    let img = fits::read_image::<f32>(&fixture("tab_ext.fits")).unwrap();
    assert_eq!(img.hdu, 2);
    let m = tetrad_io::read_2d(&fixture("u8.fits"), Some((16, 24))).unwrap();
    assert_eq!(m[[0, 1]], 37.0);
    let e = tetrad_io::read_2d(&fixture("u8.fits"), Some((24, 16))).unwrap_err();
    assert!(e.to_string().contains("expected (24, 16)"), "{e}");
    let e = tetrad_io::read_2d(&fixture("cube.fits"), None).unwrap_err();
    assert!(e.to_string().contains("must be 2-D"), "{e}");
}

#[test]
fn header_cards_are_read() {
    for name in ["f32.fits", "ext.fits", "f32gz.fits.gz"] {
        let (_, h) = tetrad_io::read_frames_with_header(&fixture(name)).unwrap();
        let h = h.unwrap();
        assert_eq!(h.get("OBJECT"), Some(Ok(Value::Str("PyWFS test".into()))));
        assert_eq!(h.get("EXPTIME"), Some(Ok(Value::Float(0.001))));
        assert!(h.history().iter().any(|s| s.contains("make_fixtures.py")));
        assert!(h.cards().all(|c| c.len() == 80));
    }
    let h = fits::read_image::<f64>(&fixture("u16.fits"))
        .unwrap()
        .header;
    assert_eq!(h.get("BZERO"), Some(Ok(Value::Int(32768))));
    assert!(!h.kept_cards().any(|c| c.starts_with("BZERO")));
}

#[test]
fn written_files_read_back_exactly_with_the_header_kept() {
    let dir = tempfile::tempdir().unwrap();
    let (cube, h) = fits::read_frames(&fixture("u16.fits")).unwrap();
    let mut data = Array3::<f32>::zeros((2, 5, 7));
    for (i, v) in data.iter_mut().enumerate() {
        *v = (i as f32 - 20.0) * 0.37;
    }
    data[[0, 0, 0]] = -0.0;
    data[[1, 2, 3]] = f32::NAN;
    for name in ["a.fits", "b.FIT", "c.fits.gz", "d.fit.gz"] {
        let p = dir.path().join(name);
        tetrad_io::write_frames_with_header_atomic(&p, &data, false, Some(&h)).unwrap();
        let (f, h2) = tetrad_io::read_frames_with_header(&p).unwrap();
        let h2 = h2.unwrap();
        assert!(!f.single);
        assert_eq!(f.data.dim(), (2, 5, 7));
        let a: Vec<u32> = f.data.iter().map(|v| v.to_bits()).collect();
        let b: Vec<u32> = data.iter().map(|v| v.to_bits()).collect();
        assert_eq!(a, b, "{name}");
        assert_eq!(h2.get("BITPIX"), Some(Ok(Value::Int(-32))));
        assert_eq!(h2.get("NAXIS3"), Some(Ok(Value::Int(2))));
        assert_eq!(h2.get("NAXIS1"), Some(Ok(Value::Int(7))));
        assert_eq!(h2.get("BZERO"), None, "{name}: BZERO no longer holds");
        assert_eq!(h2.get("BSCALE"), None);
        assert_eq!(h2.get("OBJECT"), Some(Ok(Value::Str("PyWFS test".into()))));
        assert_eq!(h2.get("EXPTIME"), Some(Ok(Value::Float(0.001))));
        let hist = h2.history();
        assert!(hist.iter().any(|s| s.contains("make_fixtures.py")));
        assert!(hist.last().unwrap().contains("tetrad"));
        assert_eq!(h2.commentary("COMMENT").len(), 1);
        if !name.ends_with(".gz") {
            assert_eq!(std::fs::metadata(&p).unwrap().len() % 2880, 0);
        }
    }
    // single frame: NAXIS = 2; a header-less write (from .npy) still says who wrote it
    let p = dir.path().join("one.fits");
    let one = cube.data.clone();
    tetrad_io::write_frames_atomic(&p, &one, true).unwrap();
    let (f, h) = fits::read_frames(&p).unwrap();
    assert!(f.single);
    assert_eq!(f.data, one);
    assert_eq!(h.get("NAXIS"), Some(Ok(Value::Int(2))));
    assert_eq!(h.get("OBJECT"), None);
    assert_eq!(h.history().len(), 1);
    // write_f32_atomic of any shape, 1-D included
    let p = dir.path().join("line.fits");
    tetrad_io::write_f32_atomic(&p, &[4], [1.0f32, 2.0, 3.0, 4.0].into_iter()).unwrap();
    let (shape, v) = tetrad_io::read_any_f64(&p).unwrap();
    assert_eq!((shape, v), (vec![4], vec![1.0, 2.0, 3.0, 4.0]));
}

#[test]
fn failed_writes_leave_the_previous_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("out.fits");
    std::fs::write(&p, b"previous").unwrap();
    let e = tetrad_io::write_f32_atomic(&p, &[3, 3], [1.0f32; 8].into_iter()).unwrap_err();
    assert!(e.to_string().contains("8 values"), "{e}");
    assert_eq!(std::fs::read(&p).unwrap(), b"previous");
    let missing = dir.path().join("no/such/dir/out.fits");
    assert!(tetrad_io::write_f32_atomic(&missing, &[1], [1.0f32].into_iter()).is_err());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

#[test]
fn unknown_extensions_are_refused_by_name() {
    assert_eq!(Format::of(Path::new("a/b.NPY")), Some(Format::Npy));
    assert_eq!(Format::of(Path::new("x.Fits.GZ")), Some(Format::Fits));
    assert_eq!(Format::of(Path::new("x.npy.gz")), None);
    assert_eq!(Format::of(Path::new("x.gz")), None);
    for p in ["frames.txt", "frames", "frames.fits.bz2"] {
        let e = tetrad_io::read_frames(Path::new(p)).unwrap_err();
        assert!(matches!(e, IoError::UnknownExtension { .. }));
        let s = e.to_string();
        assert!(
            s.contains(p) && s.contains(".npy, .fits, .fit, .fits.gz"),
            "{s}"
        );
        let e = tetrad_io::write_f32_atomic(Path::new(p), &[1], [0.0f32].into_iter());
        assert!(matches!(e, Err(IoError::UnknownExtension { .. })));
    }
}

/// A primary header from `cards` (each padded to 80), `END`, block padding, then `data`.
fn fits_file(cards: &[&str], data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    for c in cards.iter().chain(&["END"]) {
        let mut b = [b' '; 80];
        b[..c.len()].copy_from_slice(c.as_bytes());
        out.extend_from_slice(&b);
    }
    out.resize(out.len().div_ceil(2880) * 2880, b' ');
    out.extend_from_slice(data);
    out
}

fn card(k: &str, v: &str) -> String {
    format!("{k:<8}= {v:>20}")
}

fn err(bytes: &[u8]) -> String {
    let e = fits::read_frames_from_bytes(bytes, Path::new("bad.fits")).unwrap_err();
    let s = e.to_string();
    assert!(s.starts_with("bad.fits: "), "{s}");
    s
}

#[test]
fn bad_headers_give_errors_naming_the_keyword() {
    let simple = card("SIMPLE", "T");
    let base = |extra: &[String], data: &[u8]| {
        let mut c = vec![simple.clone()];
        c.extend_from_slice(extra);
        let refs: Vec<&str> = c.iter().map(String::as_str).collect();
        fits_file(&refs, data)
    };
    let b16 = card("BITPIX", "16");
    let s = err(&base(&[card("BITPIX", "12"), card("NAXIS", "0")], &[]));
    assert!(s.contains("BITPIX") && s.contains("12"), "{s}");
    let s = err(&base(
        &[
            b16.clone(),
            card("NAXIS", "4"),
            card("NAXIS1", "1"),
            card("NAXIS2", "1"),
            card("NAXIS3", "1"),
            card("NAXIS4", "1"),
        ],
        &[0; 2],
    ));
    assert!(s.contains("keyword NAXIS:") && s.contains("is 4"), "{s}");
    let s = err(&base(
        &[
            b16.clone(),
            card("NAXIS", "2"),
            card("NAXIS1", "4"),
            card("NAXIS2", "0"),
        ],
        &[],
    ));
    assert!(s.contains("NAXIS2") && s.contains("empty axis"), "{s}");
    let s = err(&base(
        &[
            b16.clone(),
            card("NAXIS", "2"),
            card("NAXIS1", "999999"),
            card("NAXIS2", "999999"),
        ],
        &[],
    ));
    assert!(s.contains("truncated") && s.contains("needs"), "{s}");
    let s = err(&base(
        &[
            b16.clone(),
            card("NAXIS", "3"),
            card("NAXIS1", "4294967296"),
            card("NAXIS2", "4294967296"),
            card("NAXIS3", "4294967296"),
        ],
        &[],
    ));
    assert!(s.contains("overflows"), "{s}");
    let s = err(&base(
        &[b16.clone(), card("NAXIS", "2"), card("NAXIS1", "2")],
        &[],
    ));
    assert!(s.contains("NAXIS2") && s.contains("missing"), "{s}");
    let s = err(&base(
        &[
            b16.clone(),
            card("NAXIS", "2"),
            card("NAXIS1", "2"),
            card("NAXIS2", "-2"),
        ],
        &[],
    ));
    assert!(s.contains("NAXIS2") && s.contains("negative"), "{s}");
    let s = err(&base(
        &[
            b16.clone(),
            card("NAXIS", "2"),
            card("NAXIS1", "2"),
            card("NAXIS2", "2"),
            card("BZERO", "'abc'"),
        ],
        &[0; 8],
    ));
    assert!(s.contains("BZERO"), "{s}");
    let s = err(&base(&[b16.clone(), card("NAXIS", "0")], &[]));
    assert!(s.contains("no IMAGE extension"), "{s}");
    let s = err(&base(
        &[b16.clone(), card("NAXIS", "1"), card("NAXIS1", "3")],
        &[0; 6],
    ));
    assert!(s.contains("[3]") && s.contains("[H, W]"), "{s}");
    let s = err(&fits_file(&[&card("SIMPLE", "F")], &[]));
    assert!(s.contains("SIMPLE"), "{s}");
    let s = err(b"not a FITS file at all");
    assert!(s.contains("SIMPLE"), "{s}");
    let mut no_end = base(&[b16.clone(), card("NAXIS", "0")], &[]);
    no_end.truncate(2880);
    for c in no_end.chunks_mut(80) {
        if c.starts_with(b"END") {
            c[..3].copy_from_slice(b"   ");
        }
    }
    let s = err(&no_end);
    assert!(s.contains("no END card"), "{s}");
    let mut ctrl = base(&[b16, card("NAXIS", "0")], &[]);
    ctrl[170] = b'\t';
    let s = err(&ctrl);
    assert!(s.contains("card 3") && s.contains("0x09"), "{s}");
    // a valid 2x2 int16 image with a BLANK pixel reads as NaN there
    let ok = base(
        &[
            card("BITPIX", "16"),
            card("NAXIS", "2"),
            card("NAXIS1", "2"),
            card("NAXIS2", "2"),
            card("BLANK", "-1"),
            card("BZERO", "1.0D1"),
        ],
        &[0, 1, 0xff, 0xff, 0, 2, 0, 3],
    );
    let (f, _) = fits::read_frames_from_bytes(&ok, Path::new("ok.fits")).unwrap();
    let v: Vec<f32> = f.data.iter().copied().collect();
    assert_eq!(v[0], 11.0);
    assert!(v[1].is_nan());
    assert_eq!(&v[2..], &[12.0, 13.0]);
}

#[test]
fn gzip_is_capped_and_checked() {
    let raw = std::fs::read(fixture("f32.fits")).unwrap();
    let gz = std::fs::read(fixture("f32gz.fits.gz")).unwrap();
    assert_eq!(fits::gunzip(&gz, Path::new("x"), 1 << 20).unwrap(), raw);
    let e = fits::gunzip(&gz, Path::new("x.fits.gz"), 1000).unwrap_err();
    assert!(matches!(e, FitsError::Gzip { .. }));
    assert!(e.to_string().contains("more than 1000 bytes"), "{e}");
    let e = fits::gunzip(&raw, Path::new("x.fits.gz"), 1 << 20).unwrap_err();
    assert!(e.to_string().contains("gzip magic"), "{e}");
    let e = fits::gunzip(&gz[..gz.len() - 9], Path::new("x.fits.gz"), 1 << 20).unwrap_err();
    assert!(e.to_string().starts_with("x.fits.gz: gzip:"), "{e}");
    // a gzip file read under a plain .fits name is refused as not FITS
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("mislabelled.fits");
    std::fs::write(&p, &gz).unwrap();
    let e = tetrad_io::read_frames(&p).unwrap_err().to_string();
    assert!(
        e.contains("mislabelled.fits") && e.contains("SIMPLE"),
        "{e}"
    );
}

#[test]
fn header_editing() {
    let mut h = Header::new();
    h.push_card("OBSERVER= 'me'").unwrap();
    h.push_card("HISTORY hello").unwrap();
    assert!(h.push_card("END").is_err());
    assert!(h.push_card("BAD\u{e9}").is_err());
    assert!(h.push_card(&"X".repeat(81)).is_err());
    assert_eq!(h.len(), 2);
    assert!(Header::is_kept("OBSERVER") && Header::is_kept("HISTORY"));
    for k in ["NAXIS", "NAXIS12", "BZERO", "CHECKSUM", "DATAMAX", "EXTEND"] {
        assert!(!Header::is_kept(k), "{k}");
    }
    assert!(Header::is_kept("NAXISX"));
}
