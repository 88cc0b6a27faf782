//! `coalition bench train`: the PPO update against PyTorch, training throughput and time to
//! completion, as one JSON object per figure.

use std::fs;

use crate::rl::{self, ExperimentConfig, Trainer};
use crate::threads::{Threads, barrier_wait_seconds};

use super::host::{core_round_trip_ns, parallel_ceiling};
use super::reproduce::for_algorithm;

/// The PyTorch reference of the update benchmark (DESIGN.md §7), embedded so the bench runs
/// from any checkout; run with the interpreter named by `COALITION_TORCH_PYTHON`.
const TORCH_SCRIPT: &str = include_str!("../../../specs/reference/torch_ppo_update.py");

fn torch_reference(obs: usize, threads: usize) -> Option<serde_json::Value> {
    let python = std::env::var("COALITION_TORCH_PYTHON").ok()?;
    let script =
        std::env::temp_dir().join(format!("coalition_torch_ppo_{}.py", std::process::id()));
    fs::write(&script, TORCH_SCRIPT).ok()?;
    let out = std::process::Command::new(python)
        .arg(&script)
        .arg(obs.to_string())
        .arg(threads.to_string())
        .output()
        .ok();
    let _ = fs::remove_file(&script);
    let out = out?;
    let text = String::from_utf8_lossy(&out.stdout);
    text.lines()
        .rev()
        .find_map(|l| serde_json::from_str(l).ok())
}

/// Seconds per phase: the `timers/…` metrics, by phase name.
type Phases = std::collections::BTreeMap<String, f64>;

/// Adds the `timers/…` metrics of one iteration's `sink` to `phases`.
fn add_phases(phases: &mut Phases, sink: rl::VecSink) {
    for (_, key, v) in sink.records {
        if let Some(phase) = key.strip_prefix("timers/") {
            *phases.entry(phase.to_string()).or_default() += v;
        }
    }
}

/// Env steps per second of `cfg`'s training: the median over `iterations` timed iterations
/// (after one of warm-up: allocations, page faults), since single iterations on a shared VM
/// swing by tens of percent; with the mean seconds per iteration of each phase, so that a
/// figure says which phase did not scale.
fn throughput(
    cfg: &ExperimentConfig,
    iterations: usize,
    threads: &Threads,
) -> anyhow::Result<(f64, Phases)> {
    let mut t = Trainer::new(cfg.clone(), None, threads)?;
    t.run_iteration(&mut rl::NullSink)?;
    let mut rates = Vec::with_capacity(iterations);
    let mut phases = Phases::new();
    for _ in 0..iterations {
        let mut sink = rl::VecSink::default();
        let (start, s0) = (std::time::Instant::now(), t.env_steps());
        t.run_iteration(&mut sink)?;
        rates.push((t.env_steps() - s0) as f64 / start.elapsed().as_secs_f64());
        add_phases(&mut phases, sink);
    }
    phases.values_mut().for_each(|s| *s /= iterations as f64);
    Ok((median(rates).expect("timed iterations"), phases))
}

/// Timed iterations per throughput figure.
const THROUGHPUT_ITERATIONS: usize = 5;

/// Rounds of a `thread_scaling` figure, each a one-thread run and a `--threads` run one after
/// the other: this VM's host moves every figure by up to 2 × within minutes (BENCHMARKS.md,
/// stops 36–41), so a ratio is fair only between runs this close, and the median of the
/// rounds' ratios is the figure.
const SCALING_ROUNDS: usize = 5;

/// Training completion the time-to-completion figure waits for, and the iterations it averages.
const COMPLETION_TARGET: f64 = 0.95;
const COMPLETION_WINDOW: usize = 5;

/// How long a time-to-completion run took, and where the time went.
struct Completion {
    /// Wall-clock seconds, recording τ_E included.
    seconds: f64,
    env_steps: u64,
    iterations: u64,
    /// Seconds recording or loading τ_E.
    expert_s: f64,
    /// Every `timers/…` metric summed over the iterations (the BC warm start, rollouts,
    /// DAgger probes, D and policy updates), so that a figure says which phase did not scale.
    phases: Phases,
}

