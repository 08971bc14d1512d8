//! The daemon's HTTP API (axum) over a [`Runner`] and its [`Store`].
//!
//! | method | path | what |
//! |---|---|---|
//! | GET | `/health` | liveness, model id, running jobs |
//! | GET | `/metrics` | Prometheus text: jobs by state, queue depth, attempts, durations, model batches and waits, limit refusals |
//! | POST | `/jobs` | submit (`Idempotency-Key` header: one job per key) |
//! | GET | `/` , `/studio/{file}` | the studio, a browser front end ([`studio`]; no token needed: it holds no data) |
//! | GET | `/jobs?state=&pipeline=&recipe=&limit=&before=&since_ms=&until_ms=` | list, newest first (`before`: the page after the one ending at that id) |
//! | GET | `/jobs/{id}` | one job |
//! | POST | `/jobs/{id}/cancel`, `/jobs/{id}/retry` | state changes |
//! | GET | `/jobs/{id}/events?after=N&follow=false` | the event log as Server-Sent Events, until the job ends (or at once) |
//! | GET | `/jobs/{id}/artifacts`, `/jobs/{id}/artifacts/{name}` | list, download |
//! | GET | `/jobs/{id}/lineage` | what the job was made from, shapes it loaded followed to their jobs |
//! | GET | `/events?after=N` | every job's events as Server-Sent Events, kept open (no `after`: from now on) |
//! | POST | `/validate` | parse a recipe without running it |
//! | GET | `/recipes`, `/recipes/{name}` | the named recipes' names; one recipe's text |
//!
//! Errors are JSON `{"error": "..."}` with a 4xx status; recipe errors add `line` and
//! `column`. When a bearer token is configured, every request must carry it (compared in
//! constant time). Bodies are JSON (`Content-Type: application/json`, else 415) of at most
//! [`MAX_BODY_BYTES`] (else 413); a request is answered within [`REQUEST_TIMEOUT`] (else 503;
//! event streams only need to start within it), and at most [`MAX_CONCURRENT_REQUESTS`] are
//! handled at once (the rest wait their turn).

mod editor;
mod studio;

pub use editor::Thumbnails;

use crate::jobs::lineage::{LineageError, job_lineage};
use crate::jobs::submit::{JobRequest, prepare_job};
use crate::jobs::{JobFilter, JobId, JobState, JobStore, Runner, RunnerMetrics, Store, StoreError};
use crate::recipe::{Recipe, RecipeError};
use axum::body::{Body, Bytes};
use axum::extract::{Path as UrlPath, Query, Request, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::sse::{Event as SseEvent, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Deserialize;
use serde_json::{Value, json};
use sha2::{Digest, Sha256};
use std::convert::Infallible;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// Largest request body.
pub const MAX_BODY_BYTES: usize = 4 << 20;
/// Longest a request may take to be answered.
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(30);
/// Requests handled at once.
pub const MAX_CONCURRENT_REQUESTS: usize = 256;

/// What the API serves.
pub struct ApiState {
    /// The runner (and through it the store and the model).
    pub runner: Arc<Runner<Store>>,
    /// Folder of named recipes (`{"recipe": "demo.rhai"}`); `None`: the bundled ones.
    pub recipes: Option<PathBuf>,
    /// Input roots given to submitted jobs.
    pub input_roots: Vec<PathBuf>,
    /// Bearer token required on every request, if set.
    pub token: Option<String>,
    /// The studio's thumbnails drawn so far.
    pub thumbnails: Thumbnails,
}

/// An API error: a status and a JSON body.
struct ApiError(StatusCode, Value);

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.0, Json(self.1)).into_response()
    }
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        let status = match e {
            StoreError::NoSuchJob(_) => StatusCode::NOT_FOUND,
            StoreError::WrongState { .. } => StatusCode::CONFLICT,
            StoreError::KeyReused { .. } => StatusCode::UNPROCESSABLE_ENTITY,
            StoreError::Invalid(_) => StatusCode::BAD_REQUEST,
            _ => StatusCode::INTERNAL_SERVER_ERROR,
        };
        Self(status, json!({ "error": e.to_string() }))
    }
}

impl From<RecipeError> for ApiError {
    fn from(e: RecipeError) -> Self {
        Self(
            StatusCode::BAD_REQUEST,
            json!({ "error": e.to_string(), "recipe": e.recipe, "line": e.line, "column": e.column }),
        )
    }
}

