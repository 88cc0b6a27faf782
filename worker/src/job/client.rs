//! The worker's side of the `Workers` gRPC service: a lazily connected channel per server (it
//! reconnects by itself) with the worker token on every call. A worker may know several
//! servers of one database: a call that cannot reach one goes to the next.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use coalition_proto::v1 as pb;
use coalition_proto::v1::workers_client::WorkersClient;
use tonic::metadata::MetadataValue;
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;

use super::JobError;
use super::transfer;
use super::transport::{TlsClient, endpoint};

/// Adds `authorization: Bearer <worker token>`.
#[derive(Debug, Clone)]
pub struct Bearer(MetadataValue<tonic::metadata::Ascii>);

impl Interceptor for Bearer {
    fn call(&mut self, mut req: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        req.metadata_mut().insert("authorization", self.0.clone());
        Ok(req)
    }
}

/// Whether a call failed because its server could not be reached (connection refused, or the
/// connection broke mid-call: tonic's own transport error), not because the server answered.
fn unreachable(s: &tonic::Status) -> bool {
    s.code() == tonic::Code::Unavailable
        || std::error::Error::source(s).is_some_and(|e| e.is::<tonic::transport::Error>())
}

/// Points per `ReportMetrics` call.
const BATCH: usize = 5_000;

/// The job a worker holds: its experiment and the lease token every call about it carries,
/// in one value so that the two strings cannot be passed in each other's place.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Held {
    /// The leased experiment.
    pub experiment_id: String,
    /// Its lease token.
    pub token: String,
}

impl Held {
    /// What `job` holds.
    pub fn of(job: &pb::Job) -> Self {
        Self {
            experiment_id: job.experiment_id.clone(),
            token: job.lease_token.clone(),
        }
    }
}

type Rpc = WorkersClient<InterceptedService<Channel, Bearer>>;

/// A `Workers` client over one or more servers.
#[derive(Debug, Clone)]
pub struct WorkerClient {
    /// Each server's address and client, in the order given.
    servers: Arc<[(String, Rpc)]>,
    /// The server the last answered call went to; calls start there.
    current: Arc<AtomicUsize>,
}

impl WorkerClient {
    /// A client for `servers` (each connects on first use and reconnects after failures).
    pub fn connect(servers: &[String], token: &str, tls: &TlsClient) -> Result<Self, JobError> {
        if servers.is_empty() {
            return Err(JobError::Address("no server address given".into()));
        }
        let value: MetadataValue<_> = format!("Bearer {token}")
            .parse()
            .map_err(|_| JobError::Address("token is not ASCII".into()))?;
        let servers = servers
            .iter()
            .map(|addr| {
                let ep = endpoint(addr, tls)
                    .map_err(JobError::Address)?
                    .connect_timeout(Duration::from_secs(3))
                    .tcp_nodelay(true);
                let rpc = WorkersClient::with_interceptor(ep.connect_lazy(), Bearer(value.clone()))
                    .max_decoding_message_size(16 << 20)
                    .max_encoding_message_size(16 << 20);
                Ok((addr.clone(), rpc))
            })
            .collect::<Result<Vec<_>, JobError>>()?;
        Ok(Self {
            servers: servers.into(),
            current: Arc::new(AtomicUsize::new(0)),
        })
    }

