//! Training configs and checkpoint folders: the one place model weights meet the file system
//! (the `model` layer itself does no IO).
//!
//! A checkpoint is a folder:
//! - `checkpoint.json`: format version, step, parameter count, and what the other files are;
//! - `config.json`: the resolved [`TrainConfig`] (model sizes, losses, schedule);
//! - `model.bpk`: network weights (burnpack);
//! - `latents.bpk`: the latent table, one row per training shape;
//! - `shapes.json`: the training shapes' sample files, in latent-table order;
//! - `latent_distribution.json`: mean and full covariance of the trained `z_a`, for generation;
//! - `part_labels.json` (optional): each training shape's part labels ([`PartLabels`]), from
//!   its labelled samples, so that parts of `train:N` can be chosen by name;
//! - `training/`: what `--resume` needs beyond weights: both Adam states (`model_optimizer.bpk`,
//!   `latent_optimizer.bpk`) and the random stream (`rng.json`).
//!
//! Folders are written under a temporary name and renamed into place. A model for use can
//! also come from the binary itself ([`ModelSource::Bundled`], see [`crate::bundled`]).

use crate::bundled::{self, BundledModel};
use crate::geometry::SeededRng;
use crate::model::Spaghetti;
use crate::model::train::{LatentTable, TrainConfig, Trainer, TrainingState};
use burn::config::Config;
use burn::module::Module;
use burn::optim::OptimizerRecord;
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, Device};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// Version of the checkpoint folder layout.
pub const CHECKPOINT_VERSION: u32 = 1;

/// A config, checkpoint or weights problem, naming the file.
#[derive(Clone, Debug, thiserror::Error)]
#[error("{path}: {message}")]
pub struct CheckpointError {
    /// The file or folder.
    pub path: PathBuf,
    /// What is wrong.
    pub message: String,
}

fn fail(path: &Path, message: impl std::fmt::Display) -> CheckpointError {
    CheckpointError {
        path: path.to_path_buf(),
        message: message.to_string(),
    }
}

impl TrainConfig {
    /// Reads a preset, a YAML file such as `configs/small.yaml` or the name of a bundled one
    /// (`small`), and checks it ([`TrainConfig::validate`]).
    pub fn read_preset(path: &Path) -> Result<Self, CheckpointError> {
        let text = match std::fs::read_to_string(path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                let bare = path.components().count() == 1;
                match path.to_str().filter(|_| bare).and_then(bundled::preset) {
                    Some(text) => text.to_string(),
                    None => {
                        let names: Vec<&str> = bundled::PRESETS
                            .iter()
                            .map(|p| p.name().trim_end_matches(".yaml"))
                            .collect();
                        return Err(fail(
                            path,
                            format!(
                                "{e}, and no bundled preset has that name ({})",
                                names.join(", ")
                            ),
                        ));
                    }
                }
            }
            Err(e) => return Err(fail(path, e)),
        };
        let config: Self = serde_saphyr::from_str(&text).map_err(|e| fail(path, e))?;
        config.validate().map_err(|e| fail(path, e))?;
        Ok(config)
    }
}

/// The fitted normal distribution of trained shape codes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LatentDistribution {
    /// Mean `[dim_z]`.
    pub mean: Vec<f64>,
    /// Full covariance, row-major `[dim_z * dim_z]`.
    pub covariance: Vec<f64>,
}

impl LatentDistribution {
    /// Fits mean and covariance (with a small ridge so it stays positive definite) to rows of
    /// `codes` (`[n, dim]` row-major).
    pub fn fit(codes: &[f32], dim: usize) -> Self {
        let n = (codes.len() / dim).max(1);
        let mut mean = vec![0.0f64; dim];
        for row in codes.chunks_exact(dim) {
            for (m, &x) in mean.iter_mut().zip(row) {
                *m += f64::from(x) / n as f64;
            }
        }
        let mut covariance = vec![0.0f64; dim * dim];
        for row in codes.chunks_exact(dim) {
            for i in 0..dim {
                let di = f64::from(row[i]) - mean[i];
                for j in 0..dim {
                    covariance[i * dim + j] +=
                        di * (f64::from(row[j]) - mean[j]) / (n.max(2) - 1) as f64;
                }
            }
        }
        for i in 0..dim {
            covariance[i * dim + i] += 1e-6;
        }
        Self { mean, covariance }
    }
}

