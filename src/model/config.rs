//! Every size and loss weight of the network, as burn `Config`s. Presets live in `configs/` (and in the binary, `bundled::PRESETS`).

use burn::config::Config;

/// How the decomposition network f_a maps the m initial tokens to part codes.
#[derive(Config, Debug, PartialEq)]
pub enum DecompositionKind {
    /// A shared MLP with one hidden layer (the paper).
    Mlp {
        /// Hidden width (1024 in the paper).
        hidden: usize,
    },
    /// A transformer over the m tokens (the reference implementation).
    Transformer {
        /// Layers (4 in the reference).
        layers: usize,
        /// Attention heads.
        heads: usize,
    },
}

/// The whole SPAGHETTI network.
#[derive(Config, Debug, PartialEq)]
pub struct SpaghettiConfig {
    /// Shape code width (`dim_z`).
    pub dim_z: usize,
    /// Number of parts `m` (even when `symmetric`).
    pub parts: usize,
    /// Part code width (`dim_h`).
    pub dim_h: usize,
    /// Decomposition network f_a.
    pub decomposition: DecompositionKind,
    /// Mirror symmetry in x: the first m/2 Gaussians are predicted, the rest are reflections.
    #[config(default = true)]
    pub symmetric: bool,
    /// Mixing network f_b on (`false`: the no-enc ablation).
    #[config(default = true)]
    pub mixing: bool,
    /// Mixing transformer layers.
    pub mixing_layers: usize,
    /// Mixing transformer heads.
    pub mixing_heads: usize,
    /// Frequencies of the sine encoding of each (detached) Gaussian centre added to the part
    /// code before mixing (0: off). Lets the decoder read positions under augmentation.
    #[config(default = 4)]
    pub center_frequencies: usize,
    /// Query-point encoding width `d_pe` (3 raw coordinates plus `d_pe - 3` sines).
    pub d_pe: usize,
    /// Occupancy cross-attention layers `T`.
    pub occupancy_layers: usize,
    /// Occupancy attention heads.
    pub occupancy_heads: usize,
    /// Feed-forward width as a multiple of `d_pe` (2 in the reference).
    #[config(default = 2)]
    pub ffn_ratio: usize,
    /// Hidden widths of the occupancy head MLP on `concat(PE(x), x_T)`.
    pub head_hidden: Vec<usize>,
    /// Index of the head layer whose input gets the head input concatenated again
    /// (DeepSDF-style skip); `None` for no skip.
    #[config(default = "None")]
    pub head_skip: Option<usize>,
    /// SIREN frequency of the query encoding.
    #[config(default = 30.0)]
    pub pe_frequency: f64,
}

/// How the disentanglement pass picks the parts it keeps.
#[derive(Config, Copy, Debug, PartialEq, Eq)]
pub enum DisentangleSubsets {
    /// Consecutive parts by centre order along a random direction (the paper).
    Contiguous,
    /// The same over mirror pairs, for symmetric models: pairs ordered by their folded centre
    /// `(|x|, y, z)` along a random direction, and a part is kept with its twin, so the kept
    /// set is mirror-symmetric like the selections users make (both arms, all legs).
    MirrorPairs,
    /// A uniformly random subset of the parts, contiguous or not.
    Random,
}

