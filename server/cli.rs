//! The command line: one subcommand per job.

use clap::{Parser, Subcommand};

use crate::simulate::SimulateArgs;

/// Infers the communication topology of a drone swarm from its 3D tracks.
#[derive(Debug, Parser)]
#[command(name = "swarmtopo", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Simulate a swarm flight and write its tracks and ground truth.
    Simulate(Box<SimulateArgs>),
}

/// Runs one parsed command line.
///
/// # Errors
/// Whatever the command met: bad settings, unreadable or unwritable files.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Simulate(args) => crate::simulate::run(&args),
    }
}
