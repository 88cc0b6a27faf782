//! Cancel: queued ⇒ cancelled at once; running ⇒ the worker stops within an iteration and the
//! last checkpoint is kept, and within a few heartbeats while it is still building the
//! trainer; an ended experiment refuses.

use coalition_proto::v1 as pb;

use crate::helpers::*;

#[tokio::test]
async fn cancelling_a_queued_experiment_is_immediate_and_an_ended_one_refuses() {
    let s = spawn_app().await;
    let key = s.tenant("carol", 1, 10);
    let c = s.client(&key).await;
    let e = c
        .create(create_req("q", tiny_spec("q", 2, 32, 0)))
        .await
        .unwrap();
    let x = c.cancel(&e.id).await.unwrap();
    assert_eq!(x.state, pb::ExperimentState::Cancelled as i32);
    // Its page offers no policy download: there is none (the link would lead to a 404).
    let auth = format!("Bearer {key}");
    let page = s
        .get(
            &format!("/experiments/{}", e.id),
            &[("Authorization", &auth)],
        )
        .await;
    assert_eq!(page.status, 200);
    assert!(!page.text().contains("download policy"), "{}", page.text());
    let again = c.cancel(&e.id).await;
    assert_eq!(client_code(again).code(), tonic::Code::FailedPrecondition);
}

#[tokio::test]
async fn cancelling_a_running_experiment_stops_its_worker_and_keeps_the_checkpoint() {
    let s = spawn_server(ServeOpts {
        workers: 1,
        lease_ttl_ms: 2_000,
        ..Default::default()
    })
    .await;
    let key = s.tenant("dave", 1, 10);
    let c = s.client(&key).await;
    let e = c
        .create(create_req("long", tiny_spec("long", 100_000, 64, 2)))
        .await
        .unwrap();
    let running = wait_for(&c, &e.id, 60, |e| {
        e.state == pb::ExperimentState::Running as i32 && e.checkpoint_step > 0
    })
    .await;
    assert!(running.checkpoint_step > 0);
    let auth = format!("Bearer {key}");
    let from_checkpoint = |query: &'static str| {
        let (s, auth, id) = (&s, auth.clone(), e.id.clone());
        async move {
            s.get(
                &format!("/api/v1/experiments/{id}/policy?from=checkpoint{query}"),
                &[("Authorization", &auth)],
            )
            .await
        }
    };
    // Not while it runs: its checkpoints still change, and its policy comes when it ends.
    let early = from_checkpoint("").await;
    assert_eq!(early.status, 400);
    assert!(early.text().contains("`from`"), "{}", early.text());
    let x = c.cancel(&e.id).await.unwrap();
    assert!(x.cancel_requested);
    // Heartbeats come every lease_ttl / 4 = 0.5 s; an iteration takes milliseconds.
    let done = wait_for(&c, &e.id, 10, is_state(pb::ExperimentState::Cancelled)).await;
    assert!(done.env_steps < done.budget_env_steps);
    assert!(
        done.checkpoint_step >= running.checkpoint_step,
        "the last checkpoint is kept"
    );
    assert!(!done.has_policy);
    // The cancelled run's latest checkpoint, as a policy file (and as ONNX): what
    // `coalition export --checkpoint` writes, made by the server on the first request.
    let policy = from_checkpoint("").await;
    assert_eq!(policy.status, 200, "{}", policy.text());
    let (_, meta) = safetensors::SafeTensors::read_metadata(&policy.body).unwrap();
    let meta = meta.metadata().clone().unwrap();
    assert_eq!(meta["format"], "coalition-policy/1");
    assert_eq!(
        from_checkpoint("").await.header("etag"),
        policy.header("etag"),
        "made once, then served as it is"
    );
    // The same file over gRPC (`source`), as the Python client and `coalition download
    // --from checkpoint` fetch it.
    let out = s.dir.path().join("from-checkpoint.safetensors");
    let sha = c
        .download_policy_as(&e.id, &out, "safetensors", "checkpoint")
        .await
        .unwrap();
    assert_eq!(std::fs::read(&out).unwrap(), policy.body);
    assert_eq!(Some(format!("\"{sha}\"").as_str()), policy.header("etag"));
    let onnx = from_checkpoint("&format=onnx").await;
    assert_eq!(onnx.status, 200);
    assert_ne!(onnx.body, policy.body);
    let bad = s
        .get(
            &format!("/api/v1/experiments/{}/policy?from=elsewhere", e.id),
            &[("Authorization", &auth)],
        )
        .await;
    assert_eq!(bad.status, 400);
    // The worker is free again: the next experiment runs.
    let next = c
        .create(create_req("next", tiny_spec("next", 2, 32, 0)))
        .await
        .unwrap();
    wait_for(&c, &next.id, 60, is_state(pb::ExperimentState::Succeeded)).await;
}

/// A cancel while the worker is still building the trainer — here initialising two 8 × 2048
/// networks, tens of seconds of Gram–Schmidt — is honoured within a few heartbeats, not after
/// the build and a first iteration (`worker::interrupt`).
#[tokio::test]
async fn a_cancel_during_the_trainers_initialisation_is_honoured_within_heartbeats() {
    let s = spawn_server(ServeOpts {
        workers: 1,
        lease_ttl_ms: 2_000,
        ..Default::default()
    })
    .await;
    let c = s.client(&s.tenant("erin", 1, 10)).await;
    let wide = Some(pb::MlpSpec {
        layers: Some(8),
        units: Some(2048),
    });
    let spec = pb::ExperimentSpec {
        networks: Some(pb::NetworkSpec {
            policy: wide,
            critic: wide,
            discriminator: wide,
        }),
        ..tiny_spec("wide", 2, 64, 0)
    };
    let e = c.create(create_req("wide", spec)).await.unwrap();
    wait_for(&c, &e.id, 60, is_state(pb::ExperimentState::Running)).await;
    c.cancel(&e.id).await.unwrap();
    // Heartbeats every 0.5 s; the init checks the flags every 64 of a layer's 2048 vectors.
    let done = wait_for(&c, &e.id, 10, is_state(pb::ExperimentState::Cancelled)).await;
    assert_eq!(done.env_steps, 0, "stopped before its first iteration");
}
