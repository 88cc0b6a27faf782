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