fn bad_request(message: impl std::fmt::Display) -> ApiError {
    ApiError(
        StatusCode::BAD_REQUEST,
        json!({ "error": message.to_string() }),
    )
}

type ApiResult<T> = Result<T, ApiError>;
type Shared = Arc<ApiState>;

/// The router.
pub fn router(state: Shared) -> Router {
    let api = Router::new()
        .route("/health", get(health))
        .route("/metrics", get(metrics))
        .route("/jobs", post(submit).get(list))
        .route("/jobs/{id}", get(job))
        .route("/jobs/{id}/cancel", post(cancel))
        .route("/jobs/{id}/retry", post(retry))
        .route("/jobs/{id}/events", get(events))
        .route("/jobs/{id}/artifacts", get(artifacts))
        .route("/jobs/{id}/artifacts/{*name}", get(artifact))
        .route("/jobs/{id}/lineage", get(lineage))
        .route("/events", get(all_events))
        .route("/validate", post(validate))
        .route("/recipes", get(recipes))
        .route("/recipes/{name}", get(recipe))
        .merge(editor::routes())
        .layer(middleware::from_fn_with_state(state.clone(), auth));
    api.merge(studio::routes())
        .layer(middleware::from_fn(declared_length))
        .layer(axum::extract::DefaultBodyLimit::max(MAX_BODY_BYTES))
        .layer(tower_http::timeout::TimeoutLayer::with_status_code(
            StatusCode::SERVICE_UNAVAILABLE,
            REQUEST_TIMEOUT,
        ))
        .layer(tower::limit::ConcurrencyLimitLayer::new(
            MAX_CONCURRENT_REQUESTS,
        ))
        .with_state(state)
}

/// Whether `given` is `expected`, in time that depends on neither: both are hashed first, so
/// neither their contents nor their lengths show in how long the comparison takes.
fn same_token(given: &str, expected: &str) -> bool {
    let (a, b) = (Sha256::digest(given), Sha256::digest(expected));
    a.iter()
        .zip(b.iter())
        .fold(0u8, |acc, (x, y)| acc | (x ^ y))
        == 0
}

fn too_large() -> ApiError {
    ApiError(
        StatusCode::PAYLOAD_TOO_LARGE,
        json!({ "error": format!("request body: too large (at most {MAX_BODY_BYTES} bytes)") }),
    )
}

/// Refuses a body whose declared length is over the limit before reading any of it (a body
/// without a declared length is cut off at the limit as it is read).
async fn declared_length(request: Request, next: Next) -> Response {
    let declared = request
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    if declared.is_some_and(|n| n > MAX_BODY_BYTES as u64) {
        return too_large().into_response();
    }
    next.run(request).await
}

async fn auth(State(s): State<Shared>, request: Request, next: Next) -> Response {
    if let Some(token) = &s.token {
        let given = request
            .headers()
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "));
        if !given.is_some_and(|g| same_token(g, token)) {
            return ApiError(
                StatusCode::UNAUTHORIZED,
                json!({ "error": "missing or wrong bearer token" }),
            )
            .into_response();
        }
    }
    next.run(request).await
}

async fn health(State(s): State<Shared>) -> Json<Value> {
    Json(json!({
        "status": "ok",
        "model": s.runner.worker().model().id(),
        "running": s.runner.running(),
    }))
}

