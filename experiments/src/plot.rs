//! PNG plots (plotters with an embedded font, no system fonts needed).

use std::path::Path;

use plotters::prelude::*;

static FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

/// The series colours of every plot, in order.
const PALETTE: [RGBColor; 14] = [
    BLUE,
    RED,
    GREEN,
    MAGENTA,
    BLACK,
    CYAN,
    RGBColor(255, 140, 0),
    RGBColor(128, 0, 128),
    RGBColor(100, 100, 100),
    RGBColor(139, 69, 19),
    RGBColor(0, 128, 128),
    RGBColor(255, 192, 203),
    RGBColor(154, 205, 50),
    RGBColor(0, 0, 128),
];

/// Register the embedded font (once per process).
pub(crate) fn register() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// A line plot of several named series `(x, y)` to a PNG file.
pub fn lines(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[(&str, Vec<(f64, f64)>)],
) -> Result<(), Box<dyn std::error::Error>> {
    let ranged: Vec<(String, Vec<RangePoint>)> = series
        .iter()
        .map(|(n, s)| {
            (
                n.to_string(),
                s.iter().map(|&(x, y)| (x, y, y, y)).collect(),
            )
        })
        .collect();
    lines_with_range(path, title, x_label, y_label, &ranged, Axes::default())
}

/// A point `(x, y, low, high)` of [`lines_with_range`] (the range is drawn as an error bar).
pub type RangePoint = (f64, f64, f64, f64);

/// Axis options of [`lines_with_range`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Axes {
    /// Logarithmic y axis (non-positive values are left out).
    pub log_y: bool,
    /// Start the (linear) y axis at 0 or below.
    pub y_from_zero: bool,
    /// Draw point markers.
    pub markers: bool,
}

impl Default for Axes {
    fn default() -> Self {
        Axes {
            log_y: false,
            y_from_zero: true,
            markers: true,
        }
    }
}

/// Named series with a range at each point (e.g. the seed range), to a PNG file.
pub fn lines_with_range(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[(String, Vec<RangePoint>)],
    axes: Axes,
) -> Result<(), Box<dyn std::error::Error>> {
    register();
    let keep = |v: f64| v.is_finite() && (!axes.log_y || v > 0.0);
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for &(x, y, lo, hi) in series.iter().flat_map(|(_, s)| s.iter()) {
        if !(x.is_finite() && keep(y)) {
            continue;
        }
        x0 = x0.min(x);
        x1 = x1.max(x);
        for v in [y, lo, hi].into_iter().filter(|v| keep(*v)) {
            y0 = y0.min(v);
            y1 = y1.max(v);
        }
    }
    if !x0.is_finite() {
        return Err("nothing to plot".into());
    }
    let pad_x = ((x1 - x0) * 0.05).max(0.1);
    let root = BitMapBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut builder = ChartBuilder::on(&root);
    builder
        .caption(title, ("sans-serif", 22))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(70);
    macro_rules! draw {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc(x_label)
                .y_desc(y_label)
                .label_style(("sans-serif", 15))
                .draw()?;
            for (i, (name, s)) in series.iter().enumerate() {
                let c = PALETTE[i % PALETTE.len()];
                let pts: Vec<RangePoint> = s
                    .iter()
                    .copied()
                    .filter(|p| p.0.is_finite() && keep(p.1))
                    .collect();
                chart
                    .draw_series(LineSeries::new(
                        pts.iter().map(|p| (p.0, p.1)),
                        c.stroke_width(2),
                    ))?
                    .label(name.as_str())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                    });
                if axes.markers {
                    chart
                        .draw_series(pts.iter().map(|p| Circle::new((p.0, p.1), 3, c.filled())))?;
                }
                chart.draw_series(
                    pts.iter()
                        .filter(|p| keep(p.2) && keep(p.3) && p.3 > p.2)
                        .map(|p| ErrorBar::new_vertical(p.0, p.2, p.1, p.3, c.stroke_width(1), 6)),
                )?;
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .label_font(("sans-serif", 14))
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()?;
        }};
    }
    if axes.log_y {
        draw!(builder.build_cartesian_2d(
            (x0 - pad_x)..(x1 + pad_x),
            (y0 * 0.8..y1 * 1.25).log_scale()
        )?);
    } else {
        let pad_y = ((y1 - y0) * 0.1).max(0.01);
        let lo = if axes.y_from_zero {
            (y0 - pad_y).max(0.0).min(y0)
        } else {
            y0 - pad_y
        };
        draw!(builder.build_cartesian_2d((x0 - pad_x)..(x1 + pad_x), lo..(y1 + pad_y))?);
    }
    root.present()?;
    Ok(())
}

/// A grouped bar chart: one group per entry of `groups`, one bar per series in each group, to a
/// PNG file. Non-finite values are left out.
pub fn bars(
    path: &Path,
    title: &str,
    y_label: &str,
    groups: &[String],
    series: &[(String, Vec<f64>)],
) -> Result<(), Box<dyn std::error::Error>> {
    register();
    let y1 = series
        .iter()
        .flat_map(|(_, v)| v.iter().copied())
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max);
    if groups.is_empty() || series.is_empty() || y1 <= 0.0 {
        return Err("nothing to plot".into());
    }
    let root = BitMapBackend::new(path, (1100, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let ng = groups.len() as f64;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..ng, 0.0..y1 * 1.25)?;
    let names = groups.to_vec();
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(groups.len() * 2 + 1)
        .x_label_formatter(&move |x| {
            let i = x.floor() as usize;
            if (x - x.floor() - 0.5).abs() < 1e-6 && i < names.len() {
                names[i].clone()
            } else {
                String::new()
            }
        })
        .y_desc(y_label)
        .label_style(("sans-serif", 14))
        .draw()?;
    let w = 0.8 / series.len() as f64;
    for (si, (name, vals)) in series.iter().enumerate() {
        let c = PALETTE[si % PALETTE.len()];
        chart
            .draw_series(
                vals.iter()
                    .enumerate()
                    .filter(|(_, v)| v.is_finite())
                    .map(|(g, &v)| {
                        let x0 = g as f64 + 0.1 + si as f64 * w;
                        Rectangle::new([(x0, 0.0), (x0 + w * 0.9, v)], c.filled())
                    }),
            )?
            .label(name.as_str())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], c.filled()));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font(("sans-serif", 14))
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}
