//! PNG plots of the evaluations, drawn with `plotters` into a pixel buffer and encoded with
//! `image`. Text is set in DejaVu Sans read from the Debian package `fonts-dejavu-core`
//! (installed by `.ci/setup.sh`): plotters' `ab_glyph` backend needs the font's bytes.

use std::path::Path;
use std::sync::OnceLock;

use anyhow::{anyhow, Context};
use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};

const FONT_PATH: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";
const FONT: &str = "sans-serif";

/// Registers the font once per process.
fn font() -> anyhow::Result<()> {
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        let bytes = std::fs::read(FONT_PATH).map_err(|e| {
            format!("reading the plot font {FONT_PATH} ({e}); run .ci/setup.sh (fonts-dejavu-core)")
        })?;
        // plotters keeps fonts for the process's life: leaking the one file is what it asks.
        register_font(FONT, FontStyle::Normal, Box::leak(bytes.into_boxed_slice()))
            .map_err(|_| format!("{FONT_PATH} is not a font plotters can read"))
    })
    .clone()
    .map_err(|e| anyhow!(e))
}

/// Distinct line colours, in series order.
const PALETTE: [RGBColor; 10] = [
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
];

fn save(path: &Path, buf: Vec<u8>, (w, h): (u32, u32)) -> anyhow::Result<()> {
    let img = image::RgbImage::from_raw(w, h, buf).ok_or_else(|| anyhow!("plot buffer size"))?;
    img.save(path)
        .with_context(|| format!("writing {}", path.display()))
}

fn draw_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("drawing a plot: {e:?}")
}

/// One line per series over integer x values, y in percent (0–100), with a legend.
pub fn lines(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[(String, Vec<(u32, f64)>)],
) -> anyhow::Result<()> {
    font()?;
    let size = (760u32, 480u32);
    let mut buf = vec![255u8; (size.0 * size.1 * 3) as usize];
    let (x0, x1) = series
        .iter()
        .flat_map(|(_, p)| p.iter().map(|(x, _)| *x))
        .fold((u32::MAX, 0), |(a, b), x| (a.min(x), b.max(x)));
    let (x0, x1) = if x0 > x1 {
        (0, 1)
    } else {
        (x0, x1.max(x0 + 1))
    };
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, (FONT, 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(x0 as f64 - 0.2..x1 as f64 + 0.2, 0f64..102f64)
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .x_labels((x1 - x0 + 1) as usize)
            .x_label_formatter(&|x| format!("{x:.0}"))
            .label_style((FONT, 14))
            .draw()
            .map_err(draw_err)?;
        for (i, (name, points)) in series.iter().enumerate() {
            let colour = PALETTE[i % PALETTE.len()];
            let pts: Vec<(f64, f64)> = points.iter().map(|(x, y)| (*x as f64, *y)).collect();
            chart
                .draw_series(LineSeries::new(pts.clone(), colour.stroke_width(2)))
                .map_err(draw_err)?
                .label(name.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
                });
            chart
                .draw_series(pts.into_iter().map(|p| Circle::new(p, 3, colour.filled())))
                .map_err(draw_err)?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FONT, 13))
            .draw()
            .map_err(draw_err)?;
        root.present().map_err(draw_err)?;
    }
    save(path, buf, size)
}

