//! Local training commands (no server): `train`, `eval`, `plot`, `reproduce`, and `bench train`.

use clap::{Args, Subcommand};

/// Local trainer subcommands.
#[derive(Subcommand, Debug)]
pub enum TrainCommand {
    /// Train locally from a spec; resumes if --out holds a checkpoint.
    Train(TrainArgs),
}

/// `coalition train`
#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Experiment spec (TOML).
    #[arg(long)]
    pub config: std::path::PathBuf,
    /// Output directory (checkpoints, metrics, policy).
    #[arg(long)]
    pub out: std::path::PathBuf,
}

/// `coalition bench train`
#[derive(Args, Debug)]
pub struct BenchTrainArgs {
    /// Print one JSON object per figure.
    #[arg(long)]
    pub json: bool,
}

pub fn run(cmd: TrainCommand) -> anyhow::Result<()> {
    match cmd {
        TrainCommand::Train(_) => anyhow::bail!("train: not built yet"),
    }
}

pub fn bench(_args: BenchTrainArgs) -> anyhow::Result<()> {
    anyhow::bail!("bench train: not built yet")
}
