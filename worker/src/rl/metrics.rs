//! Metric records: the sink trait the trainer reports through, metric keys (CleanRL names
//! where one exists), and the aggregation of finished episodes into per-iteration figures.

use std::io::Write;

use super::env::EpisodeStats;

/// Receives `(step, key, value)` records; `step` is the env-step count (CleanRL's
/// `global_step`) at the end of the iteration that produced the value. `Send`: an iteration
/// runs on the trainer's compute pool.
pub trait MetricSink: Send {
    /// One record.
    fn record(&mut self, step: u64, key: &str, value: f64);
}

/// Discards everything.
#[derive(Debug, Default)]
pub struct NullSink;

impl MetricSink for NullSink {
    fn record(&mut self, _step: u64, _key: &str, _value: f64) {}
}

/// Keeps every record in memory (tests, the CLI).
#[derive(Debug, Default, Clone)]
pub struct VecSink {
    /// `(step, key, value)` in arrival order.
    pub records: Vec<(u64, String, f64)>,
}

impl MetricSink for VecSink {
    fn record(&mut self, step: u64, key: &str, value: f64) {
        self.records.push((step, key.to_string(), value));
    }
}

impl VecSink {
    /// The series of one key, `(step, value)`.
    pub fn series(&self, key: &str) -> Vec<(u64, f64)> {
        self.records
            .iter()
            .filter(|r| r.1 == key)
            .map(|r| (r.0, r.2))
            .collect()
    }
}

/// Appends one JSON object per record, `{"step":…,"key":…,"value":…}` (the CLI's
/// `metrics.jsonl`).
#[derive(Debug)]
pub struct JsonlSink<W: Write> {
    out: W,
}

impl<W: Write> JsonlSink<W> {
    /// A sink writing to `out`.
    pub fn new(out: W) -> Self {
        Self { out }
    }
}

impl<W: Write> JsonlSink<W> {
    /// Flushes the writer (best effort).
    pub fn flush(&mut self) {
        let _ = self.out.flush();
    }
}

impl<W: Write + Send> MetricSink for JsonlSink<W> {
    fn record(&mut self, step: u64, key: &str, value: f64) {
        let v = if value.is_finite() {
            serde_json::json!(value)
        } else {
            serde_json::Value::Null
        };
        let line = serde_json::json!({"step": step, "key": key, "value": v});
        // A metrics file that cannot be written must not stop training; the caller sees the
        // files it asked for missing.
        let _ = writeln!(self.out, "{line}");
    }
}

/// Metric keys.
pub mod keys {
    /// Mean extrinsic episode return.
    pub const EPISODIC_RETURN: &str = "charts/episodic_return";
    /// Mean episode length, steps.
    pub const EPISODIC_LENGTH: &str = "charts/episodic_length";
    /// Episodes that reached all targets / episodes ended (eq. 11 with its evident intent).
    pub const COMPLETION_RATE: &str = "charts/completion_rate";
    /// Episodes ended this iteration.
    pub const EPISODES: &str = "charts/episodes";
    /// Mean collisions per episode, each kind and in total.
    pub const COLLISIONS_UGV_OBSTACLE: &str = "charts/collisions_ugv_obstacle";
    /// UGV–agent.
    pub const COLLISIONS_UGV_AGENT: &str = "charts/collisions_ugv_agent";
    /// UAV–obstacle.
    pub const COLLISIONS_UAV_OBSTACLE: &str = "charts/collisions_uav_obstacle";
    /// UAV–agent.
    pub const COLLISIONS_UAV_AGENT: &str = "charts/collisions_uav_agent";
    /// All UGV collisions.
    pub const COLLISIONS_UGV: &str = "charts/collisions_ugv";
    /// All UAV collisions.
    pub const COLLISIONS_UAV: &str = "charts/collisions_uav";
    /// All collisions.
    pub const COLLISIONS_TOTAL: &str = "charts/collisions_total";
    /// Low targets reached by the UAV, per episode.
    pub const BAD_TARGETS: &str = "charts/bad_targets";
    /// UAV airborne steps per episode.
    pub const AIRBORNE_STEPS: &str = "charts/uav_airborne_steps";
    /// Fraction of episodes whose UAV battery ran out.
    pub const BATTERY_FAILURES: &str = "charts/battery_failures";
    /// Fraction of targets reached per episode.
    pub const TARGETS_REACHED: &str = "charts/targets_reached_fraction";
    /// Mean extrinsic reward per step in the rollout.
    pub const REWARD_EXTRINSIC: &str = "charts/reward_extrinsic";
    /// Mean imitation reward per step (eq. 6).
    pub const REWARD_IMITATION: &str = "charts/reward_imitation";
    /// Current learning rate.
    pub const LEARNING_RATE: &str = "charts/learning_rate";
    /// Env steps per second (wall clock, like the `timers/` keys: see [`is_wall_clock`]).
    pub const SPS: &str = "charts/SPS";
    /// Seconds of the BC warm start (the first iteration of a run with one).
    pub const TIME_BC_PRETRAIN: &str = "timers/bc_pretrain_s";
    /// Seconds of the iteration's rollout (Algorithm 1 line 3).
    pub const TIME_ROLLOUT: &str = "timers/rollout_s";
    /// Seconds of DAgger's deterministic probe.
    pub const TIME_DAGGER_PROBE: &str = "timers/dagger_probe_s";
    /// Seconds of D's update and the imitation rewards (line 4).
    pub const TIME_DISCRIMINATOR: &str = "timers/discriminator_s";
    /// Seconds of the policy's update: PPO's (lines 5–6, the BC term included) or BC's.
    pub const TIME_POLICY_UPDATE: &str = "timers/policy_update_s";
    /// Seconds of the evaluation, when one ran.
    pub const TIME_EVAL: &str = "timers/eval_s";

