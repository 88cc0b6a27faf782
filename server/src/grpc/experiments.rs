//! The public `Experiments` service: every call authenticates a tenant and sees only that
//! tenant's experiments and datasets.

use std::sync::Arc;

use coalition_proto::v1 as pb;
use coalition_proto::v1::experiments_server::Experiments;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

use super::transfer::{self, DownloadStream};
use super::{auth, convert, spec};
use crate::error::{Error, Result, check_chars};
use crate::policy_files::{PolicyFormat, PolicySource, policy_file};
use crate::state::{AppState, WatchTicket};
use crate::store::NewExperiment;
use crate::store::TenantId;
use crate::store::artifacts::Upload;

/// The `Experiments` implementation.
#[derive(Debug, Clone)]
pub struct ExperimentsService {
    state: Arc<AppState>,
}

impl ExperimentsService {
    /// A service over `state`.
    pub fn new(state: Arc<AppState>) -> Self {
        Self { state }
    }

    async fn create(
        &self,
        md: &tonic::metadata::MetadataMap,
        r: pb::CreateExperimentRequest,
    ) -> Result<pb::Experiment> {
        let tenant = auth::tenant(&self.state, md).await?;
        check_chars("request_id", &r.request_id, 128)?;
        if !(-100..=100).contains(&r.priority) {
            return Err(Error::invalid(
                "priority",
                format!("must be in [-100, 100] (got {})", r.priority),
            ));
        }
        if r.tags.len() > 16 {
            return Err(Error::invalid(
                "tags",
                format!("at most 16 tags (got {})", r.tags.len()),
            ));
        }
        for (i, t) in r.tags.iter().enumerate() {
            check_chars(format!("tags[{i}]"), t, 64)?;
        }
        let spec = match (r.spec, r.spec_toml.is_empty()) {
            (Some(_), false) => {
                return Err(Error::invalid(
                    "spec_toml",
                    "set either `spec` or `spec_toml`, not both",
                ));
            }
            (None, false) => spec::spec_from_toml(&r.spec_toml)?,
            (spec, true) => spec.unwrap_or_default(),
        };
        let parsed = spec::config_from_spec(&spec)?;
        // Within every documented range is not enough: refuse what no worker of this server
        // could hold or finish an iteration of, before it is queued.
        crate::resources::check(
            &crate::resources::Estimate::of(&parsed.config),
            &self.state.limits.job,
        )?;
        if let Some(ds) = &parsed.dataset_id {
            let d = self
                .state
                .store
                .dataset(&tenant.id, ds)
                .await
                .map_err(|_| {
                    Error::invalid(
                        "dataset.dataset_id",
                        format!("must name one of your datasets (no dataset `{ds}`)"),
                    )
                })?;
            let want = coalition_worker::sim::ObsLayout::from_config(&parsed.config.env).describe();
            if d.obs_layout != want {
                return Err(Error::invalid(
                    "dataset.dataset_id",
                    format!(
                        "must be recorded for this spec's observation layout ({want}); `{ds}` was recorded for {}",
                        d.obs_layout
                    ),
                ));
            }
        }
        // Admission, not a hard cap: runs already admitted keep uploading their checkpoints.
        let quota = self.state.limits.max_tenant_artifact_bytes;
        let stored = self.state.store.artifact_bytes(&tenant.id).await?;
        if stored >= quota
            && !self
                .state
                .store
                .has_request(&tenant.id, &r.request_id)
                .await?
        {
            return Err(Error::ResourceExhausted(format!(
                "quota: the tenant's experiments store {stored} bytes of checkpoints, policies and plots, at or over its quota of {quota} bytes; delete ended experiments (`coalition delete ID`) to make room"
            )));
        }
        let cfg = &parsed.config;
        let new = NewExperiment {
            request_id: r.request_id,
            name: cfg.name.clone(),
            spec_toml: cfg.to_toml_string(),
            dataset_id: parsed.dataset_id.clone(),
            priority: r.priority as i64,
            tags: r.tags,
            budget_env_steps: cfg.budget_env_steps,
            max_attempts: self.state.queue.config().max_attempts as i64,
        };
        let e = self.state.store.create_experiment(&tenant.id, new).await?;
        tracing::info!(experiment_id = %e.id, tenant = %tenant.name, "experiment created");
        self.state.changed(&e.id);
        convert::experiment(&self.state.store, &e).await
    }

