//! Plain SVG figures for the command line and the reproduction report: line charts of metric
//! series and the top-down path plot of paper Fig. 12. No dependencies; text in, text out.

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
}

/// A line chart (640 × 400) of several series with axes, ticks and a legend.
pub fn line_chart(title: &str, x_label: &str, y_label: &str, series: &[Series]) -> String {
    let (w, h) = (640.0, 400.0);
    let (l, r, t, b) = (70.0, 20.0, 40.0, 50.0);
    let pts = series
        .iter()
        .flat_map(|s| s.points.iter())
        .filter(|p| p.1.is_finite());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if x0 > x1 {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    if (x1 - x0).abs() < 1e-12 {
        x1 = x0 + 1.0;
    }
    if (y1 - y0).abs() < 1e-12 {
        y0 -= 0.5;
        y1 += 0.5;
    }
    let pad = 0.05 * (y1 - y0);
    let (y0, y1) = (y0 - pad, y1 + pad);
    let sx = |x: f64| l + (x - x0) / (x1 - x0) * (w - l - r);
    let sy = |y: f64| h - b - (y - y0) / (y1 - y0) * (h - t - b);
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12"><rect width="100%" height="100%" fill="white"/><text x="{}" y="22" text-anchor="middle" font-size="15">{}</text>"#,
        w / 2.0,
        esc(title)
    );
    let _ = write!(
        s,
        r##"<rect x="{l}" y="{t}" width="{}" height="{}" fill="none" stroke="#444"/>"##,
        w - l - r,
        h - t - b
    );
    for i in 0..=4 {
        let f = i as f64 / 4.0;
        let (xv, yv) = (x0 + f * (x1 - x0), y0 + f * (y1 - y0));
        let _ = write!(
            s,
            r##"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text><line x1="{l}" x2="{:.1}" y1="{:.1}" y2="{:.1}" stroke="#ddd"/>"##,
            sx(xv),
            h - b + 16.0,
            fmt_num(xv),
            l - 6.0,
            sy(yv) + 4.0,
            fmt_num(yv),
            w - r,
            sy(yv),
            sy(yv)
        );
    }
    let _ = write!(
        s,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text><text x="16" y="{:.1}" text-anchor="middle" transform="rotate(-90 16 {:.1})">{}</text>"#,
        l + (w - l - r) / 2.0,
        h - 12.0,
        esc(x_label),
        t + (h - t - b) / 2.0,
        t + (h - t - b) / 2.0,
        esc(y_label)
    );
    for (i, se) in series.iter().enumerate() {
        let c = COLORS[i % COLORS.len()];
        let path: Vec<String> = se
            .points
            .iter()
            .filter(|p| p.1.is_finite())
            .map(|&(x, y)| format!("{:.1},{:.1}", sx(x), sy(y)))
            .collect();
        if path.len() == 1 {
            let _ = write!(
                s,
                r#"<circle cx="{}" r="3" fill="{c}"/>"#,
                path[0].replace(',', "\" cy=\"")
            );
        }
        let _ = write!(
            s,
            r#"<polyline fill="none" stroke="{c}" stroke-width="1.6" points="{}"/>"#,
            path.join(" ")
        );
        let ly = t + 16.0 + 16.0 * i as f64;
        let _ = write!(
            s,
            r#"<line x1="{:.1}" x2="{:.1}" y1="{ly:.1}" y2="{ly:.1}" stroke="{c}" stroke-width="3"/><text x="{:.1}" y="{:.1}">{}</text>"#,
            l + 10.0,
            l + 30.0,
            l + 36.0,
            ly + 4.0,
            esc(&se.label)
        );
    }
    s.push_str("</svg>\n");
    s
}

