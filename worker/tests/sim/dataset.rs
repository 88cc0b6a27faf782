//! Dataset format: round trip, determinism, refusal of mismatched and corrupt files.

use coalition_worker::demo::{Dataset, DatasetError, RecordConfig, record};
use coalition_worker::sim::{ObsLayout, SimConfig};

fn small(seed: u64) -> Dataset {
    record(&RecordConfig {
        episodes_per_scenario: 1,
        seed,
        ..RecordConfig::default()
    })
    .expect("recorded")
}

#[test]
fn round_trip_and_same_seed_same_bytes() {
    let ds = small(5);
    let layout = ObsLayout::from_config(&SimConfig::default());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tau.demo");
    ds.save(&path).unwrap();
    let back = Dataset::load(&path, &layout).expect("loads");
    assert_eq!(back, ds);
    assert_eq!(back.obs_dim(), layout.dim());
    assert_eq!(back.act_dim(), 5);
    let total: u64 = back.episodes().iter().map(|e| e.len).sum();
    assert_eq!(back.pairs().count() as u64, total);
    assert_eq!(back.len() as u64, total);
    let (o, a) = back.pair(3);
    assert_eq!(o.len(), layout.dim());
    assert_eq!(a.len(), 5);
    assert_eq!(
        small(5).to_bytes(),
        ds.to_bytes(),
        "recording is deterministic"
    );
    assert_ne!(small(6).to_bytes(), ds.to_bytes());
}

#[test]
fn another_observation_layout_is_refused() {
    let ds = small(7);
    let other = SimConfig {
        max_targets: 6,
        ..SimConfig::default()
    };
    let e = Dataset::from_bytes(&ds.to_bytes(), &ObsLayout::from_config(&other)).unwrap_err();
    assert!(matches!(e, DatasetError::LayoutMismatch { .. }), "{e}");
    assert!(e.to_string().contains("another observation layout"));
    let mut other = SimConfig::default();
    other.sensors.ugv_rays = 12;
    let e = Dataset::from_bytes(&ds.to_bytes(), &ObsLayout::from_config(&other)).unwrap_err();
    assert!(matches!(e, DatasetError::LayoutMismatch { .. }), "{e}");
}

#[test]
fn truncated_or_corrupt_files_are_refused() {
    let ds = small(8);
    let layout = ds.obs_layout();
    let bytes = ds.to_bytes();
    for cut in [0, 5, 30, bytes.len() / 2, bytes.len() - 1] {
        let e = Dataset::from_bytes(&bytes[..cut], &layout).unwrap_err();
        assert!(
            matches!(e, DatasetError::Truncated { .. }),
            "cut at {cut}: {e}"
        );
    }
    let mut padded = bytes.clone();
    padded.push(0);
    assert!(Dataset::from_bytes(&padded, &layout).is_err());
    // One flipped bit in the payload, in the header, in the checksum.
    for at in [bytes.len() - 100, 40, bytes.len() - 5] {
        let mut bad = bytes.clone();
        bad[at] ^= 0x10;
        let e = Dataset::from_bytes(&bad, &layout).unwrap_err();
        assert!(
            matches!(e, DatasetError::Checksum | DatasetError::Header(_)),
            "flip at {at}: {e}"
        );
    }
    let mut bad = bytes.clone();
    bad[0] = b'X';
    assert!(matches!(
        Dataset::from_bytes(&bad, &layout),
        Err(DatasetError::BadMagic)
    ));
    let mut bad = bytes;
    bad[8] = 9;
    assert!(matches!(
        Dataset::from_bytes(&bad, &layout),
        Err(DatasetError::UnsupportedVersion { found: 9 })
    ));
}
