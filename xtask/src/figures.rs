//! Figures with plotters: line charts (means with ± std bands), scatter plots, bar charts (with 95 %
//! intervals), heat maps (a value per grid cell, printed in it) and trajectory snapshots (an
//! x-z path with points coloured by a value, above the camera image of the instant), each
//! written as PNG (for the report) and SVG (beside it), atomically. The font is
//! DejaVu Sans, embedded, so nothing depends on the system's fonts.

use std::path::Path;
use std::sync::Once;

use anyhow::{Context, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;

/// Size of every figure (px).
const SIZE: (u32, u32) = (900, 540);

/// One colour per series position, the same in every figure of a paper (Table II's figures
/// draw twelve methods and a reference, so thirteen, the last black).
const PALETTE: [RGBColor; 13] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
    RGBColor(0, 0, 128),
    RGBColor(128, 0, 0),
    RGBColor(0, 0, 0),
];

/// The black of [`PALETTE`], for a reference drawn beside the series.
pub(crate) const REFERENCE_COLOUR: usize = 12;

/// A line, with an optional band `(x, lo, hi)`.
#[derive(Clone, Debug)]
pub(crate) struct Series {
    /// Legend entry.
    pub(crate) name: String,
    /// Index into the palette: one per method across a paper's figures.
    pub(crate) colour: usize,
    /// `(x, y)` points.
    pub(crate) points: Vec<(f64, f64)>,
    /// `(x, lo, hi)`: a shaded band around the line.
    pub(crate) band: Option<Vec<(f64, f64, f64)>>,
}

/// A bar with an optional interval.
#[derive(Clone, Debug)]
pub(crate) struct Bar {
    /// Its label under the axis.
    pub(crate) label: String,
    /// Index into the palette: one per method across a paper's figures.
    pub(crate) colour: usize,
    /// Its height.
    pub(crate) value: f64,
    /// A 95 % interval drawn as a whisker.
    pub(crate) interval: Option<(f64, f64)>,
}

/// One heat map: `values[r][c]` (missing cells blank), rows labelled bottom to top.
#[derive(Clone, Debug)]
pub(crate) struct HeatPanel {
    /// Its title.
    pub(crate) title: String,
    /// Row labels (y axis, bottom first).
    pub(crate) rows: Vec<String>,
    /// Column labels (x axis).
    pub(crate) cols: Vec<String>,
    /// The values.
    pub(crate) values: Vec<Vec<Option<f64>>>,
}

/// One instant of a trajectory: its x-z path, true and predicted future points (the predicted
/// ones coloured by `value`), and the camera's image.
#[derive(Clone, Debug)]
pub(crate) struct SnapshotPanel {
    /// Its title.
    pub(crate) title: String,
    /// The whole path `(x, z)`; the part before `now` is drawn solid, after it faint.
    pub(crate) path: Vec<(f64, f64)>,
    /// Index of the instant in `path`.
    pub(crate) now: usize,
    /// True future points.
    pub(crate) truth: Vec<(f64, f64)>,
    /// Predicted points with their error.
    pub(crate) predicted: Vec<(f64, f64, f64)>,
    /// The camera image: width, height, RGB bytes.
    pub(crate) image: (usize, usize, Vec<u8>),
}

/// A figure.
#[derive(Clone, Debug)]
pub(crate) enum Chart {
    /// Lines over a shared x axis.
    Lines {
        /// Caption at the top.
        title: String,
        /// x axis label (with unit).
        x_label: String,
        /// y axis label (with unit).
        y_label: String,
        /// The lines.
        series: Vec<Series>,
    },
    /// Points, one colour per series (its `band` is drawn as for lines).
    Scatter {
        /// Caption at the top.
        title: String,
        /// x axis label (with unit).
        x_label: String,
        /// y axis label (with unit).
        y_label: String,
        /// The point sets.
        series: Vec<Series>,
    },
    /// Labelled bars.
    Bars {
        /// Caption at the top.
        title: String,
        /// y axis label (with unit).
        y_label: String,
        /// The bars, left to right.
        bars: Vec<Bar>,
    },
    /// Heat maps side by side on one colour scale.
    Heatmaps {
        /// Caption at the top.
        title: String,
        /// x axis label.
        x_label: String,
        /// y axis label.
        y_label: String,
        /// The panels.
        panels: Vec<HeatPanel>,
    },
    /// Trajectory snapshots side by side.
    Snapshots {
        /// Caption at the top.
        title: String,
        /// The colour bar's label (the predicted points' value).
        value_label: String,
        /// The panels.
        panels: Vec<SnapshotPanel>,
    },
}

