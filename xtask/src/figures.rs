//! Figures with plotters: line charts (means with ± std bands) and bar charts (with 95 %
//! intervals), each written as PNG (for the report) and SVG (beside it), atomically. The font is
//! DejaVu Sans, embedded, so nothing depends on the system's fonts.

use std::path::Path;
use std::sync::Once;

use anyhow::{Context, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;

/// Size of every figure (px).
const SIZE: (u32, u32) = (900, 540);

/// One colour per series position, the same in every figure of a paper.
const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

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
    /// Labelled bars.
    Bars {
        /// Caption at the top.
        title: String,
        /// y axis label (with unit).
        y_label: String,
        /// The bars, left to right.
        bars: Vec<Bar>,
    },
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
        Chart::Lines { title, x_label, y_label, series } => {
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
                let drawn = c
                    .draw_series(LineSeries::new(s.points.iter().copied(), colour.stroke_width(2)))
                    .map_err(err)?;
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
