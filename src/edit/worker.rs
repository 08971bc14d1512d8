//! [`ModelWorker`]: the one owner of a loaded model in a process, serving every running job.
//!
//! Decoder queries (occupancy logits and part labels, the bulk of mesh extraction) from all
//! callers go through one queue; the worker thread takes everything waiting and evaluates it as
//! one parallel batch, so many small requests from concurrent jobs keep all cores busy. Results
//! are the same bits as [`ShapeModel::occupancy`] and [`ShapeModel::occupancy_and_parts`]: each
//! chunk of points is decoded on its own, whatever else is in the batch. Inversions need no
//! queue here: [`ShapeModel::invert`] shares the model's inversion lanes between callers.

use super::decode::{CHUNK, Coloring, PreparedShape};
use super::error::{EditError, WorkerError};
use super::part_set::PartSet;
use super::shape_model::ShapeModel;
use crate::geometry::{ExtractionStats, RefineOptions, TriMesh, extract_labelled_coarse_to_fine};
use crate::histogram::Histogram;
use crate::limits::CancelToken;
use rayon::prelude::*;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, mpsc};
use std::time::Instant;

/// Counters of the decoder queue.
#[derive(Debug)]
pub struct WorkerStats {
    requests: AtomicU64,
    batches: AtomicU64,
    points: AtomicU64,
    /// Requests per evaluated batch.
    pub batch_requests: Histogram,
    /// Seconds a request waited in the queue before its batch started.
    pub queue_wait: Histogram,
}

impl Default for WorkerStats {
    fn default() -> Self {
        Self {
            requests: AtomicU64::new(0),
            batches: AtomicU64::new(0),
            points: AtomicU64::new(0),
            batch_requests: Histogram::new(&[1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0]),
            queue_wait: Histogram::new(&[0.001, 0.01, 0.1, 1.0, 10.0]),
        }
    }
}

impl WorkerStats {
    /// Requests answered, batches evaluated and points decoded so far.
    pub fn snapshot(&self) -> (u64, u64, u64) {
        (
            self.requests.load(Ordering::Relaxed),
            self.batches.load(Ordering::Relaxed),
            self.points.load(Ordering::Relaxed),
        )
    }
}

/// What a request asks for per point.
#[derive(Clone, Copy)]
enum Query {
    Logits,
    LogitsAndParts,
}

/// Per-point answers; `parts` is empty unless asked for.
#[derive(Default)]
struct Answer {
    logits: Vec<f32>,
    parts: Vec<u16>,
}

impl Answer {
    /// Concatenates the answers of one request's chunks.
    fn join(chunks: impl Iterator<Item = Answer>) -> Self {
        let mut all = Answer::default();
        for chunk in chunks {
            all.logits.extend(chunk.logits);
            all.parts.extend(chunk.parts);
        }
        all
    }
}

struct Request {
    shape: Arc<PreparedShape>,
    points: Vec<[f32; 3]>,
    query: Query,
    reply: mpsc::Sender<Answer>,
    queued: Instant,
}

/// Shared handle to the process's model: cheap to clone, safe to use from any thread.
#[derive(Clone)]
pub struct ModelWorker {
    model: Arc<ShapeModel>,
    queue: mpsc::Sender<Request>,
    stats: Arc<WorkerStats>,
}

impl ModelWorker {
    /// Starts the worker thread for `model`; it ends when the last handle is dropped.
    pub fn start(model: ShapeModel) -> Self {
        let model = Arc::new(model);
        let stats = Arc::new(WorkerStats::default());
        let (queue, requests) = mpsc::channel::<Request>();
        let (m, st) = (model.clone(), stats.clone());
        std::thread::Builder::new()
            .name("model-worker".into())
            .spawn(move || serve(&m, &st, &requests))
            .expect("spawning the model worker thread");
        Self {
            model,
            queue,
            stats,
        }
    }

    /// The model (for cheap calls: training shapes, generation, preparing part sets).
    pub fn model(&self) -> &ShapeModel {
        &self.model
    }

    /// Queue counters.
    pub fn stats(&self) -> &WorkerStats {
        &self.stats
    }

    /// Prepares a part set (mixing network, keys and values) for decoding.
    pub fn prepare(&self, set: &PartSet) -> Result<Arc<PreparedShape>, EditError> {
        self.model.prepare(set).map(Arc::new)
    }

    /// Prepares an attention blend of part sets (see [`ShapeModel::prepare_blend`]).
    pub fn prepare_blend(&self, sets: &[(&PartSet, f64)]) -> Result<Arc<PreparedShape>, EditError> {
        self.model.prepare_blend(sets).map(Arc::new)
    }

