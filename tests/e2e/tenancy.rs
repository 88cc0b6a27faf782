//! Tenant isolation (another tenant's experiment is NOT_FOUND everywhere), authentication and
//! quotas.

use coalition_proto::v1 as pb;
use coalition_server::client::Client;

use crate::helpers::*;

#[tokio::test]
async fn another_tenant_sees_nothing_and_a_missing_or_bad_key_is_unauthenticated() {
    let s = spawn_app().await;
    let a = s.client(&s.tenant("tenant-a", 1, 10)).await;
    let key_b = s.tenant("tenant-b", 1, 10);
    let b = s.client(&key_b).await;
    let e = a
        .create(create_req("a1", tiny_spec("secret", 2, 32, 0)))
        .await
        .unwrap();
    let id = e.id.clone();
    let mut raw = b.raw.clone();
    assert_eq!(client_code(b.get(&id).await).code(), tonic::Code::NotFound);
    assert_eq!(
        code(
            raw.cancel_experiment(pb::CancelExperimentRequest { id: id.clone() })
                .await
        ),
        tonic::Code::NotFound
    );
    assert_eq!(
        code(
            raw.watch_experiment(pb::WatchExperimentRequest {
                id: id.clone(),
                from_step: 0,
                keys: vec![]
            })
            .await
        ),
        tonic::Code::NotFound
    );
    assert_eq!(
        code(
            raw.download_policy(pb::DownloadPolicyRequest {
                id: id.clone(),
                offset: 0,
                ..Default::default()
            })
            .await
        ),
        tonic::Code::NotFound
    );
    assert_eq!(
        code(
            raw.get_metrics(pb::GetMetricsRequest {
                id: id.clone(),
                ..Default::default()
            })
            .await
        ),
        tonic::Code::NotFound
    );
    assert_eq!(
        code(
            raw.list_checkpoints(pb::ListCheckpointsRequest { id: id.clone() })
                .await
        ),
        tonic::Code::NotFound
    );
    let listed = raw
        .list_experiments(pb::ListExperimentsRequest::default())
        .await
        .unwrap()
        .into_inner();
    assert!(listed.experiments.is_empty());
    // A's experiment is untouched by B's attempts.
    assert_eq!(
        a.get(&id).await.unwrap().state,
        pb::ExperimentState::Queued as i32
    );
    // REST: 404 for B, 401 without a key.
    let rest = s
        .get(
            &format!("/api/v1/experiments/{id}"),
            &[("Authorization", &format!("Bearer {key_b}"))],
        )
        .await;
    assert_eq!(rest.status, 404);
    assert_eq!(rest.json()["error"]["code"], "not_found");
    assert_eq!(
        s.get(&format!("/api/v1/experiments/{id}"), &[])
            .await
            .status,
        401
    );
    // gRPC: no key and a bad key.
    let anon = Client::connect(&s.grpc, None).await.unwrap();
    assert_eq!(
        client_code(anon.get(&id).await).code(),
        tonic::Code::Unauthenticated
    );
    let bad = Client::connect(&s.grpc, Some("coal_not_a_key"))
        .await
        .unwrap();
    assert_eq!(
        client_code(bad.get(&id).await).code(),
        tonic::Code::Unauthenticated
    );
    assert_eq!(
        client_code(bad.create(create_req("x", tiny_spec("x", 1, 32, 0))).await).code(),
        tonic::Code::Unauthenticated
    );
    // An API key is not a worker token, and a wrong worker token is refused.
    let mut w = s.workers("coal_not_a_key").await;
    assert_eq!(
        code(
            w.lease(pb::LeaseRequest {
                worker_id: "evil".into()
            })
            .await
        ),
        tonic::Code::Unauthenticated
    );
}

