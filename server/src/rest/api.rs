//! The JSON API under `/api/v1`: experiments, metric series (optionally down-sampled),
//! checkpoints, datasets, and the policy download with HTTP Range support.

use std::collections::HashMap;
use std::sync::Arc;

use axum::body::Body;
use axum::extract::{FromRequestParts, Path, Query, State};
use axum::http::request::Parts;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use tokio::io::{AsyncReadExt, AsyncSeekExt};

use super::auth;
use super::error::{ApiError, ApiResult};
use crate::error::Error;
use crate::policy_files::{self, PolicyFormat, PolicySource, ServedFile};
use crate::state::AppState;
use crate::store::{self, ExperimentState};

/// An experiment as JSON.
#[derive(Debug, Serialize)]
pub struct ExperimentJson {
    id: String,
    name: String,
    state: String,
    priority: i64,
    tags: Vec<String>,
    attempt: i64,
    max_attempts: i64,
    env_steps: i64,
    budget_env_steps: i64,
    progress: f64,
    error: Option<String>,
    cancel_requested: bool,
    created_unix_ms: i64,
    started_unix_ms: Option<i64>,
    finished_unix_ms: Option<i64>,
    dataset_id: Option<String>,
    /// Left out of list items unless `?view=full` (≈ 2 KB each, heavy for polling).
    #[serde(skip_serializing_if = "Option::is_none")]
    spec_toml: Option<String>,
    latest_eval: Option<EvaluationJson>,
}

/// The latest deterministic evaluation as JSON.
#[derive(Debug, Serialize)]
pub struct EvaluationJson {
    step: u64,
    completion_rate: f64,
    mean_return: f64,
    mean_steps: f64,
}

impl ExperimentJson {
    /// The JSON form of `e` with its latest evaluation, and its spec when `with_spec`.
    fn new(e: &store::Experiment, latest_eval: Option<store::Evaluation>, with_spec: bool) -> Self {
        let latest_eval = latest_eval.map(|v| EvaluationJson {
            step: v.step,
            completion_rate: v.completion_rate,
            mean_return: v.mean_return,
            mean_steps: v.mean_steps,
        });
        Self {
            id: e.id.clone(),
            name: e.name.clone(),
            state: e.state.clone(),
            priority: e.priority,
            tags: e.tags(),
            attempt: e.attempt,
            max_attempts: e.max_attempts,
            env_steps: e.env_steps,
            budget_env_steps: e.budget_env_steps,
            progress: progress(e),
            error: e.error.clone(),
            cancel_requested: e.cancel_requested,
            created_unix_ms: e.created_at,
            started_unix_ms: e.started_at,
            finished_unix_ms: e.finished_at,
            dataset_id: e.dataset_id.clone(),
            spec_toml: with_spec.then(|| e.spec_toml.clone()),
            latest_eval,
        }
    }
}

/// A JSON answer with a weak `ETag` (a hash of the body), or `304 Not Modified` when the
/// request's `If-None-Match` already names it — so a polling dashboard re-downloads a series
/// or a list only when it changed.
fn json_with_etag(headers: &HeaderMap, body: &impl Serialize) -> ApiResult<Response> {
    use sha2::Digest;
    let bytes = serde_json::to_vec(body).map_err(|e| Error::Internal(e.to_string()))?;
    let digest = sha2::Sha256::digest(&bytes);
    let etag = format!("W/\"{}\"", hex::encode(&digest[..12]));
    let mut resp = if if_none_match(headers, &etag) {
        StatusCode::NOT_MODIFIED.into_response()
    } else {
        let mut r = Response::new(Body::from(bytes));
        r.headers_mut().insert(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/json"),
        );
        r
    };
    if let Ok(v) = HeaderValue::from_str(&etag) {
        resp.headers_mut().insert(header::ETAG, v);
    }
    Ok(resp)
}

