//! The HTML dashboard: login form (the key goes into an HttpOnly cookie, never a URL), the
//! tenant's experiments with state and progress, and an experiment page with SVG learning
//! curves that refreshes while the experiment runs. Every user-supplied string is escaped.

use std::fmt::Write;
use std::sync::Arc;

use axum::Form;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{Html, IntoResponse, Redirect, Response};
use serde::Deserialize;

use super::api::progress;
use super::auth;
use super::error::ApiError;
use super::svg::line_chart;
use crate::error::Error;
use crate::state::AppState;
use crate::store::ArtifactKind;

/// Escapes `s` for HTML text and attribute values.
pub fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

fn page(title: &str, refresh: bool, body: &str) -> String {
    format!(
        "<!doctype html><html lang=\"en\"><head><meta charset=\"utf-8\">{}<title>{} · Coalition</title>\
         <style>body{{font-family:sans-serif;margin:2em;max-width:1100px}}table{{border-collapse:collapse}}\
         td,th{{padding:4px 10px;border-bottom:1px solid #ddd;text-align:left}}\
         .bar{{background:#eee;width:120px;height:10px}}.bar>div{{background:#1f77b4;height:10px}}\
         .charts{{display:flex;flex-wrap:wrap;gap:12px}}.err{{color:#b00}}</style></head><body>\
         <p><a href=\"/\">Coalition</a> · <form method=\"post\" action=\"/logout\" style=\"display:inline\">\
         <button>log out</button></form></p>{}</body></html>",
        if refresh {
            "<meta http-equiv=\"refresh\" content=\"5\">"
        } else {
            ""
        },
        esc(title),
        body
    )
}

fn login_form(message: Option<&str>) -> String {
    format!(
        "<!doctype html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>Log in · Coalition</title></head>\
         <body style=\"font-family:sans-serif;margin:2em\"><h1>Coalition</h1>{}\
         <form method=\"post\" action=\"/login\"><label>API key <input type=\"password\" name=\"key\" \
         autocomplete=\"off\" size=\"70\"></label> <button>Log in</button></form></body></html>",
        message
            .map(|m| format!("<p class=\"err\">{}</p>", esc(m)))
            .unwrap_or_default()
    )
}

/// `GET /login`
pub async fn login_page() -> Html<String> {
    Html(login_form(None))
}

/// The login form's fields.
#[derive(Debug, Deserialize)]
pub struct LoginForm {
    key: String,
}

/// `POST /login`: checks the key and stores it in an HttpOnly cookie.
pub async fn login(State(s): State<Arc<AppState>>, Form(f): Form<LoginForm>) -> Response {
    match s.store.authenticate(f.key.trim()).await {
        Ok(_) => {
            let mut r = Redirect::to("/").into_response();
            if let Ok(v) = HeaderValue::from_str(&auth::set_cookie(f.key.trim())) {
                r.headers_mut().insert(header::SET_COOKIE, v);
            }
            r
        }
        Err(Error::Unauthenticated(_)) => (
            StatusCode::UNAUTHORIZED,
            Html(login_form(Some("That key is not valid."))),
        )
            .into_response(),
        Err(e) => ApiError(e).into_response(),
    }
}

/// `POST /logout`
pub async fn logout() -> Response {
    let mut r = Redirect::to("/login").into_response();
    if let Ok(v) = HeaderValue::from_str(&auth::clear_cookie()) {
        r.headers_mut().insert(header::SET_COOKIE, v);
    }
    r
}

fn bar(p: f64) -> String {
    format!(
        "<div class=\"bar\"><div style=\"width:{:.0}%\"></div></div>",
        p * 100.0
    )
}

/// `GET /`: the tenant's experiments (or the login form).
pub async fn index(State(s): State<Arc<AppState>>, headers: HeaderMap) -> Response {
    let t = match auth::tenant(&s, &headers).await {
        Ok(t) => t,
        Err(Error::Unauthenticated(_)) => return Redirect::to("/login").into_response(),
        Err(e) => return ApiError(e).into_response(),
    };
    let page_ = match s.store.list_experiments(&t.id, None, 100, None).await {
        Ok(p) => p,
        Err(e) => return ApiError(e).into_response(),
    };
    let mut body = format!("<h1>Experiments of {}</h1>", esc(&t.name));
    if page_.experiments.is_empty() {
        body.push_str(
            "<p>No experiments yet. Submit one with <code>coalition submit SPEC.toml</code>.</p>",
        );
    }
    body.push_str("<table><tr><th>name</th><th>state</th><th>progress</th><th>eval completion</th><th>eval return</th><th>eval steps</th><th>attempt</th><th>tags</th><th>id</th></tr>");
    let mut live = false;
    for e in &page_.experiments {
        live |= !e.state().is_terminal();
        let eval = match s.store.latest_evaluation(&e.id).await {
            Ok(Some(v)) => format!(
                "<td>{:.2}</td><td>{:.1}</td><td>{:.0}</td>",
                v.completion_rate, v.mean_return, v.mean_steps
            ),
            Ok(None) => "<td>–</td><td>–</td><td>–</td>".into(),
            Err(e) => return ApiError(e).into_response(),
        };
        let _ = write!(
            body,
            "<tr><td><a href=\"/experiments/{id}\">{name}</a></td><td>{state}</td><td>{bar} {pct:.0}%</td>\
             {eval}<td>{a}/{m}</td><td>{tags}</td><td><code>{id}</code></td></tr>",
            id = esc(&e.id),
            name = esc(&e.name),
            state = esc(&e.state),
            bar = bar(progress(e)),
            pct = progress(e) * 100.0,
            a = e.attempt,
            m = e.max_attempts,
            tags = esc(&e.tags().join(", ")),
        );
    }
    body.push_str("</table>");
    Html(page("Experiments", live, &body)).into_response()
}