    fn ask(&self, shape: &Arc<PreparedShape>, points: &[[f32; 3]], query: Query) -> Answer {
        let (reply, answer) = mpsc::channel();
        self.queue
            .send(Request {
                shape: shape.clone(),
                points: points.to_vec(),
                query,
                reply,
                queued: Instant::now(),
            })
            .expect("the model worker outlives its handles");
        answer
            .recv()
            .expect("the model worker answers every request")
    }

    /// Occupancy logits at `points`, through the shared queue.
    pub fn occupancy(&self, shape: &Arc<PreparedShape>, points: &[[f32; 3]]) -> Vec<f32> {
        self.ask(shape, points, Query::Logits).logits
    }

    /// Occupancy logits and dominant parts at `points`, through the shared queue.
    pub fn occupancy_and_parts(
        &self,
        shape: &Arc<PreparedShape>,
        points: &[[f32; 3]],
    ) -> (Vec<f32>, Vec<u16>) {
        let answer = self.ask(shape, points, Query::LogitsAndParts);
        (answer.logits, answer.parts)
    }

    /// [`ShapeModel::mesh`] through the shared queue; stops early when `cancel` is set.
    pub fn mesh(
        &self,
        shape: &Arc<PreparedShape>,
        options: &RefineOptions,
        coloring: Coloring,
        cancel: &CancelToken,
    ) -> Result<(TriMesh, ExtractionStats), WorkerError> {
        // Once cancelled, every query reads "outside": no cell crosses the surface, so the
        // refinement ends at once and the result is discarded below.
        let (mesh, labels, stats) =
            extract_labelled_coarse_to_fine(options, shape.mirror_twins(), |p| {
                if cancel.is_cancelled() {
                    (vec![-1.0; p.len()], vec![0; p.len()])
                } else {
                    self.occupancy_and_parts(shape, p)
                }
            })
            .map_err(EditError::from)?;
        if cancel.is_cancelled() {
            return Err(WorkerError::Cancelled);
        }
        Ok((shape.label_mesh(mesh, &labels, coloring), stats))
    }
}

/// The worker loop: wait for one request, take every other waiting one, decode all their
/// chunks in one parallel pass, answer each. A batch that panics is decoded again request by
/// request; a request that panics alone gets no answer (its caller's job fails, with the
/// panic in the log) and the worker goes on serving the others.
fn serve(model: &ShapeModel, stats: &WorkerStats, requests: &mpsc::Receiver<Request>) {
    while let Ok(first) = requests.recv() {
        let mut batch = vec![first];
        batch.extend(requests.try_iter());
        stats.batch_requests.observe(batch.len() as f64);
        for r in &batch {
            stats.queue_wait.observe(r.queued.elapsed().as_secs_f64());
        }
        let decode = |batch: &[Request]| {
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                answer_batch(model, stats, batch);
            }))
        };
        if decode(&batch).is_err() {
            for request in batch {
                if decode(std::slice::from_ref(&request)).is_err() {
                    tracing::error!("a decode panicked; its caller gets no answer");
                }
            }
        }
    }
}

/// Decodes every chunk of `batch` in one parallel pass and answers each request.
fn answer_batch(model: &ShapeModel, stats: &WorkerStats, batch: &[Request]) {
    let chunks: Vec<(usize, usize)> = batch
        .iter()
        .enumerate()
        .flat_map(|(r, req)| (0..req.points.len().div_ceil(CHUNK)).map(move |c| (r, c)))
        .collect();
    let mut results = chunks
        .par_iter()
        .map(|&(r, c)| {
            let req = &batch[r];
            let end = ((c + 1) * CHUNK).min(req.points.len());
            let points = &req.points[c * CHUNK..end];
            match req.query {
                Query::Logits => Answer {
                    logits: model.occupancy(&req.shape, points),
                    parts: Vec::new(),
                },
                Query::LogitsAndParts => {
                    let (logits, parts) = model.occupancy_and_parts(&req.shape, points);
                    Answer { logits, parts }
                }
            }
        })
        .collect::<Vec<_>>()
        .into_iter();
    stats.batches.fetch_add(1, Ordering::Relaxed);
    for req in batch {
        let chunks = req.points.len().div_ceil(CHUNK);
        let answer = Answer::join(results.by_ref().take(chunks));
        stats.requests.fetch_add(1, Ordering::Relaxed);
        stats
            .points
            .fetch_add(req.points.len() as u64, Ordering::Relaxed);
        // A caller that gave up (its thread ended) no longer listens; nothing to do.
        let _ = req.reply.send(answer);
    }
}
