//! Training losses: occupancy BCE, GMM likelihood, the disentanglement and part-move passes
//! and the latent regulariser, with random similarity augmentation of Gaussians and queries
//! together.

use super::config::{DisentangleSubsets, LossConfig};
use super::decoder::Chunking;
use super::gaussians::{GaussianSet, Similarity};
use super::kernels::Precision;
use super::network::{Parts, Spaghetti, keep_bias};
use crate::data::samples::majority_labels;
use crate::geometry::{BoxFit, FitAxes, Gaussian, SeededRng};
use burn::tensor::{Int, Tensor, TensorData};
use std::ops::Range;

/// One training batch of `B` shapes.
#[derive(Clone, Debug)]
pub struct Batch {
    /// Interior points for the GMM loss `[B, Ni, 3]`.
    pub interior: Tensor<3>,
    /// Occupancy query points `[B, No, 3]`.
    pub points: Tensor<3>,
    /// Inside (1) or outside (0) per query point `[B, No]`.
    pub labels: Tensor<2>,
    /// The part-mixing pass's crossovers, when it runs on them.
    pub crossover: Option<CrossoverBatch>,
}

/// The crossover targets of a batch's part-mixing pass (see [`LossConfig::mix_crossovers`]).
#[derive(Clone, Debug)]
pub struct CrossoverBatch {
    /// Each shape's donor's shape code `[B, dim_z]`.
    pub donor_z: Tensor<2>,
    /// Labelled interior points of each shape, to name its parts.
    pub own_votes: LabelledPoints,
    /// Labelled interior points of each donor.
    pub donor_votes: LabelledPoints,
    /// The label of the parts the donor gives (a chair's legs).
    pub label: u8,
    /// Points of each shape's crossover `[B, n, 3]`, in the shape's frame.
    pub points: Tensor<3>,
    /// Inside (1) or outside (0) of the crossover `[B, n]`.
    pub labels: Tensor<2>,
}

/// Points `[B, k, 3]` with a part label each (row-major `[B * k]`), of `names` part names.
#[derive(Clone, Debug)]
pub struct LabelledPoints {
    /// The points.
    pub points: Tensor<3>,
    /// Their part labels.
    pub labels: Vec<u8>,
    /// How many part names there are.
    pub names: usize,
}

/// The loss terms of one step (each already weighted) and their sum.
#[derive(Clone, Debug)]
pub struct LossTerms {
    /// Occupancy BCE with logits.
    pub occupancy: Tensor<1>,
    /// Weighted GMM negative log-likelihood.
    pub gmm: Tensor<1>,
    /// Disentanglement BCE (zero when off).
    pub disentangle: Tensor<1>,
    /// Part-move BCE (zero when off).
    pub part_move: Tensor<1>,
    /// Part-mixing BCE (zero when off).
    pub mix: Tensor<1>,
    /// Weighted latent regulariser.
    pub latent: Tensor<1>,
    /// Sum of the terms.
    pub total: Tensor<1>,
}

/// Mean binary cross-entropy with logits, in the stable form
/// `max(x, 0) - x y + log(1 + exp(-|x|))`.
pub fn bce_with_logits(logits: Tensor<2>, labels: Tensor<2>) -> Tensor<1> {
    bce_terms(logits, labels).mean()
}

/// [`bce_with_logits`] with a weight per point: `sum(w bce) / sum(w)` (0 when every weight
/// is 0).
pub fn weighted_bce_with_logits(
    logits: Tensor<2>,
    labels: Tensor<2>,
    weights: Tensor<2>,
) -> Tensor<1> {
    let total = weights.clone().sum().clamp_min(1e-6);
    (bce_terms(logits, labels) * weights).sum() / total
}

/// The BCE of each logit.
fn bce_terms(logits: Tensor<2>, labels: Tensor<2>) -> Tensor<2> {
    let pos = logits.clone().clamp_min(0.0);
    let soft = logits.clone().abs().neg().exp().log1p();
    pos - logits * labels + soft
}

/// Random similarity augmentations for `b` shapes.
pub fn random_similarity(
    b: usize,
    c: &LossConfig,
    rng: &mut SeededRng,
    device: &burn::tensor::Device,
) -> Similarity {
    let parts: Vec<(f32, f32, [f32; 3])> = (0..b)
        .map(|_| {
            let angle = rng.range(-1.0, 1.0) * c.augment_rotate as f32;
            let scale = 1.0 + rng.range(-1.0, 1.0) * c.augment_scale as f32;
            let t = c.augment_translate as f32;
            (
                angle,
                scale,
                [rng.range(-t, t), rng.range(-t, t), rng.range(-t, t)],
            )
        })
        .collect();
    Similarity::from_parts(&parts, device)
}

/// Which parts the disentanglement pass keeps, chosen as `c.dis_subsets` says: `L` parts
/// (`L` uniform in `[min, max)`), consecutive by centre order along a random direction (the
/// paper), the same over mirror pairs, or at random. `mu` is `[B, m, 3]` row-major. Returns
/// `[B, m]` as 1 (kept) and 0.
pub fn disentangle_keep(
    mu: &[f32],
    b: usize,
    m: usize,
    c: &LossConfig,
    rng: &mut SeededRng,
) -> Vec<f32> {
    let mut keep = vec![0.0f32; b * m];
    for s in 0..b {
        let centres = &mu[3 * s * m..3 * (s + 1) * m];
        let kept = &mut keep[s * m..(s + 1) * m];
        let subsets = c.dis_subsets.unwrap_or(DisentangleSubsets::Contiguous);
        if subsets == DisentangleSubsets::Random {
            let (lo, hi) = part_range(c, m);
            let count = rng.int(lo as u32, hi as u32) as usize;
            let mut parts: Vec<usize> = (0..m).collect();
            for i in 0..count {
                let k = rng.int(i as u32, m as u32 - 1) as usize;
                parts.swap(i, k);
                kept[parts[i]] = 1.0;
            }
            continue;
        }
        let pairs = subsets == DisentangleSubsets::MirrorPairs;
        let groups = groups_along(random_direction(rng), centres, pairs);
        for &j in groups.iter().take(group_count(c, m, pairs, rng)).flatten() {
            kept[j] = 1.0;
        }
    }
    keep
}

