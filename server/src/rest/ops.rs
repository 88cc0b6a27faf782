//! Operations endpoints: `/healthz` (the database answers), Prometheus `/metrics` (queue depth,
//! running jobs, live workers, request counts and latencies) and the OpenAPI document.

use std::fmt::Write;
use std::sync::Arc;
use std::time::Duration;

use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::IntoResponse;

use crate::state::AppState;

/// `GET /healthz`
pub async fn healthz(State(s): State<Arc<AppState>>) -> impl IntoResponse {
    match sqlx::query_scalar::<_, i64>("SELECT 1")
        .fetch_one(s.store.pool())
        .await
    {
        Ok(_) => (StatusCode::OK, "ok"),
        Err(e) => {
            tracing::error!(error = %e, "health check failed");
            (StatusCode::SERVICE_UNAVAILABLE, "database unavailable")
        }
    }
}

/// `GET /metrics` (Prometheus text format).
pub async fn metrics(State(s): State<Arc<AppState>>) -> impl IntoResponse {
    let mut out = String::new();
    let counts = s.store.count_by_state().await.unwrap_or_default();
    let count = |st: &str| counts.iter().find(|c| c.0 == st).map(|c| c.1).unwrap_or(0);
    out.push_str("# HELP coalition_queue_depth Experiments waiting for a worker.\n# TYPE coalition_queue_depth gauge\n");
    let _ = writeln!(out, "coalition_queue_depth {}", count("queued"));
    out.push_str("# HELP coalition_running_jobs Experiments leased by a worker.\n# TYPE coalition_running_jobs gauge\n");
    let _ = writeln!(out, "coalition_running_jobs {}", count("running"));
    out.push_str(
        "# HELP coalition_experiments Experiments by state.\n# TYPE coalition_experiments gauge\n",
    );
    for st in ["queued", "running", "succeeded", "failed", "cancelled"] {
        let _ = writeln!(out, "coalition_experiments{{state=\"{st}\"}} {}", count(st));
    }
    let window = s.queue.config().lease_ttl.max(Duration::from_secs(10));
    out.push_str("# HELP coalition_workers Workers that called in within one lease length.\n# TYPE coalition_workers gauge\n");
    let _ = writeln!(
        out,
        "coalition_workers {}",
        s.telemetry.live_workers(window)
    );
    s.telemetry.render_requests(&mut out);
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], out)
}

/// `GET /openapi.json`
pub async fn openapi() -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "application/json")], OPENAPI)
}