fn fmt_num(v: f64) -> String {
    let a = v.abs();
    if a >= 1e5 {
        format!("{:.2e}", v)
    } else if a >= 100.0 {
        format!("{v:.0}")
    } else if a >= 1.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

/// One episode's path for [`path_plot`]: `[ugv x, y, z, uav x, y, z, docked]` per step and the
/// targets `[x, y, z, high]`.
#[derive(Debug, Clone)]
pub struct PathTrial {
    /// Trajectory points.
    pub points: Vec<[f32; 7]>,
    /// Targets.
    pub targets: Vec<[f32; 4]>,
    /// Whether the episode reached all targets.
    pub success: bool,
}

/// Top-down view (x, y in [−25, 25] m) of several trials: UGV paths blue, UAV paths red
/// (darker while docked, lighter and dashed while airborne), targets as green (high) or
/// olive (low) circles; the cross walls are drawn for orientation.
pub fn path_plot(title: &str, trials: &[PathTrial]) -> String {
    let size = 600.0;
    let m = 30.0;
    let sc = (size - 2.0 * m) / 50.0;
    let px = |x: f32| m + (x as f64 + 25.0) * sc;
    let py = |y: f32| size - m - (y as f64 + 25.0) * sc;
    let mut s = String::new();
    let _ = write!(
        s,
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{size}" height="{}" font-family="sans-serif" font-size="12"><rect width="100%" height="100%" fill="white"/><text x="{}" y="18" text-anchor="middle" font-size="14">{}</text><rect x="{m}" y="{m}" width="{}" height="{}" fill="none" stroke="#444" stroke-width="2"/><line x1="{}" x2="{}" y1="{m}" y2="{}" stroke="#999" stroke-width="3"/><line x1="{m}" x2="{}" y1="{}" y2="{}" stroke="#999" stroke-width="3"/>"##,
        size + 20.0,
        size / 2.0,
        esc(title),
        size - 2.0 * m,
        size - 2.0 * m,
        px(0.0),
        px(0.0),
        size - m,
        size - m,
        py(0.0),
        py(0.0)
    );
    for tr in trials {
        let ugv: Vec<String> = tr
            .points
            .iter()
            .map(|p| format!("{:.1},{:.1}", px(p[0]), py(p[1])))
            .collect();
        let _ = write!(
            s,
            r##"<polyline fill="none" stroke="#1f77b4" stroke-width="2" opacity="0.8" points="{}"/>"##,
            ugv.join(" ")
        );
        // UAV: split into docked / airborne runs.
        let mut run: Vec<String> = Vec::new();
        let mut docked = tr.points.first().map(|p| p[6] > 0.5).unwrap_or(true);
        let flush = |s: &mut String, run: &mut Vec<String>, docked: bool| {
            if run.len() > 1 {
                let style = if docked {
                    r##"stroke="#d62728" stroke-width="1""##
                } else {
                    r##"stroke="#ff7f7f" stroke-width="1.6" stroke-dasharray="4 2""##
                };
                let _ = write!(
                    s,
                    r#"<polyline fill="none" {style} points="{}"/>"#,
                    run.join(" ")
                );
            }
            let last = run.last().cloned();
            run.clear();
            if let Some(l) = last {
                run.push(l);
            }
        };
        for p in &tr.points {
            let d = p[6] > 0.5;
            if d != docked {
                flush(&mut s, &mut run, docked);
                docked = d;
            }
            run.push(format!("{:.1},{:.1}", px(p[3]), py(p[4])));
        }
        flush(&mut s, &mut run, docked);
        for g in &tr.targets {
            let c = if g[3] > 0.5 { "#2ca02c" } else { "#bcbd22" };
            let _ = write!(
                s,
                r#"<circle cx="{:.1}" cy="{:.1}" r="5" fill="none" stroke="{c}" stroke-width="2"/>"#,
                px(g[0]),
                py(g[1])
            );
        }
    }
    let _ = write!(
        s,
        r##"<text x="{m}" y="{}">blue: UGV; red: UAV (solid docked, dashed airborne); green: high target, olive: low target</text></svg>"##,
        size + 12.0
    );
    s.push('\n');
    s
}
