//! The scripted demonstrator completes the four Fig. 4 scenarios.

use coalition_worker::demo::{RecordConfig, record};
use coalition_worker::sim::Scenario;

#[test]
fn demonstrator_completes_scenarios_a_to_d() {
    let ds = record(&RecordConfig {
        episodes_per_scenario: 10,
        seed: 2024,
        ..RecordConfig::default()
    })
    .expect("recorded");
    assert_eq!(ds.summary().len(), 4);
    for (s, sc) in ds.summary().iter().zip(Scenario::ALL) {
        assert_eq!(s.scenario, sc.name());
        assert_eq!(s.successes, 10, "{s:?}");
        let rate = s.successes as f64 / s.attempts as f64;
        assert!(rate >= 0.95, "scenario {}: {rate}", s.scenario);
    }
    assert_eq!(ds.episodes().len(), 40);
    assert!(ds.episodes().iter().all(|e| e.success));
    // A high target needs the UAV; a low one does not.
    for e in ds.episodes() {
        match e.scenario.as_deref() {
            Some("a") => assert_eq!(e.uav_airborne_steps, 0, "{e:?}"),
            _ => assert!(e.uav_airborne_steps > 0, "{e:?}"),
        }
        assert_eq!(e.bad_targets, 0);
    }
    // Actions are valid.
    assert!(ds.actions().iter().all(|a| (-1.0..=1.0).contains(a)));
}

#[test]
fn demonstrator_also_completes_the_complex_layout() {
    let ds = record(&RecordConfig {
        episodes_per_scenario: 3,
        seed: 7,
        sim: coalition_worker::sim::SimConfig {
            layout: coalition_worker::sim::Layout::Complex,
            ..Default::default()
        },
        ..RecordConfig::default()
    })
    .expect("recorded");
    for s in ds.summary() {
        assert_eq!((s.successes, s.attempts), (3, 3), "{s:?}");
    }
    assert!(ds.episodes().iter().all(|e| e.collisions == 0));
}
