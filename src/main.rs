//! `denkf`: the command-line front end of the tensegrity DEnKF estimator.

mod cli;

use clap::Parser;

fn main() -> std::process::ExitCode {
    cli::logging::init();
    let args = cli::Cli::parse();
    match cli::run(args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