/// Which parts the part-mixing pass takes: for each shape, its first groups along a random
/// direction (as many as [`disentangle_keep`] keeps), and from the next shape in the batch
/// (the last shape's is the first) its last groups along the same direction, as many parts
/// as the first shape left out. Groups are parts, or mirror pairs with
/// `pairs` (a symmetric model's, so that a mix takes both legs of a pair, as a user's swap
/// does). `mu` is `[B, m, 3]` row-major. Returns `[B, m]` masks (1 taken, 0 not) for each
/// shape's own parts and for its partner's.
pub fn mix_keep(
    mu: &[f32],
    b: usize,
    m: usize,
    pairs: bool,
    c: &LossConfig,
    rng: &mut SeededRng,
) -> (Vec<f32>, Vec<f32>) {
    let (mut own, mut partner) = (vec![0.0f32; b * m], vec![0.0f32; b * m]);
    for s in 0..b {
        let centres = |t: usize| &mu[3 * t * m..3 * (t + 1) * m];
        let dir = random_direction(rng);
        let first = groups_along(dir, centres(s), pairs);
        let last = groups_along(dir, centres((s + 1) % b), pairs);
        let count = group_count(c, m, pairs, rng);
        for &j in first.iter().take(count).flatten() {
            own[s * m + j] = 1.0;
        }
        for &j in last.iter().skip(count).flatten() {
            partner[s * m + j] = 1.0;
        }
    }
    (own, partner)
}

/// One shape's parts (centres `[m, 3]` row-major) in groups ordered by their centres along
/// `dir`: single parts, or with `pairs` each part with its mirror twin (`j` and `j + m/2`,
/// see `GaussianSet::with_mirror`), ordered by the folded centre `(|x|, y, z)`.
fn groups_along(dir: [f32; 3], centres: &[f32], pairs: bool) -> Vec<Vec<usize>> {
    let m = centres.len() / 3;
    let centre = |j: usize| &centres[3 * j..3 * j + 3];
    if !pairs {
        return order_along(dir, (0..m).map(|j| (j, centre(j))))
            .into_iter()
            .map(|j| vec![j])
            .collect();
    }
    let half = m / 2;
    let folded: Vec<[f32; 3]> = (0..half)
        .map(|j| {
            let p = centre(j);
            [p[0].abs(), p[1], p[2]]
        })
        .collect();
    order_along(dir, folded.iter().enumerate().map(|(j, p)| (j, &p[..])))
        .into_iter()
        .map(|j| vec![j, j + half])
        .collect()
}

/// The fewest and most parts (both included) a pass keeps of `m`.
fn part_range(c: &LossConfig, m: usize) -> (usize, usize) {
    let lo = c.dis_min_parts.clamp(1, m);
    (lo, c.dis_max_parts.saturating_sub(1).clamp(lo, m))
}

/// How many groups of [`groups_along`] a pass keeps: parts uniform in `[min, max)`, or for
/// pairs the pairs that cover that range.
fn group_count(c: &LossConfig, m: usize, pairs: bool, rng: &mut SeededRng) -> usize {
    let (lo, hi) = part_range(c, m);
    if pairs {
        rng.int(lo.div_ceil(2) as u32, (hi / 2).max(lo.div_ceil(2)) as u32) as usize
    } else {
        rng.int(lo as u32, hi as u32) as usize
    }
}

fn random_direction(rng: &mut SeededRng) -> [f32; 3] {
    loop {
        let d = [rng.normal(), rng.normal(), rng.normal()];
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        if n > 1e-3 {
            return d.map(|x| x / n);
        }
    }
}

/// Indices sorted by their point's projection on `dir`.
fn order_along<'a>(dir: [f32; 3], points: impl Iterator<Item = (usize, &'a [f32])>) -> Vec<usize> {
    let mut order: Vec<(f32, usize)> = points
        .map(|(j, p)| (p[0] * dir[0] + p[1] * dir[1] + p[2] * dir[2], j))
        .collect();
    order.sort_by(|a, b| a.0.total_cmp(&b.0));
    order.into_iter().map(|(_, j)| j).collect()
}

/// All loss terms for shape codes `z_a` `[B, dim_z]` on `batch`, the decoder's products at
/// `precision`.
pub fn losses(
    model: &Spaghetti,
    z_a: Tensor<2>,
    batch: &Batch,
    c: &LossConfig,
    precision: Precision,
    rng: &mut SeededRng,
) -> LossTerms {
    let device = z_a.device();
    let [b, _] = z_a.dims();
    let latent = z_a.clone().powi_scalar(2).sum_dim(1).sqrt().mean() * c.latent_weight;
    let parts = model.decompose(z_a);
    let gmm = parts
        .gaussians
        .negative_log_likelihood(batch.interior.clone())
        * c.gmm_weight;

    // The decoder must follow the Gaussians: move Gaussians and queries together.
    let sim = random_similarity(b, c, rng, &device);
    let moved = parts.gaussians.transformed(&sim);
    let points = sim.apply(batch.points.clone());
    let contextual = model.mix(parts.codes.clone(), &moved, None);
    let logits = model.occupancy(points.clone(), contextual, None, Chunking::Fixed, precision);
    let occupancy = bce_with_logits(logits, batch.labels.clone());

    let disentangle = if c.disentangle {
        let keep = part_subsets(&moved, c, rng);
        // Points whose most likely Gaussian was dropped become outside. The points are random
        // samples, so the first `dis_fraction` of them are a random subset (and so are the
        // first interior samples).
        let all = points.dims()[1];
        let n = share(all, c.dis_fraction);
        let inner =
            ((n as f64 * c.dis_interior_share()).round() as usize).min(batch.interior.dims()[1]);
        let (points, labels) = if inner == 0 {
            points_in(&points, &batch.labels, 0..n)
        } else {
            let interior = sim.apply(batch.interior.clone().narrow(1, 0, inner));
            let inside = Tensor::ones([b, inner], &device);
            if inner == n {
                (interior, inside)
            } else {
                let (points, labels) = points_in(&points, &batch.labels, 0..n - inner);
                (
                    Tensor::cat(vec![points, interior], 1),
                    Tensor::cat(vec![labels, inside], 1),
                )
            }
        };
        let owner_kept = per_point(&keep, &moved, &points);
        let labels = labels * owner_kept;
        let contextual = model.mix(parts.codes.clone(), &moved, Some(keep.clone()));
        bce_with_logits(
            model.occupancy(points, contextual, Some(keep), Chunking::Fixed, precision),
            labels,
        )
    } else {
        Tensor::zeros([1], &device)
    };
    let part_move = if let Some(t) = c.part_move_shift() {
        // Move (and stretch) some parts; the points they explain move with them and keep their
        // labels.
        let moving = part_subsets(&moved, c, rng);
        let map = PartMoves::draw(&moved, &moving, t as f32, c.part_move_stretch(), rng);
        // The last points, so they differ from the disentanglement pass's.
        let all = points.dims()[1];
        let n = share(all, c.part_move_fraction());
        let (points, labels) = points_in(&points, &batch.labels, all - n..all);
        let carried = per_point(&moving, &moved, &points).unsqueeze_dim::<3>(2);
        let contextual = model.mix(parts.codes.clone(), &map.gaussians(&moved, &moving), None);
        let query = points.clone() + carried * map.displacement(points);
        bce_with_logits(
            model.occupancy(query, contextual, None, Chunking::Fixed, precision),
            labels,
        )
    } else {
        Tensor::zeros([1], &device)
    };
    let mix = if let Some(crossover) = &batch.crossover {
        crossover_mix(model, &parts, &sim, &moved, crossover, precision)
    } else if let Some(fraction) = c.mix_fraction {
        // After the disentanglement pass's points, so they differ from them.
        let all = points.dims()[1];
        let n = share(all, fraction);
        let after = if c.disentangle {
            share(all, c.dis_fraction)
        } else {
            0
        };
        let start = after.min(all - n);
        let (points, labels) = points_in(&points, &batch.labels, start..start + n);
        part_mix(
            model,
            &parts.codes,
            &moved,
            points,
            labels,
            c,
            precision,
            rng,
        )
    } else {
        Tensor::zeros([1], &device)
    };
    let total = occupancy.clone()
        + gmm.clone()
        + disentangle.clone()
        + part_move.clone()
        + mix.clone()
        + latent.clone();
    LossTerms {
        occupancy,
        gmm,
        disentangle,
        part_move,
        mix,
        latent,
        total,
    }
}

