//! Who is asking: `Authorization: Bearer <key>` (scripts) or the HttpOnly `coalition_key`
//! cookie set by the login form (browsers). The key is never accepted in a URL.

use axum::http::HeaderMap;
use axum::http::header::{AUTHORIZATION, COOKIE};

use crate::error::{Error, Result};
use crate::state::AppState;
use crate::store::Tenant;

/// Name of the session cookie.
pub const COOKIE_NAME: &str = "coalition_key";

/// The key a request carries, if any.
pub fn key(headers: &HeaderMap) -> Option<String> {
    if let Some(v) = headers.get(AUTHORIZATION).and_then(|v| v.to_str().ok())
        && let Some(k) = v.strip_prefix("Bearer ")
    {
        return Some(k.trim().to_string());
    }
    headers
        .get_all(COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|c| c.trim().split_once('='))
        .find(|(n, _)| *n == COOKIE_NAME)
        .map(|(_, v)| v.to_string())
}

/// The tenant of the request; `Unauthenticated` without a valid key.
pub async fn tenant(state: &AppState, headers: &HeaderMap) -> Result<Tenant> {
    let k = key(headers).ok_or_else(|| {
        Error::Unauthenticated("send `Authorization: Bearer <api key>` or log in".into())
    })?;
    state.store.authenticate(&k).await
}

/// `Set-Cookie` value that stores `key` for the session.
pub fn set_cookie(key: &str) -> String {
    format!("{COOKIE_NAME}={key}; HttpOnly; SameSite=Strict; Path=/; Max-Age=2592000")
}

/// `Set-Cookie` value that removes the session.
pub fn clear_cookie() -> String {
    format!("{COOKIE_NAME}=; HttpOnly; SameSite=Strict; Path=/; Max-Age=0")
}
