//! The checked-in C header `capi/include/tetrad.h` is what cbindgen generates from
//! `capi/src/lib.rs` with `capi/cbindgen.toml`.

use std::path::Path;

#[test]
fn checked_in_header_is_up_to_date() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = cbindgen::Config::from_file(dir.join("cbindgen.toml")).expect("cbindgen.toml");
    let bindings = cbindgen::Builder::new()
        .with_config(config)
        .with_src(dir.join("src/lib.rs"))
        .generate()
        .expect("cbindgen generates the header");
    let mut generated = Vec::new();
    bindings.write(&mut generated);
    let path = dir.join("include/tetrad.h");
    if std::env::var_os("TETRAD_UPDATE_HEADER").is_some() {
        std::fs::write(&path, &generated).expect("write the header");
        return;
    }
    let checked_in = std::fs::read(&path).unwrap_or_default();
    assert!(
        checked_in == generated,
        "capi/include/tetrad.h is out of date with capi/src/lib.rs; regenerate it with\n  \
         TETRAD_UPDATE_HEADER=1 cargo test --release -p tetrad-capi --test header\n\
         --- generated ---\n{}",
        String::from_utf8_lossy(&generated)
    );
}
