//! Receiving a download stream into a file (checked against the announced size and SHA-256)
//! and hashing.

use std::io::Write;
use std::path::Path;

use coalition_proto::v1 as pb;
use sha2::Digest;

use super::JobError;

/// Bytes per upload chunk.
pub const CHUNK: usize = 1 << 20;

/// SHA-256, lowercase hex.
pub fn sha256_hex(b: &[u8]) -> String {
    hex::encode(sha2::Sha256::digest(b))
}

/// Writes a whole download (offset 0) to `out`, via a temporary name.
pub async fn receive(
    what: &str,
    mut s: tonic::Streaming<pb::DownloadChunk>,
    out: &Path,
) -> Result<(), JobError> {
    use pb::download_chunk::Chunk;
    let info = match s
        .message()
        .await
        .map_err(|e| JobError::rpc("download", e))?
    {
        Some(pb::DownloadChunk {
            chunk: Some(Chunk::Info(i)),
        }) => i,
        _ => return Err(JobError::CorruptDownload(what.into())),
    };
    let tmp = out.with_extension("part");
    let mut f = std::fs::File::create(&tmp)?;
    let mut h = sha2::Sha256::new();
    let mut n = 0u64;
    while let Some(m) = s
        .message()
        .await
        .map_err(|e| JobError::rpc("download", e))?
    {
        if let Some(Chunk::Data(d)) = m.chunk {
            f.write_all(&d)?;
            h.update(&d);
            n += d.len() as u64;
        }
    }
    f.sync_all()?;
    if n != info.size_bytes || hex::encode(h.finalize()) != info.sha256 {
        let _ = std::fs::remove_file(&tmp);
        return Err(JobError::CorruptDownload(what.into()));
    }
    std::fs::rename(&tmp, out)?;
    Ok(())
}
