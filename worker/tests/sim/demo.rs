//! The scripted demonstrator completes the four Fig. 4 scenarios.

use coalition_worker::demo::{RecordConfig, episode_seed, record, run_episode};
use coalition_worker::sim::{Scenario, SimConfig, TargetSelection};
use coalition_worker::threads::Threads;

#[test]
fn demonstrator_completes_scenarios_a_to_d() {
    let ds = record(
        &RecordConfig {
            episodes_per_scenario: 10,
            seed: 2024,
            ..RecordConfig::default()
        },
        &Threads::new(2).unwrap(),
    )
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
    let ds = record(
        &RecordConfig {
            episodes_per_scenario: 3,
            seed: 7,
            sim: SimConfig {
                layout: coalition_worker::sim::Layout::Complex,
                ..Default::default()
            },
            ..RecordConfig::default()
        },
        &Threads::single(),
    )
    .expect("recorded");
    for s in ds.summary() {
        assert_eq!((s.successes, s.attempts), (3, 3), "{s:?}");
    }
    assert!(ds.episodes().iter().all(|e| e.collisions == 0));
}

/// Attempts played side by side are taken in attempt order and stop where one thread stops:
/// on one, two and three threads, the dataset of playing the attempts one by one, attempt
/// counts included. Episodes cut at 400 steps fail now and then (scenarios a and b reach their
/// 6 episodes after 11 and 17 attempts, c and d run out), so the stop point depends on which
/// attempts failed.
#[test]
fn recording_on_several_threads_gives_one_threads_dataset() {
    let rc = RecordConfig {
        episodes_per_scenario: 6,
        seed: 11,
        sim: SimConfig {
            max_steps: 400,
            ..Default::default()
        },
        ..RecordConfig::default()
    };
    // One by one: (attempts, seeds of the kept episodes) per scenario.
    let expected: Vec<(u32, Vec<u64>)> = Scenario::ALL
        .iter()
        .enumerate()
        .map(|(si, &scenario)| {
            let cfg = SimConfig {
                targets: TargetSelection::Scenario { scenario },
                ..rc.sim.clone()
            };
            let (mut attempts, mut kept) = (0, Vec::new());
            let max_attempts = rc.max_attempts_factor * rc.episodes_per_scenario;
            while kept.len() < rc.episodes_per_scenario && attempts < max_attempts {
                let seed = episode_seed(rc.seed, si, attempts);
                attempts += 1;
                if run_episode(&cfg, seed).unwrap().info.success {
                    kept.push(seed);
                }
            }
            (attempts as u32, kept)
        })
        .collect();
    assert!(
        expected
            .iter()
            .any(|(n, kept)| kept.len() == rc.episodes_per_scenario && *n as usize > kept.len()),
        "no scenario reached its episodes after a failure, so the test shows nothing: {expected:?}"
    );
    for threads in [1, 2, 3] {
        let ds = record(&rc, &Threads::new(threads).unwrap()).expect("recorded");
        let got: Vec<(u32, Vec<u64>)> = ds
            .summary()
            .iter()
            .zip(Scenario::ALL)
            .map(|(s, sc)| {
                let seeds = ds
                    .episodes()
                    .iter()
                    .filter(|e| e.scenario.as_deref() == Some(sc.name()));
                (s.attempts, seeds.map(|e| e.seed).collect())
            })
            .collect();
        assert_eq!(got, expected, "{threads} threads");
        if threads > 1 {
            let one = record(&rc, &Threads::single()).unwrap();
            assert_eq!(ds, one, "{threads} threads: the rows differ");
        }
    }
}