/// `coalition tenant rotate-key` / `revoke-key NAME --json` against the running server's data
/// directory.
fn key_command(s: &TestServer, verb: &str, name: &str) -> (bool, serde_json::Value, String) {
    let out = std::process::Command::new(BIN)
        .args(["tenant", verb, name, "--json", "--data"])
        .arg(s.data())
        .output()
        .unwrap();
    let json = serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null);
    (
        out.status.success(),
        json,
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[tokio::test]
async fn a_rotated_key_replaces_every_earlier_one_and_a_revoked_tenant_is_refused() {
    let s = spawn_app().await;
    let old = s.tenant("rotating", 1, 10);
    let before = s.client(&old).await;
    let e = before
        .create(create_req("r1", tiny_spec("kept", 2, 32, 0)))
        .await
        .unwrap();
    let (ok, v, err) = key_command(&s, "rotate-key", "rotating");
    assert!(ok, "{err}");
    assert_eq!(v["revoked"], 1);
    let new = v["key"].as_str().unwrap().to_string();
    assert_ne!(new, old);
    // The running server refuses the old key on its next call and takes the new one, which
    // sees the tenant's experiments as before.
    assert_eq!(
        client_code(before.get(&e.id).await).code(),
        tonic::Code::Unauthenticated
    );
    let after = s.client(&new).await;
    assert_eq!(after.get(&e.id).await.unwrap().name, "kept");
    let rest = |key: &str| format!("Bearer {key}");
    let path = format!("/api/v1/experiments/{}", e.id);
    assert_eq!(
        s.get(&path, &[("Authorization", &rest(&old))]).await.status,
        401
    );
    assert_eq!(
        s.get(&path, &[("Authorization", &rest(&new))]).await.status,
        200
    );
    // Revoking locks the tenant out until the next rotation.
    let (ok, v, err) = key_command(&s, "revoke-key", "rotating");
    assert!(ok, "{err}");
    assert_eq!(v["revoked"], 1);
    assert_eq!(
        client_code(after.get(&e.id).await).code(),
        tonic::Code::Unauthenticated
    );
    let (ok, v, _) = key_command(&s, "rotate-key", "rotating");
    assert!(ok);
    assert_eq!(v["revoked"], 0, "nothing was live after the revoke");
    let again = s.client(v["key"].as_str().unwrap()).await;
    assert_eq!(again.get(&e.id).await.unwrap().name, "kept");
    // An unknown tenant is an error that names it, and changes nothing.
    let (ok, _, err) = key_command(&s, "revoke-key", "nobody");
    assert!(!ok);
    assert!(err.contains("tenant `nobody`"), "{err}");
}

#[tokio::test]
async fn a_full_queue_quota_answers_resource_exhausted() {
    let s = spawn_app().await;
    let c = s.client(&s.tenant("small", 1, 2)).await;
    c.create(create_req("1", tiny_spec("1", 1, 32, 0)))
        .await
        .unwrap();
    c.create(create_req("2", tiny_spec("2", 1, 32, 0)))
        .await
        .unwrap();
    let st = client_code(c.create(create_req("3", tiny_spec("3", 1, 32, 0))).await);
    assert_eq!(st.code(), tonic::Code::ResourceExhausted);
    assert!(
        st.message().contains("at most 2 queued"),
        "{}",
        st.message()
    );
    // Idempotent repeats still answer.
    c.create(create_req("1", tiny_spec("1", 1, 32, 0)))
        .await
        .unwrap();
}

#[tokio::test]
async fn health_and_reflection_answer_generic_grpc_tools() {
    use tonic_health::pb::health_check_response::ServingStatus;
    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
    let s = spawn_app().await;
    let ch = tonic::transport::Endpoint::from_shared(s.grpc.clone())
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(ch.clone());
    for service in ["coalition.v1.Experiments", "coalition.v1.Workers"] {
        let r = health
            .check(tonic_health::pb::HealthCheckRequest {
                service: service.into(),
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(r.status(), ServingStatus::Serving, "{service}");
    }
    let mut refl = ServerReflectionClient::new(ch);
    let req = tonic_reflection::pb::v1::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut resp = refl
        .server_reflection_info(tokio_stream::iter(vec![req]))
        .await
        .unwrap()
        .into_inner();
    let m = resp.message().await.unwrap().unwrap();
    let Some(MessageResponse::ListServicesResponse(l)) = m.message_response else {
        panic!("no service list: {m:?}");
    };
    let names: Vec<String> = l.service.into_iter().map(|s| s.name).collect();
    for want in [
        "coalition.v1.Experiments",
        "coalition.v1.Workers",
        "grpc.health.v1.Health",
    ] {
        assert!(
            names.iter().any(|n| n == want),
            "{want} missing from {names:?}"
        );
    }
}

/// Issue 13 (1): stock `grpcio-reflection` and many tools speak only
/// `grpc.reflection.v1alpha`; a v1-only server answered them UNIMPLEMENTED.
#[tokio::test]
async fn reflection_v1alpha_lists_services_and_resolves_symbols() {
    use tonic_reflection::pb::v1alpha::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1alpha::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1alpha::server_reflection_response::MessageResponse;
    let s = spawn_app().await;
    let ch = tonic::transport::Endpoint::from_shared(s.grpc.clone())
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut refl = ServerReflectionClient::new(ch);
    let reqs = vec![
        tonic_reflection::pb::v1alpha::ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::ListServices(String::new())),
        },
        tonic_reflection::pb::v1alpha::ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::FileContainingSymbol(
                "coalition.v1.Experiments".into(),
            )),
        },
    ];
    let mut resp = refl
        .server_reflection_info(tokio_stream::iter(reqs))
        .await
        .expect("v1alpha reflection must be served")
        .into_inner();
    let m = resp.message().await.unwrap().unwrap();
    let Some(MessageResponse::ListServicesResponse(l)) = m.message_response else {
        panic!("no service list: {m:?}");
    };
    let names: Vec<String> = l.service.into_iter().map(|s| s.name).collect();
    for want in [
        "coalition.v1.Experiments",
        "grpc.health.v1.Health",
        "grpc.reflection.v1.ServerReflection",
        "grpc.reflection.v1alpha.ServerReflection",
    ] {
        assert!(
            names.iter().any(|n| n == want),
            "{want} missing from {names:?}"
        );
    }
    let m = resp.message().await.unwrap().unwrap();
    let Some(MessageResponse::FileDescriptorResponse(f)) = m.message_response else {
        panic!("no file descriptor: {m:?}");
    };
    assert!(!f.file_descriptor_proto.is_empty());
}

