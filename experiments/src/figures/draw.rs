//! Plots the line helpers of [`crate::plot`] do not draw: heat maps over two axes (one panel
//! per value of a third) and images (PSFs), with the same embedded font.

use std::error::Error;
use std::path::Path;

use plotters::coord::ranged1d::SegmentValue;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::plot::register;

fn lerp_colour(stops: &[(f64, (u8, u8, u8))], t: f64) -> RGBColor {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    for w in stops.windows(2) {
        let ((t0, a), (t1, b)) = (w[0], w[1]);
        if t <= t1 {
            let f = if t1 > t0 { (t - t0) / (t1 - t0) } else { 0.0 };
            let m = |x: u8, y: u8| (x as f64 + f * (y as f64 - x as f64)).round() as u8;
            return RGBColor(m(a.0, b.0), m(a.1, b.1), m(a.2, b.2));
        }
    }
    let c = stops[stops.len() - 1].1;
    RGBColor(c.0, c.1, c.2)
}

/// Viridis-like sequential colour of `t` in [0, 1].
pub(crate) fn sequential(t: f64) -> RGBColor {
    lerp_colour(
        &[
            (0.0, (68, 1, 84)),
            (0.25, (59, 82, 139)),
            (0.5, (33, 145, 140)),
            (0.75, (94, 201, 98)),
            (1.0, (253, 231, 37)),
        ],
        t,
    )
}

/// Blue–white–red diverging colour of `t` in [0, 1] (0.5 white).
pub(crate) fn diverging(t: f64) -> RGBColor {
    lerp_colour(
        &[
            (0.0, (33, 102, 172)),
            (0.25, (146, 197, 222)),
            (0.5, (247, 247, 247)),
            (0.75, (244, 165, 130)),
            (1.0, (178, 24, 43)),
        ],
        t,
    )
}

/// One panel of [`heatmaps`]: `z[iy][ix]` over the labels `xs` and `ys` (None: no value).
pub(crate) struct HeatPanel {
    /// Panel title.
    pub title: String,
    /// Column labels.
    pub xs: Vec<String>,
    /// Row labels (bottom to top).
    pub ys: Vec<String>,
    /// Values by row, then column.
    pub z: Vec<Vec<Option<f64>>>,
}

/// The colour scale of [`heatmaps`].
#[derive(Clone, Copy, Debug)]
pub(crate) struct HeatScale {
    /// Diverging colours about this value (None: sequential).
    pub centre: Option<f64>,
    /// Decimals of the cell annotations.
    pub prec: usize,
    /// Colours by ln(value) (positive values only).
    pub log: bool,
}

