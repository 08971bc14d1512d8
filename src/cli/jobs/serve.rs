//! `spaghetti serve`: the daemon (job runner and HTTP API) until SIGTERM or SIGINT.

use super::{RunArgs, StoreArgs, runner, with_store};
use anyhow::{Context, Result, bail};
use clap::Args;
use spaghetti::jobs::{Runner, Store};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::watch;

/// `spaghetti serve`.
#[derive(Args)]
pub struct ServeCommand {
    #[command(flatten)]
    store: StoreArgs,
    #[command(flatten)]
    run: RunArgs,
    /// Address of the HTTP API (port 0 picks a free one; the address is printed).
    #[arg(long, default_value = "127.0.0.1:7878")]
    listen: SocketAddr,
    #[command(flatten)]
    runner: RunnerArgs,
    /// Bearer token (required when listening on a non-loopback address).
    #[arg(long, env = "SPAGHETTI_TOKEN")]
    token: Option<String>,
    /// Folder of recipes that `{"recipe": NAME}` submissions name (default: the example
    /// recipes the binary carries).
    #[arg(long)]
    recipes: Option<PathBuf>,
    /// Folder jobs may read (repeatable; default: the current folder).
    #[arg(long = "input-root", value_name = "DIR")]
    input_roots: Vec<PathBuf>,
}

/// How a daemon or worker runs jobs.
#[derive(Args)]
pub(super) struct RunnerArgs {
    /// Jobs run at once (1 to 64).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..=64))]
    jobs: u64,
    /// Seconds running jobs get to finish after SIGTERM/SIGINT before they are handed back.
    #[arg(long, default_value_t = 30)]
    grace: u64,
}

async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .expect("installing the SIGTERM handler");
    tokio::select! {
        _ = ctrl_c => {}
        _ = term.recv() => {}
    }
}

/// Runs jobs until SIGTERM or SIGINT; then tells `stop`'s receivers (and the runner) to stop,
/// and returns once running jobs have finished or, after the grace period, been handed back.
pub(super) async fn run_until_signal(
    runner: Arc<Runner<Store>>,
    args: &RunnerArgs,
    stop: watch::Sender<bool>,
) -> Result<()> {
    let jobs = tokio::spawn(runner.serve(
        args.jobs as usize,
        stop.subscribe(),
        Duration::from_secs(args.grace),
    ));
    shutdown_signal().await;
    tracing::info!("signal received: stopping");
    let _ = stop.send(true);
    Ok(jobs.await?)
}

/// Runs the daemon: the job runner and the HTTP API.
pub fn serve(a: ServeCommand) -> Result<()> {
    if a.token.as_deref().is_some_and(|t| t.trim().is_empty()) {
        bail!("--token: an empty token would lock every client out; give a secret or no --token");
    }
    if !a.listen.ip().is_loopback() && a.token.is_none() {
        bail!(
            "--listen {}: a bearer token (--token or SPAGHETTI_TOKEN) is required off loopback",
            a.listen
        );
    }
    with_store(&a.store, async |store| {
        let runner = runner(store, &a.run)?;
        let listener = tokio::net::TcpListener::bind(a.listen)
            .await
            .with_context(|| format!("binding {}", a.listen))?;
        let roots = if a.input_roots.is_empty() {
            vec![std::env::current_dir()?]
        } else {
            a.input_roots.clone()
        };
        let state = Arc::new(spaghetti::server::ApiState {
            runner: runner.clone(),
            recipes: a.recipes.clone(),
            input_roots: roots,
            token: a.token.clone(),
            thumbnails: Default::default(),
        });
        println!("listening on http://{}", listener.local_addr()?);
        let (stop, mut stopped) = watch::channel(false);
        let http = tokio::spawn(spaghetti::server::serve(state, listener, async move {
            let _ = stopped.wait_for(|s| *s).await;
        }));
        run_until_signal(runner, &a.runner, stop).await?;
        // Open event streams of jobs that were handed back never end by themselves.
        match tokio::time::timeout(Duration::from_secs(5), http).await {
            Ok(served) => served??,
            Err(_) => tracing::info!("closing the remaining HTTP connections"),
        }
        Ok(())
    })
}
