//! Server-side SVG line charts of metric series (no JavaScript needed).

use std::fmt::Write;

use super::html::esc;

/// A line chart of `points` (step, value), `w` × `h` pixels, titled `title`.
pub fn line_chart(title: &str, points: &[(u64, f64)], w: u32, h: u32) -> String {
    let (w, h) = (w as f64, h as f64);
    let (left, right, top, bottom) = (56.0, 12.0, 24.0, 28.0);
    let mut s = String::new();
    let _ = write!(
        s,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" viewBox=\"0 0 {w} {h}\" width=\"{w}\" height=\"{h}\" role=\"img\" aria-label=\"{t}\">\
         <rect width=\"100%\" height=\"100%\" fill=\"#fff\" stroke=\"#ccc\"/>\
         <text x=\"{left}\" y=\"16\" font-size=\"13\" font-family=\"sans-serif\">{t}</text>",
        t = esc(title)
    );
    let finite: Vec<(f64, f64)> = points
        .iter()
        .filter(|p| p.1.is_finite())
        .map(|&(x, y)| (x as f64, y))
        .collect();
    if finite.is_empty() {
        let _ = write!(
            s,
            "<text x=\"{}\" y=\"{}\" font-size=\"12\" fill=\"#888\" font-family=\"sans-serif\">no data yet</text></svg>",
            w / 2.0 - 30.0,
            h / 2.0
        );
        return s;
    }
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in &finite {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if x1 - x0 < 1e-9 {
        x1 = x0 + 1.0;
    }
    if y1 - y0 < 1e-12 {
        y0 -= 0.5;
        y1 += 0.5;
    }
    let px = |x: f64| left + (x - x0) / (x1 - x0) * (w - left - right);
    let py = |y: f64| top + (1.0 - (y - y0) / (y1 - y0)) * (h - top - bottom);
    let _ = write!(
        s,
        "<line x1=\"{left}\" y1=\"{b}\" x2=\"{r}\" y2=\"{b}\" stroke=\"#999\"/>\
         <line x1=\"{left}\" y1=\"{top}\" x2=\"{left}\" y2=\"{b}\" stroke=\"#999\"/>\
         <text x=\"4\" y=\"{ty}\" font-size=\"10\" font-family=\"sans-serif\">{y1:.3}</text>\
         <text x=\"4\" y=\"{b}\" font-size=\"10\" font-family=\"sans-serif\">{y0:.3}</text>\
         <text x=\"{left}\" y=\"{lx}\" font-size=\"10\" font-family=\"sans-serif\">{x0}</text>\
         <text x=\"{rx}\" y=\"{lx}\" font-size=\"10\" font-family=\"sans-serif\" text-anchor=\"end\">{x1} steps</text>",
        b = h - bottom,
        r = w - right,
        ty = top + 8.0,
        lx = h - 10.0,
        rx = w - right,
    );
    s.push_str("<polyline fill=\"none\" stroke=\"#1f77b4\" stroke-width=\"1.5\" points=\"");
    for &(x, y) in &finite {
        let _ = write!(s, "{:.1},{:.1} ", px(x), py(y));
    }
    s.push_str("\"/></svg>");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chart_escapes_its_title_and_plots_every_finite_point() {
        let svg = line_chart("<b>&", &[(0, 1.0), (10, f64::NAN), (20, 3.0)], 300, 150);
        assert!(svg.contains("&lt;b&gt;&amp;"));
        assert!(!svg.contains("<b>"));
        let pts = svg
            .split("points=\"")
            .nth(1)
            .unwrap()
            .split('"')
            .next()
            .unwrap();
        assert_eq!(pts.split_whitespace().count(), 2);
    }
}
