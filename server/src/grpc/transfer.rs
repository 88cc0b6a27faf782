//! Moving files over gRPC streams: downloads (an `info` header, then ≤ 1 MiB chunks from an
//! offset) and the receiving side of uploads (into a size-limited, hashed temporary file).

use std::io::SeekFrom;
use std::path::PathBuf;

use coalition_proto::v1 as pb;
use tokio::io::{AsyncReadExt, AsyncSeekExt};
use tokio_stream::StreamExt;
use tokio_stream::wrappers::ReceiverStream;

use crate::error::{Error, Result};
use crate::store::artifacts::{Upload, Verified};

/// Bytes per download chunk (well under gRPC's 4 MiB message limit).
pub const CHUNK: usize = 1 << 20;

/// A download stream.
pub type DownloadStream = ReceiverStream<std::result::Result<pb::DownloadChunk, tonic::Status>>;

/// Streams `path` from `offset`: first its size and SHA-256 (from the database), then data.
pub fn download(
    path: PathBuf,
    size: u64,
    sha256: String,
    step: u64,
    offset: u64,
) -> Result<DownloadStream> {
    if offset > size {
        return Err(Error::invalid(
            "offset",
            format!("must be in [0, {size}] (got {offset})"),
        ));
    }
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    tokio::spawn(async move {
        let info = pb::DownloadChunk {
            chunk: Some(pb::download_chunk::Chunk::Info(pb::ArtifactInfo {
                size_bytes: size,
                sha256,
                offset,
                step,
            })),
        };
        if tx.send(Ok(info)).await.is_err() {
            return;
        }
        let res: std::io::Result<()> = async {
            let mut f = tokio::fs::File::open(&path).await?;
            f.seek(SeekFrom::Start(offset)).await?;
            let mut left = size - offset;
            while left > 0 {
                let mut buf = vec![0u8; CHUNK.min(left as usize)];
                f.read_exact(&mut buf).await?;
                left -= buf.len() as u64;
                let msg = pb::DownloadChunk {
                    chunk: Some(pb::download_chunk::Chunk::Data(buf)),
                };
                if tx.send(Ok(msg)).await.is_err() {
                    break;
                }
            }
            Ok(())
        }
        .await;
        if let Err(e) = res {
            tracing::error!(path = %path.display(), error = %e, "artifact read failed");
            let _ = tx
                .send(Err(tonic::Status::internal("internal error")))
                .await;
        }
    });
    Ok(ReceiverStream::new(rx))
}

/// Writes the messages that follow an upload's header into `up` and finishes it; `data` is a
/// message's bytes, `None` for anything but data (refused: only data may follow the header).
pub async fn receive<M>(
    mut up: Upload,
    mut s: tonic::Streaming<M>,
    data: impl Fn(M) -> Option<Vec<u8>>,
) -> Result<Verified> {
    while let Some(m) = s.next().await {
        match data(m.map_err(interrupted)?) {
            Some(d) => up.write(&d)?,
            None => return Err(Error::invalid("data", "only data may follow the header")),
        }
    }
    up.finish()
}

/// A stream error while receiving an upload: the client went away or sent garbage.
pub fn interrupted(e: tonic::Status) -> Error {
    Error::invalid("data", format!("upload interrupted: {}", e.message()))
}
