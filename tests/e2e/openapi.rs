//! The REST API's real answers against its own `/openapi.json`: every route, its success and
//! its error answers, checked by a small JSON-Schema validator (the subset the document uses:
//! `$ref`, `type`, `enum`, `properties`, `required`, `additionalProperties: false`, `items`,
//! `oneOf`), strict about undocumented fields. Also the ETag / `If-None-Match` round trip.

use serde_json::Value;

use crate::helpers::*;

/// Resolves a local `$ref` (`#/components/...`).
fn resolve<'a>(doc: &'a Value, v: &'a Value) -> &'a Value {
    match v.get("$ref").and_then(Value::as_str) {
        Some(r) => {
            let p = r.strip_prefix('#').expect("local $ref");
            resolve(
                doc,
                doc.pointer(p)
                    .unwrap_or_else(|| panic!("dangling $ref {r}")),
            )
        }
        None => v,
    }
}

fn type_matches(t: &str, v: &Value) -> bool {
    match t {
        "null" => v.is_null(),
        "boolean" => v.is_boolean(),
        "integer" => v.is_i64() || v.is_u64(),
        "number" => v.is_number(),
        "string" => v.is_string(),
        "array" => v.is_array(),
        "object" => v.is_object(),
        other => panic!("type {other} not handled"),
    }
}

/// Every way `v` breaks `schema`, as "path: reason" lines.
fn errors(doc: &Value, schema: &Value, v: &Value, at: &str) -> Vec<String> {
    let s = resolve(doc, schema);
    let mut out = Vec::new();
    if let Some(options) = s.get("oneOf").and_then(Value::as_array) {
        let fits = options
            .iter()
            .filter(|o| errors(doc, o, v, at).is_empty())
            .count();
        if fits != 1 {
            out.push(format!("{at}: fits {fits} of oneOf's options: {v}"));
        }
        return out;
    }
    if let Some(t) = s.get("type") {
        let types: Vec<&str> = match t {
            Value::String(t) => vec![t.as_str()],
            Value::Array(ts) => ts.iter().filter_map(Value::as_str).collect(),
            _ => panic!("bad type {t}"),
        };
        if !types.iter().any(|t| type_matches(t, v)) {
            out.push(format!("{at}: {v} is not of type {t}"));
            return out;
        }
    }
    if let Some(allowed) = s.get("enum").and_then(Value::as_array)
        && !allowed.contains(v)
    {
        out.push(format!("{at}: {v} is not one of {allowed:?}"));
    }
    if let Some(obj) = v.as_object() {
        let props = s.get("properties").and_then(Value::as_object);
        for r in s
            .get("required")
            .and_then(Value::as_array)
            .into_iter()
            .flatten()
        {
            let r = r.as_str().unwrap();
            if !obj.contains_key(r) {
                out.push(format!("{at}: required `{r}` missing"));
            }
        }
        for (k, x) in obj {
            match props.and_then(|p| p.get(k)) {
                Some(ps) => out.extend(errors(doc, ps, x, &format!("{at}.{k}"))),
                None if s.get("additionalProperties") == Some(&Value::Bool(false)) => {
                    out.push(format!("{at}: `{k}` is not documented"));
                }
                None => {}
            }
        }
    }
    if let (Some(items), Some(arr)) = (s.get("items"), v.as_array()) {
        for (i, x) in arr.iter().enumerate() {
            out.extend(errors(doc, items, x, &format!("{at}[{i}]")));
        }
    }
    out
}

/// Checks one real answer of `GET route` (the document's path template) against the document:
/// the status must be documented, and a documented JSON body must fit its schema.
fn check(doc: &Value, route: &str, r: &HttpResponse) {
    let op = &doc["paths"][route]["get"];
    assert!(op.is_object(), "{route} is not documented");
    let documented = &op["responses"][r.status.to_string()];
    assert!(
        documented.is_object(),
        "{route}: status {} is not documented ({})",
        r.status,
        r.text()
    );
    let documented = resolve(doc, documented);
    match documented.pointer("/content/application~1json/schema") {
        Some(schema) => {
            assert_eq!(
                r.header("content-type"),
                Some("application/json"),
                "{route} {}",
                r.status
            );
            let e = errors(doc, schema, &r.json(), "$");
            assert!(e.is_empty(), "{route} {}: {e:#?}", r.status);
        }
        None if r.status == 304 => assert!(r.body.is_empty(), "{route}: 304 with a body"),
        None => {}
    }
}

