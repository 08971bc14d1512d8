//! The operations recipes call, on [`Shape`] values: each records an [`Operation`] with its
//! arguments and the content hashes of what it read and produced. Shapes are values:
//! operations return new shapes and never change their inputs.

use super::coerce::{Res, Stop, fail, host, indices, stem, stop, vec3, worker};
use super::host::{Artifact, HostError, Operation, RecipeHost, StoredShape};
use super::sandbox::Sandbox;
use crate::data::prepare::{PrepareOptions, prepare_one};
use crate::edit::{self, Affine, Coloring, ModelWorker, PartSet, PreparedShape};
use crate::geometry::{FitAxes, MAX_VERTEX_STEPS, RefineOptions};
use crate::limits::{Budget, CancelToken, Limit};
use crate::mesh_io::{MeshFormat, encode_mesh, read_regular_file, write_atomically};
use crate::model::InversionConfig;
use crate::render;
use glam::Vec3;
use rhai::{Array, Dynamic, FnPtr, INT, Map, NativeCallContext};
use serde::Deserialize;
use serde_json::{Value, json};
use sha2::{Digest, Sha256};
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

fn sha256_hex(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// Smallest scale factor (and the inverse of the largest): beyond it a part's covariance
/// underflows or overflows `f32`.
pub(super) const MIN_SCALE: f32 = 1e-3;

/// Distance within which a part's mirror image counts as its twin.
pub(super) const TWIN_TOLERANCE: f32 = 0.1;

/// A shape in a recipe: a part set, or an attention blend of two part sets.
#[derive(Clone)]
pub struct Shape {
    pub(super) name: String,
    pub(super) value: ShapeValue,
    pub(super) hash: String,
}

/// What a [`Shape`] holds.
#[derive(Clone)]
pub(super) enum ShapeValue {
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

    pub(super) fn set(&self, what: &str) -> Res<&PartSet> {
        match &self.value {
            ShapeValue::Parts(s) => Ok(s),
            ShapeValue::Blend { .. } => Err(fail(format!(
                "{what}: '{}' is an attention blend; edit its inputs before interpolating",
                self.name
            ))),
        }
    }
}

/// What the operations work with: the run's model, sandbox, host, cancel token and budget.
pub(super) struct Api {
    pub(super) worker: ModelWorker,
    pub(super) sandbox: Sandbox,
    pub(super) host: Arc<dyn RecipeHost>,
    pub(super) cancel: CancelToken,
    pub(super) budget: Budget,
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

    pub(super) fn training_shape(&self, index: INT) -> Res<Shape> {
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

    pub(super) fn load_shape(&self, name: &str) -> Res<Shape> {
        let start = Instant::now();
        let stored = match self.host.load_shape(name) {
            Err(HostError::NoSuchShape(_)) => {
                return Err(fail(format!(
                    "load_shape: no shape is saved under the name '{name}'"
                )));
            }
            other => host(other)?,
        };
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

    pub(super) fn read_part_set(&self, path: &str) -> Res<Shape> {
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

    pub(super) fn invert(&self, paths: &[String], options: &Map) -> Res<Vec<Shape>> {
        let options: InvertOptions = super::coerce::options(options, "invert")?;
        if paths.is_empty() {
            return Err(fail("invert_all: the list of paths is empty"));
        }
        self.budget
            .check(Limit::Shapes, "invert_all", paths.len() as u64)
            .map_err(fail)?;
        let start = Instant::now();
        let seed = options.seed;
        let config = InversionConfig::new().with_seed(seed).with_stage_steps([
            options.latent_steps,
            options.part_steps,
            options.code_steps,
        ]);
        let mut inputs = Vec::new();
        let mut samples = Vec::new();
        for p in paths {
            let real = self.sandbox.input(p).map_err(fail)?;
            let bytes = read_regular_file(&real).map_err(|e| fail(format!("{p}: {e}")))?;
            inputs.push(sha256_hex(&bytes));
            let prepare = PrepareOptions {
                seed,
                cancel: self.cancel.clone(),
                ..PrepareOptions::default()
            };
            // A large mesh takes a while to prepare; a cancel or the time limit stops it.
            let prepared = prepare_one(&real, &prepare);
            if self.cancel.is_cancelled() {
                return Err(stop(Stop::Cancelled));
            }
            samples.push(prepared.map_err(|e| fail(format!("{p}: {e}")))?);
        }
        let names: Vec<String> = paths.iter().map(|p| stem(p)).collect();
        let total = (config.total_steps() * samples.len()).max(1) as f64;
        let mut last = Instant::now();
        let (sets, _) =
            worker(
                self.worker
                    .model()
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
                // Every setting, so that a change of default shows in the record; the
                // precision as this CPU computed it.
                "inversion": config.clone().with_precision(config.precision.on_this_cpu()),
            }),
            inputs,
            shapes.iter().map(|s| s.hash.clone()).collect(),
            start,
        )?;
        Ok(shapes)
    }

    pub(super) fn generate(&self, n: INT, seed: INT) -> Res<Vec<Shape>> {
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

    pub(super) fn transform(
        &self,
        op: &str,
        shape: &Shape,
        parts: &Array,
        map: impl FnOnce(Vec3) -> Affine,
        options: &Map,
        args: Value,
    ) -> Res<Shape> {
        let o: TransformOptions = super::coerce::options(options, op)?;
        let start = Instant::now();
        let mut set = shape.set(op)?.clone();
        let chosen = indices(parts, op)?;
        let pivot = match o.about {
            Some(p) => vec3(&Dynamic::from(p.map(Dynamic::from).to_vec()), op)?,
            None => edit::centroid(&set, &chosen).map_err(|e| fail(format!("{op}: {e}")))?,
        };
        let mirror = o.mirror;
        edit::transform(&mut set, &chosen, &map(pivot), mirror)
            .map_err(|e| fail(format!("{op}: {e}")))?;
        let out = Shape::parts(shape.name.clone(), set);
        let mut args = args;
        args["parts"] = json!(chosen);
        args["about"] = json!(pivot.to_array());
        args["mirror"] = json!(mirror);
        self.edited(op, args, &[shape], out, start)
    }

    pub(super) fn replace(
        &self,
        shape: &Shape,
        (own, donor, taken): (&Array, &Shape, &Array),
        options: &Map,
    ) -> Res<Shape> {
        let start = Instant::now();
        let o: ReplaceOptions = super::coerce::options(options, "replace")?;
        let mut set = shape.set("replace")?.clone();
        let (own, taken) = (indices(own, "replace")?, indices(taken, "replace")?);
        edit::replace(&mut set, &own, donor.set("replace")?, &taken, o.fit)
            .map_err(|e| fail(format!("replace: {e}")))?;
        let out = Shape::parts(shape.name.clone(), set);
        let mut args = json!({ "parts": own, "donor": donor.name, "donor_parts": taken });
        if let Some(fit) = o.fit {
            args["fit"] = json!(fit);
        }
        self.edited("replace", args, &[shape, donor], out, start)
    }

    pub(super) fn add(&self, shape: &Shape, donor: &Shape, taken: &Array) -> Res<Shape> {
        let start = Instant::now();
        let mut set = shape.set("add")?.clone();
        let taken = indices(taken, "add")?;
        edit::add(&mut set, donor.set("add")?, &taken).map_err(|e| fail(format!("add: {e}")))?;
        let out = Shape::parts(shape.name.clone(), set);
        let args = json!({ "donor": donor.name, "donor_parts": taken });
        self.edited("add", args, &[shape, donor], out, start)
    }

    pub(super) fn remove(&self, shape: &Shape, parts: &Array) -> Res<Shape> {
        let start = Instant::now();
        let mut set = shape.set("remove")?.clone();
        let chosen = indices(parts, "remove")?;
        edit::remove(&mut set, &chosen).map_err(|e| fail(format!("remove: {e}")))?;
        let out = Shape::parts(shape.name.clone(), set);
        self.edited("remove", json!({ "parts": chosen }), &[shape], out, start)
    }

    pub(super) fn interpolate(
        &self,
        a: &Shape,
        b: &Shape,
        alpha: f64,
        parts: Option<&Array>,
    ) -> Res<Shape> {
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

    pub(super) fn save_shape(&self, shape: &Shape, name: &str) -> Res<()> {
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

    pub(super) fn export(&self, shape: &Shape, name: &str, options: &Map) -> Res<String> {
        let what = "export_mesh";
        let o: ExportOptions = super::coerce::options(options, what)?;
        let start = Instant::now();
        let (format, mesh_format, media) = match o.format {
            ExportFormat::Glb => ("glb", MeshFormat::Glb, "model/gltf-binary"),
            ExportFormat::Ply => ("ply", MeshFormat::Ply, "application/x-ply"),
            ExportFormat::Obj => ("obj", MeshFormat::Obj, "model/obj"),
        };
        if o.vertex_steps > MAX_VERTEX_STEPS {
            return Err(fail(format!(
                "export_mesh: 'vertex_steps' must be at most {MAX_VERTEX_STEPS}"
            )));
        }
        let refine = RefineOptions {
            resolution: o.resolution,
            coarse: o.coarse,
            band: o.band,
            vertex_steps: o.vertex_steps,
            min_piece: o.min_piece,
            budget: self.budget,
            ..RefineOptions::default()
        };
        let (colors, coloring) = match o.colors {
            Colors::Parts => ("parts", Coloring::Parts),
            Colors::Edited => ("edited", Coloring::HighlightEdited),
            Colors::None => ("none", Coloring::None),
        };
        let (preview, preview_size) = (o.preview, o.preview_size);
        if !render::SIZES.contains(&preview_size) {
            return Err(fail(format!(
                "export_mesh: preview_size {preview_size} must lie in {}..={}",
                render::SIZES.start(),
                render::SIZES.end()
            )));
        }
        let with_set = o
            .part_set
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
                "min_piece": refine.min_piece,
                "dropped_pieces": stats.dropped_pieces,
                "mirrored": stats.mirrored,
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

    pub(super) fn part_info(&self, set: &PartSet, i: usize) -> Map {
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

    pub(super) fn parts_where(
        &self,
        ctx: &NativeCallContext,
        shape: &Shape,
        f: &FnPtr,
    ) -> Res<Array> {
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

/// `invert` and `invert_all` options.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct InvertOptions {
    /// Seed of the mesh's samples and the inversion's point subsets.
    #[serde(default)]
    seed: u64,
    /// Most steps of each stage (default: `InversionConfig`'s).
    latent_steps: Option<usize>,
    part_steps: Option<usize>,
    code_steps: Option<usize>,
}

/// `translate`, `rotate` and `scale` options.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct TransformOptions {
    /// The fixed point (default: the centroid of the chosen parts' Gaussians).
    about: Option<[f64; 3]>,
    /// Apply the mirror image to each chosen part's twin as well.
    #[serde(default)]
    mirror: bool,
}

/// `replace` options.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ReplaceOptions {
    /// Fit the donor's parts to the region of the parts they replace.
    fit: Option<FitAxes>,
}

#[derive(Clone, Copy, Debug, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
enum ExportFormat {
    #[default]
    Glb,
    Ply,
    Obj,
}

#[derive(Clone, Copy, Debug, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
enum Colors {
    #[default]
    Parts,
    Edited,
    None,
}

/// `export_mesh` options.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct ExportOptions {
    format: ExportFormat,
    resolution: u32,
    coarse: u32,
    band: f32,
    vertex_steps: u32,
    /// Pieces under this fraction of the volume are dropped.
    min_piece: f32,
    colors: Colors,
    /// Write `NAME.png` beside the mesh.
    preview: bool,
    preview_size: u32,
    /// Write `NAME.spgp` (default: for part sets, not for attention blends).
    part_set: Option<bool>,
}

impl Default for ExportOptions {
    fn default() -> Self {
        let refine = RefineOptions::default();
        Self {
            format: ExportFormat::default(),
            resolution: refine.resolution,
            coarse: refine.coarse,
            band: refine.band,
            vertex_steps: refine.vertex_steps,
            min_piece: refine.min_piece,
            colors: Colors::default(),
            preview: true,
            preview_size: 512,
            part_set: None,
        }
    }
}

pub(super) fn shapes_array(v: Vec<Shape>) -> Array {
    v.into_iter().map(Dynamic::from).collect()
}