/// The part-mixing pass (see [`LossConfig::mix_fraction`]) on each shape's `points`
/// `[B, n, 3]` and `labels` `[B, n]`: shape `s` decoded from its parts chosen by [`mix_keep`]
/// and those of its partner `(s + 1) % B`, on its own points and its partner's.
#[allow(clippy::too_many_arguments)]
fn part_mix(
    model: &Spaghetti,
    codes: &Tensor<3>,
    gaussians: &GaussianSet,
    points: Tensor<3>,
    labels: Tensor<2>,
    c: &LossConfig,
    precision: Precision,
    rng: &mut SeededRng,
) -> Tensor<1> {
    let [b, m] = gaussians.dims();
    let device = points.device();
    let next: Vec<i64> = (0..b).map(|s| ((s + 1) % b) as i64).collect();
    let next = Tensor::<1, Int>::from_data(TensorData::new(next, [b]), &device);
    let (own, partner) = mix_keep(&host(&gaussians.mu), b, m, model.symmetric(), c, rng);
    let mask = |k: Vec<f32>| Tensor::<2>::from_data(TensorData::new(k, [b, m]), &device);
    let (own, partner) = (mask(own), mask(partner));
    let partner_gaussians = gaussians.select_shapes(next.clone());
    let points = Tensor::cat(vec![points.clone(), points.select(0, next.clone())], 1);
    let labels = Tensor::cat(vec![labels.clone(), labels.select(0, next.clone())], 1);
    let (labels, weights) = mix_targets(
        gaussians,
        &partner_gaussians,
        &own,
        &partner,
        &points,
        labels,
    );
    let partner_codes = codes.clone().select(0, next);
    let logits = decode_joined(
        model,
        (codes, gaussians, own),
        (&partner_codes, &partner_gaussians, partner),
        points,
        precision,
    );
    weighted_bce_with_logits(logits, labels, weights)
}

/// The part-mixing pass on crossovers (see [`LossConfig::mix_crossovers`]): each shape's
/// parts but those labelled `crossover.label`, with its donor's parts of that label fitted to
/// the region of the parts they replace (the [`BoxFit`] a fitted swap makes), both placed by
/// the batch's similarity `sim` (`moved` are the shape's parts so placed), decoded at the
/// crossover's points. A shape or donor with no part of the label counts for nothing.
fn crossover_mix(
    model: &Spaghetti,
    parts: &Parts,
    sim: &Similarity,
    moved: &GaussianSet,
    crossover: &CrossoverBatch,
    precision: Precision,
) -> Tensor<1> {
    let [b, m] = moved.dims();
    let device = moved.mu.device();
    let donor = model.decompose(crossover.donor_z.clone());
    let pairs = model.symmetric();
    let (keep, take, counts) = crossover_masks(
        &vote_labels(&parts.gaussians, &crossover.own_votes, pairs),
        &vote_labels(&donor.gaussians, &crossover.donor_votes, pairs),
        m,
        crossover.label,
    );
    let donated = fitted_donations(&parts.gaussians, &donor.gaussians, &keep, &take);
    let mask = |k: Vec<f32>| Tensor::<2>::from_data(TensorData::new(k, [b, m]), &device);
    let n = crossover.points.dims()[1];
    let weights: Vec<f32> = counts
        .iter()
        .flat_map(|&c| std::iter::repeat_n(if c { 1.0 } else { 0.0 }, n))
        .collect();
    let logits = decode_joined(
        model,
        (&parts.codes, moved, mask(keep)),
        (&donor.codes, &donated.transformed(sim), mask(take)),
        sim.apply(crossover.points.clone()),
        precision,
    );
    weighted_bce_with_logits(
        logits,
        crossover.labels.clone(),
        Tensor::from_data(TensorData::new(weights, [b, n]), &device),
    )
}

/// The donor's `take`n Gaussians (`[B * m]` masks) mapped per shape by the [`BoxFit`] of
/// them onto the shape's Gaussians not in `keep`, the ones they replace; the others as they
/// are. Built on the host: the mixing input is detached, so no gradient is lost.
fn fitted_donations(
    own: &GaussianSet,
    donor: &GaussianSet,
    keep: &[f32],
    take: &[f32],
) -> GaussianSet {
    let [b, m] = own.dims();
    let (own, mut donated) = (on_host(own), on_host(donor));
    for s in 0..b {
        let parts = s * m..(s + 1) * m;
        let pick = |set: &[Gaussian], mask: &[f32], on: bool| -> Vec<Gaussian> {
            parts
                .clone()
                .filter(|&k| (mask[k] > 0.5) == on)
                .map(|k| set[k])
                .collect()
        };
        let fit = BoxFit::between(
            &pick(&donated, take, true),
            &pick(&own, keep, false),
            FitAxes::All,
        );
        if let Some(fit) = fit {
            for k in parts.filter(|&k| take[k] > 0.5) {
                donated[k] = fit.apply(&donated[k]);
            }
        }
    }
    on_device(&donated, [b, m], &donor.mu.device())
}

/// Which parts a crossover decodes, from the part labels of each shape and of its donor
/// (`[B * m]` each): `[B * m]` masks of the shape's parts kept (all but those labelled
/// `label`) and of the donor's taken (those labelled `label`), and per shape whether it
/// counts (both have a part of the label; otherwise there is nothing to swap).
fn crossover_masks(
    own: &[Option<u8>],
    donor: &[Option<u8>],
    m: usize,
    label: u8,
) -> (Vec<f32>, Vec<f32>, Vec<bool>) {
    let is = |l: &Option<u8>| *l == Some(label);
    let keep = own.iter().map(|l| if is(l) { 0.0 } else { 1.0 }).collect();
    let take = donor
        .iter()
        .map(|l| if is(l) { 1.0 } else { 0.0 })
        .collect();
    let counts = own
        .chunks(m)
        .zip(donor.chunks(m))
        .map(|(own, donor)| own.iter().any(is) && donor.iter().any(is))
        .collect();
    (keep, take, counts)
}