/// Whether `If-None-Match` lists `etag` (weak comparison, RFC 9110 §13.1.2) or is `*`.
fn if_none_match(headers: &HeaderMap, etag: &str) -> bool {
    let opaque = |t: &str| t.trim().trim_start_matches("W/").to_string();
    headers
        .get_all(header::IF_NONE_MATCH)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .any(|t| t.trim() == "*" || opaque(t) == opaque(etag))
}

/// Fraction of the budget done, [0, 1].
pub fn progress(e: &store::Experiment) -> f64 {
    fraction(e.env_steps, e.budget_env_steps)
}

/// `steps` of `budget`, in [0, 1].
pub fn fraction(steps: i64, budget: i64) -> f64 {
    if budget <= 0 {
        0.0
    } else {
        (steps as f64 / budget as f64).clamp(0.0, 1.0)
    }
}

/// A request's query parameters as text; each handler parses the ones it reads, so a bad value
/// is refused with the documented JSON error naming the parameter (axum's typed `Query`
/// answered text/plain for `?page_size=-1` or `abc`).
#[derive(Debug)]
pub struct Params(HashMap<String, String>);

impl<S: Send + Sync> FromRequestParts<S> for Params {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        match Query::<HashMap<String, String>>::from_request_parts(parts, state).await {
            Ok(Query(m)) => Ok(Params(m)),
            Err(e) => Err(ApiError(Error::invalid("query", e.body_text()))),
        }
    }
}

impl Params {
    /// A text parameter, if given.
    fn text(&self, name: &str) -> Option<&str> {
        self.0.get(name).map(String::as_str)
    }

    /// A whole-number parameter in `[0, max]`, if given.
    fn number<T: TryFrom<u64>>(&self, name: &str, max: u64) -> Result<Option<T>, ApiError> {
        let Some(v) = self.text(name) else {
            return Ok(None);
        };
        let bad = || {
            let range = if max >= u32::MAX as u64 {
                "a non-negative whole number".to_string()
            } else {
                format!("a whole number in [0, {max}]")
            };
            ApiError(Error::invalid(name, format!("must be {range} (got `{v}`)")))
        };
        let n: u64 = v.trim().parse().map_err(|_| bad())?;
        if n > max {
            return Err(bad());
        }
        T::try_from(n).map(Some).map_err(|_| bad())
    }
}

/// `GET /api/v1/experiments`
pub async fn list_experiments(
    State(s): State<Arc<AppState>>,
    headers: HeaderMap,
    q: Params,
) -> ApiResult<Response> {
    let t = auth::tenant(&s, &headers).await?;
    let with_spec = match q.text("view").unwrap_or("summary") {
        "summary" => false,
        "full" => true,
        other => {
            return Err(ApiError(Error::invalid(
                "view",
                format!("must be `summary` or `full` (got `{other}`)"),
            )));
        }
    };
    let state = q
        .text("state")
        .filter(|v| !v.is_empty())
        .map(str::parse::<ExperimentState>)
        .transpose()?;
    // Larger sizes are capped to 100 by the store, as over gRPC.
    let page_size: u32 = q.number("page_size", u32::MAX as u64)?.unwrap_or(0);
    let page = s
        .store
        .list_experiments(&t.id, state, page_size, q.text("page_token"))
        .await?;
    // Each page row came with its summary (one statement for the page).
    let list: Vec<ExperimentJson> = page
        .experiments
        .iter()
        .zip(page.summaries)
        .map(|(e, sum)| ExperimentJson::new(e, sum.latest_eval, with_spec))
        .collect();
    json_with_etag(
        &headers,
        &serde_json::json!({"experiments": list, "next_page_token": page.next_page_token}),
    )
}

/// The caller's experiment `id` (NOT_FOUND for another tenant's, as gRPC answers).
async fn own_experiment(
    s: &AppState,
    headers: &HeaderMap,
    id: &str,
) -> ApiResult<store::Experiment> {
    let t = auth::tenant(s, headers).await?;
    Ok(s.store.experiment(&t.id, id).await?)
}