/// Loss weights and the disentanglement pass.
#[derive(Config, Debug, PartialEq)]
pub struct LossConfig {
    /// Weight of the GMM negative log-likelihood.
    #[config(default = 0.1)]
    pub gmm_weight: f64,
    /// Weight of the latent regulariser `mean ||z_a||`.
    #[config(default = 1e-4)]
    pub latent_weight: f64,
    /// Disentanglement pass on (`false`: the no-dis ablation).
    #[config(default = true)]
    pub disentangle: bool,
    /// Fewest parts kept in the disentanglement pass.
    #[config(default = 4)]
    pub dis_min_parts: usize,
    /// One more than the most parts kept.
    #[config(default = 12)]
    pub dis_max_parts: usize,
    /// How the kept parts are chosen (`None`: [`DisentangleSubsets::Contiguous`], the paper's
    /// rule; optional so that configs written before the choice existed still load).
    #[config(default = "None")]
    pub dis_subsets: Option<DisentangleSubsets>,
    /// Fraction of each batch's occupancy points that the disentanglement pass decodes (it
    /// doubles the cost of a step at 1.0).
    #[config(default = 1.0)]
    pub dis_fraction: f64,
    /// Share of the disentanglement pass's points taken from the interior samples instead of
    /// the occupancy points (inside when their most likely Gaussian is kept, outside when it
    /// is dropped): a part decoded alone learns to fill its interior, which the full decode
    /// does not pay for. `None` is 0 (the paper's pass; optional so that older configs load).
    #[config(default = "None")]
    pub dis_interior: Option<f64>,
    /// Part-move pass: a contiguous subset of parts (chosen as the disentanglement pass
    /// chooses) moved by a random shift of up to `+/- move_shift` per axis, the points their
    /// Gaussians explain carried with them, all parts decoded. It teaches the decoder that
    /// moving some parts' Gaussians moves those parts and leaves the others. `None` or 0: off
    /// (optional, like the fraction, so that configs written before the pass still load).
    #[config(default = "None")]
    pub move_shift: Option<f64>,
    /// Fraction of each batch's occupancy points that the part-move pass decodes (`None`:
    /// 0.5): the last ones, so they differ from the disentanglement pass's while the two
    /// fractions sum to at most 1.
    #[config(default = "None")]
    pub move_fraction: Option<f64>,
    /// Stretch of the part-move pass: the moved parts are also scaled along one random axis
    /// by a factor between `1 / (1 + move_stretch)` and `1 + move_stretch` (log-uniform) about
    /// one of their centres, the points they explain mapped with them. It teaches the decoder
    /// that stretching some parts' Gaussians stretches those parts (a chair's legs, a lamp's
    /// stem), which shifts alone do not. `None` or 0: shifts only (optional, like the shift).
    #[config(default = "None")]
    pub move_stretch: Option<f64>,
    /// Part-mixing pass: each shape's parts on one side of a random direction decoded with
    /// the next shape's parts on the other side (as many parts in all as one shape has), as a
    /// swap between two shapes makes them. A point takes the value of the shape whose kept
    /// part explains it best: its own shape's label when that shape's part is kept, outside
    /// when the part it belongs to was swapped out, and no loss when the other shape's kept
    /// part explains it better. It teaches the decoder that parts keep their surface beside
    /// another shape's parts. The fraction of each shape's occupancy points it decodes (each
    /// shape's and its partner's, so twice as many queries); `None`: off (optional so that
    /// configs written before the pass still load). A symmetric model's mirror pairs stay
    /// together.
    #[config(default = "None")]
    pub mix_fraction: Option<f64>,
    /// The part-mixing pass on crossovers instead: each shape's parts but its legs decoded
    /// with its donor's legs fitted to the region of its own (parts chosen by the labels of
    /// the points they explain; the fit is a fitted swap's, `geometry::BoxFit`), against
    /// the samples of the shape built on the donor's kind of legs (`data synth --crossovers`),
    /// so that donated legs learn to meet the seat. Needs `mix_fraction` (the share of points)
    /// and the crossover samples (`train --crossovers`). `None` or false: off (optional so
    /// that configs written before it still load).
    #[config(default = "None")]
    pub mix_crossovers: Option<bool>,
    /// Random similarity augmentation: scale range `1 +/- scale`.
    #[config(default = 0.2)]
    pub augment_scale: f64,
    /// Translation range `+/- translate` per axis.
    #[config(default = 0.3)]
    pub augment_translate: f64,
    /// Random rotation about y up to this angle (radians; 0 = none).
    #[config(default = 0.0)]
    pub augment_rotate: f64,
}

impl LossConfig {
    /// Whether the part-mixing pass learns from crossovers.
    pub fn mixes_crossovers(&self) -> bool {
        self.mix_crossovers == Some(true)
    }

    /// The part-move pass's largest shift per axis, when the pass is on.
    pub fn part_move_shift(&self) -> Option<f64> {
        self.move_shift.filter(|&t| t > 0.0)
    }

    /// The share of the disentanglement pass's points taken from the interior samples.
    pub fn dis_interior_share(&self) -> f64 {
        self.dis_interior.unwrap_or(0.0)
    }

    /// The part-move pass's largest stretch, when the pass is on and stretches.
    pub fn part_move_stretch(&self) -> Option<f64> {
        self.part_move_shift()?;
        self.move_stretch.filter(|&s| s > 0.0)
    }

    /// The share of the occupancy points the part-move pass decodes.
    pub fn part_move_fraction(&self) -> f64 {
        self.move_fraction.unwrap_or(0.5)
    }
}

impl SpaghettiConfig {
    /// Checks that the sizes fit together (even part count when symmetric, widths divisible by
    /// head counts, room for the sine encoding).
    pub fn validate(&self) -> Result<(), String> {
        let mut problems = Vec::new();
        if self.symmetric && !self.parts.is_multiple_of(2) {
            problems.push(format!(
                "symmetric models need an even part count, got {}",
                self.parts
            ));
        }
        if self.d_pe <= 3 {
            problems.push(format!(
                "d_pe must exceed 3 (3 coordinates plus sines), got {}",
                self.d_pe
            ));
        }
        if self.occupancy_heads == 0 || !self.d_pe.is_multiple_of(self.occupancy_heads) {
            problems.push(format!(
                "d_pe {} is not divisible by occupancy_heads {}",
                self.d_pe, self.occupancy_heads
            ));
        }
        if self.mixing && (self.mixing_heads == 0 || !self.dim_h.is_multiple_of(self.mixing_heads))
        {
            problems.push(format!(
                "dim_h {} is not divisible by mixing_heads {}",
                self.dim_h, self.mixing_heads
            ));
        }
        if let DecompositionKind::Transformer { heads, .. } = self.decomposition
            && (heads == 0 || !self.dim_h.is_multiple_of(heads))
        {
            problems.push(format!(
                "dim_h {} is not divisible by decomposition heads {heads}",
                self.dim_h
            ));
        }
        if self.head_skip.is_some_and(|s| s >= self.head_hidden.len()) {
            problems.push("head_skip must index a hidden head layer".to_string());
        }
        if problems.is_empty() {
            Ok(())
        } else {
            Err(problems.join("; "))
        }
    }
}

/// The `tiny` preset's network with the given head skip, for unit tests of the decoder paths.
#[cfg(test)]
pub(crate) fn tiny_for_tests(head_skip: Option<usize>) -> SpaghettiConfig {
    let text = crate::bundled::preset("tiny").expect("the tiny preset is bundled");
    let mut c = serde_saphyr::from_str::<super::train::TrainConfig>(text)
        .expect("the tiny preset parses")
        .model;
    c.head_skip = head_skip;
    c
}
