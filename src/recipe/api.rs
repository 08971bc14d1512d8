//! The functions recipes call (documented for users in `docs/recipes.md`).
//!
//! Every function that makes or consumes shapes records an [`Operation`] with its arguments and
//! the content hashes of what it read and produced. Shapes are values: operations return new
//! shapes and never change their inputs.

use super::host::{Artifact, Operation, RecipeHost, StoredShape};
use super::sandbox::Sandbox;
use super::{RecipeContext, STOP_CANCELLED};
use crate::data::prepare::{PrepareOptions, prepare_one};
use crate::edit::{self, Affine, Coloring, ModelWorker, PartSet, PreparedShape, WorkerError};
use crate::geometry::{MAX_VERTEX_STEPS, RefineOptions};
use crate::limits::{Budget, CancelToken, Limit};
use crate::mesh_io::{MeshFormat, encode_mesh, read_regular_file, write_atomically};
use crate::model::InversionConfig;
use crate::render;
use glam::Vec3;
use rhai::{Array, Dynamic, Engine, EvalAltResult, FnPtr, INT, Map, NativeCallContext};
use serde_json::{Value, json};
use sha2::{Digest, Sha256};
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

type Fail = Box<EvalAltResult>;
type Res<T> = Result<T, Fail>;

fn fail(message: impl std::fmt::Display) -> Fail {
    message.to_string().into()
}

fn stop(reason: &str) -> Fail {
    EvalAltResult::ErrorTerminated(Dynamic::from(reason.to_string()), rhai::Position::NONE).into()
}

fn sha256_hex(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// Smallest scale factor (and the inverse of the largest): beyond it a part's covariance
/// underflows or overflows `f32`.
const MIN_SCALE: f32 = 1e-3;

/// Distance within which a part's mirror image counts as its twin.
const TWIN_TOLERANCE: f32 = 0.1;

/// A shape in a recipe: a part set, or an attention blend of two part sets.
#[derive(Clone)]
pub struct Shape {
    name: String,
    value: ShapeValue,
    hash: String,
}

#[derive(Clone)]
enum ShapeValue {
    Parts(Arc<PartSet>),
    Blend {
        base: Arc<PartSet>,
        target: Arc<PartSet>,
        alpha: f64,
    },
}

impl Shape {
    fn parts(name: String, set: PartSet) -> Self {
        let hash = sha256_hex(&set.to_bytes());
        Self {
            name,
            value: ShapeValue::Parts(Arc::new(set)),
            hash,
        }
    }

    fn set(&self, what: &str) -> Res<&PartSet> {
        match &self.value {
            ShapeValue::Parts(s) => Ok(s),
            ShapeValue::Blend { .. } => Err(fail(format!(
                "{what}: '{}' is an attention blend; edit its inputs before interpolating",
                self.name
            ))),
        }
    }
}

struct Api {
    worker: ModelWorker,
    sandbox: Sandbox,
    host: Arc<dyn RecipeHost>,
    cancel: CancelToken,
    budget: Budget,
}

fn host<T>(r: Result<T, String>) -> Res<T> {
    r.map_err(|m| stop(&m))
}

fn worker<T>(r: Result<T, WorkerError>) -> Res<T> {
    r.map_err(|e| match e {
        WorkerError::Cancelled => stop(STOP_CANCELLED),
        other => fail(other),
    })
}

/// A finite number (NaN and infinities are refused: they would spread through every part).
fn number(d: &Dynamic, what: &str) -> Res<f64> {
    if let Some(i) = d.clone().try_cast::<INT>() {
        return Ok(i as f64);
    }
    let x = d
        .clone()
        .try_cast::<f64>()
        .ok_or_else(|| fail(format!("{what}: expected a number, got {}", d.type_name())))?;
    if x.is_finite() {
        Ok(x)
    } else {
        Err(fail(format!("{what}: expected a finite number, got {x}")))
    }
}

/// Largest coordinate a vector argument may have: shapes live in `[-1, 1]^3`, so anything
/// beyond this is a mistake, and squares of it must stay finite in `f32`.
const MAX_COORDINATE: f64 = 1e3;

fn vec3(d: &Dynamic, what: &str) -> Res<Vec3> {
    let a = d
        .clone()
        .try_cast::<Array>()
        .ok_or_else(|| fail(format!("{what}: expected [x, y, z], got {}", d.type_name())))?;
    if a.len() != 3 {
        return Err(fail(format!("{what}: expected 3 numbers, got {}", a.len())));
    }
    let mut v = [0.0f32; 3];
    for (x, d) in v.iter_mut().zip(a.iter()) {
        let n = number(d, what)?;
        if n.abs() > MAX_COORDINATE {
            return Err(fail(format!(
                "{what}: {n} is out of range (at most {MAX_COORDINATE} in size)"
            )));
        }
        *x = n as f32;
    }
    Ok(Vec3::from_array(v))
}

fn indices(a: &Array, what: &str) -> Res<Vec<usize>> {
    a.iter()
        .map(|d| {
            d.as_int()
                .ok()
                .and_then(|i| usize::try_from(i).ok())
                .ok_or_else(|| fail(format!("{what}: part indices must be integers >= 0")))
        })
        .collect()
}

fn index_array(v: &[usize]) -> Array {
    v.iter().map(|&i| Dynamic::from(i as INT)).collect()
}

fn check_options(options: &Map, allowed: &[&str], what: &str) -> Res<()> {
    for key in options.keys() {
        if !allowed.contains(&key.as_str()) {
            return Err(fail(format!(
                "{what}: unknown option '{key}' (known: {})",
                allowed.join(", ")
            )));
        }
    }
    Ok(())
}

fn option<T: Clone + 'static>(options: &Map, key: &str, what: &str) -> Res<Option<T>> {
    options
        .get(key)
        .map(|d| {
            d.clone().try_cast::<T>().ok_or_else(|| {
                fail(format!(
                    "{what}: option '{key}' has the wrong type ({})",
                    d.type_name()
                ))
            })
        })
        .transpose()
}

