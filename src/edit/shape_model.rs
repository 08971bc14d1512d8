//! [`ShapeModel`]: a trained model loaded for editing (from a checkpoint folder or the
//! binary), and what it is. Part sets come from it in `sources.rs` (training shapes,
//! generation, inversion); decoding is in `decode.rs`.

use super::lanes::InversionLanes;
use crate::checkpoint::{CheckpointError, LatentDistribution, ModelSource, PartLabels, load_model};
use crate::model::train::TrainConfig;
use crate::model::{Decoder, Spaghetti, decoder_op};
use burn::module::Module;
use burn::tensor::{Device, Tensor};
use std::path::PathBuf;
use std::sync::OnceLock;

/// A trained model loaded for editing.
pub struct ShapeModel {
    pub(super) id: String,
    pub(super) source: ModelSource,
    pub(super) config: TrainConfig,
    pub(super) network: Spaghetti,
    pub(super) decoder: Decoder,
    /// The network on the device decoding runs on where the decoder's CPU kernels do not (a
    /// GPU); `None` decodes with the kernels.
    pub(super) tensor_network: Option<Spaghetti>,
    pub(super) latents: Vec<f32>,
    pub(super) shapes: Vec<String>,
    /// The training shapes' part labels, when the checkpoint has them.
    pub(super) part_labels: Option<PartLabels>,
    pub(super) distribution: LatentDistribution,
    pub(super) device: Device,
    /// Where inversion runs its steps (autodiff on top), and the network loaded there on the
    /// first inversion.
    pub(super) inversion_device: Device,
    pub(super) trainable: OnceLock<Spaghetti>,
    /// The training shapes' part sets, made on the first inversion (its starting points).
    pub(super) training_sets: OnceLock<Vec<super::PartSet>>,
    pub(super) lanes: InversionLanes,
}

impl ShapeModel {
    /// Loads a model (a checkpoint folder or a bundled model) for editing; the model's
    /// identifier is the SHA-256 of its weights file.
    pub fn load(source: &ModelSource) -> Result<Self, CheckpointError> {
        let device = Device::flex();
        let ckpt = load_model(source, &device)?;
        let latents = ckpt
            .latents
            .codes
            .val()
            .into_data()
            .try_into_vec::<f32>()
            .expect("f32 latent table");
        Ok(Self {
            id: ckpt.id,
            source: source.clone(),
            config: ckpt.config,
            decoder: ckpt.model.decoder().compile(),
            tensor_network: None,
            network: ckpt.model,
            latents,
            shapes: ckpt.shapes,
            part_labels: ckpt.part_labels,
            distribution: ckpt.distribution,
            device: device.clone(),
            inversion_device: device,
            trainable: OnceLock::new(),
            training_sets: OnceLock::new(),
            lanes: InversionLanes::new(rayon::current_num_threads()),
        })
    }

    /// A model with fresh random weights (seeded) and a standard-normal latent distribution
    /// scaled like the latent initialisation: for benchmarks of network sizes that have no
    /// trained checkpoint.
    pub fn untrained(config: TrainConfig, seed: u64) -> Self {
        let device = Device::flex();
        device.seed(seed);
        let network = Spaghetti::new(&config.model, &device);
        let d = config.model.dim_z;
        let mut covariance = vec![0.0; d * d];
        for i in 0..d {
            covariance[i * d + i] = 1.0 / d as f64;
        }
        Self {
            id: format!("untrained-{seed}"),
            source: ModelSource::Folder(PathBuf::new()),
            config,
            decoder: network.decoder().compile(),
            tensor_network: None,
            network,
            latents: Vec::new(),
            shapes: Vec::new(),
            part_labels: None,
            distribution: LatentDistribution {
                mean: vec![0.0; d],
                covariance,
            },
            device: device.clone(),
            inversion_device: device,
            trainable: OnceLock::new(),
            training_sets: OnceLock::new(),
            lanes: InversionLanes::new(rayon::current_num_threads()),
        }
    }

    /// Loads the default bundled model ([`crate::bundled::DEFAULT_MODEL`]).
    pub fn bundled() -> Result<Self, CheckpointError> {
        Self::load(&ModelSource::default())
    }

    /// This model inverting and decoding on `device` (a GPU, say) instead of the CPU: on a
    /// device the decoder's CPU kernels do not run on, part sets are mixed and decoded there
    /// through burn's tensors. Part sets and generation stay on the CPU.
    pub fn with_device(mut self, device: Device) -> Self {
        self.tensor_network =
            (!decoder_op::supported(&device)).then(|| self.network.clone().to_device(&device));
        self.inversion_device = device;
        self.trainable = OnceLock::new();
        self
    }

    /// This model decoding through burn's tensors on the CPU, as it does on a GPU: how the
    /// tests check that path without one.
    #[cfg(test)]
    pub(super) fn with_tensor_decoding(mut self) -> Self {
        self.tensor_network = Some(self.network.clone());
        self
    }

    /// This model with `count` inversion lanes (at least one) instead of one per rayon thread.
    pub fn with_inversion_lanes(mut self, count: usize) -> Self {
        self.lanes = InversionLanes::new(count);
        self
    }

    /// The model identifier (SHA-256 of the weights, hex).
    pub fn id(&self) -> &str {
        &self.id
    }

    /// Where the model was loaded from.
    pub fn source(&self) -> &ModelSource {
        &self.source
    }

    /// The training config (network sizes and losses).
    pub fn config(&self) -> &TrainConfig {
        &self.config
    }

    /// The training shapes' sample files, in latent order.
    pub fn training_shapes(&self) -> &[String] {
        &self.shapes
    }

    /// Whether the training shapes' parts carry labels (`train:N` parts selectable by name).
    pub fn training_shapes_labelled(&self) -> bool {
        self.part_labels.is_some()
    }

    /// The network.
    pub fn network(&self) -> &Spaghetti {
        &self.network
    }

    pub(super) fn dim_z(&self) -> usize {
        self.config.model.dim_z
    }
}

pub(super) fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().expect("f32 tensor")
}
