//! The REST dashboard (axum, its own port): JSON API, HTML pages, `/healthz`, `/metrics`,
//! `/openapi.json`.

use std::sync::Arc;

use axum::Router;
use axum::routing::get;

use crate::state::AppState;

/// The HTTP router.
pub fn router(state: Arc<AppState>) -> Router {
    Router::new()
        .route("/healthz", get(|| async { "ok" }))
        .with_state(state)
}