/// Runs `base` until its training completion rate, averaged over the last
/// `COMPLETION_WINDOW` iterations with episodes, first reaches `COMPLETION_TARGET`; `None` if
/// the budget runs out first. No evaluation inside the timing.
fn time_to_completion(
    base: &ExperimentConfig,
    threads: &Threads,
) -> anyhow::Result<Option<Completion>> {
    let mut cfg = base.clone();
    cfg.eval_interval = 0;
    // τ_E is loaded apart from `Trainer::new` so that its recording is timed on its own.
    let start = std::time::Instant::now();
    let expert = rl::data::load_expert(&cfg, threads)?;
    let expert_s = start.elapsed().as_secs_f64();
    let mut t = Trainer::for_sim(cfg, expert)?;
    t.set_threads(threads.clone());
    let mut recent = std::collections::VecDeque::new();
    let mut phases = Phases::new();
    while !t.is_done() {
        let mut sink = rl::VecSink::default();
        let s = t.run_iteration(&mut sink)?;
        add_phases(&mut phases, sink);
        if s.episodes.episodes == 0 {
            continue;
        }
        recent.push_back(s.episodes.completion_rate);
        if recent.len() > COMPLETION_WINDOW {
            recent.pop_front();
        }
        let mean = recent.iter().sum::<f64>() / recent.len() as f64;
        if recent.len() == COMPLETION_WINDOW && mean >= COMPLETION_TARGET {
            return Ok(Some(Completion {
                seconds: start.elapsed().as_secs_f64(),
                env_steps: s.env_steps,
                iterations: t.iteration(),
                expert_s,
                phases,
            }));
        }
    }
    Ok(None)
}

/// The throughput configuration: 5 coalitions (random spawns, as the paper's experiments), no
/// evaluation or checkpoints inside the timing.
pub fn throughput_config(base: &ExperimentConfig) -> ExperimentConfig {
    let mut c = base.clone();
    c.env.coalitions = 5;
    c.env.spawn = crate::sim::SpawnSelection::Random;
    // The warm start runs once before the first rollout, outside any steady-state timing (and
    // PPO refuses it).
    c.bc.pretrain_updates = 0;
    c.eval_interval = 0;
    c.checkpoint_interval = 0;
    c.budget_env_steps = 100_000_000_000;
    c
}

/// What the paper-size throughput figures are labelled.
const PAPER_SIZES: &str = "paper sizes (3x512, D 2x128)";

/// The paper-size throughput configuration (`train_throughput`, `thread_scaling`): the
/// defaults (the paper's networks, one world) with 512-step rollouts.
fn paper_throughput_config() -> ExperimentConfig {
    let mut c = throughput_config(&ExperimentConfig::default());
    c.ppo.rollout_steps = 512;
    c
}

/// Which figures a `bench train` run measures (the throughput runs take minutes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Figures {
    /// `ppo_update`: the PPO minibatch update against PyTorch's.
    pub ppo_update: bool,
    /// `time_to_completion`: `specs/quick.toml` to 95 % training completion.
    pub time_to_completion: bool,
    /// `train_throughput`: env steps/s of PPO and IADRL at the paper's and the quick sizes.
    pub train_throughput: bool,
    /// `thread_scaling`: the time to completion and IADRL's env steps/s on one thread and on
    /// `--threads`, alternating round by round in one process.
    pub thread_scaling: bool,
}

impl Figures {
    /// Every figure.
    pub const ALL: Self = Self {
        ppo_update: true,
        time_to_completion: true,
        train_throughput: true,
        thread_scaling: true,
    };
}

