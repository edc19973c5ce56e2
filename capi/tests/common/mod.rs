//! Helpers shared by the C ABI tests.

/// A deterministic noisy four-pupil-like frame.
pub fn frame(h: usize, w: usize, seed: u64) -> Vec<f32> {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..h * w)
        .map(|i| {
            let (r, c) = ((i / w) as f32, (i % w) as f32);
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let noise = (state >> 40) as f32 / (1u64 << 24) as f32 - 0.5;
            let pupil = if ((r - h as f32 / 4.0).powi(2) + (c - w as f32 / 4.0).powi(2)) < 60.0 {
                20.0
            } else {
                2.0
            };
            pupil + 6.0 * noise
        })
        .collect()
}
