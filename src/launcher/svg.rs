//! Line plots as plain, self-contained SVG: axes with round ticks, series as polylines
//! (optionally with point markers), horizontal limit lines and a legend. Every plot of the
//! report is drawn by [`Plot::to_svg`]; each data series carries `data-name`, `data-run`
//! and `data-points` attributes so that a test (or a reader of the file) can find it.

use std::fmt::Write as _;

/// One data series.
#[derive(Clone, Debug, Default)]
pub struct Series {
    /// Legend text.
    pub name: String,
    /// Stroke colour (CSS).
    pub colour: &'static str,
    /// The points (x, y); non-finite ones are left out.
    pub points: Vec<(f64, f64)>,
    /// Dashed stroke.
    pub dashed: bool,
    /// A circle at every point.
    pub markers: bool,
    /// Run id the series belongs to, written as `data-run`.
    pub run: Option<u64>,
}

/// A horizontal line across the plot (a limit).
#[derive(Clone, Debug)]
pub struct HLine {
    /// Its value on the y axis.
    pub y: f64,
    /// Legend text (lines with the same label share one legend entry).
    pub label: String,
}

/// A plot: title, axis labels, series and limit lines.
#[derive(Clone, Debug, Default)]
pub struct Plot {
    /// Title above the plot.
    pub title: String,
    /// x axis label.
    pub x_label: String,
    /// y axis label.
    pub y_label: String,
    /// The data.
    pub series: Vec<Series>,
    /// Limit lines (drawn red, dashed).
    pub limits: Vec<HLine>,
    /// Same scale on both axes (paths in a plane).
    pub equal_aspect: bool,
    /// Size in pixels.
    pub size: (f64, f64),
    /// Extra attributes of the `<svg>` element (`data-…`), already safe names.
    pub attrs: Vec<(String, String)>,
}

const LIMIT_COLOUR: &str = "#d62728";
const MARGIN: (f64, f64, f64, f64) = (62.0, 14.0, 30.0, 44.0); // left, right, top, bottom

/// Escapes text for XML content and attribute values.
pub fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Round tick positions covering [lo, hi], about `n` of them.
fn ticks(lo: f64, hi: f64, n: f64) -> Vec<f64> {
    let raw = (hi - lo) / n;
    if !(raw > 0.0 && raw.is_finite()) {
        return vec![lo];
    }
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|k| k as f64 * step).collect()
}

/// A range [lo, hi] of the values, widened when empty or flat, with 4 % padding.
fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if lo > hi {
        return (0.0, 1.0);
    }
    let pad = if hi > lo {
        0.04 * (hi - lo)
    } else {
        0.5 * lo.abs().max(1e-3)
    };
    (lo - pad, hi + pad)
}

/// Tick label: few digits, no trailing noise.
fn label(v: f64, step: f64) -> String {
    let digits = (-step.log10().floor()).max(0.0) as usize;
    format!("{v:.digits$}")
}

impl Plot {
    fn ranges(&self) -> ((f64, f64), (f64, f64)) {
        let points = || self.series.iter().flat_map(|s| s.points.iter());
        let x = range(points().map(|p| p.0));
        let y = range(points().map(|p| p.1).chain(self.limits.iter().map(|l| l.y)));
        if !self.equal_aspect {
            return (x, y);
        }
        // Widen the narrower axis so that one metre is as long on both.
        let (w, h) = self.area();
        let scale = ((x.1 - x.0) / w).max((y.1 - y.0) / h);
        let widen = |(a, b): (f64, f64), len: f64| {
            let c = 0.5 * (a + b);
            (c - 0.5 * scale * len, c + 0.5 * scale * len)
        };
        (widen(x, w), widen(y, h))
    }

    fn area(&self) -> (f64, f64) {
        let (l, r, t, b) = MARGIN;
        (self.size.0 - l - r, self.size.1 - t - b)
    }

    /// The plot as an `<svg>` element.
    pub fn to_svg(&self) -> String {
        let (w, h) = self.area();
        let ((x0, x1), (y0, y1)) = self.ranges();
        let (l, _, t, _) = MARGIN;
        let px = move |x: f64| l + (x - x0) / (x1 - x0) * w;
        let py = move |y: f64| t + (y1 - y) / (y1 - y0) * h;
        let mut s = String::new();
        let attrs: String = self
            .attrs
            .iter()
            .map(|(k, v)| format!(" {k}=\"{}\"", escape(v)))
            .collect();
        let _ = write!(
            s,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{}" height="{}" viewBox="0 0 {} {}" font-family="sans-serif" font-size="11"{attrs}>"#,
            self.size.0, self.size.1, self.size.0, self.size.1
        );
        let _ = write!(
            s,
            r#"<text x="{}" y="18" font-size="13" font-weight="bold">{}</text>"#,
            l,
            escape(&self.title)
        );
        self.axes(&mut s, (px, py), ((x0, x1), (y0, y1)));
        let _ = write!(
            s,
            r#"<clipPath id="c{id}"><rect x="{l}" y="{t}" width="{w}" height="{h}"/></clipPath><g clip-path="url(#c{id})">"#,
            id = clip_id(self)
        );
        for line in &self.limits {
            let y = py(line.y);
            let _ = write!(
                s,
                r#"<line class="limit" x1="{l}" x2="{:.1}" y1="{y:.1}" y2="{y:.1}" stroke="{LIMIT_COLOUR}" stroke-dasharray="6 3"/>"#,
                l + w
            );
        }
        for series in &self.series {
            series_svg(&mut s, series, (px, py));
        }
        s.push_str("</g>");
        self.legend(&mut s);
        s.push_str("</svg>");
        s
    }

