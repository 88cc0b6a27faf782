//! Simulator commands: `demos record`, `render`, and `bench sim`.

use clap::{Args, Subcommand};

/// Simulator and demonstration subcommands.
#[derive(Subcommand, Debug)]
pub enum SimCommand {
    /// Draw a top-down picture of a layout, optionally with an episode's paths.
    Render(RenderArgs),
}

/// `coalition render`
#[derive(Args, Debug)]
pub struct RenderArgs {
    /// Layout: simple or complex.
    #[arg(long, default_value = "simple")]
    pub layout: String,
}

/// `coalition bench sim`
#[derive(Args, Debug)]
pub struct BenchSimArgs {
    /// Print one JSON object per configuration.
    #[arg(long)]
    pub json: bool,
}

pub fn run(cmd: SimCommand) -> anyhow::Result<()> {
    match cmd {
        SimCommand::Render(_) => anyhow::bail!("render: not built yet"),
    }
}

pub fn bench(_args: BenchSimArgs) -> anyhow::Result<()> {
    anyhow::bail!("bench sim: not built yet")
}
