//! Store types → protobuf messages (the other direction of the spec is in [`super::spec`]).

use std::collections::HashMap;
use std::sync::{Arc, LazyLock, Mutex};

use coalition_proto::v1 as pb;
use coalition_worker::rl::ExperimentConfig;

use super::spec::spec_from_config;
use crate::error::Result;
use crate::store::{self, ArtifactKind, ExperimentState, Store};

/// Protobuf state of a store state.
pub fn state_to_pb(s: ExperimentState) -> pb::ExperimentState {
    match s {
        ExperimentState::Queued => pb::ExperimentState::Queued,
        ExperimentState::Running => pb::ExperimentState::Running,
        ExperimentState::Succeeded => pb::ExperimentState::Succeeded,
        ExperimentState::Failed => pb::ExperimentState::Failed,
        ExperimentState::Cancelled => pb::ExperimentState::Cancelled,
    }
}

/// Store state of a protobuf filter (`None` for UNSPECIFIED).
pub fn state_from_pb(v: i32) -> Result<Option<ExperimentState>> {
    let s = pb::ExperimentState::try_from(v).map_err(|_| {
        crate::error::Error::invalid("state", format!("is not a known state (got {v})"))
    })?;
    Ok(match s {
        pb::ExperimentState::Unspecified => None,
        pb::ExperimentState::Queued => Some(ExperimentState::Queued),
        pb::ExperimentState::Running => Some(ExperimentState::Running),
        pb::ExperimentState::Succeeded => Some(ExperimentState::Succeeded),
        pb::ExperimentState::Failed => Some(ExperimentState::Failed),
        pb::ExperimentState::Cancelled => Some(ExperimentState::Cancelled),
    })
}

/// Whether a list's `view` includes each experiment's spec (UNSPECIFIED: FULL, so yes).
pub fn view_has_spec(v: i32) -> Result<bool> {
    let view = pb::ExperimentView::try_from(v).map_err(|_| {
        crate::error::Error::invalid("view", format!("is not a known view (got {v})"))
    })?;
    Ok(view != pb::ExperimentView::Summary)
}

/// The protobuf form of an experiment, with its artifact summary read from the store.
pub async fn experiment(store: &Store, e: &store::Experiment) -> Result<pb::Experiment> {
    let mut summaries = store.summaries(std::slice::from_ref(&e.id)).await?;
    Ok(experiment_with(
        e,
        summaries.remove(&e.id).unwrap_or_default(),
    ))
}

/// The protobuf form of an experiment whose summary was read with it.
pub fn experiment_with(e: &store::Experiment, sum: store::Summary) -> pb::Experiment {
    experiment_in_view(e, sum, true)
}

/// [`experiment_with`], its spec (`spec`, `spec_toml`) left empty unless `with_spec`.
pub fn experiment_in_view(
    e: &store::Experiment,
    sum: store::Summary,
    with_spec: bool,
) -> pb::Experiment {
    pb::Experiment {
        id: e.id.clone(),
        name: e.name.clone(),
        state: state_to_pb(e.state()) as i32,
        spec: with_spec.then(|| spec_of(e)).flatten(),
        spec_toml: if with_spec {
            e.spec_toml.clone()
        } else {
            String::new()
        },
        priority: e.priority as i32,
        tags: e.tags(),
        attempt: e.attempt as u32,
        max_attempts: e.max_attempts as u32,
        env_steps: e.env_steps as u64,
        budget_env_steps: e.budget_env_steps as u64,
        error: e.error.clone().unwrap_or_default(),
        cancel_requested: e.cancel_requested,
        created_unix_ms: e.created_at,
        started_unix_ms: e.started_at.unwrap_or(0),
        finished_unix_ms: e.finished_at.unwrap_or(0),
        checkpoint_step: sum.checkpoint_step.unwrap_or(0) as u64,
        has_policy: sum.has_policy,
        latest_eval: sum.latest_eval.map(evaluation),
    }
}

/// Parsed specs by experiment id. A spec never changes after CreateExperiment, and parsing
/// its TOML and mapping it field by field was most of the CPU of a list page under load.
static SPECS: LazyLock<Mutex<HashMap<String, Arc<pb::ExperimentSpec>>>> =
    LazyLock::new(Default::default);

/// Entries kept before the cache starts over (a few KiB each).
const SPEC_CACHE_ENTRIES: usize = 4096;

fn spec_of(e: &store::Experiment) -> Option<pb::ExperimentSpec> {
    let lock = || SPECS.lock().unwrap_or_else(|p| p.into_inner());
    if let Some(s) = lock().get(&e.id) {
        return Some(pb::ExperimentSpec::clone(s));
    }
    let spec = toml::from_str::<ExperimentConfig>(&e.spec_toml)
        .ok()
        .map(|c| spec_from_config(&c, e.dataset_id.as_deref()))?;
    let mut cache = lock();
    if cache.len() >= SPEC_CACHE_ENTRIES {
        cache.clear();
    }
    cache.insert(e.id.clone(), Arc::new(spec.clone()));
    Some(spec)
}

/// The protobuf form of an evaluation.
pub fn evaluation(v: store::Evaluation) -> pb::Evaluation {
    pb::Evaluation {
        step: v.step,
        completion_rate: v.completion_rate,
        mean_return: v.mean_return,
        mean_steps: v.mean_steps,
    }
}

/// The protobuf form of a checkpoint.
pub fn checkpoint(c: &store::Checkpoint) -> pb::Checkpoint {
    pb::Checkpoint {
        id: c.id.clone(),
        kind: match c.kind.as_str() {
            k if k == ArtifactKind::Policy.as_str() => pb::ArtifactKind::Policy,
            k if k == ArtifactKind::EvalPlot.as_str() => pb::ArtifactKind::EvalPlot,
            _ => pb::ArtifactKind::Checkpoint,
        } as i32,
        step: c.step as u64,
        size_bytes: c.size_bytes as u64,
        sha256: c.sha256.clone(),
        created_unix_ms: c.created_at,
    }
}

/// The protobuf form of a dataset.
pub fn dataset(d: &store::Dataset) -> pb::Dataset {
    pb::Dataset {
        id: d.id.clone(),
        name: d.name.clone(),
        size_bytes: d.size_bytes as u64,
        sha256: d.sha256.clone(),
        created_unix_ms: d.created_at,
    }
}
