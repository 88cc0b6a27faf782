//! The queue: claim order, quotas, leases, the rescuer, cancel, fencing.

use std::collections::HashSet;

use coalition_server::error::Error;
use coalition_server::store::{Backend, Clock, ExperimentState, new_id, sha256_hex};

use super::*;

store_test! {
async fn claim_prefers_the_tenant_with_fewest_running_then_priority_then_age(t) {
    let a = tenant(&t, "a", 5, 20).await;
    let b = tenant(&t, "b", 5, 20).await;
    let a1 = submit(&t, &a, "a1", 0).await;
    let a2 = submit(&t, &a, "a2", 0).await;
    let a3 = submit(&t, &a, "a3", 5).await;
    let b1 = submit(&t, &b, "b1", 0).await;
    let b2 = submit(&t, &b, "b2", 0).await;
    let mut order = vec![];
    while let Some(l) = t.queue.claim("w").await.unwrap() {
        order.push(l.experiment.id);
    }
    // Both tenants at 0 running: a's best is a3 (priority 5) which beats b1 (priority 0).
    // Then a has 1 running, b 0 → b1; then 1–1 → a1 (older than b2); 2–1 → b2; then a2.
    assert_eq!(order, vec![a3, b1, a1, b2, a2]);
}}

store_test! {
async fn claim_respects_the_running_quota_and_create_the_queued_quota(t) {
    let a = tenant(&t, "a", 1, 2).await;
    submit(&t, &a, "1", 0).await;
    submit(&t, &a, "2", 0).await;
    match t.store().create_experiment(&a, new_exp("3", 0)).await {
        Err(Error::ResourceExhausted(m)) => assert!(m.contains("at most 2 queued"), "{m}"),
        other => panic!("expected ResourceExhausted, got {other:?}"),
    }
    assert!(t.queue.claim("w").await.unwrap().is_some());
    assert!(
        t.queue.claim("w").await.unwrap().is_none(),
        "running quota of 1 is full"
    );
    // One slot in the queue freed by the claim.
    t.store()
        .create_experiment(&a, new_exp("3", 0))
        .await
        .unwrap();
}}

store_test! {
async fn create_is_idempotent_per_request_id_even_when_the_queue_is_full(t) {
    let a = tenant(&t, "a", 1, 1).await;
    let b = tenant(&t, "b", 1, 1).await;
    let first = t
        .store()
        .create_experiment(&a, new_exp("same", 0))
        .await
        .unwrap();
    let mut again = new_exp("same", 9);
    again.name = "different".into();
    let second = t.store().create_experiment(&a, again).await.unwrap();
    assert_eq!(first.id, second.id);
    assert_eq!(second.name, first.name);
    // Another tenant's identical request id is its own experiment.
    let other = t
        .store()
        .create_experiment(&b, new_exp("same", 0))
        .await
        .unwrap();
    assert_ne!(other.id, first.id);
}}

store_test! {
async fn listing_pages_through_every_experiment_once_newest_first(t) {
    let a = tenant(&t, "a", 1, 100).await;
    let b = tenant(&t, "b", 1, 100).await;
    let mut ids = vec![];
    for i in 0..45 {
        ids.push(submit(&t, &a, &format!("r{i}"), 0).await);
    }
    submit(&t, &b, "theirs", 0).await;
    let mut seen = vec![];
    let mut token: Option<String> = None;
    let mut pages = 0;
    loop {
        let p = t
            .store()
            .list_experiments(&a, None, 20, token.as_deref())
            .await
            .unwrap();
        pages += 1;
        seen.extend(p.experiments.into_iter().map(|e| e.id));
        match p.next_page_token {
            Some(n) => token = Some(n),
            None => break,
        }
    }
    assert_eq!(pages, 3);
    ids.reverse();
    assert_eq!(seen, ids);
    let bad = t.store().list_experiments(&a, None, 20, Some("zz")).await;
    assert!(matches!(bad, Err(Error::InvalidArgument { ref field, .. }) if field == "page_token"));
    // Issue 13 (9): a page token is bound to its tenant and names no service-wide counter.
    let first = t
        .store()
        .list_experiments(&a, None, 20, None)
        .await
        .unwrap();
    let tok = first.next_page_token.unwrap();
    let foreign = t.store().list_experiments(&b, None, 20, Some(&tok)).await;
    assert!(
        matches!(foreign, Err(Error::InvalidArgument { ref field, .. }) if field == "page_token"),
        "{foreign:?}"
    );
    // It holds the page's last id (random) and nothing else, e.g. no row count.
    let last_of_page = first.experiments.last().unwrap();
    assert_eq!(
        String::from_utf8(hex::decode(&tok[2..]).unwrap()).unwrap(),
        last_of_page.id
    );
    let queued = t
        .store()
        .list_experiments(&a, Some(ExperimentState::Running), 20, None)
        .await
        .unwrap();
    assert!(queued.experiments.is_empty());
}}

