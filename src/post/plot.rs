//! Line and point plots as PNG and SVG, drawn by foamdem itself (plotters) and readable
//! without a display. The font is embedded (DejaVu Sans, assets/fonts), so a machine without
//! fonts draws the same picture.

use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

static FONT: Once = Once::new();
const FONT_BYTES: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

fn register_font() {
    FONT.call_once(|| {
        // the embedded file is a valid TrueType font; failure would be a build defect
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT_BYTES);
    });
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Style {
    /// filled markers with vertical error bars
    Points,
    /// hollow markers (e.g. bins with too few samples)
    Hollow,
    Line,
    Dashed,
}

#[derive(Clone, Debug)]
pub struct Series {
    pub label: String,
    /// (x, y, error) with error = NaN for none
    pub points: Vec<(f64, f64, f64)>,
    pub style: Style,
    /// index into the palette; series that belong together share it
    pub colour: usize,
}

#[derive(Clone, Debug)]
pub struct Plot {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// None: from the data
    pub y_range: Option<(f64, f64)>,
}

const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(80, 80, 80),
];

impl Plot {
    fn ranges(&self) -> ((f64, f64), (f64, f64)) {
        let pts = self.series.iter().flat_map(|s| s.points.iter()).filter(|p| p.0.is_finite() && p.1.is_finite());
        let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for &(x, y, e) in pts {
            let e = if e.is_finite() { e } else { 0.0 };
            (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y - e), y1.max(y + e));
        }
        if !x0.is_finite() {
            return ((0.0, 1.0), (0.0, 1.0));
        }
        let pad = |a: f64, b: f64| {
            let d = if b > a { 0.05 * (b - a) } else { 0.5 * a.abs().max(1.0) };
            (a - d, b + d)
        };
        (pad(x0, x1), self.y_range.unwrap_or_else(|| pad(y0, y1)))
    }

    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, plotters::coord::Shift>) -> Result<(), String>
    where
        DB::ErrorType: 'static,
    {
        register_font();
        let err = |e: DrawingAreaErrorKind<DB::ErrorType>| format!("plot `{}`: {e:?}", self.title);
        root.fill(&WHITE).map_err(err)?;
        let ((x0, x1), (y0, y1)) = self.ranges();
        let mut chart = ChartBuilder::on(&root)
            .caption(&self.title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(65)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .label_style(("sans-serif", 14))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(err)?;
        for s in &self.series {
            let c = PALETTE[s.colour % PALETTE.len()];
            let pts: Vec<(f64, f64, f64)> =
                s.points.iter().copied().filter(|p| p.0.is_finite() && p.1.is_finite()).collect();
            match s.style {
                Style::Line | Style::Dashed => {
                    let line: Vec<(f64, f64)> = pts.iter().map(|p| (p.0, p.1)).collect();
                    let stroke = c.stroke_width(2);
                    let anno = if s.style == Style::Line {
                        chart.draw_series(LineSeries::new(line, stroke)).map_err(err)?
                    } else {
                        chart.draw_series(DashedLineSeries::new(line, 6, 4, stroke)).map_err(err)?
                    };
                    if !s.label.is_empty() {
                        anno.label(&s.label)
                            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
                    }
                }
                Style::Points | Style::Hollow => {
                    let bars: Vec<_> = pts
                        .iter()
                        .filter(|p| p.2.is_finite() && p.2 > 0.0)
                        .map(|&(x, y, e)| PathElement::new(vec![(x, y - e), (x, y + e)], c.stroke_width(1)))
                        .collect();
                    chart.draw_series(bars).map_err(err)?;
                    let filled = s.style == Style::Points;
                    let anno = chart
                        .draw_series(pts.iter().map(|&(x, y, _)| {
                            Circle::new((x, y), 3, if filled { c.filled() } else { c.stroke_width(1) })
                        }))
                        .map_err(err)?;
                    if !s.label.is_empty() {
                        anno.label(&s.label).legend(move |(x, y)| {
                            Circle::new((x + 9, y), 3, if filled { c.filled() } else { c.stroke_width(1) })
                        });
                    }
                }
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(err)?;
        root.present().map_err(err)?;
        Ok(())
    }

    /// Writes `stem.png` and `stem.svg` (atomically, through temporary names).
    pub fn write(&self, stem: &Path) -> Result<(), String> {
        let (w, h) = (900u32, 620u32);
        let png = stem.with_extension("png");
        let svg = stem.with_extension("svg");
        let tmp_png = stem.with_extension("tmp.png");
        self.draw(BitMapBackend::new(&tmp_png, (w, h)).into_drawing_area())?;
        std::fs::rename(&tmp_png, &png).map_err(|e| format!("{}: {e}", png.display()))?;
        let mut text = String::new();
        self.draw(SVGBackend::with_string(&mut text, (w, h)).into_drawing_area())?;
        crate::io::atomic::write(&svg, text.as_bytes()).map_err(|e| format!("{}: {e}", svg.display()))?;
        Ok(())
    }
}
