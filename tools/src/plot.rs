//! Minimal dependency-free SVG line plots: enough for time series, hysteresis loops, Bode
//! magnitudes and latency percentile distributions. Self-contained files, no fonts needed.

use std::fmt::Write as _;

/// How an axis maps values to pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Scale {
    Linear,
    Log10,
}

/// One named line.
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

impl Series {
    pub fn new(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            points,
        }
    }
}

/// A single-panel line chart.
pub struct Chart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub x_scale: Scale,
    pub y_scale: Scale,
    pub series: Vec<Series>,
    /// Custom tick labels for the x axis (value, label), e.g. percentiles on a 1/(1-p) axis.
    pub x_ticks: Option<Vec<(f64, String)>>,
}

const PALETTE: &[&str] = &[
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf",
    "#7f7f7f",
];
const WIDTH: f64 = 760.0;
const HEIGHT: f64 = 440.0;
const LEFT: f64 = 80.0;
const RIGHT: f64 = 170.0;
const TOP: f64 = 40.0;
const BOTTOM: f64 = 55.0;

impl Chart {
    pub fn new(title: &str, x_label: &str, y_label: &str) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            x_scale: Scale::Linear,
            y_scale: Scale::Linear,
            series: Vec::new(),
            x_ticks: None,
        }
    }

    pub fn log_x(mut self) -> Self {
        self.x_scale = Scale::Log10;
        self
    }

    pub fn log_y(mut self) -> Self {
        self.y_scale = Scale::Log10;
        self
    }

    pub fn with(mut self, series: Series) -> Self {
        self.series.push(series);
        self
    }

    /// Renders the chart as a standalone SVG document.
    pub fn to_svg(&self) -> String {
        let tf = |v: f64, s: Scale| match s {
            Scale::Linear => Some(v),
            Scale::Log10 if v > 0.0 => Some(v.log10()),
            Scale::Log10 => None,
        };
        let mut xs = Range::default();
        let mut ys = Range::default();
        for s in &self.series {
            for &(x, y) in &s.points {
                if let (Some(x), Some(y)) = (tf(x, self.x_scale), tf(y, self.y_scale)) {
                    if x.is_finite() && y.is_finite() {
                        xs.add(x);
                        ys.add(y);
                    }
                }
            }
        }
        let (x0, x1) = xs.padded(0.0);
        let (y0, y1) = ys.padded(0.05);
        let pw = WIDTH - LEFT - RIGHT;
        let ph = HEIGHT - TOP - BOTTOM;
        let px = |x: f64| LEFT + (x - x0) / (x1 - x0) * pw;
        let py = |y: f64| TOP + ph - (y - y0) / (y1 - y0) * ph;

        let mut svg = String::new();
        let _ = write!(
            svg,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{HEIGHT}" viewBox="0 0 {WIDTH} {HEIGHT}" font-family="sans-serif" font-size="12">"#
        );
        let _ = write!(svg, r#"<rect width="100%" height="100%" fill="white"/>"#);
        let _ = write!(
            svg,
            r#"<text x="{}" y="22" font-size="15" text-anchor="middle">{}</text>"#,
            LEFT + pw / 2.0,
            escape(&self.title)
        );
        // Grid and ticks.
        let x_ticks: Vec<(f64, String)> = match &self.x_ticks {
            Some(t) => t
                .iter()
                .filter_map(|(v, l)| tf(*v, self.x_scale).map(|v| (v, l.clone())))
                .collect(),
            None => ticks(x0, x1, self.x_scale),
        };
        for (v, label) in x_ticks.iter().filter(|(v, _)| *v >= x0 && *v <= x1) {
            let x = px(*v);
            let _ = write!(
                svg,
                r##"<line x1="{x:.1}" y1="{TOP}" x2="{x:.1}" y2="{:.1}" stroke="#ddd"/><text x="{x:.1}" y="{:.1}" text-anchor="middle">{}</text>"##,
                TOP + ph,
                TOP + ph + 16.0,
                escape(label)
            );
        }
        for (v, label) in ticks(y0, y1, self.y_scale) {
            let y = py(v);
            let _ = write!(
                svg,
                r##"<line x1="{LEFT}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#ddd"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"##,
                LEFT + pw,
                LEFT - 6.0,
                y + 4.0,
                escape(&label)
            );
        }
        let _ = write!(
            svg,
            r##"<rect x="{LEFT}" y="{TOP}" width="{pw}" height="{ph}" fill="none" stroke="#333"/>"##
        );
        let _ = write!(
            svg,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
            LEFT + pw / 2.0,
            HEIGHT - 12.0,
            escape(&self.x_label)
        );
        let _ = write!(
            svg,
            r#"<text transform="translate(18,{:.1}) rotate(-90)" text-anchor="middle">{}</text>"#,
            TOP + ph / 2.0,
            escape(&self.y_label)
        );
        // Lines and legend.
        for (i, s) in self.series.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            let mut path = String::new();
            let mut pen_down = false;
            for &(x, y) in &s.points {
                match (tf(x, self.x_scale), tf(y, self.y_scale)) {
                    (Some(x), Some(y)) if x.is_finite() && y.is_finite() => {
                        let _ = write!(
                            path,
                            "{}{:.2},{:.2} ",
                            if pen_down { "L" } else { "M" },
                            px(x),
                            py(y)
                        );
                        pen_down = true;
                    }
                    _ => pen_down = false,
                }
            }
            let _ = write!(
                svg,
                r#"<path d="{path}" fill="none" stroke="{color}" stroke-width="1.4"/>"#
            );
            let ly = TOP + 14.0 + 18.0 * i as f64;
            let lx = LEFT + pw + 12.0;
            let _ = write!(
                svg,
                r#"<line x1="{lx}" y1="{ly}" x2="{}" y2="{ly}" stroke="{color}" stroke-width="2.5"/><text x="{}" y="{}">{}</text>"#,
                lx + 22.0,
                lx + 28.0,
                ly + 4.0,
                escape(&s.name)
            );
        }
        svg.push_str("</svg>\n");
        svg
    }
}