    async fn watch(
        &self,
        md: &tonic::metadata::MetadataMap,
        r: pb::WatchExperimentRequest,
    ) -> Result<WatchStream> {
        let tenant = auth::tenant(&self.state, md).await?;
        let e = self.state.store.experiment(&tenant.id, &r.id).await?;
        // Taken before the stream starts, so a tenant over its stream limit gets the
        // RESOURCE_EXHAUSTED as the call's status; given back when the stream task ends.
        let ticket = self.state.watchers.open(&tenant.id, &e.id)?;
        let (tx, rx) = tokio::sync::mpsc::channel(16);
        let state = self.state.clone();
        tokio::spawn(async move {
            if let Err(e) = watch_loop(&state, &tenant.id, r, ticket, &tx).await {
                let _ = tx.send(Err(Status::from(e))).await;
            }
        });
        Ok(ReceiverStream::new(rx))
    }

    async fn upload(
        &self,
        md: &tonic::metadata::MetadataMap,
        mut s: Streaming<pb::UploadDatasetRequest>,
    ) -> Result<pb::Dataset> {
        use pb::upload_dataset_request::Part;
        let tenant = auth::tenant(&self.state, md).await?;
        let header = match s.message().await.map_err(transfer::interrupted)? {
            Some(pb::UploadDatasetRequest {
                part: Some(Part::Header(h)),
            }) => h,
            _ => {
                return Err(Error::invalid(
                    "header",
                    "the first message must be the header",
                ));
            }
        };
        check_chars("header.name", &header.name, 128)?;
        let _slot = self.state.uploads.take(&tenant.id)?;
        // Refused before any byte is received when the header's size cannot fit the quota.
        let quota = self.state.limits.max_tenant_dataset_bytes;
        let stored = self.state.store.dataset_bytes(&tenant.id).await?;
        if stored.saturating_add(header.size_bytes) > quota {
            return Err(Error::ResourceExhausted(format!(
                "header.size_bytes: {} more bytes would put the tenant's datasets at {}, over its quota of {quota} bytes",
                header.size_bytes,
                stored.saturating_add(header.size_bytes)
            )));
        }
        let up = Upload::begin(
            &self.state.store,
            header.size_bytes,
            &header.sha256,
            self.state.limits.max_dataset_bytes,
        )?;
        let file = transfer::receive(up, s, |m| match m.part {
            Some(Part::Data(d)) => Some(d),
            _ => None,
        })
        .await?;
        let path = file.path().to_path_buf();
        let layout = tokio::task::spawn_blocking(move || crate::datasets::validate(&path))
            .await
            .map_err(|e| Error::Internal(format!("dataset check panicked: {e}")))??;
        let d = self
            .state
            .store
            .store_dataset(&tenant.id, &header.name, &layout, file, quota)
            .await?;
        tracing::info!(dataset_id = %d.id, tenant = %tenant.name, "dataset stored");
        Ok(convert::dataset(&d))
    }
}

type WatchStream = ReceiverStream<std::result::Result<pb::WatchEvent, Status>>;