    /// Keys measured on the wall clock: the only metrics that differ between two runs of the
    /// same spec, seed and shards (a resumed run's and a thread count's equality excludes them).
    pub fn is_wall_clock(key: &str) -> bool {
        key == SPS || key.starts_with("timers/")
    }
    /// PPO clipped surrogate loss.
    pub const POLICY_LOSS: &str = "losses/policy_loss";
    /// Value loss.
    pub const VALUE_LOSS: &str = "losses/value_loss";
    /// Policy entropy.
    pub const ENTROPY: &str = "losses/entropy";
    /// Approximate KL(π_old ‖ π).
    pub const APPROX_KL: &str = "losses/approx_kl";
    /// Fraction of clipped ratios.
    pub const CLIPFRAC: &str = "losses/clipfrac";
    /// 1 − Var(R − V)/Var(R).
    pub const EXPLAINED_VARIANCE: &str = "losses/explained_variance";
    /// Gradient norm before clipping.
    pub const GRAD_NORM: &str = "losses/grad_norm";
    /// Discriminator loss (negated eq. 3).
    pub const DISC_LOSS: &str = "losses/discriminator_loss";
    /// Gradient penalty.
    pub const GRADIENT_PENALTY: &str = "losses/gradient_penalty";
    /// BC negative log-likelihood.
    pub const BC_LOSS: &str = "losses/bc_loss";
    /// BC action mean-squared error on τ_E.
    pub const BC_ACTION_MSE: &str = "losses/bc_action_mse";
    /// DAgger (`bc.dagger_rows`): mean squared gap between the policy's deterministic action
    /// and the demonstrator's label on the rollout's own states (0 = it acts as the
    /// demonstrator would wherever it goes).
    pub const DAGGER_LABEL_MSE: &str = "losses/dagger_label_mse";
    /// DAgger for IADRL and GAIL: deterministic probe steps this iteration (labelled, not in
    /// the env-step budget).
    pub const DAGGER_PROBE_STEPS: &str = "charts/dagger_probe_steps";
    /// Action mean-squared error of the BC warm start's last minibatch (iteration 0 only).
    pub const BC_PRETRAIN_MSE: &str = "losses/bc_pretrain_mse";
    /// Mean D on expert samples.
    pub const DISC_EXPERT_SCORE: &str = "discriminator/expert_score";
    /// Mean D on policy samples.
    pub const DISC_POLICY_SCORE: &str = "discriminator/policy_score";
    /// Evaluation (deterministic policy) completion rate.
    pub const EVAL_COMPLETION_RATE: &str = "eval/completion_rate";
    /// Evaluation mean return.
    pub const EVAL_RETURN: &str = "eval/episodic_return";
    /// Evaluation mean steps.
    pub const EVAL_LENGTH: &str = "eval/episodic_length";
    /// Evaluation UGV collisions per episode.
    pub const EVAL_COLLISIONS_UGV: &str = "eval/collisions_ugv";
    /// Evaluation UAV collisions per episode.
    pub const EVAL_COLLISIONS_UAV: &str = "eval/collisions_uav";
}

