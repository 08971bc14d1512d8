//! How far apart two shapes are, as the paper and the works it follows measure it: Chamfer
//! distance, mesh accuracy, F-score and normal consistency between oriented surface point
//! sets (nearest neighbours through a k-d tree), and the exact earth mover's distance between
//! equal-sized point sets (an optimal assignment).

use super::mesh::TriMesh;
use super::rng::SeededRng;
use super::sampling::SurfaceSampler;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;

/// Points on a surface, each with the unit normal of the face it was drawn from.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct OrientedPoints {
    /// Positions.
    pub points: Vec<[f32; 3]>,
    /// Unit normals (zero for a degenerate face).
    pub normals: Vec<[f32; 3]>,
}

impl OrientedPoints {
    /// `n` area-uniform points on `mesh` with their face normals; empty for a mesh without
    /// area.
    pub fn sample(mesh: &TriMesh, n: usize, rng: &mut SeededRng) -> Self {
        if mesh.faces.is_empty() || mesh.area() <= 0.0 {
            return Self::default();
        }
        let sampler = SurfaceSampler::new(mesh);
        let (points, normals) = (0..n)
            .map(|_| {
                let (p, f) = sampler.sample(rng);
                (p, mesh.face_cross(f).normalize_or_zero().to_array())
            })
            .unzip();
        Self { points, normals }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True without points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

/// For each query point, its nearest point in a target set: the index and the squared
/// distance (computed in f64 from the coordinates, so it does not depend on the tree).
#[derive(Clone, Debug, PartialEq)]
pub struct Nearest {
    /// Index of the nearest target point, per query.
    pub index: Vec<usize>,
    /// Squared distance to it, per query.
    pub squared: Vec<f64>,
}

/// Squared Euclidean distance in f64.
pub fn squared_distance(a: [f32; 3], b: [f32; 3]) -> f64 {
    (0..3)
        .map(|k| (f64::from(a[k]) - f64::from(b[k])).powi(2))
        .sum()
}

/// Nearest neighbours in `targets` of every point of `queries` (parallel over queries).
/// `targets` must not be empty.
pub fn nearest(queries: &[[f32; 3]], targets: &[[f32; 3]]) -> Nearest {
    assert!(
        !targets.is_empty(),
        "nearest neighbours need a target point"
    );
    let tree: ImmutableKdTree<f32, 3> =
        ImmutableKdTree::new_from_slice(targets).expect("u32 indices for the target points");
    let index: Vec<usize> = queries
        .par_iter()
        .map(|q| {
            tree.query(q)
                .nearest_one::<SquaredEuclidean<f32>>()
                .execute()
                .item as usize
        })
        .collect();
    let squared = queries
        .iter()
        .zip(&index)
        .map(|(&q, &i)| squared_distance(q, targets[i]))
        .collect();
    Nearest { index, squared }
}

/// Surface distances of a result against a reference (both usually 30,000 points).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SurfaceDistances {
    /// Chamfer distance: the mean squared distance from the result to the reference plus the
    /// mean squared distance back (the convention of DeepSDF and the paper's Table 2).
    pub chamfer: f64,
    /// Mesh accuracy: the distance within which 90% of the result's points lie from the
    /// reference (Seitz et al., the paper's ACC).
    pub accuracy: f64,
    /// Per threshold: (threshold, precision, recall, F-score), precision being the share of
    /// result points within the threshold of the reference and recall the converse.
    pub f_scores: Vec<FScore>,
    /// Mean absolute cosine between each point's normal and its nearest neighbour's, both
    /// ways (absolute, so inconsistently oriented reference meshes are not penalised).
    pub normal_consistency: f64,
}

/// F-score at one distance threshold.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct FScore {
    /// Distance threshold.
    pub threshold: f64,
    /// Share of result points within the threshold of the reference.
    pub precision: f64,
    /// Share of reference points within the threshold of the result.
    pub recall: f64,
    /// Harmonic mean of precision and recall (0 when both are 0).
    pub f_score: f64,
}

fn mean(values: impl ExactSizeIterator<Item = f64>) -> f64 {
    let n = values.len().max(1) as f64;
    values.sum::<f64>() / n
}

