//! Local training commands (no server): `train`, `eval`, `plot`, `reproduce`, and `bench train`.

use std::fs;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use coalition_worker::rl::{
    self, EpisodeSummary, ExperimentConfig, JsonlSink, MetricSink, Trainer, keys, plot,
    sim_env::SimEnv,
};
use coalition_worker::sim::{Layout, TargetSelection};
use coalition_worker::threads::{Threads, machine_threads};

/// Local trainer subcommands.
#[derive(Subcommand, Debug)]
pub enum TrainCommand {
    /// Train locally from a spec; resumes if --out holds a checkpoint.
    Train(TrainArgs),
    /// Evaluate an exported policy with the deterministic action.
    Eval(EvalArgs),
    /// Learning curves and the Fig. 12 path plot of a training directory, as SVG.
    Plot(PlotArgs),
    /// Run IADRL, PPO, GAIL and BC on one budget and write REPRODUCTION.md with plots.
    Reproduce(ReproduceArgs),
}

/// `coalition train`
#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Experiment spec (TOML).
    #[arg(long)]
    pub config: PathBuf,
    /// Output directory (checkpoints, metrics, policy).
    #[arg(long)]
    pub out: PathBuf,
    /// No progress bar (log lines instead).
    #[arg(long)]
    pub quiet: bool,
    /// Compute threads (default: the machine's cores).
    #[arg(long, default_value_t = machine_threads())]
    pub threads: usize,
}

/// `coalition eval`
#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Policy file written by `train` (`policy.safetensors`).
    #[arg(long)]
    pub policy: PathBuf,
    /// Layout to evaluate on (default: the one it was trained on): simple or complex.
    #[arg(long)]
    pub layout: Option<String>,
    /// Episodes.
    #[arg(long, default_value_t = 20)]
    pub episodes: usize,
    /// Reset seed.
    #[arg(long, default_value_t = 12345)]
    pub seed: u64,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Also draw the paths of the first episodes (up to 8) over the layout, as an SVG file.
    #[arg(long)]
    pub paths: Option<PathBuf>,
}

/// `coalition plot`
#[derive(Args, Debug)]
pub struct PlotArgs {
    /// Training directory (holds metrics.jsonl and policy.safetensors).
    pub dir: PathBuf,
}

/// `coalition reproduce`
#[derive(Args, Debug)]
pub struct ReproduceArgs {
    /// The ≤ 5-minute variant.
    #[arg(long)]
    pub quick: bool,
    /// Output directory for runs, plots and REPRODUCTION.md.
    #[arg(long)]
    pub out: PathBuf,
    /// Compute threads in all, shared by the training processes running at once (default:
    /// the machine's cores).
    #[arg(long, default_value_t = machine_threads())]
    pub threads: usize,
}

/// `coalition bench train`
#[derive(Args, Debug)]
pub struct BenchTrainArgs {
    /// Print one JSON object per figure.
    #[arg(long)]
    pub json: bool,
    /// Only the PPO update figure (skip the throughput runs).
    #[arg(long)]
    pub update_only: bool,
    /// Compute threads (default: the machine's cores).
    #[arg(long, default_value_t = machine_threads())]
    pub threads: usize,
}

pub fn run(cmd: TrainCommand) -> anyhow::Result<()> {
    match cmd {
        TrainCommand::Train(a) => {
            let text = fs::read_to_string(&a.config)
                .with_context(|| format!("reading {}", a.config.display()))?;
            let cfg = ExperimentConfig::from_toml_str(&text)
                .with_context(|| format!("spec {}", a.config.display()))?;
            let threads = Threads::new(a.threads).map_err(anyhow::Error::msg)?;
            let out = train_dir(&cfg, &a.out, !a.quiet, &threads)?;
            println!(
                "done: {} env steps; policy {}",
                out.env_steps,
                a.out.join(POLICY).display()
            );
            if let Some(e) = out.eval {
                println!(
                    "eval: completion {:.2}, return {:.1}, steps {:.0}, collisions UGV {:.2} / UAV {:.2}",
                    e.completion_rate,
                    e.mean_return,
                    e.mean_steps,
                    e.collisions_ugv,
                    e.collisions_uav
                );
            }
            Ok(())
        }
        TrainCommand::Eval(a) => eval_cmd(&a),
        TrainCommand::Plot(a) => plot_dir(&a.dir),
        TrainCommand::Reproduce(a) => super::reproduce::reproduce(&a),
    }
}

