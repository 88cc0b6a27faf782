//! Credentials from request metadata: a tenant's API key, or the worker token.

use tonic::metadata::MetadataMap;

use crate::error::{Error, Result};
use crate::state::AppState;
use crate::store::{self, Tenant, sha256_hex};

/// The bearer token of `authorization: Bearer <token>`.
pub fn bearer(md: &MetadataMap) -> Result<&str> {
    let v = md
        .get("authorization")
        .ok_or_else(|| Error::Unauthenticated("missing `authorization: Bearer <api key>`".into()))?
        .to_str()
        .map_err(|_| Error::Unauthenticated("malformed authorization header".into()))?;
    v.strip_prefix("Bearer ")
        .map(str::trim)
        .filter(|k| !k.is_empty())
        .ok_or_else(|| Error::Unauthenticated("authorization must be `Bearer <api key>`".into()))
}

/// The tenant the request's API key belongs to.
pub async fn tenant(state: &AppState, md: &MetadataMap) -> Result<Tenant> {
    state.store.authenticate(bearer(md)?).await
}

/// The caller's tenant and its experiment `id`, with the experiment's summary when
/// `with_summary`, in one statement (Unauthenticated before NotFound, as [`tenant`] then
/// `Store::experiment`).
pub async fn experiment(
    state: &AppState,
    md: &MetadataMap,
    id: &str,
    with_summary: bool,
) -> Result<(Tenant, store::Experiment, store::Summary)> {
    state
        .store
        .authenticated_experiment(bearer(md)?, id, with_summary)
        .await
}

/// Checks the worker token.
pub fn worker(state: &AppState, md: &MetadataMap) -> Result<()> {
    let t = bearer(md)?;
    if sha256_hex(t.as_bytes()) == state.worker_token_hash {
        Ok(())
    } else {
        Err(Error::Unauthenticated("unknown worker token".into()))
    }
}