async fn metrics(State(s): State<Shared>) -> ApiResult<Response> {
    use std::fmt::Write;
    let (states, due) = s.runner.store().state_counts().await?;
    let mut out = String::new();
    let family = |out: &mut String, name: &str, kind: &str, help: &str| {
        let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} {kind}");
    };
    family(
        &mut out,
        "spaghetti_jobs",
        "gauge",
        "Jobs in the store by state.",
    );
    for (state, n) in states {
        let _ = writeln!(out, "spaghetti_jobs{{state=\"{}\"}} {n}", state.as_str());
    }
    family(
        &mut out,
        "spaghetti_queue_depth",
        "gauge",
        "Queued jobs due to run now.",
    );
    let _ = writeln!(out, "spaghetti_queue_depth {due}");
    family(
        &mut out,
        "spaghetti_attempts_total",
        "counter",
        "Job attempts this daemon ran, by how they ended.",
    );
    let m = s.runner.metrics();
    for (name, n) in RunnerMetrics::OUTCOMES.iter().zip(&m.outcomes) {
        let n = n.load(std::sync::atomic::Ordering::Relaxed);
        let _ = writeln!(out, "spaghetti_attempts_total{{outcome=\"{name}\"}} {n}");
    }
    m.durations.write_prometheus(
        "spaghetti_attempt_duration_seconds",
        "Wall-clock seconds per job attempt.",
        &mut out,
    );
    let w = s.runner.worker().stats();
    let (requests, batches, points) = w.snapshot();
    for (name, help, n) in [
        (
            "spaghetti_model_requests_total",
            "Decoder requests answered.",
            requests,
        ),
        (
            "spaghetti_model_batches_total",
            "Decoder batches evaluated.",
            batches,
        ),
        ("spaghetti_model_points_total", "Points decoded.", points),
    ] {
        let _ = writeln!(
            out,
            "# HELP {name} {help}\n# TYPE {name} counter\n{name} {n}"
        );
    }
    w.batch_requests.write_prometheus(
        "spaghetti_model_batch_requests",
        "Requests evaluated together per decoder batch.",
        &mut out,
    );
    w.queue_wait.write_prometheus(
        "spaghetti_model_queue_wait_seconds",
        "Seconds a decoder request waited for its batch.",
        &mut out,
    );
    family(
        &mut out,
        "spaghetti_limit_refusals_total",
        "counter",
        "Work refused by a budget limit.",
    );
    for (limit, n) in crate::limits::refusals() {
        let _ = writeln!(
            out,
            "spaghetti_limit_refusals_total{{limit=\"{}\"}} {n}",
            limit.name()
        );
    }
    Ok(([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], out).into_response())
}

/// The body of `POST /jobs` and `POST /validate`.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SubmitBody {
    /// A recipe file in the daemon's recipe folder.
    recipe: Option<String>,
    /// Or the recipe itself.
    recipe_text: Option<String>,
    /// Name for `recipe_text` in errors (default `submitted.rhai`).
    recipe_name: Option<String>,
    #[serde(default)]
    params: serde_json::Map<String, Value>,
    #[serde(default)]
    priority: i64,
    max_attempts: Option<i64>,
}

/// The body of a JSON request: refused unless it is declared JSON and fits the limit.
fn json_body<T: serde::de::DeserializeOwned>(
    headers: &HeaderMap,
    body: Result<Bytes, axum::extract::rejection::BytesRejection>,
) -> ApiResult<T> {
    let declared = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .map(|v| v.trim().to_ascii_lowercase());
    if declared.as_deref() != Some("application/json") {
        return Err(ApiError(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            json!({ "error": format!(
                "request body: expected Content-Type: application/json, got {}",
                declared.as_deref().unwrap_or("none")
            ) }),
        ));
    }
    let body = body.map_err(|e| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            too_large()
        } else {
            ApiError(
                e.status(),
                json!({ "error": format!("request body: {}", e.body_text()) }),
            )
        }
    })?;
    parse_body(&body)
}

fn parse_body<T: serde::de::DeserializeOwned>(body: &Bytes) -> ApiResult<T> {
    serde_json::from_slice(body).map_err(|e| {
        ApiError(
            StatusCode::BAD_REQUEST,
            json!({
                "error": format!("request body: {e}"),
                "line": e.line(),
                "column": e.column(),
            }),
        )
    })
}

/// The named recipe `name`, refused unless it is a plain file name.
fn named_recipe(s: &ApiState, name: &str) -> ApiResult<Recipe> {
    let ok = !name.is_empty()
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
        && !name.starts_with('.');
    if !ok {
        return Err(bad_request(format!(
            "recipe '{name}': expected a file name in the recipe folder"
        )));
    }
    Recipe::named(s.recipes.as_deref(), name)
        .map_err(|e| bad_request(format!("recipe '{name}': {e}")))
}

fn recipe_of(s: &ApiState, body: &SubmitBody) -> ApiResult<Recipe> {
    match (&body.recipe, &body.recipe_text) {
        (Some(name), None) => named_recipe(s, name),
        (None, Some(text)) => Ok(Recipe {
            name: body
                .recipe_name
                .clone()
                .unwrap_or_else(|| "submitted.rhai".into()),
            text: text.clone(),
        }),
        _ => Err(bad_request(
            "give exactly one of 'recipe' (a file name) and 'recipe_text'",
        )),
    }
}

