//! Figures 9 and 10: long-exposure K-band PSFs at magnitude 14.5, noisy vs denoised: images,
//! radial profiles, FWHM and contrast.

use anyhow::Result;
use serde_json::json;

use super::ReportInput;
use super::common::{
    Cell, Plots, Stats, finish, header, load_grid, num, paired, select, set_value, table,
};
use super::draw::{ImagePanel, images};
use crate::plot::{Axes, RangePoint};
use crate::sweep::{Row, psf_path};

/// The grid.
pub(crate) const GRID: &str = include_str!("../../grids/fig9_10.toml");

/// Radii (λ/D) of the contrast table.
const RADII: [f64; 4] = [2.0, 4.0, 8.0, 16.0];

/// Half width of the images (λ/D).
const EXTENT: f64 = 12.0;

/// λ/D in arcsec at 2.2 µm on the 8 m pupil.
const LAMBDA_D_ARCSEC: f64 = 2.2e-6 / 8.0 * 206_264.806;

/// The azimuthal mean at `r` λ/D (units of the diffraction-limited peak), linearly interpolated.
fn radial_at(r: &Row, lambda_d: f64) -> Option<f64> {
    let p = r.psf.as_ref()?;
    let x = lambda_d / p.pixel_lambda_d;
    let i = x.floor() as usize;
    let (a, b) = (
        *p.radial.get(i)?,
        *p.radial.get(i + 1).unwrap_or(&p.radial[i]),
    );
    Some(a + (x - i as f64) * (b - a))
}

fn stat(rows: &[&Row], f: &dyn Fn(&Row) -> Option<f64>) -> Stats {
    Stats::of(&rows.iter().filter_map(|r| f(r)).collect::<Vec<_>>())
}

/// The central `2·half + 1` pixels of a centred image.
fn crop(img: &ndarray::Array2<f64>, half: usize) -> (usize, Vec<f64>) {
    let (h, w) = img.dim();
    let (cy, cx) = (h / 2, w / 2);
    let half = half.min(cy).min(cx).min(h - 1 - cy).min(w - 1 - cx);
    let n = 2 * half + 1;
    let mut v = Vec::with_capacity(n * n);
    for r in cy - half..=cy + half {
        for c in cx - half..=cx + half {
            v.push(img[(r, c)]);
        }
    }
    (n, v)
}