/// The curves of the experiment page: (title, candidate keys, first found is drawn).
const CURVES: [(&str, &str); 6] = [
    ("Episode return", "charts/episodic_return"),
    ("Task completion rate", "charts/completion_rate"),
    ("Steps per episode", "charts/episodic_length"),
    ("Collisions (total)", "charts/collisions_total"),
    ("Evaluation completion rate", "eval/completion_rate"),
    ("Evaluation return", "eval/episodic_return"),
];

/// `GET /experiments/{id}`: details and learning curves.
pub async fn experiment(
    State(s): State<Arc<AppState>>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> Response {
    let t = match auth::tenant(&s, &headers).await {
        Ok(t) => t,
        Err(Error::Unauthenticated(_)) => return Redirect::to("/login").into_response(),
        Err(e) => return ApiError(e).into_response(),
    };
    let e = match s.store.experiment(&t.id, &id).await {
        Ok(e) => e,
        Err(e) => return ApiError(e).into_response(),
    };
    let keys: Vec<String> = CURVES.iter().map(|c| c.1.to_string()).collect();
    let series = match s.store.series_downsampled(&e.id, &keys, 0, 400).await {
        Ok(v) => v,
        Err(e) => return ApiError(e).into_response(),
    };
    let mut body = format!(
        "<h1>{}</h1><p>state <b>{}</b> · attempt {}/{} · {} / {} env steps {}</p>",
        esc(&e.name),
        esc(&e.state),
        e.attempt,
        e.max_attempts,
        e.env_steps,
        e.budget_env_steps,
        bar(progress(&e))
    );
    if let Some(err) = &e.error {
        let _ = write!(body, "<p class=\"err\">{}</p>", esc(err));
    }
    if !e.tags().is_empty() {
        let _ = write!(body, "<p>tags: {}</p>", esc(&e.tags().join(", ")));
    }
    body.push_str("<div class=\"charts\">");
    for ((title, _), s) in CURVES.iter().zip(&series) {
        body.push_str(&line_chart(title, &s.points, 520, 220));
    }
    body.push_str("</div>");
    if let Ok(Some(_)) = s
        .store
        .latest_checkpoint(&e.id, ArtifactKind::EvalPlot)
        .await
    {
        let _ = write!(
            body,
            "<h2>Latest evaluation path</h2><img src=\"/experiments/{}/eval.svg\" alt=\"evaluation path\" width=\"600\">",
            esc(&e.id)
        );
    }
    // The download link only where there is a policy to download (a queued, running or
    // cancelled run may have none yet; the link would lead to a JSON 404).
    let policy = match s.store.latest_checkpoint(&e.id, ArtifactKind::Policy).await {
        Ok(Some(_)) => format!(
            "<a href=\"/api/v1/experiments/{id}/policy\">download policy</a> \
             (<a href=\"/api/v1/experiments/{id}/policy?format=onnx\">ONNX</a>) · ",
            id = esc(&e.id)
        ),
        _ => String::new(),
    };
    let _ = write!(
        body,
        "<p>{policy}\
         <a href=\"/api/v1/experiments/{id}/metrics?max_points=500\">metrics (JSON)</a> · \
         <a href=\"/api/v1/experiments/{id}/checkpoints\">checkpoints (JSON)</a></p>\
         <details><summary>spec</summary><pre>{spec}</pre></details>",
        id = esc(&e.id),
        spec = esc(&e.spec_toml)
    );
    Html(page(&e.name, !e.state().is_terminal(), &body)).into_response()
}

/// `GET /experiments/{id}/eval.svg`: the latest evaluation path plot. Served as an image with
/// a content security policy that forbids scripts.
pub async fn eval_plot(
    State(s): State<Arc<AppState>>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> Response {
    let out = async {
        let t = auth::tenant(&s, &headers).await?;
        let e = s.store.experiment(&t.id, &id).await?;
        let p = s
            .store
            .latest_checkpoint(&e.id, ArtifactKind::EvalPlot)
            .await?
            .ok_or_else(|| Error::NotFound(format!("evaluation plot of `{}`", e.id)))?;
        Ok::<_, Error>(tokio::fs::read(s.store.artifact_path(&p.path)).await?)
    }
    .await;
    match out {
        Ok(svg) => (
            [
                (header::CONTENT_TYPE, "image/svg+xml"),
                (
                    header::CONTENT_SECURITY_POLICY,
                    "default-src 'none'; style-src 'unsafe-inline'",
                ),
            ],
            svg,
        )
            .into_response(),
        Err(e) => ApiError(e).into_response(),
    }
}