async fn submit(
    State(s): State<Shared>,
    headers: HeaderMap,
    body: Result<Bytes, axum::extract::rejection::BytesRejection>,
) -> ApiResult<Response> {
    let body: SubmitBody = json_body(&headers, body)?;
    let recipe = recipe_of(&s, &body)?;
    let key = headers
        .get("idempotency-key")
        .map(|v| {
            v.to_str()
                .map(str::to_string)
                .map_err(|_| bad_request("Idempotency-Key must be text"))
        })
        .transpose()?;
    let model = s.runner.worker().model().id().to_string();
    let mut request = JobRequest::new(recipe, &model, s.input_roots.clone());
    request.params = body.params;
    request.priority = body.priority;
    request.idempotency_key = key;
    if let Some(n) = body.max_attempts {
        request.max_attempts = n;
    }
    enqueue(&s, request).await
}

/// Checks and enqueues a job: 201 with the job, or 200 with the one its idempotency key
/// already names.
async fn enqueue(s: &ApiState, request: JobRequest) -> ApiResult<Response> {
    let job = prepare_job(request)?;
    let submitted = s.runner.store().submit(&job).await?;
    s.runner.wake();
    let status = if submitted.created {
        StatusCode::CREATED
    } else {
        StatusCode::OK
    };
    Ok((status, Json(json!(submitted.job))).into_response())
}

async fn validate(
    State(s): State<Shared>,
    headers: HeaderMap,
    body: Result<Bytes, axum::extract::rejection::BytesRejection>,
) -> ApiResult<Json<Value>> {
    let body: SubmitBody = json_body(&headers, body)?;
    let recipe = recipe_of(&s, &body)?;
    crate::recipe::validate(&recipe)?;
    Ok(Json(json!({ "ok": true, "recipe": recipe.name })))
}

async fn recipes(State(s): State<Shared>) -> ApiResult<Json<Value>> {
    let names = Recipe::names(s.recipes.as_deref()).map_err(|e| {
        ApiError(
            StatusCode::INTERNAL_SERVER_ERROR,
            json!({ "error": format!("recipe folder: {e}") }),
        )
    })?;
    Ok(Json(json!(names)))
}

