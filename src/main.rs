//! The `lensfit` command line: a thin shell that parses arguments, calls the library
//! and prints JSON on stdout, messages on stderr.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use std::io::Write;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use lensfit::render::scene::DirResolver;

/// Approximate translucent meshes as thick spherical lenses and render their refractions.
#[derive(Parser)]
///
/// Without a subcommand, serves HTTP (as `lensfit serve`).
#[command(
    name = "lensfit",
    version,
    about,
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    serve: ServeArgs,
}

#[derive(Subcommand)]
enum Command {
    /// Serve the HTTP API (the default): POST /v1/lenses, POST /v1/render, POST
    /// /v1/trade, GET /healthz.
    Serve(ServeArgs),
    /// Fit a thick spherical lens (or, with a budget, lens domains) to a mesh and print it
    /// as JSON (the `FitResponse` schema of openapi.yaml).
    Fit(FitArgs),
    /// Write an analytic mesh (a lens or a sphere) as OBJ or GLB.
    #[command(subcommand)]
    Gen(GenCommand),
    /// Trace rays through thick lenses: JSON lines on stdin, one JSON line per input
    /// line on stdout (the format is in the README).
    Trace,
    /// Render a scene (JSON: the `Scene` schema of openapi.yaml) to an sRGB PNG; without
    /// a scene, a built-in demo of what lensfit does.
    Render(RenderArgs),
    /// Measure the speed/accuracy trade of a scene: every refraction model, smaller
    /// environment maps and lens-domain budgets, each timed and scored against
    /// ray-traced; writes DIR/report.json, report.md, tradeoff.png and sheet.png, and
    /// prints the report JSON.
    Trade(TradeArgs),
}

#[derive(Args)]
struct TradeArgs {
    /// The scene file; file paths in it are relative to it. Omit for the demo scene.
    scene: Option<PathBuf>,
    /// Output folder (created if missing).
    #[arg(short, long, default_value = "trade")]
    output: PathBuf,
    /// Timed runs of each configuration (interleaved; the median is reported).
    #[arg(long, default_value_t = lensfit::trade::DEFAULT_RUNS)]
    runs: u32,
    /// Samples per pixel of the ray-traced reference.
    #[arg(long, default_value_t = lensfit::trade::DEFAULT_REFERENCE_SPP)]
    reference_spp: u32,
    /// Image size, `WIDTHxHEIGHT`, overriding the scene's [demo scene: 320x200].
    #[arg(long, value_parser = parse_size)]
    size: Option<(u32, u32)>,
    #[command(flatten)]
    limits: RenderLimits,
}

#[derive(Args)]
struct RenderArgs {
    /// The scene file; file paths in it are relative to it. Omit for the demo scene.
    scene: Option<PathBuf>,
    /// Output PNG.
    #[arg(short, long)]
    output: PathBuf,
    /// Refraction model, overriding the scene's: none, kay-greenberg, single-interface,
    /// paraxial-lens, exact-lens, ray-traced, auto.
    #[arg(long, value_parser = parse_model)]
    refraction: Option<lensfit::render::scene::RefractionModel>,
    /// Samples per pixel (stratified, deterministic), overriding the scene's.
    #[arg(long)]
    spp: Option<u32>,
    /// Also write the exit direction of every pixel-centre ray, as float32 H×W×3 .npy.
    #[arg(long)]
    directions: Option<PathBuf>,
    /// Refract through environment maps pre-inverted about each lens plane (Sec. 6 of
    /// the paper); paraxial-lens and exact-lens only.
    #[arg(long)]
    via_reflection: bool,
    /// Image size of the demo scene, `WIDTHxHEIGHT`.
    #[arg(long, default_value = "960x600", value_parser = parse_size)]
    demo_size: (u32, u32),
    /// Print what was rendered as JSON on stdout: the model, the stages' times and, under
    /// `auto`, what it chose per lens domain and the share of samples traced exactly.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    limits: RenderLimits,
}