fn count(options: &Map, key: &str, what: &str) -> Res<Option<usize>> {
    option::<INT>(options, key, what)?
        .map(|i| usize::try_from(i).map_err(|_| fail(format!("{what}: '{key}' must be >= 0"))))
        .transpose()
}

fn from_json(v: &Value) -> Dynamic {
    match v {
        Value::Null => Dynamic::UNIT,
        Value::Bool(b) => Dynamic::from(*b),
        Value::Number(n) => n.as_i64().map_or_else(
            || Dynamic::from(n.as_f64().unwrap_or(f64::NAN)),
            Dynamic::from,
        ),
        Value::String(s) => Dynamic::from(s.clone()),
        Value::Array(a) => Dynamic::from(a.iter().map(from_json).collect::<Array>()),
        Value::Object(m) => Dynamic::from(
            m.iter()
                .map(|(k, v)| (k.as_str().into(), from_json(v)))
                .collect::<Map>(),
        ),
    }
}

/// The `params` constant scripts see.
pub(super) fn params_map(params: &serde_json::Map<String, Value>) -> Map {
    params
        .iter()
        .map(|(k, v)| (k.as_str().into(), from_json(v)))
        .collect()
}

impl Api {
    fn record(
        &self,
        name: &str,
        args: Value,
        inputs: Vec<String>,
        outputs: Vec<String>,
        start: Instant,
    ) -> Res<()> {
        host(self.host.operation(&Operation {
            name: name.into(),
            args,
            inputs,
            outputs,
            millis: start.elapsed().as_secs_f64() * 1e3,
        }))
    }

    fn model_id(&self) -> &str {
        self.worker.model().id()
    }

    fn training_shape(&self, index: INT) -> Res<Shape> {
        let start = Instant::now();
        let i = usize::try_from(index).map_err(|_| fail("training_shape: index must be >= 0"))?;
        let set = self.worker.model().training_shape(i).map_err(fail)?;
        let name = set.parts[0].origin.shape.clone();
        let shape = Shape::parts(name, set);
        self.record(
            "training_shape",
            json!({ "index": index, "model": self.model_id() }),
            vec![],
            vec![shape.hash.clone()],
            start,
        )?;
        Ok(shape)
    }

    fn load_shape(&self, name: &str) -> Res<Shape> {
        let start = Instant::now();
        let stored = host(self.host.load_shape(name)).map_err(|_| {
            fail(format!(
                "load_shape: no shape is saved under the name '{name}'"
            ))
        })?;
        let set = PartSet::from_bytes(&stored.bytes, Path::new(name)).map_err(fail)?;
        self.check_model(&set, name)?;
        let shape = Shape::parts(name.into(), set);
        self.record(
            "load_shape",
            json!({ "name": name }),
            vec![stored.sha256],
            vec![shape.hash.clone()],
            start,
        )?;
        Ok(shape)
    }

    fn check_model(&self, set: &PartSet, what: &str) -> Res<()> {
        if set.model != self.model_id() {
            return Err(fail(format!(
                "{what}: made with model {}, but this job runs model {}",
                set.model,
                self.model_id()
            )));
        }
        Ok(())
    }

    fn read_part_set(&self, path: &str) -> Res<Shape> {
        let start = Instant::now();
        let real = self.sandbox.input(path).map_err(fail)?;
        let bytes = read_regular_file(&real).map_err(|e| fail(format!("{path}: {e}")))?;
        let set = PartSet::from_bytes(&bytes, Path::new(path)).map_err(fail)?;
        self.check_model(&set, path)?;
        let name = stem(path);
        let shape = Shape::parts(name, set);
        self.record(
            "read_part_set",
            json!({ "path": path }),
            vec![sha256_hex(&bytes)],
            vec![shape.hash.clone()],
            start,
        )?;
        Ok(shape)
    }

