//! The commands' side of a terminal: a TOML spec read into the protobuf spec, state names, an
//! experiment followed with a progress bar until it ends, and a local run's progress bar.

use std::path::Path;

use anyhow::{Context, bail};
use coalition_proto::v1 as pb;
use coalition_worker::lab::TrainProgress;
use coalition_worker::rl::{self, ExperimentConfig};

use crate::client::{Client, ClientError};
use crate::grpc::spec::spec_from_config;
use crate::load::LoadReport;

/// Reads a TOML spec into the protobuf spec.
pub fn load_spec(path: &Path, dataset: Option<&str>) -> anyhow::Result<pb::ExperimentSpec> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let cfg = ExperimentConfig::from_toml_str(&text)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    if cfg.dataset.path.is_some() {
        bail!(
            "{}: `dataset.path` names a file on this machine; upload it with `coalition datasets upload` and pass --dataset ID",
            path.display()
        );
    }
    Ok(spec_from_config(&cfg, dataset))
}

/// The share of its budget an experiment has trained, 0–1.
fn progress(e: &pb::Experiment) -> f64 {
    if e.budget_env_steps == 0 {
        0.0
    } else {
        (e.env_steps as f64 / e.budget_env_steps as f64).min(1.0)
    }
}

/// One experiment of `coalition list --json`.
pub fn list_json(e: &pb::Experiment) -> serde_json::Value {
    let eval = e.latest_eval.as_ref().map(|v| {
        serde_json::json!({"step": v.step, "completion_rate": v.completion_rate, "mean_return": v.mean_return, "mean_steps": v.mean_steps})
    });
    serde_json::json!({"id": e.id, "name": e.name, "state": state_name(e.state), "env_steps": e.env_steps, "budget_env_steps": e.budget_env_steps, "latest_eval": eval})
}

/// One experiment of `coalition list`: id, state, progress, latest evaluation, name.
pub fn list_line(e: &pb::Experiment) -> String {
    // The latest (final, once ended) deterministic evaluation tells a run that learned from one
    // that did not.
    let eval = e.latest_eval.as_ref().map_or_else(
        || "eval –".to_string(),
        |v| {
            format!(
                "eval completion {:.2} return {:.1} steps {:.0}",
                v.completion_rate, v.mean_return, v.mean_steps
            )
        },
    );
    format!(
        "{}\t{:<10}\t{:>5.1}%\t{eval}\t{}",
        e.id,
        state_name(e.state),
        progress(e) * 100.0,
        e.name
    )
}

/// The lowercase name of a protobuf state.
pub fn state_name(s: i32) -> &'static str {
    match pb::ExperimentState::try_from(s) {
        Ok(pb::ExperimentState::Queued) => "queued",
        Ok(pb::ExperimentState::Running) => "running",
        Ok(pb::ExperimentState::Succeeded) => "succeeded",
        Ok(pb::ExperimentState::Failed) => "failed",
        Ok(pb::ExperimentState::Cancelled) => "cancelled",
        _ => "unknown",
    }
}

/// Prints how an experiment ended; an error unless it succeeded.
pub fn finish_line(e: &pb::Experiment) -> anyhow::Result<()> {
    println!(
        "{} {} after {} env steps",
        e.id,
        state_name(e.state),
        e.env_steps
    );
    if e.state == pb::ExperimentState::Succeeded as i32 {
        Ok(())
    } else if e.error.is_empty() {
        bail!("experiment {} ended {}", e.id, state_name(e.state))
    } else {
        bail!(
            "experiment {} ended {}: {}",
            e.id,
            state_name(e.state),
            e.error
        )
    }
}

/// Follows `WatchExperiment` with a progress bar showing env steps, completion rate and return.
pub async fn watch_progress(c: &Client, id: &str) -> anyhow::Result<pb::Experiment> {
    use pb::watch_event::Event;
    let mut s = c.watch(id).await?;
    let bar = indicatif::ProgressBar::new(1);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} env steps  {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut last: Option<pb::Experiment> = None;
    let (mut completion, mut ret) = (f64::NAN, f64::NAN);
    let mut state = String::new();
    while let Some(ev) = s.message().await.map_err(ClientError::from)? {
        match ev.event {
            Some(Event::Experiment(e)) => {
                bar.set_length(e.budget_env_steps.max(1));
                bar.set_position(e.env_steps.min(e.budget_env_steps));
                state = format!("{} (attempt {})", state_name(e.state), e.attempt);
                last = Some(e);
            }
            Some(Event::Metrics(b)) => {
                for p in b.points {
                    if p.key.ends_with("completion_rate") && !p.key.starts_with("eval") {
                        completion = p.value;
                    } else if p.key == "charts/episodic_return" {
                        ret = p.value;
                    }
                    if p.step > bar.position() {
                        bar.set_position(p.step.min(bar.length().unwrap_or(u64::MAX)));
                    }
                }
            }
            Some(Event::Checkpoint(_)) | None => {}
        }
        bar.set_message(format!(
            "{state}  completion {completion:.2}  return {ret:.1}"
        ));
    }
    bar.finish();
    // The stream ends after the experiment ends; fetch its final form.
    let e = match last {
        Some(e) if e.state >= pb::ExperimentState::Succeeded as i32 => e,
        _ => c.get(id).await?,
    };
    Ok(e)
}