/// A colour from a dark-blue-to-yellow ramp for `t` in [0, 1].
fn ramp(t: f64) -> RGBColor {
    let t = t.clamp(0.0, 1.0);
    let stops = [
        (68.0, 1.0, 84.0),
        (59.0, 82.0, 139.0),
        (33.0, 145.0, 140.0),
        (94.0, 201.0, 98.0),
        (253.0, 231.0, 37.0),
    ];
    let x = t * (stops.len() - 1) as f64;
    let i = (x.floor() as usize).min(stops.len() - 2);
    let f = x - i as f64;
    let (a, b) = (stops[i], stops[i + 1]);
    let mix = |p: f64, q: f64| (p + f * (q - p)).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

/// Renders `chart` as `<dir>/<stem>.png` and `.svg`; returns the PNG's file name.
pub(crate) fn render(dir: &Path, stem: &str, chart: &Chart) -> anyhow::Result<String> {
    register_font();
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let (w, h) = SIZE;
    let mut rgb = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, SIZE).into_drawing_area();
        draw(&root, chart)?;
        root.present().map_err(|e| anyhow!("drawing {stem}.png: {e:?}"))?;
    }
    let mut png_bytes = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut png_bytes, w, h);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().context("encoding the PNG")?;
        writer.write_image_data(&rgb).context("encoding the PNG")?;
    }
    excavo_sim::stage::write_atomic(&dir.join(format!("{stem}.png")), &png_bytes)?;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, SIZE).into_drawing_area();
        draw(&root, chart)?;
        root.present().map_err(|e| anyhow!("drawing {stem}.svg: {e:?}"))?;
    }
    excavo_sim::stage::write_atomic(&dir.join(format!("{stem}.svg")), svg.as_bytes())?;
    Ok(format!("{stem}.png"))
}

