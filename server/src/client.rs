//! A gRPC client of the public `Experiments` service, for the CLI, `quickstart` and tests:
//! the API key rides on every call, downloads are resumable and checked against their SHA-256.

use std::io::Write;
use std::path::Path;
use std::time::Duration;

use coalition_proto::v1 as pb;
use coalition_proto::v1::experiments_client::ExperimentsClient;
use coalition_worker::job::{TlsClient, endpoint};
use sha2::Digest;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;

/// What a client call can fail with.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The address or key is malformed.
    #[error("{0}")]
    Config(String),
    /// The server could not be reached.
    #[error("cannot reach {addr}: {source}")]
    Connect {
        /// The address.
        addr: String,
        /// Why.
        source: tonic::transport::Error,
    },
    /// The server refused the call: its code name and message, one line (the status is not
    /// also chained as a source, which printed it twice), with a hint where the cause is
    /// likely to be the address.
    #[error("{:?}: {}{}", .0.code(), .0.message(), status_hint(.0))]
    Status(tonic::Status),
    /// A downloaded file does not match its SHA-256.
    #[error("download corrupt: expected SHA-256 {expected}, got {got}")]
    Corrupt {
        /// Announced.
        expected: String,
        /// Computed.
        got: String,
    },
    /// Local file trouble.
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
}

impl From<tonic::Status> for ClientError {
    fn from(s: tonic::Status) -> Self {
        Self::Status(s)
    }
}

/// What to check when a status says the peer is not our gRPC server.
fn status_hint(s: &tonic::Status) -> &'static str {
    if s.message().contains("grpc-status header missing") {
        " (is --server the HTTP dashboard port? The gRPC port is the one `serve` prints as \"grpc\", 50051 by default)"
    } else {
        ""
    }
}

/// `addr` with `http://` added when it names no scheme (`host:port`).
pub fn with_scheme(addr: &str) -> String {
    if addr.contains("://") {
        addr.to_string()
    } else {
        format!("http://{addr}")
    }
}

/// Adds `authorization: Bearer <key>`.
#[derive(Debug, Clone)]
pub struct Bearer(Option<MetadataValue<Ascii>>);

impl Bearer {
    /// Credentials `Bearer <token>`.
    pub fn new(token: &str) -> Result<Self, ClientError> {
        let v = format!("Bearer {token}")
            .parse()
            .map_err(|_| ClientError::Config("token is not ASCII".into()))?;
        Ok(Self(Some(v)))
    }
}

impl Interceptor for Bearer {
    fn call(&mut self, mut req: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(v) = &self.0 {
            req.metadata_mut().insert("authorization", v.clone());
        }
        Ok(req)
    }
}

/// The generated client with the key attached.
pub type Raw = ExperimentsClient<InterceptedService<Channel, Bearer>>;

/// An `Experiments` client.
#[derive(Debug, Clone)]
pub struct Client {
    /// The generated client, for calls without a helper.
    pub raw: Raw,
}

impl Client {
    /// Connects to `addr` (`http://host:port`, or `host:port`) with API key `key` (None: no
    /// credentials).
    pub async fn connect(addr: &str, key: Option<&str>) -> Result<Self, ClientError> {
        Self::connect_tls(addr, key, &TlsClient::default()).await
    }

    /// [`Client::connect`] to an `https://` address, verifying its certificate as `tls` says.
    pub async fn connect_tls(
        addr: &str,
        key: Option<&str>,
        tls: &TlsClient,
    ) -> Result<Self, ClientError> {
        let addr = &with_scheme(addr);
        let ep = endpoint(addr, tls)
            .map_err(ClientError::Config)?
            .connect_timeout(Duration::from_secs(5))
            .tcp_nodelay(true);
        let channel = ep.connect().await.map_err(|source| ClientError::Connect {
            addr: addr.to_string(),
            source,
        })?;
        let value = match key {
            Some(k) => Some(
                format!("Bearer {k}")
                    .parse()
                    .map_err(|_| ClientError::Config("API key is not ASCII".into()))?,
            ),
            None => None,
        };
        let raw = ExperimentsClient::with_interceptor(channel, Bearer(value))
            .max_decoding_message_size(64 << 20);
        Ok(Self { raw })
    }

    /// Queues an experiment.
    pub async fn create(
        &self,
        req: pb::CreateExperimentRequest,
    ) -> Result<pb::Experiment, ClientError> {
        Ok(self.raw.clone().create_experiment(req).await?.into_inner())
    }

    /// One experiment.
    pub async fn get(&self, id: &str) -> Result<pb::Experiment, ClientError> {
        let r = pb::GetExperimentRequest { id: id.into() };
        Ok(self.raw.clone().get_experiment(r).await?.into_inner())
    }