/// Compares a result surface with a reference surface; both must have points.
pub fn surface_distances(
    result: &OrientedPoints,
    reference: &OrientedPoints,
    thresholds: &[f64],
) -> SurfaceDistances {
    let to_reference = nearest(&result.points, &reference.points);
    let to_result = nearest(&reference.points, &result.points);
    let chamfer =
        mean(to_reference.squared.iter().copied()) + mean(to_result.squared.iter().copied());
    let mut distances: Vec<f64> = to_reference.squared.iter().map(|d| d.sqrt()).collect();
    distances.sort_by(f64::total_cmp);
    let accuracy = distances[((distances.len() as f64 * 0.9).ceil() as usize)
        .saturating_sub(1)
        .min(distances.len() - 1)];
    let within = |n: &Nearest, t: f64| {
        n.squared.iter().filter(|&&d| d.sqrt() <= t).count() as f64 / n.squared.len() as f64
    };
    let f_scores = thresholds
        .iter()
        .map(|&threshold| {
            let precision = within(&to_reference, threshold);
            let recall = within(&to_result, threshold);
            let sum = precision + recall;
            FScore {
                threshold,
                precision,
                recall,
                f_score: if sum > 0.0 {
                    2.0 * precision * recall / sum
                } else {
                    0.0
                },
            }
        })
        .collect();
    let cosines = |from: &OrientedPoints, to: &OrientedPoints, n: &Nearest| {
        mean(from.normals.iter().zip(&n.index).map(|(a, &j)| {
            let b = to.normals[j];
            f64::from((a[0] * b[0] + a[1] * b[1] + a[2] * b[2]).abs())
        }))
    };
    let normal_consistency =
        0.5 * (cosines(result, reference, &to_reference) + cosines(reference, result, &to_result));
    SurfaceDistances {
        chamfer,
        accuracy,
        f_scores,
        normal_consistency,
    }
}

/// Chamfer distance alone (as [`SurfaceDistances::chamfer`]), for distance matrices.
pub fn chamfer(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    mean(nearest(a, b).squared.into_iter()) + mean(nearest(b, a).squared.into_iter())
}

/// The two point sets of an earth mover's distance differ in size.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
#[error("the earth mover's distance needs equal point counts, got {0} and {1}")]
pub struct UnequalSets(pub usize, pub usize);

/// Exact earth mover's distance: the mean Euclidean distance between matched points under
/// the assignment that minimises it (Jonker-Volgenant as in SciPy's
/// `linear_sum_assignment`, through the `lsap` crate). Both sets must be the same size; two
/// empty sets are 0 apart.
pub fn earth_movers(a: &[[f32; 3]], b: &[[f32; 3]]) -> Result<f64, UnequalSets> {
    Ok(optimal_assignment(a, b)?.1)
}

/// The optimal assignment behind [`earth_movers`]: `matched[i]` is the point of `b` given to
/// point `i` of `a`, with the mean distance.
pub fn optimal_assignment(
    a: &[[f32; 3]],
    b: &[[f32; 3]],
) -> Result<(Vec<usize>, f64), UnequalSets> {
    if a.len() != b.len() {
        return Err(UnequalSets(a.len(), b.len()));
    }
    if a.is_empty() {
        return Ok((Vec::new(), 0.0));
    }
    let n = a.len();
    let cost: Vec<f64> = a
        .par_iter()
        .flat_map_iter(|&p| b.iter().map(move |&q| squared_distance(p, q).sqrt()))
        .collect();
    let (rows, cols) =
        lsap::solve(n, n, &cost, false).expect("a finite square cost matrix has an assignment");
    let mut matched = vec![0; n];
    for (&r, &c) in rows.iter().zip(&cols) {
        matched[r] = c;
    }
    let total: f64 = rows.iter().zip(&cols).map(|(&r, &c)| cost[r * n + c]).sum();
    Ok((matched, total / n as f64))
}

/// How many points each measure of [`compare_meshes`] draws, and the F-score thresholds.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ComparisonOptions {
    /// Surface points per mesh for Chamfer, accuracy, F-score and normals (the paper: 30,000).
    pub surface_points: usize,
    /// Points per mesh for the earth mover's distance (the paper: 1,024).
    pub emd_points: usize,
    /// F-score distance thresholds.
    pub thresholds: Vec<f64>,
    /// Seed of the point draws (the result's and the reference's streams are derived from it).
    pub seed: u64,
}

