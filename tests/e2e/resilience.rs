//! Nothing is lost: a SIGKILLed worker's job is re-leased and resumes from its checkpoint; a
//! SIGKILLed server keeps its queue, results and artifacts; a stale lease token is refused; a
//! supervised worker that dies is restarted.

use std::time::Duration;

use coalition_proto::v1 as pb;

use crate::helpers::*;

#[tokio::test]
async fn a_sigkilled_worker_job_is_re_leased_resumes_from_its_checkpoint_and_succeeds() {
    let s = spawn_server(ServeOpts {
        workers: 0,
        lease_ttl_ms: 1_500,
        backoff_ms: 100,
        ..Default::default()
    })
    .await;
    let c = s.client(&s.tenant("resume", 1, 10)).await;
    let rollout = 128u32;
    let iterations = 150u64;
    let e = c
        .create(create_req("k", tiny_spec("killed", iterations, rollout, 5)))
        .await
        .unwrap();
    let mut first = KillOnDrop(s.spawn_worker("worker-a"));
    let mid = wait_for(&c, &e.id, 60, |e| e.checkpoint_step > 0).await;
    first.0.kill().unwrap(); // SIGKILL
    first.0.wait().unwrap();
    assert_eq!(
        mid.state,
        pb::ExperimentState::Running as i32,
        "killed mid-run"
    );
    let killed_at = c.get(&e.id).await.unwrap();
    assert!(
        killed_at.env_steps < killed_at.budget_env_steps,
        "the kill came before the end"
    );
    let _second = KillOnDrop(s.spawn_worker("worker-b"));
    let done = wait_succeeded(&c, &e.id, 120).await;
    assert_eq!(done.attempt, 2, "re-leased once");
    assert!(
        s.log("worker-b").contains("resuming from checkpoint"),
        "{}",
        s.log("worker-b")
    );
    // Metric steps: every iteration once, no gaps, no duplicates.
    let history = c
        .metrics(&e.id, &["losses/policy_loss".into(), "charts/SPS".into()])
        .await
        .unwrap();
    let want: Vec<u64> = (1..=iterations).map(|i| i * rollout as u64).collect();
    for series in history {
        assert_eq!(series.steps, want, "{}", series.key);
    }
    let out = s.dir.path().join("p.safetensors");
    let bytes_sha = c.download_policy(&e.id, &out).await.unwrap();
    assert_eq!(sha256_hex(&std::fs::read(&out).unwrap()), bytes_sha);
}

