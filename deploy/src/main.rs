//! `bpa`: one binary, one subcommand per role (see `bpa --help`).

use clap::Parser;

fn main() -> std::process::ExitCode {
    // SAFETY: the first line of main: no other thread exists yet.
    unsafe { bpa_protocol::session::default_zenoh_runtime() };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    match bpa_deploy::cli::main(bpa_deploy::cli::Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e)
            if e.downcast_ref::<bpa_deploy::launcher::Interrupted>()
                .is_some() =>
        {
            eprintln!("{e}");
            // The shell's code for a SIGINT.
            std::process::ExitCode::from(130)
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