fn bounds(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 {
        return (lo - 0.5, hi + 0.5);
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, chart: &Chart) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("plotting: {e:?}");
    root.fill(&WHITE).map_err(err)?;
    match chart {
        Chart::Lines { title, x_label, y_label, series }
        | Chart::Scatter { title, x_label, y_label, series } => {
            let dots = matches!(chart, Chart::Scatter { .. });
            let xs = series.iter().flat_map(|s| s.points.iter().map(|p| p.0));
            let ys = series.iter().flat_map(|s| {
                s.points.iter().map(|p| p.1).chain(s.band.iter().flatten().flat_map(|b| [b.1, b.2]))
            });
            let (x0, x1) = bounds(xs);
            let (y0, y1) = bounds(ys);
            let mut c = ChartBuilder::on(root)
                .caption(title, ("sans-serif", 22))
                .margin(12)
                .x_label_area_size(42)
                .y_label_area_size(64)
                .build_cartesian_2d(x0..x1, y0..y1)
                .map_err(err)?;
            c.configure_mesh()
                .x_desc(x_label.as_str())
                .y_desc(y_label.as_str())
                .x_label_formatter(&|v| tick(*v))
                .y_label_formatter(&|v| tick(*v))
                .label_style(("sans-serif", 14))
                .draw()
                .map_err(err)?;
            for s in series {
                let colour = PALETTE[s.colour % PALETTE.len()];
                if let Some(band) = &s.band {
                    let mut poly: Vec<(f64, f64)> = band.iter().map(|b| (b.0, b.2)).collect();
                    poly.extend(band.iter().rev().map(|b| (b.0, b.1)));
                    c.draw_series(std::iter::once(Polygon::new(poly, colour.mix(0.2))))
                        .map_err(err)?;
                }
                let drawn = if dots {
                    c.draw_series(
                        s.points.iter().map(|p| Circle::new(*p, 3, colour.mix(0.6).filled())),
                    )
                    .map_err(err)?
                } else {
                    c.draw_series(LineSeries::new(s.points.iter().copied(), colour.stroke_width(2)))
                        .map_err(err)?
                };
                // An unnamed series continues a named one (one legend entry for several paths).
                if !s.name.is_empty() {
                    drawn.label(s.name.clone()).legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                    });
                }
            }
            if series.len() > 1 || series.iter().any(|s| !s.name.is_empty()) {
                c.configure_series_labels()
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK)
                    .label_font(("sans-serif", 14))
                    .draw()
                    .map_err(err)?;
            }
        }
        Chart::Bars { title, y_label, bars } => {
            let ys = bars.iter().flat_map(|b| {
                [b.value, 0.0].into_iter().chain(b.interval.iter().flat_map(|i| [i.0, i.1]))
            });
            let (y0, y1) = bounds(ys);
            let n = bars.len().max(1);
            let labels: Vec<String> = bars.iter().map(|b| b.label.clone()).collect();
            let mut c = ChartBuilder::on(root)
                .caption(title, ("sans-serif", 22))
                .margin(12)
                .x_label_area_size(42)
                .y_label_area_size(64)
                .build_cartesian_2d(-0.5..(n as f64 - 0.5), y0.min(0.0)..y1)
                .map_err(err)?;
            c.configure_mesh()
                .disable_x_mesh()
                .x_labels(n)
                .x_label_formatter(&|x| {
                    let i = x.round();
                    if (x - i).abs() < 1e-6 && i >= 0.0 {
                        labels.get(i as usize).cloned().unwrap_or_default()
                    } else {
                        String::new()
                    }
                })
                .y_desc(y_label.as_str())
                .label_style(("sans-serif", 14))
                .draw()
                .map_err(err)?;
            for (i, b) in bars.iter().enumerate() {
                let colour = PALETTE[b.colour % PALETTE.len()];
                let x = i as f64;
                c.draw_series(std::iter::once(Rectangle::new(
                    [(x - 0.35, 0.0), (x + 0.35, b.value)],
                    colour.filled(),
                )))
                .map_err(err)?;
                if let Some((lo, hi)) = b.interval {
                    c.draw_series(std::iter::once(PathElement::new(
                        vec![(x, lo), (x, hi)],
                        BLACK.stroke_width(2),
                    )))
                    .map_err(err)?;
                    for y in [lo, hi] {
                        c.draw_series(std::iter::once(PathElement::new(
                            vec![(x - 0.1, y), (x + 0.1, y)],
                            BLACK.stroke_width(2),
                        )))
                        .map_err(err)?;
                    }
                }
            }
        }
        Chart::Heatmaps { title, x_label, y_label, panels } => {
            draw_heatmaps(root, title, x_label, y_label, panels).map_err(|e| anyhow!("{e}"))?;
        }
        Chart::Snapshots { title, value_label, panels } => {
            draw_snapshots(root, title, value_label, panels).map_err(|e| anyhow!("{e}"))?;
        }
    }
    Ok(())
}

