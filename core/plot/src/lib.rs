//! Line charts for the model studies (`plant-sim sweep --plot`) and recordings
//! (`rigctl plot`), written as PNG or SVG by the file's extension.
//!
//! Text is drawn with an embedded DejaVu Sans through plotters' pure-Rust `ab_glyph`
//! backend: no fontconfig or freetype on the machine is needed.

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("{path}: unsupported image type (use a .png or .svg file name)")]
    Format { path: String },
    #[error("cannot draw {path}: {reason}")]
    Draw { path: String, reason: String },
    #[error("nothing to plot: {0}")]
    Empty(String),
}

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    Line,
    Dashed,
    Points,
}

/// One named curve.
#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub style: Style,
}

impl Series {
    pub fn line(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            points,
            style: Style::Line,
        }
    }

    pub fn dashed(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            style: Style::Dashed,
            ..Self::line(name, points)
        }
    }

    pub fn points(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            style: Style::Points,
            ..Self::line(name, points)
        }
    }
}

/// One chart of a figure.
#[derive(Debug, Clone, Default)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// x intervals shaded in the background (e.g. the coils-off periods).
    pub shaded: Vec<(f64, f64)>,
    /// Label of the shaded intervals in the legend.
    pub shaded_label: String,
}

impl Panel {
    pub fn new(title: &str, x_label: &str, y_label: &str) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            ..Default::default()
        }
    }

    pub fn with(mut self, s: Series) -> Self {
        self.series.push(s);
        self
    }
}

const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
    RGBColor(140, 86, 75),
    RGBColor(127, 127, 127),
];

static FONT: Once = Once::new();

fn register_font() {
    FONT.call_once(|| {
        let bytes: &'static [u8] = include_bytes!("../assets/DejaVuSans.ttf");
        for style in [FontStyle::Normal, FontStyle::Bold, FontStyle::Italic] {
            // Registration only fails for an unparsable font, which the test suite would catch.
            let _ = plotters::style::register_font("sans-serif", style, bytes);
        }
    });
}

/// Draws `panels` stacked vertically (`columns` per row) into `path` (.png or .svg),
/// `width` × `height` pixels.
pub fn render(
    path: &Path,
    panels: &[Panel],
    columns: usize,
    width: u32,
    height: u32,
) -> Result<(), PlotError> {
    register_font();
    if panels.is_empty() {
        return Err(PlotError::Empty("no panels".into()));
    }
    let name = path.display().to_string();
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase());
    let draw_err = |e: String| PlotError::Draw {
        path: name.clone(),
        reason: e,
    };
    match ext.as_deref() {
        Some("png") => {
            let root = BitMapBackend::new(path, (width, height)).into_drawing_area();
            draw(&root, panels, columns).map_err(draw_err)?;
            root.present().map_err(|e| draw_err(e.to_string()))
        }
        Some("svg") => {
            let root = SVGBackend::new(path, (width, height)).into_drawing_area();
            draw(&root, panels, columns).map_err(draw_err)?;
            root.present().map_err(|e| draw_err(e.to_string()))
        }
        _ => Err(PlotError::Format { path: name }),
    }
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 * (1.0 + lo.abs()) {
        let pad = 0.5 * (1.0 + lo.abs());
        return (lo - pad, hi + pad);
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    panels: &[Panel],
    columns: usize,
) -> Result<(), String> {
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let columns = columns.max(1);
    let rows = panels.len().div_ceil(columns);
    let areas = root.split_evenly((rows, columns));
    for (panel, area) in panels.iter().zip(areas.iter()) {
        let xs = panel
            .series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.0));
        let ys = panel
            .series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.1));
        let (x0, x1) = range(xs);
        let (y0, y1) = range(ys);
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(64)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc(&panel.x_label)
            .y_desc(&panel.y_label)
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(|e| e.to_string())?;
        if !panel.shaded.is_empty() {
            let fill = RGBColor(255, 200, 120).mix(0.35);
            let shade = chart
                .draw_series(panel.shaded.iter().map(|&(a, b)| {
                    Rectangle::new([(a.max(x0), y0), (b.min(x1), y1)], fill.filled())
                }))
                .map_err(|e| e.to_string())?;
            if !panel.shaded_label.is_empty() {
                shade.label(&panel.shaded_label).legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 16, y + 5)], fill.filled())
                });
            }
        }
        for (i, s) in panel.series.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            let pts = s
                .points
                .iter()
                .copied()
                .filter(|p| p.0.is_finite() && p.1.is_finite());
            let anno = match s.style {
                Style::Line => chart
                    .draw_series(LineSeries::new(pts, color.stroke_width(2)))
                    .map_err(|e| e.to_string())?,
                Style::Dashed => chart
                    .draw_series(DashedLineSeries::new(pts, 6, 4, color.stroke_width(2)))
                    .map_err(|e| e.to_string())?,
                Style::Points => chart
                    .draw_series(pts.map(|p| Circle::new(p, 3, color.filled())))
                    .map_err(|e| e.to_string())?,
            };
            anno.label(&s.name).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2))
            });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .draw()
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn panel() -> Panel {
        let mut p = Panel::new("test", "x", "y")
            .with(Series::line(
                "sin",
                (0..100)
                    .map(|i| (i as f64 * 0.1, (i as f64 * 0.1).sin()))
                    .collect(),
            ))
            .with(Series::dashed(
                "cos",
                (0..100)
                    .map(|i| (i as f64 * 0.1, (i as f64 * 0.1).cos()))
                    .collect(),
            ))
            .with(Series::points("pts", vec![(1.0, 0.5), (2.0, -0.5)]));
        p.shaded = vec![(2.0, 3.0)];
        p.shaded_label = "coils off".into();
        p
    }

    #[test]
    fn writes_valid_png_and_svg() {
        let dir = std::env::temp_dir().join(format!("rig-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let png = dir.join("a.png");
        let svg = dir.join("a.svg");
        render(&png, &[panel(), panel()], 1, 640, 640).unwrap();
        render(&svg, &[panel()], 1, 640, 400).unwrap();
        let bytes = std::fs::read(&png).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        let text = std::fs::read_to_string(&svg).unwrap();
        assert!(
            text.starts_with("<svg") && text.contains("cos"),
            "{}",
            &text[..100]
        );
        assert!(matches!(
            render(&dir.join("a.jpg"), &[panel()], 1, 10, 10),
            Err(PlotError::Format { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