/// The limits a scene is checked against before anything is built for it, each keeping
/// its stage within about a gigabyte by default (a server sets tighter ones).
#[derive(Args)]
struct RenderLimits {
    /// Most pixels (width × height) of the image.
    #[arg(long, default_value_t = lensfit::render::scene::SceneLimits::default().max_pixels)]
    max_pixels: u64,
    /// Most samples (width × height × spp).
    #[arg(long, default_value_t = lensfit::render::scene::SceneLimits::default().max_samples)]
    max_samples: u64,
    /// Most objects in the scene.
    #[arg(long, default_value_t = lensfit::render::scene::SceneLimits::default().max_objects)]
    max_objects: usize,
    /// Most triangles, over all the meshes and the tessellated spheres and lenses.
    #[arg(long, default_value_t = lensfit::render::scene::SceneLimits::default().max_triangles)]
    max_triangles: usize,
    /// Most texels of all the environment maps the render builds (the background, a
    /// `scene` map per glass object, the filtering cube of an equirectangular image),
    /// mip levels included.
    #[arg(long, default_value_t = lensfit::render::scene::SceneLimits::default().max_env_texels)]
    max_env_texels: u64,
}

impl RenderLimits {
    fn scene_limits(&self) -> lensfit::render::scene::SceneLimits {
        lensfit::render::scene::SceneLimits {
            max_pixels: self.max_pixels,
            max_samples: self.max_samples,
            max_objects: self.max_objects,
            max_triangles: self.max_triangles,
            max_env_texels: self.max_env_texels,
            ..lensfit::render::scene::SceneLimits::default()
        }
    }

    /// The flag that raises the limit a [`lensfit::Error::TooLarge`] names.
    fn flag(what: &str) -> Option<&'static str> {
        match what {
            "pixels" => Some("--max-pixels"),
            "samples (width × height × spp)" => Some("--max-samples"),
            "objects" => Some("--max-objects"),
            "triangles" | "triangles of the tessellated lens" => Some("--max-triangles"),
            w if w.starts_with("environment texels") => Some("--max-env-texels"),
            _ => None,
        }
    }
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
    /// Time budget of a whole request (queueing included), in milliseconds; the fit
    /// stops at it (503).
    #[arg(long, env = "LENSFIT_REQUEST_TIMEOUT_MS", default_value_t = 30_000)]
    request_timeout_ms: u64,
    /// Time a client has to send a request's headers, in milliseconds; the connection
    /// is closed after it.
    #[arg(long, env = "LENSFIT_HEADER_TIMEOUT_MS", default_value_t = 10_000)]
    header_timeout_ms: u64,
    /// Time a client has to send a request's body, in milliseconds (408 after it).
    #[arg(long, env = "LENSFIT_BODY_TIMEOUT_MS", default_value_t = 20_000)]
    body_timeout_ms: u64,
    /// Connections served at once (more wait in the listen backlog); keep it below the
    /// file-descriptor limit (`ulimit -n`).
    #[arg(long, env = "LENSFIT_MAX_CONNECTIONS", default_value_t = lensfit::server::Limits::default().max_connections)]
    max_connections: usize,
    /// Bytes of request bodies held at once, queued or at work (503 above).
    #[arg(long, env = "LENSFIT_MAX_HELD_BYTES", default_value_t = lensfit::server::Limits::default().max_held_bytes)]
    max_held_bytes: usize,
    /// Renders running at once [default: half the cores, at least 1].
    #[arg(long, env = "LENSFIT_MAX_RENDERS")]
    max_renders: Option<usize>,
    /// Threads the renders share [default: half the cores, at least 1].
    #[arg(long, env = "LENSFIT_RENDER_THREADS")]
    render_threads: Option<usize>,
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
                max_held_bytes: self.max_held_bytes,
                header_timeout: Duration::from_millis(self.header_timeout_ms),
                body_timeout: Duration::from_millis(self.body_timeout_ms),
                max_connections: self.max_connections,
                max_triangles: self.max_triangles,
                max_vertices: self.max_vertices,
                max_pixels: self.max_pixels,
                render_timeout: Duration::from_millis(self.render_timeout_ms),
                request_timeout: Duration::from_millis(self.request_timeout_ms),
                max_renders: self.max_renders.unwrap_or(defaults.max_renders),
                render_queue: self.render_queue,
                render_threads: self.render_threads.unwrap_or(defaults.render_threads),
                max_fits: self.max_fits.unwrap_or(defaults.max_fits),
                fit_queue: self.fit_queue,
            },
            cache_bytes: self.cache_bytes,
            threads: self.threads,
            ..ServerConfig::default()
        }
    }
}

