//! Inline SVG charts drawn with plotters' SVG backend.

use crate::ReportError;
use plotters::prelude::*;

pub const WIDTH_PX: u32 = 1100;
pub const HEIGHT_PX: u32 = 380;

const PALETTE: [RGBColor; 4] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
];

/// One named polyline (or point set).
#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub dots: bool,
}

impl Series {
    pub fn line(name: &str, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            points,
            dots: false,
        }
    }

    pub fn dots(name: &str, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            points,
            dots: true,
        }
    }
}

/// What to draw on one chart.
#[derive(Debug, Clone, Default)]
pub struct Chart {
    pub caption: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// Vertical marker lines at these x (junctions, welds).
    pub markers: Vec<f64>,
    pub marker_name: String,
    /// Closed outlines drawn thin in grey (σ ellipses).
    pub outlines: Vec<Vec<(f64, f64)>>,
    /// Same metres per pixel on both axes (maps).
    pub equal_aspect: bool,
    pub height_px: u32,
}

fn finite_range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    (lo <= hi).then(|| {
        // A flat series still needs an axis whose tick labels differ.
        let flat = hi - lo < 1e-6 * lo.abs().max(hi.abs()).max(1.0);
        let pad = if flat {
            (0.01 * lo.abs()).max(1.0)
        } else {
            (hi - lo) * 0.05
        };
        (lo - pad, hi + pad)
    })
}

/// Widens the shorter span so that both axes have the same scale on a w × h canvas.
fn equalise(x: (f64, f64), y: (f64, f64), w: f64, h: f64) -> ((f64, f64), (f64, f64)) {
    let (sx, sy) = ((x.1 - x.0) / w, (y.1 - y.0) / h);
    let s = sx.max(sy);
    let grow = |r: (f64, f64), span: f64| {
        let c = 0.5 * (r.0 + r.1);
        (c - 0.5 * span, c + 0.5 * span)
    };
    (grow(x, s * w), grow(y, s * h))
}

fn plot_err(e: impl std::fmt::Display) -> ReportError {
    ReportError::Plot(e.to_string())
}

/// Renders `chart` to an SVG string; `None` when it has no finite data.
pub fn render(chart: &Chart) -> Result<Option<String>, ReportError> {
    let all = || {
        chart
            .series
            .iter()
            .flat_map(|s| s.points.iter().copied())
            .chain(chart.outlines.iter().flatten().copied())
    };
    let (Some(mut xr), Some(mut yr)) = (finite_range(all().map(|p| p.0)), finite_range(all().map(|p| p.1)))
    else {
        return Ok(None);
    };
    let h = if chart.height_px > 0 {
        chart.height_px
    } else {
        HEIGHT_PX
    };
    if chart.equal_aspect {
        // Plot area is the canvas less the label areas and margins set below.
        (xr, yr) = equalise(xr, yr, f64::from(WIDTH_PX - 90), f64::from(h - 80));
    }
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH_PX, h)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let mut c = ChartBuilder::on(&root)
            .caption(&chart.caption, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
            .map_err(plot_err)?;
        c.configure_mesh()
            .x_desc(chart.x_label.as_str())
            .y_desc(chart.y_label.as_str())
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(plot_err)?;
        let grey = RGBColor(150, 150, 150);
        let marker = RGBColor(230, 140, 20);
        for (k, m) in chart.markers.iter().filter(|m| m.is_finite()).enumerate() {
            let s = c
                .draw_series(LineSeries::new([(*m, yr.0), (*m, yr.1)], marker.stroke_width(1)))
                .map_err(plot_err)?;
            if k == 0 && !chart.marker_name.is_empty() {
                s.label(chart.marker_name.as_str())
                    .legend(move |(x, y)| PathElement::new([(x, y), (x + 15, y)], marker));
            }
        }
        for o in &chart.outlines {
            let closed = o.iter().copied().chain(o.first().copied());
            c.draw_series(LineSeries::new(closed, grey)).map_err(plot_err)?;
        }
        for (i, s) in chart.series.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            let pts = s
                .points
                .iter()
                .copied()
                .filter(|p| p.0.is_finite() && p.1.is_finite());
            let drawn = if s.dots {
                c.draw_series(pts.map(|p| Circle::new(p, 2, color.filled())))
                    .map_err(plot_err)?
            } else {
                c.draw_series(LineSeries::new(pts, color.stroke_width(2)))
                    .map_err(plot_err)?
            };
            drawn
                .label(s.name.as_str())
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 15, y)], color.stroke_width(2)));
        }
        c.configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(plot_err)?;
        root.present().map_err(plot_err)?;
    }
    Ok(Some(svg))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_aspect_gives_one_scale() {
        let (x, y) = equalise((0.0, 100.0), (0.0, 10.0), 1000.0, 300.0);
        let sx = (x.1 - x.0) / 1000.0;
        let sy = (y.1 - y.0) / 300.0;
        assert!((sx - sy).abs() < 1e-12 && (sx - 0.1).abs() < 1e-12);
    }

    #[test]
    fn empty_or_non_finite_data_draws_nothing() {
        let c = Chart {
            series: vec![Series::line("x", vec![(f64::NAN, 1.0)])],
            ..Default::default()
        };
        assert!(render(&c).unwrap().is_none());
    }
}
