//! Metric ingest and queries, and artifact uploads.

use coalition_server::error::Error;
use coalition_server::store::artifacts::Upload;
use coalition_server::store::{Backend, MetricPoint, sha256_hex};

use super::*;

fn pts(
    key: &str,
    steps: impl IntoIterator<Item = u64>,
    f: impl Fn(u64) -> f64,
) -> Vec<MetricPoint> {
    steps
        .into_iter()
        .map(|s| MetricPoint {
            key: key.into(),
            step: s,
            value: f(s),
        })
        .collect()
}

store_test! {
async fn a_resumed_run_overwrites_points_instead_of_duplicating_them(t) {
    let a = tenant(&t, "a", 1, 10).await;
    let id = submit(&t, &a, "1", 0).await;
    let l = t.queue.claim("w").await.unwrap().unwrap();
    t.store()
        .report_metrics(&id, &l.token, &pts("r", 1..=10, |s| s as f64))
        .await
        .unwrap();
    t.store()
        .report_metrics(&id, &l.token, &pts("r", 6..=12, |s| -(s as f64)))
        .await
        .unwrap();
    let s = t.store().series(&id, &["r".into()], 0, None).await.unwrap();
    let steps: Vec<u64> = s[0].points.iter().map(|p| p.0).collect();
    assert_eq!(steps, (1..=12).collect::<Vec<_>>());
    assert_eq!(s[0].points[9], (10, -10.0));
    assert_eq!(s[0].points[4], (5, 5.0));
    let ranged = t.store().series(&id, &[], 3, Some(4)).await.unwrap();
    assert_eq!(ranged[0].points, vec![(3, 3.0), (4, 4.0)]);
    assert_eq!(
        t.store().metric_keys(&id).await.unwrap(),
        vec!["r".to_string()]
    );
    let nan = t
        .store()
        .report_metrics(&id, &l.token, &pts("r", [1], |_| f64::NAN))
        .await;
    assert!(
        matches!(nan, Err(Error::InvalidArgument { ref field, .. }) if field == "points[0].value")
    );
}}

// Issue 14: PostgreSQL keeps each call's points of a key as one chunk, and a call reaching
// into stored chunks merges them. Many calls, then a replay across four of them and points
// inside and past stored ones, read back as one point per step with the latest values.
store_test! {
async fn a_replay_across_many_calls_keeps_one_point_per_step(t) {
    let a = tenant(&t, "a", 1, 10).await;
    let id = submit(&t, &a, "1", 0).await;
    let l = t.queue.claim("w").await.unwrap().unwrap();
    let store = t.store();
    for call in 0..10u64 {
        let steps = call * 10..call * 10 + 10;
        let mut batch = pts("a", steps.clone(), |s| s as f64);
        batch.extend(pts("b", steps, |s| 1000.0 + s as f64));
        store.report_metrics(&id, &l.token, &batch).await.unwrap();
    }
    store.report_metrics(&id, &l.token, &pts("a", 35..65, |s| -(s as f64))).await.unwrap();
    store.report_metrics(&id, &l.token, &pts("b", [55, 2000], |_| 7.0)).await.unwrap();
    let want_a: Vec<(u64, f64)> = (0..100)
        .map(|s| (s, if (35..65).contains(&s) { -(s as f64) } else { s as f64 }))
        .collect();
    let mut want_b: Vec<(u64, f64)> =
        (0..100).map(|s| (s, if s == 55 { 7.0 } else { 1000.0 + s as f64 })).collect();
    want_b.push((2000, 7.0));
    let all = store.series(&id, &[], 0, None).await.unwrap();
    assert_eq!((all[0].key.as_str(), all[1].key.as_str()), ("a", "b"));
    assert_eq!(all[0].points, want_a);
    assert_eq!(all[1].points, want_b);
    let ranged = store.series(&id, &["a".into()], 33, Some(66)).await.unwrap();
    assert_eq!(ranged[0].points, want_a[33..=66]);
    assert_eq!(store.metric_keys(&id).await.unwrap(), vec!["a", "b"]);
    // Down-sampled from step 20: every point kept is stored, and the extremes survive.
    let d = store.series_downsampled(&id, &["a".into()], 20, 10).await.unwrap();
    assert!(d[0].points.len() <= 10 && d[0].points.len() >= 2, "{:?}", d[0].points);
    assert!(d[0].points.iter().all(|p| want_a[20..].contains(p)), "{:?}", d[0].points);
    assert!(d[0].points.contains(&(64, -64.0)) && d[0].points.contains(&(99, 99.0)));
    let whole = store.series_downsampled(&id, &["b".into()], 50, 1000).await.unwrap();
    assert_eq!(whole[0].points, want_b[50..]);
}}

