//! `coalition bench …`: the benchmarks of BENCHMARKS.md (build with --release).

use std::time::Duration;

use clap::{Args, Subcommand};

use super::serve_cmds::runtime;
use super::{sim_cmds, train_cmds};

/// `coalition bench ...`
#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// Simulator throughput: world-steps/s and coalition-steps/s.
    Sim(sim_cmds::BenchSimArgs),
    /// Trainer: PPO update time vs PyTorch, training throughput, time to completion.
    Train(train_cmds::BenchTrainArgs),
    /// Service: queue claims/s, metric ingest points/s, REST series latency, download MB/s.
    Service(BenchServiceArgs),
    /// Load: N clients calling a mix of the public API for S seconds; calls/s, p50/p99, errors.
    Load(BenchLoadArgs),
}

/// `coalition bench service`
#[derive(Args, Debug)]
pub struct BenchServiceArgs {
    /// A PostgreSQL server to measure instead of SQLite (`postgres://USER@HOST/DB`; the user
    /// must be allowed to create databases: the run makes scratch ones and drops them).
    #[arg(long)]
    pub database: Option<String>,
    /// Print one JSON object per figure.
    #[arg(long)]
    pub json: bool,
}

/// `coalition bench load`
#[derive(Args, Debug)]
pub struct BenchLoadArgs {
    /// Concurrent clients, each on its own connection.
    #[arg(long, default_value_t = 200)]
    pub clients: usize,
    /// Seconds of load (after seeding).
    #[arg(long, default_value_t = 20)]
    pub seconds: u64,
    /// A running server to load (default: one started in-process on a temporary directory).
    #[arg(long, requires = "key")]
    pub server: Option<String>,
    /// API key for `--server`.
    #[arg(long, env = "COALITION_KEY", hide_env_values = true)]
    pub key: Option<String>,
    /// Watch streams a second tenant holds open on one experiment during the run (in-process:
    /// an experiment changed 20 times a second).
    #[arg(long, default_value_t = 0)]
    pub watch_streams: usize,
    /// API key of the second tenant, for `--watch-streams` against `--server`.
    #[arg(long)]
    pub watch_key: Option<String>,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs a benchmark.
pub fn run(cmd: BenchCommand) -> anyhow::Result<()> {
    match cmd {
        BenchCommand::Sim(a) => sim_cmds::bench(a),
        BenchCommand::Train(a) => train_cmds::bench(a),
        BenchCommand::Service(a) => {
            for f in runtime()?.block_on(crate::bench::run(a.database.as_deref()))? {
                if a.json {
                    println!("{}", serde_json::to_string(&f)?);
                } else {
                    println!("{f}");
                }
            }
            Ok(())
        }
        BenchCommand::Load(a) => {
            let cfg = crate::load::LoadConfig {
                clients: a.clients,
                duration: Duration::from_secs(a.seconds.max(1)),
                target: a.server.zip(a.key),
                watch_streams: a.watch_streams,
                watch_key: a.watch_key,
            };
            let r = runtime()?.block_on(crate::load::run(cfg))?;
            if a.json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                print!("{}", crate::console::LoadTable(&r));
            }
            Ok(())
        }
    }
}