#[derive(Args)]
struct FitArgs {
    /// The mesh file (.obj; other formats as the loaders allow).
    mesh: PathBuf,
    /// Index of refraction of the glass. Default: the mesh's own (glTF
    /// KHR_materials_ior) when it has one, else 1.5.
    #[arg(long, allow_negative_numbers = true)]
    ior: Option<f64>,
    /// Direction the light travels, `x,y,z`: the axis is oriented along it and, for
    /// round objects whose axis is not unique, chosen by it.
    #[arg(long, value_parser = lensfit::api::request::parse_vec3, allow_hyphen_values = true)]
    incident: Option<lensfit::math::Vec3>,
    /// Split the mesh into lens domains, as few as this allows: the largest optical
    /// error of a domain, radians (how differently, for 95% of the light through it,
    /// the domain's lens bends the rays along its axis from the surfaces it stands
    /// for). Default 0.01 rad (0.57°, about a texel of a 160-pixel cube-map face).
    /// Without any of --tolerance, --geometric-tolerance, --max-domains, --assignments
    /// and --preview the whole mesh is fitted as one lens.
    #[arg(long, allow_negative_numbers = true)]
    tolerance: Option<f64>,
    /// Split into lens domains (see --tolerance) with a geometric limit as well: a
    /// fraction of the object's size (distance to the lens over the bounding-box
    /// diagonal). Default: none.
    #[arg(long, allow_negative_numbers = true)]
    geometric_tolerance: Option<f64>,
    /// Split into lens domains (see --tolerance), at most this many (at least the
    /// number of separate parts of the mesh; default 256); domains still outside the
    /// tolerance are flagged `"meets_budget": false`.
    #[arg(long)]
    max_domains: Option<usize>,
    /// Split into lens domains (see --tolerance) and also print, as `"assignments"`,
    /// the domain id of every triangle.
    #[arg(long)]
    assignments: bool,
    /// Split into lens domains (see --tolerance) and draw them, each in its own colour
    /// with its axis, to this PNG.
    #[arg(long)]
    preview: Option<PathBuf>,
    /// Also write the mesh with its lenses to this glTF file (`.glb`, or `.gltf` with
    /// its buffers embedded), and print what was written instead of the whole mesh's
    /// fit: every transmissive primitive of a glTF input gets
    /// KHR_materials_volume.thicknessFactor (the fitted thickness, in the mesh's own
    /// coordinates), its lenses under extras.lensfit, and KHR_materials_ior when the
    /// file had none and --ior is given; the rest of the file is kept. An OBJ or PLY
    /// mesh is written as clear glass with those fields.
    #[arg(long, value_name = "OUT")]
    write_gltf: Option<PathBuf>,
    /// Largest mesh file read, in bytes.
    #[arg(long, default_value_t = lensfit::files::DEFAULT_MAX_BYTES)]
    max_file_bytes: u64,
}

#[derive(Subcommand)]
enum GenCommand {
    /// A lens: two spherical caps and a rim cylinder of radius `aperture`, axis +z,
    /// centred midway between the vertices.
    Lens {
        /// Curvature of surface 1 (the cap at −z, met first), 1/R1.
        #[arg(long, allow_negative_numbers = true)]
        rho1: f64,
        /// Curvature of surface 2 (the cap at +z), 1/R2.
        #[arg(long, allow_negative_numbers = true)]
        rho2: f64,
        /// Distance between the vertices.
        #[arg(long)]
        thickness: f64,
        /// Radius of the rim cylinder.
        #[arg(long)]
        aperture: f64,
        #[command(flatten)]
        out: GenOut,
    },
    /// A sphere about the origin (the ball lens of that radius).
    Sphere {
        /// Radius.
        #[arg(long)]
        radius: f64,
        #[command(flatten)]
        out: GenOut,
    },
}