    /// Runs `rpc` on the current server and, while the server it went to cannot be reached
    /// ([`unreachable`]: refused, reset, gone mid-call), on the next, each server once; the one
    /// that answers becomes the current one. Every server shares one database, so any of them
    /// can answer any call, and a call repeated after its answer was lost is safe: metric
    /// points and artifacts overwrite their own step, and a finish or lease the dead server
    /// did commit shows as a lost lease, or a lease the rescuer takes back.
    async fn call<T, F>(&self, name: &'static str, rpc: impl Fn(Rpc) -> F) -> Result<T, JobError>
    where
        F: Future<Output = Result<tonic::Response<T>, tonic::Status>>,
    {
        let n = self.servers.len();
        let first = self.current.load(Ordering::Relaxed);
        for k in 0..n {
            let i = (first + k) % n;
            let (addr, client) = &self.servers[i];
            match rpc(client.clone()).await {
                Ok(r) => {
                    self.current.store(i, Ordering::Relaxed);
                    return Ok(r.into_inner());
                }
                Err(s) if unreachable(&s) && k + 1 < n => {
                    tracing::warn!(server = %addr, call = name, error = %s.message(), "server unreachable; trying the next");
                }
                Err(s) => return Err(JobError::rpc(name, s)),
            }
        }
        unreachable!("the last server's answer returns")
    }

    /// Claims a job, or none.
    pub async fn lease(&self, worker_id: &str) -> Result<Option<pb::Job>, JobError> {
        let r = self
            .call("Lease", |mut c| {
                let req = pb::LeaseRequest {
                    worker_id: worker_id.into(),
                };
                async move { c.lease(req).await }
            })
            .await?;
        Ok(r.job)
    }

    /// Extends the lease; true if a cancel was asked.
    pub async fn heartbeat(&self, lease: &Held, env_steps: u64) -> Result<bool, JobError> {
        let r = self
            .call("Heartbeat", |mut c| {
                let req = pb::HeartbeatRequest {
                    experiment_id: lease.experiment_id.clone(),
                    lease_token: lease.token.clone(),
                    env_steps,
                };
                async move { c.heartbeat(req).await }
            })
            .await?;
        Ok(r.cancel_requested)
    }

    /// Sends metric points in batches.
    pub async fn report_metrics(
        &self,
        lease: &Held,
        points: Vec<pb::MetricPoint>,
    ) -> Result<(), JobError> {
        for chunk in points.chunks(BATCH) {
            self.call("ReportMetrics", |mut c| {
                let req = pb::ReportMetricsRequest {
                    experiment_id: lease.experiment_id.clone(),
                    lease_token: lease.token.clone(),
                    points: chunk.to_vec(),
                };
                async move { c.report_metrics(req).await }
            })
            .await?;
        }
        Ok(())
    }

    /// Uploads a checkpoint or policy file.
    pub async fn upload_artifact(
        &self,
        lease: &Held,
        kind: pb::ArtifactKind,
        step: u64,
        path: &Path,
    ) -> Result<pb::Checkpoint, JobError> {
        let bytes = std::fs::read(path)?;
        let header = pb::CheckpointHeader {
            experiment_id: lease.experiment_id.clone(),
            lease_token: lease.token.clone(),
            kind: kind as i32,
            step,
            size_bytes: bytes.len() as u64,
            sha256: transfer::sha256_hex(&bytes),
        };
        // The messages are made per attempt from the bytes read once.
        let messages = || {
            std::iter::once(pb::UploadCheckpointRequest {
                part: Some(pb::upload_checkpoint_request::Part::Header(header.clone())),
            })
            .chain(
                bytes
                    .chunks(transfer::CHUNK)
                    .map(|c| pb::UploadCheckpointRequest {
                        part: Some(pb::upload_checkpoint_request::Part::Data(c.to_vec())),
                    }),
            )
            .collect::<Vec<_>>()
        };
        self.call("UploadCheckpoint", |mut c| {
            let req = tokio_stream::iter(messages());
            async move { c.upload_checkpoint(req).await }
        })
        .await
    }

    /// Downloads a checkpoint of the leased job to `out`, checking size and SHA-256.
    pub async fn download_checkpoint(
        &self,
        lease: &Held,
        checkpoint_id: &str,
        out: &Path,
    ) -> Result<(), JobError> {
        let s = self
            .call("DownloadCheckpoint", |mut c| {
                let req = pb::DownloadCheckpointRequest {
                    experiment_id: lease.experiment_id.clone(),
                    lease_token: lease.token.clone(),
                    checkpoint_id: checkpoint_id.into(),
                };
                async move { c.download_checkpoint(req).await }
            })
            .await?;
        transfer::receive("checkpoint", s, out).await
    }

    /// Downloads the job's dataset to `out`, checking size and SHA-256.
    pub async fn download_dataset(
        &self,
        lease: &Held,
        dataset_id: &str,
        out: &Path,
    ) -> Result<(), JobError> {
        let s = self
            .call("DownloadDataset", |mut c| {
                let req = pb::DownloadDatasetRequest {
                    experiment_id: lease.experiment_id.clone(),
                    lease_token: lease.token.clone(),
                    dataset_id: dataset_id.into(),
                };
                async move { c.download_dataset(req).await }
            })
            .await?;
        transfer::receive("dataset", s, out).await
    }

    /// Ends the job.
    pub async fn finish(
        &self,
        lease: &Held,
        env_steps: u64,
    ) -> Result<pb::ExperimentState, JobError> {
        let r = self
            .call("Finish", |mut c| {
                let req = pb::FinishRequest {
                    experiment_id: lease.experiment_id.clone(),
                    lease_token: lease.token.clone(),
                    env_steps,
                };
                async move { c.finish(req).await }
            })
            .await?;
        Ok(r.state())
    }

    /// Ends the attempt with an error.
    pub async fn fail(
        &self,
        lease: &Held,
        error: &str,
        retryable: bool,
    ) -> Result<pb::ExperimentState, JobError> {
        let r = self
            .call("Fail", |mut c| {
                let req = pb::FailRequest {
                    experiment_id: lease.experiment_id.clone(),
                    lease_token: lease.token.clone(),
                    error: error.into(),
                    retryable,
                };
                async move { c.fail(req).await }
            })
            .await?;
        Ok(r.state())
    }
}