/// Runs the benchmark's `figures` on `threads`, handing each figure to `emit` as soon as it
/// is measured; on two threads or more each carries `core_round_trip_ns`, measured just
/// after it (see [`core_round_trip_ns`]).
pub fn bench(
    threads: &Threads,
    figures: Figures,
    emit: &mut dyn FnMut(&serde_json::Value),
) -> anyhow::Result<()> {
    let emit = &mut |v: &serde_json::Value| match core_round_trip_ns(threads) {
        Some(ns) => {
            let mut v = v.clone();
            v["core_round_trip_ns"] = serde_json::json!(ns);
            emit(&v)
        }
        None => emit(v),
    };
    if figures.ppo_update {
        ppo_update_figure(threads, emit)?;
    }
    let quick_text = include_str!("../../../specs/quick.toml");
    let quick_spec = ExperimentConfig::from_toml_str(quick_text)?;
    if figures.time_to_completion {
        completion_figure(&quick_spec, threads, emit)?;
    }
    if figures.train_throughput {
        throughput_figures(&quick_spec, threads, emit)?;
    }
    if figures.thread_scaling {
        scaling_figures(&quick_spec, threads, emit)?;
    }
    Ok(())
}

fn ppo_update_figure(
    threads: &Threads,
    emit: &mut dyn FnMut(&serde_json::Value),
) -> anyhow::Result<()> {
    let obs = crate::sim::ObsLayout::from_config(&Default::default()).dim();
    let u = rl::bench::ppo_update(obs, 256, 512, 10, 50, threads)?;
    let torch = torch_reference(obs, threads.count());
    let torch_ms = torch.as_ref().and_then(|v| v["ppo_update_ms"].as_f64());
    let mut fig = serde_json::json!({
        "figure": "ppo_update",
        "obs": u.obs, "batch": u.batch, "hidden": "3x512 policy + 3x512 critic",
        "candle_ms": u.ms, "candle_gflops": u.gflops, "threads": u.threads,
    });
    match (&torch, torch_ms) {
        (Some(t), Some(ms)) => {
            fig["torch_ms"] = serde_json::json!(ms);
            fig["torch_version"] = t["torch"].clone();
            fig["torch_over_candle"] = serde_json::json!(ms / u.ms);
        }
        _ => {
            fig["torch"] = serde_json::json!(
                "torch not available (set COALITION_TORCH_PYTHON to a python with torch)"
            )
        }
    }
    emit(&fig);
    Ok(())
}

fn completion_figure(
    quick_spec: &ExperimentConfig,
    threads: &Threads,
    emit: &mut dyn FnMut(&serde_json::Value),
) -> anyhow::Result<()> {
    let mut fig = serde_json::json!({
        "figure": "time_to_completion", "spec": "specs/quick.toml",
        "algorithm": quick_spec.algorithm.name(), "coalitions": quick_spec.env.coalitions,
        "target_completion": COMPLETION_TARGET, "window_iterations": COMPLETION_WINDOW, "threads": threads.count(),
    });
    match time_to_completion(quick_spec, threads)? {
        Some(c) => {
            fig["seconds"] = serde_json::json!(c.seconds);
            fig["env_steps"] = serde_json::json!(c.env_steps);
            fig["iterations"] = serde_json::json!(c.iterations);
            fig["expert_s"] = serde_json::json!(c.expert_s);
            fig["phases_s"] = serde_json::json!(c.phases);
        }
        None => fig["reached"] = serde_json::json!(false),
    }
    emit(&fig);
    Ok(())
}

/// `thread_scaling`: what `threads` gain over one thread, taken in one process —
/// `specs/quick.toml`'s time to completion and IADRL's env steps/s at the paper's sizes and at
/// the quick ones (5 coalitions, as `train_throughput`). Nothing on one thread.
fn scaling_figures(
    quick_spec: &ExperimentConfig,
    threads: &Threads,
    emit: &mut dyn FnMut(&serde_json::Value),
) -> anyhow::Result<()> {
    if threads.count() < 2 {
        return Ok(());
    }
    let seconds = |t: &Threads| Ok(time_to_completion(quick_spec, t)?.map(|c| c.seconds));
    let spec = "specs/quick.toml";
    emit(&scaling(("time_to_completion_s", spec), threads, seconds)?);
    let quick = throughput_config(quick_spec);
    for (cfg, spec) in [(paper_throughput_config(), PAPER_SIZES), (quick, spec)] {
        let rate = |t: &Threads| Ok(Some(throughput(&cfg, THROUGHPUT_ITERATIONS, t)?.0));
        emit(&scaling(("iadrl_env_steps_per_s", spec), threads, rate)?);
    }
    Ok(())
}