impl LatentDistribution {
    /// A sampler with the covariance's Cholesky factor `L` (`L L^T` the covariance), computed
    /// once for all the codes it draws.
    pub fn sampler(&self) -> LatentSampler<'_> {
        let n = self.mean.len();
        let c = &self.covariance;
        let mut l = vec![0.0f64; n * n];
        for i in 0..n {
            for j in 0..=i {
                let dot: f64 = (0..j).map(|k| l[i * n + k] * l[j * n + k]).sum();
                if i == j {
                    l[i * n + i] = (c[i * n + i] - dot).max(1e-12).sqrt();
                } else {
                    l[i * n + j] = (c[i * n + j] - dot) / l[j * n + j];
                }
            }
        }
        LatentSampler {
            distribution: self,
            factor: l,
        }
    }
}

/// Draws codes from a [`LatentDistribution`] ([`LatentDistribution::sampler`]).
pub struct LatentSampler<'a> {
    distribution: &'a LatentDistribution,
    factor: Vec<f64>,
}

impl LatentSampler<'_> {
    /// Draws one code `x = c + spread L e`, with `c` the `center` (the mean when `None`) and
    /// `e` standard normal from `rng`.
    pub fn sample(&self, center: Option<&[f32]>, spread: f64, rng: &mut SeededRng) -> Vec<f32> {
        let mean = &self.distribution.mean;
        let (n, l) = (mean.len(), &self.factor);
        let e: Vec<f64> = (0..n).map(|_| f64::from(rng.normal())).collect();
        (0..n)
            .map(|i| {
                let x: f64 = (0..=i).map(|k| l[i * n + k] * e[k]).sum();
                let c = center.map_or(mean[i], |c| f64::from(c[i]));
                (c + spread * x) as f32
            })
            .collect()
    }
}

/// What `checkpoint.json` records.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointManifest {
    /// Folder layout version.
    pub version: u32,
    /// Training steps taken.
    pub step: usize,
    /// Number of network parameters.
    pub parameters: usize,
    /// Number of training shapes (rows of the latent table).
    pub shapes: usize,
}

/// The ground-truth part name of each training shape's parts (`part_labels.json`), written
/// after the weights by whoever holds the training samples (see `ShapeModel::label_training_shapes`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PartLabels {
    /// The identifier of the weights the labels were computed with ([`ModelSource::id`]).
    pub model: String,
    /// Part names.
    pub names: Vec<String>,
    /// Per training shape (latent order), per part: an index into `names`, or `None` for a
    /// part that explains no labelled point.
    pub shapes: Vec<Vec<Option<u8>>>,
}

/// The file [`PartLabels`] live in.
pub const PART_LABELS_FILE: &str = "part_labels.json";

/// Writes `labels` into the checkpoint folder `dir` (replacing older ones), after checking that
/// they are for its weights and shapes.
pub fn write_part_labels(dir: &Path, labels: &PartLabels) -> Result<(), CheckpointError> {
    let source = ModelSource::from(dir);
    let id = source.id()?;
    if labels.model != id {
        return Err(fail(
            dir,
            format!(
                "the part labels are for model {}, the folder holds {id}",
                labels.model
            ),
        ));
    }
    let shapes: Vec<String> = serde_json::from_slice(&source.read("shapes.json")?)
        .map_err(|e| fail(&dir.join("shapes.json"), e))?;
    if labels.shapes.len() != shapes.len() {
        return Err(fail(
            dir,
            format!(
                "{} shapes have part labels, the model has {}",
                labels.shapes.len(),
                shapes.len()
            ),
        ));
    }
    let path = dir.join(PART_LABELS_FILE);
    let bytes = serde_json::to_vec(labels).expect("part labels serialise");
    crate::mesh_io::write_atomically(&path, &bytes).map_err(|e| fail(&path, e))
}