/// Side-by-side histograms of per-item accuracies (fractions in 0..=1), one panel per
/// series, in ten bins of 10 % each; the count of each bar is written above it (the layout
/// of the paper's per-DS accuracy figure).
pub fn histograms(path: &Path, title: &str, panels: &[(String, Vec<f64>)]) -> anyhow::Result<()> {
    font()?;
    let n = panels.len().max(1) as u32;
    let size = (320 * n, 340u32);
    let mut buf = vec![255u8; (size.0 * size.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let root = root.titled(title, (FONT, 18)).map_err(draw_err)?;
        let areas = root.split_evenly((1, n as usize));
        for (i, ((name, values), area)) in panels.iter().zip(&areas).enumerate() {
            let mut counts = [0u32; 10];
            for v in values {
                // 100 % falls into the last bin, as the paper's "90–100" bar holds it.
                counts[((v.clamp(0.0, 1.0) * 10.0) as usize).min(9)] += 1;
            }
            let top = counts.iter().copied().max().unwrap_or(0).max(1);
            let mut chart = ChartBuilder::on(area)
                .caption(format!("{name} ({} DS windows)", values.len()), (FONT, 14))
                .margin(10)
                .x_label_area_size(36)
                .y_label_area_size(36)
                .build_cartesian_2d(0f64..100f64, 0f64..f64::from(top) * 1.25)
                .map_err(draw_err)?;
            chart
                .configure_mesh()
                .disable_x_mesh()
                .x_desc("accuracy (%)")
                .y_desc("DS windows")
                .light_line_style(WHITE)
                .x_labels(6)
                .x_label_formatter(&|x| format!("{x:.0}"))
                // Counts are whole: one label per count up to 5, fewer above.
                .y_labels((top as usize + 1).min(6))
                .y_label_formatter(&|y| format!("{y:.0}"))
                .label_style((FONT, 12))
                .draw()
                .map_err(draw_err)?;
            let colour = PALETTE[i % PALETTE.len()];
            chart
                .draw_series(counts.iter().enumerate().map(|(b, &c)| {
                    let x = b as f64 * 10.0;
                    Rectangle::new([(x + 0.5, 0.0), (x + 9.5, f64::from(c))], colour.filled())
                }))
                .map_err(draw_err)?;
            chart
                .draw_series(
                    counts
                        .iter()
                        .enumerate()
                        .filter(|(_, &c)| c > 0)
                        .map(|(b, &c)| {
                            Text::new(
                                c.to_string(),
                                (b as f64 * 10.0 + 3.0, f64::from(c) + f64::from(top) * 0.08),
                                (FONT, 12),
                            )
                        }),
                )
                .map_err(draw_err)?;
        }
        root.present().map_err(draw_err)?;
    }
    save(path, buf, size)
}

/// Side-by-side bar charts, one panel per figure, one labelled bar per item (its value written
/// above it); each panel's axis starts at 0 and ends a quarter above its largest value.
pub fn bars(
    path: &Path,
    title: &str,
    panels: &[(String, Vec<(String, f64)>)],
) -> anyhow::Result<()> {
    font()?;
    let n = panels.len().max(1) as u32;
    let size = (360 * n, 380u32);
    let mut buf = vec![255u8; (size.0 * size.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let root = root.titled(title, (FONT, 18)).map_err(draw_err)?;
        for (i, ((name, items), area)) in panels
            .iter()
            .zip(&root.split_evenly((1, n as usize)))
            .enumerate()
        {
            bar_panel(area, name, items, PALETTE[i % PALETTE.len()])?;
        }
        root.present().map_err(draw_err)?;
    }
    save(path, buf, size)
}

fn bar_panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    name: &str,
    items: &[(String, f64)],
    colour: RGBColor,
) -> anyhow::Result<()> {
    let top = items.iter().map(|(_, v)| *v).fold(0.0, f64::max).max(1e-9) * 1.25;
    let labels: Vec<String> = items.iter().map(|(l, _)| l.clone()).collect();
    let mut chart = ChartBuilder::on(area)
        .caption(name, (FONT, 14))
        .margin(10)
        .x_label_area_size(70)
        .y_label_area_size(40)
        .build_cartesian_2d(0f64..items.len().max(1) as f64, 0f64..top)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .light_line_style(WHITE)
        .x_labels(items.len().max(1) * 2 + 1)
        .x_label_formatter(&|x| {
            let i = x.floor() as usize;
            // One label per bar, at its middle.
            if (x - i as f64 - 0.5).abs() < 1e-6 {
                labels.get(i).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        })
        .label_style((FONT, 11))
        .draw()
        .map_err(draw_err)?;
    chart
        .draw_series(items.iter().enumerate().map(|(b, (_, v))| {
            let x = b as f64;
            Rectangle::new([(x + 0.15, 0.0), (x + 0.85, *v)], colour.filled())
        }))
        .map_err(draw_err)?;
    chart
        .draw_series(items.iter().enumerate().map(|(b, (_, v))| {
            Text::new(
                format!("{v:.2}"),
                (b as f64 + 0.3, v + top * 0.04),
                (FONT, 12),
            )
        }))
        .map_err(draw_err)?;
    Ok(())
}
