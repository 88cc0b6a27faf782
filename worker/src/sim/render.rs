//! Top-down SVG pictures of a layout and of episode paths (the paper's Fig. 12 style): the
//! UGV path in orange, the UAV's airborne path coloured by altitude, targets in green.

use super::episode::Trajectory;
use super::warehouse::{self, ObstacleKind, Warehouse};
use std::fmt::Write;

/// The plan view's longer side, px.
const PLAN: f32 = 720.0;
/// Largest zoom, px per metre (a short path is not blown up past readability).
const MAX_SCALE: f32 = 40.0;
/// Floor around the paths that the zoomed plan keeps, m.
const PAD: f32 = 3.0;
/// Margin around the plan, px.
const MARGIN: f32 = 30.0;
/// Width of the legend column, px.
const LEGEND: f32 = 170.0;
/// Height of the side view's plot area, px.
const SIDE: f32 = 150.0;

/// The part of the floor a picture shows (zoomed to its paths and targets, the whole floor
/// without any) and its pixel scale.
struct View {
    x0: f32,
    y1: f32,
    scale: f32,
    /// Plan size, px.
    w: f32,
    h: f32,
}

impl View {
    fn of(episodes: &[Trajectory]) -> Self {
        let h = warehouse::HALF_SIZE;
        let xy = episodes.iter().flat_map(|e| {
            e.points
                .iter()
                .flat_map(|p| [[p.ugv[0], p.ugv[1]], [p.uav[0], p.uav[1]]])
                .chain(e.targets.iter().map(|t| [t.pos[0], t.pos[1]]))
        });
        let (mut lo, mut hi) = ([f32::MAX; 2], [f32::MIN; 2]);
        for p in xy.filter(|p| p[0].is_finite() && p[1].is_finite()) {
            for i in 0..2 {
                lo[i] = lo[i].min(p[i]);
                hi[i] = hi[i].max(p[i]);
            }
        }
        let (lo, hi) = if lo[0] > hi[0] {
            ([-h; 2], [h; 2])
        } else {
            (
                [(lo[0] - PAD).max(-h), (lo[1] - PAD).max(-h)],
                [(hi[0] + PAD).min(h), (hi[1] + PAD).min(h)],
            )
        };
        let (span_x, span_y) = ((hi[0] - lo[0]).max(1.0), (hi[1] - lo[1]).max(1.0));
        let scale = (PLAN / span_x.max(span_y)).min(MAX_SCALE);
        Self {
            x0: lo[0],
            y1: hi[1],
            scale,
            w: span_x * scale,
            h: span_y * scale,
        }
    }

    fn px(&self, x: f32) -> f32 {
        MARGIN + (x - self.x0) * self.scale
    }

    fn py(&self, y: f32) -> f32 {
        // SVG's y grows downwards; the warehouse's y grows upwards.
        MARGIN + (self.y1 - y) * self.scale
    }
}

/// A round length (1, 2 or 5 × 10ᵏ) near `v`.
fn round_length(v: f32) -> f32 {
    let mag = 10f32.powf(v.max(1e-3).log10().floor());
    let n = v / mag;
    mag * if n < 1.5 {
        1.0
    } else if n < 3.5 {
        2.0
    } else if n < 7.5 {
        5.0
    } else {
        10.0
    }
}

/// Altitude colour: blue at the floor through purple to red at the ceiling.
pub fn altitude_color(z: f32) -> String {
    let t = (z / warehouse::CEILING).clamp(0.0, 1.0);
    let stops = [
        (0.0, [44, 123, 182]),
        (0.5, [140, 81, 165]),
        (1.0, [215, 25, 28]),
    ];
    let (a, b) = if t <= 0.5 {
        (stops[0], stops[1])
    } else {
        (stops[1], stops[2])
    };
    let u = (t - a.0) / (b.0 - a.0);
    let c: Vec<u8> = (0..3)
        .map(|i| (a.1[i] as f32 + u * (b.1[i] as f32 - a.1[i] as f32)).round() as u8)
        .collect();
    format!("#{:02x}{:02x}{:02x}", c[0], c[1], c[2])
}

