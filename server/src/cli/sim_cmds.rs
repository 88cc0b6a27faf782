//! Simulator commands: `demos record`, `render`, and `bench sim`. Thin wrappers: the work is
//! in `coalition_worker::{lab, sim}`.

use anyhow::Context;
use clap::{Args, Subcommand};
use coalition_worker::demo::RecordConfig;
use coalition_worker::lab;
use coalition_worker::sim::RayCaster;
use coalition_worker::sim::{Layout, Scenario, bench as sim_bench};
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
    /// Episodes played side by side (default: the machine's cores); the dataset is the same
    /// on any number.
    #[arg(long, default_value_t = coalition_worker::threads::machine_threads())]
    pub threads: usize,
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

fn record(a: RecordArgs) -> anyhow::Result<()> {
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
    let threads = coalition_worker::threads::Threads::new(a.threads).map_err(anyhow::Error::msg)?;
    let (ds, path) = lab::record_dir(&a.out, &rc, &threads)?;
    if a.json {
        for s in ds.summary() {
            println!("{}", serde_json::to_string(s)?);
        }
    } else {
        print!("{}", lab::summary_table(&ds, &path));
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
    let svg = lab::render_file(a.layout.parse()?, a.episode.as_deref())?;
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
            for r in sim_bench::run(layout, coalitions, &casters, a.worlds, a.world_steps)? {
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