    fn invert(&self, paths: &[String], options: &Map) -> Res<Vec<Shape>> {
        let what = "invert";
        check_options(
            options,
            &["seed", "latent_steps", "part_steps", "code_steps"],
            what,
        )?;
        if paths.is_empty() {
            return Err(fail("invert_all: the list of paths is empty"));
        }
        self.budget
            .check(Limit::Shapes, "invert_all", paths.len() as u64)
            .map_err(fail)?;
        let start = Instant::now();
        let seed = option::<INT>(options, "seed", what)?.unwrap_or(0);
        let config = InversionConfig::new()
            .with_seed(seed as u64)
            .with_stage_steps([
                count(options, "latent_steps", what)?,
                count(options, "part_steps", what)?,
                count(options, "code_steps", what)?,
            ]);
        let mut inputs = Vec::new();
        let mut samples = Vec::new();
        for p in paths {
            let real = self.sandbox.input(p).map_err(fail)?;
            let bytes = read_regular_file(&real).map_err(|e| fail(format!("{p}: {e}")))?;
            inputs.push(sha256_hex(&bytes));
            let prepare = PrepareOptions {
                seed: seed as u64,
                cancel: self.cancel.clone(),
                ..PrepareOptions::default()
            };
            // A large mesh takes a while to prepare; a cancel or the time limit stops it.
            let prepared = prepare_one(&real, &prepare);
            if self.cancel.is_cancelled() {
                return Err(stop(STOP_CANCELLED));
            }
            samples.push(prepared.map_err(|e| fail(format!("{p}: {e}")))?);
        }
        let names: Vec<String> = paths.iter().map(|p| stem(p)).collect();
        let total = (config.total_steps() * samples.len()).max(1) as f64;
        let mut last = Instant::now();
        let (sets, _) = worker(
            self.worker
                .invert(&samples, &names, &config, &self.cancel, |p| {
                    if last.elapsed().as_millis() >= 500 {
                        last = Instant::now();
                        let _ = self.host.progress(
                            config.position(&p) as f64 / total,
                            &format!(
                                "inverting: stage {} step {} loss {:.4}",
                                p.stage, p.step, p.loss
                            ),
                        );
                    }
                }),
        )?;
        let shapes: Vec<Shape> = sets
            .into_iter()
            .zip(names)
            .map(|(set, name)| Shape::parts(name, set))
            .collect();
        self.record(
            "invert",
            json!({
                "paths": paths,
                "seed": seed,
                "latent_steps": config.latent_steps,
                "part_steps": config.part_steps,
                "code_steps": config.code_steps,
            }),
            inputs,
            shapes.iter().map(|s| s.hash.clone()).collect(),
            start,
        )?;
        Ok(shapes)
    }

    fn generate(&self, n: INT, seed: INT) -> Res<Vec<Shape>> {
        let start = Instant::now();
        let n = usize::try_from(n)
            .ok()
            .filter(|&n| n >= 1)
            .ok_or_else(|| fail(format!("generate: count {n} must be at least 1")))?;
        self.budget
            .check(Limit::Shapes, "generate", n as u64)
            .map_err(fail)?;
        let shapes: Vec<Shape> = self
            .worker
            .model()
            .generate(n, seed as u64)
            .into_iter()
            .map(|set| Shape::parts(set.parts[0].origin.shape.clone(), set))
            .collect();
        self.record(
            "generate",
            json!({ "count": n, "seed": seed, "model": self.model_id() }),
            vec![],
            shapes.iter().map(|s| s.hash.clone()).collect(),
            start,
        )?;
        Ok(shapes)
    }

    /// Records a pure edit of `inputs` that produced `out`.
    fn edited(
        &self,
        name: &str,
        args: Value,
        inputs: &[&Shape],
        out: Shape,
        start: Instant,
    ) -> Res<Shape> {
        self.record(
            name,
            args,
            inputs.iter().map(|s| s.hash.clone()).collect(),
            vec![out.hash.clone()],
            start,
        )?;
        Ok(out)
    }

    fn transform(
        &self,
        op: &str,
        shape: &Shape,
        parts: &Array,
        map: impl FnOnce(Vec3) -> Affine,
        options: &Map,
        args: Value,
    ) -> Res<Shape> {
        check_options(options, &["about", "mirror"], op)?;
        let start = Instant::now();
        let mut set = shape.set(op)?.clone();
        let chosen = indices(parts, op)?;
        let pivot = match options.get("about") {
            Some(p) => vec3(p, op)?,
            None => edit::centroid(&set, &chosen).map_err(|e| fail(format!("{op}: {e}")))?,
        };
        let mirror = option::<bool>(options, "mirror", op)?.unwrap_or(false);
        edit::transform(&mut set, &chosen, &map(pivot), mirror)
            .map_err(|e| fail(format!("{op}: {e}")))?;
        let out = Shape::parts(shape.name.clone(), set);
        let mut args = args;
        args["parts"] = json!(chosen);
        args["about"] = json!(pivot.to_array());
        args["mirror"] = json!(mirror);
        self.edited(op, args, &[shape], out, start)
    }