/// `GET /api/v1/experiments/{id}`
pub async fn get_experiment(
    State(s): State<Arc<AppState>>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    let t = auth::tenant(&s, &headers).await?;
    let (e, summary) = s.store.experiment_with_summary(&t.id, &id).await?;
    json_with_etag(
        &headers,
        &ExperimentJson::new(&e, summary.latest_eval, true),
    )
}

/// One series as JSON.
#[derive(Debug, Serialize)]
pub struct SeriesJson {
    key: String,
    steps: Vec<u64>,
    #[serde(serialize_with = "numbers_or_infinity")]
    values: Vec<f64>,
}

/// JSON has no infinity, and serde_json writes ±inf as `null` — which gRPC clients see as the
/// value itself and REST clients could not tell from a missing one. Infinite values go out as
/// the strings `"Infinity"` / `"-Infinity"` (what JavaScript's `Number()` reads); NaN is
/// refused at ingest, so every other value is a finite number.
fn numbers_or_infinity<S: serde::Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
    use serde::ser::SerializeSeq;
    let mut seq = s.serialize_seq(Some(v.len()))?;
    for x in v {
        if x.is_infinite() {
            seq.serialize_element(if *x > 0.0 { "Infinity" } else { "-Infinity" })?;
        } else {
            seq.serialize_element(x)?;
        }
    }
    seq.end()
}

/// `GET /api/v1/experiments/{id}/metrics`: every point, or at most `max_points` per key
/// (each bucket's minimum and maximum kept).
pub async fn metrics(
    State(s): State<Arc<AppState>>,
    headers: HeaderMap,
    Path(id): Path<String>,
    q: Params,
) -> ApiResult<Response> {
    let e = own_experiment(&s, &headers, &id).await?;
    let keys: Vec<String> = q
        .text("keys")
        .map(|k| {
            k.split(',')
                .map(str::trim)
                .filter(|k| !k.is_empty())
                .map(String::from)
                .collect()
        })
        .unwrap_or_default();
    if !keys.is_empty() {
        let known = s.store.metric_keys(&e.id).await?;
        let unknown: Vec<&str> = keys
            .iter()
            .filter(|k| known.binary_search(k).is_err())
            .map(String::as_str)
            .collect();
        if !unknown.is_empty() {
            return Err(ApiError(Error::invalid(
                "keys",
                format!(
                    "no series `{}` in this experiment (it has {} keys; list them with no `keys`)",
                    unknown.join("`, `"),
                    known.len()
                ),
            )));
        }
    }
    let since: u64 = q.number("since_step", i64::MAX as u64)?.unwrap_or(0);
    let max_points: Option<usize> = q.number("max_points", u64::MAX)?;
    let series = match max_points {
        Some(m) => s.store.series_downsampled(&e.id, &keys, since, m).await?,
        None => s.store.series(&e.id, &keys, since, None).await?,
    };
    let out: Vec<SeriesJson> = series
        .into_iter()
        .map(|s| SeriesJson {
            key: s.key,
            steps: s.points.iter().map(|p| p.0).collect(),
            values: s.points.iter().map(|p| p.1).collect(),
        })
        .collect();
    json_with_etag(
        &headers,
        &serde_json::json!({"experiment_id": e.id, "series": out}),
    )
}

/// A checkpoint as JSON.
#[derive(Debug, Serialize)]
pub struct CheckpointJson {
    id: String,
    kind: String,
    step: i64,
    size_bytes: i64,
    sha256: String,
    created_unix_ms: i64,
    /// Where the file downloads.
    download_url: String,
}

/// `GET /api/v1/experiments/{id}/checkpoints`
pub async fn checkpoints(
    State(s): State<Arc<AppState>>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    let e = own_experiment(&s, &headers, &id).await?;
    let cs: Vec<CheckpointJson> = s
        .store
        .checkpoints(&e.id)
        .await?
        .into_iter()
        .map(|c| CheckpointJson {
            download_url: format!("/api/v1/experiments/{}/checkpoints/{}/file", e.id, c.id),
            id: c.id,
            kind: c.kind,
            step: c.step,
            size_bytes: c.size_bytes,
            sha256: c.sha256,
            created_unix_ms: c.created_at,
        })
        .collect();
    json_with_etag(&headers, &serde_json::json!({"checkpoints": cs}))
}