/// Heat maps side by side, one colour scale for all: diverging about `centre` when given,
/// sequential otherwise. Every cell is annotated with its value (`prec` decimals); cells with
/// no value are grey.
pub(crate) fn heatmaps(
    path: &Path,
    title: &str,
    (x_label, y_label): (&str, &str),
    panels: &[HeatPanel],
    HeatScale { centre, prec, log }: HeatScale,
) -> Result<(), Box<dyn Error>> {
    register();
    // the colour scale runs on ln(v) with `log` (v > 0 only)
    let tf = |v: f64| if log { v.ln() } else { v };
    let ok = |v: f64| v.is_finite() && (!log || v > 0.0);
    let vals: Vec<f64> = panels
        .iter()
        .flat_map(|p| p.z.iter().flatten().flatten().copied())
        .filter(|v| ok(*v))
        .collect();
    if panels.is_empty() || vals.is_empty() {
        return Err("nothing to plot".into());
    }
    let lo = vals.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    // position on the colour scale, 0..1
    let (tlo, thi) = (tf(lo), tf(hi));
    let pos = |v: f64| match centre {
        Some(c) => {
            let c = tf(c);
            let half = (thi - c).abs().max((tlo - c).abs()).max(1e-12);
            0.5 + 0.5 * (tf(v) - c) / half
        }
        None => {
            if thi > tlo {
                (tf(v) - tlo) / (thi - tlo)
            } else {
                0.5
            }
        }
    };
    let colour = |v: f64| match centre {
        Some(_) => diverging(pos(v)),
        None => sequential(pos(v)),
    };
    // white text on the dark ends of the scale
    let dark = |v: f64| match centre {
        Some(_) => (pos(v) - 0.5).abs() > 0.35,
        None => pos(v) < 0.45,
    };
    let w = 460 * panels.len() as u32;
    let root = BitMapBackend::new(path, (w.max(500), 520)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut scale_note = match centre {
        Some(c) => format!("blue < {} < red", super::common::num(c)),
        None => "dark low, yellow high".into(),
    };
    if log {
        scale_note.push_str(", log colour scale");
    }
    let root = root.titled(
        &format!(
            "{title} (range {:.p$} … {:.p$}; {scale_note})",
            lo,
            hi,
            p = prec
        ),
        ("sans-serif", 18),
    )?;
    let areas = root.split_evenly((1, panels.len()));
    for (p, area) in panels.iter().zip(areas.iter()) {
        let (nx, ny) = (p.xs.len().max(1) as i32, p.ys.len().max(1) as i32);
        let mut chart = ChartBuilder::on(area)
            .caption(&p.title, ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(44)
            .y_label_area_size(56)
            .build_cartesian_2d((0..nx - 1).into_segmented(), (0..ny - 1).into_segmented())?;
        let (xs, ys) = (p.xs.clone(), p.ys.clone());
        let lab = |v: &SegmentValue<i32>, l: &[String]| match v {
            SegmentValue::CenterOf(i) if *i >= 0 => l.get(*i as usize).cloned().unwrap_or_default(),
            _ => String::new(),
        };
        chart
            .configure_mesh()
            .disable_mesh()
            .x_labels(nx as usize)
            .y_labels(ny as usize)
            .x_label_formatter(&|v| lab(v, &xs))
            .y_label_formatter(&|v| lab(v, &ys))
            .x_desc(x_label)
            .y_desc(y_label)
            .label_style(("sans-serif", 13))
            .draw()?;
        let mut cells = Vec::new();
        let mut texts = Vec::new();
        for (iy, row) in p.z.iter().enumerate() {
            for (ix, v) in row.iter().enumerate() {
                let (x, y) = (ix as i32, iy as i32);
                let c = match v {
                    Some(v) if ok(*v) => colour(*v),
                    _ => RGBColor(190, 190, 190),
                };
                cells.push(Rectangle::new(
                    [
                        (SegmentValue::Exact(x), SegmentValue::Exact(y)),
                        (SegmentValue::Exact(x + 1), SegmentValue::Exact(y + 1)),
                    ],
                    c.filled(),
                ));
                let t = match v {
                    Some(v) if v.is_finite() => format!("{v:.p$}", p = prec),
                    _ => "–".into(),
                };
                let white = v.is_some_and(|v| ok(v) && dark(v));
                texts.push((t, x, y, white));
            }
        }
        chart.draw_series(cells)?;
        let style = TextStyle::from(("sans-serif", 12).into_font())
            .pos(Pos::new(HPos::Center, VPos::Center));
        chart.draw_series(texts.into_iter().map(|(t, x, y, white)| {
            Text::new(
                t,
                (SegmentValue::CenterOf(x), SegmentValue::CenterOf(y)),
                style.color(if white { &WHITE } else { &BLACK }),
            )
        }))?;
    }
    root.present()?;
    Ok(())
}

/// One image of [`images`]: `rows × cols` values, row 0 at the top, spanning
/// `[-extent, extent]` on both axes.
pub(crate) struct ImagePanel {
    /// Panel title.
    pub title: String,
    /// Columns.
    pub cols: usize,
    /// Rows.
    pub rows: usize,
    /// Row-major values (already scaled for display).
    pub data: Vec<f64>,
    /// The value of the lowest colour (or the negative end of a diverging scale).
    pub lo: f64,
    /// The value of the highest colour.
    pub hi: f64,
    /// Diverging colours (white at 0) instead of sequential.
    pub diverging: bool,
}

/// Images side by side with axes `[-extent, extent]` (`unit` on both axes).
pub(crate) fn images(
    path: &Path,
    title: &str,
    unit: &str,
    extent: f64,
    panels: &[ImagePanel],
) -> Result<(), Box<dyn Error>> {
    register();
    if panels.is_empty()
        || panels
            .iter()
            .any(|p| p.data.len() != p.rows * p.cols || p.rows == 0)
    {
        return Err("nothing to plot".into());
    }
    let root = BitMapBackend::new(path, (440 * panels.len() as u32, 500)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 18))?;
    let areas = root.split_evenly((1, panels.len()));
    for (p, area) in panels.iter().zip(areas.iter()) {
        let mut chart = ChartBuilder::on(area)
            .caption(&p.title, ("sans-serif", 14))
            .margin(8)
            .x_label_area_size(40)
            .y_label_area_size(48)
            .build_cartesian_2d(-extent..extent, -extent..extent)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc(unit)
            .y_desc(unit)
            .label_style(("sans-serif", 12))
            .draw()?;
        let (dx, dy) = (2.0 * extent / p.cols as f64, 2.0 * extent / p.rows as f64);
        let colour = |v: f64| {
            if p.diverging {
                let half = p.hi.abs().max(p.lo.abs()).max(1e-30);
                diverging(0.5 + 0.5 * v / half)
            } else {
                sequential(if p.hi > p.lo {
                    (v - p.lo) / (p.hi - p.lo)
                } else {
                    0.5
                })
            }
        };
        chart.draw_series((0..p.rows).flat_map(|r| {
            (0..p.cols).map(move |c| {
                let x0 = -extent + c as f64 * dx;
                let y1 = extent - r as f64 * dy;
                Rectangle::new(
                    [(x0, y1 - dy), (x0 + dx, y1)],
                    colour(p.data[r * p.cols + c]).filled(),
                )
            })
        }))?;
    }
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heatmaps_of_any_size_and_images() {
        let dir = tempfile::tempdir().unwrap();
        for (nx, ny) in [(1usize, 1usize), (1, 3), (4, 2)] {
            let p = HeatPanel {
                title: format!("{nx}×{ny}"),
                xs: (0..nx).map(|i| i.to_string()).collect(),
                ys: (0..ny).map(|i| i.to_string()).collect(),
                z: (0..ny)
                    .map(|y| {
                        (0..nx)
                            .map(|x| (x + y != 1).then_some((x * y) as f64 - 1.0))
                            .collect()
                    })
                    .collect(),
            };
            let path = dir.path().join(format!("h{nx}{ny}.png"));
            heatmaps(
                &path,
                "t",
                ("x", "y"),
                &[p],
                HeatScale {
                    centre: Some(0.0),
                    prec: 1,
                    log: nx == 4,
                },
            )
            .unwrap();
            assert!(path.exists());
        }
        let empty = HeatPanel {
            title: "e".into(),
            xs: vec!["a".into()],
            ys: vec!["b".into()],
            z: vec![vec![None]],
        };
        assert!(
            heatmaps(
                &dir.path().join("e.png"),
                "t",
                ("x", "y"),
                &[empty],
                HeatScale {
                    centre: None,
                    prec: 1,
                    log: false
                }
            )
            .is_err()
        );
        let img = ImagePanel {
            title: "i".into(),
            cols: 3,
            rows: 2,
            data: vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0],
            lo: 0.0,
            hi: 5.0,
            diverging: false,
        };
        images(&dir.path().join("i.png"), "t", "λ/D", 1.0, &[img]).unwrap();
    }
}