/// File names inside a training directory.
pub const CHECKPOINT: &str = "checkpoint.safetensors";
/// The exported policy.
pub const POLICY: &str = "policy.safetensors";
/// One JSON record per metric.
pub const METRICS: &str = "metrics.jsonl";

/// What a finished local run produced.
#[derive(Debug)]
pub struct TrainOutcome {
    /// Env steps trained.
    pub env_steps: u64,
    /// Final evaluation.
    pub eval: Option<EpisodeSummary>,
}

/// Forwards records to a JSONL file and remembers the latest training figures for the bar.
struct TeeSink<W: Write> {
    file: JsonlSink<W>,
    completion: Option<f64>,
    ret: Option<f64>,
}

impl<W: Write + Send> MetricSink for TeeSink<W> {
    fn record(&mut self, step: u64, key: &str, value: f64) {
        self.file.record(step, key, value);
        if key == keys::COMPLETION_RATE {
            self.completion = Some(value);
        } else if key == keys::EPISODIC_RETURN {
            self.ret = Some(value);
        }
    }
}

/// Keeps only the records at or before `step` (after a resume, the curve continues from the
/// checkpoint; records the interrupted run wrote after it are dropped).
fn truncate_metrics(path: &Path, step: u64) -> anyhow::Result<()> {
    if !path.exists() {
        return Ok(());
    }
    let f = fs::File::open(path)?;
    let mut keep = String::new();
    for line in std::io::BufReader::new(f).lines() {
        let line = line?;
        let v: serde_json::Value = match serde_json::from_str(&line) {
            Ok(v) => v,
            Err(_) => continue,
        };
        if v["step"].as_u64().is_some_and(|s| s <= step) {
            keep.push_str(&line);
            keep.push('\n');
        }
    }
    fs::write(path, keep)?;
    Ok(())
}

/// Trains `cfg` into `dir` (resuming from its checkpoint if present), saving checkpoints at
/// the config's boundaries and the policy at the end.
pub fn train_dir(
    cfg: &ExperimentConfig,
    dir: &Path,
    progress: bool,
    threads: &Threads,
) -> anyhow::Result<TrainOutcome> {
    fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut trainer = Trainer::new(cfg.clone(), None)?;
    trainer.set_threads(threads.clone());
    let ck = dir.join(CHECKPOINT);
    let metrics_path = dir.join(METRICS);
    if ck.exists() {
        trainer
            .load_checkpoint(&ck)
            .with_context(|| format!("resuming from {}", ck.display()))?;
        truncate_metrics(&metrics_path, trainer.env_steps())?;
        eprintln!(
            "resuming {} at iteration {} ({} env steps)",
            ck.display(),
            trainer.iteration(),
            trainer.env_steps()
        );
    } else if metrics_path.exists() {
        fs::remove_file(&metrics_path)?;
    }
    fs::write(dir.join("spec.toml"), cfg.to_toml_string())?;
    let file = fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&metrics_path)?;
    let sink = TeeSink {
        file: JsonlSink::new(std::io::BufWriter::new(file)),
        completion: None,
        ret: None,
    };
    let bar = if progress {
        let b = indicatif::ProgressBar::new(cfg.budget_env_steps);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} env steps ({per_sec}, eta {eta}) {msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b.set_position(trainer.env_steps());
        b
    } else {
        indicatif::ProgressBar::hidden()
    };
    let mut hooks = DirHooks {
        sink,
        bar,
        progress,
        cfg,
        dir,
    };
    rl::drive::run(&mut trainer, &mut hooks)?;
    let DirHooks { mut sink, bar, .. } = hooks;
    bar.finish();
    sink.file_flush();
    trainer.save_checkpoint(&ck)?;
    trainer.export_policy(&dir.join(POLICY))?;
    let eval = trainer.last_eval().map(|e| e.summary.clone());
    if let Some(e) = &eval {
        fs::write(dir.join("eval.json"), serde_json::to_string_pretty(e)?)?;
    }
    Ok(TrainOutcome {
        env_steps: trainer.env_steps(),
        eval,
    })
}

