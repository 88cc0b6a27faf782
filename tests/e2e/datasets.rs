//! Demonstrations through the service: recorded with `coalition demos record`, uploaded with
//! `coalition datasets upload`, used by an IADRL experiment (the worker downloads it over
//! gRPC), and refused for a spec whose observation layout it does not fit.

use std::process::Command;

use coalition_proto::v1 as pb;

use crate::helpers::*;

#[tokio::test]
async fn an_uploaded_dataset_trains_an_iadrl_experiment_and_a_mismatched_spec_is_refused() {
    let s = spawn_server(ServeOpts {
        workers: 1,
        ..Default::default()
    })
    .await;
    let key = s.tenant("demos", 1, 10);
    let dir = s.dir.path().join("demos");
    let rec = Command::new(BIN)
        .args([
            "demos",
            "record",
            "--episodes-per-scenario",
            "1",
            "--seed",
            "3",
            "--out",
        ])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        rec.status.success(),
        "{}",
        String::from_utf8_lossy(&rec.stderr)
    );
    let file = dir.join("tau_e.coaldemo");
    let up = Command::new(BIN)
        .args([
            "datasets", "upload", "--server", &s.grpc, "--key", &key, "--name", "tau-e",
        ])
        .arg(&file)
        .output()
        .unwrap();
    assert!(
        up.status.success(),
        "{}",
        String::from_utf8_lossy(&up.stderr)
    );
    let out = String::from_utf8(up.stdout).unwrap();
    let id = out.split_whitespace().next().unwrap().to_string();
    assert!(id.starts_with("ds_"), "{out}");
    let c = s.client(&key).await;
    let listed = c.datasets().await.unwrap();
    assert_eq!(listed.len(), 1);
    assert_eq!(listed[0].sha256, sha256_hex(&std::fs::read(&file).unwrap()));

    let mut spec = tiny_spec("iadrl", 3, 64, 0);
    spec.algorithm = pb::Algorithm::Iadrl as i32;
    spec.dataset = Some(pb::DatasetSpec {
        dataset_id: Some(id.clone()),
        ..Default::default()
    });
    // Another observation layout (more target slots) does not fit the recorded data.
    let mut wrong = spec.clone();
    wrong.env.as_mut().unwrap().max_targets = Some(6);
    let st = client_code(c.create(create_req("wrong", wrong)).await);
    assert_eq!(st.code(), tonic::Code::InvalidArgument);
    assert!(
        st.message().contains("`dataset.dataset_id`") && st.message().contains("layout"),
        "{}",
        st.message()
    );

    let e = c.create(create_req("iadrl", spec)).await.unwrap();
    wait_succeeded(&c, &e.id, 120).await;
    let keys: Vec<String> = c
        .metrics(&e.id, &[])
        .await
        .unwrap()
        .into_iter()
        .map(|s| s.key)
        .collect();
    assert!(
        keys.iter().any(|k| k == "losses/discriminator_loss"),
        "{keys:?}"
    );
    // A corrupted copy of the same file is refused whole.
    let mut bytes = std::fs::read(&file).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0xff;
    let bad = s.dir.path().join("bad.coaldemo");
    std::fs::write(&bad, &bytes).unwrap();
    let st = client_code(c.upload_dataset("bad", &bad).await);
    assert_eq!(st.code(), tonic::Code::InvalidArgument);
    assert!(
        st.message().contains("checksum") || st.message().contains("corrupt"),
        "{}",
        st.message()
    );
}

/// A dataset file of one two-step episode for the default simulator, every observation 0.1
/// and every action 0 before `edit` changes the observations.
fn two_row_dataset(edit: &mut dyn FnMut(&mut [f32])) -> Vec<u8> {
    use coalition_worker::demo::{Dataset, EpisodeMeta};
    use coalition_worker::sim::{ObsLayout, SimConfig};
    let cfg = SimConfig::default();
    let dim = ObsLayout::from_config(&cfg).dim();
    let mut obs = vec![0.1f32; 2 * dim];
    edit(&mut obs);
    let ep = EpisodeMeta {
        scenario: None,
        seed: 0,
        start: 0,
        len: 2,
        success: true,
        episode_return: 0.0,
        collisions: 0,
        bad_targets: 0,
        uav_airborne_steps: 0,
    };
    Dataset::new(cfg, "e2e", vec![ep], vec![], obs, vec![0.0; 10])
        .unwrap()
        .to_bytes()
}

/// A tenant's datasets are held to `--max-tenant-dataset-bytes` in all: an upload whose header
/// says it would go over is refused before its bytes are sent, and another tenant is not
/// affected.
#[tokio::test]
async fn an_upload_over_the_tenants_dataset_quota_is_refused() {
    let bytes = two_row_dataset(&mut |_| {});
    // Room for one such dataset, not two.
    let quota = (bytes.len() * 3 / 2).to_string();
    let s = spawn_server(ServeOpts {
        extra: vec!["--max-tenant-dataset-bytes".into(), quota],
        ..Default::default()
    })
    .await;
    let path = s.dir.path().join("small.coaldemo");
    std::fs::write(&path, &bytes).unwrap();
    let c = s.client(&s.tenant("quota", 1, 10)).await;
    c.upload_dataset("one", &path).await.expect("one fits");
    let st = client_code(c.upload_dataset("two", &path).await);
    assert_eq!(st.code(), tonic::Code::ResourceExhausted, "{st:?}");
    assert!(st.message().contains("quota"), "{}", st.message());
    assert_eq!(c.datasets().await.unwrap().len(), 1);
    let other = s.client(&s.tenant("other", 1, 10)).await;
    other
        .upload_dataset("one", &path)
        .await
        .expect("another tenant has its own quota");
}

/// Issue 13 (5): a dataset holding a NaN passed every upload check and failed only when a
/// worker trained on it; now the upload itself is refused, naming where the value is.
#[tokio::test]
async fn a_dataset_with_a_nan_is_refused_at_upload() {
    let s = spawn_app().await;
    let c = s.client(&s.tenant("nan", 1, 10)).await;
    let bytes = two_row_dataset(&mut |obs| {
        let dim = obs.len() / 2;
        obs[dim + 3] = f32::NAN;
    });
    let path = s.dir.path().join("nan.coaldemo");
    std::fs::write(&path, bytes).unwrap();
    let st = client_code(c.upload_dataset("nan", &path).await);
    assert_eq!(st.code(), tonic::Code::InvalidArgument, "{st:?}");
    assert!(
        st.message().contains("observation row 1 column 3 is NaN"),
        "{}",
        st.message()
    );
}
