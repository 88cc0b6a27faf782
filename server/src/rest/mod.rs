//! The REST dashboard (axum, its own port): the JSON API under `/api/v1`, the HTML dashboard,
//! `/healthz`, Prometheus `/metrics` and `/openapi.json`. **API boundary**: HTTP stops here;
//! errors leave through the one [`error::ApiError`] type.

pub mod api;
pub mod auth;
pub mod charts;
pub mod compare;
pub mod error;
pub mod html;
pub mod ops;

use std::sync::Arc;
use std::time::Instant;

use axum::Router;
use axum::extract::{MatchedPath, Request, State};
use axum::middleware::{self, Next};
use axum::response::Response;
use axum::routing::{get, post};

use crate::state::AppState;

/// The HTTP router.
pub fn router(state: Arc<AppState>) -> Router {
    Router::new()
        .route("/", get(html::index))
        .route("/login", get(html::login_page).post(html::login))
        .route("/logout", post(html::logout))
        .route("/compare", get(compare::compare))
        .route("/experiments/{id}", get(html::experiment))
        .route("/experiments/{id}/eval.svg", get(html::eval_plot))
        .route("/api/v1/experiments", get(api::list_experiments))
        .route("/api/v1/experiments/{id}", get(api::get_experiment))
        .route("/api/v1/experiments/{id}/metrics", get(api::metrics))
        .route(
            "/api/v1/experiments/{id}/checkpoints",
            get(api::checkpoints),
        )
        .route(
            "/api/v1/experiments/{id}/checkpoints/{checkpoint_id}/file",
            get(api::checkpoint_file),
        )
        .route("/api/v1/experiments/{id}/policy", get(api::policy))
        .route("/api/v1/datasets", get(api::datasets))
        .route("/healthz", get(ops::healthz))
        .route("/metrics", get(ops::metrics))
        .route("/openapi.json", get(ops::openapi))
        .layer(middleware::from_fn_with_state(state.clone(), observe))
        .layer(middleware::map_response(security_headers))
        .with_state(state)
}

/// The dashboard's pages hold no script and are never framed: a strict Content-Security-Policy
/// (inline styles only, images and forms from this origin), no framing, no MIME sniffing, no
/// referrer leaking experiment ids. Set on every response, JSON included (harmless there).
async fn security_headers(mut resp: Response) -> Response {
    use axum::http::{HeaderValue, header};
    let h = resp.headers_mut();
    h.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(
            "default-src 'none'; style-src 'unsafe-inline'; img-src 'self'; \
             form-action 'self'; frame-ancestors 'none'; base-uri 'none'",
        ),
    );
    h.insert(header::X_FRAME_OPTIONS, HeaderValue::from_static("DENY"));
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    h.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    );
    resp
}

/// Counts every request and its latency by matched route and status.
async fn observe(State(s): State<Arc<AppState>>, req: Request, next: Next) -> Response {
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map(|m| m.as_str().to_string())
        .unwrap_or_else(|| "unmatched".into());
    let started = Instant::now();
    let resp = next.run(req).await;
    s.telemetry
        .observe("http", &route, resp.status().as_str(), started.elapsed());
    resp
}
