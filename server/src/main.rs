//! The `coalition` binary: parses the command line and hands off to the library.

use clap::Parser;

fn main() -> anyhow::Result<()> {
    coalition_server::cli::run(coalition_server::cli::Cli::parse())
}