/// Per-episode means of a set of finished episodes.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeSummary {
    /// Episodes aggregated.
    pub episodes: usize,
    /// Completion rate, `successes / episodes`.
    pub completion_rate: f64,
    /// Mean extrinsic return.
    pub mean_return: f64,
    /// Mean steps, a timed-out episode counted as its `max_steps`.
    pub mean_steps: f64,
    /// Mean steps of the completed episodes only (the paper's Fig. 9 measure); `None` when
    /// none completed.
    #[serde(default)]
    pub mean_steps_completed: Option<f64>,
    /// Mean UGV–obstacle collisions.
    pub collisions_ugv_obstacle: f64,
    /// Mean UGV–agent collisions.
    pub collisions_ugv_agent: f64,
    /// Mean UAV–obstacle collisions.
    pub collisions_uav_obstacle: f64,
    /// Mean UAV–agent collisions.
    pub collisions_uav_agent: f64,
    /// Mean UGV collisions (both kinds).
    pub collisions_ugv: f64,
    /// Mean UAV collisions (both kinds).
    pub collisions_uav: f64,
    /// Mean bad targets.
    pub bad_targets: f64,
    /// Mean UAV airborne steps.
    pub airborne_steps: f64,
    /// Fraction with a battery failure.
    pub battery_failures: f64,
    /// Mean fraction of targets reached.
    pub targets_reached_fraction: f64,
}

impl EpisodeSummary {
    /// Aggregates `eps` (all zero when empty).
    pub fn from_episodes(eps: &[EpisodeStats]) -> Self {
        let n = eps.len();
        if n == 0 {
            return Self::default();
        }
        let mean = |f: &dyn Fn(&EpisodeStats) -> f64| eps.iter().map(f).sum::<f64>() / n as f64;
        Self {
            episodes: n,
            completion_rate: mean(&|e| e.success as u8 as f64),
            mean_return: mean(&|e| e.ret),
            mean_steps: mean(&|e| e.steps as f64),
            mean_steps_completed: {
                let done: Vec<f64> = eps
                    .iter()
                    .filter(|e| e.success)
                    .map(|e| e.steps as f64)
                    .collect();
                (!done.is_empty()).then(|| done.iter().sum::<f64>() / done.len() as f64)
            },
            collisions_ugv_obstacle: mean(&|e| e.ugv_obstacle as f64),
            collisions_ugv_agent: mean(&|e| e.ugv_agent as f64),
            collisions_uav_obstacle: mean(&|e| e.uav_obstacle as f64),
            collisions_uav_agent: mean(&|e| e.uav_agent as f64),
            collisions_ugv: mean(&|e| (e.ugv_obstacle + e.ugv_agent) as f64),
            collisions_uav: mean(&|e| (e.uav_obstacle + e.uav_agent) as f64),
            bad_targets: mean(&|e| e.bad_targets as f64),
            airborne_steps: mean(&|e| e.airborne_steps as f64),
            battery_failures: mean(&|e| e.battery_failure as u8 as f64),
            targets_reached_fraction: mean(&|e| {
                e.targets_reached as f64 / e.targets_total.max(1) as f64
            }),
        }
    }

    /// The training-episode metrics of this summary, `(key, value)`.
    pub fn train_metrics(&self) -> Vec<(&'static str, f64)> {
        vec![
            (keys::EPISODES, self.episodes as f64),
            (keys::EPISODIC_RETURN, self.mean_return),
            (keys::EPISODIC_LENGTH, self.mean_steps),
            (keys::COMPLETION_RATE, self.completion_rate),
            (keys::COLLISIONS_UGV_OBSTACLE, self.collisions_ugv_obstacle),
            (keys::COLLISIONS_UGV_AGENT, self.collisions_ugv_agent),
            (keys::COLLISIONS_UAV_OBSTACLE, self.collisions_uav_obstacle),
            (keys::COLLISIONS_UAV_AGENT, self.collisions_uav_agent),
            (keys::COLLISIONS_UGV, self.collisions_ugv),
            (keys::COLLISIONS_UAV, self.collisions_uav),
            (
                keys::COLLISIONS_TOTAL,
                self.collisions_ugv + self.collisions_uav,
            ),
            (keys::BAD_TARGETS, self.bad_targets),
            (keys::AIRBORNE_STEPS, self.airborne_steps),
            (keys::BATTERY_FAILURES, self.battery_failures),
            (keys::TARGETS_REACHED, self.targets_reached_fraction),
        ]
    }
}
