//! The internal `Workers` service: the job protocol. Every call carries the worker token, and
//! every call after `Lease` the lease token, checked by the queue and the store in the same
//! statement or transaction that acts on it.

use std::sync::Arc;

use coalition_proto::v1 as pb;
use coalition_proto::v1::workers_server::Workers;
use tonic::{Request, Response, Status, Streaming};

use super::transfer::{self, DownloadStream};
use super::{auth, convert};
use crate::error::{Error, Result};
use crate::state::AppState;
use crate::store::artifacts::{Upload, check_safetensors, check_svg};
use crate::store::{ArtifactKind, ExperimentState, LeaseToken};

/// The `Workers` implementation.
#[derive(Debug, Clone)]
pub struct WorkersService {
    state: Arc<AppState>,
}

impl WorkersService {
    /// A service over `state`.
    pub fn new(state: Arc<AppState>) -> Self {
        Self { state }
    }

    async fn lease(
        &self,
        md: &tonic::metadata::MetadataMap,
        r: pb::LeaseRequest,
    ) -> Result<pb::LeaseResponse> {
        auth::worker(&self.state, md)?;
        crate::error::check_chars("worker_id", &r.worker_id, 128)?;
        self.state.telemetry.worker_seen(&r.worker_id);
        let Some(lease) = self.state.queue.claim(&r.worker_id).await? else {
            return Ok(pb::LeaseResponse { job: None });
        };
        let e = &lease.experiment;
        tracing::info!(experiment_id = %e.id, worker = %r.worker_id, attempt = e.attempt, "leased");
        self.state.changed(&e.id);
        let ckpt = self
            .state
            .store
            .latest_checkpoint(&e.id, ArtifactKind::Checkpoint)
            .await?;
        let ttl = self.state.queue.config().lease_ttl.as_millis() as u64;
        Ok(pb::LeaseResponse {
            job: Some(pb::Job {
                experiment_id: e.id.clone(),
                lease_token: lease.token.to_string(),
                attempt: e.attempt as u32,
                spec_toml: e.spec_toml.clone(),
                checkpoint: ckpt.as_ref().map(convert::checkpoint),
                dataset_id: e.dataset_id.clone().unwrap_or_default(),
                lease_ttl_ms: ttl,
                heartbeat_interval_ms: (ttl / 4).max(50),
            }),
        })
    }

    async fn upload(
        &self,
        md: &tonic::metadata::MetadataMap,
        mut s: Streaming<pb::UploadCheckpointRequest>,
    ) -> Result<pb::Checkpoint> {
        use pb::upload_checkpoint_request::Part;
        auth::worker(&self.state, md)?;
        let h = match s.message().await.map_err(transfer::interrupted)? {
            Some(pb::UploadCheckpointRequest {
                part: Some(Part::Header(h)),
            }) => h,
            _ => {
                return Err(Error::invalid(
                    "header",
                    "the first message must be the header",
                ));
            }
        };
        let kind = match pb::ArtifactKind::try_from(h.kind) {
            Ok(pb::ArtifactKind::Checkpoint) => ArtifactKind::Checkpoint,
            Ok(pb::ArtifactKind::Policy) => ArtifactKind::Policy,
            Ok(pb::ArtifactKind::EvalPlot) => ArtifactKind::EvalPlot,
            _ => {
                return Err(Error::invalid(
                    "header.kind",
                    "must be CHECKPOINT, POLICY or EVAL_PLOT",
                ));
            }
        };
        // Refuse a stale lease before accepting any bytes.
        let token = LeaseToken::from(h.lease_token.as_str());
        self.state
            .queue
            .check_lease(&h.experiment_id, &token)
            .await?;
        let up = Upload::begin(
            &self.state.store,
            h.size_bytes,
            &h.sha256,
            self.state.limits.max_checkpoint_bytes,
        )?;
        let file = transfer::receive(up, s, |m| match m.part {
            Some(Part::Data(d)) => Some(d),
            _ => None,
        })
        .await?;
        match kind {
            ArtifactKind::EvalPlot => check_svg(file.path())?,
            _ => check_safetensors(file.path())?,
        }
        let c = self
            .state
            .store
            .store_checkpoint(
                &h.experiment_id,
                &token,
                kind,
                h.step,
                file,
                self.state.limits.keep_checkpoints,
            )
            .await?;
        tracing::info!(experiment_id = %h.experiment_id, kind = %kind, step = h.step, "artifact stored");
        self.state.changed(&h.experiment_id);
        Ok(convert::checkpoint(&c))
    }
}

#[tonic::async_trait]
impl Workers for WorkersService {
    #[tracing::instrument(skip_all, fields(worker = %req.get_ref().worker_id))]
    async fn lease(
        &self,
        req: Request<pb::LeaseRequest>,
    ) -> std::result::Result<Response<pb::LeaseResponse>, Status> {
        let (md, _, r) = req.into_parts();
        let out = WorkersService::lease(self, &md, r).await;
        Ok(Response::new(out?))
    }

    #[tracing::instrument(skip_all, fields(experiment_id = %req.get_ref().experiment_id))]
    async fn heartbeat(
        &self,
        req: Request<pb::HeartbeatRequest>,
    ) -> std::result::Result<Response<pb::HeartbeatResponse>, Status> {
        let out: Result<_> = async {
            auth::worker(&self.state, req.metadata())?;
            let r = req.get_ref();
            let cancel = self
                .state
                .queue
                .heartbeat(
                    &r.experiment_id,
                    &LeaseToken::from(r.lease_token.as_str()),
                    r.env_steps,
                )
                .await?;
            self.state.changed(&r.experiment_id);
            Ok(pb::HeartbeatResponse {
                cancel_requested: cancel,
            })
        }
        .await;
        Ok(Response::new(out?))
    }

