//! Simulator commands: `demos record`, `render`, and `bench sim`. Thin wrappers: the work is
//! in `coalition_worker::{sim, demo}`.

use anyhow::Context;
use clap::{Args, Subcommand};
use coalition_worker::demo::{self, RecordConfig};
use coalition_worker::sim::render::render_svg;
use coalition_worker::sim::sensors::RayCaster;
use coalition_worker::sim::{
    EpisodeInfo, Layout, Scenario, SimConfig, TargetSelection, Trajectory, Warehouse,
    bench as sim_bench,
};
use std::path::PathBuf;

/// Simulator and demonstration subcommands.
#[derive(Subcommand, Debug)]
pub enum SimCommand {
    /// Demonstration datasets (τ_E).
    #[command(subcommand)]
    Demos(DemosCommand),
    /// Draw a top-down picture of a layout, optionally with an episode's paths.
    Render(RenderArgs),
}

/// `coalition demos ...`
#[derive(Subcommand, Debug)]
pub enum DemosCommand {
    /// Record τ_E with the scripted demonstrator (scenarios a–d of the paper's Fig. 4).
    Record(RecordArgs),
}

/// `coalition demos record`
#[derive(Args, Debug)]
pub struct RecordArgs {
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Completed episodes per scenario.
    #[arg(long, default_value_t = 10)]
    pub episodes_per_scenario: usize,
    /// Master seed (the default τ_E uses 0).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Scenarios to record, comma-separated (default all four: a,b,c,d).
    #[arg(long, value_delimiter = ',', default_value = "a,b,c,d")]
    pub scenarios: Vec<String>,
    /// Print the summary as one JSON object per scenario.
    #[arg(long)]
    pub json: bool,
}

/// `coalition render`
#[derive(Args, Debug)]
pub struct RenderArgs {
    /// Layout: simple or complex.
    #[arg(long, default_value = "simple")]
    pub layout: String,
    /// An episode JSON (an `EpisodeInfo` with its trajectory, or a bare trajectory), e.g. one
    /// of the `episode_*.json` files `demos record` writes.
    #[arg(long)]
    pub episode: Option<PathBuf>,
    /// Output SVG file.
    #[arg(short = 'o', long = "out")]
    pub out: PathBuf,
}

/// `coalition bench sim`
#[derive(Args, Debug)]
pub struct BenchSimArgs {
    /// Print one JSON object per configuration.
    #[arg(long)]
    pub json: bool,
    /// World steps timed per configuration.
    #[arg(long, default_value_t = 20_000)]
    pub world_steps: u64,
    /// Worlds stepped together (one thread).
    #[arg(long, default_value_t = 4)]
    pub worlds: usize,
}

pub fn run(cmd: SimCommand) -> anyhow::Result<()> {
    match cmd {
        SimCommand::Demos(DemosCommand::Record(a)) => record(a),
        SimCommand::Render(a) => render(a),
    }
}

/// File name of the recorded dataset inside `--out`.
pub const DATASET_FILE: &str = "tau_e.coaldemo";

