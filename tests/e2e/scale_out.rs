//! Several servers on one PostgreSQL database (issue 14): jobs submitted to either server all
//! finish exactly once with three workers that know both servers, and when one server is
//! SIGKILLed mid-run its workers go on with the other, with no gap or duplicate in any metric
//! series. Needs `COALITION_TEST_POSTGRES` (see `.ci/postgres`); skipped without it, except
//! under CI.

use coalition_proto::v1 as pb;
use sqlx::{Connection, Executor};

use crate::helpers::*;

/// An empty database on the `COALITION_TEST_POSTGRES` server; `None` (skip) without one.
async fn fresh_database() -> Option<String> {
    let Ok(admin) = std::env::var("COALITION_TEST_POSTGRES") else {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI runs the scale-out test: set COALITION_TEST_POSTGRES (.ci/run does)"
        );
        eprintln!("skipped: COALITION_TEST_POSTGRES is not set");
        return None;
    };
    sqlx::any::install_default_drivers();
    let name = format!("e2e_{}", coalition_server::store::random_hex(8));
    let mut conn = sqlx::AnyConnection::connect(&admin).await.unwrap();
    conn.execute(sqlx::AssertSqlSafe(format!("CREATE DATABASE {name}")))
        .await
        .unwrap();
    let (base, _) = admin.rsplit_once('/').unwrap();
    Some(format!("{base}/{name}"))
}

/// Two `serve` processes on database `db` with one artifact directory, and a tenant's key.
async fn two_servers(db: &str) -> (TestServer, TestServer, String, tempfile::TempDir) {
    let shared = tempfile::tempdir().unwrap();
    let artifacts = shared.path().join("artifacts");
    let opts = ServeOpts {
        workers: 0,
        lease_ttl_ms: 1_500,
        backoff_ms: 100,
        extra: vec![
            "--database".into(),
            db.into(),
            "--artifacts".into(),
            artifacts.display().to_string(),
        ],
    };
    let a = spawn_server(opts.clone()).await;
    let b = spawn_server(opts).await;
    // The tenant is created once, through the database both servers share.
    let key = a.tenant("lab", 3, 20);
    (a, b, key, shared)
}

#[tokio::test]
async fn a_watch_on_one_server_follows_a_job_that_reports_to_another() {
    let Some(db) = fresh_database().await else {
        return;
    };
    let (a, b, key, _shared) = two_servers(&db).await;
    let e = b
        .client(&key)
        .await
        .create(create_req("w", tiny_spec("w", 10, 64, 0)))
        .await
        .unwrap();
    let (mut worker, job) = a.lease("via-a").await;
    assert_eq!(job.experiment_id, e.id);
    let mut events = b
        .client(&key)
        .await
        .raw
        .watch_experiment(pb::WatchExperimentRequest {
            id: e.id.clone(),
            from_step: 0,
            keys: vec![],
        })
        .await
        .unwrap()
        .into_inner();
    // The stream's first event is the experiment; then the points A stores arrive on B.
    let first = events.message().await.unwrap().unwrap();
    assert!(matches!(
        first.event,
        Some(pb::watch_event::Event::Experiment(_))
    ));
    worker
        .report_metrics(pb::ReportMetricsRequest {
            experiment_id: e.id.clone(),
            lease_token: job.lease_token.clone(),
            points: vec![pb::MetricPoint {
                key: "charts/episodic_return".into(),
                step: 64,
                value: 1.5,
            }],
        })
        .await
        .unwrap();
    let seen = tokio::time::timeout(std::time::Duration::from_secs(10), async {
        loop {
            if let Some(pb::watch_event::Event::Metrics(m)) =
                events.message().await.unwrap().unwrap().event
            {
                return m.points;
            }
        }
    })
    .await
    .expect("B's watch stream never saw the points reported to A");
    assert_eq!(seen.len(), 1);
    assert_eq!((seen[0].step, seen[0].value), (64, 1.5));
}

#[tokio::test]
async fn two_servers_on_one_postgres_finish_every_job_once_and_survive_losing_one() {
    let Some(db) = fresh_database().await else {
        return;
    };
    let (mut a, b, key, shared) = two_servers(&db).await;
    let (ca, cb) = (a.client(&key).await, b.client(&key).await);

    // Six jobs, three through each server, long enough to be running when A dies.
    let (iterations, rollout) = (300u64, 64u32);
    let mut ids = vec![];
    for i in 0..6 {
        let c = if i % 2 == 0 { &ca } else { &cb };
        let name = format!("job{i}");
        let e = c
            .create(create_req(&name, tiny_spec(&name, iterations, rollout, 5)))
            .await
            .unwrap();
        ids.push(e.id);
    }
    // Every job is visible through both servers.
    for c in [&ca, &cb] {
        for id in &ids {
            c.get(id).await.unwrap();
        }
    }
    // Two workers try A first, one tries B first; each knows both.
    let threads = ["--threads", "1"];
    let _w = [
        KillOnDrop(a.spawn_worker_with("w1", &[&["--server", &b.grpc][..], &threads].concat())),
        KillOnDrop(a.spawn_worker_with("w2", &[&["--server", &b.grpc][..], &threads].concat())),
        KillOnDrop(b.spawn_worker_with("w3", &[&["--server", &a.grpc][..], &threads].concat())),
    ];
    // A dies once jobs are under way and checkpointed.
    wait_for(&cb, &ids[0], 90, |e| e.checkpoint_step > 0).await;
    a.kill();
    let mut mid_run = 0;
    for id in &ids {
        let e = cb.get(id).await.unwrap();
        mid_run += (e.state == pb::ExperimentState::Running as i32
            && e.env_steps < e.budget_env_steps) as usize;
    }
    assert!(mid_run > 0, "A was killed after every job had ended");

    for id in &ids {
        let done = wait_succeeded(&cb, id, 240).await;
        assert_eq!(done.env_steps, iterations * rollout as u64, "{id}");
        eprintln!("{id}: succeeded on attempt {}", done.attempt);
    }
    // Exactly once: six experiments, each with every iteration's metrics once.
    let listed = cb
        .raw
        .clone()
        .list_experiments(pb::ListExperimentsRequest::default())
        .await
        .unwrap()
        .into_inner();
    assert_eq!(listed.experiments.len(), 6);
    let want: Vec<u64> = (1..=iterations).map(|i| i * rollout as u64).collect();
    for id in &ids {
        for series in cb
            .metrics(id, &["losses/policy_loss".into(), "charts/SPS".into()])
            .await
            .unwrap()
        {
            assert_eq!(series.steps, want, "{id} {}", series.key);
        }
        // Every artifact is downloadable from the surviving server.
        let out = shared.path().join(format!("{id}.safetensors"));
        let sha = cb.download_policy(id, &out).await.unwrap();
        assert_eq!(sha256_hex(&std::fs::read(&out).unwrap()), sha);
    }
    // The workers that started on A went on with B.
    let moved = ["w1", "w2"]
        .iter()
        .filter(|w| b.log(w).contains("trying the next") || a.log(w).contains("trying the next"))
        .count();
    assert!(
        moved > 0,
        "no worker reported switching servers:\n{}",
        a.log("w1")
    );
}
