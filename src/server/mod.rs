//! The daemon's HTTP API (axum) over a [`Runner`] and its [`SqliteStore`].
//!
//! | method | path | what |
//! |---|---|---|
//! | GET | `/health` | liveness, model id, running jobs |
//! | POST | `/jobs` | submit (`Idempotency-Key` header: one job per key) |
//! | GET | `/jobs?state=&pipeline=&recipe=&limit=` | list, newest first |
//! | GET | `/jobs/{id}` | one job |
//! | POST | `/jobs/{id}/cancel`, `/jobs/{id}/retry` | state changes |
//! | GET | `/jobs/{id}/events?after=N&follow=false` | the event log as Server-Sent Events, until the job ends (or at once) |
//! | GET | `/jobs/{id}/artifacts`, `/jobs/{id}/artifacts/{name}` | list, download |
//! | POST | `/validate` | parse a recipe without running it |
//!
//! Errors are JSON `{"error": "..."}` with a 4xx status; recipe errors add `line` and
//! `column`. When a bearer token is configured, every request must carry it.

use crate::jobs::submit::{JobRequest, prepare_job};
use crate::jobs::{JobFilter, JobId, JobState, JobStore, Runner, SqliteStore, StoreError};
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
use std::convert::Infallible;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// What the API serves.
pub struct ApiState {
    /// The runner (and through it the store and the model).
    pub runner: Arc<Runner<SqliteStore>>,
    /// Folder of named recipes (`{"recipe": "demo.rhai"}`).
    pub recipes: PathBuf,
    /// Input roots given to submitted jobs.
    pub input_roots: Vec<PathBuf>,
    /// Bearer token required on every request, if set.
    pub token: Option<String>,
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
    Router::new()
        .route("/health", get(health))
        .route("/jobs", post(submit).get(list))
        .route("/jobs/{id}", get(job))
        .route("/jobs/{id}/cancel", post(cancel))
        .route("/jobs/{id}/retry", post(retry))
        .route("/jobs/{id}/events", get(events))
        .route("/jobs/{id}/artifacts", get(artifacts))
        .route("/jobs/{id}/artifacts/{*name}", get(artifact))
        .route("/validate", post(validate))
        .layer(middleware::from_fn_with_state(state.clone(), auth))
        .with_state(state)
}

async fn auth(State(s): State<Shared>, request: Request, next: Next) -> Response {
    if let Some(token) = &s.token {
        let given = request
            .headers()
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "));
        if given != Some(token.as_str()) {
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

fn parse_body(body: &Bytes) -> ApiResult<SubmitBody> {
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

fn recipe_of(s: &ApiState, body: &SubmitBody) -> ApiResult<Recipe> {
    match (&body.recipe, &body.recipe_text) {
        (Some(name), None) => {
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
            Recipe::read(&s.recipes.join(name))
                .map_err(|e| bad_request(format!("recipe '{name}': {e}")))
        }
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

async fn submit(State(s): State<Shared>, headers: HeaderMap, body: Bytes) -> ApiResult<Response> {
    let body = parse_body(&body)?;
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
        request.max_attempts = n.clamp(1, 100);
    }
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

async fn validate(State(s): State<Shared>, body: Bytes) -> ApiResult<Json<Value>> {
    let body = parse_body(&body)?;
    let recipe = recipe_of(&s, &body)?;
    crate::recipe::validate(&recipe)?;
    Ok(Json(json!({ "ok": true, "recipe": recipe.name })))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ListQuery {
    state: Option<String>,
    pipeline: Option<String>,
    recipe: Option<String>,
    limit: Option<i64>,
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
    let (tx, rx) = tokio::sync::mpsc::channel::<Result<SseEvent, Infallible>>(64);
    tokio::spawn(async move {
        let mut after = q.after;
        while !tx.is_closed() {
            let Ok(batch) = store.events(id, after).await else {
                return;
            };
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
            let done = !q.follow.unwrap_or(true)
                || matches!(store.get(id).await, Ok(Some(j)) if j.state.is_terminal());
            if done && store.events(id, after).await.is_ok_and(|b| b.is_empty()) {
                return;
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    });
    Ok(Sse::new(tokio_stream::wrappers::ReceiverStream::new(rx)).keep_alive(KeepAlive::default()))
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