impl<W: Write> TeeSink<W> {
    fn file_flush(&mut self) {
        self.file.flush();
    }
}

/// `coalition train`'s side of the run loop: the metrics file, the progress bar (or a log
/// line per iteration) and, at each checkpoint boundary, the checkpoint and the policy.
struct DirHooks<'a, W: Write> {
    sink: TeeSink<W>,
    bar: indicatif::ProgressBar,
    progress: bool,
    cfg: &'a ExperimentConfig,
    dir: &'a Path,
}

impl<W: Write + Send> rl::drive::RunHooks for DirHooks<'_, W> {
    fn sink(&mut self) -> &mut dyn rl::MetricSink {
        &mut self.sink
    }

    fn after_iteration(
        &mut self,
        _trainer: &mut Trainer,
        s: &rl::IterationSummary,
    ) -> Result<rl::drive::Flow, rl::TrainError> {
        let msg = format!(
            "{}: completion {} return {}",
            self.cfg.algorithm.name(),
            self.sink
                .completion
                .map_or("–".into(), |c| format!("{c:.2}")),
            self.sink.ret.map_or("–".into(), |r| format!("{r:.1}")),
        );
        self.bar
            .set_position(s.env_steps.min(self.cfg.budget_env_steps));
        self.bar.set_message(msg.clone());
        if !self.progress {
            eprintln!(
                "[{}] it {} {} env steps {msg}",
                self.cfg.name, s.iteration, s.env_steps
            );
        }
        Ok(rl::drive::Flow::Continue)
    }

    fn checkpoint(&mut self, trainer: &Trainer) -> Result<rl::drive::Flow, rl::TrainError> {
        self.sink.file_flush();
        trainer.save_checkpoint(&self.dir.join(CHECKPOINT))?;
        trainer.export_policy(&self.dir.join(POLICY))?;
        Ok(rl::drive::Flow::Continue)
    }
}

/// Evaluates a policy file on `layout` (or its own), `episodes` deterministic episodes.
pub fn eval_policy(
    policy: &Path,
    layout: Option<Layout>,
    targets: Option<TargetSelection>,
    coalitions: Option<usize>,
    episodes: usize,
    seed: u64,
    record: bool,
) -> anyhow::Result<(rl::EvalReport, String)> {
    let pf = rl::policy::load(policy)?;
    let mut env_cfg = pf.env.clone();
    if let Some(l) = layout {
        env_cfg.layout = l;
    }
    if let Some(t) = targets {
        env_cfg.targets = t;
    }
    if let Some(c) = coalitions {
        env_cfg.coalitions = c;
    }
    let lname = env_cfg.layout.name().to_string();
    let mut env = SimEnv::new(env_cfg, 1).map_err(anyhow::Error::msg)?;
    use coalition_worker::rl::VecEnv;
    if env.obs_dim() != pf.policy.net.in_dim() {
        bail!(
            "the policy expects {} observation floats, this environment gives {}",
            pf.policy.net.in_dim(),
            env.obs_dim()
        );
    }
    let rep =
        rl::eval::run_deterministic(&mut env, &pf.policy, &pf.obs_norm, episodes, seed, record)?;
    Ok((rep, lname))
}

fn eval_cmd(a: &EvalArgs) -> anyhow::Result<()> {
    let layout = a.layout.as_deref().map(str::parse::<Layout>).transpose()?;
    let record = a.paths.is_some();
    let (rep, lname) = eval_policy(&a.policy, layout, None, None, a.episodes, a.seed, record)?;
    if let Some(out) = &a.paths {
        write_paths(out, &rep, &lname)?;
    }
    let s = &rep.summary;
    if a.json {
        let mut v = serde_json::to_value(s)?;
        v["layout"] = serde_json::json!(lname);
        v["policy"] = serde_json::json!(a.policy.display().to_string());
        println!("{}", serde_json::to_string(&v)?);
    } else {
        println!(
            "layout {lname}, {} episodes (deterministic policy)",
            s.episodes
        );
        println!("  completion rate  {:.3}", s.completion_rate);
        println!("  mean return      {:.2}", s.mean_return);
        println!("  mean steps       {:.1}", s.mean_steps);
        println!(
            "  collisions/ep    UGV {:.2} (obstacle {:.2}, agent {:.2}); UAV {:.2} (obstacle {:.2}, agent {:.2})",
            s.collisions_ugv,
            s.collisions_ugv_obstacle,
            s.collisions_ugv_agent,
            s.collisions_uav,
            s.collisions_uav_obstacle,
            s.collisions_uav_agent
        );
        println!(
            "  bad targets {:.2}, UAV airborne steps {:.1}, battery failures {:.2}",
            s.bad_targets, s.airborne_steps, s.battery_failures
        );
    }
    Ok(())
}