/// Issue 13 (4): nothing limited how many WatchExperiment streams one tenant held open (each
/// cost the server a task and store queries on every change). Over the limit the call answers
/// RESOURCE_EXHAUSTED; other tenants are unaffected; a closed stream gives its slot back.
#[tokio::test]
async fn a_tenant_can_hold_only_its_limit_of_watch_streams() {
    let s = spawn_server(ServeOpts {
        extra: vec!["--max-watch-streams".into(), "2".into()],
        ..Default::default()
    })
    .await;
    let a = s.client(&s.tenant("wa", 1, 10)).await;
    let b = s.client(&s.tenant("wb", 1, 10)).await;
    let ea = a
        .create(create_req("a", tiny_spec("a", 1, 32, 0)))
        .await
        .unwrap();
    let eb = b
        .create(create_req("b", tiny_spec("b", 1, 32, 0)))
        .await
        .unwrap();
    let watch = |c: &coalition_server::client::Client, id: &str| {
        let mut raw = c.raw.clone();
        let req = pb::WatchExperimentRequest {
            id: id.to_string(),
            from_step: 0,
            keys: vec![],
        };
        async move { raw.watch_experiment(req).await.map(|r| r.into_inner()) }
    };
    let s1 = watch(&a, &ea.id).await.unwrap();
    let _s2 = watch(&a, &ea.id).await.unwrap();
    assert_eq!(
        code(watch(&a, &ea.id).await),
        tonic::Code::ResourceExhausted
    );
    let _other = watch(&b, &eb.id)
        .await
        .expect("another tenant still watches");
    drop(s1);
    // The server notices the closed stream and gives the slot back.
    let end = std::time::Instant::now() + std::time::Duration::from_secs(10);
    loop {
        match watch(&a, &ea.id).await {
            Ok(_) => break,
            Err(st) if st.code() == tonic::Code::ResourceExhausted => {
                assert!(std::time::Instant::now() < end, "slot never given back");
                tokio::time::sleep(std::time::Duration::from_millis(50)).await;
            }
            Err(st) => panic!("{st:?}"),
        }
    }
}

