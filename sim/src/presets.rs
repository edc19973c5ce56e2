//! The built-in presets and the paper's table of controlled modes.

/// The built-in presets (TOML), by name.
pub fn preset(name: &str) -> Option<&'static str> {
    match name {
        "vlt-paper" => Some(include_str!("../presets/vlt-paper.toml")),
        "elt-scao" => Some(include_str!("../presets/elt-scao.toml")),
        _ => None,
    }
}

/// The paper's Table 2: KL modes controlled by magnitude at 250, 500 and 1000 Hz.
pub fn paper_modes(magnitude: f64, frequency: f64) -> usize {
    const MAGS: [f64; 10] = [10.0, 12.0, 13.0, 14.0, 14.5, 15.0, 15.5, 16.0, 16.5, 17.0];
    const T250: [usize; 10] = [300, 275, 270, 220, 200, 175, 130, 90, 60, 40];
    const T500: [usize; 10] = [340, 340, 271, 250, 200, 130, 90, 60, 40, 20];
    const T1K: [usize; 10] = [340, 330, 225, 125, 100, 70, 40, 20, 10, 10];
    let table = if frequency < 375.0 {
        &T250
    } else if frequency < 750.0 {
        &T500
    } else {
        &T1K
    };
    // the row of the nearest tabulated magnitude at or below (brighter side when between)
    let mut idx = 0;
    for (i, m) in MAGS.iter().enumerate() {
        if magnitude + 1e-9 >= *m {
            idx = i;
        }
    }
    table[idx]
}
