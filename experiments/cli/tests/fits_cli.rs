//! `tetrad denoise` with FITS files: the same frame as FITS (written by astropy) and as .npy
//! gives bit-identical output, FITS output keeps the input's header cards, bad-pixel maps and
//! compressed files work, unknown extensions are refused.

use std::path::{Path, PathBuf};
use std::process::Command;

use tetrad_io::fits::{self, Value};

fn tetrad() -> Command {
    Command::new(env!("CARGO_BIN_EXE_tetrad"))
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../io/tests/fixtures")
        .join(name)
}

fn run(args: &[&Path]) -> std::process::Output {
    tetrad()
        .arg("denoise")
        .args(args)
        .args(["--threads", "2"])
        .output()
        .unwrap()
}

fn succeeds(args: &[&Path]) {
    let out = run(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn bits(p: &Path) -> (bool, (usize, usize, usize), Vec<u32>) {
    let f = tetrad_io::read_frames(p).unwrap();
    (
        f.single,
        f.data.dim(),
        f.data.iter().map(|v| v.to_bits()).collect(),
    )
}

#[test]
fn fits_and_npy_inputs_give_the_same_bits() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (fin, nin) = (fixture("frame48.fits"), fixture("frame48.npy"));
    let outs = ["n.npy", "f.fits", "f.npy", "n.fits", "f.fits.gz", "f.FIT"].map(|n| d.join(n));
    succeeds(&[&nin, &outs[0]]);
    succeeds(&[&fin, &outs[1]]);
    succeeds(&[&fin, &outs[2]]);
    succeeds(&[&nin, &outs[3]]);
    succeeds(&[&fin, &outs[4]]);
    succeeds(&[&fin, &outs[5]]);
    let reference = bits(&outs[0]);
    assert!(reference.0);
    assert_eq!(reference.1, (1, 48, 48));
    for o in &outs[1..] {
        assert_eq!(bits(o), reference, "{}", o.display());
    }
    // FITS in, FITS out: the input's cards are kept, tetrad adds a HISTORY card
    for o in [&outs[1], &outs[4]] {
        let (_, h) = fits::read_frames(o).unwrap();
        assert_eq!(h.get("OBJECT"), Some(Ok(Value::Str("PyWFS test".into()))));
        assert_eq!(h.get("DETECTOR"), Some(Ok(Value::Str("OCAM2K".into()))));
        assert_eq!(h.get("EXPTIME"), Some(Ok(Value::Float(0.001))));
        assert_eq!(h.get("BITPIX"), Some(Ok(Value::Int(-32))));
        let hist = h.history();
        assert!(hist[0].contains("make_fixtures.py"), "{hist:?}");
        assert!(hist.last().unwrap().contains("tetrad"), "{hist:?}");
    }
    // .npy in, FITS out: only the structural cards and tetrad's HISTORY
    let (_, h) = fits::read_frames(&outs[3]).unwrap();
    assert_eq!(h.get("OBJECT"), None);
    assert_eq!(h.history().len(), 1);
}

#[test]
fn fits_stacks_and_bad_pixel_maps() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // a 3-frame stack as a FITS cube (written by tetrad-io) and as .npy
    let f = tetrad_io::read_frames(&fixture("frame48.npy")).unwrap();
    let mut stack = ndarray::Array3::<f32>::zeros((3, 48, 48));
    for (k, mut fr) in stack.outer_iter_mut().enumerate() {
        fr.assign(
            &f.data
                .index_axis(ndarray::Axis(0), 0)
                .mapv(|v| v + k as f32),
        );
    }
    let (sf, sn) = (d.join("stack.fits"), d.join("stack.npy"));
    tetrad_io::write_frames_atomic(&sf, &stack, false).unwrap();
    tetrad_io::write_frames_atomic(&sn, &stack, false).unwrap();
    // bad-pixel maps: the same map as FITS (BITPIX -32) and .npy
    let mut map = ndarray::Array3::<f32>::zeros((1, 48, 48));
    map[[0, 10, 11]] = 1.0;
    map[[0, 30, 2]] = 1.0;
    let (mf, mn) = (d.join("bad.fits"), d.join("bad.npy"));
    tetrad_io::write_frames_atomic(&mf, &map, true).unwrap();
    tetrad_io::write_frames_atomic(&mn, &map, true).unwrap();
    let (of, on) = (d.join("o.fits"), d.join("o.npy"));
    let flag = PathBuf::from("--bad-pixels");
    succeeds(&[&sf, &of, &flag, &mf]);
    succeeds(&[&sn, &on, &flag, &mn]);
    let (a, b) = (bits(&of), bits(&on));
    assert_eq!(a, b);
    assert_eq!(a.1, (3, 48, 48));
    assert!(!a.0);
    // the astropy uint8 image is a valid (16x24) map, the wrong shape here: named in the error
    let out = run(&[&sf, &of, &flag, &fixture("u8.fits")]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("u8.fits") && err.contains("16x24"), "{err}");
}