    fn replace(&self, shape: &Shape, own: &Array, donor: &Shape, taken: &Array) -> Res<Shape> {
        let start = Instant::now();
        let mut set = shape.set("replace")?.clone();
        let (own, taken) = (indices(own, "replace")?, indices(taken, "replace")?);
        edit::replace(&mut set, &own, donor.set("replace")?, &taken)
            .map_err(|e| fail(format!("replace: {e}")))?;
        let out = Shape::parts(shape.name.clone(), set);
        let args = json!({ "parts": own, "donor": donor.name, "donor_parts": taken });
        self.edited("replace", args, &[shape, donor], out, start)
    }

    fn add(&self, shape: &Shape, donor: &Shape, taken: &Array) -> Res<Shape> {
        let start = Instant::now();
        let mut set = shape.set("add")?.clone();
        let taken = indices(taken, "add")?;
        edit::add(&mut set, donor.set("add")?, &taken).map_err(|e| fail(format!("add: {e}")))?;
        let out = Shape::parts(shape.name.clone(), set);
        let args = json!({ "donor": donor.name, "donor_parts": taken });
        self.edited("add", args, &[shape, donor], out, start)
    }

    fn remove(&self, shape: &Shape, parts: &Array) -> Res<Shape> {
        let start = Instant::now();
        let mut set = shape.set("remove")?.clone();
        let chosen = indices(parts, "remove")?;
        edit::remove(&mut set, &chosen).map_err(|e| fail(format!("remove: {e}")))?;
        let out = Shape::parts(shape.name.clone(), set);
        self.edited("remove", json!({ "parts": chosen }), &[shape], out, start)
    }

    fn interpolate(&self, a: &Shape, b: &Shape, alpha: f64, parts: Option<&Array>) -> Res<Shape> {
        let start = Instant::now();
        if !(0.0..=1.0).contains(&alpha) {
            return Err(fail(format!(
                "interpolate: alpha {alpha} must lie in [0, 1]"
            )));
        }
        let (sa, sb) = (a.set("interpolate")?, b.set("interpolate")?);
        let chosen = match parts {
            Some(p) => indices(p, "interpolate")?,
            None => (0..sa.len()).collect(),
        };
        let target = edit::interpolation_target(sa, sb, &chosen)
            .map_err(|e| fail(format!("interpolate: {e}")))?;
        let hash = sha256_hex(
            format!(
                "blend {} {} {alpha} {chosen:?}",
                a.hash,
                sha256_hex(&target.to_bytes())
            )
            .as_bytes(),
        );
        let out = Shape {
            name: format!("{}~{}@{alpha}", a.name, b.name),
            value: ShapeValue::Blend {
                base: Arc::new(sa.clone()),
                target: Arc::new(target),
                alpha,
            },
            hash,
        };
        let args = json!({ "alpha": alpha, "parts": chosen, "with": b.name });
        self.edited("interpolate", args, &[a, b], out, start)
    }

    fn prepared(&self, shape: &Shape) -> Res<Arc<PreparedShape>> {
        match &shape.value {
            ShapeValue::Parts(s) => self.worker.prepare(s),
            ShapeValue::Blend {
                base,
                target,
                alpha,
            } => self
                .worker
                .prepare_blend(&[(base.as_ref(), 1.0 - alpha), (target.as_ref(), *alpha)]),
        }
        .map_err(fail)
    }

    fn save_shape(&self, shape: &Shape, name: &str) -> Res<()> {
        let start = Instant::now();
        let bytes = shape.set("save_shape")?.to_bytes();
        if name.is_empty() || name.len() > 200 || name.chars().any(char::is_control) {
            return Err(fail("save_shape: names are 1 to 200 printable characters"));
        }
        let stored = StoredShape {
            sha256: sha256_hex(&bytes),
            bytes,
        };
        host(self.host.save_shape(name, &stored))?;
        self.record(
            "save_shape",
            json!({ "name": name }),
            vec![shape.hash.clone()],
            vec![stored.sha256],
            start,
        )
    }