// Issue 14: both backends store every f64 exactly (PostgreSQL's points travel as binary
// arrays), keep ±inf, and keep the last of a point repeated in one batch.
store_test! {
async fn values_are_stored_exactly_with_infinities_and_the_last_repeat(t) {
    let a = tenant(&t, "a", 1, 10).await;
    let id = submit(&t, &a, "1", 0).await;
    let l = t.queue.claim("w").await.unwrap().unwrap();
    let values = [0.1, -0.0, 1e-300, 5e-324, f64::MAX, 1.0 / 3.0, f64::INFINITY, f64::NEG_INFINITY];
    let mut batch = pts("v", 1..=values.len() as u64, |s| values[s as usize - 1]);
    batch.extend(pts("v", [2], |_| 42.0));
    t.store().report_metrics(&id, &l.token, &batch).await.unwrap();
    let s = t.store().series(&id, &["v".into()], 0, None).await.unwrap();
    let got: Vec<u64> = s[0].points.iter().map(|p| p.1.to_bits()).collect();
    let mut want: Vec<u64> = values.iter().map(|v| v.to_bits()).collect();
    want[1] = 42.0f64.to_bits();
    assert_eq!(got, want);
}}

// PostgreSQL's metric_chunks has no foreign key (migrations/postgres/20261218000001_…): the
// ingest statement's own lease check keeps points of a stale lease out, and the delete trigger
// removes an experiment's points with it.
store_test! {
async fn a_stale_lease_stores_no_points_and_a_delete_removes_them(t) {
    let a = tenant(&t, "a", 1, 10).await;
    let id = submit(&t, &a, "1", 0).await;
    let l = t.queue.claim("w").await.unwrap().unwrap();
    t.store().report_metrics(&id, &l.token, &pts("r", 1..=3, |s| s as f64)).await.unwrap();
    t.queue.fail(&id, &l.token, "boom", false).await.unwrap();
    assert_lease_lost(t.store().report_metrics(&id, &l.token, &pts("r", 4..=5, |s| s as f64)).await);
    let count = || {
        sqlx::query_scalar::<_, i64>(match t.store().backend() {
            Backend::Sqlite => "SELECT COUNT(*) FROM metric_points",
            Backend::Postgres => "SELECT COALESCE(SUM(cardinality(steps)), 0) FROM metric_chunks",
        })
        .fetch_one(t.store().pool())
    };
    assert_eq!(count().await.unwrap(), 3);
    t.store().delete_experiment(&a, &id).await.unwrap();
    assert_eq!(count().await.unwrap(), 0);
}}

