//! The `lensfit` command line: a thin shell that parses arguments, calls the library
//! and prints JSON on stdout, messages on stderr.

use std::net::SocketAddr;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Result;
use clap::{Args, Parser, Subcommand};

/// Approximate translucent meshes as thick spherical lenses and render their refractions.
#[derive(Parser)]
///
/// Without a subcommand, serves HTTP (as `lensfit serve`).
#[command(name = "lensfit", version, about, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    serve: ServeArgs,
}

#[derive(Subcommand)]
enum Command {
    /// Serve the HTTP API (the default): POST /v1/lenses, POST /v1/render, GET /healthz.
    Serve(ServeArgs),
}

/// `lensfit serve` flags; each also reads an environment variable.
#[derive(Args, Clone, Debug)]
struct ServeArgs {
    /// Address to listen on (port 0 picks a free port).
    #[arg(long, env = "LENSFIT_ADDR", default_value = "127.0.0.1:8080")]
    addr: SocketAddr,
    /// Largest request body, in bytes.
    #[arg(long, env = "LENSFIT_MAX_BODY_BYTES", default_value_t = lensfit::server::Limits::default().max_body_bytes)]
    max_body_bytes: usize,
    /// Most triangles in an uploaded mesh or a scene.
    #[arg(long, env = "LENSFIT_MAX_TRIANGLES", default_value_t = lensfit::server::Limits::default().max_triangles)]
    max_triangles: usize,
    /// Most vertices in an uploaded mesh or a scene.
    #[arg(long, env = "LENSFIT_MAX_VERTICES", default_value_t = lensfit::server::Limits::default().max_vertices)]
    max_vertices: usize,
    /// Most pixels (width × height) per render.
    #[arg(long, env = "LENSFIT_MAX_PIXELS", default_value_t = lensfit::server::Limits::default().max_pixels)]
    max_pixels: u64,
    /// Time budget of one render, in milliseconds; the renderer stops at it.
    #[arg(long, env = "LENSFIT_RENDER_TIMEOUT_MS", default_value_t = 10_000)]
    render_timeout_ms: u64,
    /// Time budget of a whole request (queueing included), in milliseconds.
    #[arg(long, env = "LENSFIT_REQUEST_TIMEOUT_MS", default_value_t = 30_000)]
    request_timeout_ms: u64,
    /// Renders running at once [default: half the cores, at least 1].
    #[arg(long, env = "LENSFIT_MAX_RENDERS")]
    max_renders: Option<usize>,
    /// Renders waiting for a slot before more are refused with 503.
    #[arg(long, env = "LENSFIT_RENDER_QUEUE", default_value_t = lensfit::server::Limits::default().render_queue)]
    render_queue: usize,
    /// Fits running at once [default: one per core].
    #[arg(long, env = "LENSFIT_MAX_FITS")]
    max_fits: Option<usize>,
    /// Fits waiting for a slot before more are refused with 503.
    #[arg(long, env = "LENSFIT_FIT_QUEUE", default_value_t = lensfit::server::Limits::default().fit_queue)]
    fit_queue: usize,
    /// Bytes of fit answers to cache (0 disables the cache).
    #[arg(long, env = "LENSFIT_CACHE_BYTES", default_value_t = lensfit::server::ServerConfig::default().cache_bytes)]
    cache_bytes: usize,
    /// Worker threads, async and CPU pool alike [default: one per core].
    #[arg(long, env = "LENSFIT_THREADS")]
    threads: Option<usize>,
}

impl ServeArgs {
    fn config(&self) -> lensfit::server::ServerConfig {
        use lensfit::server::{Limits, ServerConfig};
        let defaults = Limits::default();
        ServerConfig {
            addr: self.addr,
            limits: Limits {
                max_body_bytes: self.max_body_bytes,
                max_triangles: self.max_triangles,
                max_vertices: self.max_vertices,
                max_pixels: self.max_pixels,
                render_timeout: Duration::from_millis(self.render_timeout_ms),
                request_timeout: Duration::from_millis(self.request_timeout_ms),
                max_renders: self.max_renders.unwrap_or(defaults.max_renders),
                render_queue: self.render_queue,
                max_fits: self.max_fits.unwrap_or(defaults.max_fits),
                fit_queue: self.fit_queue,
            },
            cache_bytes: self.cache_bytes,
            threads: self.threads,
            ..ServerConfig::default()
        }
    }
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
    let command = cli.command.unwrap_or(Command::Serve(cli.serve));
    match command {
        Command::Serve(args) => {
            lensfit::server::run(&args.config())?;
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// Logs go to stderr through `tracing`; `RUST_LOG` (e.g. `info`, `lensfit=debug`) filters them.
fn init_tracing() {
    use tracing_subscriber::filter::Targets;
    use tracing_subscriber::prelude::*;
    let filter = std::env::var("RUST_LOG")
        .ok()
        .and_then(|s| s.parse::<Targets>().ok())
        .unwrap_or_else(|| {
            Targets::new()
                .with_default(tracing::Level::WARN)
                .with_target("lensfit::server", tracing::Level::INFO)
        });
    tracing_subscriber::registry()
        .with(tracing_subscriber::fmt::layer().with_writer(std::io::stderr))
        .with(filter)
        .init();
}