    fn write(&self, name: &str, bytes: &[u8], media_type: &str) -> Res<Artifact> {
        let path = self.sandbox.output(name).map_err(fail)?;
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(|e| fail(format!("writing {name}: {e}")))?;
        }
        write_atomically(&path, bytes).map_err(|e| fail(format!("writing {name}: {e}")))?;
        let artifact = Artifact {
            name: name.into(),
            sha256: sha256_hex(bytes),
            bytes: bytes.len() as u64,
            media_type: media_type.into(),
        };
        host(self.host.artifact(&artifact))?;
        Ok(artifact)
    }

    fn export(&self, shape: &Shape, name: &str, options: &Map) -> Res<String> {
        let what = "export_mesh";
        check_options(
            options,
            &[
                "format",
                "resolution",
                "coarse",
                "band",
                "vertex_steps",
                "colors",
                "preview",
                "preview_size",
                "part_set",
            ],
            what,
        )?;
        let start = Instant::now();
        let format = option::<rhai::ImmutableString>(options, "format", what)?
            .map_or_else(|| "glb".to_string(), |s| s.to_lowercase());
        let (mesh_format, media) = match format.as_str() {
            "glb" => (MeshFormat::Glb, "model/gltf-binary"),
            "ply" => (MeshFormat::Ply, "application/x-ply"),
            "obj" => (MeshFormat::Obj, "model/obj"),
            other => {
                return Err(fail(format!(
                    "export_mesh: format '{other}': expected glb, ply or obj"
                )));
            }
        };
        let defaults = RefineOptions::default();
        let refine = RefineOptions {
            resolution: count(options, "resolution", what)?
                .map_or(defaults.resolution, |r| r as u32),
            coarse: count(options, "coarse", what)?.map_or(defaults.coarse, |c| c as u32),
            band: options
                .get("band")
                .map(|b| number(b, "export_mesh: band"))
                .transpose()?
                .map_or(defaults.band, |b| b as f32),
            budget: self.budget,
            vertex_steps: match count(options, "vertex_steps", what)? {
                Some(n) if n > MAX_VERTEX_STEPS as usize => {
                    return Err(fail(format!(
                        "export_mesh: 'vertex_steps' must be at most {MAX_VERTEX_STEPS}"
                    )));
                }
                n => n.map_or(defaults.vertex_steps, |n| n as u32),
            },
            ..defaults
        };
        let colors = option::<rhai::ImmutableString>(options, "colors", what)?
            .map_or_else(|| "parts".to_string(), |s| s.to_string());
        let coloring = match colors.as_str() {
            "parts" => Coloring::Parts,
            "edited" => Coloring::HighlightEdited,
            "none" => Coloring::None,
            other => {
                return Err(fail(format!(
                    "export_mesh: colors '{other}': expected parts, edited or none"
                )));
            }
        };
        let preview = option::<bool>(options, "preview", what)?.unwrap_or(true);
        let preview_size = count(options, "preview_size", what)?.unwrap_or(512);
        let preview_size = u32::try_from(preview_size).unwrap_or(u32::MAX);
        if !render::SIZES.contains(&preview_size) {
            return Err(fail(format!(
                "export_mesh: preview_size {preview_size} must lie in {}..={}",
                render::SIZES.start(),
                render::SIZES.end()
            )));
        }
        let with_set = option::<bool>(options, "part_set", what)?
            .unwrap_or(matches!(shape.value, ShapeValue::Parts(_)));
        // Check every name and the grid before the expensive part.
        let mesh_name = format!("{name}.{format}");
        self.sandbox.output(&mesh_name).map_err(fail)?;
        refine
            .check()
            .map_err(|e| fail(format!("export_mesh: {e}")))?;

        let prepared = self.prepared(shape)?;
        let (mesh, stats) = worker(self.worker.mesh(&prepared, &refine, coloring, &self.cancel))?;
        if mesh.faces.is_empty() {
            return Err(fail(format!(
                "export_mesh: '{}' decodes to an empty shape (no surface at level 0)",
                shape.name
            )));
        }
        let mut outputs = Vec::new();
        let bytes = encode_mesh(mesh_format, &mesh).map_err(fail)?;
        outputs.push(self.write(&mesh_name, &bytes, media)?.sha256);
        if preview {
            let image = render::render(&mesh, &render::Camera::default(), preview_size);
            outputs.push(
                self.write(&format!("{name}.png"), &image.to_png(), "image/png")?
                    .sha256,
            );
        }
        if with_set {
            let set = shape.set("export_mesh with part_set")?;
            let file = self.write(
                &format!("{name}.spgp"),
                &set.to_bytes(),
                "application/x-spaghetti-parts",
            )?;
            outputs.push(file.sha256);
        }
        self.record(
            what,
            json!({
                "name": name,
                "shape": shape.name,
                "format": format,
                "resolution": refine.resolution,
                "coarse": refine.coarse,
                "band": refine.band,
                "vertex_steps": refine.vertex_steps,
                "colors": colors,
                "preview": preview.then_some(preview_size),
                "faces": mesh.faces.len(),
                "queries": stats.queries,
                "vertex_queries": stats.vertex_queries,
            }),
            vec![shape.hash.clone()],
            outputs,
            start,
        )?;
        Ok(mesh_name)
    }

    fn part_info(&self, set: &PartSet, i: usize) -> Map {
        let p = &set.parts[i];
        let g = &p.gaussian;
        let mut m = Map::new();
        m.insert("index".into(), Dynamic::from(i as INT));
        m.insert("x".into(), Dynamic::from(f64::from(g.mu[0])));
        m.insert("y".into(), Dynamic::from(f64::from(g.mu[1])));
        m.insert("z".into(), Dynamic::from(f64::from(g.mu[2])));
        m.insert(
            "size".into(),
            Dynamic::from(
                g.lambda
                    .iter()
                    .map(|l| Dynamic::from(f64::from(l.sqrt())))
                    .collect::<Array>(),
            ),
        );
        m.insert(
            "label".into(),
            p.origin.label.clone().map_or(Dynamic::UNIT, Dynamic::from),
        );
        m.insert("source".into(), Dynamic::from(p.origin.shape.clone()));
        m.insert("source_index".into(), Dynamic::from(p.origin.index as INT));
        m.insert("edited".into(), Dynamic::from(p.edited));
        m
    }

    fn parts_where(&self, ctx: &NativeCallContext, shape: &Shape, f: &FnPtr) -> Res<Array> {
        let set = shape.set("parts_where")?;
        let mut out = Array::new();
        for i in 0..set.len() {
            let keep: bool = f.call_within_context(ctx, (self.part_info(set, i),))?;
            if keep {
                out.push(Dynamic::from(i as INT));
            }
        }
        Ok(out)
    }
}