fn record(a: RecordArgs) -> anyhow::Result<()> {
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let scenarios = a
        .scenarios
        .iter()
        .map(|s| s.trim().parse::<Scenario>())
        .collect::<Result<Vec<_>, _>>()?;
    let rc = RecordConfig {
        episodes_per_scenario: a.episodes_per_scenario,
        seed: a.seed,
        scenarios,
        ..RecordConfig::default()
    };
    let ds = demo::record(&rc).context("recording demonstrations")?;
    let path = a.out.join(DATASET_FILE);
    ds.save(&path)
        .with_context(|| format!("writing {}", path.display()))?;
    let summary_path = a.out.join("summary.json");
    let summary = serde_json::json!({
        "dataset": DATASET_FILE,
        "seed": a.seed,
        "episodes": ds.episodes().len(),
        "steps": ds.len(),
        "obs_dim": ds.obs_dim(),
        "act_dim": ds.act_dim(),
        "obs_layout": ds.header().obs_description,
        "config_hash": ds.header().config_hash,
        "scenarios": ds.summary(),
    });
    std::fs::write(
        &summary_path,
        serde_json::to_string_pretty(&summary)? + "\n",
    )
    .with_context(|| format!("writing {}", summary_path.display()))?;
    // The first episode of each scenario, with its trajectory, for `coalition render`.
    for s in &rc.scenarios {
        let Some(first) = ds
            .episodes()
            .iter()
            .find(|e| e.scenario.as_deref() == Some(s.name()))
        else {
            continue;
        };
        let cfg = SimConfig {
            targets: TargetSelection::Scenario { scenario: *s },
            record_trajectory: true,
            ..rc.sim.clone()
        };
        let ep = demo::run_episode(&cfg, first.seed)?;
        let p = a.out.join(format!("episode_{}.json", s.name()));
        std::fs::write(&p, serde_json::to_string(&ep.info)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    if a.json {
        for s in ds.summary() {
            println!("{}", serde_json::to_string(s)?);
        }
    } else {
        println!(
            "recorded {} episodes, {} steps (obs_dim {}, act_dim {}) -> {}",
            ds.episodes().len(),
            ds.len(),
            ds.obs_dim(),
            ds.act_dim(),
            path.display()
        );
        println!("scenario  completed/attempts  success  steps   mean return");
        for s in ds.summary() {
            println!(
                "{:<9} {:>9}/{:<8} {:>7.1}%  {:>6}  {:>10.1}",
                s.scenario,
                s.successes,
                s.attempts,
                100.0 * s.successes as f64 / s.attempts.max(1) as f64,
                s.steps,
                s.mean_return
            );
        }
    }
    let short: Vec<_> = ds
        .summary()
        .iter()
        .filter(|s| (s.successes as usize) < a.episodes_per_scenario)
        .map(|s| s.scenario.clone())
        .collect();
    anyhow::ensure!(
        short.is_empty(),
        "the demonstrator did not complete enough episodes of scenario(s) {short:?}"
    );
    Ok(())
}

fn render(a: RenderArgs) -> anyhow::Result<()> {
    let layout: Layout = a.layout.parse()?;
    let wh = Warehouse::new(layout);
    let mut episodes = Vec::new();
    let mut title = format!("{layout} layout");
    if let Some(p) = &a.episode {
        let text =
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
        let traj: Trajectory = match serde_json::from_str::<EpisodeInfo>(&text) {
            Ok(info) => info
                .trajectory
                .context("the episode has no trajectory (record it with record_trajectory)")?,
            Err(_) => serde_json::from_str(&text).with_context(|| {
                format!("{} is neither an episode nor a trajectory", p.display())
            })?,
        };
        anyhow::ensure!(
            traj.layout == layout,
            "the episode ran in the {} layout, not {layout}",
            traj.layout
        );
        title = format!(
            "{layout} layout, {} steps, {} targets",
            traj.points.len().saturating_sub(1),
            traj.targets.len()
        );
        episodes.push(traj);
    }
    let svg = render_svg(&wh, &episodes, &title);
    std::fs::write(&a.out, svg).with_context(|| format!("writing {}", a.out.display()))?;
    println!("wrote {}", a.out.display());
    Ok(())
}

pub fn bench(a: BenchSimArgs) -> anyhow::Result<()> {
    if cfg!(debug_assertions) {
        eprintln!(
            "warning: debug build; run `cargo run --release -p coalition-server -- bench sim`"
        );
    }
    let mut rows = Vec::new();
    let casters = [Some(RayCaster::Scene), Some(RayCaster::Rapier), None];
    for coalitions in [1, 5] {
        for layout in [Layout::Simple, Layout::Complex] {
            for rays in casters {
                let r = sim_bench::run(layout, coalitions, rays, a.worlds, a.world_steps)?;
                if a.json {
                    println!("{}", serde_json::to_string(&r)?);
                }
                rows.push(r);
            }
        }
    }
    if !a.json {
        println!("coalitions  layout   rays    world-steps/s  coalition-steps/s");
        for r in &rows {
            println!(
                "{:>10}  {:<7}  {:<6}  {:>13.0}  {:>17.0}",
                r.coalitions,
                r.layout.name(),
                r.rays,
                r.world_steps_per_s,
                r.coalition_steps_per_s
            );
        }
        // The casters against each other and against no rays, from this same run.
        for t in rows.chunks_exact(casters.len()) {
            let (scene, rapier, off) = (&t[0], &t[1], &t[2]);
            println!(
                "{} coalition(s), {}: scene rays {:.2}x rapier's; with rays a step runs at {:.0}% (scene) / {:.0}% (rapier) of the no-ray rate",
                scene.coalitions,
                scene.layout.name(),
                scene.world_steps_per_s / rapier.world_steps_per_s,
                100.0 * scene.world_steps_per_s / off.world_steps_per_s,
                100.0 * rapier.world_steps_per_s / off.world_steps_per_s
            );
        }
    }
    Ok(())
}
