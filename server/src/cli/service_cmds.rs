//! Service commands: `serve`, `worker`, `tenant`, the gRPC client commands and `quickstart`.

use clap::{Args, Subcommand};

/// Service subcommands.
#[derive(Subcommand, Debug)]
pub enum ServiceCommand {
    /// Start the gRPC server, the REST dashboard and local worker processes.
    Serve(ServeArgs),
}

/// `coalition serve`
#[derive(Args, Debug)]
pub struct ServeArgs {
    /// Data directory (SQLite file and artifacts).
    #[arg(long, default_value = "data")]
    pub data: std::path::PathBuf,
}

pub fn run(cmd: ServiceCommand) -> anyhow::Result<()> {
    match cmd {
        ServiceCommand::Serve(_) => anyhow::bail!("serve: not built yet"),
    }
}