store_test! {
async fn the_latest_evaluation_is_the_last_step_with_all_three_eval_keys(t) {
    use coalition_server::store::Evaluation;
    let a = tenant(&t, "a", 1, 10).await;
    let id = submit(&t, &a, "1", 0).await;
    let l = t.queue.claim("w").await.unwrap().unwrap();
    // The evaluation list views and GetExperiment show: the summary's.
    let store = t.store();
    let latest = |id: String| async move {
        let mut sums = store.summaries(std::slice::from_ref(&id)).await.unwrap();
        sums.remove(&id).unwrap().latest_eval
    };
    assert_eq!(latest(id.clone()).await, None);
    let mut batch = pts("charts/episodic_return", 1..=30, |s| s as f64);
    for (k, f) in [
        ("eval/completion_rate", 0.01),
        ("eval/episodic_return", 1.0),
        ("eval/episodic_length", 10.0),
    ] {
        batch.extend(pts(k, [10, 20], move |s| s as f64 * f));
    }
    t.store()
        .report_metrics(&id, &l.token, &batch)
        .await
        .unwrap();
    assert_eq!(
        latest(id.clone()).await,
        Some(Evaluation {
            step: 20,
            completion_rate: 0.2,
            mean_return: 20.0,
            mean_steps: 200.0
        })
    );
    // A half-written evaluation (one key at a later step) is not taken for one.
    t.store()
        .report_metrics(&id, &l.token, &pts("eval/completion_rate", [30], |_| 1.0))
        .await
        .unwrap();
    assert_eq!(latest(id.clone()).await, None);
    // Several experiments' summaries at once, in one statement.
    let b = tenant(&t, "b", 1, 10).await;
    let other = submit(&t, &b, "2", 0).await;
    let l2 = t.queue.claim("w2").await.unwrap().unwrap();
    let mut batch = vec![];
    for k in [
        "eval/completion_rate",
        "eval/episodic_return",
        "eval/episodic_length",
    ] {
        batch.extend(pts(k, [5], |_| 0.5));
    }
    t.store()
        .report_metrics(&other, &l2.token, &batch)
        .await
        .unwrap();
    let sums = t
        .store()
        .summaries(&[id.clone(), other.clone(), "exp_missing".into()])
        .await
        .unwrap();
    assert_eq!(sums.len(), 2);
    assert_eq!(sums[&id].latest_eval, None, "half-written evaluation");
    assert_eq!(
        sums[&other].latest_eval,
        Some(Evaluation {
            step: 5,
            completion_rate: 0.5,
            mean_return: 0.5,
            mean_steps: 0.5
        })
    );
    assert_eq!(sums[&other].checkpoint_step, None);
    assert!(!sums[&other].has_policy);
    // The steps the metric stream has reached (its throughput points), ahead of heartbeats.
    assert_eq!(sums[&other].reported_steps, None);
    t.store()
        .report_metrics(&other, &l2.token, &pts("charts/SPS", [256, 512], |_| 900.0))
        .await
        .unwrap();
    let sums = t
        .store()
        .summaries(std::slice::from_ref(&other))
        .await
        .unwrap();
    assert_eq!(sums[&other].reported_steps, Some(512));
    // GetExperiment and list pages read the same summary with their rows.
    let (e, sum) = t.store().experiment_with_summary(&b, &other).await.unwrap();
    assert_eq!((e.id.as_str(), &sum), (other.as_str(), &sums[&other]));
    let page = t.store().list_experiments(&b, None, 10, None).await.unwrap();
    assert_eq!(page.summaries, vec![sums[&other].clone()]);
    let page = t.store().list_experiments(&a, None, 10, None).await.unwrap();
    assert_eq!(page.summaries[0].latest_eval, None, "half-written evaluation");
}}

store_test! {
async fn downsampling_keeps_the_extremes_and_the_point_budget(t) {
    let a = tenant(&t, "a", 1, 10).await;
    let id = submit(&t, &a, "1", 0).await;
    let l = t.queue.claim("w").await.unwrap().unwrap();
    let mut p = pts("r", 0..20_000, |s| (s % 100) as f64);
    p[12_345].value = 1e6;
    p[777].value = -1e6;
    for c in p.chunks(5_000) {
        t.store().report_metrics(&id, &l.token, c).await.unwrap();
    }
    let s = t
        .store()
        .series_downsampled(&id, &["r".into()], 0, 200)
        .await
        .unwrap();
    let pts = &s[0].points;
    assert!(pts.len() <= 200 && pts.len() >= 150, "{}", pts.len());
    assert!(pts.contains(&(12_345, 1e6)));
    assert!(pts.contains(&(777, -1e6)));
    assert!(pts.windows(2).all(|w| w[0].0 < w[1].0), "ascending steps");
    let short = t
        .store()
        .series_downsampled(&id, &["r".into()], 19_990, 200)
        .await
        .unwrap();
    assert_eq!(short[0].points.len(), 10, "short series are returned whole");
}}

