//! The studio's editor and shape library over HTTP: previews of an edit list (the mesh and its
//! parts), thumbnails, and "Keep", which turns the list into a job. Previews and keeps run the
//! same generated recipe ([`EditList::to_recipe`]), previews outside the queue
//! ([`run_scratch`]), so a kept edit is the one the user saw.

use super::{ApiError, ApiResult, ApiState, JobRequest, Shared, enqueue, json_body};
use crate::edit::{MIRROR_TWIN_TOLERANCE, PartSet, twin};
use crate::jobs::JobStore;
use crate::jobs::preview::run_scratch;
use crate::recipe::edit_list::{
    EditCommand, EditList, EditListError, Export, GeneratedRecipe, ShapeRef,
};
use crate::recipe::{RecipeError, RecipeErrorKind};
use axum::body::{Body, Bytes};
use axum::extract::{Query, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Deserialize;
use serde_json::{Value, json};
use std::collections::HashMap;
use std::sync::Mutex;

/// Cells per axis of a thumbnail's mesh.
const THUMBNAIL_RESOLUTION: u32 = 64;
/// Thumbnails kept in memory; past this the cache starts over.
const THUMBNAILS_KEPT: usize = 1024;
/// The name the studio's recipes go by.
const RECIPE_NAME: &str = "studio-edit.rhai";

/// A thumbnail's key: the shape and the SHA-256 of its part set where it has one (a saved
/// name can be saved again).
type ThumbnailKey = (ShapeRef, String);

/// Thumbnails already drawn (PNG bytes).
#[derive(Default)]
pub struct Thumbnails(Mutex<HashMap<ThumbnailKey, Bytes>>);

/// The routes (under the API's token rule).
pub fn routes() -> Router<Shared> {
    Router::new()
        .route("/shapes/training", get(training_shapes))
        .route("/shapes/saved", get(saved_shapes))
        .route("/studio/preview", post(preview))
        .route("/studio/thumbnail", post(thumbnail))
        .route("/studio/keep", post(keep))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PageQuery {
    offset: Option<usize>,
    limit: Option<usize>,
}

async fn training_shapes(State(s): State<Shared>, Query(q): Query<PageQuery>) -> Json<Value> {
    let names = s.runner.worker().model().training_shapes();
    let offset = q.offset.unwrap_or(0).min(names.len());
    let limit = q.limit.unwrap_or(48).clamp(1, 1000);
    let shapes: Vec<Value> = names[offset..]
        .iter()
        .take(limit)
        .enumerate()
        .map(|(i, name)| json!({ "index": offset + i, "name": name }))
        .collect();
    Json(json!({ "total": names.len(), "offset": offset, "shapes": shapes }))
}

async fn saved_shapes(
    State(s): State<Shared>,
    Query(q): Query<PageQuery>,
) -> ApiResult<Json<Value>> {
    let limit = q.limit.unwrap_or(200).clamp(1, 10_000) as i64;
    Ok(Json(json!(s.runner.store().saved_shapes(limit).await?)))
}

impl From<EditListError> for ApiError {
    fn from(e: EditListError) -> Self {
        let edit = match &e {
            EditListError::Edit { index, .. } => json!(index),
            _ => Value::Null,
        };
        Self(
            StatusCode::BAD_REQUEST,
            json!({ "error": e.to_string(), "edit": edit }),
        )
    }
}

/// A failed run of a generated recipe, told by the edit it failed at.
fn run_error(generated: &GeneratedRecipe, list: &EditList, e: RecipeError) -> ApiError {
    let status = match e.kind {
        RecipeErrorKind::Store | RecipeErrorKind::LeaseLost => StatusCode::INTERNAL_SERVER_ERROR,
        _ => StatusCode::BAD_REQUEST,
    };
    let edit = e.line.and_then(|l| generated.edit_at(l));
    let message = match edit {
        Some(i) => format!("edit {i} ({}): {}", list.edits[i].name(), e.message),
        None => e.message.clone(),
    };
    ApiError(status, json!({ "error": message, "edit": edit }))
}

/// Runs a generated recipe outside the queue and returns its exported files.
async fn run_generated(
    s: &ApiState,
    list: &EditList,
    export: &Export,
) -> ApiResult<HashMap<String, Vec<u8>>> {
    let generated = list.to_recipe(RECIPE_NAME, export)?;
    let scratch = s.runner.store().data_dir().join("studio");
    let files = run_scratch(
        s.runner.store(),
        s.runner.worker(),
        generated.recipe.clone(),
        &scratch,
        s.runner.limits(),
    )
    .await
    .map_err(|e| run_error(&generated, list, e))?;
    Ok(files.into_iter().collect())
}

/// A failure to read back what a preview itself wrote: the daemon's fault, not the request's.
fn internal(message: String) -> ApiError {
    ApiError(
        StatusCode::INTERNAL_SERVER_ERROR,
        json!({ "error": message }),
    )
}

fn file(files: &mut HashMap<String, Vec<u8>>, name: &str) -> ApiResult<Vec<u8>> {
    files
        .remove(name)
        .ok_or_else(|| internal(format!("the preview wrote no {name}")))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PreviewBody {
    base: ShapeRef,
    #[serde(default)]
    edits: Vec<EditCommand>,
    /// Cells per axis (default 64, the coarse preview while dragging).
    resolution: Option<u32>,
}

/// The edited shape's parts for the page: centre, the twin a mirrored transform moves along,
/// ground-truth label.
fn part_summary(set: &PartSet) -> Value {
    let parts: Vec<Value> = set
        .parts
        .iter()
        .enumerate()
        .map(|(i, p)| {
            json!({
                "index": i,
                "center": p.gaussian.mu,
                "twin": twin(set, i, MIRROR_TWIN_TOLERANCE),
                "label": p.origin.label,
            })
        })
        .collect();
    json!(parts)
}

/// `POST /studio/preview`: the edited shape's GLB (with `_PART` labels), its parts in the
/// `x-spaghetti-parts` header (JSON; absent for an interpolation, which has no part set).
async fn preview(
    State(s): State<Shared>,
    headers: HeaderMap,
    body: Result<Bytes, axum::extract::rejection::BytesRejection>,
) -> ApiResult<Response> {
    let body: PreviewBody = json_body(&headers, body)?;
    let export = Export {
        name: "preview".into(),
        resolution: body.resolution.unwrap_or(64),
        preview: false,
        save_as: None,
    };
    let list = EditList {
        base: body.base,
        edits: body.edits,
    };
    let mut files = run_generated(&s, &list, &export).await?;
    let glb = file(&mut files, "preview.glb")?;
    let mut response = Response::new(Body::from(glb));
    let h = response.headers_mut();
    h.insert(
        header::CONTENT_TYPE,
        header::HeaderValue::from_static("model/gltf-binary"),
    );
    if let Some(bytes) = files.get("preview.spgp") {
        let set = PartSet::from_bytes(bytes, "preview.spgp".as_ref())
            .map_err(|e| internal(e.to_string()))?;
        let summary = part_summary(&set).to_string();
        h.insert(
            "x-spaghetti-parts",
            header::HeaderValue::from_str(&summary).map_err(|e| internal(e.to_string()))?,
        );
    }
    Ok(response)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ThumbnailBody {
    shape: ShapeRef,
}

/// `POST /studio/thumbnail`: a PNG of the shape at 64^3, drawn once per shape.
async fn thumbnail(
    State(s): State<Shared>,
    headers: HeaderMap,
    body: Result<Bytes, axum::extract::rejection::BytesRejection>,
) -> ApiResult<Response> {
    let body: ThumbnailBody = json_body(&headers, body)?;
    let version = match &body.shape {
        ShapeRef::Training(_) => String::new(),
        ShapeRef::Saved(name) => s
            .runner
            .store()
            .shape_named(name)
            .await?
            .map(|row| row.sha256)
            .ok_or_else(|| {
                ApiError(
                    StatusCode::NOT_FOUND,
                    json!({ "error": format!("no shape is saved under the name '{name}'") }),
                )
            })?,
    };
    let key = (body.shape.clone(), version);
    let cached = s
        .thumbnails
        .0
        .lock()
        .expect("never poisoned")
        .get(&key)
        .cloned();
    let png = match cached {
        Some(png) => png,
        None => {
            let list = EditList {
                base: body.shape,
                edits: Vec::new(),
            };
            let export = Export {
                name: "thumbnail".into(),
                resolution: THUMBNAIL_RESOLUTION,
                preview: true,
                save_as: None,
            };
            let png = Bytes::from(file(
                &mut run_generated(&s, &list, &export).await?,
                "thumbnail.png",
            )?);
            let mut cache = s.thumbnails.0.lock().expect("never poisoned");
            if cache.len() >= THUMBNAILS_KEPT {
                cache.clear();
            }
            cache.insert(key, png.clone());
            png
        }
    };
    Ok((
        [
            (header::CONTENT_TYPE, "image/png"),
            (header::CACHE_CONTROL, "private, max-age=3600"),
        ],
        Body::from(png),
    )
        .into_response())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct KeepBody {
    base: ShapeRef,
    #[serde(default)]
    edits: Vec<EditCommand>,
    /// Also saves the shape under this name, for the library and later recipes.
    save_as: Option<String>,
    /// Cells per axis of the kept mesh (default 256).
    resolution: Option<u32>,
}

/// `POST /studio/keep`: the edit list as a job whose recipe is the generated text.
async fn keep(
    State(s): State<Shared>,
    headers: HeaderMap,
    body: Result<Bytes, axum::extract::rejection::BytesRejection>,
) -> ApiResult<Response> {
    let body: KeepBody = json_body(&headers, body)?;
    let export = Export {
        name: "edited".into(),
        resolution: body.resolution.unwrap_or(256),
        preview: true,
        save_as: body.save_as,
    };
    let list = EditList {
        base: body.base,
        edits: body.edits,
    };
    let generated = list.to_recipe(RECIPE_NAME, &export)?;
    let model = s.runner.worker().model().id().to_string();
    enqueue(
        &s,
        JobRequest::new(generated.recipe, &model, s.input_roots.clone()),
    )
    .await
}