/// Draws `wh` and the given episode paths as a standalone SVG document: the plan zoomed to the
/// paths with a scale bar, and under it a side view — the UAV's altitude along the distance
/// it travelled — where riding docked and then climbing to a high target shows (Fig. 12).
pub fn render_svg(wh: &Warehouse, episodes: &[Trajectory], title: &str) -> String {
    let v = View::of(episodes);
    let side_top = MARGIN + v.h + 70.0;
    let w = v.w + 2.0 * MARGIN + LEGEND;
    let h = if episodes.is_empty() {
        (v.h + 2.0 * MARGIN + 30.0).max(560.0)
    } else {
        side_top + SIDE + 45.0
    };
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<title>{}</title>"#, escape(title));
    let _ = writeln!(s, r##"<rect width="{w}" height="{h}" fill="#ffffff"/>"##);
    let _ = writeln!(
        s,
        r##"<clipPath id="plan"><rect x="{MARGIN}" y="{MARGIN}" width="{:.1}" height="{:.1}"/></clipPath><g class="plan" clip-path="url(#plan)"><rect x="{MARGIN}" y="{MARGIN}" width="{:.1}" height="{:.1}" fill="#f3f1ec"/>"##,
        v.w, v.h, v.w, v.h
    );
    for b in wh.boxes() {
        let (fill, class) = match b.kind {
            ObstacleKind::Wall => ("#555555", "wall"),
            ObstacleKind::Rack => ("#b58b5a", "rack"),
            ObstacleKind::Pillar => ("#333333", "pillar"),
            ObstacleKind::Pallet => ("#d9b77e", "pallet"),
        };
        let _ = writeln!(
            s,
            r#"<rect class="{class}" x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="{fill}"/>"#,
            v.px(b.min[0]),
            v.py(b.max[1]),
            (b.max[0] - b.min[0]) * v.scale,
            (b.max[1] - b.min[1]) * v.scale
        );
    }
    for ep in episodes {
        draw_episode(&mut s, &v, ep);
    }
    let _ = writeln!(
        s,
        r##"</g><rect x="{MARGIN}" y="{MARGIN}" width="{:.1}" height="{:.1}" fill="none" stroke="#999"/>"##,
        v.w, v.h
    );
    scale_bar(&mut s, &v);
    if !episodes.is_empty() {
        side_view(&mut s, &v, episodes, side_top);
    }
    let _ = writeln!(
        s,
        r#"<text x="{MARGIN}" y="20" font-weight="bold">{}</text>"#,
        escape(title)
    );
    legend(&mut s, v.w + 2.0 * MARGIN);
    s.push_str("</svg>\n");
    s
}

/// A bar of a round length under the plan's left corner.
fn scale_bar(s: &mut String, v: &View) {
    let len = round_length(v.w / v.scale / 5.0);
    let (x, y) = (MARGIN, MARGIN + v.h + 18.0);
    let x1 = x + len * v.scale;
    let _ = writeln!(
        s,
        r##"<g class="scale-bar"><line x1="{x}" x2="{x1:.1}" y1="{y}" y2="{y}" stroke="#000" stroke-width="2"/><line x1="{x}" x2="{x}" y1="{}" y2="{}" stroke="#000"/><line x1="{x1:.1}" x2="{x1:.1}" y1="{}" y2="{}" stroke="#000"/><text x="{:.1}" y="{}">{len} m</text></g>"##,
        y - 4.0,
        y + 4.0,
        y - 4.0,
        y + 4.0,
        x1 + 6.0,
        y + 4.0
    );
}

/// The UAV's altitude against the horizontal distance it travelled, per episode: docked
/// stretches (riding the UGV) in the UGV's colour, flights in altitude colours, the high
/// targets' altitudes as dashed lines.
fn side_view(s: &mut String, v: &View, episodes: &[Trajectory], top: f32) {
    let dist: Vec<Vec<f32>> = episodes
        .iter()
        .map(|e| {
            let mut d = 0.0;
            let mut out = Vec::with_capacity(e.points.len());
            for (i, p) in e.points.iter().enumerate() {
                if i > 0 {
                    let q = e.points[i - 1].uav;
                    d += (p.uav[0] - q[0]).hypot(p.uav[1] - q[1]);
                }
                out.push(d);
            }
            out
        })
        .collect();
    let far = dist
        .iter()
        .filter_map(|d| d.last().copied())
        .fold(1.0f32, f32::max);
    let (left, width) = (MARGIN, v.w);
    let sx = |d: f32| left + d / far * width;
    let sz = |z: f32| top + SIDE - z / warehouse::CEILING * SIDE;
    let _ = writeln!(
        s,
        r##"<g class="side-view"><text x="{left}" y="{}" font-weight="bold">side view: UAV altitude along its path</text><rect x="{left}" y="{top}" width="{width:.1}" height="{SIDE}" fill="#fafafa" stroke="#999"/>"##,
        top - 8.0
    );
    for z in (0..=warehouse::CEILING as i32).step_by(2) {
        let y = sz(z as f32);
        let _ = writeln!(
            s,
            r##"<line x1="{left}" x2="{:.1}" y1="{y:.1}" y2="{y:.1}" stroke="#e4e4e4"/><text x="{:.1}" y="{:.1}" text-anchor="end">{z} m</text>"##,
            left + width,
            left - 4.0,
            y + 4.0
        );
    }
    let step = round_length(far / 5.0);
    for k in 0..=(far / step + 1e-3) as usize {
        let d = k as f32 * step;
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{d}</text>"#,
            sx(d),
            top + SIDE + 15.0
        );
    }
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">UAV distance travelled, m</text>"#,
        left + width / 2.0,
        top + SIDE + 32.0
    );
    for (e, d) in episodes.iter().zip(&dist) {
        for t in e.targets.iter().filter(|t| t.high) {
            let _ = writeln!(
                s,
                r##"<line x1="{left}" x2="{:.1}" y1="{y:.1}" y2="{y:.1}" stroke="#2ca02c" stroke-dasharray="5 3"><title>high target at z = {:.1} m</title></line>"##,
                left + width,
                t.pos[2],
                y = sz(t.pos[2])
            );
        }
        for (i, w) in e.points.windows(2).enumerate() {
            let (color, class) = if w[0].docked && w[1].docked {
                ("#f08c00".to_string(), "docked")
            } else {
                (
                    altitude_color(0.5 * (w[0].uav[2] + w[1].uav[2])),
                    "airborne",
                )
            };
            let _ = writeln!(
                s,
                r#"<line class="{class}" x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{color}" stroke-width="3" stroke-linecap="round"/>"#,
                sx(d[i]),
                sz(w[0].uav[2]),
                sx(d[i + 1]),
                sz(w[1].uav[2])
            );
        }
    }
    s.push_str("</g>\n");
}