/// Write `fig9-10.md`, `fig9-10.json` and the PNGs.
pub(crate) fn report(input: &ReportInput) -> Result<String> {
    let grid = load_grid(GRID, "fig9_10", input.scale)?;
    let m = input.merged;
    let mag = set_value(&grid, "run.magnitude").unwrap_or(f64::NAN);
    let procs = ["noisy", "denoised"];
    let rows_of = |p: &str| select(m, Some(p), &[]);
    let mut md = header(
        "Figures 9 and 10: long-exposure K-band PSFs (`tetrad experiment fig9-10`)",
        &grid,
        m,
    )?;
    md.push_str(&format!(
        "\nMagnitude {}. The PSF is the long exposure over the recorded steps at 2.2 µm, in λ/(4D) pixels, in units of \
         the diffraction-limited peak (so its peak is the long-exposure SR); λ/D = {LAMBDA_D_ARCSEC:.4}″. \
         Profiles: azimuthal means about the centre. Halo: the azimuthal mean at a radius in units of the \
         diffraction-limited peak; contrast: the same over the PSF's own peak.\n\n\
         Paper (§4.4): SR 63.7 → 68.2 % (64 → 68 %), FWHM 0.077″ (1.35 λ/D) → 0.068″ (1.19 λ/D), an 11.5 % reduction, \
         the morphology preserved, a more compact core and a better contrast (reduced halo); 1.5 s integration.\n",
        num(mag)
    ));
    md.push_str("\n## SR, FWHM and modal gain\n\n");
    let mut rows = Vec::new();
    let mut json_cells = Vec::new();
    for p in procs {
        let rs = rows_of(p);
        let c = Cell::of(&rs);
        let peak = stat(&rs, &|r| r.psf.as_ref().map(|x| x.peak));
        let fwhm = stat(&rs, &|r| r.psf.as_ref().map(|x| x.fwhm_lambda_d));
        rows.push(vec![
            p.to_string(),
            c.sr_pct(),
            c.sr_k_pct(),
            peak.fmt(100.0, 1),
            fwhm.fmt(1.0, 3),
            fwhm.fmt(LAMBDA_D_ARCSEC * 1000.0, 1),
            c.gain(),
            if p == "noisy" {
                "63.7 %, 1.35 λ/D (0.077″)".into()
            } else {
                "68.2 %, 1.19 λ/D (0.068″)".into()
            },
        ]);
        json_cells
            .push(json!({ "processor": p, "cell": c, "psf_peak": peak, "fwhm_lambda_d": fwhm }));
    }
    let (n, d) = (rows_of("noisy"), rows_of("denoised"));
    let d_sr = Stats::of(&paired(&d, &n, |r| r.sr));
    let d_peak = Stats::of(&paired(&d, &n, |r| {
        r.psf.as_ref().map_or(f64::NAN, |x| x.peak)
    }));
    let f_ratio = Stats::of(
        &d.iter()
            .filter_map(|x| {
                let y = n.iter().find(|y| y.seed == x.seed)?;
                Some(x.psf.as_ref()?.fwhm_lambda_d / y.psf.as_ref()?.fwhm_lambda_d)
            })
            .collect::<Vec<_>>(),
    );
    rows.push(vec![
        "denoised − noisy".into(),
        d_sr.fmt_signed(100.0, 1),
        String::new(),
        d_peak.fmt_signed(100.0, 1),
        format!("ratio {}", f_ratio.fmt(1.0, 3)),
        String::new(),
        String::new(),
        "+4.5 points; FWHM ratio 0.885".into(),
    ]);
    md.push_str(&table(
        &[
            "processor".into(),
            "SR Maréchal (%)".into(),
            "SR K long exposure (%)".into(),
            "PSF peak (%)".into(),
            "FWHM (λ/D)".into(),
            "FWHM (mas)".into(),
            "modal gain".into(),
            "paper".into(),
        ],
        &rows,
    ));
    md.push_str("\n## Halo and contrast at a few radii\n\n");
    let mut head = vec!["processor".to_string()];
    for r in RADII {
        head.push(format!("halo {} λ/D (×1e-3)", num(r)));
        head.push(format!("contrast {} λ/D (×1e-3)", num(r)));
    }
    let mut rows = Vec::new();
    let mut contrast_json = Vec::new();
    for p in procs {
        let rs = rows_of(p);
        let mut row = vec![p.to_string()];
        for r in RADII {
            let halo = stat(&rs, &|x| radial_at(x, r));
            let con = stat(&rs, &|x| {
                let pk = x.psf.as_ref()?.peak;
                (pk > 0.0)
                    .then(|| radial_at(x, r).map(|h| h / pk))
                    .flatten()
            });
            row.push(halo.fmt(1000.0, 2));
            row.push(con.fmt(1000.0, 2));
            contrast_json.push(
                json!({ "processor": p, "radius_lambda_d": r, "halo": halo, "contrast": con }),
            );
        }
        rows.push(row);
    }
    let mut row = vec!["denoised / noisy (paired)".to_string()];
    for r in RADII {
        let ratio = |f: &dyn Fn(&Row) -> Option<f64>| {
            Stats::of(
                &d.iter()
                    .filter_map(|x| {
                        let y = n.iter().find(|y| y.seed == x.seed)?;
                        let (a, b) = (f(x)?, f(y)?);
                        (b > 0.0).then_some(a / b)
                    })
                    .collect::<Vec<_>>(),
            )
        };
        row.push(ratio(&|x| radial_at(x, r)).fmt(1.0, 3));
        row.push(
            ratio(&|x| {
                let pk = x.psf.as_ref()?.peak;
                (pk > 0.0)
                    .then(|| radial_at(x, r).map(|h| h / pk))
                    .flatten()
            })
            .fmt(1.0, 3),
        );
    }
    rows.push(row);
    md.push_str(&table(&head, &rows));
    md.push_str("\nA ratio below 1: less light at that radius with the denoiser.\n");
    // plots
    let mut plots = Plots::new(input.out);
    let profile = |p: &str, upto: f64, bars: usize| -> Vec<RangePoint> {
        let rs = rows_of(p);
        let Some(px) = rs
            .iter()
            .find_map(|r| r.psf.as_ref().map(|x| x.pixel_lambda_d))
        else {
            return Vec::new();
        };
        let len = rs
            .iter()
            .filter_map(|r| r.psf.as_ref().map(|x| x.radial.len()))
            .max()
            .unwrap_or(0);
        (0..len)
            .take_while(|&i| i as f64 * px <= upto + 1e-9)
            .filter_map(|i| {
                let s = stat(&rs, &|r| {
                    r.psf.as_ref().and_then(|x| x.radial.get(i).copied())
                });
                s.point(i as f64 * px, 1.0).map(|q| {
                    if i % bars == 0 {
                        q
                    } else {
                        (q.0, q.1, q.1, q.1)
                    }
                })
            })
            .collect()
    };
    let full: Vec<(String, Vec<RangePoint>)> = procs
        .iter()
        .map(|p| (p.to_string(), profile(p, 30.0, 8)))
        .collect();
    plots.lines(
        "fig10_radial_profile.png",
        "azimuthal mean of the PSF vs radius, log scale (seed mean; bars: seed min/max every 2 λ/D)",
        (
            &format!("Fig. 10: radial profile of the K-band PSF, mag {}", num(mag)),
            "radius (λ/D)",
            "intensity / diffraction-limited peak",
        ),
        &full,
        Axes {
            log_y: true,
            markers: false,
            ..Axes::default()
        },
    );
    let zoom: Vec<(String, Vec<RangePoint>)> = procs
        .iter()
        .map(|p| (p.to_string(), profile(p, 3.0, 1)))
        .collect();
    plots.lines(
        "fig10_radial_core.png",
        "the core of the radial profile, 0–3 λ/D, linear (seed mean, bars: seed min/max)",
        (
            &format!("Fig. 10 (zoom): PSF core, mag {}", num(mag)),
            "radius (λ/D)",
            "intensity / diffraction-limited peak",
        ),
        &zoom,
        Axes::default(),
    );
    // images of the first seed that has both PSFs
    let pair = n
        .iter()
        .find_map(|x| d.iter().find(|y| y.seed == x.seed).map(|y| (*x, *y)));
    let mut image_note = String::new();
    match pair {
        None => image_note.push_str("No seed has both PSFs: no images.\n"),
        Some((a, b)) => {
            let read = |r: &Row| crate::npy::read_2d(&psf_path(input.runs, &r.hash), None);
            match (read(a), read(b)) {
                (Ok(ia), Ok(ib)) => {
                    let px = a.psf.as_ref().map_or(0.25, |x| x.pixel_lambda_d);
                    let half = (EXTENT / px).round() as usize;
                    let ((na, va), (_, vb)) = (crop(&ia, half), crop(&ib, half));
                    let cube = |x: f64| x.max(0.0).cbrt();
                    let ca: Vec<f64> = va.iter().map(|&x| cube(x)).collect();
                    let cb: Vec<f64> = vb.iter().map(|&x| cube(x)).collect();
                    let hi = ca.iter().chain(&cb).copied().fold(0.0, f64::max);
                    let diff: Vec<f64> = vb.iter().zip(&va).map(|(y, x)| (y - x).cbrt()).collect();
                    let dh = diff.iter().map(|x| x.abs()).fold(0.0, f64::max);
                    let ext = na as f64 / 2.0 * px;
                    let panels = vec![
                        ImagePanel {
                            title: format!("noisy (SR {:.1} %)", 100.0 * a.sr),
                            cols: na,
                            rows: na,
                            data: ca,
                            lo: 0.0,
                            hi,
                            diverging: false,
                        },
                        ImagePanel {
                            title: format!("denoised (SR {:.1} %)", 100.0 * b.sr),
                            cols: na,
                            rows: na,
                            data: cb,
                            lo: 0.0,
                            hi,
                            diverging: false,
                        },
                        ImagePanel {
                            title: "denoised − noisy (signed cube root)".into(),
                            cols: na,
                            rows: na,
                            data: diff,
                            lo: -dh,
                            hi: dh,
                            diverging: true,
                        },
                    ];
                    plots.draw(
                        "fig9_psf_images.png",
                        &format!("the K-band PSFs of seed {} (cube-root scaling, one scale for both) and their difference (red: more light with the denoiser)", a.seed),
                        |p| images(p, &format!("Fig. 9: long-exposure K-band PSFs, mag {}, seed {}", num(mag), a.seed), "λ/D", ext, &panels),
                    );
                }
                (ea, eb) => {
                    for (e, r) in [(ea.err(), a), (eb.err(), b)] {
                        if let Some(e) = e {
                            image_note
                                .push_str(&format!("PSF image of `{}` not read: {e}\n", r.name));
                        }
                    }
                }
            }
        }
    }
    if !image_note.is_empty() {
        md.push('\n');
        md.push_str(&image_note);
    }
    let json = json!({
        "magnitude": mag,
        "lambda_d_arcsec": LAMBDA_D_ARCSEC,
        "cells": json_cells,
        "delta_sr": d_sr,
        "delta_peak": d_peak,
        "fwhm_ratio": f_ratio,
        "halo_contrast": contrast_json,
        "paper": { "sr_noisy": 0.637, "sr_denoised": 0.682, "fwhm_noisy_lambda_d": 1.35, "fwhm_denoised_lambda_d": 1.19 },
    });
    finish(input, &grid, "fig9-10", md, json, &plots)
}