impl Default for ComparisonOptions {
    /// The paper's counts and the two usual thresholds, 0.01 and 0.02.
    fn default() -> Self {
        Self {
            surface_points: 30_000,
            emd_points: 1024,
            thresholds: vec![0.01, 0.02],
            seed: 0,
        }
    }
}

/// A result mesh measured against a reference mesh.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct MeshComparison {
    /// Chamfer, accuracy, F-scores and normal consistency.
    pub surface: SurfaceDistances,
    /// Earth mover's distance on [`ComparisonOptions::emd_points`] points each.
    pub emd: f64,
    /// Connected pieces of the result.
    pub pieces: usize,
    /// Whether the result is closed ([`TriMesh::is_watertight`]).
    pub closed: bool,
}

/// Compares `result` with `reference` (both in the same frame, usually normalised as `data
/// prepare` normalises); `None` when either has no surface.
pub fn compare_meshes(
    result: &TriMesh,
    reference: &TriMesh,
    options: &ComparisonOptions,
) -> Option<MeshComparison> {
    let draw = |mesh: &TriMesh, stream: u64, n: usize| {
        OrientedPoints::sample(mesh, n, &mut SeededRng::derived(options.seed, stream))
    };
    let (ours, theirs) = (
        draw(result, 0, options.surface_points),
        draw(reference, 1, options.surface_points),
    );
    if ours.is_empty() || theirs.is_empty() {
        return None;
    }
    let emd = earth_movers(
        &draw(result, 2, options.emd_points).points,
        &draw(reference, 3, options.emd_points).points,
    )
    .expect("equal point counts");
    Some(MeshComparison {
        surface: surface_distances(&ours, &theirs, &options.thresholds),
        emd,
        pieces: result.component_count(),
        closed: result.is_watertight(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::mesh::cuboid;

    fn grid_points(spacing: f32) -> Vec<[f32; 3]> {
        let mut points = Vec::new();
        for i in 0..6 {
            for j in 0..6 {
                for k in 0..6 {
                    points.push([i as f32, j as f32, k as f32].map(|c| c * spacing - 0.5));
                }
            }
        }
        points
    }

    fn oriented(points: Vec<[f32; 3]>) -> OrientedPoints {
        let normals = vec![[0.0, 0.0, 1.0]; points.len()];
        OrientedPoints { points, normals }
    }

    #[test]
    fn identical_sets_are_zero_apart_and_fully_matched() {
        let a = oriented(grid_points(0.2));
        let d = surface_distances(&a, &a, &[0.01, 0.02]);
        assert_eq!(d.chamfer, 0.0);
        assert_eq!(d.accuracy, 0.0);
        assert!(d.f_scores.iter().all(|f| f.f_score == 1.0));
        assert_eq!(d.normal_consistency, 1.0);
        assert_eq!(earth_movers(&a.points, &a.points), Ok(0.0));
    }

    #[test]
    fn a_shifted_copy_gives_the_analytic_distances() {
        // Points 0.2 apart shifted by 0.03: every point's nearest neighbour is its own copy,
        // so the Chamfer distance is 2 * 0.03^2 and the optimal assignment moves every point
        // by 0.03.
        let a = grid_points(0.2);
        let shift = [0.03f32, 0.0, 0.0];
        let b: Vec<[f32; 3]> = a.iter().map(|p| [p[0] + shift[0], p[1], p[2]]).collect();
        let d = surface_distances(&oriented(a.clone()), &oriented(b.clone()), &[0.02, 0.04]);
        let exact = squared_distance(a[0], b[0]);
        // The shift rounds differently at each f32 coordinate: equal to 1e-8.
        assert!((d.chamfer - 2.0 * exact).abs() < 1e-8, "{}", d.chamfer);
        assert!((chamfer(&a, &b) - d.chamfer).abs() < 1e-15);
        assert!((d.accuracy - exact.sqrt()).abs() < 1e-6);
        assert_eq!(d.f_scores[0].f_score, 0.0);
        assert_eq!(d.f_scores[1].f_score, 1.0);
        let emd = earth_movers(&a, &b).unwrap();
        assert!((emd - exact.sqrt()).abs() < 1e-6, "{emd}");
    }

    #[test]
    fn the_assignment_matches_brute_force_on_small_sets() {
        fn permutations(n: usize) -> Vec<Vec<usize>> {
            if n == 0 {
                return vec![Vec::new()];
            }
            let mut out = Vec::new();
            for p in permutations(n - 1) {
                for at in 0..=p.len() {
                    let mut q = p.clone();
                    q.insert(at, n - 1);
                    out.push(q);
                }
            }
            out
        }
        let mut rng = SeededRng::new(3);
        for _ in 0..20 {
            let n = 1 + rng.int(0, 7) as usize;
            let a: Vec<[f32; 3]> = (0..n).map(|_| [0; 3].map(|_| rng.unit())).collect();
            let b: Vec<[f32; 3]> = (0..n).map(|_| [0; 3].map(|_| rng.unit())).collect();
            let best = permutations(n)
                .iter()
                .map(|p| {
                    (0..n)
                        .map(|i| squared_distance(a[i], b[p[i]]).sqrt())
                        .sum::<f64>()
                        / n as f64
                })
                .fold(f64::INFINITY, f64::min);
            let emd = earth_movers(&a, &b).unwrap();
            assert!((emd - best).abs() < 1e-12, "n {n}: {emd} against {best}");
        }
        assert_eq!(earth_movers(&[[0.0; 3]], &[]), Err(UnequalSets(1, 0)));
    }

    #[test]
    fn nearest_neighbours_agree_with_a_linear_scan() {
        let mut rng = SeededRng::new(5);
        let targets: Vec<[f32; 3]> = (0..500).map(|_| [0; 3].map(|_| rng.unit())).collect();
        let queries: Vec<[f32; 3]> = (0..200).map(|_| [0; 3].map(|_| rng.unit())).collect();
        let n = nearest(&queries, &targets);
        for (q, &d) in queries.iter().zip(&n.squared) {
            let best = targets
                .iter()
                .map(|&t| squared_distance(*q, t))
                .fold(f64::INFINITY, f64::min);
            assert_eq!(d, best);
        }
    }

    #[test]
    fn normals_of_sampled_points_are_their_faces_and_flips_do_not_count() {
        let square = TriMesh::new(
            vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [0.0, 1.0, 0.0],
            ],
            vec![[0, 1, 2], [0, 2, 3]],
        );
        let mut flipped = square.clone();
        for f in &mut flipped.faces {
            f.swap(1, 2);
        }
        let a = OrientedPoints::sample(&square, 400, &mut SeededRng::new(1));
        let b = OrientedPoints::sample(&flipped, 400, &mut SeededRng::new(2));
        assert!(a.normals.iter().all(|n| *n == [0.0, 0.0, 1.0]));
        assert!(b.normals.iter().all(|n| *n == [0.0, 0.0, -1.0]));
        let d = surface_distances(&a, &b, &[0.1]);
        assert!((d.normal_consistency - 1.0).abs() < 1e-12);
        assert!(d.chamfer < 0.01 && d.f_scores[0].f_score > 0.95, "{d:?}");
        assert!(OrientedPoints::sample(&TriMesh::default(), 10, &mut SeededRng::new(1)).is_empty());
    }

    #[test]
    fn a_mesh_compared_with_itself_is_zero_apart_and_a_moved_one_is_not() {
        let cube = |shift: f32| cuboid([shift - 0.5; 3], [shift + 0.5; 3]);
        let options = ComparisonOptions {
            surface_points: 3000,
            emd_points: 128,
            ..ComparisonOptions::default()
        };
        let same = compare_meshes(&cube(0.0), &cube(0.0), &options).unwrap();
        assert!(same.closed && same.pieces == 1, "{same:?}");
        // Different draws on the same surface: not zero apart, but within the square of the
        // draws' spacing (about 0.045 for 3000 points on this cube).
        assert!(same.surface.chamfer > 0.0 && same.surface.chamfer < 0.045f64.powi(2));
        // Near the cube's edges a nearest neighbour may lie on the next face.
        assert!(same.surface.normal_consistency > 0.9, "{same:?}");
        let moved = compare_meshes(&cube(0.1), &cube(0.0), &options).unwrap();
        assert!(
            moved.surface.chamfer > 5.0 * same.surface.chamfer,
            "{moved:?}"
        );
        assert!(moved.emd > same.emd);
        assert!(moved.surface.f_scores[0].f_score < same.surface.f_scores[0].f_score);
        assert!(compare_meshes(&TriMesh::default(), &cube(0.0), &options).is_none());
    }
}
