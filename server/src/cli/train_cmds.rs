//! Local training commands (no server): `train`, `eval`, `plot`, `export`, `reproduce`, and
//! `bench train` — arguments and output; the work is `coalition_worker::lab`'s.

use std::fs;
use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Subcommand};
use coalition_worker::lab;
use coalition_worker::rl::ExperimentConfig;
use coalition_worker::sim::Layout;
use coalition_worker::threads::{Threads, machine_threads};

use crate::console::{TrainBar, figure_line};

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
    /// A policy file from a checkpoint (`--checkpoint`, of any run, a cancelled one's too),
    /// and/or the deterministic policy as an ONNX model (`--onnx`: input `obs` [N, obs_dim],
    /// output `action` [N, act_dim], the normaliser in the graph).
    Export(ExportArgs),
}

/// `coalition export`
#[derive(Args, Debug)]
#[command(group(clap::ArgGroup::new("from").required(true).args(["policy", "checkpoint"])))]
pub struct ExportArgs {
    /// Policy file written by `train` or downloaded (`policy.safetensors`).
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Checkpoint file (`checkpoint.safetensors`, or one downloaded from the service).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// With --checkpoint: τ_E's file, when the run trained on a dataset file rather than on
    /// demonstrations it recorded.
    #[arg(long, requires = "checkpoint")]
    pub dataset: Option<PathBuf>,
    /// Write ONNX instead of safetensors.
    #[arg(long)]
    pub onnx: bool,
    /// Output file.
    #[arg(short = 'o', long)]
    pub out: PathBuf,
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
    /// Run the paper's Fig. 12 path test instead: targets (−5, −5, 5) and (−5, −5, 1), one
    /// coalition, 5 trials (`--layout` and `--paths` apply; `--episodes` and `--seed` do not).
    #[arg(long)]
    pub path_test: bool,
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
    /// Go on from an interrupted reproduction into the same --out: runs it finished with the
    /// same spec are read back, not trained again.
    #[arg(long)]
    pub resume: bool,
    /// Also run one ablation per departure of the comparison's spec from the paper's (hours
    /// more on 2 cores; with --resume, the comparison's finished runs are read back).
    #[arg(long)]
    pub ablations: bool,
}

/// `coalition bench train`
#[derive(Args, Debug)]
pub struct BenchTrainArgs {
    /// Print one JSON object per figure.
    #[arg(long)]
    pub json: bool,
    /// Only these figures (repeat the flag for several; default: all). The throughput runs
    /// take minutes.
    #[arg(long = "figure", value_enum)]
    pub figures: Vec<BenchFigure>,
    /// Compute threads (default: the machine's cores).
    #[arg(long, default_value_t = machine_threads())]
    pub threads: usize,
}

pub fn run(cmd: TrainCommand) -> anyhow::Result<()> {
    match cmd {
        TrainCommand::Train(a) => train(&a),
        TrainCommand::Eval(a) => eval(&a),
        TrainCommand::Plot(a) => {
            for path in lab::plot_dir(&a.dir)? {
                println!("{}", path.display());
            }
            Ok(())
        }
        TrainCommand::Export(a) => export(&a),
        TrainCommand::Reproduce(a) => {
            let report = lab::reproduce::reproduce(&lab::reproduce::Options {
                quick: a.quick,
                out: a.out,
                processes: a.threads,
                exe: std::env::current_exe()?,
                resume: a.resume,
                ablations: a.ablations,
            })?;
            println!("{}", report.display());
            Ok(())
        }
    }
}

fn export(a: &ExportArgs) -> anyhow::Result<()> {
    let policy = match (&a.policy, &a.checkpoint) {
        (Some(_), _) if !a.onnx => anyhow::bail!(
            "--policy is already a policy file: add --onnx to convert it, or export a --checkpoint"
        ),
        (Some(p), _) => p.clone(),
        (None, Some(ck)) => {
            // With --onnx the policy file goes beside the model.
            let policy = if a.onnx {
                a.out.with_extension("safetensors")
            } else {
                a.out.clone()
            };
            lab::policy_from_checkpoint(ck, a.dataset.as_deref(), &policy)?;
            println!("{}", policy.display());
            policy
        }
        (None, None) => anyhow::bail!("give --policy or --checkpoint"),
    };
    if a.onnx {
        let size = lab::onnx_from_policy(&policy, &a.out)?;
        println!("{} ({size} bytes)", a.out.display());
    }
    Ok(())
}