#[cfg(test)]
mod tests {
    use super::super::common::testing::{merged, out_dir, row, run, run_empty};
    use super::*;
    use crate::sweep::psf_summary;

    fn airy_like(side: usize, width: f64, peak: f64, halo: f64) -> Vec<f64> {
        let c = (side / 2) as f64;
        (0..side * side)
            .map(|i| {
                let (r, col) = ((i / side) as f64 - c, (i % side) as f64 - c);
                let d2 = r * r + col * col;
                peak * (-d2 / (2.0 * width * width)).exp() + halo / (1.0 + d2 / 400.0)
            })
            .collect()
    }

    #[test]
    fn psf_report_with_images_and_partial_grids() {
        let (_keep, dir) = out_dir("fig9-10");
        let side = 160;
        let mut rows = Vec::new();
        for s in [1u64, 11] {
            for (p, w, pk, h) in [("noisy", 2.4, 0.63, 0.004), ("denoised", 2.1, 0.68, 0.003)] {
                let mut r = row(p, &[], s, pk);
                let img = airy_like(side, w, pk, h * (1.0 + 0.1 * s as f64 / 11.0));
                r.psf = Some(psf_summary(side, &img, 0.25));
                if s == 1 {
                    crate::npy::write_f32_atomic(
                        &psf_path(&dir, &r.hash),
                        &[side as u64, side as u64],
                        img.iter().map(|&v| v as f32),
                    )
                    .unwrap();
                }
                rows.push(r);
            }
        }
        let m = merged("fig9-10", &[], rows, true);
        let md = run(report, &m, &dir);
        assert!(dir.join("fig9_psf_images.png").exists(), "{md}");
        assert!(dir.join("fig10_radial_profile.png").exists(), "{md}");
        let md = run_empty(report, "fig9-10", &dir);
        assert!(md.contains("No seed has both PSFs"), "{md}");
    }
}
