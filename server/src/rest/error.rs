//! The one REST error type: [`Error`] as an HTTP status and a JSON body. Internal details are
//! logged here and reach the client only as "internal error".

use axum::Json;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};

use crate::error::Error;

/// An error answer of the REST API.
#[derive(Debug)]
pub struct ApiError(pub Error);

impl From<Error> for ApiError {
    fn from(e: Error) -> Self {
        ApiError(e)
    }
}

impl ApiError {
    /// The HTTP status and the client-facing code and message.
    pub fn parts(&self) -> (StatusCode, &'static str, String) {
        match &self.0 {
            Error::InvalidArgument { field, message } => (
                StatusCode::BAD_REQUEST,
                "invalid_argument",
                format!("invalid `{field}`: {message}"),
            ),
            Error::Unauthenticated(m) => (StatusCode::UNAUTHORIZED, "unauthenticated", m.clone()),
            Error::NotFound(m) => (StatusCode::NOT_FOUND, "not_found", format!("{m} not found")),
            Error::FailedPrecondition(m) => {
                (StatusCode::CONFLICT, "failed_precondition", m.clone())
            }
            Error::ResourceExhausted(m) => (
                StatusCode::TOO_MANY_REQUESTS,
                "resource_exhausted",
                m.clone(),
            ),
            Error::LeaseLost => (
                StatusCode::CONFLICT,
                "failed_precondition",
                Error::LeaseLost.to_string(),
            ),
            internal => {
                tracing::error!(error = %internal, "request failed");
                (
                    StatusCode::INTERNAL_SERVER_ERROR,
                    "internal",
                    "internal error".into(),
                )
            }
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let (status, code, message) = self.parts();
        (
            status,
            Json(serde_json::json!({"error": {"code": code, "message": message}})),
        )
            .into_response()
    }
}

/// Handler result.
pub type ApiResult<T> = Result<T, ApiError>;