fn draw_episode(s: &mut String, v: &View, ep: &Trajectory) {
    // UGV path: one polyline.
    let mut pts = String::new();
    let mut last: Option<[f32; 3]> = None;
    for p in &ep.points {
        if last.is_none_or(|l| (l[0] - p.ugv[0]).hypot(l[1] - p.ugv[1]) >= 0.1) {
            let _ = write!(pts, "{:.1},{:.1} ", v.px(p.ugv[0]), v.py(p.ugv[1]));
            last = Some(p.ugv);
        }
    }
    let _ = writeln!(
        s,
        r##"<polyline class="ugv-path" points="{pts}" fill="none" stroke="#f08c00" stroke-width="3" stroke-linejoin="round"/>"##
    );
    // UAV path: only where airborne, one segment per step, coloured by altitude; the highest
    // point of each flight gets a dot, since climbs are nearly vertical and short from above.
    let mut top: Option<[f32; 3]> = None;
    for w in ep.points.windows(2) {
        if !w[1].docked && top.is_none_or(|t| w[1].uav[2] > t[2]) {
            top = Some(w[1].uav);
        }
        if w[1].docked
            && let Some(t) = top.take()
        {
            let _ = writeln!(
                s,
                r##"<circle cx="{:.1}" cy="{:.1}" r="5" fill="{}" stroke="#000" stroke-width="1"><title>UAV flight, top at z = {:.1} m</title></circle>"##,
                v.px(t[0]),
                v.py(t[1]),
                altitude_color(t[2]),
                t[2]
            );
        }
    }
    for w in ep.points.windows(2) {
        let (a, b) = (w[0], w[1]);
        if a.docked && b.docked {
            continue;
        }
        let _ = writeln!(
            s,
            r#"<line class="uav-path" x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{}" stroke-width="4" stroke-linecap="round"/>"#,
            v.px(a.uav[0]),
            v.py(a.uav[1]),
            v.px(b.uav[0]),
            v.py(b.uav[1]),
            altitude_color(0.5 * (a.uav[2] + b.uav[2]))
        );
    }
    if let Some(p) = ep.points.first() {
        let _ = writeln!(
            s,
            r##"<rect x="{:.1}" y="{:.1}" width="10" height="10" fill="#f08c00" stroke="#000"/>"##,
            v.px(p.ugv[0]) - 5.0,
            v.py(p.ugv[1]) - 5.0
        );
    }
    for t in &ep.targets {
        let (fill, r) = if t.high {
            ("#2ca02c", 6.0)
        } else {
            ("#ffffff", 6.0)
        };
        let _ = writeln!(
            s,
            r##"<circle cx="{:.1}" cy="{:.1}" r="{r}" fill="{fill}" stroke="#2ca02c" stroke-width="2.5"><title>{} target at z = {:.1} m{}</title></circle>"##,
            v.px(t.pos[0]),
            v.py(t.pos[1]),
            if t.high { "high" } else { "low" },
            t.pos[2],
            if t.reached { ", reached" } else { "" }
        );
    }
}

