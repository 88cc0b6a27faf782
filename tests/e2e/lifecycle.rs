//! Submit → a worker process runs it → succeeded; metrics, artifacts, idempotency, paging, the
//! dashboard.

use std::collections::BTreeMap;

use coalition_proto::v1 as pb;

use crate::helpers::*;

#[tokio::test]
async fn a_submitted_experiment_runs_to_success_and_its_watch_history_and_series_agree() {
    let (s, key, c, e) = submitted_experiment().await;
    assert_eq!(e.state, pb::ExperimentState::Queued as i32);
    assert_eq!(e.budget_env_steps, 512);

    // Watch: state changes, metric points and checkpoints; the stream ends when it ends.
    let mut stream = c.watch(&e.id).await.unwrap();
    let (mut states, mut watched, mut ckpts) = (vec![], BTreeMap::new(), 0);
    let watch = async {
        while let Some(ev) = stream.message().await.unwrap() {
            match ev.event.unwrap() {
                pb::watch_event::Event::Experiment(x) => states.push(x.state),
                pb::watch_event::Event::Metrics(b) => {
                    for p in b.points {
                        watched.insert((p.key, p.step), p.value);
                    }
                }
                pb::watch_event::Event::Checkpoint(_) => ckpts += 1,
            }
        }
    };
    tokio::time::timeout(std::time::Duration::from_secs(120), watch)
        .await
        .expect("watch ended");
    assert_eq!(
        *states.last().unwrap(),
        pb::ExperimentState::Succeeded as i32,
        "{states:?}"
    );
    assert!(ckpts >= 2, "checkpoints and the policy were announced");

    let e = c.get(&e.id).await.unwrap();
    assert_eq!(
        e.state,
        pb::ExperimentState::Succeeded as i32,
        "{}",
        e.error
    );
    assert_eq!(e.env_steps, 512);
    assert!(e.has_policy);
    assert_eq!(e.attempt, 1);
    // The final evaluation is part of the experiment (gRPC and REST list agree).
    let ev = e.latest_eval.expect("final evaluation");
    assert_eq!(ev.step, 512);
    assert!(
        (0.0..=1.0).contains(&ev.completion_rate) && ev.mean_steps > 0.0,
        "{ev:?}"
    );

    // gRPC history == watch stream == REST series. (Regression: the watch once kept one step
    // cursor for all keys and dropped points of keys read before a concurrent commit.)
    let history = c.metrics(&e.id, &[]).await.unwrap();
    assert!(history.len() > 5, "several metric keys");
    let mut grpc = BTreeMap::new();
    for s in &history {
        for (st, v) in s.steps.iter().zip(&s.values) {
            grpc.insert((s.key.clone(), *st), *v);
        }
    }
    assert_eq!(grpc, watched);
    let auth = format!("Bearer {key}");
    let auth = auth.as_str();
    let rest = s
        .get(
            &format!("/api/v1/experiments/{}/metrics", e.id),
            &[("Authorization", auth)],
        )
        .await;
    assert_eq!(rest.status, 200);
    let mut over_rest = BTreeMap::new();
    for series in rest.json()["series"].as_array().unwrap() {
        let k = series["key"].as_str().unwrap().to_string();
        for (st, v) in series["steps"]
            .as_array()
            .unwrap()
            .iter()
            .zip(series["values"].as_array().unwrap())
        {
            over_rest.insert((k.clone(), st.as_u64().unwrap()), v.as_f64().unwrap());
        }
    }
    // Exactly equal: the server writes the shortest round-trip form and serde_json reads it
    // back exactly (`float_roundtrip`; its default parser may be one ulp off).
    assert_eq!(over_rest, grpc);
    let steps: Vec<u64> = history
        .iter()
        .find(|s| s.key == "losses/policy_loss")
        .unwrap()
        .steps
        .clone();
    assert_eq!(steps, (1..=8).map(|i| i * 64).collect::<Vec<_>>());

    let listed = s
        .get("/api/v1/experiments", &[("Authorization", auth)])
        .await
        .json();
    let row = &listed["experiments"][0]["latest_eval"];
    assert_eq!(row["step"].as_u64(), Some(512), "{row}");
    assert_eq!(row["completion_rate"].as_f64(), Some(ev.completion_rate));
}

