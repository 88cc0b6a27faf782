//! Command-line entry: the `coalition` subcommands, each group in its own module.

mod reproduce;
mod service_cmds;
mod sim_cmds;
mod train_cmds;

use clap::{Parser, Subcommand};

/// Coalition: train UGV–UAV robot coalitions with imitation-augmented reinforcement learning.
#[derive(Parser, Debug)]
#[command(name = "coalition", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

/// Every subcommand of `coalition`.
#[derive(Subcommand, Debug)]
pub enum Command {
    #[command(flatten)]
    Sim(sim_cmds::SimCommand),
    #[command(flatten)]
    Train(train_cmds::TrainCommand),
    #[command(flatten)]
    Service(service_cmds::ServiceCommand),
    /// Benchmarks of BENCHMARKS.md (build with --release).
    #[command(subcommand)]
    Bench(BenchCommand),
}

/// `coalition bench ...`
#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// Simulator throughput: world-steps/s and coalition-steps/s.
    Sim(sim_cmds::BenchSimArgs),
    /// Trainer: PPO update time vs PyTorch, training throughput, time to completion.
    Train(train_cmds::BenchTrainArgs),
    /// Service: queue claims/s, metric ingest points/s, REST series latency, download MB/s.
    Service(service_cmds::BenchServiceArgs),
    /// Load: N clients calling a mix of the public API for S seconds; calls/s, p50/p99, errors.
    Load(service_cmds::BenchLoadArgs),
}

/// Runs one parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Sim(c) => sim_cmds::run(c),
        Command::Train(c) => train_cmds::run(c),
        Command::Service(c) => service_cmds::run(c),
        Command::Bench(BenchCommand::Sim(a)) => sim_cmds::bench(a),
        Command::Bench(BenchCommand::Train(a)) => train_cmds::bench(a),
        Command::Bench(BenchCommand::Service(a)) => service_cmds::bench(a),
        Command::Bench(BenchCommand::Load(a)) => service_cmds::bench_load(a),
    }
}