fn train(a: &TrainArgs) -> anyhow::Result<()> {
    let text =
        fs::read_to_string(&a.config).with_context(|| format!("reading {}", a.config.display()))?;
    let cfg = ExperimentConfig::from_toml_str(&text)
        .with_context(|| format!("spec {}", a.config.display()))?;
    let threads = Threads::new(a.threads).map_err(anyhow::Error::msg)?;
    let mut progress = TrainBar::new(&cfg, !a.quiet);
    let out = lab::train_dir(&cfg, &a.out, &threads, &mut progress)?;
    println!(
        "done: {} env steps; policy {}",
        out.env_steps,
        a.out.join(lab::POLICY).display()
    );
    if let Some(e) = out.eval {
        println!(
            "eval: completion {:.2}, return {:.1}, steps {:.0}, collisions UGV {:.2} / UAV {:.2}",
            e.completion_rate, e.mean_return, e.mean_steps, e.collisions_ugv, e.collisions_uav
        );
    }
    Ok(())
}

fn eval(a: &EvalArgs) -> anyhow::Result<()> {
    let layout = a.layout.as_deref().map(str::parse::<Layout>).transpose()?;
    let record = a.paths.is_some();
    let (rep, lname) = if a.path_test {
        lab::path_test_trials(&a.policy, layout)?
    } else {
        lab::eval_policy(&a.policy, layout, None, None, a.episodes, a.seed, record)?
    };
    if let Some(out) = &a.paths {
        fs::write(out, lab::paths_svg(&rep, &lname)?)
            .with_context(|| format!("writing {}", out.display()))?;
        eprintln!("wrote {}", out.display());
    }
    let s = &rep.summary;
    // Fig. 12's pattern: trials that reached both targets, and whose UAV rode, then flew.
    let path_test = a.path_test.then(|| lab::PathTestCounts::of(&rep));
    if a.json {
        let mut v = serde_json::to_value(s)?;
        v["layout"] = serde_json::json!(lname);
        v["policy"] = serde_json::json!(a.policy.display().to_string());
        if let Some(p) = path_test {
            v["path_test"] = serde_json::json!({"trials": p.trials, "both_targets": p.both, "rode_then_flew": p.rode_then_flew});
        }
        println!("{}", serde_json::to_string(&v)?);
        return Ok(());
    }
    if let Some(p) = path_test {
        println!(
            "Fig. 12 path test: both targets reached in {}/{} trials; the UAV rode ≥ 2 m docked before its first flight in {}/{}",
            p.both, p.trials, p.rode_then_flew, p.trials
        );
    }
    print!("{}", lab::eval_text(s, &lname));
    Ok(())
}

/// A figure of `coalition bench train`, named as in its JSON objects' `figure`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
#[value(rename_all = "snake_case")]
pub enum BenchFigure {
    /// The PPO minibatch update against PyTorch's.
    PpoUpdate,
    /// `specs/quick.toml` to 95 % training completion, with its phases.
    TimeToCompletion,
    /// Env steps/s of PPO and IADRL at the paper's and the quick sizes.
    TrainThroughput,
    /// The time to completion and IADRL's env steps/s, one thread against `--threads`, the
    /// two alternating round by round (minutes).
    ThreadScaling,
}

pub fn bench(args: BenchTrainArgs) -> anyhow::Result<()> {
    let threads = Threads::new(args.threads).map_err(anyhow::Error::msg)?;
    let figures = if args.figures.is_empty() {
        lab::bench::Figures::ALL
    } else {
        let has = |f| args.figures.contains(&f);
        lab::bench::Figures {
            ppo_update: has(BenchFigure::PpoUpdate),
            time_to_completion: has(BenchFigure::TimeToCompletion),
            train_throughput: has(BenchFigure::TrainThroughput),
            thread_scaling: has(BenchFigure::ThreadScaling),
        }
    };
    lab::bench::bench(&threads, figures, &mut |v| emit(&args, v))
}

fn emit(args: &BenchTrainArgs, v: &serde_json::Value) {
    if args.json {
        println!("{v}");
    } else {
        println!("{}", figure_line(v));
    }
}
