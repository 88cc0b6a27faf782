//! The top-down picture: geometry, targets and both agents' paths, altitude by colour.

use coalition_worker::demo::run_episode;
use coalition_worker::sim::render::{altitude_color, render_svg};
use coalition_worker::sim::{Layout, Scenario, SimConfig, TargetSelection, Warehouse};

#[test]
fn renders_a_demonstrator_episode_with_uav_altitude() {
    let cfg = SimConfig {
        targets: TargetSelection::Scenario {
            scenario: Scenario::B,
        },
        record_trajectory: true,
        ..SimConfig::default()
    };
    let ep = run_episode(&cfg, 3).expect("episode");
    assert!(ep.info.success);
    let traj = ep.info.trajectory.expect("trajectory recorded");
    assert_eq!(traj.points.len(), ep.info.steps + 1);
    let wh = Warehouse::new(Layout::Simple);
    let svg = render_svg(&wh, std::slice::from_ref(&traj), "test");
    assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
    assert_eq!(svg.matches("<polyline").count(), 1, "one UGV path");
    assert!(svg.contains("high target at z ="));
    // The UAV climbed to the target's height: a segment in that altitude's colour exists.
    let z = traj.targets[0].pos[2];
    assert!(svg.contains(&altitude_color(z)) || svg.contains(&altitude_color(z - 0.1)));
    assert_ne!(altitude_color(0.0), altitude_color(6.0));
    // Complex layout draws more boxes than simple.
    let simple = render_svg(&wh, &[], "s").matches("<rect").count();
    let complex = render_svg(&Warehouse::new(Layout::Complex), &[], "c")
        .matches("<rect")
        .count();
    assert!(complex > simple);
}

#[test]
fn an_episode_is_drawn_zoomed_with_a_scale_bar_and_its_altitude_along_the_path() {
    let cfg = SimConfig {
        targets: TargetSelection::Scenario {
            scenario: Scenario::B,
        },
        record_trajectory: true,
        ..SimConfig::default()
    };
    let traj = run_episode(&cfg, 3).unwrap().info.trajectory.unwrap();
    let wh = Warehouse::new(Layout::Simple);
    let width = |svg: &str| -> f32 {
        let w = svg.split("width=\"").nth(1).unwrap();
        w[..w.find('"').unwrap()].parse().unwrap()
    };
    let empty = render_svg(&wh, &[], "floor");
    let svg = render_svg(&wh, std::slice::from_ref(&traj), "episode");
    // The plan spans the episode, not the 50 m floor: the same picture width shows fewer
    // metres, so a metre is more pixels than on the whole-floor picture.
    let bar = |svg: &str| -> f32 {
        let g = svg.split("class=\"scale-bar\"").nth(1).unwrap();
        let x2 = g.split("x2=\"").nth(1).unwrap();
        let metres = g.split("<text").nth(1).unwrap();
        let metres: f32 = metres[metres.find('>').unwrap() + 1..metres.find(" m<").unwrap()]
            .parse()
            .unwrap();
        x2[..x2.find('"').unwrap()].parse::<f32>().unwrap() / metres
    };
    assert!(
        bar(&svg) > 1.2 * bar(&empty),
        "{} vs {}",
        bar(&svg),
        bar(&empty)
    );
    assert!(width(&svg) <= width(&empty) + 1.0);
    assert!(svg.contains("class=\"rack\"") && svg.contains("class=\"wall\""));
    // Side view: the UAV rides docked, then flies up to the high target's altitude.
    let side = svg.split("class=\"side-view\"").nth(1).expect("side view");
    let (docked, airborne) = (
        side.find("class=\"docked\"").expect("docked stretch"),
        side.find("class=\"airborne\"").expect("flight"),
    );
    assert!(docked < airborne, "rides before it flies");
    assert!(side.contains("high target at z ="));
    assert!(!empty.contains("side-view"), "no episode, no side view");
}