/// The OpenAPI 3.1 description of the REST API.
pub const OPENAPI: &str = r##"{
  "openapi": "3.1.0",
  "info": {"title": "Coalition dashboard API", "version": "1",
           "description": "Read-only JSON API of the Coalition training service. Authenticate with `Authorization: Bearer <api key>` (or the session cookie set by POST /login). Another tenant's resources answer 404. Every rejection is the JSON `Error`. JSON answers carry a weak `ETag`; send it back in `If-None-Match` to get `304 Not Modified` while nothing changed."},
  "components": {
    "securitySchemes": {"bearer": {"type": "http", "scheme": "bearer"},
                        "cookie": {"type": "apiKey", "in": "cookie", "name": "coalition_key"}},
    "parameters": {
      "id": {"name": "id", "in": "path", "required": true, "schema": {"type": "string"}},
      "ifNoneMatch": {"name": "If-None-Match", "in": "header", "description": "an ETag of an earlier answer", "schema": {"type": "string"}}
    },
    "responses": {
      "NotModified": {"description": "Unchanged since the ETag given in If-None-Match"},
      "BadRequest": {"description": "A bad parameter, named in the message", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}},
      "Unauthenticated": {"description": "No valid key", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}},
      "NotFound": {"description": "No such resource of this tenant", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}}
    },
    "schemas": {
      "Error": {"type": "object", "required": ["error"], "additionalProperties": false, "properties": {"error": {"type": "object", "required": ["code", "message"], "additionalProperties": false,
        "properties": {"code": {"type": "string", "enum": ["invalid_argument", "unauthenticated", "not_found", "failed_precondition", "resource_exhausted", "internal"]}, "message": {"type": "string"}}}}},
      "Experiment": {"type": "object", "additionalProperties": false,
        "required": ["id", "name", "state", "priority", "tags", "attempt", "max_attempts", "env_steps", "budget_env_steps", "progress", "error", "cancel_requested", "created_unix_ms", "started_unix_ms", "finished_unix_ms", "dataset_id", "latest_eval"],
        "properties": {
        "id": {"type": "string"}, "name": {"type": "string"},
        "state": {"type": "string", "enum": ["queued", "running", "succeeded", "failed", "cancelled"]},
        "priority": {"type": "integer"}, "tags": {"type": "array", "items": {"type": "string"}},
        "attempt": {"type": "integer"}, "max_attempts": {"type": "integer"},
        "env_steps": {"type": "integer"}, "budget_env_steps": {"type": "integer"}, "progress": {"type": "number"},
        "error": {"type": ["string", "null"]}, "cancel_requested": {"type": "boolean"},
        "created_unix_ms": {"type": "integer"}, "started_unix_ms": {"type": ["integer", "null"]},
        "finished_unix_ms": {"type": ["integer", "null"]}, "dataset_id": {"type": ["string", "null"]},
        "spec_toml": {"type": "string", "description": "The spec; in list items only with `view=full`"},
        "latest_eval": {"oneOf": [{"type": "null"}, {"$ref": "#/components/schemas/Evaluation"}],
          "description": "The latest deterministic evaluation (the final one once the run has ended)"}}},
      "Evaluation": {"type": "object", "additionalProperties": false, "required": ["step", "completion_rate", "mean_return", "mean_steps"],
        "properties": {"step": {"type": "integer"}, "completion_rate": {"type": "number"}, "mean_return": {"type": "number"}, "mean_steps": {"type": "number"}}},
      "Series": {"type": "object", "additionalProperties": false, "required": ["key", "steps", "values"], "properties": {"key": {"type": "string"},
        "steps": {"type": "array", "items": {"type": "integer"}}, "values": {"type": "array", "items": {"oneOf": [{"type": "number"}, {"type": "string", "enum": ["Infinity", "-Infinity"]}]}}}},
      "Checkpoint": {"type": "object", "additionalProperties": false, "required": ["id", "kind", "step", "size_bytes", "sha256", "created_unix_ms", "download_url"],
        "properties": {"id": {"type": "string"}, "kind": {"type": "string", "enum": ["checkpoint", "policy", "eval_plot"]},
        "step": {"type": "integer"}, "size_bytes": {"type": "integer"}, "sha256": {"type": "string"}, "created_unix_ms": {"type": "integer"},
        "download_url": {"type": "string", "description": "GET it for the file (Range, ETag as for the policy)"}}},
      "Dataset": {"type": "object", "additionalProperties": false, "required": ["id", "name", "size_bytes", "sha256", "created_unix_ms"],
        "properties": {"id": {"type": "string"}, "name": {"type": "string"}, "size_bytes": {"type": "integer"}, "sha256": {"type": "string"}, "created_unix_ms": {"type": "integer"}}}
    }
  },
  "security": [{"bearer": []}, {"cookie": []}],
  "paths": {
    "/api/v1/experiments": {"get": {"summary": "List experiments, newest first",
      "parameters": [{"name": "state", "in": "query", "schema": {"type": "string", "enum": ["queued", "running", "succeeded", "failed", "cancelled"]}},
                     {"name": "page_size", "in": "query", "schema": {"type": "integer", "minimum": 0, "maximum": 100}},
                     {"name": "page_token", "in": "query", "schema": {"type": "string"}},
                     {"name": "view", "in": "query", "description": "`summary` (default) leaves out `spec_toml`; `full` includes it", "schema": {"type": "string", "enum": ["summary", "full"]}},
                     {"$ref": "#/components/parameters/ifNoneMatch"}],
      "responses": {"200": {"description": "A page", "content": {"application/json": {"schema": {"type": "object", "additionalProperties": false, "required": ["experiments", "next_page_token"], "properties": {
        "experiments": {"type": "array", "items": {"$ref": "#/components/schemas/Experiment"}}, "next_page_token": {"type": ["string", "null"]}}}}}},
        "304": {"$ref": "#/components/responses/NotModified"}, "400": {"$ref": "#/components/responses/BadRequest"},
        "401": {"$ref": "#/components/responses/Unauthenticated"}}}},
    "/api/v1/experiments/{id}": {"get": {"summary": "One experiment, with its spec",
      "parameters": [{"$ref": "#/components/parameters/id"}, {"$ref": "#/components/parameters/ifNoneMatch"}],
      "responses": {"200": {"description": "The experiment", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Experiment"}}}},
                    "304": {"$ref": "#/components/responses/NotModified"}, "401": {"$ref": "#/components/responses/Unauthenticated"},
                    "404": {"$ref": "#/components/responses/NotFound"}}}},
    "/api/v1/experiments/{id}/metrics": {"get": {"summary": "Metric series; with max_points, each series is cut into max_points/2 step buckets keeping each bucket's minimum and maximum",
      "parameters": [{"$ref": "#/components/parameters/id"},
                     {"name": "keys", "in": "query", "description": "comma-separated; all keys when absent; a key the experiment has no series of is a 400 naming it", "schema": {"type": "string"}},
                     {"name": "since_step", "in": "query", "schema": {"type": "integer", "minimum": 0}},
                     {"name": "max_points", "in": "query", "schema": {"type": "integer", "minimum": 2}},
                     {"$ref": "#/components/parameters/ifNoneMatch"}],
      "responses": {"200": {"description": "Series", "content": {"application/json": {"schema": {"type": "object", "additionalProperties": false, "required": ["experiment_id", "series"], "properties": {
        "experiment_id": {"type": "string"}, "series": {"type": "array", "items": {"$ref": "#/components/schemas/Series"}}}}}}},
        "304": {"$ref": "#/components/responses/NotModified"}, "400": {"$ref": "#/components/responses/BadRequest"},
        "401": {"$ref": "#/components/responses/Unauthenticated"}, "404": {"$ref": "#/components/responses/NotFound"}}}},
    "/api/v1/experiments/{id}/checkpoints": {"get": {"summary": "Checkpoints, the policy and evaluation path plots",
      "parameters": [{"$ref": "#/components/parameters/id"}, {"$ref": "#/components/parameters/ifNoneMatch"}],
      "responses": {"200": {"description": "Artifacts", "content": {"application/json": {"schema": {"type": "object", "additionalProperties": false, "required": ["checkpoints"], "properties": {
        "checkpoints": {"type": "array", "items": {"$ref": "#/components/schemas/Checkpoint"}}}}}}},
        "304": {"$ref": "#/components/responses/NotModified"}, "401": {"$ref": "#/components/responses/Unauthenticated"},
        "404": {"$ref": "#/components/responses/NotFound"}}}},
    "/api/v1/experiments/{id}/policy": {"get": {"summary": "The trained policy (safetensors, or ?format=onnx for its ONNX model: input obs [N, obs_dim], output action [N, act_dim]); supports a single Range (and If-Range); ETag and x-sha256 carry the file's SHA-256",
      "parameters": [{"$ref": "#/components/parameters/id"},
                     {"name": "format", "in": "query", "schema": {"type": "string", "enum": ["safetensors", "onnx"], "default": "safetensors"}},
                     {"name": "from", "in": "query", "description": "`checkpoint`: the policy of the latest checkpoint of an ended run (a cancelled or failed one has no exported policy), as `coalition export --checkpoint` makes it", "schema": {"type": "string", "enum": ["policy", "checkpoint"], "default": "policy"}},
                     {"name": "Range", "in": "header", "schema": {"type": "string"}},
                     {"$ref": "#/components/parameters/ifNoneMatch"}],
      "responses": {"200": {"description": "The file"}, "206": {"description": "A range of the file"},
                    "304": {"$ref": "#/components/responses/NotModified"}, "401": {"$ref": "#/components/responses/Unauthenticated"},
                    "400": {"$ref": "#/components/responses/BadRequest"}, "404": {"$ref": "#/components/responses/NotFound"}, "416": {"description": "Range not satisfiable"}}}},
    "/api/v1/experiments/{id}/checkpoints/{checkpoint_id}/file": {"get": {"summary": "One stored artifact's file (a training checkpoint to resume or `coalition export --checkpoint` from, a policy, an evaluation plot); supports a single Range (and If-Range); ETag and x-sha256 carry its SHA-256",
      "parameters": [{"$ref": "#/components/parameters/id"},
                     {"name": "checkpoint_id", "in": "path", "required": true, "schema": {"type": "string"}},
                     {"name": "Range", "in": "header", "schema": {"type": "string"}},
                     {"$ref": "#/components/parameters/ifNoneMatch"}],
      "responses": {"200": {"description": "The file"}, "206": {"description": "A range of the file"},
                    "304": {"$ref": "#/components/responses/NotModified"}, "401": {"$ref": "#/components/responses/Unauthenticated"},
                    "404": {"$ref": "#/components/responses/NotFound"}, "416": {"description": "Range not satisfiable"}}}},
    "/api/v1/datasets": {"get": {"summary": "The tenant's datasets",
      "parameters": [{"$ref": "#/components/parameters/ifNoneMatch"}],
      "responses": {"200": {"description": "Datasets", "content": {"application/json": {"schema": {"type": "object", "additionalProperties": false, "required": ["datasets"], "properties": {
        "datasets": {"type": "array", "items": {"$ref": "#/components/schemas/Dataset"}}}}}}},
        "304": {"$ref": "#/components/responses/NotModified"}, "401": {"$ref": "#/components/responses/Unauthenticated"}}}},
    "/healthz": {"get": {"summary": "Liveness and database check", "security": [], "responses": {"200": {"description": "ok"}}}},
    "/metrics": {"get": {"summary": "Prometheus metrics", "security": [], "responses": {"200": {"description": "text exposition format"}}}}
  }
}"##;

#[cfg(test)]
mod tests {
    #[test]
    fn the_openapi_document_is_valid_json() {
        let v: serde_json::Value = serde_json::from_str(super::OPENAPI).unwrap();
        assert_eq!(v["openapi"], "3.1.0");
        assert!(v["paths"]["/api/v1/experiments/{id}/metrics"].is_object());
    }
}