async fn recipe(State(s): State<Shared>, UrlPath(name): UrlPath<String>) -> ApiResult<Json<Value>> {
    let r = named_recipe(&s, &name)?;
    Ok(Json(json!({ "name": r.name, "text": r.text })))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ListQuery {
    state: Option<String>,
    pipeline: Option<String>,
    recipe: Option<String>,
    limit: Option<i64>,
    before: Option<JobId>,
    since_ms: Option<i64>,
    until_ms: Option<i64>,
}

async fn list(State(s): State<Shared>, Query(q): Query<ListQuery>) -> ApiResult<Json<Value>> {
    let state = q
        .state
        .map(|st| JobState::parse(&st).ok_or_else(|| bad_request(format!("unknown state '{st}'"))))
        .transpose()?;
    let filter = JobFilter {
        state,
        pipeline: q.pipeline,
        recipe: q.recipe,
        limit: q.limit,
        before: q.before,
        created_from_ms: q.since_ms,
        created_until_ms: q.until_ms,
    };
    Ok(Json(json!(s.runner.store().list(&filter).await?)))
}

async fn job(State(s): State<Shared>, UrlPath(id): UrlPath<JobId>) -> ApiResult<Json<Value>> {
    let job = s
        .runner
        .store()
        .get(id)
        .await?
        .ok_or(StoreError::NoSuchJob(id))?;
    Ok(Json(json!(job)))
}

async fn cancel(State(s): State<Shared>, UrlPath(id): UrlPath<JobId>) -> ApiResult<Json<Value>> {
    Ok(Json(json!(s.runner.store().cancel(id).await?)))
}

async fn retry(State(s): State<Shared>, UrlPath(id): UrlPath<JobId>) -> ApiResult<Json<Value>> {
    let job = s.runner.store().retry(id).await?;
    s.runner.wake();
    Ok(Json(json!(job)))
}

#[derive(Deserialize)]
struct EventsQuery {
    #[serde(default)]
    after: i64,
    /// Keep the stream open until the job ends (default); `false` sends what exists and ends.
    follow: Option<bool>,
}

async fn events(
    State(s): State<Shared>,
    UrlPath(id): UrlPath<JobId>,
    Query(q): Query<EventsQuery>,
) -> ApiResult<impl IntoResponse> {
    let store = s.runner.store().clone();
    store.get(id).await?.ok_or(StoreError::NoSuchJob(id))?;
    let follow = q.follow.unwrap_or(true);
    Ok(event_stream(q.after, move |after| {
        let store = store.clone();
        async move {
            let batch = store.events(id, after).await.ok()?;
            let ended =
                || async { matches!(store.get(id).await, Ok(Some(j)) if j.state.is_terminal()) };
            let done = batch.is_empty() && (!follow || ended().await)
                // A job that ended may have written events after this batch was read.
                && store.events(id, after).await.is_ok_and(|b| b.is_empty());
            (!done).then_some(batch)
        }
    }))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct AllEventsQuery {
    after: Option<i64>,
}

/// Events of all jobs read at once per poll.
const FEED_BATCH: i64 = 500;

async fn all_events(
    State(s): State<Shared>,
    Query(q): Query<AllEventsQuery>,
) -> ApiResult<impl IntoResponse> {
    let store = s.runner.store().clone();
    let after = match q.after {
        Some(after) => after,
        None => store.last_event_id().await?,
    };
    Ok(event_stream(after, move |after| {
        let store = store.clone();
        async move { store.events_after(after, FEED_BATCH).await.ok() }
    }))
}

/// Server-Sent Events from `next(after)`: each batch is sent in order and the next asked for
/// at once, an empty one waits 200 ms first; the stream ends when `next` gives `None` (the end,
/// or a store error) or the client goes.
fn event_stream<F, Fut>(mut after: i64, next: F) -> impl IntoResponse
where
    F: Fn(i64) -> Fut + Send + 'static,
    Fut: Future<Output = Option<Vec<crate::jobs::Event>>> + Send,
{
    let (tx, rx) = tokio::sync::mpsc::channel::<Result<SseEvent, Infallible>>(64);
    tokio::spawn(async move {
        while !tx.is_closed() {
            let Some(batch) = next(after).await else {
                return;
            };
            let idle = batch.is_empty();
            for e in batch {
                after = e.id;
                let event = SseEvent::default()
                    .id(e.id.to_string())
                    .event(e.kind.clone())
                    .data(json!(e).to_string());
                if tx.send(Ok(event)).await.is_err() {
                    return;
                }
            }
            if idle {
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        }
    });
    Sse::new(tokio_stream::wrappers::ReceiverStream::new(rx)).keep_alive(KeepAlive::default())
}

async fn lineage(State(s): State<Shared>, UrlPath(id): UrlPath<JobId>) -> ApiResult<Json<Value>> {
    match job_lineage(s.runner.store(), id).await {
        Ok(l) => Ok(Json(json!(l))),
        Err(LineageError::Store(e)) => Err(e.into()),
        Err(e) => Err(ApiError(
            StatusCode::INTERNAL_SERVER_ERROR,
            json!({ "error": e.to_string() }),
        )),
    }
}

async fn artifacts(State(s): State<Shared>, UrlPath(id): UrlPath<JobId>) -> ApiResult<Json<Value>> {
    Ok(Json(json!(s.runner.store().artifacts(id).await?)))
}

async fn artifact(
    State(s): State<Shared>,
    UrlPath((id, name)): UrlPath<(JobId, String)>,
) -> ApiResult<Response> {
    let all = s.runner.store().artifacts(id).await?;
    let a = all.iter().find(|a| a.name == name).ok_or_else(|| {
        ApiError(
            StatusCode::NOT_FOUND,
            json!({ "error": format!("job {id} has no artifact '{name}'") }),
        )
    })?;
    let bytes = tokio::fs::read(&a.path).await.map_err(|e| {
        ApiError(
            StatusCode::INTERNAL_SERVER_ERROR,
            json!({ "error": format!("{}: {e}", a.path.display()) }),
        )
    })?;
    Ok((
        [
            (header::CONTENT_TYPE, a.media_type.clone()),
            (header::ETAG, format!("\"{}\"", a.sha256)),
        ],
        Body::from(bytes),
    )
        .into_response())
}

/// Serves the API on `listener` until `shutdown` resolves.
pub async fn serve(
    state: Shared,
    listener: tokio::net::TcpListener,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    axum::serve(listener, router(state))
        .with_graceful_shutdown(shutdown)
        .await
}