store_test! {
async fn a_name_filter_pages_through_every_match_past_the_newest_hundred(t) {
    let a = tenant(&t, "a", 1, 500).await;
    // The matches are the oldest: a filter applied to the newest page alone would miss them.
    let mut want = vec![];
    for i in 0..25 {
        want.push(submit(&t, &a, &format!("Sweep-{i}"), 0).await);
    }
    for i in 0..120 {
        submit(&t, &a, &format!("other-{i}"), 0).await;
    }
    let mut seen = vec![];
    let mut token: Option<String> = None;
    loop {
        let p = t
            .store()
            .list_experiments_named(&a, None, Some("sWEEP"), 10, token.as_deref())
            .await
            .unwrap();
        assert!(
            p.experiments
                .iter()
                .all(|e| e.name.starts_with("exp-Sweep-"))
        );
        seen.extend(p.experiments.into_iter().map(|e| e.id));
        match p.next_page_token {
            Some(n) => token = Some(n),
            None => break,
        }
    }
    want.reverse();
    assert_eq!(seen, want);
    let everything = t
        .store()
        .list_experiments_named(&a, None, Some(""), 100, None)
        .await
        .unwrap();
    assert_eq!(everything.experiments.len(), 100);
    assert!(everything.next_page_token.is_some());
}}

store_test! {
async fn an_expired_lease_is_requeued_with_backoff_then_failed_after_max_attempts(t) {
    let a = tenant(&t, "a", 1, 10).await;
    let id = submit(&t, &a, "1", 0).await;
    for attempt in 1..=3 {
        let l = t.queue.claim("w").await.unwrap().expect("claimable");
        assert_eq!(l.experiment.id, id);
        assert_eq!(l.experiment.attempt, attempt);
        // Heartbeats keep it alive past the first ttl.
        t.clock.advance(8_000);
        assert!(!t.queue.heartbeat(&id, &l.token, 10).await.unwrap());
        t.clock.advance(8_000);
        assert_eq!(t.queue.rescue().await.unwrap().requeued, 0);
        // Then the worker goes silent.
        t.clock.advance(3_000);
        let r = t.queue.rescue().await.unwrap();
        let e = t.store().experiment(&a, &id).await.unwrap();
        if attempt < 3 {
            assert_eq!(r.requeued, 1);
            assert_eq!(e.state(), ExperimentState::Queued);
            assert!(e.error.as_deref().unwrap().contains("lease expired"));
            // Backoff 2 s, 4 s: not claimable before it passes.
            let backoff = 2_000 << (attempt - 1);
            assert_eq!(e.scheduled_at, t.clock.now_ms() + backoff);
            assert!(t.queue.claim("w").await.unwrap().is_none());
            t.clock.advance(backoff);
        } else {
            assert_eq!(r.failed, 1);
            assert_eq!(e.state(), ExperimentState::Failed);
            assert!(
                e.error.as_deref().unwrap().contains("no attempts left"),
                "{:?}",
                e.error
            );
        }
        assert_lease_lost(t.queue.heartbeat(&id, &l.token, 10).await);
    }
}}

store_test! {
async fn a_stale_lease_token_is_refused_after_the_job_is_re_leased(t) {
    let a = tenant(&t, "a", 1, 10).await;
    let id = submit(&t, &a, "1", 0).await;
    let old = t.queue.claim("w1").await.unwrap().unwrap();
    t.clock.advance(11_000);
    t.queue.rescue().await.unwrap();
    t.clock.advance(2_000);
    let new = t.queue.claim("w2").await.unwrap().unwrap();
    assert_ne!(old.token, new.token);
    assert_lease_lost(t.queue.heartbeat(&id, &old.token, 1).await);
    assert_lease_lost(t.store().report_metrics(&id, &old.token, &[]).await);
    assert_lease_lost(t.queue.fail(&id, &old.token, "x", true).await);
    assert_lease_lost(t.queue.finish(&id, &old.token, 1).await);
    assert_lease_lost(t.queue.check_lease(&id, &"lease_forged".into()).await);
    // The current holder is unaffected.
    assert!(!t.queue.heartbeat(&id, &new.token, 1).await.unwrap());
}}