#[derive(Args)]
struct GenOut {
    /// Rings per cap, from the vertex to the rim (per hemisphere for a sphere).
    #[arg(long, default_value_t = 32)]
    rings: u32,
    /// Vertices per ring.
    #[arg(long, default_value_t = 64)]
    segments: u32,
    /// Index of refraction recorded in a GLB file (KHR_materials_ior).
    #[arg(long)]
    ior: Option<f64>,
    /// Most triangles of the mesh (a thick, narrow lens takes many rim bands).
    #[arg(long, default_value_t = lensfit::mesh::r#gen::MAX_TRIANGLES)]
    max_triangles: u64,
    /// Output file: `.obj` or `.glb`.
    #[arg(short, long)]
    output: PathBuf,
}

fn main() -> ExitCode {
    init_tracing();
    let cli = Cli::parse();
    let command = cli.command.unwrap_or(Command::Serve(cli.serve));
    let flag = command.limit_flag();
    match run(command) {
        Ok(code) => code,
        // The reader of our output went away (`| head`): not an error of ours.
        Err(err) if is_broken_pipe(&err) => ExitCode::SUCCESS,
        Err(err) => {
            let mut line = one_line(&err);
            if let Some(flag) = limit_exceeded(&err).and_then(flag) {
                line += &format!(" (raise it with {flag})");
            }
            // Not `eprintln!`, which panics when stderr itself cannot be written.
            let _ = writeln!(std::io::stderr(), "lensfit: {line}");
            ExitCode::from(exit_code(&err))
        }
    }
}

impl Command {
    /// The command's flag that raises the limit a [`lensfit::Error::TooLarge`] names, if
    /// it has one (the server's are named in its answers).
    fn limit_flag(&self) -> fn(&str) -> Option<&'static str> {
        match self {
            Command::Render(_) | Command::Trade(_) => RenderLimits::flag,
            Command::Fit(_) => |what| (what == "file bytes").then_some("--max-file-bytes"),
            Command::Gen(_) => {
                |what| (what == "triangles of the tessellated lens").then_some("--max-triangles")
            }
            Command::Serve(_) | Command::Trace => |_| None,
        }
    }
}

/// What the limit a failed command ran into counted, if it ran into one.
fn limit_exceeded(err: &anyhow::Error) -> Option<&'static str> {
    err.chain()
        .filter_map(|e| e.downcast_ref::<lensfit::Error>())
        .find_map(lensfit::Error::limit_exceeded)
}

/// The error and its causes on one line, each said once: lensfit's errors already end
/// with their cause's message, which `{:#}` would repeat.
fn one_line(err: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in err.chain() {
        let text = cause.to_string();
        if line.is_empty() {
            line = text;
        } else if !line.ends_with(&text) {
            line.push_str(": ");
            line.push_str(&text);
        }
    }
    line
}

/// The exit status of a failed command: the library error's ([`lensfit::Error::exit_code`]),
/// 74 (`EX_IOERR`) when writing the output failed, 1 otherwise.
fn exit_code(err: &anyhow::Error) -> u8 {
    if let Some(e) = err.downcast_ref::<lensfit::Error>() {
        return e.exit_code();
    }
    if err.chain().any(|e| e.is::<std::io::Error>()) {
        return 74;
    }
    1
}