/// The name every view must escape.
const HOSTILE_NAME: &str = "<script>alert('x')</script> & co";

type Submitted = (
    TestServer,
    String,
    coalition_server::client::Client,
    pb::Experiment,
);

/// A tenant's tiny experiment (8 iterations of 64 steps, a checkpoint every 3) just submitted
/// to a server with one supervised worker: the server, the tenant's key, its client and the
/// experiment as created.
async fn submitted_experiment() -> Submitted {
    let s = spawn_server(ServeOpts {
        workers: 1,
        ..Default::default()
    })
    .await;
    let key = s.tenant("alice", 2, 10);
    let c = s.client(&key).await;
    let e = c
        .create(create_req("r1", tiny_spec(HOSTILE_NAME, 8, 64, 3)))
        .await
        .unwrap();
    (s, key, c, e)
}

/// [`submitted_experiment`] run to success.
async fn finished_experiment() -> Submitted {
    let (s, key, c, e) = submitted_experiment().await;
    let e = wait_succeeded(&c, &e.id, 120).await;
    (s, key, c, e)
}

/// gRPC download, REST download (ranges, If-Range, resume) and the checkpoint list agree.
#[tokio::test]
async fn the_policy_downloads_over_grpc_and_rest_agree_and_resume_from_an_offset() {
    let (s, key, c, e) = finished_experiment().await;
    let auth = format!("Bearer {key}");
    let auth = auth.as_str();
    // The policy: gRPC download, REST download and the checkpoint list agree on the SHA-256,
    // and the file is safetensors.
    let listed = c.checkpoints(&e.id).await.unwrap();
    let policy = listed
        .iter()
        .find(|c| c.kind == pb::ArtifactKind::Policy as i32)
        .unwrap();
    assert!(
        listed
            .iter()
            .any(|c| c.kind == pb::ArtifactKind::Checkpoint as i32 && c.step == 192)
    );
    assert!(
        listed
            .iter()
            .any(|c| c.kind == pb::ArtifactKind::EvalPlot as i32 && c.step == 512)
    );
    let out = s.dir.path().join("policy.safetensors");
    let sha = c.download_policy(&e.id, &out).await.unwrap();
    let bytes = std::fs::read(&out).unwrap();
    assert_eq!(sha, policy.sha256);
    assert_eq!(sha256_hex(&bytes), policy.sha256);
    assert_eq!(bytes.len() as u64, policy.size_bytes);
    let st = safetensors::SafeTensors::deserialize(&bytes).expect("the policy is safetensors");
    assert!(!st.names().is_empty());
    let rest = s
        .get(
            &format!("/api/v1/experiments/{}/policy", e.id),
            &[("Authorization", auth)],
        )
        .await;
    assert_eq!(rest.status, 200);
    assert_eq!(rest.body, bytes);
    assert_eq!(rest.header("x-sha256"), Some(policy.sha256.as_str()));
    let part = s
        .get(
            &format!("/api/v1/experiments/{}/policy", e.id),
            &[("Authorization", auth), ("Range", "bytes=10-99")],
        )
        .await;
    assert_eq!(part.status, 206);
    assert_eq!(part.body, bytes[10..100].to_vec());
    assert_eq!(
        part.header("content-range").unwrap(),
        format!("bytes 10-99/{}", bytes.len())
    );
    // If-Range (issue 13, 9): the current ETag keeps the range; any other validator gets the
    // whole file with 200, as RFC 9110 says.
    let etag = format!("\"{}\"", policy.sha256);
    for (validator, status) in [
        (etag.as_str(), 206),
        ("\"0000\"", 200),
        ("Tue, 15 Dec 2026 05:00:00 GMT", 200),
    ] {
        let r = s
            .get(
                &format!("/api/v1/experiments/{}/policy", e.id),
                &[
                    ("Authorization", auth),
                    ("Range", "bytes=10-99"),
                    ("If-Range", validator),
                ],
            )
            .await;
        assert_eq!(r.status, status, "If-Range {validator}");
        let want = if status == 206 {
            &bytes[10..100]
        } else {
            &bytes[..]
        };
        assert_eq!(r.body, want.to_vec(), "If-Range {validator}");
    }
    // Resuming a download from an offset returns the rest.
    let mut tail = c
        .raw
        .clone()
        .download_policy(pb::DownloadPolicyRequest {
            id: e.id.clone(),
            offset: 100,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let mut got = vec![];
    while let Some(m) = tail.message().await.unwrap() {
        if let Some(pb::download_chunk::Chunk::Data(d)) = m.chunk {
            got.extend(d);
        }
    }
    assert_eq!(got, bytes[100..].to_vec());
}

/// The policy as ONNX (issue 10): made from the stored policy on the first request, the same
/// file over gRPC and REST, a bad format refused naming the field.
#[tokio::test]
async fn the_policy_downloads_as_onnx_over_grpc_and_rest() {
    let (s, key, c, e) = finished_experiment().await;
    let auth = format!("Bearer {key}");
    let out = s.dir.path().join("policy.onnx");
    let sha = c
        .download_policy_as(&e.id, &out, "onnx", "policy")
        .await
        .unwrap();
    let onnx = std::fs::read(&out).unwrap();
    assert_eq!(sha256_hex(&onnx), sha);
    // ModelProto field 1 (ir_version, varint) = 8, then the producer name.
    assert_eq!(&onnx[..2], &[0x08, 0x08]);
    assert!(onnx.windows(9).any(|w| w == b"coalition"));
    let rest = s
        .get(
            &format!("/api/v1/experiments/{}/policy?format=onnx", e.id),
            &[("Authorization", auth.as_str())],
        )
        .await;
    assert_eq!(rest.status, 200);
    assert_eq!(rest.body, onnx);
    assert_eq!(rest.header("x-sha256"), Some(sha.as_str()));
    assert!(
        rest.header("content-disposition")
            .unwrap()
            .ends_with("-policy.onnx\"")
    );
    let bad = s
        .get(
            &format!("/api/v1/experiments/{}/policy?format=pt", e.id),
            &[("Authorization", auth.as_str())],
        )
        .await;
    assert_eq!(bad.status, 400);
    assert!(String::from_utf8_lossy(&bad.body).contains("format"));
    let err = c
        .download_policy_as(&e.id, &s.dir.path().join("x"), "pt", "policy")
        .await
        .unwrap_err();
    assert!(err.to_string().contains("format"), "{err}");
}

/// The dashboard's login, pages and their escaping.
#[tokio::test]
async fn the_dashboard_logs_in_with_an_http_only_cookie_and_escapes_names() {
    let (s, key, _, e) = finished_experiment().await;
    // Dashboard: login sets an HttpOnly cookie; the name is escaped.
    let login = http(
        &s.http,
        "POST",
        "/login",
        &[("Content-Type", "application/x-www-form-urlencoded")],
        format!("key={key}").as_bytes(),
    )
    .await;
    assert_eq!(login.status, 303);
    let cookie = login.header("set-cookie").unwrap().to_string();
    assert!(cookie.contains("HttpOnly"), "{cookie}");
    let cookie = cookie.split(';').next().unwrap().to_string();
    let page = s
        .get(&format!("/experiments/{}", e.id), &[("Cookie", &cookie)])
        .await;
    assert_eq!(page.status, 200);
    let html = page.text();
    assert!(html.contains("&lt;script&gt;alert(&#39;x&#39;)&lt;/script&gt; &amp; co"));
    assert!(!html.contains("<script>"));
    assert!(html.contains("<svg"), "learning curves");
    assert!(html.contains("eval.svg"), "the latest evaluation path plot");
    assert!(
        html.contains("download policy"),
        "a finished run's policy link"
    );
    assert!(html.contains("/policy?format=onnx"), "and its ONNX link");
    let plot = s
        .get(
            &format!("/experiments/{}/eval.svg", e.id),
            &[("Cookie", &cookie)],
        )
        .await;
    assert_eq!(plot.status, 200);
    assert_eq!(plot.header("content-type"), Some("image/svg+xml"));
    assert!(plot.text().trim_start().starts_with("<svg") || plot.text().starts_with("<?xml"));
    let index = s.get("/", &[("Cookie", &cookie)]).await;
    assert!(index.text().contains(&e.id));
    // Without the cookie: the login form, and a key in the URL is not accepted.
    let anon = s.get(&format!("/?key={key}"), &[]).await;
    assert_eq!(anon.status, 303);
    let bad = http(
        &s.http,
        "POST",
        "/login",
        &[("Content-Type", "application/x-www-form-urlencoded")],
        b"key=nope",
    )
    .await;
    assert_eq!(bad.status, 401);
}

/// Health, Prometheus counters by route and code, OpenAPI, down-sampled series.
#[tokio::test]
async fn ops_endpoints_count_every_call_and_downsample_series() {
    let (s, key, c, e) = finished_experiment().await;
    let auth = format!("Bearer {key}");
    let auth = auth.as_str();
    // Ops endpoints. Every call is counted by route and status code (one layer around both
    // gRPC services), a refused one too.
    assert_eq!(
        client_code(c.get("exp_0000000000000000").await).code(),
        tonic::Code::NotFound
    );
    assert_eq!(s.get("/healthz", &[]).await.status, 200);
    let prom = s.get("/metrics", &[]).await.text();
    assert!(
        prom.contains(
            "coalition_requests_total{api=\"grpc\",route=\"Experiments/GetExperiment\",code=\"NotFound\"} 1"
        ),
        "{prom}"
    );
    assert!(prom.contains("route=\"Experiments/GetExperiment\",code=\"Ok\""));
    assert!(prom.contains("coalition_queue_depth 0"), "{prom}");
    assert!(prom.contains("coalition_experiments{state=\"succeeded\"} 1"));
    assert!(prom.contains("route=\"Workers/ReportMetrics\""));
    assert!(prom.contains("coalition_workers 1"));
    let openapi = s.get("/openapi.json", &[]).await.json();
    assert_eq!(openapi["openapi"], "3.1.0");
    let down = s
        .get(
            &format!(
                "/api/v1/experiments/{}/metrics?keys=losses/policy_loss&max_points=4",
                e.id
            ),
            &[("Authorization", auth)],
        )
        .await
        .json();
    let n = down["series"][0]["steps"].as_array().unwrap().len();
    assert!((2..=4).contains(&n), "{n}");
}

#[tokio::test]
async fn create_is_idempotent_and_listing_pages_through_everything() {
    let s = spawn_app().await;
    let key = s.tenant("bob", 1, 100);
    let c = s.client(&key).await;
    let a = c
        .create(create_req("same", tiny_spec("one", 2, 32, 0)))
        .await
        .unwrap();
    let b = c
        .create(create_req("same", tiny_spec("two", 3, 32, 0)))
        .await
        .unwrap();
    assert_eq!(a.id, b.id);
    assert_eq!(b.name, "one", "a repeat returns the first result");
    let mut ids = vec![a.id.clone()];
    for i in 0..24 {
        ids.push(
            c.create(create_req(&format!("r{i}"), tiny_spec("x", 1, 32, 0)))
                .await
                .unwrap()
                .id,
        );
    }
    let mut seen = vec![];
    let mut token = String::new();
    let mut pages = 0;
    loop {
        let p = c
            .raw
            .clone()
            .list_experiments(pb::ListExperimentsRequest {
                page_size: 10,
                page_token: token.clone(),
                state: pb::ExperimentState::Queued as i32,
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        pages += 1;
        seen.extend(p.experiments.into_iter().map(|e| e.id));
        if p.next_page_token.is_empty() {
            break;
        }
        token = p.next_page_token;
    }
    assert_eq!(pages, 3);
    ids.reverse();
    assert_eq!(seen, ids, "newest first, each once");
    // The effective spec shows every default filled in.
    let e = c.get(&a.id).await.unwrap();
    let spec = e.spec.unwrap();
    assert_eq!(spec.beta, Some(0.1));
    assert_eq!(spec.env.unwrap().reward.unwrap().uav_step, Some(-0.6));
}

/// Issue 13 (6): on an experiment with history the watch started with metric points, not with
/// the experiment that `experiments.proto` says is sent first.
#[tokio::test]
async fn a_watch_on_an_experiment_with_history_sends_the_experiment_first() {
    let s = spawn_app().await;
    let c = s.client(&s.tenant("order", 1, 10)).await;
    let e = c
        .create(create_req("o", tiny_spec("o", 1, 32, 0)))
        .await
        .unwrap();
    // A worker (this test, with the worker token) leases it and reports some history.
    let (mut w, job) = s.lease("w-order").await;
    assert_eq!(job.experiment_id, e.id);
    let points = (1..=5)
        .map(|i| pb::MetricPoint {
            key: "charts/episodic_return".into(),
            step: i * 10,
            value: i as f64,
        })
        .collect();
    w.report_metrics(pb::ReportMetricsRequest {
        experiment_id: e.id.clone(),
        lease_token: job.lease_token.clone(),
        points,
    })
    .await
    .unwrap();
    let mut stream = c.watch(&e.id).await.unwrap();
    let first = stream.message().await.unwrap().unwrap();
    match first.event {
        Some(pb::watch_event::Event::Experiment(x)) => {
            assert_eq!(x.id, e.id);
            assert_eq!(x.state(), pb::ExperimentState::Running);
        }
        other => panic!("the first event must be the experiment, got {other:?}"),
    }
    let second = stream.message().await.unwrap().unwrap();
    match second.event {
        Some(pb::watch_event::Event::Metrics(b)) => assert_eq!(b.points.len(), 5),
        other => panic!("then the history, got {other:?}"),
    }
}

/// Issue 13 (9): ±inf metric values were `null` over REST (serde_json's rendering) but `inf`
/// over gRPC; REST now sends the strings "Infinity" / "-Infinity".
#[tokio::test]
async fn infinite_metric_values_are_the_same_over_rest_and_grpc() {
    let s = spawn_app().await;
    let key = s.tenant("inf", 1, 10);
    let c = s.client(&key).await;
    let e = c
        .create(create_req("i", tiny_spec("i", 1, 32, 0)))
        .await
        .unwrap();
    let (mut w, job) = s.lease("w-inf").await;
    let values = [f64::INFINITY, f64::NEG_INFINITY, 1.5];
    w.report_metrics(pb::ReportMetricsRequest {
        experiment_id: e.id.clone(),
        lease_token: job.lease_token,
        points: values
            .iter()
            .enumerate()
            .map(|(i, &value)| pb::MetricPoint {
                key: "losses/x".into(),
                step: i as u64,
                value,
            })
            .collect(),
    })
    .await
    .unwrap();
    let g = c.metrics(&e.id, &["losses/x".into()]).await.unwrap();
    assert_eq!(g[0].values, values.to_vec());
    let r = s
        .get(
            &format!("/api/v1/experiments/{}/metrics?keys=losses/x", e.id),
            &[("Authorization", &format!("Bearer {key}"))],
        )
        .await;
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(
        r.json()["series"][0]["values"],
        serde_json::json!(["Infinity", "-Infinity", 1.5])
    );
}

/// `--keep-checkpoints 2`: of a run checkpointing every iteration, the two newest stay —
/// rows and files — and the policy is kept.
#[tokio::test]
async fn only_the_newest_checkpoints_are_kept() {
    let s = spawn_server(ServeOpts {
        workers: 1,
        extra: vec!["--keep-checkpoints".into(), "2".into()],
        ..Default::default()
    })
    .await;
    let key = s.tenant("keep", 1, 10);
    let c = s.client(&key).await;
    let e = c
        .create(create_req("keep", tiny_spec("keep", 8, 64, 1)))
        .await
        .unwrap();
    let e = wait_succeeded(&c, &e.id, 120).await;
    let listed = c.checkpoints(&e.id).await.unwrap();
    let steps: Vec<u64> = listed
        .iter()
        .filter(|c| c.kind == pb::ArtifactKind::Checkpoint as i32)
        .map(|c| c.step)
        .collect();
    assert_eq!(steps, vec![448, 512], "{listed:?}");
    assert!(
        listed
            .iter()
            .any(|c| c.kind == pb::ArtifactKind::Policy as i32)
    );
    let files: Vec<String> = std::fs::read_dir(s.data().join("artifacts").join(&e.id))
        .unwrap()
        .map(|f| f.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("checkpoint-"))
        .collect();
    assert_eq!(files.len(), 2, "{files:?}");
}
