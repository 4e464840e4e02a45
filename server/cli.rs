//! The command line: one subcommand per job.

use clap::{Parser, Subcommand};

use crate::analyze::{AnalyzeArgs, SmoothArgs};
use crate::backup::BackupArgs;
use crate::experiments::ExperimentsArgs;
use crate::serve::ServeArgs;
use crate::simulate::SimulateArgs;
use crate::stream::StreamArgs;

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
    /// Infer the communication topology from a track file.
    Analyze(AnalyzeArgs),
    /// Simulate a swarm flight and write its tracks and ground truth.
    Simulate(Box<SimulateArgs>),
    /// Smooth each drone's track with CCMA and print the CSV.
    Smooth(SmoothArgs),
    /// Run the paper's experiments (and harder ones) on simulated swarms and print the table.
    Experiments(ExperimentsArgs),
    /// Run the analysis server: REST API, job queue and workers, SQLite store.
    Serve(Box<ServeArgs>),
    /// Copy a data dir (database and recordings) consistently, while the server runs.
    Backup(BackupArgs),
    /// Stream a track file to a server over gRPC: submit it and follow the job, or analyse it
    /// live.
    Stream(Box<StreamArgs>),
}

/// Runs one parsed command line.
///
/// # Errors
/// Whatever the command met: bad settings, unreadable or unwritable files.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Analyze(args) => crate::analyze::run(&args),
        Command::Simulate(args) => crate::simulate::run(&args),
        Command::Smooth(args) => crate::analyze::run_smooth(&args),
        Command::Experiments(args) => crate::experiments::run(&args),
        Command::Serve(args) => crate::serve::run_cli(&args),
        Command::Backup(args) => crate::backup::run(&args),
        Command::Stream(args) => crate::stream::run(&args),
    }
}