store_test! {
async fn cancel_queued_is_immediate_running_is_asked_and_ended_is_refused(t) {
    let a = tenant(&t, "a", 2, 10).await;
    let b = tenant(&t, "b", 2, 10).await;
    let q = submit(&t, &a, "q", 0).await;
    let r = submit(&t, &a, "r", 0).await;
    // Claims the oldest: q... so cancel q first while queued.
    let e = t.queue.cancel(&a, &q).await.unwrap();
    assert_eq!(e.state(), ExperimentState::Cancelled);
    let l = t.queue.claim("w").await.unwrap().unwrap();
    assert_eq!(l.experiment.id, r);
    // Another tenant cannot cancel it: NOT_FOUND.
    assert!(matches!(
        t.queue.cancel(&b, &r).await,
        Err(Error::NotFound(_))
    ));
    let e = t.queue.cancel(&a, &r).await.unwrap();
    assert_eq!(e.state(), ExperimentState::Running);
    assert!(e.cancel_requested);
    assert!(
        t.queue.heartbeat(&r, &l.token, 5).await.unwrap(),
        "heartbeat answers the cancel"
    );
    assert_eq!(
        t.queue.finish(&r, &l.token, 5).await.unwrap(),
        ExperimentState::Cancelled
    );
    match t.queue.cancel(&a, &r).await {
        Err(Error::FailedPrecondition(m)) => assert!(m.contains("already ended"), "{m}"),
        other => panic!("expected FailedPrecondition, got {other:?}"),
    }
    assert_running_counts_agree(&t).await;
}}

/// The `tenants.running` counter the claim reads equals the real number of running jobs.
async fn assert_running_counts_agree(t: &TestStore) {
    let rows: Vec<(String, i64, i64)> = sqlx::query_as(
        "SELECT t.id, t.running, (SELECT COUNT(*) FROM experiments e
                                  WHERE e.tenant_id = t.id AND e.state = 'running')
         FROM tenants t",
    )
    .fetch_all(t.store().pool())
    .await
    .unwrap();
    for (id, counter, real) in rows {
        assert_eq!(counter, real, "tenant {id}");
    }
}

store_test! {
async fn the_running_counter_follows_claims_finishes_failures_and_the_rescuer(t) {
    let a = tenant(&t, "a", 10, 10).await;
    let ids: Vec<String> = submit_many(&t, &a, 4).await;
    let l1 = t.queue.claim("w").await.unwrap().unwrap();
    let l2 = t.queue.claim("w").await.unwrap().unwrap();
    let _l3 = t.queue.claim("w").await.unwrap().unwrap();
    assert_running_counts_agree(&t).await;
    t.queue
        .fail(&l1.experiment.id, &l1.token, "x", true)
        .await
        .unwrap();
    t.queue
        .fail(&l2.experiment.id, &l2.token, "x", false)
        .await
        .unwrap();
    assert_running_counts_agree(&t).await;
    t.clock.advance(20_000);
    t.queue.rescue().await.unwrap();
    assert_running_counts_agree(&t).await;
    assert_eq!(ids.len(), 4);
}}

async fn submit_many(t: &TestStore, tenant_id: &TenantId, n: usize) -> Vec<String> {
    let mut v = vec![];
    for i in 0..n {
        v.push(submit(t, tenant_id, &format!("c{i}"), 0).await);
    }
    v
}

store_test! {
async fn finish_needs_the_policy_and_fail_retries_only_when_retryable(t) {
    let a = tenant(&t, "a", 2, 10).await;
    let id = submit(&t, &a, "1", 0).await;
    let l = t.queue.claim("w").await.unwrap().unwrap();
    assert!(matches!(
        t.queue.finish(&id, &l.token, 1).await,
        Err(Error::FailedPrecondition(_))
    ));
    assert_eq!(
        t.queue.fail(&id, &l.token, "flaky", true).await.unwrap(),
        ExperimentState::Queued
    );
    t.clock.advance(2_000);
    let l = t.queue.claim("w").await.unwrap().unwrap();
    assert_eq!(
        t.queue
            .fail(&id, &l.token, "diverged", false)
            .await
            .unwrap(),
        ExperimentState::Failed
    );
    let e = t.store().experiment(&a, &id).await.unwrap();
    assert_eq!(e.error.as_deref(), Some("diverged"));
    assert!(e.finished_at.is_some());
}}

