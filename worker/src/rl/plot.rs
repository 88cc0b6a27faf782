//! Plain SVG line charts of metric series for the command line, the reproduction report and
//! the dashboard (paths are drawn by `sim::render`). No dependencies; text in, text out.

use std::fmt::Write;

/// One named line of `(x, y)` points.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Points, x ascending.
    pub points: Vec<(f64, f64)>,
}

const COLORS: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
];

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Most points of one series that get a hover target (a `<title>` tooltip); longer series
/// keep every k-th one so a page stays light.
const HOVER_POINTS: usize = 400;

/// A line chart's frame: title, axis titles, size and an optional fixed y range. One chart
/// code for the CLI's `plot`, the reproduction report and the dashboard.
#[derive(Debug, Clone)]
pub struct Chart<'a> {
    /// Drawn above the plot.
    pub title: &'a str,
    /// Under the x axis (with its unit).
    pub x_label: &'a str,
    /// Beside the y axis (with its unit).
    pub y_label: &'a str,
    /// Pixels.
    pub width: f64,
    /// Pixels.
    pub height: f64,
    /// The y axis' range instead of the data's (e.g. `[0, 1]` for a rate).
    pub y_range: Option<(f64, f64)>,
}

impl<'a> Chart<'a> {
    /// A 640 × 400 chart scaled to its data.
    pub fn new(title: &'a str, x_label: &'a str, y_label: &'a str) -> Self {
        Self {
            title,
            x_label,
            y_label,
            width: 640.0,
            height: 400.0,
            y_range: None,
        }
    }

    /// The same chart at `width` × `height` pixels.
    pub fn sized(self, width: f64, height: f64) -> Self {
        Self {
            width,
            height,
            ..self
        }
    }

    /// The same chart with its y axis fixed to `[lo, hi]`.
    pub fn y_range(self, lo: f64, hi: f64) -> Self {
        Self {
            y_range: Some((lo, hi)),
            ..self
        }
    }

    /// The SVG of `series`: ticks at round values on both axes with a grid, axis titles, a
    /// legend, and each point's value as a hover tooltip.
    pub fn render(&self, series: &[Series]) -> String {
        let (w, h) = (self.width, self.height);
        let (l, r, t, b) = (64.0, 16.0, 34.0, 44.0);
        let finite = || {
            series
                .iter()
                .flat_map(|s| s.points.iter())
                .filter(|p| p.0.is_finite() && p.1.is_finite())
        };
        // Training curves start at step 0 (a run's first point is at its first iteration).
        let (x0, x1) = match span(finite().map(|p| p.0)) {
            Some((lo, hi)) => (lo.min(0.0), hi),
            None => (0.0, 1.0),
        };
        let x1 = if x1 - x0 < 1e-9 { x0 + 1.0 } else { x1 };
        let x_ticks = nice_ticks(x0, x1, 5);
        let (y0, y1) = match self.y_range {
            Some(range) => range,
            None => y_axis(span(finite().map(|p| p.1))),
        };
        let y_ticks = nice_ticks(y0, y1, 5);
        let (pw, ph) = (w - l - r, h - t - b);
        let sx = |x: f64| l + (x - x0) / (x1 - x0) * pw;
        let sy = |y: f64| t + ph - (y - y0) / (y1 - y0) * ph;
        let mut s = String::new();
        let _ = write!(
            s,
            r##"<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {w} {h}" width="{w}" height="{h}" font-family="sans-serif" font-size="11" role="img" aria-label="{title}"><rect width="100%" height="100%" fill="white"/><text x="{}" y="20" text-anchor="middle" font-size="14">{title}</text>"##,
            w / 2.0,
            title = esc(self.title)
        );
        for &v in &y_ticks {
            let _ = write!(
                s,
                r##"<line x1="{l}" x2="{:.1}" y1="{y:.1}" y2="{y:.1}" stroke="#e4e4e4"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"##,
                l + pw,
                l - 5.0,
                sy(v) + 4.0,
                fmt_num(v),
                y = sy(v)
            );
        }
        for &v in x_ticks.iter().filter(|&&v| v >= x0 && v <= x1) {
            let _ = write!(
                s,
                r##"<line x1="{x:.1}" x2="{x:.1}" y1="{t}" y2="{:.1}" stroke="#e4e4e4"/><text x="{x:.1}" y="{:.1}" text-anchor="middle">{}</text>"##,
                t + ph,
                t + ph + 15.0,
                fmt_num(v),
                x = sx(v)
            );
        }
        let _ = write!(
            s,
            r##"<rect x="{l}" y="{t}" width="{pw}" height="{ph}" fill="none" stroke="#444"/><text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text><text x="13" y="{cy:.1}" text-anchor="middle" transform="rotate(-90 13 {cy:.1})">{}</text>"##,
            l + pw / 2.0,
            h - 8.0,
            esc(self.x_label),
            esc(self.y_label),
            cy = t + ph / 2.0
        );
        if finite().next().is_none() {
            let _ = write!(
                s,
                r##"<text x="{:.1}" y="{:.1}" text-anchor="middle" fill="#888">no data yet</text>"##,
                l + pw / 2.0,
                t + ph / 2.0
            );
        }
        // Points outside a fixed range are drawn at its edge, not off the plot.
        let clamp_y = |y: f64| y.clamp(y0, y1);
        for (i, se) in series.iter().enumerate() {
            let c = COLORS[i % COLORS.len()];
            let pts: Vec<(f64, f64)> = se
                .points
                .iter()
                .copied()
                .filter(|p| p.0.is_finite() && p.1.is_finite())
                .collect();
            let path: Vec<String> = pts
                .iter()
                .map(|&(x, y)| format!("{:.1},{:.1}", sx(x), sy(clamp_y(y))))
                .collect();
            let _ = write!(
                s,
                r#"<polyline class="series" data-label="{}" fill="none" stroke="{c}" stroke-width="1.6" points="{}"/>"#,
                esc(&se.label),
                path.join(" ")
            );
            let every = pts.len().div_ceil(HOVER_POINTS).max(1);
            for &(x, y) in pts.iter().step_by(every) {
                let _ = write!(
                    s,
                    r#"<circle cx="{:.1}" cy="{:.1}" r="{}" fill="{c}" fill-opacity="{}"><title>{}: {} = {}</title></circle>"#,
                    sx(x),
                    sy(clamp_y(y)),
                    if pts.len() == 1 { 3 } else { 4 },
                    if pts.len() == 1 { 1 } else { 0 },
                    esc(&se.label),
                    fmt_num(x),
                    fmt_value(y)
                );
            }
            if !se.label.is_empty() {
                let ly = t + 14.0 + 15.0 * i as f64;
                let _ = write!(
                    s,
                    r#"<line x1="{:.1}" x2="{:.1}" y1="{ly:.1}" y2="{ly:.1}" stroke="{c}" stroke-width="3"/><text x="{:.1}" y="{:.1}">{}</text>"#,
                    l + 8.0,
                    l + 26.0,
                    l + 31.0,
                    ly + 4.0,
                    esc(&se.label)
                );
            }
        }
        s.push_str("</svg>\n");
        s
    }
}

