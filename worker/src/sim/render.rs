//! Top-down SVG pictures of a layout and of episode paths (the paper's Fig. 12 style): the
//! UGV path in orange, the UAV's airborne path coloured by altitude, targets in green.

use super::episode::Trajectory;
use super::warehouse::{self, ObstacleKind, Warehouse};
use std::fmt::Write;

/// Pixels per metre.
const SCALE: f32 = 16.0;
/// Margin around the floor, px.
const MARGIN: f32 = 30.0;
/// Width of the legend column, px.
const LEGEND: f32 = 170.0;

fn px(x: f32) -> f32 {
    MARGIN + (x + warehouse::HALF_SIZE) * SCALE
}

fn py(y: f32) -> f32 {
    // SVG's y grows downwards; the warehouse's y grows upwards.
    MARGIN + (warehouse::HALF_SIZE - y) * SCALE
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

/// Draws `wh` and the given episode paths as a standalone SVG document.
pub fn render_svg(wh: &Warehouse, episodes: &[Trajectory], title: &str) -> String {
    let side = 2.0 * warehouse::HALF_SIZE * SCALE;
    let (w, h) = (side + 2.0 * MARGIN + LEGEND, side + 2.0 * MARGIN);
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<title>{}</title>"#, escape(title));
    let _ = writeln!(s, r##"<rect width="{w}" height="{h}" fill="#ffffff"/>"##);
    let _ = writeln!(
        s,
        r##"<rect x="{}" y="{}" width="{side}" height="{side}" fill="#f3f1ec"/>"##,
        px(-warehouse::HALF_SIZE),
        py(warehouse::HALF_SIZE)
    );
    for b in wh.boxes() {
        let fill = match b.kind {
            ObstacleKind::Wall => "#555555",
            ObstacleKind::Rack => "#b58b5a",
            ObstacleKind::Pillar => "#333333",
            ObstacleKind::Pallet => "#d9b77e",
        };
        let _ = writeln!(
            s,
            r#"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="{fill}"/>"#,
            px(b.min[0]),
            py(b.max[1]),
            (b.max[0] - b.min[0]) * SCALE,
            (b.max[1] - b.min[1]) * SCALE
        );
    }
    for ep in episodes {
        draw_episode(&mut s, ep);
    }
    legend(&mut s, side + 2.0 * MARGIN, title);
    s.push_str("</svg>\n");
    s
}

fn draw_episode(s: &mut String, ep: &Trajectory) {
    // UGV path: one polyline.
    let mut pts = String::new();
    let mut last: Option<[f32; 3]> = None;
    for p in &ep.points {
        if last.is_none_or(|l| (l[0] - p.ugv[0]).hypot(l[1] - p.ugv[1]) >= 0.1) {
            let _ = write!(pts, "{:.1},{:.1} ", px(p.ugv[0]), py(p.ugv[1]));
            last = Some(p.ugv);
        }
    }
    let _ = writeln!(
        s,
        r##"<polyline points="{pts}" fill="none" stroke="#f08c00" stroke-width="3" stroke-linejoin="round"/>"##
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
                px(t[0]),
                py(t[1]),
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
            r#"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{}" stroke-width="4" stroke-linecap="round"/>"#,
            px(a.uav[0]),
            py(a.uav[1]),
            px(b.uav[0]),
            py(b.uav[1]),
            altitude_color(0.5 * (a.uav[2] + b.uav[2]))
        );
    }
    if let Some(p) = ep.points.first() {
        let _ = writeln!(
            s,
            r##"<rect x="{:.1}" y="{:.1}" width="10" height="10" fill="#f08c00" stroke="#000"/>"##,
            px(p.ugv[0]) - 5.0,
            py(p.ugv[1]) - 5.0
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
            px(t.pos[0]),
            py(t.pos[1]),
            if t.high { "high" } else { "low" },
            t.pos[2],
            if t.reached { ", reached" } else { "" }
        );
    }
}

fn legend(s: &mut String, x0: f32, title: &str) {
    let mut y = MARGIN + 10.0;
    let _ = writeln!(
        s,
        r#"<text x="{x0}" y="{y}" font-weight="bold">{}</text>"#,
        escape(title)
    );
    y += 26.0;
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