fn draw_heatmaps<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    x_label: &str,
    y_label: &str,
    panels: &[HeatPanel],
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| format!("plotting: {e:?}");
    let values = panels.iter().flat_map(|p| p.values.iter().flatten().flatten().copied());
    let (lo, hi) = bounds(values);
    let root = root.titled(title, ("sans-serif", 22)).map_err(err)?;
    let areas = root.split_evenly((1, panels.len().max(1)));
    for (area, p) in areas.iter().zip(panels) {
        let (nr, nc) = (p.rows.len().max(1), p.cols.len().max(1));
        let mut c = ChartBuilder::on(area)
            .caption(&p.title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(48)
            .build_cartesian_2d(-0.5..(nc as f64 - 0.5), -0.5..(nr as f64 - 0.5))
            .map_err(err)?;
        let label = |labels: &[String], v: f64| {
            let i = v.round();
            if (v - i).abs() < 1e-6 && i >= 0.0 {
                labels.get(i as usize).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        };
        c.configure_mesh()
            .disable_mesh()
            .x_labels(nc)
            .y_labels(nr)
            .x_label_formatter(&|v| label(&p.cols, *v))
            .y_label_formatter(&|v| label(&p.rows, *v))
            .x_desc(x_label)
            .y_desc(y_label)
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(err)?;
        for (r, row) in p.values.iter().enumerate() {
            for (col, v) in row.iter().enumerate() {
                let Some(v) = v else { continue };
                let t = if hi > lo { (v - lo) / (hi - lo) } else { 0.5 };
                let (x, y) = (col as f64, r as f64);
                c.draw_series(std::iter::once(Rectangle::new(
                    [(x - 0.5, y - 0.5), (x + 0.5, y + 0.5)],
                    ramp(t).filled(),
                )))
                .map_err(err)?;
                let ink = if t > 0.6 { BLACK } else { WHITE };
                c.draw_series(std::iter::once(Text::new(
                    fmt_cell(*v),
                    (x - 0.3, y + 0.1),
                    ("sans-serif", 13).into_font().color(&ink),
                )))
                .map_err(err)?;
            }
        }
    }
    Ok(())
}

/// A cell's value in three significant digits.
fn fmt_cell(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let digits = (2 - v.abs().log10().floor() as i32).max(0) as usize;
    format!("{v:.digits$}")
}

fn draw_snapshots<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    value_label: &str,
    panels: &[SnapshotPanel],
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| format!("plotting: {e:?}");
    let root = root
        .titled(&format!("{title} (colour: {value_label})"), ("sans-serif", 20))
        .map_err(err)?;
    let (top, bottom) = root.split_vertically((root.dim_in_pixel().1 as f64 * 0.55) as u32);
    let values = panels.iter().flat_map(|p| p.predicted.iter().map(|q| q.2));
    let (_, vmax) = bounds(values.chain(std::iter::once(0.0)));
    let xs = panels.iter().flat_map(|p| {
        p.path
            .iter()
            .map(|q| q.0)
            .chain(p.truth.iter().map(|q| q.0))
            .chain(p.predicted.iter().map(|q| q.0))
    });
    let zs = panels.iter().flat_map(|p| {
        p.path
            .iter()
            .map(|q| q.1)
            .chain(p.truth.iter().map(|q| q.1))
            .chain(p.predicted.iter().map(|q| q.1))
    });
    let ((x0, x1), (z0, z1)) = (bounds(xs), bounds(zs));
    let n = panels.len().max(1);
    for (area, p) in top.split_evenly((1, n)).iter().zip(panels) {
        let mut c = ChartBuilder::on(area)
            .caption(&p.title, ("sans-serif", 15))
            .margin(6)
            .x_label_area_size(30)
            .y_label_area_size(44)
            .build_cartesian_2d(x0..x1, z0..z1)
            .map_err(err)?;
        c.configure_mesh()
            .x_desc("x (m)")
            .y_desc("z (m)")
            .x_labels(4)
            .y_labels(5)
            .x_label_formatter(&|v| tick(*v))
            .y_label_formatter(&|v| tick(*v))
            .label_style(("sans-serif", 11))
            .draw()
            .map_err(err)?;
        let brown = RGBColor(140, 86, 40);
        let past = &p.path[..(p.now + 1).min(p.path.len())];
        let future = &p.path[p.now.min(p.path.len())..];
        c.draw_series(LineSeries::new(past.iter().copied(), brown.stroke_width(2))).map_err(err)?;
        c.draw_series(LineSeries::new(future.iter().copied(), brown.mix(0.3).stroke_width(2)))
            .map_err(err)?;
        c.draw_series(p.truth.iter().map(|&q| Cross::new(q, 4, BLUE.stroke_width(2))))
            .map_err(err)?;
        let pts: Vec<(f64, f64)> = p.predicted.iter().map(|q| (q.0, q.1)).collect();
        c.draw_series(LineSeries::new(pts, BLACK.mix(0.4))).map_err(err)?;
        c.draw_series(p.predicted.iter().map(|&(x, z, v)| {
            Circle::new((x, z), 4, ramp(if vmax > 0.0 { v / vmax } else { 0.0 }).filled())
        }))
        .map_err(err)?;
    }
    for (area, p) in bottom.split_evenly((1, n)).iter().zip(panels) {
        let (w, h, data) = &p.image;
        let (aw, ah) = area.dim_in_pixel();
        let scale =
            ((f64::from(aw) - 8.0) / *w as f64).min((f64::from(ah) - 8.0) / *h as f64).max(0.1);
        let (ox, oy) = (((f64::from(aw) - scale * *w as f64) / 2.0) as i32, 4);
        // Pixel by pixel as rectangles, which every backend draws.
        for v in 0..*h {
            for u in 0..*w {
                let i = 3 * (v * w + u);
                let colour = RGBColor(data[i], data[i + 1], data[i + 2]);
                let (px, py) = (ox + (scale * u as f64) as i32, oy + (scale * v as f64) as i32);
                let (qx, qy) =
                    (ox + (scale * (u + 1) as f64) as i32, oy + (scale * (v + 1) as f64) as i32);
                area.draw(&Rectangle::new([(px, py), (qx, qy)], colour.filled())).map_err(err)?;
            }
        }
    }
    Ok(())
}