/// A 640 × 400 line chart of several series with axes, ticks and a legend
/// ([`Chart::render`]).
pub fn line_chart(title: &str, x_label: &str, y_label: &str, series: &[Series]) -> String {
    Chart::new(title, x_label, y_label).render(series)
}

/// TensorBoard's smoothing: an exponential moving average of weight `weight` ∈ [0, 1),
/// debiased so the first points are not pulled towards zero. Non-finite values pass through
/// and do not enter the average.
pub fn smooth(points: &[(f64, f64)], weight: f64) -> Vec<(f64, f64)> {
    let (mut last, mut n) = (0.0, 0);
    points
        .iter()
        .map(|&(x, y)| {
            if !y.is_finite() || weight <= 0.0 {
                return (x, y);
            }
            last = last * weight + (1.0 - weight) * y;
            n += 1;
            (x, last / (1.0 - weight.powi(n)))
        })
        .collect()
}

/// Least and greatest of `values`, if any.
fn span(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    values.fold(None, |acc, v| match acc {
        None => Some((v, v)),
        Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
    })
}

/// The y axis of data spanning `span`: widened to round ticks, a constant series given room
/// around its value without crossing zero when it is not negative.
fn y_axis(span: Option<(f64, f64)>) -> (f64, f64) {
    let Some((lo, hi)) = span else {
        return (0.0, 1.0);
    };
    let (lo, hi) = if hi - lo < 1e-12 {
        let room = (lo.abs() * 0.1).max(0.5);
        let bottom = if lo >= 0.0 {
            (lo - room).max(0.0)
        } else {
            lo - room
        };
        (bottom, hi + room)
    } else {
        (lo, hi)
    };
    let ticks = nice_ticks(lo, hi, 5);
    let step = tick_step(lo, hi, 5);
    let first = ticks.first().copied().unwrap_or(lo);
    let last = ticks.last().copied().unwrap_or(hi);
    let bottom = if first > lo + 1e-9 {
        first - step
    } else {
        first
    };
    let top = if last < hi - 1e-9 { last + step } else { last };
    (bottom, top)
}

/// The round step (1, 2 or 5 × 10ᵏ) that puts about `target` ticks over `[lo, hi]`.
fn tick_step(lo: f64, hi: f64, target: usize) -> f64 {
    let raw = ((hi - lo) / target as f64).max(1e-12);
    let mag = 10f64.powf(raw.log10().floor());
    let norm = raw / mag;
    // The nearest round multiple (Heckbert's "nice numbers").
    let mult = if norm < 1.5 {
        1.0
    } else if norm < 3.0 {
        2.0
    } else if norm < 7.0 {
        5.0
    } else {
        10.0
    };
    mult * mag
}

