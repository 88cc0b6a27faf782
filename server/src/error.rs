//! The service's error type: what went wrong, in the categories the gRPC and REST boundaries map
//! to status codes (each boundary maps it exactly once; internal details go to the log only).

/// An error of the store, the queue or a request handler.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A spec field or request argument is out of range; `field` is its dotted path.
    #[error("invalid argument `{field}`: {message}")]
    InvalidArgument {
        /// Dotted path of the field, e.g. `ppo.clip_coef`.
        field: String,
        /// What is allowed, and what was given.
        message: String,
    },
    /// No valid credentials.
    #[error("unauthenticated: {0}")]
    Unauthenticated(String),
    /// The resource does not exist, or belongs to another tenant (the two are not told apart).
    #[error("{0} not found")]
    NotFound(String),
    /// The operation is not allowed in the resource's current state.
    #[error("failed precondition: {0}")]
    FailedPrecondition(String),
    /// A tenant quota or a size limit is full.
    #[error("resource exhausted: {0}")]
    ResourceExhausted(String),
    /// The lease token is not (or no longer) the job's current one.
    #[error("lease is not held: the job was re-leased, ended or never leased with this token")]
    LeaseLost,
    /// The database failed.
    #[error("database error: {0}")]
    Db(#[from] sqlx::Error),
    /// Applying the migrations failed.
    #[error("migration error: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    /// A file operation failed.
    #[error("i/o error: {0}")]
    Io(#[from] std::io::Error),
    /// Anything else internal (a corrupt row, a broken invariant).
    #[error("internal error: {0}")]
    Internal(String),
}

impl Error {
    /// An [`Error::InvalidArgument`] for `field`.
    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        Error::InvalidArgument {
            field: field.into(),
            message: message.into(),
        }
    }

    /// True for errors whose details must stay in the log (database, i/o, internal).
    pub fn is_internal(&self) -> bool {
        matches!(
            self,
            Error::Db(_) | Error::Migrate(_) | Error::Io(_) | Error::Internal(_)
        )
    }
}

/// Refuses text outside 1 to `max` characters. Characters are counted as Unicode scalar values,
/// not UTF-8 bytes: "1–128 characters" admits 128 `é`s (256 bytes).
pub fn check_chars(field: impl Into<String>, text: &str, max: usize) -> Result<()> {
    let n = text.chars().count();
    if n == 0 || n > max {
        return Err(Error::invalid(
            field,
            format!("must be 1 to {max} characters (got {n})"),
        ));
    }
    Ok(())
}

/// The crate's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;