/// Each part's label by the majority of the labelled `points` it explains best
/// ([`majority_labels`], mirror twins `j`, `j + m/2` pooled with `pairs`): `[B * m]`.
fn vote_labels(gaussians: &GaussianSet, points: &LabelledPoints, pairs: bool) -> Vec<Option<u8>> {
    let [b, m] = gaussians.dims();
    let k = points.points.dims()[1];
    let owners: Tensor<3, Int> = gaussians
        .detach()
        .log_weighted_density(points.points.clone())
        .argmax(1);
    let owners: Vec<i64> = owners
        .into_data()
        .convert::<i64>()
        .try_into_vec::<i64>()
        .expect("int owners");
    let twins: Vec<usize> = (0..m).map(|j| (j + m / 2) % m).collect();
    (0..b)
        .flat_map(|s| {
            let owned = owners[s * k..(s + 1) * k]
                .iter()
                .zip(&points.labels[s * k..(s + 1) * k])
                .map(|(&o, &l)| (o as usize, l));
            majority_labels(owned, m, points.names, pairs.then_some(&twins[..]))
        })
        .collect()
}

/// Occupancy logits `[B, n]` at `points` `[B, n, 3]` of each shape's parts chosen by a `[B, m]`
/// mask, joined with its partner's parts chosen by theirs (each side its codes, Gaussians and
/// mask), mixed and decoded together as one shape.
fn decode_joined(
    model: &Spaghetti,
    (codes, gaussians, own): (&Tensor<3>, &GaussianSet, Tensor<2>),
    (partner_codes, partner_gaussians, partner): (&Tensor<3>, &GaussianSet, Tensor<2>),
    points: Tensor<3>,
    precision: Precision,
) -> Tensor<2> {
    let keep = Tensor::cat(vec![own, partner], 1);
    let codes = Tensor::cat(vec![codes.clone(), partner_codes.clone()], 1);
    let contextual = model.mix(
        codes,
        &gaussians.joined(partner_gaussians),
        Some(keep.clone()),
    );
    model.occupancy(points, contextual, Some(keep), Chunking::Fixed, precision)
}

/// Labels and weights `[B, 2n]` for the part-mixing pass's `points` `[B, 2n, 3]`, each shape's
/// own `n` then its partner's `n`, labelled `labels` in their own shapes. A point counts
/// (weight 1) when the best explaining taken part, among the shape's taken parts (`own`
/// `[B, m]` of `own_set`) and its partner's (`partner` of `partner_set`), is of the shape
/// the point came from; it is then inside when inside that shape and its most likely Gaussian
/// there is taken.
fn mix_targets(
    own_set: &GaussianSet,
    partner_set: &GaussianSet,
    own: &Tensor<2>,
    partner: &Tensor<2>,
    points: &Tensor<3>,
    labels: Tensor<2>,
) -> (Tensor<2>, Tensor<2>) {
    let [b, m] = own_set.dims();
    let n = points.dims()[1] / 2;
    let density = |set: &GaussianSet| set.detach().log_weighted_density(points.clone().detach());
    let (own_density, partner_density) = (density(own_set), density(partner_set));
    let taken = Tensor::cat(
        vec![
            at_owner(own, own_density.clone().narrow(2, 0, n)),
            at_owner(partner, partner_density.clone().narrow(2, n, n)),
        ],
        1,
    );
    let bias = |keep: &Tensor<2>| keep_bias(keep.clone()).reshape([b, m, 1]);
    let best: Tensor<3, Int> = Tensor::cat(
        vec![own_density + bias(own), partner_density + bias(partner)],
        1,
    )
    .argmax(1);
    let by_own = best.lower_elem(m as i64).float().reshape([b, 2 * n]);
    let weights = Tensor::cat(
        vec![
            by_own.clone().narrow(1, 0, n),
            by_own.narrow(1, n, n).neg() + 1.0,
        ],
        1,
    );
    (labels * taken, weights)
}

/// The part-move pass's map of each shape's moving parts, `x -> a + S (x - a) + t`: a shift
/// `t` and, when the pass stretches, a diagonal `S` about an anchor `a`.
struct PartMoves {
    /// `t` per shape.
    shift: Vec<[f32; 3]>,
    /// `S` and `a` per shape, when stretching.
    stretch: Option<Vec<([f32; 3], [f32; 3])>>,
}

impl PartMoves {
    /// Shifts up to `+/- shift` per axis; with `stretch`, a factor up to `1 + stretch` or its
    /// inverse along one random axis, about the centre of one random moving part.
    fn draw(
        gaussians: &GaussianSet,
        moving: &Tensor<2>,
        shift: f32,
        stretch: Option<f64>,
        rng: &mut SeededRng,
    ) -> Self {
        let [b, m] = gaussians.dims();
        let shift = (0..b)
            .map(|_| [(); 3].map(|()| rng.range(-shift, shift)))
            .collect();
        let stretch = stretch.map(|s| {
            let (mu, moving) = (host(&gaussians.mu), host(moving));
            let log = (1.0 + s as f32).ln();
            (0..b)
                .map(|i| {
                    let mut scale = [1.0; 3];
                    scale[rng.int(0, 2) as usize] = rng.range(-log, log).exp();
                    let parts: Vec<usize> = (0..m).filter(|&j| moving[i * m + j] > 0.5).collect();
                    let anchor = if parts.is_empty() {
                        [0.0; 3]
                    } else {
                        let k = 3 * (i * m + rng.pick(&parts));
                        [mu[k], mu[k + 1], mu[k + 2]]
                    };
                    (scale, anchor)
                })
                .collect()
        });
        Self { shift, stretch }
    }

    /// How the map displaces `points` `[B, n, 3]`: `(S - 1)(x - a) + t`, exactly `t` without
    /// a stretch.
    fn displacement(&self, points: Tensor<3>) -> Tensor<3> {
        let device = points.device();
        let shift = per_shape(&self.shift, &device);
        match &self.stretch {
            None => shift,
            Some(stretch) => {
                let less_one: Vec<_> = stretch.iter().map(|(s, _)| s.map(|s| s - 1.0)).collect();
                let anchor: Vec<_> = stretch.iter().map(|&(_, a)| a).collect();
                (points - per_shape(&anchor, &device)) * per_shape(&less_one, &device) + shift
            }
        }
    }