/// Multiples of [`tick_step`] within `[lo, hi]`.
fn nice_ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    let step = tick_step(lo, hi, target);
    let first = (lo / step - 1e-9).ceil() as i64;
    let last = (hi / step + 1e-9).floor() as i64;
    // Rounded to the step's digits, so float dust (0.6000000000000001) and −0 never reach a
    // label or a comparison.
    let scale = 10f64.powi((1 - step.log10().floor() as i32).max(0));
    (first..=last)
        .map(|k| (k as f64 * step * scale).round() / scale + 0.0)
        .collect()
}

/// A tick label: thousands as k, millions as M, small numbers with the digits they need.
fn fmt_num(v: f64) -> String {
    let a = v.abs();
    let trim = |s: String| {
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    };
    if a >= 1e6 {
        format!("{}M", trim(format!("{:.2}", v / 1e6)))
    } else if a >= 1e4 {
        format!("{}k", trim(format!("{:.1}", v / 1e3)))
    } else if a >= 100.0 || a == 0.0 {
        format!("{v:.0}")
    } else if a >= 1.0 {
        trim(format!("{v:.2}"))
    } else if a >= 1e-3 {
        trim(format!("{v:.4}"))
    } else {
        format!("{v:.2e}")
    }
}

/// A hover value: four significant digits.
fn fmt_value(v: f64) -> String {
    let a = v.abs();
    if a != 0.0 && !(1e-3..1e6).contains(&a) {
        format!("{v:.3e}")
    } else {
        let digits = (3 - a.max(1e-300).log10().floor() as i32).clamp(0, 6) as usize;
        format!("{v:.digits$}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_fall_on_round_values() {
        assert_eq!(
            nice_ticks(0.0, 450_000.0, 5),
            [0.0, 100_000.0, 200_000.0, 300_000.0, 400_000.0]
        );
        assert_eq!(nice_ticks(0.0, 1.0, 5), [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]);
        assert_eq!(
            nice_ticks(-63.0, -12.0, 5),
            [-60.0, -50.0, -40.0, -30.0, -20.0]
        );
        assert_eq!(fmt_num(1_500_000.0), "1.5M");
        assert_eq!(fmt_num(450_000.0), "450k");
        assert_eq!(fmt_num(600.0), "600");
        assert_eq!(fmt_num(0.25), "0.25");
    }

    #[test]
    fn an_axis_ends_on_ticks_and_a_constant_series_stays_above_zero() {
        assert_eq!(y_axis(Some((-63.0, -12.0))), (-70.0, -10.0));
        let (lo, hi) = y_axis(Some((600.0, 600.0)));
        assert!(lo > 0.0 && lo < 600.0 && hi > 600.0, "{lo} {hi}");
        let (lo, hi) = y_axis(Some((0.0, 0.0)));
        assert!(lo == 0.0 && hi > 0.0, "a constant rate of 0: {lo} {hi}");
    }

    #[test]
    fn smoothing_is_tensorboards_debiased_average() {
        // weight 0.5: 1, (0.5·0.5 + 0.5·3)/(1 − 0.25) = 2.333…, NaN passes through.
        let s = smooth(&[(0.0, 1.0), (1.0, 3.0), (2.0, f64::NAN)], 0.5);
        assert_eq!(s[0], (0.0, 1.0));
        assert!((s[1].1 - 7.0 / 3.0).abs() < 1e-12);
        assert!(s[2].1.is_nan());
        assert_eq!(smooth(&[(0.0, 2.0), (1.0, 4.0)], 0.0)[1], (1.0, 4.0));
    }

    #[test]
    fn a_chart_draws_every_series_with_its_legend_and_hover_values() {
        let series = [
            Series {
                label: "run <a>".into(),
                points: vec![(0.0, 0.0), (10.0, 0.5), (20.0, f64::NAN), (30.0, 1.0)],
            },
            Series {
                label: "run b".into(),
                points: vec![(0.0, 0.2), (30.0, 0.9)],
            },
        ];
        let svg = Chart::new("Completion", "env steps", "rate")
            .sized(400.0, 250.0)
            .y_range(0.0, 1.0)
            .render(&series);
        assert_eq!(svg.matches("<polyline class=\"series\"").count(), 2);
        assert!(svg.contains("data-label=\"run &lt;a&gt;\""));
        assert!(svg.contains("<title>run b: 30 = 0.9000</title>"), "{svg}");
        // Three finite points of the first series, two of the second.
        assert_eq!(svg.matches("<title>").count(), 5);
        assert!(svg.contains(">env steps</text>") && svg.contains(">rate</text>"));
        assert!(!svg.contains("NaN"));
    }
}