/// A model loaded from a checkpoint folder.
pub struct Checkpoint {
    /// The model's identifier ([`ModelSource::id`]), from the weights as read.
    pub id: String,
    /// The resolved training config.
    pub config: TrainConfig,
    /// The network.
    pub model: Spaghetti,
    /// The latent table.
    pub latents: LatentTable,
    /// Training shapes in latent order.
    pub shapes: Vec<String>,
    /// The fitted latent distribution.
    pub distribution: LatentDistribution,
    /// The manifest.
    pub manifest: CheckpointManifest,
    /// Optimiser and random state, when the folder was written by training.
    pub training: Option<TrainingState>,
    /// The training shapes' part labels, when the folder has them.
    pub part_labels: Option<PartLabels>,
}

impl Checkpoint {
    /// A trainer that continues this checkpoint's run (`None` without training state).
    pub fn into_trainer(self, device: &Device) -> Option<Trainer> {
        let state = self.training?;
        Some(Trainer::resume(
            self.config,
            self.model,
            self.latents,
            state,
            device,
        ))
    }
}

/// Writes a training run's checkpoint folder at `dir` (replacing an older one).
pub fn save_checkpoint(
    dir: &Path,
    trainer: &Trainer,
    shapes: &[String],
) -> Result<(), CheckpointError> {
    let (config, model, latents, step) = (
        trainer.config(),
        &trainer.model,
        &trainer.latents,
        trainer.step,
    );
    let state = trainer.state();
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "checkpoint".into());
    let parent = dir
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(|e| fail(parent, e))?;
    let tmp = parent.join(format!(".{name}.tmp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(|e| fail(&tmp, e))?;
    let codes: Vec<f32> = latents
        .codes
        .val()
        .into_data()
        .try_into_vec::<f32>()
        .map_err(|e| fail(dir, format!("{e:?}")))?;
    let distribution = LatentDistribution::fit(&codes, config.model.dim_z);
    let manifest = CheckpointManifest {
        version: CHECKPOINT_VERSION,
        step,
        parameters: model.num_params(),
        shapes: shapes.len(),
    };
    write_json(&tmp.join("checkpoint.json"), &manifest)?;
    write_json(&tmp.join("shapes.json"), &shapes)?;
    write_json(&tmp.join("latent_distribution.json"), &distribution)?;
    config
        .save(tmp.join("config.json"))
        .map_err(|e| fail(&tmp.join("config.json"), e))?;
    model
        .clone()
        .save_file(tmp.join("model.bpk"))
        .map_err(|e| fail(&tmp.join("model.bpk"), format!("{e:?}")))?;
    latents
        .clone()
        .save_file(tmp.join("latents.bpk"))
        .map_err(|e| fail(&tmp.join("latents.bpk"), format!("{e:?}")))?;
    let training = tmp.join("training");
    std::fs::create_dir_all(&training).map_err(|e| fail(&training, e))?;
    write_json(&training.join("rng.json"), &state.rng)?;
    for (file, record) in [
        ("model_optimizer.bpk", state.model_optimizer),
        ("latent_optimizer.bpk", state.latent_optimizer),
    ] {
        let path = training.join(file);
        record
            .save(&path)
            .map_err(|e| fail(&path, format!("{e:?}")))?;
    }
    let _ = std::fs::remove_dir_all(dir);
    std::fs::rename(&tmp, dir).map_err(|e| fail(dir, e))
}

fn write_json<T: Serialize + ?Sized>(path: &Path, value: &T) -> Result<(), CheckpointError> {
    let bytes = serde_json::to_vec_pretty(value).expect("checkpoint metadata serialises");
    std::fs::write(path, bytes).map_err(|e| fail(path, e))
}

/// Where a model comes from: a checkpoint folder, or a model embedded in the binary.
#[derive(Clone, Debug)]
pub enum ModelSource {
    /// A checkpoint folder (what `train` writes).
    Folder(PathBuf),
    /// A model the binary carries, found by name whatever the current folder.
    Bundled(&'static BundledModel),
}

impl Default for ModelSource {
    fn default() -> Self {
        Self::Bundled(bundled::default_model())
    }
}

impl std::str::FromStr for ModelSource {
    type Err = String;

    /// A folder that exists, else the name or the category of a bundled model.
    fn from_str(s: &str) -> Result<Self, String> {
        if Path::new(s).is_dir() {
            return Ok(Self::Folder(PathBuf::from(s)));
        }
        if let Some(m) = bundled::model(s) {
            return Ok(Self::Bundled(m));
        }
        let names: Vec<String> = bundled::MODELS
            .iter()
            .map(|m| format!("{} or {}", m.name, m.category))
            .collect();
        Err(format!(
            "'{s}' is neither a checkpoint folder nor a bundled model (bundled: {})",
            names.join(", ")
        ))
    }
}

impl std::fmt::Display for ModelSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Folder(dir) => write!(f, "{}", dir.display()),
            Self::Bundled(m) => write!(f, "{} (bundled)", m.name),
        }
    }
}