/// A progress fraction: a finite number in `[0, 1]`.
fn fraction_of(d: &Dynamic) -> Res<f64> {
    let f = number(d, "progress")?;
    if (0.0..=1.0).contains(&f) {
        Ok(f)
    } else {
        Err(fail(format!("progress: fraction {f} must lie in [0, 1]")))
    }
}

fn stem(path: &str) -> String {
    Path::new(path)
        .file_stem()
        .map_or_else(|| path.to_string(), |s| s.to_string_lossy().into_owned())
}

fn shapes_array(v: Vec<Shape>) -> Array {
    v.into_iter().map(Dynamic::from).collect()
}

fn strings(a: &Array, what: &str) -> Res<Vec<String>> {
    a.iter()
        .map(|d| {
            d.clone()
                .into_string()
                .map_err(|_| fail(format!("{what}: expected an array of paths")))
        })
        .collect()
}

/// Registers every recipe function on `engine`, bound to `ctx`.
pub(super) fn register(engine: &mut Engine, ctx: &RecipeContext) {
    let api = Arc::new(Api {
        worker: ctx.worker.clone(),
        sandbox: ctx.sandbox.clone(),
        host: ctx.host.clone(),
        cancel: ctx.cancel.clone(),
        budget: ctx.limits.budget,
    });
    let params = ctx.params.clone();

    engine
        .register_type_with_name::<Shape>("Shape")
        .register_get("name", |s: &mut Shape| s.name.clone())
        .register_get("hash", |s: &mut Shape| s.hash.clone())
        .register_get("part_count", |s: &mut Shape| match &s.value {
            ShapeValue::Parts(p) => p.len() as INT,
            ShapeValue::Blend { base, .. } => base.len() as INT,
        })
        .register_fn("to_string", |s: &mut Shape| format!("Shape({})", s.name))
        .register_fn("to_debug", |s: &mut Shape| {
            format!("Shape({}, {})", s.name, &s.hash[..12])
        });

    // Parameters.
    let p = params.clone();
    engine.register_fn("param", move |name: &str| -> Res<Dynamic> {
        p.get(name)
            .map(from_json)
            .ok_or_else(|| fail(format!("param: no parameter '{name}' was given")))
    });
    engine.register_fn("param", move |name: &str, default: Dynamic| -> Dynamic {
        params.get(name).map_or(default, from_json)
    });

    // Sources.
    let a = api.clone();
    engine.register_fn("training_shape", move |i: INT| a.training_shape(i));
    let a = api.clone();
    engine.register_fn("load_shape", move |name: &str| a.load_shape(name));
    let a = api.clone();
    engine.register_fn("read_part_set", move |path: &str| a.read_part_set(path));
    let a = api.clone();
    engine.register_fn("invert", move |path: &str| -> Res<Shape> {
        Ok(a.invert(&[path.to_string()], &Map::new())?.remove(0))
    });
    let a = api.clone();
    engine.register_fn("invert", move |path: &str, o: Map| -> Res<Shape> {
        Ok(a.invert(&[path.to_string()], &o)?.remove(0))
    });
    let a = api.clone();
    engine.register_fn("invert_all", move |paths: Array| -> Res<Array> {
        Ok(shapes_array(
            a.invert(&strings(&paths, "invert_all")?, &Map::new())?,
        ))
    });
    let a = api.clone();
    engine.register_fn("invert_all", move |paths: Array, o: Map| -> Res<Array> {
        Ok(shapes_array(a.invert(&strings(&paths, "invert_all")?, &o)?))
    });
    let a = api.clone();
    engine.register_fn("generate", move |seed: INT| -> Res<Shape> {
        Ok(a.generate(1, seed)?.remove(0))
    });
    let a = api.clone();
    engine.register_fn("generate", move |n: INT, seed: INT| -> Res<Array> {
        Ok(shapes_array(a.generate(n, seed)?))
    });

    // Selections.
    engine.register_fn("all_parts", |s: &mut Shape| -> Res<Array> {
        Ok(index_array(
            &(0..s.set("all_parts")?.len()).collect::<Vec<_>>(),
        ))
    });
    engine.register_fn("parts_below", |s: &mut Shape, y: Dynamic| -> Res<Array> {
        let y = number(&y, "parts_below")?;
        let set = s.set("parts_below")?;
        Ok(index_array(&edit::select_where(set, |g| {
            f64::from(g.mu[1]) < y
        })))
    });
    engine.register_fn("parts_above", |s: &mut Shape, y: Dynamic| -> Res<Array> {
        let y = number(&y, "parts_above")?;
        let set = s.set("parts_above")?;
        Ok(index_array(&edit::select_where(set, |g| {
            f64::from(g.mu[1]) > y
        })))
    });
    engine.register_fn(
        "parts_labelled",
        |s: &mut Shape, label: &str| -> Res<Array> {
            let set = s.set("parts_labelled")?;
            if set.parts.iter().all(|p| p.origin.label.is_none()) {
                return Err(fail(format!(
                    "parts_labelled: '{}' has no ground-truth labels (only shapes inverted from \
                 labelled procedural meshes have them)",
                    s.name
                )));
            }
            Ok(index_array(&edit::select_labelled(set, label)))
        },
    );
    let a = api.clone();
    engine.register_fn(
        "parts_where",
        move |ctx: NativeCallContext, s: &mut Shape, f: FnPtr| a.parts_where(&ctx, s, &f),
    );
    let a = api.clone();
    engine.register_fn("part", move |s: &mut Shape, i: INT| -> Res<Map> {
        let set = s.set("part")?;
        let i = usize::try_from(i)
            .ok()
            .filter(|&i| i < set.len())
            .ok_or_else(|| {
                fail(format!(
                    "part: index {i} is out of range (there are {})",
                    set.len()
                ))
            })?;
        Ok(a.part_info(set, i))
    });
    engine.register_fn("twin", |s: &mut Shape, i: INT| -> Res<INT> {
        let set = s.set("twin")?;
        let i = usize::try_from(i).map_err(|_| fail("twin: index must be >= 0"))?;
        if i >= set.len() {
            return Err(fail(format!(
                "twin: index {i} is out of range (there are {})",
                set.len()
            )));
        }
        Ok(edit::twin(set, i, TWIN_TOLERANCE).map_or(-1, |t| t as INT))
    });

    // Transforms.
    for with_options in [false, true] {
        let a = api.clone();
        let f = move |s: &mut Shape, parts: Array, v: Array, o: Map| -> Res<Shape> {
            let t = vec3(&Dynamic::from(v), "translate")?;
            a.transform(
                "translate",
                s,
                &parts,
                |_| Affine::translate(t),
                &o,
                json!({ "by": t.to_array() }),
            )
        };
        if with_options {
            engine.register_fn("translate", f);
        } else {
            engine.register_fn("translate", move |s: &mut Shape, parts: Array, v: Array| {
                f(s, parts, v, Map::new())
            });
        }
        let a = api.clone();
        let f = move |s: &mut Shape,
                      parts: Array,
                      axis: Array,
                      degrees: Dynamic,
                      o: Map|
              -> Res<Shape> {
            let axis = vec3(&Dynamic::from(axis), "rotate")?;
            if axis.length() < 1e-6 {
                return Err(fail("rotate: the axis must not be zero"));
            }
            let deg = number(&degrees, "rotate")?;
            a.transform(
                "rotate",
                s,
                &parts,
                |p| Affine::rotate(axis, deg.to_radians() as f32, p),
                &o,
                json!({ "axis": axis.to_array(), "degrees": deg }),
            )
        };
        if with_options {
            engine.register_fn("rotate", f);
        } else {
            engine.register_fn(
                "rotate",
                move |s: &mut Shape, parts: Array, axis: Array, d: Dynamic| {
                    f(s, parts, axis, d, Map::new())
                },
            );
        }
        let a = api.clone();
        let f = move |s: &mut Shape, parts: Array, factor: Dynamic, o: Map| -> Res<Shape> {
            let k = if factor.is_array() {
                vec3(&factor, "scale")?
            } else {
                Vec3::splat(number(&factor, "scale")? as f32)
            };
            if k.min_element() < MIN_SCALE || k.max_element() > 1.0 / MIN_SCALE {
                return Err(fail(format!(
                    "scale: factors must lie in [{MIN_SCALE}, {}], got {:?}",
                    1.0 / MIN_SCALE,
                    k.to_array()
                )));
            }
            a.transform(
                "scale",
                s,
                &parts,
                |p| Affine::scale(k, p),
                &o,
                json!({ "factors": k.to_array() }),
            )
        };
        if with_options {
            engine.register_fn("scale", f);
        } else {
            engine.register_fn("scale", move |s: &mut Shape, parts: Array, k: Dynamic| {
                f(s, parts, k, Map::new())
            });
        }
    }

    // Mixing.
    let a = api.clone();
    engine.register_fn(
        "replace",
        move |s: &mut Shape, own: Array, donor: Shape, taken: Array| {
            a.replace(s, &own, &donor, &taken)
        },
    );
    let a = api.clone();
    engine.register_fn("add", move |s: &mut Shape, donor: Shape, taken: Array| {
        a.add(s, &donor, &taken)
    });
    let a = api.clone();
    engine.register_fn("remove", move |s: &mut Shape, parts: Array| {
        a.remove(s, &parts)
    });

    // Interpolation.
    let a = api.clone();
    engine.register_fn(
        "interpolate",
        move |x: Shape, y: Shape, alpha: Dynamic| -> Res<Shape> {
            a.interpolate(&x, &y, number(&alpha, "interpolate")?, None)
        },
    );
    let a = api.clone();
    engine.register_fn(
        "interpolate",
        move |x: Shape, y: Shape, alpha: Dynamic, parts: Array| -> Res<Shape> {
            a.interpolate(&x, &y, number(&alpha, "interpolate")?, Some(&parts))
        },
    );

    // Storing and exporting.
    let a = api.clone();
    engine.register_fn("save_shape", move |s: &mut Shape, name: &str| {
        a.save_shape(s, name)
    });
    let a = api.clone();
    engine.register_fn("export_mesh", move |s: &mut Shape, name: &str| {
        a.export(s, name, &Map::new())
    });
    let a = api.clone();
    engine.register_fn("export_mesh", move |s: &mut Shape, name: &str, o: Map| {
        a.export(s, name, &o)
    });

    // Reporting.
    let a = api.clone();
    engine.register_fn("log", move |message: &str| host(a.host.log(message)));
    let a = api.clone();
    engine.register_fn("progress", move |fraction: Dynamic| -> Res<()> {
        let f = fraction_of(&fraction)?;
        host(a.host.progress(f, ""))
    });
    let a = api;
    engine.register_fn(
        "progress",
        move |fraction: Dynamic, message: &str| -> Res<()> {
            let f = fraction_of(&fraction)?;
            host(a.host.progress(f, message))
        },
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Any value a script can pass: numbers of both kinds (NaN and infinities among them),
    /// strings, booleans, unit, and arrays of those, nested.
    fn value() -> impl Strategy<Value = Dynamic> {
        let leaf = prop_oneof![
            any::<i64>().prop_map(Dynamic::from),
            any::<f64>().prop_map(Dynamic::from),
            prop_oneof![
                Just(f64::NAN),
                Just(f64::INFINITY),
                Just(f64::NEG_INFINITY),
                Just(1e30),
                Just(-1e300),
            ]
            .prop_map(Dynamic::from),
            any::<String>().prop_map(Dynamic::from),
            any::<bool>().prop_map(Dynamic::from),
            Just(Dynamic::UNIT),
        ];
        leaf.prop_recursive(3, 24, 4, |inner| {
            prop::collection::vec(inner, 0..5)
                .prop_map(|v| Dynamic::from(v.into_iter().collect::<Array>()))
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(1024))]

        /// Coercion accepts only what the operations can use, and says so otherwise.
        #[test]
        fn arguments_coerce_to_usable_values_or_a_clear_error(d in value()) {
            match number(&d, "arg") {
                Ok(x) => prop_assert!(x.is_finite()),
                Err(e) => prop_assert!(e.to_string().contains("arg: expected")),
            }
            match vec3(&d, "arg") {
                Ok(v) => prop_assert!(v.is_finite() && v.abs().max_element() <= MAX_COORDINATE as f32),
                Err(e) => prop_assert!(e.to_string().contains("arg: ")),
            }
            match fraction_of(&d) {
                Ok(f) => prop_assert!((0.0..=1.0).contains(&f)),
                Err(e) => prop_assert!(e.to_string().contains("progress: ")),
            }
            if let Some(a) = d.clone().try_cast::<Array>() {
                match indices(&a, "arg") {
                    Ok(ix) => prop_assert_eq!(ix.len(), a.len()),
                    Err(e) => prop_assert!(e.to_string().contains("part indices")),
                }
                if let Err(e) = strings(&a, "arg") {
                    prop_assert!(e.to_string().contains("array of paths"));
                }
            }
        }

        /// JSON parameters become script values and never panic, whatever their nesting.
        #[test]
        fn parameters_of_any_shape_become_script_values(text in "[\\[\\]{}0-9,.:\"a-z -]{0,40}") {
            if let Ok(Value::Object(m)) = serde_json::from_str::<Value>(&text) {
                prop_assert_eq!(params_map(&m).len(), m.len());
            }
        }
    }
}