/// [`SCALING_ROUNDS`] rounds of `run` on one thread then on `threads`: every round's figures,
/// ratio (`threads`' over one thread's), core round trip ([`core_round_trip_ns`], after the
/// round), parallel ceiling ([`parallel_ceiling`], the mean of one taken just before the
/// round and one just after) and barrier wait share (of the `threads` run's thread-seconds,
/// the part its threads spent at team barriers waiting for each other: the lockstep's cost of
/// a slower member; rayon's own idling in rollouts is not in it), and the medians of the
/// ratios and of the ceilings; `reached: false` if a run gave no figure (a time to completion
/// past its budget).
fn scaling(
    (measure, spec): (&str, &str),
    threads: &Threads,
    run: impl Fn(&Threads) -> anyhow::Result<Option<f64>>,
) -> anyhow::Result<serde_json::Value> {
    let mut fig = serde_json::json!({
        "figure": "thread_scaling", "measure": measure, "spec": spec, "threads": threads.count(),
    });
    let one = Threads::single();
    let (mut ones, mut many, mut trips, mut ceilings) = (vec![], vec![], vec![], vec![]);
    let mut waits = Vec::new();
    for _ in 0..SCALING_ROUNDS {
        let before = parallel_ceiling(threads);
        let a = run(&one)?;
        let (start, waited) = (std::time::Instant::now(), barrier_wait_seconds());
        let b = run(threads)?;
        let thread_seconds = start.elapsed().as_secs_f64() * threads.count() as f64;
        let (Some(a), Some(b)) = (a, b) else {
            fig["reached"] = serde_json::json!(false);
            return Ok(fig);
        };
        waits.push((barrier_wait_seconds() - waited) / thread_seconds);
        ones.push(a);
        many.push(b);
        // Where the vCPUs sat for this round, and what they gave a loop with nothing to
        // share: the two-thread figures follow both.
        trips.push(core_round_trip_ns(threads));
        ceilings.push(
            before
                .zip(parallel_ceiling(threads))
                .map(|(x, y)| (x + y) / 2.0),
        );
    }
    let ratios: Vec<f64> = many.iter().zip(&ones).map(|(m, o)| m / o).collect();
    fig["one_thread"] = serde_json::json!(ones);
    fig["n_threads"] = serde_json::json!(many);
    fig["ratios"] = serde_json::json!(ratios);
    fig["core_round_trip_ns_by_round"] = serde_json::json!(trips);
    fig["parallel_ceiling_by_round"] = serde_json::json!(ceilings);
    fig["barrier_wait_share_by_round"] = serde_json::json!(waits);
    fig["median_ratio"] = serde_json::json!(median(ratios));
    fig["median_parallel_ceiling"] = serde_json::json!(median(ceilings.into_iter().flatten()));
    Ok(fig)
}

/// The middle value (the upper one of an even count); `None` when there are none.
fn median(values: impl IntoIterator<Item = f64>) -> Option<f64> {
    let mut sorted: Vec<f64> = values.into_iter().collect();
    sorted.sort_by(f64::total_cmp);
    sorted.get(sorted.len() / 2).copied()
}