async fn watch_loop(
    state: &AppState,
    tenant_id: &TenantId,
    r: pb::WatchExperimentRequest,
    mut ticket: WatchTicket,
    tx: &tokio::sync::mpsc::Sender<std::result::Result<pb::WatchEvent, Status>>,
) -> Result<()> {
    use pb::watch_event::Event;
    let Some(changes) = ticket.changes.as_mut() else {
        return Ok(());
    };
    // Next step to send, per key: each key's points are sent in step order, keys
    // independently, from one snapshot of the store per round.
    let mut cursor: std::collections::HashMap<String, u64> = std::collections::HashMap::new();
    let mut last: Option<(String, i64, i64, bool)> = None;
    let mut seen = std::collections::HashSet::new();
    loop {
        changes.borrow_and_update();
        let (e, summary) = state
            .store
            .experiment_with_summary(tenant_id, &r.id)
            .await?;
        // The contract (experiments.proto): the experiment is sent first, then its history.
        // Later rounds send it after their metrics and checkpoints, so the terminal state is
        // the stream's last event.
        if last.is_none() {
            last = Some((e.state.clone(), e.env_steps, e.attempt, e.cancel_requested));
            let ev = Event::Experiment(convert::experiment_with(&e, summary.clone()));
            if tx
                .send(Ok(pb::WatchEvent { event: Some(ev) }))
                .await
                .is_err()
            {
                return Ok(());
            }
        }
        let from = cursor
            .values()
            .copied()
            .min()
            .unwrap_or(r.from_step)
            .max(r.from_step);
        let series = state.store.series(&e.id, &r.keys, from, None).await?;
        let mut points: Vec<pb::MetricPoint> = Vec::new();
        for s in &series {
            let next = cursor.get(&s.key).copied().unwrap_or(r.from_step);
            for &(step, value) in s.points.iter().filter(|p| p.0 >= next) {
                points.push(pb::MetricPoint {
                    key: s.key.clone(),
                    step,
                    value,
                });
            }
            if let Some(&(step, _)) = s.points.last()
                && step >= next
            {
                cursor.insert(s.key.clone(), step + 1);
            }
        }
        points.sort_by(|a, b| a.step.cmp(&b.step).then_with(|| a.key.cmp(&b.key)));
        for chunk in points.chunks(5000) {
            let ev = Event::Metrics(pb::MetricBatch {
                points: chunk.to_vec(),
            });
            if tx
                .send(Ok(pb::WatchEvent { event: Some(ev) }))
                .await
                .is_err()
            {
                return Ok(());
            }
        }
        for c in state.store.checkpoints(&e.id).await? {
            if seen.insert((c.id.clone(), c.sha256.clone())) {
                let ev = Event::Checkpoint(convert::checkpoint(&c));
                if tx
                    .send(Ok(pb::WatchEvent { event: Some(ev) }))
                    .await
                    .is_err()
                {
                    return Ok(());
                }
            }
        }
        let now = (e.state.clone(), e.env_steps, e.attempt, e.cancel_requested);
        if last.as_ref() != Some(&now) {
            last = Some(now);
            let ev = Event::Experiment(convert::experiment_with(&e, summary.clone()));
            if tx
                .send(Ok(pb::WatchEvent { event: Some(ev) }))
                .await
                .is_err()
            {
                return Ok(());
            }
        }
        if e.state().is_terminal() {
            return Ok(());
        }
        // Woken only by a change of this experiment (every write to it notifies), so no
        // polling; a client that goes away ends the loop and gives the ticket back.
        tokio::select! {
            r = changes.changed() => if r.is_err() { return Ok(()) },
            _ = tx.closed() => return Ok(()),
        }
    }
}

#[tonic::async_trait]
impl Experiments for ExperimentsService {
    #[tracing::instrument(skip_all)]
    async fn create_experiment(
        &self,
        req: Request<pb::CreateExperimentRequest>,
    ) -> std::result::Result<Response<pb::Experiment>, Status> {
        let (md, _, r) = req.into_parts();
        Ok(Response::new(self.create(&md, r).await?))
    }

    #[tracing::instrument(skip_all, fields(experiment_id = %req.get_ref().id))]
    async fn get_experiment(
        &self,
        req: Request<pb::GetExperimentRequest>,
    ) -> std::result::Result<Response<pb::Experiment>, Status> {
        let out: Result<_> = async {
            let (_, e, summary) =
                auth::experiment(&self.state, req.metadata(), &req.get_ref().id, true).await?;
            Ok(convert::experiment_with(&e, summary))
        }
        .await;
        Ok(Response::new(out?))
    }

    #[tracing::instrument(skip_all)]
    async fn list_experiments(
        &self,
        req: Request<pb::ListExperimentsRequest>,
    ) -> std::result::Result<Response<pb::ListExperimentsResponse>, Status> {
        let out: Result<_> = async {
            let tenant = auth::tenant(&self.state, req.metadata()).await?;
            let r = req.get_ref();
            let state = convert::state_from_pb(r.state)?;
            let with_spec = convert::view_has_spec(r.view)?;
            let page = self
                .state
                .store
                .list_experiments(&tenant.id, state, r.page_size, Some(&r.page_token))
                .await?;
            let experiments = page
                .experiments
                .iter()
                .zip(page.summaries)
                .map(|(e, sum)| convert::experiment_in_view(e, sum, with_spec))
                .collect();
            Ok(pb::ListExperimentsResponse {
                experiments,
                next_page_token: page.next_page_token.unwrap_or_default(),
            })
        }
        .await;
        Ok(Response::new(out?))
    }

    #[tracing::instrument(skip_all, fields(experiment_id = %req.get_ref().id))]
    async fn cancel_experiment(
        &self,
        req: Request<pb::CancelExperimentRequest>,
    ) -> std::result::Result<Response<pb::Experiment>, Status> {
        let out: Result<_> = async {
            let tenant = auth::tenant(&self.state, req.metadata()).await?;
            let e = self
                .state
                .queue
                .cancel(&tenant.id, &req.get_ref().id)
                .await?;
            tracing::info!(state = %e.state(), "cancel");
            self.state.changed(&e.id);
            convert::experiment(&self.state.store, &e).await
        }
        .await;
        Ok(Response::new(out?))
    }