/// Draws the first (up to 8) evaluation episodes of `rep` over the layout `lname`.
fn write_paths(out: &Path, rep: &rl::EvalReport, lname: &str) -> anyhow::Result<()> {
    use coalition_worker::sim::{Target, Trajectory, TrajectoryPoint, Warehouse};
    let layout: Layout = lname.parse()?;
    let trajectories: Vec<Trajectory> = rep
        .episodes
        .iter()
        .take(8)
        .filter_map(|e| {
            let points = e.trajectory.as_ref()?.iter().map(|p| TrajectoryPoint {
                ugv: [p[0], p[1], p[2]],
                uav: [p[3], p[4], p[5]],
                docked: p[6] > 0.5,
            });
            Some(Trajectory {
                layout,
                targets: e
                    .targets
                    .iter()
                    .map(|t| Target {
                        pos: [t[0], t[1], t[2]],
                        high: t[3] > 0.5,
                        reached: false,
                    })
                    .collect(),
                points: points.collect(),
            })
        })
        .collect();
    let done = rep.episodes.iter().take(8).filter(|e| e.success).count();
    let title = format!(
        "{lname} layout, {} evaluation episodes, {done} completed",
        trajectories.len()
    );
    let svg =
        coalition_worker::sim::render::render_svg(&Warehouse::new(layout), &trajectories, &title);
    fs::write(out, svg).with_context(|| format!("writing {}", out.display()))?;
    eprintln!("wrote {}", out.display());
    Ok(())
}

/// Reads `metrics.jsonl` into `key → [(step, value)]`.
pub fn read_metrics(
    path: &Path,
) -> anyhow::Result<std::collections::BTreeMap<String, Vec<(f64, f64)>>> {
    let f = fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut m: std::collections::BTreeMap<String, Vec<(f64, f64)>> = Default::default();
    for line in std::io::BufReader::new(f).lines() {
        let v: serde_json::Value = match serde_json::from_str(&line?) {
            Ok(v) => v,
            Err(_) => continue,
        };
        if let (Some(s), Some(k), Some(x)) =
            (v["step"].as_f64(), v["key"].as_str(), v["value"].as_f64())
        {
            m.entry(k.to_string()).or_default().push((s, x));
        }
    }
    Ok(m)
}

/// Trailing moving average over `w` points (curves of noisy per-iteration means).
pub fn smooth(points: &[(f64, f64)], w: usize) -> Vec<(f64, f64)> {
    (0..points.len())
        .map(|i| {
            let lo = i.saturating_sub(w.saturating_sub(1));
            let n = (i + 1 - lo) as f64;
            (
                points[i].0,
                points[lo..=i].iter().map(|p| p.1).sum::<f64>() / n,
            )
        })
        .collect()
}

/// The learning-curve figures: (file stem, title, y label, keys).
const FIGURES: &[(&str, &str, &str, &[&str])] = &[
    (
        "return",
        "Episode return (extrinsic)",
        "return",
        &[keys::EPISODIC_RETURN],
    ),
    (
        "completion",
        "Task completion rate",
        "completion",
        &[keys::COMPLETION_RATE, keys::EVAL_COMPLETION_RATE],
    ),
    (
        "steps",
        "Steps per episode",
        "steps",
        &[keys::EPISODIC_LENGTH],
    ),
    (
        "collisions",
        "Collisions per episode",
        "collisions",
        &[
            keys::COLLISIONS_TOTAL,
            keys::COLLISIONS_UGV,
            keys::COLLISIONS_UAV,
        ],
    ),
    (
        "losses",
        "Losses",
        "loss",
        &[
            keys::POLICY_LOSS,
            keys::VALUE_LOSS,
            keys::DISC_LOSS,
            keys::BC_LOSS,
        ],
    ),
];