store_test! {
async fn concurrent_claimers_never_get_the_same_job(t) {
    let a = tenant(&t, "a", 1000, 1000).await;
    for i in 0..200 {
        submit(&t, &a, &format!("{i}"), 0).await;
    }
    let mut handles = vec![];
    for w in 0..4 {
        let q = t.queue.clone();
        handles.push(tokio::spawn(async move {
            let mut got = vec![];
            while let Some(l) = q.claim(&format!("w{w}")).await.unwrap() {
                got.push(l.experiment.id);
            }
            got
        }));
    }
    let mut all = vec![];
    for h in handles {
        all.extend(h.await.unwrap());
    }
    let unique: HashSet<_> = all.iter().collect();
    assert_eq!(all.len(), 200);
    assert_eq!(unique.len(), 200);
    assert_running_counts_agree(&t).await;
}}

store_test! {
async fn a_claim_waits_for_a_tenant_another_claim_holds(t) {
    let a = tenant(&t, "a", 1000, 1000).await;
    let first = submit(&t, &a, "first", 1).await;
    let second = submit(&t, &a, "second", 0).await;
    // Do what a concurrent claim does, holding its locks a while: on PostgreSQL the tenant's
    // row, on SQLite the write lock; then it takes the first job away.
    let mut holder = t.store().writer().acquire().await.unwrap();
    match t.store().backend() {
        Backend::Postgres => {
            holder.execute("BEGIN").await.unwrap();
            holder
                .execute("SELECT id FROM tenants FOR UPDATE")
                .await
                .unwrap();
        }
        Backend::Sqlite => {
            holder.execute("BEGIN IMMEDIATE").await.unwrap();
        }
    }
    let q = t.queue.clone();
    let claim = tokio::spawn(async move { q.claim("w").await.unwrap() });
    tokio::time::sleep(std::time::Duration::from_millis(200)).await;
    assert!(!claim.is_finished(), "the claim gave up while jobs were queued");
    let take_first = format!("UPDATE experiments SET state = 'running', lease_token = 'lease_held' WHERE id = '{first}'");
    holder
        .execute(sqlx::AssertSqlSafe(take_first))
        .await
        .unwrap();
    holder.execute("COMMIT").await.unwrap();
    drop(holder);
    // The claim waited for the first job and lost it, so it must come back for the second.
    let lease = claim.await.unwrap().expect("the job left once the holder commits");
    assert_eq!(lease.experiment.id, second);
}}

store_test! {
async fn api_keys_are_stored_only_as_hashes(t) {
    let k = t
        .store()
        .create_tenant("acme", Default::default())
        .await
        .unwrap();
    assert_eq!(
        t.store().authenticate(&k.key).await.unwrap().id,
        k.tenant.id
    );
    assert!(matches!(
        t.store().authenticate("coal_nope").await,
        Err(Error::Unauthenticated(_))
    ));
    let stored: Vec<String> = sqlx::query_scalar("SELECT key_hash FROM api_keys")
        .fetch_all(t.store().pool())
        .await
        .unwrap();
    assert_eq!(stored, vec![sha256_hex(k.key.as_bytes())]);
    // SQLite's file and WAL hold no copy of the key (on PostgreSQL the rows above are all).
    if t.store().backend() == Backend::Sqlite {
        let db = std::fs::read(t.store().artifact_root().join("coalition.db")).unwrap();
        let wal =
            std::fs::read(t.store().artifact_root().join("coalition.db-wal")).unwrap_or_default();
        let needle = k.key.as_bytes();
        for bytes in [db, wal] {
            assert!(
                !bytes.windows(needle.len()).any(|w| w == needle),
                "the key itself is on disk"
            );
        }
    }
    assert!(new_id("x").starts_with("x_"));
}}

// Issue 13 (3): a worker that keeps heartbeating but never stops (stuck in a long
// initialisation) held a cancelled job, and its tenant's running slot, for ever.
store_test! {
async fn a_cancel_the_worker_does_not_honour_within_one_lease_revokes_the_lease(t) {
    let a = tenant(&t, "a", 1, 10).await;
    let b = tenant(&t, "b", 1, 10).await;
    let heavy = submit(&t, &a, "heavy", 0).await;
    let other = submit(&t, &a, "other", 0).await;
    let l = t.queue.claim("w1").await.unwrap().unwrap();
    assert_eq!(l.experiment.id, heavy);
    t.queue.cancel(&a, &heavy).await.unwrap();
    // The worker heartbeats (its lease never expires) but does not stop.
    for _ in 0..3 {
        t.clock.advance(4_000);
        assert!(t.queue.heartbeat(&heavy, &l.token, 0).await.unwrap());
        t.queue.rescue().await.unwrap();
    }
    // 12 s after the cancel (lease 10 s): revoked, whatever the heartbeats said.
    let e = t.store().experiment(&a, &heavy).await.unwrap();
    assert_eq!(e.state(), ExperimentState::Cancelled, "{:?}", e.error);
    assert!(e.error.unwrap().contains("not acknowledged"));
    assert_lease_lost(t.queue.heartbeat(&heavy, &l.token, 0).await);
    // Tenant a's slot is free again: its next job is claimed.
    let _ = b;
    let next = t.queue.claim("w2").await.unwrap().unwrap();
    assert_eq!(next.experiment.id, other);
    assert_running_counts_agree(&t).await;
}}