    /// Cancels an experiment; the experiment as it is then.
    pub async fn cancel(&self, id: &str) -> Result<pb::Experiment, ClientError> {
        let r = pb::CancelExperimentRequest { id: id.into() };
        Ok(self.raw.clone().cancel_experiment(r).await?.into_inner())
    }

    /// An experiment's checkpoints, policy and plots, ascending step.
    pub async fn checkpoints(&self, id: &str) -> Result<Vec<pb::Checkpoint>, ClientError> {
        let r = pb::ListCheckpointsRequest { id: id.into() };
        Ok(self
            .raw
            .clone()
            .list_checkpoints(r)
            .await?
            .into_inner()
            .checkpoints)
    }

    /// Deletes an ended experiment; the bytes of artifacts freed.
    pub async fn delete(&self, id: &str) -> Result<u64, ClientError> {
        let r = pb::DeleteExperimentRequest { id: id.into() };
        Ok(self
            .raw
            .clone()
            .delete_experiment(r)
            .await?
            .into_inner()
            .freed_bytes)
    }

    /// The caller's datasets.
    pub async fn datasets(&self) -> Result<Vec<pb::Dataset>, ClientError> {
        let r = pb::ListDatasetsRequest {};
        Ok(self
            .raw
            .clone()
            .list_datasets(r)
            .await?
            .into_inner()
            .datasets)
    }

    /// `WatchExperiment` on `id` from its first step, every key: the experiment, then its
    /// changes, metric points and checkpoints until it ends.
    pub async fn watch(&self, id: &str) -> Result<tonic::Streaming<pb::WatchEvent>, ClientError> {
        let r = pb::WatchExperimentRequest {
            id: id.into(),
            from_step: 0,
            keys: vec![],
        };
        Ok(self.raw.clone().watch_experiment(r).await?.into_inner())
    }

    /// The full metric history of `keys` (all when empty).
    pub async fn metrics(
        &self,
        id: &str,
        keys: &[String],
    ) -> Result<Vec<pb::MetricSeries>, ClientError> {
        let r = pb::GetMetricsRequest {
            id: id.into(),
            keys: keys.to_vec(),
            from_step: 0,
            to_step: 0,
        };
        Ok(self.raw.clone().get_metrics(r).await?.into_inner().series)
    }

    /// Downloads the policy (safetensors) to `out`, resuming from a `.part` file left by an
    /// earlier try; returns its SHA-256 once it matches the server's.
    pub async fn download_policy(&self, id: &str, out: &Path) -> Result<String, ClientError> {
        self.download_policy_as(id, out, "safetensors", "policy")
            .await
    }

    /// [`Client::download_policy`] in `format` (`safetensors` or `onnx`) from `source`
    /// (`policy`: the exported one; `checkpoint`: an ended run's latest checkpoint).
    pub async fn download_policy_as(
        &self,
        id: &str,
        out: &Path,
        format: &str,
        source: &str,
    ) -> Result<String, ClientError> {
        use pb::download_chunk::Chunk;
        let part = out.with_extension("part");
        let offset = std::fs::metadata(&part).map(|m| m.len()).unwrap_or(0);
        let mut s = self
            .raw
            .clone()
            .download_policy(pb::DownloadPolicyRequest {
                id: id.into(),
                offset,
                format: format.into(),
                source: source.into(),
            })
            .await?
            .into_inner();
        let info = match s.message().await? {
            Some(pb::DownloadChunk {
                chunk: Some(Chunk::Info(i)),
            }) => i,
            _ => {
                return Err(
                    tonic::Status::internal("download did not start with its header").into(),
                );
            }
        };
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&part)?;
        while let Some(m) = s.message().await? {
            if let Some(Chunk::Data(d)) = m.chunk {
                f.write_all(&d)?;
            }
        }
        f.sync_all()?;
        drop(f);
        let got = hex::encode(sha2::Sha256::digest(std::fs::read(&part)?));
        if got != info.sha256 {
            let _ = std::fs::remove_file(&part);
            return Err(ClientError::Corrupt {
                expected: info.sha256,
                got,
            });
        }
        std::fs::rename(&part, out)?;
        Ok(got)
    }

    /// Uploads a dataset file.
    pub async fn upload_dataset(
        &self,
        name: &str,
        path: &Path,
    ) -> Result<pb::Dataset, ClientError> {
        use pb::upload_dataset_request::Part;
        let bytes = std::fs::read(path)?;
        let mut msgs = vec![pb::UploadDatasetRequest {
            part: Some(Part::Header(pb::DatasetHeader {
                name: name.into(),
                size_bytes: bytes.len() as u64,
                sha256: hex::encode(sha2::Sha256::digest(&bytes)),
            })),
        }];
        msgs.extend(bytes.chunks(1 << 20).map(|c| pb::UploadDatasetRequest {
            part: Some(Part::Data(c.to_vec())),
        }));
        Ok(self
            .raw
            .clone()
            .upload_dataset(tokio_stream::iter(msgs))
            .await?
            .into_inner())
    }
}