fn plot_dir(dir: &Path) -> anyhow::Result<()> {
    let m = read_metrics(&dir.join(METRICS))?;
    let pdir = dir.join("plots");
    fs::create_dir_all(&pdir)?;
    for (stem, title, yl, ks) in FIGURES {
        let series: Vec<plot::Series> = ks
            .iter()
            .filter_map(|k| {
                m.get(*k).map(|p| plot::Series {
                    label: k.to_string(),
                    points: smooth(p, 5),
                })
            })
            .collect();
        if series.is_empty() {
            continue;
        }
        let svg = plot::line_chart(title, "env steps", yl, &series);
        let path = pdir.join(format!("{stem}.svg"));
        fs::write(&path, svg)?;
        println!("{}", path.display());
    }
    let policy = dir.join(POLICY);
    if policy.exists() {
        let path = pdir.join("paths.svg");
        fs::write(&path, path_test_svg(&policy, "Fig. 12 path test")?.0)?;
        println!("{}", path.display());
    }
    Ok(())
}

/// The Fig. 12 test with trajectories: targets (−5, −5, 5) and (−5, −5, 1), one coalition,
/// 5 trials of the deterministic policy.
pub fn path_test_trials(policy: &Path) -> anyhow::Result<rl::EvalReport> {
    let (rep, _) = eval_policy(
        policy,
        None,
        Some(TargetSelection::PathTest),
        Some(1),
        5,
        2020,
        true,
    )?;
    Ok(rep)
}

/// The Fig. 12 path plot of [`path_test_trials`], and their summary.
pub fn path_test_svg(policy: &Path, title: &str) -> anyhow::Result<(String, EpisodeSummary)> {
    let rep = path_test_trials(policy)?;
    let trials: Vec<plot::PathTrial> = rep
        .episodes
        .iter()
        .map(|e| plot::PathTrial {
            points: e.trajectory.clone().unwrap_or_default(),
            targets: e.targets.clone(),
            success: e.success,
        })
        .collect();
    let ok = trials.iter().filter(|t| t.success).count();
    Ok((
        plot::path_plot(
            &format!("{title}: {ok}/5 trials reached both targets"),
            &trials,
        ),
        rep.summary,
    ))
}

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

/// Env steps per second of whole training iterations (rollout + update) for `cfg`.
/// Env steps per second of `cfg`'s training: the median over `iterations` timed iterations
/// (after one of warm-up: allocations, page faults), since single iterations on a shared VM
/// swing by tens of percent.
fn throughput(cfg: &ExperimentConfig, iterations: usize, threads: &Threads) -> anyhow::Result<f64> {
    let expert = rl::data::load_expert(cfg)?;
    let mut t = Trainer::for_sim(cfg.clone(), expert)?;
    t.set_threads(threads.clone());
    t.run_iteration(&mut rl::NullSink)?;
    let mut rates = Vec::with_capacity(iterations);
    for _ in 0..iterations {
        let (start, s0) = (std::time::Instant::now(), t.env_steps());
        t.run_iteration(&mut rl::NullSink)?;
        rates.push((t.env_steps() - s0) as f64 / start.elapsed().as_secs_f64());
    }
    rates.sort_by(f64::total_cmp);
    Ok(rates[rates.len() / 2])
}

/// Timed iterations per throughput figure.
const THROUGHPUT_ITERATIONS: usize = 5;

/// Training completion the time-to-completion figure waits for, and the iterations it averages.
const COMPLETION_TARGET: f64 = 0.95;
const COMPLETION_WINDOW: usize = 5;

/// Wall-clock seconds (recording τ_E included) and env steps until the training completion
/// rate, averaged over the last `COMPLETION_WINDOW` iterations with episodes, first reaches
/// `COMPLETION_TARGET`; `None` if the budget runs out first. No evaluation inside the timing.
fn time_to_completion(
    base: &ExperimentConfig,
    threads: &Threads,
) -> anyhow::Result<Option<(f64, u64)>> {
    let mut cfg = base.clone();
    cfg.eval_interval = 0;
    let start = std::time::Instant::now();
    let expert = rl::data::load_expert(&cfg)?;
    let mut t = Trainer::for_sim(cfg, expert)?;
    t.set_threads(threads.clone());
    let mut recent = std::collections::VecDeque::new();
    while !t.is_done() {
        let s = t.run_iteration(&mut rl::NullSink)?;
        if s.episodes.episodes == 0 {
            continue;
        }
        recent.push_back(s.episodes.completion_rate);
        if recent.len() > COMPLETION_WINDOW {
            recent.pop_front();
        }
        let mean = recent.iter().sum::<f64>() / recent.len() as f64;
        if recent.len() == COMPLETION_WINDOW && mean >= COMPLETION_TARGET {
            return Ok(Some((start.elapsed().as_secs_f64(), s.env_steps)));
        }
    }
    Ok(None)
}