    /// `gaussians` with the `moving` ones mapped (their covariances `S Sigma S` re-derived on
    /// the host; the mixing input is detached, so no gradient is lost).
    fn gaussians(&self, gaussians: &GaussianSet, moving: &Tensor<2>) -> GaussianSet {
        let [b, m] = gaussians.dims();
        let Some(stretch) = &self.stretch else {
            let shift = per_shape(&self.shift, &gaussians.mu.device());
            let mut shifted = gaussians.clone();
            shifted.mu = gaussians.mu.clone() + moving.clone().reshape([b, m, 1]) * shift;
            return shifted;
        };
        let (mut all, moving) = (on_host(gaussians), host(moving));
        for (k, g) in all.iter_mut().enumerate() {
            if moving[k] < 0.5 {
                continue;
            }
            let ((scale, anchor), shift) = (stretch[k / m], self.shift[k / m]);
            let a = [
                [scale[0], 0.0, 0.0],
                [0.0, scale[1], 0.0],
                [0.0, 0.0, scale[2]],
            ];
            let t = [0, 1, 2].map(|d| anchor[d] + shift[d] - scale[d] * anchor[d]);
            *g = g.transformed(a, t);
        }
        on_device(&all, [b, m], &gaussians.mu.device())
    }
}

/// The Gaussians of a set, row-major `[B * m]`, on the host.
fn on_host(set: &GaussianSet) -> Vec<Gaussian> {
    host(&set.canonical())
        .chunks_exact(16)
        .map(|c| Gaussian::from_canonical(c.try_into().expect("16 floats")))
        .collect()
}

/// `[B * m]` host Gaussians as a set of `B` shapes of `m`.
fn on_device(
    gaussians: &[Gaussian],
    [b, m]: [usize; 2],
    device: &burn::tensor::Device,
) -> GaussianSet {
    let flat: Vec<f32> = gaussians.iter().flat_map(Gaussian::to_canonical).collect();
    GaussianSet::from_canonical(Tensor::from_data(TensorData::new(flat, [b, m, 16]), device))
}

/// One row of three per shape, `[B, 1, 3]`, to broadcast over a shape's points or parts.
fn per_shape(rows: &[[f32; 3]], device: &burn::tensor::Device) -> Tensor<3> {
    Tensor::from_data(TensorData::new(rows.concat(), [rows.len(), 1, 3]), device)
}

/// The values of a tensor, on the host.
fn host<const D: usize>(t: &Tensor<D>) -> Vec<f32> {
    t.clone()
        .into_data()
        .try_into_vec::<f32>()
        .expect("f32 values")
}

/// [`disentangle_keep`] over the centres of `gaussians`, as a `[B, m]` tensor of 1 and 0.
fn part_subsets(gaussians: &GaussianSet, c: &LossConfig, rng: &mut SeededRng) -> Tensor<2> {
    let [b, m] = gaussians.dims();
    let mu = host(&gaussians.mu);
    Tensor::from_data(
        TensorData::new(disentangle_keep(&mu, b, m, c, rng), [b, m]),
        &gaussians.mu.device(),
    )
}

/// For each of `points` `[B, n, 3]`, the value of `per_part` `[B, m]` at its most likely
/// Gaussian: `[B, n]`, with no gradient through the attribution.
fn per_point(per_part: &Tensor<2>, gaussians: &GaussianSet, points: &Tensor<3>) -> Tensor<2> {
    at_owner(
        per_part,
        gaussians
            .detach()
            .log_weighted_density(points.clone().detach()),
    )
}

/// The value of `per_part` `[B, m]` at each point's largest entry of `density` `[B, m, n]`:
/// `[B, n]`.
fn at_owner(per_part: &Tensor<2>, density: Tensor<3>) -> Tensor<2> {
    let [b, m] = per_part.dims();
    let n = density.dims()[2];
    let owner: Tensor<3, Int> = density.argmax(1);
    per_part
        .clone()
        .reshape([b, m, 1])
        .expand([b, m, n])
        .gather(1, owner)
        .reshape([b, n])
}

/// How many of `total` points a pass decoding `fraction` of them takes (at least one).
pub(super) fn share(total: usize, fraction: f64) -> usize {
    ((total as f64 * fraction).round() as usize).clamp(1, total)
}

