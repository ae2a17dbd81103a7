//! `bpa`: one binary, one subcommand per role (see `bpa --help`). [`cli`] parses the command
//! line and calls the library crates: `bpa-launch` for `run` and `resume`, the role crates for
//! `learner`, `actor`, `advisor` and `human`, `bpa-results` for `report`, `eval` and `render`.

mod allocator;
mod bench;
mod cli;
mod elbow;

use clap::Parser;

fn main() -> std::process::ExitCode {
    // SAFETY: the first line of main: no other thread exists yet.
    unsafe { bpa_protocol::session::default_zenoh_runtime() };
    allocator::configure();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    match cli::main(cli::Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e)
            if e.downcast_ref::<bpa_launch::launcher::Interrupted>()
                .is_some() =>
        {
            bpa_protocol::errln!("{e}");
            // The shell's code for a SIGINT.
            std::process::ExitCode::from(130)
        }
        Err(e) => {
            bpa_protocol::errln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
