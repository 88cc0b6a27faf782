//! Command-line entry: the `coalition` subcommands, each family in its own module. Each
//! command parses its arguments and calls the library (`coalition_worker::lab` for local
//! experiments, `app`, `client`, `console` and `quickstart` for the service).

mod bench_cmds;
mod client_cmds;
mod serve_cmds;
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
    Serve(serve_cmds::ServeCommand),
    #[command(flatten)]
    Client(client_cmds::ClientCommand),
    /// Benchmarks of BENCHMARKS.md (build with --release).
    #[command(subcommand)]
    Bench(bench_cmds::BenchCommand),
}

/// Runs one parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Sim(c) => sim_cmds::run(c),
        Command::Train(c) => train_cmds::run(c),
        Command::Serve(c) => serve_cmds::run(c),
        Command::Client(c) => client_cmds::run(c),
        Command::Bench(c) => bench_cmds::run(c),
    }
}