    #[tracing::instrument(skip_all, fields(experiment_id = %req.get_ref().id))]
    async fn delete_experiment(
        &self,
        req: Request<pb::DeleteExperimentRequest>,
    ) -> std::result::Result<Response<pb::DeleteExperimentResponse>, Status> {
        let out: Result<_> = async {
            let tenant = auth::tenant(&self.state, req.metadata()).await?;
            let id = &req.get_ref().id;
            let freed_bytes = self.state.store.delete_experiment(&tenant.id, id).await?;
            tracing::info!(freed_bytes, "experiment deleted");
            Ok(pb::DeleteExperimentResponse { freed_bytes })
        }
        .await;
        Ok(Response::new(out?))
    }

    type WatchExperimentStream = WatchStream;

    #[tracing::instrument(skip_all, fields(experiment_id = %req.get_ref().id))]
    async fn watch_experiment(
        &self,
        req: Request<pb::WatchExperimentRequest>,
    ) -> std::result::Result<Response<Self::WatchExperimentStream>, Status> {
        let (md, _, r) = req.into_parts();
        Ok(Response::new(self.watch(&md, r).await?))
    }

    #[tracing::instrument(skip_all, fields(experiment_id = %req.get_ref().id))]
    async fn get_metrics(
        &self,
        req: Request<pb::GetMetricsRequest>,
    ) -> std::result::Result<Response<pb::GetMetricsResponse>, Status> {
        let out: Result<_> = async {
            let r = req.get_ref();
            let (_, e, _) = auth::experiment(&self.state, req.metadata(), &r.id, false).await?;
            let to = (r.to_step > 0).then_some(r.to_step);
            let series = self
                .state
                .store
                .series(&e.id, &r.keys, r.from_step, to)
                .await?;
            Ok(pb::GetMetricsResponse {
                series: series
                    .into_iter()
                    .map(|s| pb::MetricSeries {
                        key: s.key,
                        steps: s.points.iter().map(|p| p.0).collect(),
                        values: s.points.iter().map(|p| p.1).collect(),
                    })
                    .collect(),
            })
        }
        .await;
        Ok(Response::new(out?))
    }

    #[tracing::instrument(skip_all, fields(experiment_id = %req.get_ref().id))]
    async fn list_checkpoints(
        &self,
        req: Request<pb::ListCheckpointsRequest>,
    ) -> std::result::Result<Response<pb::ListCheckpointsResponse>, Status> {
        let out: Result<_> = async {
            let tenant = auth::tenant(&self.state, req.metadata()).await?;
            let e = self
                .state
                .store
                .experiment(&tenant.id, &req.get_ref().id)
                .await?;
            let cs = self.state.store.checkpoints(&e.id).await?;
            Ok(pb::ListCheckpointsResponse {
                checkpoints: cs.iter().map(convert::checkpoint).collect(),
            })
        }
        .await;
        Ok(Response::new(out?))
    }

    type DownloadPolicyStream = DownloadStream;

    #[tracing::instrument(skip_all, fields(experiment_id = %req.get_ref().id))]
    async fn download_policy(
        &self,
        req: Request<pb::DownloadPolicyRequest>,
    ) -> std::result::Result<Response<Self::DownloadPolicyStream>, Status> {
        let out: Result<_> = async {
            let tenant = auth::tenant(&self.state, req.metadata()).await?;
            let r = req.get_ref();
            let format = PolicyFormat::parse(&r.format)?;
            let source = PolicySource::parse("source", &r.source)?;
            let e = self.state.store.experiment(&tenant.id, &r.id).await?;
            let (file, step) =
                policy_file(&self.state.store, &e, (source, "source"), format).await?;
            transfer::download(file.path, file.size, file.sha256, step, r.offset)
        }
        .await;
        Ok(Response::new(out?))
    }

    #[tracing::instrument(skip_all)]
    async fn upload_dataset(
        &self,
        req: Request<Streaming<pb::UploadDatasetRequest>>,
    ) -> std::result::Result<Response<pb::Dataset>, Status> {
        let (md, _, s) = req.into_parts();
        Ok(Response::new(self.upload(&md, s).await?))
    }

    #[tracing::instrument(skip_all)]
    async fn list_datasets(
        &self,
        req: Request<pb::ListDatasetsRequest>,
    ) -> std::result::Result<Response<pb::ListDatasetsResponse>, Status> {
        let out: Result<_> = async {
            let tenant = auth::tenant(&self.state, req.metadata()).await?;
            let ds = self.state.store.datasets(&tenant.id).await?;
            Ok(pb::ListDatasetsResponse {
                datasets: ds.iter().map(convert::dataset).collect(),
            })
        }
        .await;
        Ok(Response::new(out?))
    }
}