    #[tracing::instrument(skip_all, fields(experiment_id = %req.get_ref().experiment_id))]
    async fn report_metrics(
        &self,
        req: Request<pb::ReportMetricsRequest>,
    ) -> std::result::Result<Response<pb::ReportMetricsResponse>, Status> {
        let out: Result<_> = async {
            auth::worker(&self.state, req.metadata())?;
            let r = req.into_inner();
            let points: Vec<crate::store::MetricPoint> = r
                .points
                .into_iter()
                .map(|p| crate::store::MetricPoint {
                    key: p.key,
                    step: p.step,
                    value: p.value,
                })
                .collect();
            let n = self
                .state
                .store
                .report_metrics(
                    &r.experiment_id,
                    &LeaseToken::from(r.lease_token.as_str()),
                    &points,
                )
                .await?;
            self.state.changed(&r.experiment_id);
            Ok(pb::ReportMetricsResponse { accepted: n as u32 })
        }
        .await;
        Ok(Response::new(out?))
    }

    #[tracing::instrument(skip_all)]
    async fn upload_checkpoint(
        &self,
        req: Request<Streaming<pb::UploadCheckpointRequest>>,
    ) -> std::result::Result<Response<pb::Checkpoint>, Status> {
        let (md, _, s) = req.into_parts();
        Ok(Response::new(self.upload(&md, s).await?))
    }

    type DownloadCheckpointStream = DownloadStream;

    #[tracing::instrument(skip_all, fields(experiment_id = %req.get_ref().experiment_id))]
    async fn download_checkpoint(
        &self,
        req: Request<pb::DownloadCheckpointRequest>,
    ) -> std::result::Result<Response<Self::DownloadCheckpointStream>, Status> {
        let out: Result<_> = async {
            auth::worker(&self.state, req.metadata())?;
            let r = req.get_ref();
            self.state
                .queue
                .check_lease(&r.experiment_id, &LeaseToken::from(r.lease_token.as_str()))
                .await?;
            let c = self
                .state
                .store
                .checkpoint(&r.experiment_id, &r.checkpoint_id)
                .await?;
            transfer::download(
                self.state.store.artifact_path(&c.path),
                c.size_bytes as u64,
                c.sha256,
                c.step as u64,
                0,
            )
        }
        .await;
        Ok(Response::new(out?))
    }

    type DownloadDatasetStream = DownloadStream;

    #[tracing::instrument(skip_all, fields(experiment_id = %req.get_ref().experiment_id))]
    async fn download_dataset(
        &self,
        req: Request<pb::DownloadDatasetRequest>,
    ) -> std::result::Result<Response<Self::DownloadDatasetStream>, Status> {
        let out: Result<_> = async {
            auth::worker(&self.state, req.metadata())?;
            let r = req.get_ref();
            let e = self
                .state
                .queue
                .check_lease(&r.experiment_id, &LeaseToken::from(r.lease_token.as_str()))
                .await?;
            if e.dataset_id.as_deref() != Some(r.dataset_id.as_str()) {
                return Err(Error::NotFound(format!("dataset `{}`", r.dataset_id)));
            }
            let d = self
                .state
                .store
                .dataset(&e.tenant_id, &r.dataset_id)
                .await?;
            transfer::download(
                self.state.store.artifact_path(&d.path),
                d.size_bytes as u64,
                d.sha256,
                0,
                0,
            )
        }
        .await;
        Ok(Response::new(out?))
    }

    #[tracing::instrument(skip_all, fields(experiment_id = %req.get_ref().experiment_id))]
    async fn finish(
        &self,
        req: Request<pb::FinishRequest>,
    ) -> std::result::Result<Response<pb::FinishResponse>, Status> {
        let out: Result<_> = async {
            auth::worker(&self.state, req.metadata())?;
            let r = req.get_ref();
            let s = self
                .state
                .queue
                .finish(
                    &r.experiment_id,
                    &LeaseToken::from(r.lease_token.as_str()),
                    r.env_steps,
                )
                .await?;
            tracing::info!(state = %s, "finished");
            self.state.changed(&r.experiment_id);
            Ok(pb::FinishResponse {
                state: convert::state_to_pb(s) as i32,
            })
        }
        .await;
        Ok(Response::new(out?))
    }

    #[tracing::instrument(skip_all, fields(experiment_id = %req.get_ref().experiment_id))]
    async fn fail(
        &self,
        req: Request<pb::FailRequest>,
    ) -> std::result::Result<Response<pb::FailResponse>, Status> {
        let out: Result<_> = async {
            auth::worker(&self.state, req.metadata())?;
            let r = req.get_ref();
            let s = self
                .state
                .queue
                .fail(
                    &r.experiment_id,
                    &LeaseToken::from(r.lease_token.as_str()),
                    &r.error,
                    r.retryable,
                )
                .await?;
            tracing::warn!(state = %s, error = %r.error, "attempt failed");
            if s == ExperimentState::Failed {
                tracing::error!(error = %r.error, "experiment failed");
            }
            self.state.changed(&r.experiment_id);
            Ok(pb::FailResponse {
                state: convert::state_to_pb(s) as i32,
            })
        }
        .await;
        Ok(Response::new(out?))
    }
}