impl From<&Path> for ModelSource {
    fn from(dir: &Path) -> Self {
        Self::Folder(dir.to_path_buf())
    }
}

impl ModelSource {
    /// Where `file` of the checkpoint is, for messages.
    fn path_of(&self, file: &str) -> PathBuf {
        match self {
            Self::Folder(dir) => dir.join(file),
            Self::Bundled(m) => Path::new("bundled").join(m.name).join(file),
        }
    }

    fn read(&self, file: &str) -> Result<Vec<u8>, CheckpointError> {
        self.read_optional(file)?
            .ok_or_else(|| fail(&self.path_of(file), "not in the checkpoint"))
    }

    /// The bytes of `file`, or `None` when the checkpoint has no such file.
    fn read_optional(&self, file: &str) -> Result<Option<Vec<u8>>, CheckpointError> {
        let path = self.path_of(file);
        match self {
            Self::Folder(_) => match std::fs::read(&path) {
                Ok(bytes) => Ok(Some(bytes)),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
                Err(e) => Err(fail(&path, e)),
            },
            Self::Bundled(m) => Ok(m.file(file).map(<[u8]>::to_vec)),
        }
    }

    /// The model's identifier without loading it: the SHA-256 of its weights, hex.
    pub fn id(&self) -> Result<String, CheckpointError> {
        Ok(weights_id(&self.read("model.bpk")?))
    }
}

/// A model's identifier: the SHA-256 of its `model.bpk` bytes, hex.
fn weights_id(weights: &[u8]) -> String {
    hex::encode(Sha256::digest(weights))
}

/// Loads a checkpoint folder onto `device`, checking that the weights match the config.
pub fn load_checkpoint(dir: &Path, device: &Device) -> Result<Checkpoint, CheckpointError> {
    load_model(&ModelSource::from(dir), device)
}

/// Loads a checkpoint from `source` onto `device`, checking that the weights match the config;
/// training state comes only from folders.
pub fn load_model(source: &ModelSource, device: &Device) -> Result<Checkpoint, CheckpointError> {
    let read = |file: &str| source.read(file);
    let at = |file: &str| source.path_of(file);
    let manifest: CheckpointManifest = serde_json::from_slice(&read("checkpoint.json")?)
        .map_err(|e| fail(&at("checkpoint.json"), e))?;
    if manifest.version != CHECKPOINT_VERSION {
        return Err(fail(
            &at(""),
            format!(
                "checkpoint version {} is not supported (expected {CHECKPOINT_VERSION})",
                manifest.version
            ),
        ));
    }
    let config: TrainConfig =
        serde_json::from_slice(&read("config.json")?).map_err(|e| fail(&at("config.json"), e))?;
    config.validate().map_err(|e| fail(&at("config.json"), e))?;
    let shapes: Vec<String> =
        serde_json::from_slice(&read("shapes.json")?).map_err(|e| fail(&at("shapes.json"), e))?;
    let distribution: LatentDistribution =
        serde_json::from_slice(&read("latent_distribution.json")?)
            .map_err(|e| fail(&at("latent_distribution.json"), e))?;
    let record = |file: &str, bytes: Vec<u8>| {
        ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes))
            .map_err(|e| fail(&at(file), format!("{e:?}")))
    };
    let weights = read("model.bpk")?;
    let id = weights_id(&weights);
    let model = Spaghetti::new(&config.model, device)
        .try_load_record(record("model.bpk", weights)?)
        .map_err(|e| {
            fail(
                &at("model.bpk"),
                format!("weights do not match config.json: {e:?}"),
            )
        })?;
    let latents = LatentTable::new(shapes.len(), config.model.dim_z, device)
        .try_load_record(record("latents.bpk", read("latents.bpk")?)?)
        .map_err(|e| {
            fail(
                &at("latents.bpk"),
                format!("latent table does not match the config and shape list: {e:?}"),
            )
        })?;
    let training = match source {
        ModelSource::Folder(dir) => load_training_state(&dir.join("training"), manifest.step)?,
        ModelSource::Bundled(_) => None,
    };
    let part_labels = read_part_labels(source, &id, shapes.len(), config.model.parts)?;
    Ok(Checkpoint {
        id,
        config,
        model,
        latents,
        shapes,
        distribution,
        manifest,
        training,
        part_labels,
    })
}

