//! Writes the expected output of the C API test (`capi/tests/c/run.sh`): the first frames of
//! a stack of frames in an `.npy` file (`|i1`, `|u1`, `<i2`, `<f4` or `<f8`, C order, shape
//! `(frames, rows, cols)`), denoised by the Rust `Denoiser::denoise` (the parallel path of the
//! library and of the CLI), as `<f4` `.npy` files of the frames and of their σ̂.
//!
//! ```sh
//! cargo run --release -p tetrad-capi --example expected -- IN.npy N OUT_FRAMES.npy OUT_SIGMAS.npy [CONFIG.toml]
//! ```

use std::io::Write;

use ndarray::ArrayView2;
use tetrad_denoise::{DenoiseConfig, Denoiser};

type Failure = Box<dyn std::error::Error>;

/// The pixels (as f32) and shape of an `.npy` stack.
fn read_stack(path: &str) -> Result<(Vec<f32>, Vec<usize>), Failure> {
    let npy = npyz::NpyFile::new(std::io::BufReader::new(std::fs::File::open(path)?))?;
    let shape: Vec<usize> = npy.shape().iter().map(|&d| d as usize).collect();
    let descr = npy.dtype().descr();
    let values: Vec<f32> = if descr.contains("i1") {
        npy.into_vec::<i8>()?.into_iter().map(f32::from).collect()
    } else if descr.contains("u1") {
        npy.into_vec::<u8>()?.into_iter().map(f32::from).collect()
    } else if descr.contains("i2") {
        npy.into_vec::<i16>()?.into_iter().map(f32::from).collect()
    } else if descr.contains("f4") {
        npy.into_vec::<f32>()?
    } else if descr.contains("f8") {
        npy.into_vec::<f64>()?
            .into_iter()
            .map(|v| v as f32)
            .collect()
    } else {
        return Err(format!("{path}: unsupported dtype {descr}").into());
    };
    Ok((values, shape))
}

/// Write little-endian f32 values as a version 1.0 `.npy` file.
fn write_f32(path: &str, shape: &[usize], values: &[f32]) -> Result<(), Failure> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let tuple = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {tuple}, }}");
    // magic (6) + version (2) + length (2) + header + '\n', a multiple of 64 bytes
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    f.write_all(b"\x93NUMPY\x01\x00")?;
    f.write_all(&(header.len() as u16).to_le_bytes())?;
    f.write_all(header.as_bytes())?;
    for v in values {
        f.write_all(&v.to_le_bytes())?;
    }
    f.flush()?;
    Ok(())
}

fn main() -> Result<(), Failure> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 5 {
        return Err("usage: expected IN.npy N OUT_FRAMES.npy OUT_SIGMAS.npy [CONFIG.toml]".into());
    }
    let (pixels, shape) = read_stack(&args[1])?;
    let n: usize = args[2].parse()?;
    let [frames, rows, cols] = shape[..] else {
        return Err(format!("{}: expected a (frames, rows, cols) stack", args[1]).into());
    };
    let n = n.min(frames);
    let config = match args.get(5) {
        Some(p) => DenoiseConfig::from_toml_str(&std::fs::read_to_string(p)?)?,
        None => DenoiseConfig::default(),
    };
    let denoiser = Denoiser::new(config)?;
    let (mut out, mut sigmas) = (Vec::with_capacity(n * rows * cols), Vec::with_capacity(n));
    for f in pixels.chunks_exact(rows * cols).take(n) {
        let d = denoiser.denoise(ArrayView2::from_shape((rows, cols), f)?)?;
        out.extend(d.frame.iter().copied());
        sigmas.push(d.sigma);
    }
    write_f32(&args[3], &[n, rows, cols], &out)?;
    write_f32(&args[4], &[n], &sigmas)?;
    println!(
        "{n} frames of {rows}x{cols} denoised into {} and {}",
        args[3], args[4]
    );
    Ok(())
}