/// `coalition train`'s display: a progress bar, or a log line per iteration instead.
pub struct TrainBar {
    bar: indicatif::ProgressBar,
    quiet: bool,
    algorithm: &'static str,
    name: String,
    budget: u64,
}

impl TrainBar {
    /// The display of a run of `cfg`: a bar when `bar`, log lines otherwise.
    pub fn new(cfg: &ExperimentConfig, bar: bool) -> Self {
        let b = if bar {
            let b = indicatif::ProgressBar::new(cfg.budget_env_steps);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} env steps ({per_sec}, eta {eta}) {msg}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            b
        } else {
            indicatif::ProgressBar::hidden()
        };
        Self {
            bar: b,
            quiet: !bar,
            algorithm: cfg.algorithm.name(),
            name: cfg.name.clone(),
            budget: cfg.budget_env_steps,
        }
    }
}

impl TrainProgress for TrainBar {
    fn resumed(&mut self, checkpoint: &Path, iteration: u64, env_steps: u64) {
        eprintln!(
            "resuming {} at iteration {iteration} ({env_steps} env steps)",
            checkpoint.display()
        );
    }

    fn started(&mut self, env_steps: u64) {
        self.bar.set_position(env_steps);
    }

    fn iteration(&mut self, s: &rl::IterationSummary, completion: Option<f64>, ret: Option<f64>) {
        let msg = format!(
            "{}: completion {} return {}",
            self.algorithm,
            completion.map_or("–".into(), |c| format!("{c:.2}")),
            ret.map_or("–".into(), |r| format!("{r:.1}")),
        );
        self.bar.set_position(s.env_steps.min(self.budget));
        self.bar.set_message(msg.clone());
        if self.quiet {
            eprintln!(
                "[{}] it {} {} env steps {msg}",
                self.name, s.iteration, s.env_steps
            );
        }
    }

    fn finished(&mut self) {
        self.bar.finish();
    }
}

/// A benchmark figure (a JSON object) as one `key=value` line, numbers to 2 decimals.
pub fn figure_line(v: &serde_json::Value) -> String {
    let Some(o) = v.as_object() else {
        return v.to_string();
    };
    let parts: Vec<String> = o
        .iter()
        .map(|(k, x)| {
            let s = match x {
                serde_json::Value::Number(n) => n
                    .as_f64()
                    .map(|f| {
                        if f.fract() == 0.0 {
                            format!("{f:.0}")
                        } else {
                            format!("{f:.2}")
                        }
                    })
                    .unwrap_or_default(),
                serde_json::Value::String(s) => s.clone(),
                other => other.to_string(),
            };
            format!("{k}={s}")
        })
        .collect();
    parts.join("  ")
}

/// `coalition bench load`'s report as a table, one row per call.
pub struct LoadTable<'a>(pub &'a LoadReport);

impl std::fmt::Display for LoadTable<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let r = self.0;
        writeln!(
            f,
            "{} clients, {:.1} s, {}; {} watch streams of another tenant ({:.0} changes/s of the watched experiment)",
            r.clients, r.seconds, r.target, r.watch_streams, r.watched_changes_per_s
        )?;
        writeln!(
            f,
            "{:<18} {:>9} {:>9} {:>9} {:>9} {:>7}",
            "call", "calls", "calls/s", "p50 ms", "p99 ms", "errors"
        )?;
        for o in &r.ops {
            writeln!(
                f,
                "{:<18} {:>9} {:>9.1} {:>9.2} {:>9.2} {:>7}",
                o.call, o.calls, o.calls_per_s, o.p50_ms, o.p99_ms, o.errors
            )?;
            if let Some(e) = &o.first_error {
                writeln!(f, "{:<18} first error: {e}", "")?;
            }
        }
        writeln!(
            f,
            "{:<18} {:>9} {:>9.1} {:>9} {:>9} {:>7}",
            "total",
            r.ops.iter().map(|o| o.calls).sum::<u64>(),
            r.total_calls_per_s,
            "",
            "",
            r.total_errors
        )?;
        Ok(())
    }
}