/// `GET /api/v1/experiments/{id}/checkpoints/{checkpoint_id}/file`: one stored artifact (a
/// training checkpoint to resume or export from, a policy, an evaluation plot), downloaded as
/// the policy route sends files.
pub async fn checkpoint_file(
    State(s): State<Arc<AppState>>,
    headers: HeaderMap,
    Path((id, checkpoint_id)): Path<(String, String)>,
) -> ApiResult<Response> {
    let e = own_experiment(&s, &headers, &id).await?;
    let c = s.store.checkpoint(&e.id, &checkpoint_id).await?;
    let ext = c.path.rsplit('.').next().unwrap_or("bin").to_string();
    let file = ServedFile {
        path: s.store.artifact_path(&c.path),
        size: c.size_bytes as u64,
        sha256: c.sha256.clone(),
    };
    let name = format!("{}-{}-{}.{ext}", e.id, c.kind, c.step);
    Ok(send_file(&headers, file, &name).await?)
}

/// `GET /api/v1/datasets`
pub async fn datasets(State(s): State<Arc<AppState>>, headers: HeaderMap) -> ApiResult<Response> {
    let t = auth::tenant(&s, &headers).await?;
    let ds: Vec<serde_json::Value> = s
        .store
        .datasets(&t.id)
        .await?
        .into_iter()
        .map(|d| {
            serde_json::json!({"id": d.id, "name": d.name, "size_bytes": d.size_bytes,
                               "sha256": d.sha256, "created_unix_ms": d.created_at})
        })
        .collect();
    json_with_etag(&headers, &serde_json::json!({"datasets": ds}))
}

/// Parses a single `bytes=` range against a file of `size` bytes: `(start, end_inclusive)`.
pub fn parse_range(v: &str, size: u64) -> Option<(u64, u64)> {
    let spec = v.trim().strip_prefix("bytes=")?;
    if spec.contains(',') || size == 0 {
        return None;
    }
    let (a, b) = spec.split_once('-')?;
    let (start, end) = match (a.trim(), b.trim()) {
        ("", suffix) => {
            let n: u64 = suffix.parse().ok()?;
            if n == 0 {
                return None;
            }
            (size.saturating_sub(n), size - 1)
        }
        (s, "") => (s.parse().ok()?, size - 1),
        (s, e) => (s.parse().ok()?, e.parse::<u64>().ok()?.min(size - 1)),
    };
    (start <= end && start < size).then_some((start, end))
}

/// `GET /api/v1/experiments/{id}/policy[?format=onnx]`: the policy file (safetensors, or its
/// ONNX model); honours a single `Range`.
pub async fn policy(
    State(s): State<Arc<AppState>>,
    headers: HeaderMap,
    Path(id): Path<String>,
    q: Params,
) -> ApiResult<Response> {
    let format = PolicyFormat::parse(q.text("format").unwrap_or(""))?;
    let e = own_experiment(&s, &headers, &id).await?;
    let source = PolicySource::parse("from", q.text("from").unwrap_or(""))?;
    let (file, _) = policy_files::policy_file(&s.store, &e, (source, "from"), format).await?;
    let name = format!("{}-policy.{}", e.id, format.extension());
    Ok(send_file(&headers, file, &name).await?)
}