/// The points `[B, N, 3]` and their labels `[B, N]` in `range` of the N.
fn points_in(
    points: &Tensor<3>,
    labels: &Tensor<2>,
    range: Range<usize>,
) -> (Tensor<3>, Tensor<2>) {
    let (start, len) = (range.start, range.len());
    (
        points.clone().narrow(1, start, len),
        labels.clone().narrow(1, start, len),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    #[test]
    fn bce_with_logits_matches_the_naive_formula_and_is_stable() {
        let device = Device::flex();
        let logits =
            Tensor::<1>::from_floats([-3.0, -0.5, 0.0, 0.7, 4.0, 80.0], &device).reshape([1, 6]);
        let labels =
            Tensor::<1>::from_floats([0.0, 1.0, 1.0, 0.0, 1.0, 1.0], &device).reshape([1, 6]);
        let got = bce_with_logits(logits, labels).into_scalar::<f32>();
        let naive: f32 = [
            (-3.0f32, 0.0f32),
            (-0.5, 1.0),
            (0.0, 1.0),
            (0.7, 0.0),
            (4.0, 1.0),
            (80.0, 1.0),
        ]
        .iter()
        .map(|&(x, y)| {
            let p = 1.0 / (1.0 + (-x).exp());
            -(y * p.max(1e-30).ln() + (1.0 - y) * (1.0 - p).max(1e-30).ln())
        })
        .sum::<f32>()
            / 6.0;
        assert!((got - naive).abs() < 1e-5, "{got} vs {naive}");
    }

    #[test]
    fn disentanglement_keeps_the_allowed_number_of_parts() {
        let (b, m) = (32, 16);
        for subsets in [
            DisentangleSubsets::Contiguous,
            DisentangleSubsets::MirrorPairs,
            DisentangleSubsets::Random,
        ] {
            let c = LossConfig::new().with_dis_subsets(Some(subsets));
            let mut rng = SeededRng::new(3);
            let mu: Vec<f32> = (0..b * m * 3).map(|_| rng.range(-0.5, 0.5)).collect();
            let keep = disentangle_keep(&mu, b, m, &c, &mut rng);
            let mut sizes = std::collections::BTreeSet::new();
            for s in 0..b {
                let kept = &keep[s * m..(s + 1) * m];
                let count = kept.iter().filter(|&&k| k == 1.0).count();
                assert!(
                    (c.dis_min_parts..c.dis_max_parts).contains(&count),
                    "{subsets:?}: kept {count}"
                );
                sizes.insert(count);
                if subsets == DisentangleSubsets::MirrorPairs {
                    assert!(
                        (0..m / 2).all(|j| kept[j] == kept[j + m / 2]),
                        "a part kept without its twin: {kept:?}"
                    );
                }
            }
            assert!(sizes.len() > 1, "{subsets:?}: always {sizes:?} parts");
        }
    }

    #[test]
    fn points_take_the_value_of_the_part_that_explains_them() {
        // Two round Gaussians on the x axis; the part-move pass carries the points the
        // moving one explains, so each point must pick up its nearer part's value.
        let device = Device::flex();
        let gaussian = |x: f32| {
            let mut g = vec![x, 0.0, 0.0];
            g.extend([
                1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.02, 0.02, 0.02,
            ]);
            g
        };
        let flat: Vec<f32> = [gaussian(-0.5), gaussian(0.5)].concat();
        let set = GaussianSet::from_canonical(Tensor::from_data(
            TensorData::new(flat, [1, 2, 16]),
            &device,
        ));
        let points = Tensor::<3>::from_data(
            TensorData::new(
                vec![
                    -0.45, 0.0, 0.0, 0.6, 0.1, 0.0, -0.6, 0.0, 0.1, 0.3, -0.1, 0.0,
                ],
                [1, 4, 3],
            ),
            &device,
        );
        let moving = Tensor::<2>::from_data(TensorData::new(vec![1.0f32, 0.0], [1, 2]), &device);
        let carried = per_point(&moving, &set, &points)
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        assert_eq!(carried, [1.0, 0.0, 1.0, 0.0]);
    }

    #[test]
    fn a_stretched_part_and_the_points_it_explains_map_alike() {
        // Part 0 (moving) at y = -0.5, part 1 at y = 0.5; the map doubles y about y = -0.25
        // and shifts by 0.1 in y.
        let device = Device::flex();
        let gaussian = |y: f32| {
            let mut g = vec![0.0, y, 0.0];
            g.extend([
                1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.02, 0.02, 0.02,
            ]);
            g
        };
        let set = GaussianSet::from_canonical(Tensor::from_data(
            TensorData::new([gaussian(-0.5), gaussian(0.5)].concat(), [1, 2, 16]),
            &device,
        ));
        let moving = Tensor::<2>::from_data(TensorData::new(vec![1.0f32, 0.0], [1, 2]), &device);
        let points = Tensor::<3>::from_data(
            TensorData::new(vec![0.0, -0.5, 0.0, 0.0, 0.75, 0.0], [1, 2, 3]),
            &device,
        );
        let round = |v: Vec<f32>| {
            v.iter()
                .map(|x| (x * 1e5).round() / 1e5)
                .collect::<Vec<_>>()
        };
        let shift = vec![[0.0, 0.1, 0.0]];
        let stretched = PartMoves {
            shift: shift.clone(),
            stretch: Some(vec![([1.0, 2.0, 1.0], [0.0, -0.25, 0.0])]),
        };
        let mapped = stretched.gaussians(&set, &moving);
        assert_eq!(round(host(&mapped.mu)), [0.0, -0.65, 0.0, 0.0, 0.5, 0.0]);
        assert_eq!(
            round(host(&mapped.lambda)),
            [0.02, 0.08, 0.02, 0.02, 0.02, 0.02]
        );
        // The moving part's centre lands where its Gaussian's does.
        let moved = points.clone() + stretched.displacement(points.clone());
        assert_eq!(round(host(&moved)), [0.0, -0.65, 0.0, 0.0, 1.85, 0.0]);
        // Without a stretch, every point and moving centre is shifted alike.
        let shifted = PartMoves {
            shift,
            stretch: None,
        };
        let moved = points.clone() + shifted.displacement(points);
        assert_eq!(round(host(&moved)), [0.0, -0.4, 0.0, 0.0, 0.85, 0.0]);
        let mapped = shifted.gaussians(&set, &moving);
        assert_eq!(round(host(&mapped.mu)), [0.0, -0.4, 0.0, 0.0, 0.5, 0.0]);
        assert_eq!(host(&mapped.lambda), host(&set.lambda));
    }

    #[test]
    fn the_two_passes_take_different_points_while_their_shares_fit() {
        let device = Device::flex();
        let flat: Vec<f32> = (0..30).map(|i| i as f32).collect();
        let points = Tensor::<3>::from_data(TensorData::new(flat, [1, 10, 3]), &device);
        let labels = Tensor::<2>::from_data(
            TensorData::new((0..10).map(|i| i as f32).collect::<Vec<_>>(), [1, 10]),
            &device,
        );
        let ids = |l: Tensor<2>| l.into_data().try_into_vec::<f32>().unwrap();
        // The shares `losses` takes for fractions 0.4 and 0.6 of 10 points.
        let (p, first) = points_in(&points, &labels, 0..share(10, 0.4));
        let (q, last) = points_in(&points, &labels, 10 - share(10, 0.6)..10);
        assert_eq!(ids(first), [0.0, 1.0, 2.0, 3.0]);
        assert_eq!(ids(last), [4.0, 5.0, 6.0, 7.0, 8.0, 9.0]);
        // The points travel with their labels.
        assert_eq!(p.dims(), [1, 4, 3]);
        assert_eq!(
            q.narrow(1, 0, 1).into_data().try_into_vec::<f32>().unwrap(),
            [12.0, 13.0, 14.0]
        );
        // A pass always decodes at least one point.
        assert_eq!(share(10, 0.01), 1);
    }

    #[test]
    fn the_disentanglement_pass_decodes_its_interior_share_as_inside() {
        // Every part kept and no augmentation: the pass decodes its points as the full decode
        // does, so its loss is the BCE of the first occupancy points with their labels and
        // then of the first interior points against "inside".
        let device = Device::flex();
        let config = crate::model::config::tiny_for_tests(None);
        let model = Spaghetti::new(&config, &device);
        let (b, n) = (2, 20);
        let mut rng = SeededRng::new(9);
        let mut uniform =
            |len: usize| -> Vec<f32> { (0..len).map(|_| rng.range(-0.5, 0.5)).collect() };
        let batch = Batch {
            interior: Tensor::from_data(TensorData::new(uniform(b * n * 3), [b, n, 3]), &device),
            points: Tensor::from_data(TensorData::new(uniform(b * n * 3), [b, n, 3]), &device),
            labels: Tensor::from_data(
                TensorData::new(
                    uniform(b * n)
                        .iter()
                        .map(|&v| f32::from(v > 0.0))
                        .collect::<Vec<_>>(),
                    [b, n],
                ),
                &device,
            ),
            crossover: None,
        };
        let z_a = Tensor::<2>::from_data(
            TensorData::new(uniform(b * config.dim_z), [b, config.dim_z]),
            &device,
        );
        let parts = model.decompose(z_a.clone());
        let full_decode = |points: Tensor<3>, labels: Tensor<2>| {
            let contextual = model.mix(parts.codes.clone(), &parts.gaussians, None);
            bce_with_logits(
                model.occupancy(points, contextual, None, Chunking::Fixed, Precision::F32),
                labels,
            )
            .into_scalar::<f32>()
        };
        for (share, occupancy) in [(0.0, n), (0.5, n / 2), (1.0, 0)] {
            let c = LossConfig::new()
                .with_dis_min_parts(config.parts)
                .with_dis_max_parts(config.parts + 1)
                .with_dis_fraction(1.0)
                .with_dis_interior(Some(share))
                .with_augment_scale(0.0)
                .with_augment_translate(0.0);
            let got = losses(
                &model,
                z_a.clone(),
                &batch,
                &c,
                Precision::F32,
                &mut SeededRng::new(1),
            )
            .disentangle
            .into_scalar::<f32>();
            let inner = n - occupancy;
            let inside = Tensor::ones([b, inner], &device);
            let pieces = [
                (occupancy, batch.points.clone(), batch.labels.clone()),
                (inner, batch.interior.clone(), inside),
            ];
            let (points, labels): (Vec<_>, Vec<_>) = pieces
                .into_iter()
                .filter(|(len, _, _)| *len > 0)
                .map(|(len, p, l)| (p.narrow(1, 0, len), l.narrow(1, 0, len)))
                .unzip();
            let (points, labels) = (Tensor::cat(points, 1), Tensor::cat(labels, 1));
            let want = full_decode(points, labels);
            assert!(
                (got - want).abs() < 1e-4,
                "share {share}: {got} against {want}"
            );
        }
    }

    #[test]
    fn contiguous_subsets_are_a_prefix_along_some_direction() {
        // Centres on a line: any direction orders them along it, so the kept parts are the
        // first or the last ones, never scattered.
        let (b, m) = (16, 16);
        let mu: Vec<f32> = (0..b)
            .flat_map(|_| (0..m).flat_map(|j| [j as f32 * 0.1, 0.0, 0.0]))
            .collect();
        let mut rng = SeededRng::new(5);
        let keep = disentangle_keep(&mu, b, m, &LossConfig::new(), &mut rng);
        for s in 0..b {
            let kept: Vec<bool> = keep[s * m..(s + 1) * m].iter().map(|&k| k == 1.0).collect();
            let changes = kept.windows(2).filter(|w| w[0] != w[1]).count();
            assert_eq!(changes, 1, "not one run of kept parts: {kept:?}");
        }
    }

    #[test]
    fn a_crossover_is_learnt_from_its_own_labels_and_only_where_there_is_a_swap() {
        let device = Device::flex();
        let config = crate::model::config::tiny_for_tests(None);
        let model = Spaghetti::new(&config, &device);
        let (b, n, k) = (2, 24, 64);
        let mut rng = SeededRng::new(4);
        let mut uniform =
            |len: usize| -> Vec<f32> { (0..len).map(|_| rng.range(-0.5, 0.5)).collect() };
        let tensor3 =
            |v: Vec<f32>, n: usize| Tensor::<3>::from_data(TensorData::new(v, [b, n, 3]), &device);
        let z = Tensor::<2>::from_data(
            TensorData::new(uniform(2 * b * config.dim_z), [2 * b, config.dim_z]),
            &device,
        );
        let parts = model.decompose(z.clone().narrow(0, 0, b));
        let votes = |label: u8, points: Vec<f32>| LabelledPoints {
            points: tensor3(points, k),
            labels: vec![label; b * k],
            names: 3,
        };
        let (own_points, donor_points, points) =
            (uniform(b * k * 3), uniform(b * k * 3), uniform(b * n * 3));
        let loss = |donor_label: u8, inside: f32| {
            let crossover = CrossoverBatch {
                donor_z: z.clone().narrow(0, b, b),
                own_votes: votes(2, own_points.clone()),
                donor_votes: votes(donor_label, donor_points.clone()),
                label: 2,
                points: tensor3(points.clone(), n),
                labels: Tensor::full([b, n], inside, &device),
            };
            let sim = Similarity::from_parts(&vec![(0.0, 1.0, [0.0; 3]); b], &device);
            crossover_mix(
                &model,
                &parts,
                &sim,
                &parts.gaussians,
                &crossover,
                Precision::F32,
            )
            .into_scalar::<f32>()
        };
        // Donors with no part of the label give nothing to swap in.
        assert_eq!(loss(0, 1.0), 0.0);
        // Otherwise the pass scores the decode against the crossover's own labels.
        let (inside, outside) = (loss(2, 1.0), loss(2, 0.0));
        assert!(inside.is_finite() && outside.is_finite() && inside > 0.0 && outside > 0.0);
        assert!((inside - outside).abs() > 1e-3, "{inside} {outside}");
    }

    #[test]
    fn donated_gaussians_are_fitted_onto_the_ones_they_replace_and_the_rest_stay() {
        let device = Device::flex();
        let gaussian = |mu: [f32; 3], spread: f32| Gaussian {
            mu,
            axes: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            phi: 0.0,
            lambda: [spread; 3],
        };
        let set = |gs: &[Gaussian]| {
            let flat: Vec<f32> = gs.iter().flat_map(Gaussian::to_canonical).collect();
            GaussianSet::from_canonical(Tensor::from_data(
                TensorData::new(flat, [1, 3, 16]),
                &device,
            ))
        };
        let own = [
            gaussian([0.0, 0.5, 0.0], 0.01),
            gaussian([-0.2, 0.1, 0.0], 0.004),
            gaussian([0.2, 0.1, 0.0], 0.004),
        ];
        let donor = [
            gaussian([-0.1, 0.3, 0.1], 0.004),
            gaussian([0.1, 0.3, 0.1], 0.004),
            gaussian([0.0, 0.9, 0.0], 0.02),
        ];
        // The shape keeps its first part; the donor gives its first two.
        let donated =
            fitted_donations(&set(&own), &set(&donor), &[1.0, 0.0, 0.0], &[1.0, 1.0, 0.0]);
        let mu = host(&donated.mu);
        let fit = BoxFit::between(&donor[..2], &own[1..], FitAxes::All).unwrap();
        for (j, g) in donor.iter().enumerate() {
            let want = if j < 2 { fit.apply(g).mu } else { g.mu };
            for d in 0..3 {
                assert!((mu[3 * j + d] - want[d]).abs() < 1e-5, "{mu:?}");
            }
        }
        // The donated legs stand at the height and depth of the shape's, and wider apart.
        assert!((mu[1] - 0.1).abs() < 1e-5 && mu[2].abs() < 1e-5, "{mu:?}");
        assert!(mu[0] < -0.14 && mu[3] > 0.14, "{mu:?}");
    }

    #[test]
    fn a_crossover_keeps_all_but_the_label_and_takes_only_it() {
        let legs = Some(2);
        let own = [Some(0), legs, None, legs, Some(1), Some(0)];
        let donor = [legs, Some(0), Some(1), Some(1), Some(1), None];
        let (keep, take, counts) = crossover_masks(&own, &donor, 3, 2);
        assert_eq!(keep, [1.0, 0.0, 1.0, 0.0, 1.0, 1.0]);
        assert_eq!(take, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        // The second shape's donor has no legs to give: it counts for nothing.
        assert_eq!(counts, [true, false]);
    }

    #[test]
    fn parts_are_named_by_the_points_they_explain_and_twins_share_a_name() {
        let device = Device::flex();
        // Four parts on a line; with mirror pairs (0, 2) and (1, 3).
        let centres = [
            [-0.6f32, 0.0, 0.0],
            [-0.2, 0.0, 0.0],
            [0.2, 0.0, 0.0],
            [0.6, 0.0, 0.0],
        ];
        let gaussians = GaussianSet::from_canonical(Tensor::<3>::from_data(
            TensorData::new(
                centres
                    .iter()
                    .flat_map(|c| {
                        let mut g = [0.0f32; 16];
                        g[..3].copy_from_slice(c);
                        for (i, axis) in [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
                            .iter()
                            .enumerate()
                        {
                            g[3 + 3 * i..6 + 3 * i].copy_from_slice(axis);
                        }
                        g[13..16].copy_from_slice(&[0.01, 0.01, 0.01]);
                        g
                    })
                    .collect::<Vec<_>>(),
                [1, 4, 16],
            ),
            &device,
        ));
        // Points at each centre: part 0's say 0 twice, part 1's and 2's 1, part 3's nothing
        // it can name (2 is past the names).
        let at = [(0, 0), (0, 0), (1, 1), (2, 1), (3, 2)];
        let points = LabelledPoints {
            points: Tensor::from_data(
                TensorData::new(
                    at.iter().flat_map(|&(j, _)| centres[j]).collect::<Vec<_>>(),
                    [1, at.len(), 3],
                ),
                &device,
            ),
            labels: at.iter().map(|&(_, l)| l).collect(),
            names: 2,
        };
        assert_eq!(
            vote_labels(&gaussians, &points, false),
            [Some(0), Some(1), Some(1), None]
        );
        // Twins pool their points: 0 and 2 have two 0s and a 1, 1 and 3 one 1.
        assert_eq!(
            vote_labels(&gaussians, &points, true),
            [Some(0), Some(1), Some(0), Some(1)]
        );
    }

    #[test]
    fn mixing_takes_one_side_of_each_shape_and_a_full_set_of_parts() {
        // Centres on a line, so any direction splits each shape into a prefix and a suffix.
        let (b, m) = (8, 16);
        let mu: Vec<f32> = (0..b)
            .flat_map(|s| (0..m).flat_map(move |j| [j as f32 * 0.1 + s as f32 * 0.01, 0.0, 0.0]))
            .collect();
        let c = LossConfig::new();
        for pairs in [false, true] {
            let mut rng = SeededRng::new(9);
            let (own, partner) = mix_keep(&mu, b, m, pairs, &c, &mut rng);
            for s in 0..b {
                let own = &own[s * m..(s + 1) * m];
                let partner = &partner[s * m..(s + 1) * m];
                let taken = |k: &[f32]| k.iter().filter(|&&x| x == 1.0).count();
                assert_eq!(
                    taken(own) + taken(partner),
                    m,
                    "pairs {pairs}: {own:?} {partner:?}"
                );
                assert!(taken(own) >= c.dis_min_parts, "{own:?}");
                if pairs {
                    for k in [own, partner] {
                        assert!((0..m / 2).all(|j| k[j] == k[j + m / 2]), "{k:?}");
                    }
                } else {
                    // The partner's parts are the other end of the same line: no index is
                    // taken from both when the centres are in the same order.
                    assert!(
                        (0..m).all(|j| own[j] + partner[j] == 1.0),
                        "{own:?} {partner:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_mixed_point_counts_for_the_shape_whose_taken_part_explains_it() {
        // Shape A has parts at x = -0.5 (taken) and 0.5 (swapped out); its partner B has
        // parts at x = -0.4 (not taken) and 0.6 (taken).
        let device = Device::flex();
        let set = |xs: [f32; 2]| {
            let flat: Vec<f32> = xs
                .iter()
                .flat_map(|&x| {
                    let mut g = vec![x, 0.0, 0.0];
                    g.extend([
                        1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.02, 0.02, 0.02,
                    ]);
                    g
                })
                .collect();
            GaussianSet::from_canonical(Tensor::from_data(
                TensorData::new(flat, [1, 2, 16]),
                &device,
            ))
        };
        let (a, b) = (set([-0.5, 0.5]), set([-0.4, 0.6]));
        let mask =
            |k: [f32; 2]| Tensor::<2>::from_data(TensorData::new(k.to_vec(), [1, 2]), &device);
        // A's points: in its taken part; in its swapped-out part, nearest B's taken part;
        // between, nearest its own swapped-out part but best explained (of the taken parts)
        // by its own. Then B's: in its taken part; in its dropped part, nearest A's taken part.
        let xs = [-0.5f32, 0.62, 0.02, 0.6, -0.45];
        let points = Tensor::<3>::from_data(
            TensorData::new(
                xs.iter().flat_map(|&x| [x, 0.0, 0.0]).collect::<Vec<_>>(),
                [1, 5, 3],
            ),
            &device,
        );
        let labels = Tensor::<2>::from_data(TensorData::new(vec![1.0f32; 5], [1, 5]), &device);
        // Two own points and two partner points are needed for the halves; pad A's side.
        let points = Tensor::cat(
            vec![points.clone().narrow(1, 0, 3), points.narrow(1, 2, 3)],
            1,
        );
        let labels = Tensor::cat(
            vec![labels.clone().narrow(1, 0, 3), labels.narrow(1, 2, 3)],
            1,
        );
        let (labels, weights) = mix_targets(
            &a,
            &b,
            &mask([1.0, 0.0]),
            &mask([0.0, 1.0]),
            &points,
            labels,
        );
        let v = |t: Tensor<2>| t.into_data().try_into_vec::<f32>().unwrap();
        // A: inside its taken part (counts, inside); in its swapped-out part where B's taken
        // part explains it better (no loss); at 0.02, A's swapped-out part is its owner and A's
        // taken part explains it better than B's (counts, outside).
        // B (0.02, 0.6, -0.45): at 0.02 A's taken part is the better explanation (no loss); in
        // its taken part (counts, inside); in its dropped part, nearest A's taken (no loss).
        assert_eq!(v(weights), [1.0, 0.0, 1.0, 0.0, 1.0, 0.0]);
        assert_eq!(v(labels), [1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
    }
}