store_test! {
async fn an_interrupted_mismatched_or_over_quota_upload_leaves_nothing_behind(t) {
    // Uploads go to this store's own directory under tmp/.
    let tmp = t.store().tmp_dir().to_path_buf();
    assert!(tmp.starts_with(t.store().artifact_root().join("tmp")));
    let count = || std::fs::read_dir(&tmp).unwrap().count();
    let data = b"hello world".to_vec();
    let sha = sha256_hex(&data);
    // Interrupted: dropped half-way.
    let mut up = Upload::begin(t.store(), data.len() as u64, &sha, 1024).unwrap();
    up.write(&data[..4]).unwrap();
    assert_eq!(count(), 1);
    drop(up);
    assert_eq!(count(), 0);
    // Short.
    let mut up = Upload::begin(t.store(), data.len() as u64, &sha, 1024).unwrap();
    up.write(&data[..4]).unwrap();
    assert!(up.finish().is_err());
    assert_eq!(count(), 0);
    // Wrong hash.
    let mut up = Upload::begin(t.store(), data.len() as u64, &sha256_hex(b"x"), 1024).unwrap();
    up.write(&data).unwrap();
    assert!(
        matches!(up.finish(), Err(Error::InvalidArgument { ref field, .. }) if field == "sha256")
    );
    assert_eq!(count(), 0);
    // Oversized.
    assert!(matches!(
        Upload::begin(t.store(), 4096, &sha, 1024),
        Err(Error::ResourceExhausted(_))
    ));
    // Good, and stored as a dataset.
    let a = tenant(&t, "a", 1, 10).await;
    let mut up = Upload::begin(t.store(), data.len() as u64, &sha, 1024).unwrap();
    up.write(&data).unwrap();
    let quota = data.len() as u64 + 10;
    let d = t
        .store()
        .store_dataset(&a, "demo", "layout", up.finish().unwrap(), quota)
        .await
        .unwrap();
    assert_eq!(count(), 0);
    assert_eq!(
        std::fs::read(t.store().artifact_path(&d.path)).unwrap(),
        data
    );
    assert_eq!(d.sha256, sha);
    assert_eq!(
        t.store().dataset_bytes(&a).await.unwrap(),
        data.len() as u64
    );
    // A second one would go over the tenant's quota: refused, and its file is not kept.
    let mut up = Upload::begin(t.store(), data.len() as u64, &sha, 1024).unwrap();
    up.write(&data).unwrap();
    let over = t
        .store()
        .store_dataset(&a, "again", "layout", up.finish().unwrap(), quota)
        .await;
    assert!(matches!(over, Err(Error::ResourceExhausted(_))), "{over:?}");
    assert_eq!(t.store().datasets(&a).await.unwrap().len(), 1);
    assert_eq!(
        std::fs::read_dir(t.store().artifact_path("datasets"))
            .unwrap()
            .count(),
        1,
        "the refused file is removed"
    );
}}

store_test! {
async fn series_gives_one_series_per_key_in_the_callers_order(t) {
    let a = tenant(&t, "a", 1, 10).await;
    let id = submit(&t, &a, "1", 0).await;
    let l = t.queue.claim("w").await.unwrap().unwrap();
    let mut batch = pts("b/late", [10, 20], |s| s as f64);
    batch.extend(pts("a/early", [1, 2, 3], |s| -(s as f64)));
    batch.extend(pts("c", 1..=30, |s| s as f64 / 2.0));
    t.store().report_metrics(&id, &l.token, &batch).await.unwrap();

    // Every key, sorted; one with no point in the range is there, empty.
    let all = t.store().series(&id, &[], 2, Some(9)).await.unwrap();
    let keys: Vec<&str> = all.iter().map(|s| s.key.as_str()).collect();
    assert_eq!(keys, ["a/early", "b/late", "c"]);
    assert_eq!(all[0].points, vec![(2, -2.0), (3, -3.0)]);
    assert!(all[1].points.is_empty());
    assert_eq!(all[2].points.len(), 8);

    // Named keys: the caller's order, a repeat repeated, an unknown key empty.
    let named: Vec<String> = ["c", "nope", "b/late", "c"].map(String::from).to_vec();
    let got = t.store().series(&id, &named, 15, None).await.unwrap();
    let keys: Vec<&str> = got.iter().map(|s| s.key.as_str()).collect();
    assert_eq!(keys, ["c", "nope", "b/late", "c"]);
    assert_eq!(got[0].points.first(), Some(&(15, 7.5)));
    assert_eq!(got[0].points.len(), 16);
    assert!(got[1].points.is_empty());
    assert_eq!(got[2].points, vec![(20, 20.0)]);
    assert_eq!(got[3], got[0]);

    // More keys than one statement takes: read in one transaction, the same answer.
    let mut many: Vec<String> = (0..450).map(|i| format!("k{i:03}")).collect();
    many.insert(300, "c".into());
    many.insert(7, "a/early".into());
    let got = t.store().series(&id, &many, 0, None).await.unwrap();
    assert_eq!(got.len(), 452);
    assert!(got.iter().zip(&many).all(|(s, k)| &s.key == k));
    assert_eq!(got[7].points.len(), 3);
    assert_eq!(got[301].points.len(), 30);
    assert_eq!(got.iter().filter(|s| !s.points.is_empty()).count(), 2);

    // An experiment without points: no series at all, or the named ones empty.
    let other = submit(&t, &a, "2", 0).await;
    assert!(t.store().series(&other, &[], 0, None).await.unwrap().is_empty());
    let empty = t.store().series(&other, &named[..1], 0, None).await.unwrap();
    assert_eq!(empty, vec![coalition_server::store::Series { key: "c".into(), points: vec![] }]);
}}

