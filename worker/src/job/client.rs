//! The worker's side of the `Workers` gRPC service: a lazily connected channel (it reconnects
//! by itself) with the worker token on every call.

use std::path::Path;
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

/// A `Workers` client.
#[derive(Debug, Clone)]
pub struct WorkerClient {
    inner: WorkersClient<InterceptedService<Channel, Bearer>>,
}

impl WorkerClient {
    /// A client for `server` (connects on first use, reconnects after failures).
    pub fn connect(server: &str, token: &str, tls: &TlsClient) -> Result<Self, JobError> {
        let ep = endpoint(server, tls)
            .map_err(JobError::Address)?
            .connect_timeout(Duration::from_secs(3))
            .tcp_nodelay(true);
        let value = format!("Bearer {token}")
            .parse()
            .map_err(|_| JobError::Address("token is not ASCII".into()))?;
        let inner = WorkersClient::with_interceptor(ep.connect_lazy(), Bearer(value))
            .max_decoding_message_size(16 << 20)
            .max_encoding_message_size(16 << 20);
        Ok(Self { inner })
    }

    /// Claims a job, or none.
    pub async fn lease(&self, worker_id: &str) -> Result<Option<pb::Job>, JobError> {
        let r = self
            .inner
            .clone()
            .lease(pb::LeaseRequest {
                worker_id: worker_id.into(),
            })
            .await
            .map_err(|s| JobError::rpc("Lease", s))?;
        Ok(r.into_inner().job)
    }

    /// Extends the lease; true if a cancel was asked.
    pub async fn heartbeat(&self, lease: &Held, env_steps: u64) -> Result<bool, JobError> {
        let r = self
            .inner
            .clone()
            .heartbeat(pb::HeartbeatRequest {
                experiment_id: lease.experiment_id.clone(),
                lease_token: lease.token.clone(),
                env_steps,
            })
            .await
            .map_err(|s| JobError::rpc("Heartbeat", s))?;
        Ok(r.into_inner().cancel_requested)
    }

    /// Sends metric points in batches.
    pub async fn report_metrics(
        &self,
        lease: &Held,
        points: Vec<pb::MetricPoint>,
    ) -> Result<(), JobError> {
        for chunk in points.chunks(BATCH) {
            self.inner
                .clone()
                .report_metrics(pb::ReportMetricsRequest {
                    experiment_id: lease.experiment_id.clone(),
                    lease_token: lease.token.clone(),
                    points: chunk.to_vec(),
                })
                .await
                .map_err(|s| JobError::rpc("ReportMetrics", s))?;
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
        let mut msgs = vec![pb::UploadCheckpointRequest {
            part: Some(pb::upload_checkpoint_request::Part::Header(header)),
        }];
        msgs.extend(
            bytes
                .chunks(transfer::CHUNK)
                .map(|c| pb::UploadCheckpointRequest {
                    part: Some(pb::upload_checkpoint_request::Part::Data(c.to_vec())),
                }),
        );
        let r = self
            .inner
            .clone()
            .upload_checkpoint(tokio_stream::iter(msgs))
            .await
            .map_err(|s| JobError::rpc("UploadCheckpoint", s))?;
        Ok(r.into_inner())
    }

    /// Downloads a checkpoint of the leased job to `out`, checking size and SHA-256.
    pub async fn download_checkpoint(
        &self,
        lease: &Held,
        checkpoint_id: &str,
        out: &Path,
    ) -> Result<(), JobError> {
        let s = self
            .inner
            .clone()
            .download_checkpoint(pb::DownloadCheckpointRequest {
                experiment_id: lease.experiment_id.clone(),
                lease_token: lease.token.clone(),
                checkpoint_id: checkpoint_id.into(),
            })
            .await
            .map_err(|s| JobError::rpc("DownloadCheckpoint", s))?;
        transfer::receive("checkpoint", s.into_inner(), out).await
    }

    /// Downloads the job's dataset to `out`, checking size and SHA-256.
    pub async fn download_dataset(
        &self,
        lease: &Held,
        dataset_id: &str,
        out: &Path,
    ) -> Result<(), JobError> {
        let s = self
            .inner
            .clone()
            .download_dataset(pb::DownloadDatasetRequest {
                experiment_id: lease.experiment_id.clone(),
                lease_token: lease.token.clone(),
                dataset_id: dataset_id.into(),
            })
            .await
            .map_err(|s| JobError::rpc("DownloadDataset", s))?;
        transfer::receive("dataset", s.into_inner(), out).await
    }

    /// Ends the job.
    pub async fn finish(
        &self,
        lease: &Held,
        env_steps: u64,
    ) -> Result<pb::ExperimentState, JobError> {
        let r = self
            .inner
            .clone()
            .finish(pb::FinishRequest {
                experiment_id: lease.experiment_id.clone(),
                lease_token: lease.token.clone(),
                env_steps,
            })
            .await
            .map_err(|s| JobError::rpc("Finish", s))?;
        Ok(r.into_inner().state())
    }

    /// Ends the attempt with an error.
    pub async fn fail(
        &self,
        lease: &Held,
        error: &str,
        retryable: bool,
    ) -> Result<pb::ExperimentState, JobError> {
        let r = self
            .inner
            .clone()
            .fail(pb::FailRequest {
                experiment_id: lease.experiment_id.clone(),
                lease_token: lease.token.clone(),
                error: error.into(),
                retryable,
            })
            .await
            .map_err(|s| JobError::rpc("Fail", s))?;
        Ok(r.into_inner().state())
    }
}
