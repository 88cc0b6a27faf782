//! The dashboard as a researcher uses it: the list with its filters and outcome columns, two
//! finished runs picked for a comparison, their curves overlaid per metric, a metric picked,
//! smoothing, and their specs' differences highlighted; bad requests answer the JSON error.

use coalition_proto::v1 as pb;

use crate::helpers::*;

/// Logs in with `key`; the session cookie.
async fn login(s: &TestServer, key: &str) -> String {
    let r = http(
        &s.http,
        "POST",
        "/login",
        &[("Content-Type", "application/x-www-form-urlencoded")],
        format!("key={key}").as_bytes(),
    )
    .await;
    assert_eq!(r.status, 303);
    let cookie = r.header("set-cookie").unwrap();
    cookie.split(';').next().unwrap().to_string()
}

/// `r` is the JSON error of a bad `param`.
fn assert_names(r: &HttpResponse, param: &str) {
    let v = r.json();
    assert_eq!(v["error"]["code"], "invalid_argument", "{}", r.text());
    let message = v["error"]["message"].as_str().unwrap();
    assert!(message.contains(&format!("`{param}`")), "{message}");
}

/// The series drawn for run `e` on a page: one polyline per chart it has data in.
fn lines_of(html: &str, e: &pb::Experiment) -> usize {
    html.matches(&format!("data-label=\"{} ({})\"", e.name, e.id))
        .count()
}

#[tokio::test]
async fn two_finished_runs_compare_curve_by_curve_and_field_by_field() {
    let s = spawn_server(ServeOpts {
        workers: 1,
        ..Default::default()
    })
    .await;
    let key = s.tenant("alice", 2, 10);
    let c = s.client(&key).await;
    // Two runs that differ in their budget (and name).
    let a = c
        .create(create_req("a", tiny_spec("a-run", 6, 64, 0)))
        .await
        .unwrap();
    let b = c
        .create(create_req("b", tiny_spec("b-run", 4, 64, 0)))
        .await
        .unwrap();
    let a = wait_succeeded(&c, &a.id, 120).await;
    let b = wait_succeeded(&c, &b.id, 120).await;
    let cookie = login(&s, &key).await;
    let get = |path: String| {
        let (s, cookie) = (&s, cookie.clone());
        async move { s.get(&path, &[("Cookie", &cookie)]).await }
    };

    // The list: a box per run to pick it, its creation time and duration; filters.
    let list = get("/".into()).await.text();
    for e in [&a, &b] {
        assert!(list.contains(&format!("name=\"ids\" value=\"{}\"", e.id)));
    }
    assert!(list.contains("action=\"/compare\"") && list.contains("created (UTC)"));
    let filtered = get("/?state=succeeded&q=A-R".into()).await.text();
    assert!(filtered.contains(&a.id) && !filtered.contains(&b.id));
    let none = get("/?state=queued".into()).await.text();
    assert!(none.contains("No experiment matches") && !none.contains(&a.id));
    let bad = get("/?state=bogus".into()).await;
    assert_eq!(bad.status, 400);
    assert_names(&bad, "state");

    // The comparison, as the list's form submits it: both runs on every default chart.
    let page = get(format!("/compare?ids={}&ids={}", a.id, b.id)).await;
    assert_eq!(page.status, 200);
    let html = page.text();
    assert!(html.contains("Comparing 2 experiments"));
    let charts = html.matches("<svg").count();
    assert!(charts >= 3, "{charts} charts");
    assert!(lines_of(&html, &a) >= 3 && lines_of(&html, &a) == lines_of(&html, &b));
    assert!(html.contains("Episode return") && html.contains(">env steps</text>"));
    // The metric picker lists every stored key; the spec table marks the budget as differing.
    assert!(html.contains("name=\"keys\" value=\"charts/SPS\""));
    assert!(html.contains("name=\"smooth\""));
    let diff_row = html
        .split("<tr class=\"diff\">")
        .skip(1)
        .find(|r| r.starts_with("<td><code>budget_env_steps</code>"))
        .expect("budget_env_steps marked as differing");
    assert!(
        diff_row.contains("384") && diff_row.contains("256"),
        "{diff_row}"
    );
    assert!(!html.contains("<tr class=\"diff\"><td><code>ppo.rollout_steps"));
    assert!(!html.contains("<script"), "no script under the strict CSP");

    // One picked metric, smoothed: one chart, both runs, the slider keeps its value.
    let picked = get(format!(
        "/compare?ids={},{}&keys=charts/SPS&smooth=0.6",
        a.id, b.id
    ))
    .await
    .text();
    assert_eq!(picked.matches("<svg").count(), 1);
    assert_eq!((lines_of(&picked, &a), lines_of(&picked, &b)), (1, 1));
    assert!(picked.contains("value=\"0.60\""));

    // Refusals name the parameter, as JSON.
    for (q, field, status) in [
        (format!("ids={}&keys=charts/nope", a.id), "keys", 400),
        (format!("ids={}&smooth=2", a.id), "smooth", 400),
        ("ids=".to_string(), "ids", 400),
    ] {
        let r = get(format!("/compare?{q}")).await;
        assert_eq!(r.status, status, "{q}");
        assert_names(&r, field);
    }
    // Another tenant's run is not found, and without a session the login form comes first.
    let other = s.tenant("bob", 1, 1);
    let bob = login(&s, &other).await;
    let r = s
        .get(&format!("/compare?ids={}", a.id), &[("Cookie", &bob)])
        .await;
    assert_eq!(r.status, 404);
    assert_eq!(s.get("/compare?ids=x", &[]).await.status, 303);
    // The experiment page links to its every-metric view.
    let one = get(format!("/experiments/{}", a.id)).await.text();
    assert!(one.contains(&format!("/compare?ids={}", a.id)));
}