/// The throughput configuration: 5 coalitions (random spawns, as the paper's experiments), no
/// evaluation or checkpoints inside the timing.
pub fn throughput_config(base: &ExperimentConfig) -> ExperimentConfig {
    let mut c = base.clone();
    c.env.coalitions = 5;
    c.env.spawn = coalition_worker::sim::SpawnSelection::Random;
    // The warm start runs once before the first rollout, outside any steady-state timing (and
    // PPO refuses it).
    c.bc.pretrain_updates = 0;
    c.eval_interval = 0;
    c.checkpoint_interval = 0;
    c.budget_env_steps = 100_000_000_000;
    c
}

pub fn bench(args: BenchTrainArgs) -> anyhow::Result<()> {
    let obs = coalition_worker::sim::ObsLayout::from_config(&Default::default()).dim();
    let threads = Threads::new(args.threads).map_err(anyhow::Error::msg)?;
    let u = rl::bench::ppo_update(obs, 256, 512, 10, 50, &threads)?;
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
    emit(&args, &fig);
    if args.update_only {
        return Ok(());
    }

    let quick_text = include_str!("../../../specs/quick.toml");
    let quick_spec = ExperimentConfig::from_toml_str(quick_text)?;
    let mut fig = serde_json::json!({
        "figure": "time_to_completion", "spec": "specs/quick.toml",
        "algorithm": quick_spec.algorithm.name(), "coalitions": quick_spec.env.coalitions,
        "target_completion": COMPLETION_TARGET, "window_iterations": COMPLETION_WINDOW, "threads": threads.count(),
    });
    match time_to_completion(&quick_spec, &threads)? {
        Some((secs, steps)) => {
            fig["seconds"] = serde_json::json!(secs);
            fig["env_steps"] = serde_json::json!(steps);
        }
        None => fig["reached"] = serde_json::json!(false),
    }
    emit(&args, &fig);

    let mut algos = vec![rl::Algorithm::Ppo];
    if rl::data::load_expert(&ExperimentConfig::default()).is_ok() {
        algos.push(rl::Algorithm::Iadrl);
    }
    for alg in algos {
        let mut paper = throughput_config(&ExperimentConfig::default());
        paper.algorithm = alg;
        paper.ppo.rollout_steps = 512;
        let sps = throughput(&paper, THROUGHPUT_ITERATIONS, &threads)?;
        emit(
            &args,
            &serde_json::json!({
                "figure": "train_throughput", "spec": "paper sizes (3x512, D 2x128)",
                "algorithm": alg.name(), "coalitions": 5, "rollout_steps": 512, "env_steps_per_s": sps,
                "threads": threads.count(),
            }),
        );
        // PPO without the BC warm start, term and DAgger rows (validation refuses them), as
        // in `reproduce`.
        let quick = throughput_config(&super::reproduce::for_algorithm(&quick_spec, alg));
        let sps = throughput(&quick, THROUGHPUT_ITERATIONS, &threads)?;
        emit(
            &args,
            &serde_json::json!({
                "figure": "train_throughput", "spec": "specs/quick.toml",
                "algorithm": alg.name(), "coalitions": 5,
                "rollout_steps": quick.ppo.rollout_steps, "env_steps_per_s": sps,
                "threads": threads.count(),
            }),
        );
    }
    Ok(())
}

fn emit(args: &BenchTrainArgs, v: &serde_json::Value) {
    if args.json {
        println!("{v}");
    } else {
        let mut parts: Vec<String> = Vec::new();
        if let Some(o) = v.as_object() {
            for (k, x) in o {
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
                parts.push(format!("{k}={s}"));
            }
        }
        println!("{}", parts.join("  "));
    }
}
