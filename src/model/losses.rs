//! Training losses: occupancy BCE, GMM likelihood, the disentanglement and part-move passes
//! and the latent regulariser, with random similarity augmentation of Gaussians and queries
//! together.

use super::config::{DisentangleSubsets, LossConfig};
use super::decoder::Chunking;
use super::gaussians::{GaussianSet, Similarity};
use super::kernels::Precision;
use super::network::Spaghetti;
use crate::geometry::{Gaussian, SeededRng};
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
    /// Weighted latent regulariser.
    pub latent: Tensor<1>,
    /// Sum of the terms.
    pub total: Tensor<1>,
}

/// Mean binary cross-entropy with logits, in the stable form
/// `max(x, 0) - x y + log(1 + exp(-|x|))`.
pub fn bce_with_logits(logits: Tensor<2>, labels: Tensor<2>) -> Tensor<1> {
    let pos = logits.clone().clamp_min(0.0);
    let soft = logits.clone().abs().neg().exp().log1p();
    (pos - logits * labels + soft).mean()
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
    let lo = c.dis_min_parts.clamp(1, m);
    let hi = c.dis_max_parts.saturating_sub(1).clamp(lo, m);
    for s in 0..b {
        let centre = |j: usize| &mu[3 * (s * m + j)..3 * (s * m + j) + 3];
        let kept = &mut keep[s * m..(s + 1) * m];
        match c.dis_subsets.unwrap_or(DisentangleSubsets::Contiguous) {
            DisentangleSubsets::Contiguous => {
                let dir = random_direction(rng);
                let order = order_along(dir, (0..m).map(|j| (j, centre(j))));
                let count = rng.int(lo as u32, hi as u32) as usize;
                for &j in order.iter().take(count) {
                    kept[j] = 1.0;
                }
            }
            DisentangleSubsets::MirrorPairs => {
                // Part j's twin is j + m/2 (see `GaussianSet::with_mirror`).
                let half = m / 2;
                let dir = random_direction(rng);
                let folded: Vec<[f32; 3]> = (0..half)
                    .map(|j| {
                        let p = centre(j);
                        [p[0].abs(), p[1], p[2]]
                    })
                    .collect();
                let order = order_along(dir, folded.iter().enumerate().map(|(j, p)| (j, &p[..])));
                let pairs = rng.int(lo.div_ceil(2) as u32, (hi / 2).max(lo.div_ceil(2)) as u32);
                for &j in order.iter().take(pairs as usize) {
                    kept[j] = 1.0;
                    kept[j + half] = 1.0;
                }
            }
            DisentangleSubsets::Random => {
                let count = rng.int(lo as u32, hi as u32) as usize;
                let mut parts: Vec<usize> = (0..m).collect();
                for i in 0..count {
                    let k = rng.int(i as u32, m as u32 - 1) as usize;
                    parts.swap(i, k);
                    kept[parts[i]] = 1.0;
                }
            }
        }
    }
    keep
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
        let contextual = model.mix(parts.codes, &map.gaussians(&moved, &moving), None);
        let query = points.clone() + carried * map.displacement(points);
        bce_with_logits(
            model.occupancy(query, contextual, None, Chunking::Fixed, precision),
            labels,
        )
    } else {
        Tensor::zeros([1], &device)
    };
    let total =
        occupancy.clone() + gmm.clone() + disentangle.clone() + part_move.clone() + latent.clone();
    LossTerms {
        occupancy,
        gmm,
        disentangle,
        part_move,
        latent,
        total,
    }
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
        let (mut flat, moving) = (host(&gaussians.canonical()), host(moving));
        for (k, canonical) in flat.chunks_exact_mut(16).enumerate() {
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
            let g =
                Gaussian::from_canonical(&<[f32; 16]>::try_from(&*canonical).expect("16 floats"));
            canonical.copy_from_slice(&g.transformed(a, t).to_canonical());
        }
        GaussianSet::from_canonical(Tensor::from_data(
            TensorData::new(flat, [b, m, 16]),
            &gaussians.mu.device(),
        ))
    }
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
    let [b, m] = per_part.dims();
    let n = points.dims()[1];
    let owner: Tensor<3, Int> = gaussians
        .detach()
        .log_weighted_density(points.clone().detach())
        .argmax(1);
    per_part
        .clone()
        .reshape([b, m, 1])
        .expand([b, m, n])
        .gather(1, owner)
        .reshape([b, n])
}

/// How many of `total` points a pass decoding `fraction` of them takes (at least one).
fn share(total: usize, fraction: f64) -> usize {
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
}
