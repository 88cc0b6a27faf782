//! The HTML dashboard: login form (the key goes into an HttpOnly cookie, never a URL), the
//! tenant's experiments with state, progress and outcome (filtered, and picked for
//! [`super::compare`]), and an experiment page with SVG learning curves that refreshes while
//! the experiment runs. Every user-supplied string is escaped.

use std::fmt::Write;
use std::sync::Arc;

use axum::Form;
use axum::extract::{Path, RawQuery, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{Html, IntoResponse, Redirect, Response};
use serde::Deserialize;

use super::api::fraction;
use super::auth;
use super::charts::{DEFAULT_KEYS, Line, metric_chart};
use super::error::ApiError;
use crate::error::Error;
use crate::state::AppState;
use crate::store::{ArtifactKind, Experiment, ExperimentState, Summary, Tenant};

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

/// A dashboard page: the header with the log-out button, `body`, and a 5 s refresh while
/// something on it is live.
pub(super) fn page(title: &str, refresh: bool, body: &str) -> String {
    format!(
        "<!doctype html><html lang=\"en\"><head><meta charset=\"utf-8\">{}<title>{} · Coalition</title>\
         <style>body{{font-family:sans-serif;margin:2em;max-width:1100px}}table{{border-collapse:collapse}}\
         td,th{{padding:4px 10px;border-bottom:1px solid #ddd;text-align:left}}\
         .bar{{background:#eee;width:120px;height:10px}}.bar>div{{background:#1f77b4;height:10px}}\
         .charts{{display:flex;flex-wrap:wrap;gap:12px}}.err{{color:#b00}}\
         tr.diff td{{background:#fff3c4}}.keys{{columns:3;font-size:90%}}.keys label{{display:block}}\
         .controls{{margin:1em 0}}</style></head><body>\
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

/// The tenant of a page request; without a valid session, the response to send instead (the
/// login form, or the JSON error).
pub(super) async fn page_tenant(s: &AppState, headers: &HeaderMap) -> Result<Tenant, Response> {
    match auth::tenant(s, headers).await {
        Ok(t) => Ok(t),
        Err(Error::Unauthenticated(_)) => Err(Redirect::to("/login").into_response()),
        Err(e) => Err(ApiError(e).into_response()),
    }
}

/// `ms` since the epoch as `YYYY-MM-DD HH:MM` UTC (the civil calendar from days, after
/// Howard Hinnant's `civil_from_days`).
fn utc(ms: i64) -> String {
    let (days, secs) = (ms.div_euclid(86_400_000), ms.rem_euclid(86_400_000) / 1000);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02} {:02}:{:02}",
        secs / 3600,
        secs % 3600 / 60
    )
}

/// A duration of `ms` as `1 h 02 min`, `3 min 05 s` or `12 s`.
fn duration(ms: i64) -> String {
    let s = ms.max(0) / 1000;
    match s {
        0..60 => format!("{s} s"),
        60..3600 => format!("{} min {:02} s", s / 60, s % 60),
        _ => format!("{} h {:02} min", s / 3600, s % 3600 / 60),
    }
}

/// Env steps done as the metric stream has them (the latest iteration's report), or as the
/// last heartbeat left them in the row, whichever is further.
fn live_steps(e: &Experiment, summary: &Summary) -> i64 {
    summary
        .reported_steps
        .map_or(e.env_steps, |r| r.max(e.env_steps))
}

/// The list page's query: `state` (one of the states), `q` (part of the name) and `page`
/// (the token of the page of older experiments).
#[derive(Debug, Default, PartialEq)]
struct ListQuery {
    state: Option<ExperimentState>,
    q: String,
    page: Option<String>,
}

/// Experiments per list page.
const LIST_PAGE: u32 = 100;

fn list_filters(query: &str) -> Result<ListQuery, Error> {
    let mut out = ListQuery::default();
    for (k, v) in form_urlencoded::parse(query.as_bytes()) {
        match &*k {
            "state" if !v.is_empty() => out.state = Some(v.parse::<ExperimentState>()?),
            "q" => out.q = v.trim().to_string(),
            "page" if !v.is_empty() => out.page = Some(v.into_owned()),
            _ => {}
        }
    }
    Ok(out)
}

/// The link to the page after this one, with the same filters.
fn older_link(query: &ListQuery, token: &str) -> String {
    let mut url = form_urlencoded::Serializer::new(String::new());
    if let Some(st) = query.state {
        url.append_pair("state", st.as_str());
    }
    if !query.q.is_empty() {
        url.append_pair("q", &query.q);
    }
    url.append_pair("page", token);
    format!(
        "<p><a href=\"/?{}\">older experiments →</a></p>",
        esc(&url.finish())
    )
}

/// The filter form above the list.
fn filter_form(state: Option<ExperimentState>, q: &str) -> String {
    let mut s = String::from(
        "<form method=\"get\" action=\"/\" class=\"controls\"><label>state <select name=\"state\"><option value=\"\">any</option>",
    );
    for st in ExperimentState::ALL {
        let _ = write!(
            s,
            "<option{}>{}</option>",
            if Some(st) == state { " selected" } else { "" },
            st.as_str()
        );
    }
    let _ = write!(
        s,
        "</select></label> <label>name contains <input name=\"q\" value=\"{}\"></label> <button>filter</button></form>",
        esc(q)
    );
    s
}

/// `GET /`: the tenant's experiments, newest first, filtered by `?state=` and `?q=`, each
/// with a box to pick it for a comparison (or the login form).
pub async fn index(
    State(s): State<Arc<AppState>>,
    headers: HeaderMap,
    RawQuery(query): RawQuery,
) -> Response {
    let t = match page_tenant(&s, &headers).await {
        Ok(t) => t,
        Err(r) => return r,
    };
    let out = async {
        let lq = list_filters(query.as_deref().unwrap_or(""))?;
        let (state, q) = (lq.state, &lq.q);
        let page = s
            .store
            .list_experiments_named(&t.id, state, Some(q), LIST_PAGE, lq.page.as_deref())
            .await?;
        let experiments = &page.experiments;
        let mut body = format!("<h1>Experiments of {}</h1>", esc(&t.name));
        body.push_str(&filter_form(state, q));
        if experiments.is_empty() {
            body.push_str(if state.is_none() && q.is_empty() {
                "<p>No experiments yet. Submit one with <code>coalition submit SPEC.toml</code>.</p>"
            } else {
                "<p>No experiment matches.</p>"
            });
        }
        body.push_str(
            "<form method=\"get\" action=\"/compare\"><p><button>compare selected</button></p>\
             <table><tr><th></th><th>name</th><th>state</th><th>progress</th><th>eval completion</th>\
             <th>eval return</th><th>eval steps</th><th>created (UTC)</th><th>duration</th><th>attempt</th><th>tags</th><th>id</th></tr>",
        );
        let mut live = false;
        for (e, summary) in experiments.iter().zip(&page.summaries) {
            live |= !e.state().is_terminal();
            let eval = match &summary.latest_eval {
                Some(v) => format!(
                    "<td>{:.2}</td><td>{:.1}</td><td>{:.0}</td>",
                    v.completion_rate, v.mean_return, v.mean_steps
                ),
                None => "<td>–</td><td>–</td><td>–</td>".into(),
            };
            let done = fraction(live_steps(e, summary), e.budget_env_steps);
            let took = e
                .started_at
                .map_or("–".into(), |st| duration(e.finished_at.unwrap_or(e.updated_at) - st));
            let _ = write!(
                body,
                "<tr><td><input type=\"checkbox\" name=\"ids\" value=\"{id}\" aria-label=\"select {name}\"></td>\
                 <td><a href=\"/experiments/{id}\">{name}</a></td><td>{state}</td><td>{bar} {pct:.0}%</td>\
                 {eval}<td>{created}</td><td>{took}</td><td>{a}/{m}</td><td>{tags}</td><td><code>{id}</code></td></tr>",
                id = esc(&e.id),
                name = esc(&e.name),
                state = esc(&e.state),
                bar = bar(done),
                pct = done * 100.0,
                created = utc(e.created_at),
                a = e.attempt,
                m = e.max_attempts,
                tags = esc(&e.tags().join(", ")),
            );
        }
        body.push_str("</table></form>");
        if let Some(token) = &page.next_page_token {
            body.push_str(&older_link(&lq, token));
        }
        Ok::<_, Error>((body, live))
    }
    .await;
    match out {
        Ok((body, live)) => Html(page("Experiments", live, &body)).into_response(),
        Err(e) => ApiError(e).into_response(),
    }
}

/// `GET /experiments/{id}`: details and learning curves.
pub async fn experiment(
    State(s): State<Arc<AppState>>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> Response {
    let t = match page_tenant(&s, &headers).await {
        Ok(t) => t,
        Err(r) => return r,
    };
    let (e, summary) = match s.store.experiment_with_summary(&t.id, &id).await {
        Ok(v) => v,
        Err(e) => return ApiError(e).into_response(),
    };
    let keys: Vec<String> = DEFAULT_KEYS.iter().map(|k| k.to_string()).collect();
    let series = match s.store.series_downsampled(&e.id, &keys, 0, 400).await {
        Ok(v) => v,
        Err(e) => return ApiError(e).into_response(),
    };
    let steps = live_steps(&e, &summary);
    let mut body = format!(
        "<h1>{}</h1><p>state <b>{}</b> · attempt {}/{} · {} / {} env steps {}</p>",
        esc(&e.name),
        esc(&e.state),
        e.attempt,
        e.max_attempts,
        steps,
        e.budget_env_steps,
        bar(fraction(steps, e.budget_env_steps))
    );
    if let Some(err) = &e.error {
        let _ = write!(body, "<p class=\"err\">{}</p>", esc(err));
    }
    if !e.tags().is_empty() {
        let _ = write!(body, "<p>tags: {}</p>", esc(&e.tags().join(", ")));
    }
    body.push_str("<div class=\"charts\">");
    for (key, s) in DEFAULT_KEYS.iter().zip(series) {
        let line = Line {
            label: String::new(),
            points: s.points,
        };
        body.push_str(&metric_chart(key, &[line], 0.0, (520.0, 260.0)));
    }
    body.push_str("</div>");
    if let Ok(Some(_)) = s
        .store
        .latest_checkpoint(&e.id, ArtifactKind::EvalPlot)
        .await
    {
        let _ = write!(
            body,
            "<h2>Latest evaluation path</h2><img src=\"/experiments/{}/eval.svg\" alt=\"evaluation path\" style=\"max-width:100%\">",
            esc(&e.id)
        );
    }
    // The download link only where there is a policy to download (a queued, running or
    // cancelled run may have none yet; the link would lead to a JSON 404).
    // An ended run without one (cancelled, failed) offers the policy of its latest checkpoint.
    let policy = match (&summary, e.state().is_terminal()) {
        (m, _) if m.has_policy => format!(
            "<a href=\"/api/v1/experiments/{id}/policy\">download policy</a> \
             (<a href=\"/api/v1/experiments/{id}/policy?format=onnx\">ONNX</a>) · ",
            id = esc(&e.id)
        ),
        (
            Summary {
                checkpoint_step: Some(step),
                ..
            },
            true,
        ) => format!(
            "<a href=\"/api/v1/experiments/{id}/policy?from=checkpoint\">download the policy of the latest checkpoint</a> \
             (step {step}; <a href=\"/api/v1/experiments/{id}/policy?from=checkpoint&amp;format=onnx\">ONNX</a>) · ",
            id = esc(&e.id)
        ),
        _ => String::new(),
    };
    let _ = write!(
        body,
        "<p>{policy}\
         <a href=\"/compare?ids={id}\">every metric</a> · \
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_read_as_utc_dates_and_durations() {
        assert_eq!(utc(0), "1970-01-01 00:00");
        // 2026-12-18 00:40:00 UTC (date -d @1797554400).
        assert_eq!(utc(1_797_554_400_000), "2026-12-18 00:40");
        // A leap day.
        assert_eq!(utc(951_782_400_000), "2000-02-29 00:00");
        assert_eq!(duration(12_400), "12 s");
        assert_eq!(duration(185_000), "3 min 05 s");
        assert_eq!(duration(3_725_000), "1 h 02 min");
    }

    #[test]
    fn a_bad_state_filter_names_its_parameter() {
        assert!(matches!(
            list_filters("state=bogus"),
            Err(Error::InvalidArgument { field, .. }) if field == "state"
        ));
        assert_eq!(
            list_filters("state=&q=+ppo+").unwrap(),
            ListQuery {
                q: "ppo".into(),
                ..ListQuery::default()
            }
        );
    }

    #[test]
    fn the_older_page_link_keeps_the_filters() {
        let lq = list_filters("state=succeeded&q=a%20b").unwrap();
        assert_eq!(
            older_link(&lq, "v1tok"),
            "<p><a href=\"/?state=succeeded&amp;q=a+b&amp;page=v1tok\">older experiments →</a></p>"
        );
    }
}
