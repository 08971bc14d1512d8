//! `spaghetti bench studio`: the editor's round trip as the page makes it, an edit list
//! posted to `/studio/preview` on a daemon on loopback until the mesh's last byte is read,
//! while dragging (coarse) and once the drag settles (256^3); against the same edits done
//! directly on the model in the same process (decode and GLB encoding only).

use anyhow::{Context, Result, bail};
use clap::Args;
use serde_json::{Value, json};
use spaghetti::bundled::DEFAULT_MODEL;
use spaghetti::checkpoint::ModelSource;
use spaghetti::edit::{self, Affine, Coloring, ModelWorker, ShapeModel};
use spaghetti::geometry::RefineOptions;
use spaghetti::jobs::{Runner, RunnerConfig, SqliteStore, Store};
use spaghetti::mesh_io::{MeshFormat, encode_mesh};
use spaghetti::recipe::edit_list::Export;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(Args)]
pub struct StudioArgs {
    /// Model: a checkpoint folder, or the name of a bundled model.
    #[arg(long, default_value = DEFAULT_MODEL)]
    model: ModelSource,
    /// Training shape edited.
    #[arg(long, default_value_t = 3)]
    shape: u32,
    /// Round trips at the coarse resolution (a drag's updates).
    #[arg(long, default_value_t = 40)]
    coarse_trips: usize,
    /// Round trips at the fine resolution (releases).
    #[arg(long, default_value_t = 12)]
    fine_trips: usize,
    /// The coarse resolution (the editor's while dragging).
    #[arg(long, default_value_t = 64)]
    coarse: u32,
    /// The fine resolution (the editor's once the drag settles).
    #[arg(long, default_value_t = 256)]
    fine: u32,
}

/// One `POST` with a JSON body on a fresh connection; returns the status and the body's size.
fn post(addr: &str, path: &str, body: &Value) -> Result<(u16, usize)> {
    let body = body.to_string();
    let mut s = TcpStream::connect(addr)?;
    write!(
        s,
        "POST {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\
         Content-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    )?;
    let mut raw = Vec::new();
    s.read_to_end(&mut raw)?;
    let head_end = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .context("a response without a head")?;
    let status = std::str::from_utf8(&raw[9..12])?.parse()?;
    Ok((status, raw.len() - head_end - 4))
}

/// The parts below the seat of a chair: what a drag of the legs moves.
fn legs(set: &edit::PartSet) -> Vec<usize> {
    edit::select_where(set, |g| g.mu[1] < -0.35)
}

/// The `i`-th offset of a drag: a little further each time, so no two decodes are the same.
fn offset(i: usize) -> [f32; 3] {
    [0.0, -0.002 * (i + 1) as f32, 0.0]
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn summary(mut millis: Vec<f64>) -> (f64, f64) {
    millis.sort_by(f64::total_cmp);
    (percentile(&millis, 0.5), percentile(&millis, 0.95))
}

/// Runs the benchmark and prints p50 / p95 per resolution and the ratio to the direct path.
/// Each trip times both paths back to back, in turns, so a busier moment of the machine
/// weighs on both alike.
pub fn run(a: StudioArgs) -> Result<()> {
    let model = ShapeModel::load(&a.model)?;
    let base = model.training_shape(a.shape as usize)?;
    let parts = legs(&base);
    if parts.is_empty() {
        bail!(
            "training shape {} has no parts below y = -0.35 to drag",
            a.shape
        );
    }

    let dir = std::env::temp_dir().join(format!("spaghetti-bench-studio-{}", std::process::id()));
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let worker = ModelWorker::start(model);
    let addr = rt.block_on(async {
        let store = Store::Sqlite(SqliteStore::open(&dir.join("data")).await?);
        let runner = Arc::new(Runner::new(store, worker.clone(), RunnerConfig::default()));
        let state = Arc::new(spaghetti::server::ApiState {
            runner,
            recipes: None,
            input_roots: vec![],
            token: None,
            thumbnails: Default::default(),
        });
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let addr = listener.local_addr()?.to_string();
        tokio::spawn(spaghetti::server::serve(
            state,
            listener,
            std::future::pending(),
        ));
        anyhow::Ok(addr)
    })?;

    // Direct: the same edits on the model, decoded as the preview decodes them (its first
    // grid too) and encoded, nothing else.
    let direct = |resolution: u32, i: usize| -> Result<f64> {
        let export = Export {
            name: "direct".into(),
            resolution,
            preview: false,
            save_as: None,
        };
        let options = RefineOptions {
            resolution,
            coarse: export.coarse(),
            ..RefineOptions::default()
        };
        let model = worker.model();
        let start = Instant::now();
        let mut set = base.clone();
        edit::transform(&mut set, &parts, &Affine::translate(offset(i).into()), true)?;
        let (mesh, _) = model.mesh(&model.prepare(&set)?, &options, Coloring::Parts)?;
        encode_mesh(MeshFormat::Glb, &mesh)?;
        Ok(start.elapsed().as_secs_f64() * 1e3)
    };
    let http = |resolution: u32, i: usize| -> Result<f64> {
        let body = json!({
            "base": { "training": a.shape },
            "edits": [{ "op": "translate", "parts": parts, "offset": offset(i), "mirror": true }],
            "resolution": resolution,
        });
        let start = Instant::now();
        let (status, bytes) = post(&addr, "/studio/preview", &body)?;
        if status != 200 || bytes < 1000 {
            bail!("preview answered {status} with {bytes} bytes");
        }
        Ok(start.elapsed().as_secs_f64() * 1e3)
    };
    // Trip 0 of each path is a warm-up.
    let both = |resolution: u32, trips: usize| -> Result<(Vec<f64>, Vec<f64>)> {
        let (mut over_http, mut on_model) = (Vec::new(), Vec::new());
        for i in 0..=trips {
            let (h, d) = if i % 2 == 0 {
                (http(resolution, i)?, direct(resolution, i)?)
            } else {
                let d = direct(resolution, i)?;
                (http(resolution, i)?, d)
            };
            if i > 0 {
                over_http.push(h);
                on_model.push(d);
            }
        }
        Ok((over_http, on_model))
    };
    let (coarse, direct_coarse) = both(a.coarse, a.coarse_trips)?;
    let (fine, direct_fine) = both(a.fine, a.fine_trips)?;
    let (coarse, direct_coarse) = (summary(coarse), summary(direct_coarse));
    let (fine, direct_fine) = (summary(fine), summary(direct_fine));
    rt.shutdown_timeout(Duration::from_secs(1));
    std::fs::remove_dir_all(&dir).ok();

    println!(
        "editor round trips on training shape {} ({} leg parts dragged, twins following), \
         bundled model unless --model:",
        a.shape,
        parts.len()
    );
    for (name, resolution, n, (p50, p95), (d50, d95)) in [
        ("coarse", a.coarse, a.coarse_trips, coarse, direct_coarse),
        ("fine", a.fine, a.fine_trips, fine, direct_fine),
    ] {
        println!(
            "  {name:<6} {resolution:>3}^3, {n:>3} trips: HTTP p50 {p50:>7.1} ms  p95 {p95:>7.1} ms | \
             direct p50 {d50:>7.1} ms  p95 {d95:>7.1} ms | direct/HTTP at p50 {:.2}x",
            d50 / p50
        );
    }
    Ok(())
}
