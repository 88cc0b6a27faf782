//! The error of a refused spec field (a dotted path and what is allowed), the TOML reader
//! that names the field of a parse error, and the range checks every validation uses.

use std::fmt::Display;

/// An invalid configuration: which field (a dotted path), and what is allowed. The trainer's
/// experiment spec reuses this type, so every config error of the project reads the same.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("`{field}` {message}")]
pub struct ConfigError {
    field: String,
    message: String,
}

impl ConfigError {
    /// A new error for `field` (a dotted path such as `reward.ugv_step`).
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            message: message.into(),
        }
    }

    /// The dotted path of the offending field, e.g. `"reward.ugv_step"`.
    pub fn field(&self) -> &str {
        &self.field
    }

    /// What is allowed, and what was given.
    pub fn message(&self) -> &str {
        &self.message
    }

    /// The same error for a config nested under `prefix` (e.g. `env` ⇒ `env.reward.ugv_step`).
    #[must_use]
    pub fn within(self, prefix: &str) -> Self {
        Self {
            field: format!("{prefix}.{}", self.field),
            message: self.message,
        }
    }
}

/// Parses a TOML document into `T` (unknown fields refused by `T`'s serde attributes), naming
/// the field of a parse error by its dotted key, or `fallback` when the error has no position.
pub fn parse_toml<T: serde::de::DeserializeOwned>(
    doc: &str,
    fallback: &str,
) -> Result<T, ConfigError> {
    toml::from_str(doc).map_err(|e| {
        let field = e
            .span()
            .map(|sp| toml_key_at(doc, sp.start))
            .filter(|f| !f.is_empty())
            .unwrap_or_else(|| fallback.to_string());
        ConfigError::new(field, e.message().to_string())
    })
}

/// The dotted key of the TOML line holding byte `pos`: the `[table]` header above it, then
/// the key before `=`; a header line names its own table; empty when there is no key.
fn toml_key_at(doc: &str, pos: usize) -> String {
    let pos = pos.min(doc.len());
    let line_start = doc[..pos].rfind('\n').map_or(0, |i| i + 1);
    let line = doc[line_start..].lines().next().unwrap_or("");
    let key = line.split('=').next().unwrap_or("").trim();
    let key = key.trim_matches(['[', ']']).trim();
    let table = doc[..line_start]
        .lines()
        .rev()
        .map(str::trim)
        .find(|l| l.starts_with('[') && l.ends_with(']'))
        .map(|l| l.trim_matches(['[', ']']).trim());
    match table {
        Some(t) if !key.is_empty() && !line.trim_start().starts_with('[') => format!("{t}.{key}"),
        _ => key.to_string(),
    }
}

/// Checks that `v` is a finite number in [lo, hi].
pub(crate) fn number_in<T>(field: &str, v: T, lo: T, hi: T) -> Result<(), ConfigError>
where
    T: Into<f64> + Copy + Display + PartialOrd,
{
    if v.into().is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(ConfigError::new(
            field,
            format!("must be a finite number in [{lo}, {hi}] (got {v})"),
        ))
    }
}

/// Checks that the integer `v` is in [lo, hi].
pub(crate) fn integer_in<T: Copy + Display + PartialOrd>(
    field: &str,
    v: T,
    lo: T,
    hi: T,
) -> Result<(), ConfigError> {
    if v >= lo && v <= hi {
        Ok(())
    } else {
        Err(ConfigError::new(
            field,
            format!("must be an integer in [{lo}, {hi}] (got {v})"),
        ))
    }
}