#[tokio::test]
async fn a_killed_and_restarted_server_keeps_its_queue_results_and_artifacts() {
    let mut s = spawn_server(ServeOpts {
        workers: 1,
        lease_ttl_ms: 1_000,
        backoff_ms: 100,
        ..Default::default()
    })
    .await;
    let key = s.tenant("durable", 1, 10);
    let c = s.client(&key).await;
    let done = c
        .create(create_req("done", tiny_spec("done", 4, 64, 2)))
        .await
        .unwrap();
    wait_for(&c, &done.id, 60, is_state(pb::ExperimentState::Succeeded)).await;
    let before_metrics = c.metrics(&done.id, &[]).await.unwrap();
    let before_policy = s.dir.path().join("before.safetensors");
    let before_sha = c.download_policy(&done.id, &before_policy).await.unwrap();
    let long = c
        .create(create_req("long", tiny_spec("long", 1_000_000, 64, 2)))
        .await
        .unwrap();
    wait_for(&c, &long.id, 60, |e| {
        e.state == pb::ExperimentState::Running as i32 && e.checkpoint_step > 0
    })
    .await;
    let waiting = c
        .create(create_req("waiting", tiny_spec("waiting", 2, 32, 0)))
        .await
        .unwrap();
    let old_workers = s.worker_pids();
    assert_eq!(old_workers.len(), 1);
    // SIGKILL the server; its worker notices its parent is gone and exits.
    s.kill_and_restart(ServeOpts {
        workers: 0,
        lease_ttl_ms: 1_000,
        backoff_ms: 100,
        ..Default::default()
    });
    // The orphaned worker notices its parent is gone and exits by itself.
    // Gone, or a zombie waiting for whatever adopted it to reap it.
    let gone = || match std::fs::read_to_string(format!("/proc/{}/stat", old_workers[0])) {
        Err(_) => true,
        Ok(stat) => stat
            .rsplit(')')
            .next()
            .is_some_and(|r| r.trim_start().starts_with('Z')),
    };
    for _ in 0..100 {
        if gone() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(gone(), "the orphaned worker is still running");
    let c = s.client(&key).await;
    let d = c.get(&done.id).await.unwrap();
    assert_eq!(d.state, pb::ExperimentState::Succeeded as i32);
    assert_eq!(c.metrics(&done.id, &[]).await.unwrap(), before_metrics);
    let after_policy = s.dir.path().join("after.safetensors");
    assert_eq!(
        c.download_policy(&done.id, &after_policy).await.unwrap(),
        before_sha
    );
    assert_eq!(
        std::fs::read(before_policy).unwrap(),
        std::fs::read(after_policy).unwrap()
    );
    // The running job's lease expires without its worker: the rescuer re-queues it, and the
    // waiting one is still queued.
    let l = wait_for(&c, &long.id, 30, is_state(pb::ExperimentState::Queued)).await;
    assert!(l.error.contains("lease expired"), "{}", l.error);
    assert!(l.checkpoint_step > 0, "its checkpoint survived");
    assert_eq!(
        c.get(&waiting.id).await.unwrap().state,
        pb::ExperimentState::Queued as i32
    );
    // Cancel the long one; the queue keeps working after the restart.
    c.raw
        .clone()
        .cancel_experiment(pb::CancelExperimentRequest {
            id: long.id.clone(),
        })
        .await
        .unwrap();
    let _w = KillOnDrop(s.spawn_worker("after-restart"));
    wait_for(
        &c,
        &waiting.id,
        60,
        is_state(pb::ExperimentState::Succeeded),
    )
    .await;
}

#[tokio::test]
async fn a_stale_lease_token_is_refused_after_the_job_is_re_leased() {
    let s = spawn_server(ServeOpts {
        workers: 0,
        lease_ttl_ms: 300,
        backoff_ms: 10,
        ..Default::default()
    })
    .await;
    let c = s.client(&s.tenant("fence", 1, 10)).await;
    let e = c
        .create(create_req("f", tiny_spec("f", 2, 32, 0)))
        .await
        .unwrap();
    let (mut w, old) = s.lease("slow").await;
    assert_eq!(old.experiment_id, e.id);
    // The slow worker stops heartbeating; the rescuer re-queues; another worker leases it.
    let new = poll(30, "the rescuer to re-queue the job", || {
        let mut w = w.clone();
        async move {
            w.lease(pb::LeaseRequest {
                worker_id: "fast".into(),
            })
            .await
            .unwrap()
            .into_inner()
            .job
        }
    })
    .await;
    assert_eq!(new.experiment_id, e.id);
    assert_eq!(new.attempt, 2);
    let hb = |t: &str| pb::HeartbeatRequest {
        experiment_id: e.id.clone(),
        lease_token: t.into(),
        env_steps: 1,
    };
    let st = w.heartbeat(hb(&old.lease_token)).await.unwrap_err();
    assert_eq!(st.code(), tonic::Code::FailedPrecondition);
    assert!(st.message().contains("lease"), "{}", st.message());
    // Typed over the wire: what the worker tests to abandon the job.
    assert!(coalition_proto::is_lease_lost(&st), "{:?}", st.metadata());
    let points = vec![pb::MetricPoint {
        key: "k".into(),
        step: 1,
        value: 1.0,
    }];
    let rm = w
        .report_metrics(pb::ReportMetricsRequest {
            experiment_id: e.id.clone(),
            lease_token: old.lease_token.clone(),
            points: points.clone(),
        })
        .await;
    assert_eq!(code(rm), tonic::Code::FailedPrecondition);
    let fin = w
        .finish(pb::FinishRequest {
            experiment_id: e.id.clone(),
            lease_token: old.lease_token.clone(),
            env_steps: 1,
        })
        .await;
    assert_eq!(code(fin), tonic::Code::FailedPrecondition);
    let forged = w.heartbeat(hb("lease_forged")).await;
    assert_eq!(code(forged), tonic::Code::FailedPrecondition);
    // The stale worker's metrics were not stored; the current holder's are.
    assert!(c.metrics(&e.id, &[]).await.unwrap().is_empty());
    w.report_metrics(pb::ReportMetricsRequest {
        experiment_id: e.id.clone(),
        lease_token: new.lease_token.clone(),
        points,
    })
    .await
    .unwrap();
    assert_eq!(c.metrics(&e.id, &[]).await.unwrap().len(), 1);
    // Without a policy the holder cannot claim success.
    let fin = w
        .finish(pb::FinishRequest {
            experiment_id: e.id.clone(),
            lease_token: new.lease_token.clone(),
            env_steps: 1,
        })
        .await;
    assert_eq!(code(fin), tonic::Code::FailedPrecondition);
}

#[tokio::test]
async fn a_supervised_worker_that_dies_is_restarted() {
    let s = spawn_server(ServeOpts {
        workers: 1,
        ..Default::default()
    })
    .await;
    let first = poll(30, "the supervised worker to start", || {
        let p = s.worker_pids();
        async move { (!p.is_empty()).then_some(p) }
    })
    .await;
    assert_eq!(first.len(), 1);
    let st = std::process::Command::new("kill")
        .args(["-9", &first[0].to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    let mut restarted = vec![];
    for _ in 0..200 {
        restarted = s.worker_pids();
        if restarted.len() == 1 && restarted != first {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_eq!(restarted.len(), 1);
    assert_ne!(restarted, first, "a new worker process took its place");
    let c = s.client(&s.tenant("sup", 1, 10)).await;
    let e = c
        .create(create_req("s", tiny_spec("s", 2, 32, 0)))
        .await
        .unwrap();
    wait_for(&c, &e.id, 60, is_state(pb::ExperimentState::Succeeded)).await;
}
