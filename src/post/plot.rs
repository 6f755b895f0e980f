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
        // a fixed y range must not hide points silently: say how many fall outside it
        let outside = self
            .series
            .iter()
            .flat_map(|s| s.points.iter())
            .filter(|p| p.0.is_finite() && p.1.is_finite() && (p.1 < y0 || p.1 > y1))
            .count();
        let caption = if outside > 0 {
            format!("{} ({outside} points outside {y0}..{y1}, at its edge)", self.title)
        } else {
            self.title.clone()
        };
        let mut chart = ChartBuilder::on(&root)
            .caption(&caption, ("sans-serif", 22))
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

/// A picture of one snapshot: the solid fraction 1 - eps averaged over z as a colour map of
/// the x-y plane (gravity down the page), beside the particles of a slab one cell thick in
/// z as dots. Writes `path` (PNG) and the same with .svg.
pub fn snapshot_picture(s: &crate::io::snapshot::Snapshot, path: &Path, title: &str) -> Result<(), String> {
    register_font();
    let [nx, ny, nz] = s.dims;
    let (lx, ly) = (s.cell[0] * nx as f64, s.cell[1] * ny as f64);
    let mut phi = vec![0.0; nx * ny];
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                phi[i + nx * j] += (1.0 - s.void_fraction[i + nx * (j + ny * k)]) / nz as f64;
            }
        }
    }
    let phi_max = phi.iter().fold(0.0f64, |m, &v| m.max(v)).max(1e-6);
    let zc = 0.5 * s.cell[2] * nz as f64;
    let slab: Vec<(f64, f64)> = s
        .position
        .iter()
        .filter(|p| (p.z.rem_euclid(s.cell[2] * nz as f64) - zc).abs() < 0.5 * s.cell[2])
        .map(|p| (p.x.rem_euclid(lx), p.y.rem_euclid(ly)))
        .collect();
    let height = 900u32;
    let panel = ((height as f64 - 80.0) * lx / ly).max(60.0) as u32 + 90;
    // the two panels and, between them, the colour bar of the solid fraction
    let width = 2 * panel + 40 + COLOUR_BAR;
    fn draw<DB: DrawingBackend>(root: DrawingArea<DB, plotters::coord::Shift>, p: &Picture) -> Result<(), String>
    where
        DB::ErrorType: 'static,
    {
        let Picture { s, title, phi, phi_max, slab, panel, nx, ny, lx, ly } = p;
        let (nx, ny, lx, ly, phi_max, panel) = (*nx, *ny, *lx, *ly, *phi_max, *panel);
        let fail = |e: &dyn std::fmt::Debug| format!("picture: {e:?}");
        root.fill(&WHITE).map_err(|e| fail(&e))?;
        let root = root.titled(title, ("sans-serif", 18)).map_err(|e| fail(&e))?;
        let (left, rest) = root.split_horizontally(panel);
        let (bar, right) = rest.split_horizontally(COLOUR_BAR);
        // both panels: the x-y plane in mm, gravity down the page
        let panel_chart = |area, caption: String, y_desc: &str| {
            let mut c = ChartBuilder::on(area)
                .caption(caption, ("sans-serif", 14))
                .margin(8)
                .x_label_area_size(30)
                .y_label_area_size(55)
                .build_cartesian_2d(0.0..lx * 1e3, 0.0..ly * 1e3)
                .map_err(|e| fail(&e))?;
            c.configure_mesh()
                .x_desc("x (mm)")
                .y_desc(y_desc)
                .disable_mesh()
                .label_style(("sans-serif", 12))
                .draw()
                .map_err(|e| fail(&e))?;
            Ok::<_, String>(c)
        };
        let mut c = panel_chart(&left, format!("solid fraction, z-averaged (max {phi_max:.3})"), "y (mm)")?;
        let (hx, hy) = (s.cell[0] * 1e3, s.cell[1] * 1e3);
        c.draw_series((0..nx * ny).map(|q| {
            let (i, j) = (q % nx, q / nx);
            Rectangle::new(
                [(i as f64 * hx, j as f64 * hy), ((i + 1) as f64 * hx, (j + 1) as f64 * hy)],
                colour(phi[q], phi_max).filled(),
            )
        }))
        .map_err(|e| fail(&e))?;
        // colour bar: the map from 0 to the largest solid fraction, labelled in phi
        let mut b = ChartBuilder::on(&bar)
            .caption("phi", ("sans-serif", 14))
            .margin_top(8)
            .margin_bottom(38)
            .margin_left(2)
            .margin_right(16)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..1.0, 0.0..phi_max)
            .map_err(|e| fail(&e))?;
        b.configure_mesh()
            .disable_x_axis()
            .disable_mesh()
            .y_labels(6)
            .y_label_formatter(&|v| format!("{v:.3}"))
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(|e| fail(&e))?;
        const LEVELS: usize = 100;
        b.draw_series((0..LEVELS).map(|k| {
            let (lo, hi) = (k as f64 / LEVELS as f64 * phi_max, (k + 1) as f64 / LEVELS as f64 * phi_max);
            Rectangle::new([(0.0, lo), (1.0, hi)], colour(0.5 * (lo + hi), phi_max).filled())
        }))
        .map_err(|e| fail(&e))?;
        let mut c = panel_chart(&right, format!("particles in a slab of one cell ({})", slab.len()), "")?;
        c.draw_series(slab.iter().map(|&(x, y)| Circle::new((x * 1e3, y * 1e3), 1, RGBColor(20, 20, 20).filled())))
            .map_err(|e| fail(&e))?;
        root.present().map_err(|e| fail(&e))?;
        Ok(())
    }
    let p = Picture { s, title, phi: &phi, phi_max, slab: &slab, panel, nx, ny, lx, ly };
    let tmp = path.with_extension("tmp.png");
    draw(BitMapBackend::new(&tmp, (width, height)).into_drawing_area(), &p)?;
    std::fs::rename(&tmp, path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut text = String::new();
    draw(SVGBackend::with_string(&mut text, (width, height)).into_drawing_area(), &p)?;
    crate::io::atomic::write(&path.with_extension("svg"), text.as_bytes()).map_err(|e| format!("{e}"))?;
    Ok(())
}

/// Width of the colour bar between the two panels (pixels).
const COLOUR_BAR: u32 = 96;

struct Picture<'a> {
    s: &'a crate::io::snapshot::Snapshot,
    title: &'a str,
    phi: &'a [f64],
    phi_max: f64,
    slab: &'a [(f64, f64)],
    panel: u32,
    nx: usize,
    ny: usize,
    lx: f64,
    ly: f64,
}

/// white -> blue -> dark red, by v / max
fn colour(v: f64, max: f64) -> RGBColor {
    let t = (v / max).clamp(0.0, 1.0);
    let (r, g, b) = if t < 0.5 {
        let u = t / 0.5;
        (255.0 * (1.0 - u) + 30.0 * u, 255.0 * (1.0 - u) + 90.0 * u, 255.0 * (1.0 - u) + 200.0 * u)
    } else {
        let u = (t - 0.5) / 0.5;
        (30.0 + 150.0 * u, 90.0 * (1.0 - u), 200.0 * (1.0 - u) + 30.0 * u)
    };
    RGBColor(r as u8, g as u8, b as u8)
}