#[derive(Default)]
struct Range {
    lo: f64,
    hi: f64,
    any: bool,
}

impl Range {
    fn add(&mut self, v: f64) {
        if !self.any {
            (self.lo, self.hi, self.any) = (v, v, true);
        } else {
            self.lo = self.lo.min(v);
            self.hi = self.hi.max(v);
        }
    }

    fn padded(&self, fraction: f64) -> (f64, f64) {
        if !self.any {
            return (0.0, 1.0);
        }
        let span = self.hi - self.lo;
        if span <= f64::EPSILON * self.hi.abs().max(1.0) {
            return (self.lo - 0.5, self.hi + 0.5);
        }
        (self.lo - fraction * span, self.hi + fraction * span)
    }
}

/// "Nice" ticks over `[lo, hi]` (in transformed units for log axes: decades).
fn ticks(lo: f64, hi: f64, scale: Scale) -> Vec<(f64, String)> {
    match scale {
        Scale::Log10 => {
            let mut out = Vec::new();
            let mut d = lo.floor();
            while d <= hi.ceil() {
                if d >= lo && d <= hi {
                    out.push((d, format_number(10f64.powf(d))));
                }
                d += 1.0;
            }
            out
        }
        Scale::Linear => {
            let raw = (hi - lo) / 6.0;
            let mag = 10f64.powf(raw.log10().floor());
            let step = [1.0, 2.0, 5.0, 10.0]
                .iter()
                .map(|m| m * mag)
                .find(|s| *s >= raw)
                .unwrap_or(10.0 * mag);
            let mut v = (lo / step).ceil() * step;
            let mut out = Vec::new();
            while v <= hi + step * 1e-9 {
                out.push((
                    v,
                    format_number(if v.abs() < step * 1e-9 { 0.0 } else { v }),
                ));
                v += step;
            }
            out
        }
    }
}

fn format_number(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if !(1e-3..1e5).contains(&a) {
        format!("{v:.0e}")
    } else {
        let s = format!("{v:.4}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn svg_has_one_path_per_series_and_skips_non_positive_on_log_axes() {
        let svg = Chart::new("t", "x", "y")
            .log_x()
            .with(Series::new("a", vec![(0.0, 1.0), (1.0, 2.0), (10.0, 3.0)]))
            .with(Series::new("b<c", vec![(1.0, 1.0), (100.0, 1.0)]))
            .to_svg();
        assert_eq!(svg.matches("<path").count(), 2);
        assert!(svg.contains("b&lt;c"));
        assert!(!svg.contains("NaN"));
    }

    #[test]
    fn linear_ticks_are_round_numbers() {
        let t = ticks(0.0, 10.0, Scale::Linear);
        assert_eq!(t.first().unwrap().1, "0");
        assert!(t.iter().any(|(_, l)| l == "10"));
    }
}