/// Sends `file` as `name` with the download contract of every artifact route: a single
/// `Range` (honoured under a matching `If-Range`), `ETag` = its SHA-256 (`If-None-Match` →
/// 304) and `x-sha256`.
async fn send_file(headers: &HeaderMap, file: ServedFile, name: &str) -> Result<Response, Error> {
    let size = file.size;
    let etag = format!("\"{}\"", file.sha256);
    if if_none_match(headers, &etag) {
        let mut resp = StatusCode::NOT_MODIFIED.into_response();
        if let Ok(v) = HeaderValue::from_str(&etag) {
            resp.headers_mut().insert(header::ETAG, v);
        }
        return Ok(resp);
    }
    // RFC 9110 §13.1.5: a Range under an If-Range that does not match the current
    // representation (a strong ETag compare; we send no Last-Modified, so a date never
    // matches) is ignored, and the whole file is sent with 200.
    let if_range_holds = headers
        .get(header::IF_RANGE)
        .is_none_or(|v| v.to_str().is_ok_and(|v| v.trim() == etag));
    let range = headers
        .get(header::RANGE)
        .and_then(|v| v.to_str().ok())
        .filter(|_| if_range_holds);
    let (status, start, end) = match range {
        None => (StatusCode::OK, 0, size.saturating_sub(1)),
        Some(r) => match parse_range(r, size) {
            Some((a, b)) => (StatusCode::PARTIAL_CONTENT, a, b),
            None => {
                let mut resp = StatusCode::RANGE_NOT_SATISFIABLE.into_response();
                if let Ok(v) = HeaderValue::from_str(&format!("bytes */{size}")) {
                    resp.headers_mut().insert(header::CONTENT_RANGE, v);
                }
                return Ok(resp);
            }
        },
    };
    let len = if size == 0 { 0 } else { end - start + 1 };
    let mut f = tokio::fs::File::open(&file.path)
        .await
        .map_err(Error::from)?;
    f.seek(std::io::SeekFrom::Start(start))
        .await
        .map_err(Error::from)?;
    let stream = chunks(f.take(len));
    let mut resp = Response::new(Body::from_stream(stream));
    *resp.status_mut() = status;
    let h = resp.headers_mut();
    let set = |h: &mut HeaderMap, k: header::HeaderName, v: String| {
        if let Ok(v) = HeaderValue::from_str(&v) {
            h.insert(k, v);
        }
    };
    set(h, header::CONTENT_TYPE, "application/octet-stream".into());
    set(h, header::CONTENT_LENGTH, len.to_string());
    set(h, header::ACCEPT_RANGES, "bytes".into());
    set(h, header::ETAG, etag);
    set(
        h,
        header::CONTENT_DISPOSITION,
        format!("attachment; filename=\"{name}\""),
    );
    set(h, header::HeaderName::from_static("x-sha256"), file.sha256);
    if status == StatusCode::PARTIAL_CONTENT {
        set(
            h,
            header::CONTENT_RANGE,
            format!("bytes {start}-{end}/{size}"),
        );
    }
    Ok(resp)
}

/// A reader as a stream of 256 KiB chunks.
fn chunks<R: tokio::io::AsyncRead + Unpin + Send + 'static>(
    r: R,
) -> impl tokio_stream::Stream<Item = std::io::Result<Vec<u8>>> + Send {
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    tokio::spawn(async move {
        let mut r = r;
        loop {
            let mut buf = vec![0u8; 256 << 10];
            match r.read(&mut buf).await {
                Ok(0) => break,
                Ok(n) => {
                    buf.truncate(n);
                    if tx.send(Ok(buf)).await.is_err() {
                        break;
                    }
                }
                Err(e) => {
                    let _ = tx.send(Err(e)).await;
                    break;
                }
            }
        }
    });
    tokio_stream::wrappers::ReceiverStream::new(rx)
}

#[cfg(test)]
mod tests {
    use super::parse_range;

    #[test]
    fn ranges_parse_like_rfc_9110() {
        assert_eq!(parse_range("bytes=0-9", 100), Some((0, 9)));
        assert_eq!(parse_range("bytes=90-", 100), Some((90, 99)));
        assert_eq!(parse_range("bytes=-10", 100), Some((90, 99)));
        assert_eq!(parse_range("bytes=50-500", 100), Some((50, 99)));
        assert_eq!(parse_range("bytes=100-", 100), None);
        assert_eq!(parse_range("bytes=5-2", 100), None);
        assert_eq!(parse_range("bytes=0-1,3-4", 100), None);
        assert_eq!(parse_range("items=0-1", 100), None);
    }
}