/// An axis tick: thousands and millions abbreviated, at most three decimals, no trailing
/// zeros (plotters' default prints 12000000.0, which runs into its neighbours).
fn tick(v: f64) -> String {
    let (scaled, suffix) = match v.abs() {
        a if a >= 1e6 => (v / 1e6, "M"),
        a if a >= 1e4 => (v / 1e3, "k"),
        _ => (v, ""),
    };
    let text = format!("{scaled:.3}");
    let text =
        if text.contains('.') { text.trim_end_matches('0').trim_end_matches('.') } else { &text };
    let text = if text == "-0" { "0" } else { text };
    format!("{text}{suffix}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn charts_render_to_png_and_svg() {
        let dir = std::env::temp_dir().join(format!("excavo-figures-{}", std::process::id()));
        let lines = Chart::Lines {
            title: "t".into(),
            x_label: "time (s)".into(),
            y_label: "height (m)".into(),
            series: vec![Series {
                name: "a".into(),
                colour: 0,
                points: vec![(0.0, 1.0), (1.0, 2.0)],
                band: Some(vec![(0.0, 0.5, 1.5), (1.0, 1.5, 2.5)]),
            }],
        };
        let bars = Chart::Bars {
            title: "b".into(),
            y_label: "share".into(),
            bars: vec![Bar {
                label: "x".into(),
                colour: 1,
                value: 0.4,
                interval: Some((0.2, 0.6)),
            }],
        };
        let heat = Chart::Heatmaps {
            title: "h".into(),
            x_label: "k".into(),
            y_label: "l".into(),
            panels: vec![HeatPanel {
                title: "RNN".into(),
                rows: vec!["1".into(), "2".into()],
                cols: vec!["1".into()],
                values: vec![vec![Some(0.1)], vec![None]],
            }],
        };
        let snaps = Chart::Snapshots {
            title: "s".into(),
            value_label: "error (mm)".into(),
            panels: vec![SnapshotPanel {
                title: "step 3".into(),
                path: vec![(0.4, 0.1), (0.45, 0.08), (0.5, 0.09)],
                now: 1,
                truth: vec![(0.5, 0.09)],
                predicted: vec![(0.49, 0.088, 3.0)],
                image: (2, 2, vec![255; 12]),
            }],
        };
        render(&dir, "heat", &heat).unwrap();
        render(&dir, "snaps", &snaps).unwrap();
        assert_eq!(render(&dir, "lines", &lines).unwrap(), "lines.png");
        render(&dir, "bars", &bars).unwrap();
        let png = std::fs::read(dir.join("lines.png")).unwrap();
        let svg = std::fs::read_to_string(dir.join("bars.svg")).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(&png[1..4], b"PNG");
        assert!(svg.contains("<svg") && svg.contains("share"), "the axis label is drawn");
    }

    #[test]
    fn ticks_are_short() {
        assert_eq!(tick(12_000_000.0), "12M");
        assert_eq!(tick(2_500_000.0), "2.5M");
        assert_eq!(tick(40_000.0), "40k");
        assert_eq!(tick(1_200.0), "1200");
        assert_eq!(tick(-2.5), "-2.5");
        assert_eq!(tick(0.125), "0.125");
        assert_eq!(tick(-0.0001), "0");
        assert_eq!(tick(0.0), "0");
    }
}