fn throughput_figures(
    quick_spec: &ExperimentConfig,
    threads: &Threads,
    emit: &mut dyn FnMut(&serde_json::Value),
) -> anyhow::Result<()> {
    let mut algos = vec![rl::Algorithm::Ppo];
    if rl::data::load_expert(&ExperimentConfig::default(), threads).is_ok() {
        algos.push(rl::Algorithm::Iadrl);
    }
    for alg in algos {
        let mut paper = paper_throughput_config();
        paper.algorithm = alg;
        let (sps, phases) = throughput(&paper, THROUGHPUT_ITERATIONS, threads)?;
        emit(&serde_json::json!({
            "figure": "train_throughput", "spec": PAPER_SIZES,
            "algorithm": alg.name(), "coalitions": 5, "rollout_steps": paper.ppo.rollout_steps,
            "env_steps_per_s": sps, "threads": threads.count(), "phases_s": phases,
        }));
        // The same with two worlds (as `specs/paper-dagger.toml`): one world's rollout is
        // one thread's work, two worlds' are split into a group per thread.
        paper.num_worlds = 2;
        let (sps, phases) = throughput(&paper, THROUGHPUT_ITERATIONS, threads)?;
        emit(&serde_json::json!({
            "figure": "train_throughput", "spec": format!("{PAPER_SIZES}, 2 worlds"),
            "algorithm": alg.name(), "coalitions": 5, "worlds": 2,
            "rollout_steps": paper.ppo.rollout_steps, "env_steps_per_s": sps,
            "threads": threads.count(), "phases_s": phases,
        }));
        // PPO without the BC warm start, term and DAgger rows (validation refuses them), as
        // in `reproduce`.
        let quick = throughput_config(&for_algorithm(quick_spec, alg));
        let (sps, phases) = throughput(&quick, THROUGHPUT_ITERATIONS, threads)?;
        emit(&serde_json::json!({
            "figure": "train_throughput", "spec": "specs/quick.toml",
            "algorithm": alg.name(), "coalitions": 5,
            "rollout_steps": quick.ppo.rollout_steps, "env_steps_per_s": sps,
            "threads": threads.count(), "phases_s": phases,
        }));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A scaling figure pairs each round's runs in order, its ratio is the many-thread run's
    /// over the one-thread run's, and its median is the middle ratio; a run without a figure
    /// ends it with `reached: false`.
    #[test]
    fn a_scaling_figure_pairs_the_rounds_and_takes_the_median_ratio() {
        let threads = Threads::new(2).unwrap();
        let calls = std::cell::Cell::new(0usize);
        // One-thread runs take 10, 20, 30, 40, 50 s; two-thread runs 6, 16, 15, 36, 20.
        let many = [6.0, 16.0, 15.0, 36.0, 20.0];
        let fig = scaling(("t", "s"), &threads, |t| {
            let k = calls.get();
            calls.set(k + 1);
            let round = k / 2;
            Ok(Some(match t.count() {
                1 => 10.0 * (round + 1) as f64,
                _ => many[round],
            }))
        })
        .unwrap();
        assert_eq!(calls.get(), 2 * SCALING_ROUNDS);
        assert_eq!(fig["ratios"], serde_json::json!([0.6, 0.8, 0.5, 0.9, 0.4]));
        assert_eq!(fig["median_ratio"], serde_json::json!(0.6));
        let trips = fig["core_round_trip_ns_by_round"]
            .as_array()
            .expect("a round trip per round");
        assert_eq!(trips.len(), SCALING_ROUNDS);
        assert!(trips.iter().all(|t| t.as_f64().is_some_and(|ns| ns > 0.0)));
        let ceilings = fig["parallel_ceiling_by_round"]
            .as_array()
            .expect("a ceiling per round");
        assert_eq!(ceilings.len(), SCALING_ROUNDS);
        assert!(ceilings.iter().all(|c| c.as_f64().is_some_and(|s| s > 0.0)));
        assert!(fig["median_parallel_ceiling"].as_f64().is_some());
        let waits = fig["barrier_wait_share_by_round"]
            .as_array()
            .expect("a wait share per round");
        assert_eq!(waits.len(), SCALING_ROUNDS);
        assert!(waits.iter().all(|w| w.as_f64().is_some_and(|s| s >= 0.0)));
        let fig = scaling(
            ("t", "s"),
            &threads,
            |t| Ok((t.count() == 1).then_some(1.0)),
        )
        .unwrap();
        assert_eq!(fig["reached"], serde_json::json!(false));
        assert!(fig.get("median_ratio").is_none());
    }
}