// Series are read back as text on both backends (one row per key, not per point): every
// finite f64 and ±inf must come back with its bits, whatever they are. (Not −0: SQLite stores
// an integral REAL as an integer, and −0 has always read back as +0 there.)
store_test! {
async fn random_bit_patterns_come_back_bit_for_bit(t) {
    let a = tenant(&t, "a", 1, 10).await;
    let id = submit(&t, &a, "1", 0).await;
    let l = t.queue.claim("w").await.unwrap().unwrap();
    let mut values = vec![
        0.0, 42.0, 1e20, 0.1, 1.0 / 3.0, f64::MIN_POSITIVE, 5e-324, -5e-324, f64::MAX,
        f64::MIN, f64::EPSILON, f64::INFINITY, f64::NEG_INFINITY, 9_007_199_254_740_993.0,
    ];
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    while values.len() < 20_000 {
        // xorshift64*: every exponent and mantissa, subnormals included.
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        let v = f64::from_bits(x.wrapping_mul(0x2545_F491_4F6C_DD1D));
        if !v.is_nan() && v != 0.0 {
            values.push(v);
        }
    }
    for (i, chunk) in values.chunks(1_000).enumerate() {
        let first = (i * 1_000) as u64;
        let batch = pts("v", first..first + chunk.len() as u64, |s| chunk[(s - first) as usize]);
        t.store().report_metrics(&id, &l.token, &batch).await.unwrap();
    }
    let s = t.store().series(&id, &["v".into()], 0, None).await.unwrap();
    assert_eq!(s[0].points.len(), values.len());
    for ((step, got), want) in s[0].points.iter().zip(&values) {
        assert_eq!(got.to_bits(), want.to_bits(), "step {step}: {got:e} for {want:e}");
    }
}}

// Issue 14: a PostgreSQL database written before metric chunks (a row per point) keeps every
// point, with its value, through the migration that moves them into chunks of 1,000 steps.
#[tokio::test]
async fn points_stored_as_rows_move_into_chunks_with_their_values() {
    use coalition_server::store::{ManualClock, StoreLocation};
    use sqlx::Connection;
    let Some(admin) = postgres_admin_url() else {
        return;
    };
    let url = fresh_postgres_database(&admin).await;
    {
        let mut conn = sqlx::PgConnection::connect(&url).await.unwrap();
        let before_chunks = 20261218000001;
        sqlx::migrate!("../migrations/postgres")
            .run_to(before_chunks, &mut conn)
            .await
            .unwrap();
        for sql in [
            "INSERT INTO metric_points SELECT 'e1', 'a', g, g * 0.5 FROM generate_series(1, 2500) g",
            "INSERT INTO metric_points VALUES ('e1', 'b', 7, 'Infinity'), ('e1', 'b', 3, 1),
                                              ('e2', 'a', 5, -1)",
        ] {
            sqlx::query(sql).execute(&mut conn).await.unwrap();
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let at = StoreLocation {
        data_dir: dir.path().to_path_buf(),
        database: Some(url),
        artifacts: None,
    };
    let store = Store::open_at(&at, Arc::new(ManualClock::new(0)))
        .await
        .unwrap();
    let e1 = store.series("e1", &[], 0, None).await.unwrap();
    let a: Vec<(u64, f64)> = (1..=2500).map(|s| (s, s as f64 * 0.5)).collect();
    assert_eq!(e1[0].points, a);
    assert_eq!(e1[1].points, vec![(3, 1.0), (7, f64::INFINITY)]);
    let e2 = store.series("e2", &[], 0, None).await.unwrap();
    assert_eq!(e2[0].points, vec![(5, -1.0)]);
    let sizes: Vec<i32> = sqlx::query_scalar(
        "SELECT cardinality(steps) FROM metric_chunks
         WHERE experiment_id = 'e1' AND key = 'a' ORDER BY last_step",
    )
    .fetch_all(store.pool())
    .await
    .unwrap();
    assert_eq!(sizes, vec![1000, 1000, 500]);
}
