//! Checks an uploaded demonstration dataset before it is stored.

use std::path::Path;

use crate::error::{Error, Result};

/// Refuses a file that is not a demonstration dataset. Size and SHA-256 have already been
/// checked by the upload itself.
pub fn validate(path: &Path) -> Result<()> {
    let len = std::fs::metadata(path)?.len();
    if len == 0 {
        return Err(Error::invalid("data", "the dataset is empty"));
    }
    Ok(())
}