// Issue 14: every server runs the rescuer. Two rescuers on one database, side by side, re-queue
// an expired job once between them, and the attempt count moves once.
store_test! {
async fn two_rescuers_on_one_database_requeue_an_expired_job_once(t) {
    let a = tenant(&t, "a", 2, 10).await;
    let ids = [submit(&t, &a, "1", 0).await, submit(&t, &a, "2", 0).await];
    for _ in &ids {
        t.queue.claim("w").await.unwrap().unwrap();
    }
    // A second store and queue on the same database, as a second server would open it.
    let at = StoreLocation {
        data_dir: t._dir.path().to_path_buf(),
        database: t.store().database_url().map(str::to_string),
        artifacts: None,
    };
    let other = Queue::new(
        Store::open_at(&at, t.clock.clone()).await.unwrap(),
        *t.queue.config(),
    );
    t.clock.advance(10_001);
    let (x, y) = tokio::join!(t.queue.rescue(), other.rescue());
    let (x, y) = (x.unwrap(), y.unwrap());
    assert_eq!(x.requeued + y.requeued, 2, "{x:?} {y:?}");
    let mut rescued: Vec<&String> = x.ids.iter().chain(&y.ids).collect();
    rescued.sort();
    assert_eq!(rescued.len(), 2);
    assert_ne!(rescued[0], rescued[1]);
    for id in &ids {
        let e = t.store().experiment(&a, id).await.unwrap();
        assert_eq!((e.state(), e.attempt), (ExperimentState::Queued, 1));
    }
    assert_running_counts_agree(&t).await;
}}

// The one-statement lookup GetExperiment and GetMetrics use answers as `authenticate` then
// `experiment_with_summary` would, errors in that order.
store_test! {
async fn an_authenticated_experiment_lookup_checks_the_key_then_the_owner(t) {
    let a = t.store().create_tenant("a", Quotas::default()).await.unwrap();
    let b = t.store().create_tenant("b", Quotas::default()).await.unwrap();
    let id = submit(&t, &a.tenant.id, "1", 0).await;
    // An evaluation, so the summary is not the default.
    let lease = t.queue.claim("w").await.unwrap().unwrap();
    let eval: Vec<coalition_server::store::MetricPoint> =
        ["eval/completion_rate", "eval/episodic_return", "eval/episodic_length"]
            .map(|key| coalition_server::store::MetricPoint { key: key.into(), step: 5, value: 0.5 })
            .to_vec();
    t.store().report_metrics(&id, &lease.token, &eval).await.unwrap();
    let (_, sum) = t.store().experiment_with_summary(&a.tenant.id, &id).await.unwrap();
    assert_eq!(sum.latest_eval.map(|v| v.step), Some(5));
    for with_summary in [true, false] {
        let (tenant, e, summary) = t
            .store()
            .authenticated_experiment(&a.key, &id, with_summary)
            .await
            .unwrap();
        assert_eq!((tenant, e.id.as_str()), (a.tenant.clone(), id.as_str()));
        let want = if with_summary { sum.clone() } else { Default::default() };
        assert_eq!(summary, want);
        for (key, exp) in [("coal_nope", id.as_str()), ("coal_nope", "exp_missing")] {
            let err = t.store().authenticated_experiment(key, exp, with_summary).await.unwrap_err();
            assert!(matches!(err, Error::Unauthenticated(_)), "{err:?}");
        }
        for (key, exp) in [(&b.key, id.as_str()), (&a.key, "exp_missing")] {
            let err = t.store().authenticated_experiment(key, exp, with_summary).await.unwrap_err();
            assert!(matches!(err, Error::NotFound(_)), "{err:?}");
        }
    }
    t.store().revoke_keys("a").await.unwrap();
    let err = t.store().authenticated_experiment(&a.key, &id, true).await.unwrap_err();
    assert!(matches!(err, Error::Unauthenticated(_)), "{err:?}");
}}