    fn axes(
        &self,
        s: &mut String,
        (px, py): (impl Fn(f64) -> f64, impl Fn(f64) -> f64),
        ((x0, x1), (y0, y1)): ((f64, f64), (f64, f64)),
    ) {
        let (w, h) = self.area();
        let (l, _, t, _) = MARGIN;
        let _ = write!(
            s,
            r##"<rect x="{l}" y="{t}" width="{w}" height="{h}" fill="#fcfcfc" stroke="#888"/>"##
        );
        let xt = ticks(x0, x1, (w / 80.0).max(2.0));
        let step = xt.get(1).map_or(1.0, |b| b - xt[0]);
        for x in &xt {
            let p = px(*x);
            let _ = write!(
                s,
                r##"<line x1="{p:.1}" x2="{p:.1}" y1="{t}" y2="{:.1}" stroke="#e4e4e4"/><text x="{p:.1}" y="{:.1}" text-anchor="middle">{}</text>"##,
                t + h,
                t + h + 14.0,
                label(*x, step)
            );
        }
        let yt = ticks(y0, y1, (h / 28.0).max(2.0));
        let step = yt.get(1).map_or(1.0, |b| b - yt[0]);
        for y in &yt {
            let p = py(*y);
            let _ = write!(
                s,
                r##"<line x1="{l}" x2="{:.1}" y1="{p:.1}" y2="{p:.1}" stroke="#e4e4e4"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"##,
                l + w,
                l - 4.0,
                p + 4.0,
                label(*y, step)
            );
        }
        let _ = write!(
            s,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text><text transform="translate(14 {:.1}) rotate(-90)" text-anchor="middle">{}</text>"#,
            l + w / 2.0,
            t + h + 32.0,
            escape(&self.x_label),
            t + h / 2.0,
            escape(&self.y_label)
        );
    }

    fn legend(&self, s: &mut String) {
        // One entry per name (both arms' "commanded" path share one).
        let mut entries: Vec<(&str, &str, bool)> = Vec::new();
        for x in &self.series {
            if !entries.iter().any(|e| e.0 == x.name) {
                entries.push((x.name.as_str(), x.colour, x.dashed));
            }
        }
        if let Some(first) = self.limits.first() {
            entries.push((first.label.as_str(), LIMIT_COLOUR, true));
        }
        let (l, r, _, _) = MARGIN;
        let mut x = self.size.0 - r;
        let title_end = l + 12.0 + 7.8 * self.title.chars().count() as f64;
        // Right-aligned in the title row, last entry rightmost, as many as fit.
        for (name, colour, dashed) in entries.iter().rev() {
            x -= 26.0 + 6.2 * name.chars().count() as f64;
            if x < title_end {
                break;
            }
            let dash = if *dashed {
                r#" stroke-dasharray="6 3""#
            } else {
                ""
            };
            let _ = write!(
                s,
                r#"<line x1="{x:.1}" x2="{:.1}" y1="14" y2="14" stroke="{colour}" stroke-width="2"{dash}/><text x="{:.1}" y="18">{}</text>"#,
                x + 16.0,
                x + 20.0,
                escape(name)
            );
        }
    }
}

fn series_svg(
    s: &mut String,
    series: &Series,
    (px, py): (impl Fn(f64) -> f64, impl Fn(f64) -> f64),
) {
    let points: Vec<(f64, f64)> = series
        .points
        .iter()
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .map(|(x, y)| (px(*x), py(*y)))
        .collect();
    let mut coords = String::with_capacity(points.len() * 12);
    for (x, y) in &points {
        let _ = write!(coords, "{x:.1},{y:.1} ");
    }
    let run = series
        .run
        .map_or(String::new(), |r| format!(r#" data-run="{r}""#));
    let dash = if series.dashed {
        r#" stroke-dasharray="5 3""#
    } else {
        ""
    };
    let _ = write!(
        s,
        r#"<polyline class="series" data-name="{}"{run} data-points="{}" fill="none" stroke="{}" stroke-width="1.3"{dash} points="{}"/>"#,
        escape(&series.name),
        points.len(),
        series.colour,
        coords.trim_end()
    );
    if series.markers {
        for (x, y) in &points {
            let _ = write!(
                s,
                r#"<circle cx="{x:.1}" cy="{y:.1}" r="2.5" fill="{}"/>"#,
                series.colour
            );
        }
    }
}

/// An id for the plot's clip path, unique enough within one page (from its title and
/// attributes).
fn clip_id(plot: &Plot) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    plot.title.hash(&mut h);
    plot.attrs.hash(&mut h);
    h.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        let t = ticks(0.0, 1.0, 5.0);
        assert_eq!(t.len(), 6);
        assert!((t[3] - 0.6).abs() < 1e-12);
        let t = ticks(-3.3, 7.9, 6.0);
        assert!(t.first().unwrap() >= &-3.3 && t.last().unwrap() <= &7.9 && t.len() >= 3);
        assert_eq!(range([2.0, 2.0].into_iter()), (1.0, 3.0));
    }

    #[test]
    fn a_plot_names_its_series_and_counts_their_points() {
        let plot = Plot {
            title: "a <b>".into(),
            series: vec![Series {
                name: "run 3".into(),
                colour: "#123456",
                points: vec![(0.0, 1.0), (1.0, f64::NAN), (2.0, 3.0)],
                run: Some(3),
                ..Default::default()
            }],
            limits: vec![HLine {
                y: 4.0,
                label: "limit".into(),
            }],
            size: (400.0, 200.0),
            ..Default::default()
        };
        let svg = plot.to_svg();
        assert!(svg.contains(r#"data-run="3" data-points="2""#), "{svg}");
        assert!(svg.contains("a &lt;b&gt;"));
        assert_eq!(svg.matches("class=\"limit\"").count(), 1);
    }
}
