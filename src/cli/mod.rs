//! Command-line front end: parses arguments, sets up logging and maps errors to a one-line
//! message and a non-zero exit code. The only place that uses `anyhow`.

mod bench;
mod bench_chairs;
mod bench_extract;
mod bench_invert;
mod bench_jobs;
mod bench_network;
mod bench_soak;
mod bench_studio;
mod bench_workers;
mod data;
mod device;
mod eval;
mod eval_quality;
mod fit;
mod jobs;
mod limits;
mod mesh;
mod shape;
mod train;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Part-aware neural implicit shape editing (SPAGHETTI).
#[derive(Parser)]
#[command(name = "spaghetti", version, about, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// How log lines on stderr look: text for people, json (one object per line, with the
    /// job span's id and attempt) for log collectors.
    #[arg(long, global = true, value_enum, default_value_t = LogFormat::Text)]
    log_format: LogFormat,
    /// More log lines (debug); `RUST_LOG`, when set, decides instead.
    #[arg(short, long, global = true, conflicts_with = "quiet")]
    verbose: bool,
    /// Only warnings and errors; `RUST_LOG`, when set, decides instead.
    #[arg(short, long, global = true)]
    quiet: bool,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum LogFormat {
    Text,
    Json,
}

#[derive(Subcommand)]
enum Command {
    /// Synthesise and prepare training data.
    #[command(subcommand)]
    Data(data::DataCommand),
    /// Inspect, convert and preview mesh files.
    #[command(subcommand)]
    Mesh(mesh::MeshCommand),
    /// Benchmarks against peer implementations (libigl, scikit-image).
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// Evaluate trained models.
    #[command(subcommand)]
    Eval(eval::EvalCommand),
    /// Train the SPAGHETTI auto-decoder on prepared samples.
    Train(train::TrainArgs),
    /// Load a model for editing (the bundled one by default) and describe it.
    Model(shape::ModelArgs),
    /// Sample new shapes around the model's training codes.
    Generate(shape::GenerateArgs),
    /// Fit part sets to meshes the model has not seen.
    Invert(shape::InvertArgs),
    /// Mix parts of two shapes, stretch parts, interpolate attention.
    Edit(shape::EditArgs),
    /// The main job: run scripts/demo.rhai through the job system on the bundled model.
    Demo(jobs::DemoCommand),
    /// Write the example recipes and input meshes the binary carries to a folder.
    Examples(jobs::ExamplesCommand),
    /// Run a recipe as a job here, through the store (no daemon needed).
    Run(jobs::RunCommand),
    /// Queue a recipe for the daemon.
    Submit(jobs::SubmitCommand),
    /// List jobs.
    Jobs(jobs::JobsCommand),
    /// Show one job and its artifacts.
    Job(jobs::JobCommand),
    /// Cancel a queued or running job.
    Cancel(jobs::JobCommand),
    /// Queue a failed or cancelled job again.
    Retry(jobs::JobCommand),
    /// Print a job's event log.
    Events(jobs::EventsCommand),
    /// The lineage of an artifact, saved shape or job.
    History(jobs::HistoryCommand),
    /// Re-run a job and check its artifacts are byte-identical.
    Replay(jobs::ReplayCommand),
    /// Remove old finished jobs, their events, folders and saved shapes; reclaim space.
    Prune(jobs::PruneCommand),
    /// The daemon: run queued jobs on one shared model and serve the HTTP API.
    Serve(jobs::ServeCommand),
    /// A job runner without the HTTP API: more processes or hosts on one shared store.
    Worker(jobs::WorkerCommand),
    /// YAML pipelines: one job per input.
    #[command(subcommand)]
    Pipeline(jobs::PipelineCommand),
}

/// Lets a closed stdout end the process quietly, as it does every Unix filter
/// (`spaghetti job 3 | head -1`): Rust ignores SIGPIPE, so `println!` would panic instead. The
/// daemon keeps ignoring it (its sockets report a closed peer as an error).
fn restore_default_sigpipe() {
    // SAFETY: called once at start-up, before any thread is spawned; `signal` with `SIG_DFL`
    // only resets the disposition.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// Parses arguments, runs the command and reports any error on one line.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let level = match (cli.verbose, cli.quiet) {
        (true, _) => "debug",
        (_, true) => "warn",
        _ => "info",
    };
    let logs = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(level)),
        )
        .with_writer(std::io::stderr);
    match cli.log_format {
        LogFormat::Text => logs.init(),
        LogFormat::Json => logs.json().init(),
    }
    if !matches!(cli.command, Command::Serve(_) | Command::Worker(_)) {
        restore_default_sigpipe();
    }
    let result = match cli.command {
        Command::Data(c) => data::run(c),
        Command::Mesh(c) => mesh::run(c),
        Command::Bench(c) => bench::run(c),
        Command::Eval(c) => eval::run(c),
        Command::Train(a) => train::run(a),
        Command::Model(a) => shape::model_info(a),
        Command::Generate(a) => shape::generate(a),
        Command::Invert(a) => shape::invert(a),
        Command::Edit(a) => shape::edit(a),
        Command::Demo(a) => jobs::demo(a),
        Command::Examples(a) => jobs::examples(a),
        Command::Run(a) => jobs::run(a),
        Command::Submit(a) => jobs::submit(a),
        Command::Jobs(a) => jobs::jobs(a),
        Command::Job(a) => jobs::job(a, jobs::JobAction::Show),
        Command::Cancel(a) => jobs::job(a, jobs::JobAction::Cancel),
        Command::Retry(a) => jobs::job(a, jobs::JobAction::Retry),
        Command::Events(a) => jobs::events(a),
        Command::History(a) => jobs::history(a),
        Command::Replay(a) => jobs::replay(a),
        Command::Prune(a) => jobs::prune(a),
        Command::Serve(a) => jobs::serve(a),
        Command::Worker(a) => jobs::worker(a),
        Command::Pipeline(c) => jobs::pipeline(c),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", format!("{e:#}").replace('\n', " "));
            ExitCode::FAILURE
        }
    }
}
