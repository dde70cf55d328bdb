//! The `lensfit` command line: a thin shell that parses arguments, calls the library
//! and prints JSON on stdout, messages on stderr.

use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};

/// Approximate translucent meshes as thick spherical lenses and render their refractions.
#[derive(Parser)]
#[command(name = "lensfit", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Trace rays through thick lenses: JSON lines on stdin, one JSON line per input
    /// line on stdout (see DESIGN.md, `lensfit trace`).
    Trace,
}

fn main() -> ExitCode {
    init_tracing();
    match run() {
        Ok(code) => code,
        Err(err) => {
            eprintln!("lensfit: {err:#}");
            ExitCode::FAILURE
        }
    }
}

fn run() -> Result<ExitCode> {
    let cli = Cli::parse();
    match cli.command {
        Command::Trace => trace(),
    }
}

fn trace() -> Result<ExitCode> {
    use std::io::{BufReader, BufWriter, ErrorKind};
    let input = BufReader::with_capacity(1 << 20, std::io::stdin().lock());
    let output = BufWriter::with_capacity(1 << 20, std::io::stdout().lock());
    match lensfit::api::trace::stream(input, output) {
        Ok(summary) => {
            tracing::info!(lines = summary.lines, errors = summary.errors, "trace done");
            Ok(ExitCode::SUCCESS)
        }
        // The reader of our output went away (`| head`): not an error of ours.
        Err(e) if e.kind() == ErrorKind::BrokenPipe => Ok(ExitCode::SUCCESS),
        Err(e) => Err(anyhow::Error::new(e).context("trace: reading stdin or writing stdout")),
    }
}

/// Logs go to stderr through `tracing`; `RUST_LOG` (e.g. `info`, `lensfit=debug`) filters them.
fn init_tracing() {
    use tracing_subscriber::filter::Targets;
    use tracing_subscriber::prelude::*;
    let filter = std::env::var("RUST_LOG")
        .ok()
        .and_then(|s| s.parse::<Targets>().ok())
        .unwrap_or_else(|| Targets::new().with_default(tracing::Level::WARN));
    tracing_subscriber::registry()
        .with(tracing_subscriber::fmt::layer().with_writer(std::io::stderr))
        .with(filter)
        .init();
}
