use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = swarmtopo::cli::Cli::parse();
    match swarmtopo::cli::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