#[tokio::test]
async fn every_route_answers_what_openapi_json_documents() {
    let s = spawn_server(ServeOpts {
        workers: 1,
        ..Default::default()
    })
    .await;
    let key = s.tenant("schema", 2, 10);
    let c = s.client(&key).await;
    let e = c
        .create(create_req("oa", tiny_spec("schema", 4, 64, 2)))
        .await
        .unwrap();
    wait_for(
        &c,
        &e.id,
        120,
        is_state(coalition_proto::v1::ExperimentState::Succeeded),
    )
    .await;
    let doc = s.get("/openapi.json", &[]).await.json();
    let auth = format!("Bearer {key}");
    let h = [("Authorization", auth.as_str())];
    let id = &e.id;
    let listed = s
        .get(&format!("/api/v1/experiments/{id}/checkpoints"), &h)
        .await
        .json();
    let first = &listed["checkpoints"][0];
    let file_url = first["download_url"].as_str().unwrap().to_string();
    // (the document's route, the URL asked, its headers, the status expected)
    type Case<'a> = (&'a str, String, &'a [(&'a str, &'a str)], u16);
    let cases: Vec<Case> = vec![
        ("/api/v1/experiments", "/api/v1/experiments".into(), &h, 200),
        (
            "/api/v1/experiments",
            "/api/v1/experiments?view=full".into(),
            &h,
            200,
        ),
        (
            "/api/v1/experiments",
            "/api/v1/experiments?view=everything".into(),
            &h,
            400,
        ),
        (
            "/api/v1/experiments",
            "/api/v1/experiments?state=bogus".into(),
            &h,
            400,
        ),
        (
            "/api/v1/experiments",
            "/api/v1/experiments".into(),
            &[],
            401,
        ),
        (
            "/api/v1/experiments/{id}",
            format!("/api/v1/experiments/{id}"),
            &h,
            200,
        ),
        (
            "/api/v1/experiments/{id}",
            "/api/v1/experiments/exp_nope".into(),
            &h,
            404,
        ),
        (
            "/api/v1/experiments/{id}/metrics",
            format!("/api/v1/experiments/{id}/metrics"),
            &h,
            200,
        ),
        (
            "/api/v1/experiments/{id}/metrics",
            format!("/api/v1/experiments/{id}/metrics?keys=losses/policy_loss&max_points=4"),
            &h,
            200,
        ),
        (
            "/api/v1/experiments/{id}/metrics",
            format!("/api/v1/experiments/{id}/metrics?keys=losses/policy_loss,losses/typo"),
            &h,
            400,
        ),
        (
            "/api/v1/experiments/{id}/metrics",
            format!("/api/v1/experiments/{id}/metrics?max_points=abc"),
            &h,
            400,
        ),
        (
            "/api/v1/experiments/{id}/metrics",
            "/api/v1/experiments/exp_nope/metrics".into(),
            &h,
            404,
        ),
        (
            "/api/v1/experiments/{id}/checkpoints",
            format!("/api/v1/experiments/{id}/checkpoints"),
            &h,
            200,
        ),
        (
            "/api/v1/experiments/{id}/policy",
            format!("/api/v1/experiments/{id}/policy"),
            &h,
            200,
        ),
        (
            "/api/v1/experiments/{id}/policy",
            "/api/v1/experiments/exp_nope/policy".into(),
            &h,
            404,
        ),
        (
            "/api/v1/experiments/{id}/policy",
            format!("/api/v1/experiments/{id}/policy?format=onnx"),
            &h,
            200,
        ),
        (
            "/api/v1/experiments/{id}/policy",
            format!("/api/v1/experiments/{id}/policy?format=pt"),
            &h,
            400,
        ),
        (
            "/api/v1/experiments/{id}/policy",
            format!("/api/v1/experiments/{id}/policy?from=checkpoint"),
            &h,
            200,
        ),
        (
            "/api/v1/experiments/{id}/policy",
            format!("/api/v1/experiments/{id}/policy?from=somewhere"),
            &h,
            400,
        ),
        (
            "/api/v1/experiments/{id}/checkpoints/{checkpoint_id}/file",
            file_url.clone(),
            &h,
            200,
        ),
        (
            "/api/v1/experiments/{id}/checkpoints/{checkpoint_id}/file",
            format!("/api/v1/experiments/{id}/checkpoints/ckpt_nope/file"),
            &h,
            404,
        ),
        ("/api/v1/datasets", "/api/v1/datasets".into(), &h, 200),
        ("/api/v1/datasets", "/api/v1/datasets".into(), &[], 401),
        ("/healthz", "/healthz".into(), &[], 200),
        ("/metrics", "/metrics".into(), &[], 200),
    ];
    for (route, url, headers, status) in cases {
        let r = s.get(&url, headers).await;
        assert_eq!(r.status, status, "{url}: {}", r.text());
        check(&doc, route, &r);
    }
    // A listed artifact downloads as listed.
    let file = s.get(&file_url, &h).await;
    assert_eq!(sha256_hex(&file.body), first["sha256"].as_str().unwrap());
    assert_eq!(
        file.body.len() as u64,
        first["size_bytes"].as_u64().unwrap()
    );
    // Summary list items leave the spec out; `view=full` and the single GET carry it.
    let list = s.get("/api/v1/experiments", &h).await.json();
    assert!(list["experiments"][0].get("spec_toml").is_none());
    let full = s.get("/api/v1/experiments?view=full", &h).await.json();
    assert!(
        full["experiments"][0]["spec_toml"]
            .as_str()
            .is_some_and(|t| t.contains("schema"))
    );
    let bad = s
        .get(
            &format!("/api/v1/experiments/{id}/metrics?keys=losses/typo"),
            &h,
        )
        .await
        .json();
    let msg = bad["error"]["message"].as_str().unwrap();
    assert!(msg.contains("keys") && msg.contains("losses/typo"), "{msg}");

    // ETag round trips: the same answer is a bodiless 304, a changed one a new 200.
    for url in [
        "/api/v1/experiments".to_string(),
        format!("/api/v1/experiments/{id}/metrics?keys=losses/policy_loss"),
        format!("/api/v1/experiments/{id}/policy"),
    ] {
        let first = s.get(&url, &h).await;
        let tag = first.header("etag").expect("an ETag").to_string();
        let again = s.get(&url, &[h[0], ("If-None-Match", tag.as_str())]).await;
        assert_eq!(again.status, 304, "{url}");
        assert_eq!(again.header("etag"), Some(tag.as_str()));
        let stale = s.get(&url, &[h[0], ("If-None-Match", "W/\"0000\"")]).await;
        assert_eq!(stale.status, 200, "{url}");
    }
    let before = s.get("/api/v1/experiments", &h).await;
    c.create(create_req("oa2", tiny_spec("second", 1, 32, 0)))
        .await
        .unwrap();
    let tag = before.header("etag").unwrap();
    let after = s
        .get("/api/v1/experiments", &[h[0], ("If-None-Match", tag)])
        .await;
    assert_eq!(after.status, 200, "a new experiment changes the list");
}