fn is_broken_pipe(err: &anyhow::Error) -> bool {
    err.chain().any(|e| {
        e.downcast_ref::<std::io::Error>()
            .is_some_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

/// Writes `bytes` to stdout and flushes it; a failure (a full disk, a closed pipe) is
/// an error to report, never a panic as `println!` would make it.
fn write_stdout(bytes: &[u8]) -> Result<()> {
    let mut out = std::io::stdout().lock();
    out.write_all(bytes)
        .and_then(|()| out.flush())
        .context("cannot write to stdout")
}

fn run(command: Command) -> Result<ExitCode> {
    match command {
        Command::Serve(args) => {
            lensfit::server::run(&args.config())?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Fit(args) => fit(&args),
        Command::Gen(cmd) => generate(cmd),
        Command::Trace => trace(),
        Command::Render(args) => render(&args),
        Command::Trade(args) => trade(&args),
    }
}

/// Peak memory from `/proc` (Linux): writing `5` to `/proc/self/clear_refs` resets the
/// peak resident set to the present one, `VmHWM` in `/proc/self/status` reads it.
struct ProcMemory;

impl lensfit::trade::MemoryProbe for ProcMemory {
    fn reset_peak(&self) -> bool {
        std::fs::write("/proc/self/clear_refs", "5").is_ok()
    }

    fn peak_bytes(&self) -> Option<u64> {
        let status = std::fs::read_to_string("/proc/self/status").ok()?;
        let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
        let kb: u64 = line
            .trim_start_matches("VmHWM:")
            .trim()
            .trim_end_matches("kB")
            .trim()
            .parse()
            .ok()?;
        kb.checked_mul(1024)
    }
}

fn trade(args: &TradeArgs) -> Result<ExitCode> {
    use lensfit::render::{self, scene};
    use lensfit::trade::{self, MemoryProbe};
    use std::io::IsTerminal;
    let limits = args.limits.scene_limits();
    let mut scene = match &args.scene {
        Some(path) => scene::Scene::load_path_with(path, &limits, &DirResolver::for_scene(path))?,
        None => {
            let (w, h) = args.size.unwrap_or((320, 200));
            render::demo::scene(w, h, &limits)?
        }
    };
    if let Some((w, h)) = args.size {
        scene = scene.with_size(w, h, &limits)?;
    }
    let bar = if std::io::stderr().is_terminal() {
        indicatif::ProgressBar::new(1)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} renders {elapsed}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_message("trade");
    let progress_bar = bar.clone();
    let probe = ProcMemory;
    let memory: Option<std::sync::Arc<dyn MemoryProbe>> =
        (probe.reset_peak() && probe.peak_bytes().is_some()).then(|| {
            let m: std::sync::Arc<dyn MemoryProbe> = std::sync::Arc::new(ProcMemory);
            m
        });
    let options = trade::TradeOptions {
        runs: args.runs,
        reference_spp: args.reference_spp,
        memory,
        progress: Some(std::sync::Arc::new(move |done, total| {
            progress_bar.set_length(total);
            progress_bar.set_position(done);
        })),
        ..trade::TradeOptions::default()
    };
    let result = trade::run(&scene, &limits, &options)?;
    bar.finish_and_clear();
    let tradeoff = trade::plot::tradeoff_png(&result.report)?;
    let sheet = trade::plot::sheet_png(&result.report, &result.images)?;
    let dto = lensfit::api::trade::TradeReport::from(&result.report);
    let mut json = serde_json::to_vec_pretty(&dto)?;
    json.push(b'\n');
    let dir = &args.output;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let md = lensfit::api::trade::markdown(&dto);
    let files: [(&str, &[u8]); 4] = [
        ("report.json", &json),
        ("report.md", md.as_bytes()),
        ("tradeoff.png", &tradeoff),
        ("sheet.png", &sheet),
    ];
    for (name, bytes) in files {
        let path = dir.join(name);
        std::fs::write(&path, bytes).with_context(|| format!("cannot write {}", path.display()))?;
    }
    let _ = writeln!(
        std::io::stderr(),
        "lensfit: {} configurations, {} on the Pareto front; wrote {}",
        dto.configurations.len(),
        dto.pareto_front.len(),
        dir.display()
    );
    write_stdout(&json)?;
    Ok(ExitCode::SUCCESS)
}

fn render(args: &RenderArgs) -> Result<ExitCode> {
    use lensfit::render::{self, scene};
    use std::io::IsTerminal;
    let start = std::time::Instant::now();
    let limits = args.limits.scene_limits();
    let (scene, load_ms) = timed(|| match &args.scene {
        Some(path) => scene::Scene::load_path_with(path, &limits, &DirResolver::for_scene(path)),
        None => render::demo::scene(args.demo_size.0, args.demo_size.1, &limits),
    });
    let mut scene = scene?;
    if let Some(model) = args.refraction {
        scene = scene.with_refraction(model);
    }
    if let Some(spp) = args.spp {
        scene = scene.with_spp(spp, &limits)?;
    }
    let bar = if std::io::stderr().is_terminal() {
        indicatif::ProgressBar::new(u64::from(scene.camera().height))
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg} [{bar:40}] {percent}% {elapsed}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_message(format!("rendering ({})", scene.settings().refraction));
    let progress_bar = bar.clone();
    let options = render::RenderOptions {
        directions: args.directions.is_some(),
        via_reflection: args.via_reflection,
        progress: Some(std::sync::Arc::new(move |done, total| {
            progress_bar.set_length(total);
            progress_bar.set_position(done);
        })),
        ..render::RenderOptions::default()
    };
    let (prepared, prepare_ms) = timed(|| render::Prepared::new(&scene, &options));
    let prepared = prepared?;
    let (frame, frame_ms) = timed(|| prepared.render(&options));
    let frame = frame?;
    bar.finish_and_clear();
    let auto = prepared
        .auto_plan()
        .map(|plan| lensfit::api::auto::AutoReport::new(plan, frame.samples));
    for line in auto.iter().flat_map(|a| a.lines()) {
        eprintln!("{line}");
    }
    let (png, png_ms) = timed(|| frame.png());
    std::fs::write(&args.output, png?)
        .with_context(|| format!("cannot write {}", args.output.display()))?;
    if let (Some(path), Some(npy)) = (&args.directions, frame.directions_npy()) {
        std::fs::write(path, npy?).with_context(|| format!("cannot write {}", path.display()))?;
    }
    let total_ms = start.elapsed().as_secs_f64() * 1e3;
    tracing::debug!(
        load_ms,
        prepare_ms,
        frame_ms,
        png_ms,
        total_ms,
        "render timings"
    );
    if args.json {
        let report = serde_json::json!({
            "refraction": scene.settings().refraction.name(),
            "width": frame.width,
            "height": frame.height,
            "spp": scene.settings().spp,
            "times_ms": {
                "load": load_ms, "prepare": prepare_ms, "frame": frame_ms, "png": png_ms,
                "total": total_ms,
            },
            "auto": auto,
        });
        let mut json = serde_json::to_vec_pretty(&report)?;
        json.push(b'\n');
        write_stdout(&json)?;
    }
    // The process ends here: its memory goes back to the system at exit, so the tens of
    // megabytes of geometry, maps and pixels are not freed piece by piece first.
    std::mem::forget(prepared);
    std::mem::forget(scene);
    std::mem::forget(frame);
    Ok(ExitCode::SUCCESS)
}

fn parse_model(s: &str) -> Result<lensfit::render::scene::RefractionModel, String> {
    lensfit::render::scene::RefractionModel::from_name(s).map_err(|e| e.to_string())
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("expected WIDTHxHEIGHT, got {s:?}"))?;
    let num = |t: &str| {
        t.trim()
            .parse::<u32>()
            .ok()
            .filter(|v| *v > 0)
            .ok_or_else(|| format!("{t:?} is not a positive integer"))
    };
    Ok((num(w)?, num(h)?))
}

fn trace() -> Result<ExitCode> {
    use std::io::{BufReader, BufWriter};
    let input = BufReader::with_capacity(1 << 20, std::io::stdin().lock());
    let output = BufWriter::with_capacity(1 << 20, std::io::stdout().lock());
    match lensfit::api::trace::stream(input, output) {
        Ok(summary) => {
            tracing::info!(lines = summary.lines, errors = summary.errors, "trace done");
            Ok(ExitCode::SUCCESS)
        }
        Err(e) => Err(anyhow::Error::new(e).context("trace: reading stdin or writing stdout")),
    }
}

fn fit(args: &FitArgs) -> Result<ExitCode> {
    let start = std::time::Instant::now();
    let mut request = lensfit::api::request::FitRequest {
        ior: args.ior,
        incident: args.incident,
        tolerance: args.tolerance,
        geometric_tolerance: args.geometric_tolerance,
        max_domains: args.max_domains,
        assignments: args.assignments,
    };
    if args.preview.is_some() {
        request = request.with_domains();
    }
    request.validate()?;
    let container = args
        .write_gltf
        .as_deref()
        .map(lensfit::api::gltf::Container::for_path)
        .transpose()?;
    let (loaded, load_ms) = timed(|| {
        let limits = lensfit::mesh::LoadLimits::UNLIMITED;
        let file = lensfit::mesh::MeshFile::read(&args.mesh, args.max_file_bytes)?;
        file.load(&limits).map(|mesh| (file, mesh))
    });
    let (file, mesh) = loaded?;
    if let (Some(path), Some(container)) = (&args.write_gltf, container) {
        let (written, write_ms) = timed(|| {
            lensfit::api::gltf::write_file_lenses(
                &file,
                &mesh,
                &request,
                container,
                args.max_file_bytes,
                &lensfit::interrupt::Interrupt::default(),
            )
        });
        let written = written?;
        std::fs::write(path, &written.bytes)
            .with_context(|| format!("cannot write {}", path.display()))?;
        let report = &written.report;
        tracing::info!(
            path = %path.display(),
            fitted = report.primitives.len(),
            skipped = report.skipped.len(),
            added_materials = report.added_materials,
            write_ms,
            "wrote the glTF file"
        );
        for s in &report.skipped {
            tracing::warn!(
                mesh = s.mesh,
                primitive = s.primitive,
                "a transmissive primitive is no lens, left as it was: {}",
                s.reason
            );
        }
        let mut json = serde_json::to_vec_pretty(report)?;
        json.push(b'\n');
        write_stdout(&json)?;
    }
    // The fit of the whole mesh: printed, unless the report of a written file takes
    // its place, and drawn by --preview.
    if args.write_gltf.is_none() || args.preview.is_some() {
        let (fitted, fit_ms) = timed(|| request.fit_domains(&mesh));
        let (response, domains) = fitted?;
        if let (Some(path), Some(domains)) = (&args.preview, &domains) {
            let (width, height) = lensfit::render::preview::DEFAULT_PREVIEW_SIZE;
            let frame = lensfit::render::preview::domain_preview(&mesh, domains, width, height)?;
            std::fs::write(path, frame.png()?)
                .with_context(|| format!("cannot write {}", path.display()))?;
        }
        if args.write_gltf.is_none() {
            let mut json = serde_json::to_vec_pretty(&response)?;
            json.push(b'\n');
            write_stdout(&json)?;
        }
        tracing::debug!(load_ms, fit_ms, "fit timings");
    }
    let total_ms = start.elapsed().as_secs_f64() * 1e3;
    tracing::debug!(load_ms, total_ms, "fit done");
    Ok(ExitCode::SUCCESS)
}

/// `f()` and the wall time it took, in milliseconds.
fn timed<T>(f: impl FnOnce() -> T) -> (T, f64) {
    let t = std::time::Instant::now();
    let out = f();
    (out, t.elapsed().as_secs_f64() * 1e3)
}

fn generate(cmd: GenCommand) -> Result<ExitCode> {
    use lensfit::mesh::{r#gen, write};
    let (mesh, out) = match cmd {
        GenCommand::Lens {
            rho1,
            rho2,
            thickness,
            aperture,
            out,
        } => {
            let spec = r#gen::LensSpec {
                rho1,
                rho2,
                thickness,
                aperture,
            };
            let mesh = r#gen::lens_within(&spec, out.rings, out.segments, out.max_triangles)?;
            (mesh, out)
        }
        GenCommand::Sphere { radius, out } => {
            let mesh = r#gen::sphere_within(radius, out.rings, out.segments, out.max_triangles)?;
            (mesh, out)
        }
    };
    if let Some(ior) = out.ior {
        if !(ior.is_finite() && ior > 0.0) {
            anyhow::bail!("invalid ior: must be finite and positive, got {ior}");
        }
    }
    let mesh = mesh.with_ior(out.ior);
    let ext = out
        .output
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let bytes = match ext.as_deref() {
        Some("obj") => write::write_obj(&mesh).into_bytes(),
        Some("glb") => write::write_glb(&mesh),
        _ => anyhow::bail!(
            "cannot write {}: the output must end in .obj or .glb",
            out.output.display()
        ),
    };
    std::fs::write(&out.output, bytes)
        .with_context(|| format!("cannot write {}", out.output.display()))?;
    Ok(ExitCode::SUCCESS)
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
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    tracing_subscriber::registry()
        .with(
            tracing_subscriber::fmt::layer()
                .with_writer(std::io::stderr)
                .with_ansi(ansi),
        )
        .with(filter)
        .init();
}