/// The checkpoint's [`PartLabels`], if it has them, checked against its weights `id`, its
/// `shapes` and `parts` per shape.
fn read_part_labels(
    source: &ModelSource,
    id: &str,
    shapes: usize,
    parts: usize,
) -> Result<Option<PartLabels>, CheckpointError> {
    let Some(bytes) = source.read_optional(PART_LABELS_FILE)? else {
        return Ok(None);
    };
    let path = source.path_of(PART_LABELS_FILE);
    let labels: PartLabels = serde_json::from_slice(&bytes).map_err(|e| fail(&path, e))?;
    let problem = if labels.model != id {
        Some(format!(
            "written for model {}, but model.bpk is {id} (label the shapes again)",
            labels.model
        ))
    } else if labels.shapes.len() != shapes {
        Some(format!(
            "{} shapes labelled, the model has {shapes}",
            labels.shapes.len()
        ))
    } else if let Some(i) = labels.shapes.iter().position(|s| s.len() != parts) {
        Some(format!(
            "shape {i} has {} part labels, not {parts}",
            labels.shapes[i].len()
        ))
    } else if let Some(i) = labels
        .shapes
        .iter()
        .flatten()
        .flatten()
        .find(|&&i| usize::from(i) >= labels.names.len())
    {
        Some(format!(
            "label {i} names no part (there are {})",
            labels.names.len()
        ))
    } else {
        None
    };
    match problem {
        Some(p) => Err(fail(&path, p)),
        None => Ok(Some(labels)),
    }
}

fn load_training_state(dir: &Path, step: usize) -> Result<Option<TrainingState>, CheckpointError> {
    if !dir.exists() {
        return Ok(None);
    }
    let rng_path = dir.join("rng.json");
    let bytes = std::fs::read(&rng_path).map_err(|e| fail(&rng_path, e))?;
    let rng: SeededRng = serde_json::from_slice(&bytes).map_err(|e| fail(&rng_path, e))?;
    let load = |file: &str| -> Result<OptimizerRecord, CheckpointError> {
        let path = dir.join(file);
        OptimizerRecord::load(&path).map_err(|e| fail(&path, format!("{e:?}")))
    };
    Ok(Some(TrainingState {
        step,
        rng,
        model_optimizer: load("model_optimizer.bpk")?,
        latent_optimizer: load("latent_optimizer.bpk")?,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_scale_the_same_noise_around_any_center() {
        let codes = [0.0, 1.0, 2.0, 0.5, 1.0, 3.0, -1.0, 0.0, 1.0, 0.5, 2.0, 0.0];
        let d = LatentDistribution::fit(&codes, 3);
        let center = [5.0f32, -5.0, 1.0];
        let sampler = d.sampler();
        let draw =
            |center: Option<&[f32]>, spread| sampler.sample(center, spread, &mut SeededRng::new(9));
        assert_eq!(
            draw(Some(&center), 0.0),
            center,
            "no spread: the center itself"
        );
        let around_mean = draw(None, 1.0);
        let around_center = draw(Some(&center), 0.5);
        for i in 0..3 {
            let from_mean = f64::from(around_mean[i]) - d.mean[i];
            let from_center = f64::from(around_center[i] - center[i]);
            assert!(from_mean.abs() > 1e-3, "the noise is not zero");
            assert!((from_center - 0.5 * from_mean).abs() < 1e-5, "axis {i}");
        }
    }
}