/// Issue 13 (8): bad query parameters were answered by axum as text/plain
/// (`?page_size=-1`, `abc`), not as the documented JSON error naming the parameter.
#[tokio::test]
async fn bad_rest_query_parameters_answer_the_documented_json_error() {
    let s = spawn_app().await;
    let key = s.tenant("rest", 1, 10);
    let c = s.client(&key).await;
    let e = c
        .create(create_req("r", tiny_spec("r", 1, 32, 0)))
        .await
        .unwrap();
    let auth = format!("Bearer {key}");
    let m = format!("/api/v1/experiments/{}/metrics", e.id);
    let cases = [
        ("/api/v1/experiments?page_size=-1".to_string(), "page_size"),
        ("/api/v1/experiments?page_size=abc".to_string(), "page_size"),
        (
            "/api/v1/experiments?page_size=99999999999".to_string(),
            "page_size",
        ),
        ("/api/v1/experiments?state=bogus".to_string(), "state"),
        (
            "/api/v1/experiments?page_token=zz".to_string(),
            "page_token",
        ),
        (format!("{m}?since_step=-3"), "since_step"),
        (format!("{m}?max_points=x"), "max_points"),
        (format!("{m}?max_points=1"), "max_points"),
    ];
    for (path, field) in cases {
        let r = s.get(&path, &[("Authorization", &auth)]).await;
        assert_eq!(r.status, 400, "{path}: {}", r.text());
        assert_eq!(
            r.header("content-type"),
            Some("application/json"),
            "{path}: {}",
            r.text()
        );
        let v = r.json();
        assert_eq!(v["error"]["code"], "invalid_argument", "{path}: {v}");
        assert!(
            v["error"]["message"]
                .as_str()
                .unwrap()
                .contains(&format!("`{field}`")),
            "{path}: {v}"
        );
    }
    // Good values still work.
    let ok = s
        .get(
            "/api/v1/experiments?page_size=5&state=queued",
            &[("Authorization", &auth)],
        )
        .await;
    assert_eq!(ok.status, 200, "{}", ok.text());
    assert_eq!(ok.json()["experiments"].as_array().unwrap().len(), 1);
    let ok = s
        .get(
            &format!("{m}?since_step=0&max_points=10"),
            &[("Authorization", &auth)],
        )
        .await;
    assert_eq!(ok.status, 200, "{}", ok.text());
}

/// Issue 13 (9): the HTML pages sent no Content-Security-Policy or X-Frame-Options.
#[tokio::test]
async fn dashboard_pages_forbid_framing_and_scripts() {
    let s = spawn_app().await;
    for path in ["/login", "/", "/healthz"] {
        let r = s.get(path, &[]).await;
        assert_eq!(r.header("x-frame-options"), Some("DENY"), "{path}");
        let csp = r.header("content-security-policy").unwrap_or_default();
        assert!(
            csp.contains("default-src 'none'") && csp.contains("frame-ancestors 'none'"),
            "{path}: {csp}"
        );
        assert_eq!(
            r.header("x-content-type-options"),
            Some("nosniff"),
            "{path}"
        );
    }
}

/// `--max-tenant-artifact-bytes`: once a tenant's stored artifacts reach it, new experiments
/// are refused (repeats still answer) until `DeleteExperiment` frees room; a delete removes
/// the experiment's rows and files, is refused while it runs and for another tenant.
#[tokio::test]
async fn the_artifact_quota_refuses_new_experiments_until_ended_ones_are_deleted() {
    let s = spawn_server(ServeOpts {
        workers: 1,
        extra: vec!["--max-tenant-artifact-bytes".into(), "1".into()],
        ..Default::default()
    })
    .await;
    let c = s.client(&s.tenant("full", 1, 10)).await;
    let other = s.client(&s.tenant("other", 1, 10)).await;
    let first = c
        .create(create_req("1", tiny_spec("1", 2, 32, 1)))
        .await
        .unwrap();
    // Running (or queued): not deletable yet.
    let st = client_code(c.delete(&first.id).await);
    assert_eq!(st.code(), tonic::Code::FailedPrecondition, "{st:?}");
    wait_succeeded(&c, &first.id, 120).await;
    let dir = s.data().join("artifacts").join(&first.id);
    assert!(dir.exists());
    let st = client_code(c.create(create_req("2", tiny_spec("2", 2, 32, 1))).await);
    assert_eq!(st.code(), tonic::Code::ResourceExhausted);
    assert!(
        st.message().contains("coalition delete"),
        "{}",
        st.message()
    );
    // The first create's repeat still answers with its experiment.
    let again = c
        .create(create_req("1", tiny_spec("1", 2, 32, 1)))
        .await
        .unwrap();
    assert_eq!(again.id, first.id);
    // Another tenant cannot delete it; its own tenant can, once.
    let st = client_code(other.delete(&first.id).await);
    assert_eq!(st.code(), tonic::Code::NotFound);
    let freed = c.delete(&first.id).await.unwrap();
    assert!(freed > 0);
    assert!(!dir.exists(), "the artifact files are removed");
    assert_eq!(
        client_code(c.get(&first.id).await).code(),
        tonic::Code::NotFound
    );
    assert_eq!(
        client_code(c.delete(&first.id).await).code(),
        tonic::Code::NotFound
    );
    c.create(create_req("2", tiny_spec("2", 2, 32, 1)))
        .await
        .unwrap();
}