fn legend(s: &mut String, x0: f32) {
    let mut y = MARGIN + 10.0;
    let _ = writeln!(
        s,
        r##"<line x1="{x0}" y1="{y}" x2="{}" y2="{y}" stroke="#f08c00" stroke-width="3"/><text x="{}" y="{}">UGV path (UAV docked)</text>"##,
        x0 + 24.0,
        x0 + 30.0,
        y + 4.0
    );
    y += 22.0;
    let _ = writeln!(
        s,
        r#"<text x="{x0}" y="{}">UAV airborne, altitude:</text>"#,
        y + 4.0
    );
    y += 14.0;
    for i in 0..=7 {
        let z = i as f32;
        let _ = writeln!(
            s,
            r#"<rect x="{x0}" y="{:.1}" width="18" height="14" fill="{}"/><text x="{}" y="{:.1}">{z} m</text>"#,
            y,
            altitude_color(z),
            x0 + 24.0,
            y + 11.0
        );
        y += 16.0;
    }
    y += 14.0;
    let _ = writeln!(
        s,
        r##"<circle cx="{}" cy="{y}" r="6" fill="#ffffff" stroke="#2ca02c" stroke-width="2.5"/><text x="{}" y="{}">low target (UGV)</text>"##,
        x0 + 8.0,
        x0 + 24.0,
        y + 4.0
    );
    y += 20.0;
    let _ = writeln!(
        s,
        r##"<circle cx="{}" cy="{y}" r="6" fill="#2ca02c" stroke="#2ca02c" stroke-width="2.5"/><text x="{}" y="{}">high target (UAV)</text>"##,
        x0 + 8.0,
        x0 + 24.0,
        y + 4.0
    );
    y += 20.0;
    let _ = writeln!(
        s,
        r##"<rect x="{}" y="{}" width="10" height="10" fill="#f08c00" stroke="#000"/><text x="{}" y="{}">start</text>"##,
        x0 + 3.0,
        y - 5.0,
        x0 + 24.0,
        y + 4.0
    );
    y += 20.0;
    for (fill, name) in [
        ("#555555", "wall"),
        ("#b58b5a", "rack (6 m)"),
        ("#333333", "pillar"),
        ("#d9b77e", "pallet"),
    ] {
        let _ = writeln!(
            s,
            r#"<rect x="{x0}" y="{}" width="18" height="12" fill="{fill}"/><text x="{}" y="{}">{name}</text>"#,
            y - 6.0,
            x0 + 24.0,
            y + 4.0
        );
        y += 18.0;
    }
}

fn escape(t: &str) -> String {
    t.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}