#[test]
fn bad_fits_inputs_fail_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let out = d.join("out.fits");
    let fails = |args: &[&Path], expect: &[&str]| {
        std::fs::write(&out, b"previous").unwrap();
        let o = run(args);
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        assert!(!o.status.success(), "{args:?} succeeded");
        for e in expect {
            assert!(err.contains(e), "{args:?}: stderr lacks '{e}': {err}");
        }
        assert_eq!(std::fs::read(&out).unwrap(), b"previous");
    };
    let fin = fixture("frame48.fits");
    // unknown extensions, in and out
    let txt = d.join("frame.txt");
    std::fs::write(&txt, b"x").unwrap();
    fails(&[&txt, &out], &["frame.txt", ".npy, .fits, .fit, .fits.gz"]);
    fails(
        &[&fin, &d.join("out.tiff")],
        &["out.tiff", "unknown file type"],
    );
    // a BLANK pixel reads as NaN: refused naming the pixel
    let blank = d.join("blank.fits");
    let cards = [
        format!("{:<8}= {:>20}", "SIMPLE", "T"),
        format!("{:<8}= {:>20}", "BITPIX", "16"),
        format!("{:<8}= {:>20}", "NAXIS", "2"),
        format!("{:<8}= {:>20}", "NAXIS1", "48"),
        format!("{:<8}= {:>20}", "NAXIS2", "48"),
        format!("{:<8}= {:>20}", "BLANK", "-1"),
        "END".into(),
    ];
    let mut b = Vec::new();
    for c in &cards {
        b.extend_from_slice(format!("{c:<80}").as_bytes());
    }
    b.resize(2880, b' ');
    let mut data = vec![0u8; 2 * 48 * 48];
    data[2 * (7 * 48 + 9)..2 * (7 * 48 + 9) + 2].copy_from_slice(&[0xff, 0xff]);
    b.extend_from_slice(&data);
    std::fs::write(&blank, &b).unwrap();
    fails(
        &[&blank, &out],
        &["blank.fits", "row 7", "col 9", "not finite"],
    );
    // truncated data
    let trunc = d.join("trunc.fits");
    let full = std::fs::read(&fin).unwrap();
    std::fs::write(&trunc, &full[..full.len() - 2880 - 100]).unwrap();
    fails(&[&trunc, &out], &["trunc.fits", "truncated"]);
    // NAXIS edited to 4 (no NAXIS3, NAXIS4 cards)
    let four = d.join("four.fits");
    let mut b4 = full.clone();
    let naxis = b4
        .chunks(80)
        .position(|c| c.starts_with(b"NAXIS   "))
        .unwrap();
    b4[naxis * 80 + 29] = b'4';
    std::fs::write(&four, &b4).unwrap();
    fails(&[&four, &out], &["four.fits", "NAXIS3", "missing"]);
}
