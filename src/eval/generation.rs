//! `eval generation`: shapes the model generates against a reference set of meshes, with the
//! measures of the paper's Table 3 (after Achlioptas et al. 2018 and PointFlow): JSD of the
//! voxel occupancy distributions, and MMD, COV and 1-NNA with both the Chamfer and the earth
//! mover's distance between surface point clouds.

use super::EvalError;
use crate::edit::{Coloring, ShapeModel};
use crate::geometry::{OrientedPoints, RefineOptions, SeededRng, TriMesh, chamfer, earth_movers};
use crate::mesh_io::read_mesh;
use rayon::prelude::*;
use std::path::PathBuf;
use std::time::Instant;

/// What `eval generation` samples and how finely.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct GenerationEvalOptions {
    /// Shapes generated (the paper: 1,000).
    pub count: usize,
    /// Seed of the latent samples and of the point draws.
    pub seed: u64,
    /// Surface points per shape for the Chamfer distance and JSD (the paper: 2,048).
    pub points: usize,
    /// Points per shape for the earth mover's distance (a prefix of the same draw).
    pub emd_points: usize,
    /// Voxels per axis of the JSD grid over `[-1, 1]^3` (PointFlow's 28).
    pub jsd_resolution: usize,
    /// Cells per axis of the generated meshes.
    pub resolution: u32,
}

impl Default for GenerationEvalOptions {
    /// Sized for a few minutes on 2 CPU cores.
    fn default() -> Self {
        Self {
            count: 32,
            seed: 0,
            points: 2048,
            emd_points: 512,
            jsd_resolution: 28,
            resolution: 128,
        }
    }
}

/// MMD, COV and 1-NNA under one distance.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct SetMeasures {
    /// Minimum matching distance: the mean over reference shapes of the distance to the
    /// closest generated shape.
    pub mmd: f64,
    /// Coverage: the share of reference shapes that are the closest reference of at least
    /// one generated shape.
    pub cov: f64,
    /// 1-nearest-neighbour accuracy: the share of shapes of both sets whose nearest other
    /// shape is in their own set (0.5 is ideal).
    pub nna: f64,
}

/// The whole evaluation, in the paper's units where it prints them scaled.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct GenerationReport {
    /// The model's id.
    pub model: String,
    /// Options used.
    pub options: GenerationEvalOptions,
    /// Reference meshes used.
    pub references: Vec<PathBuf>,
    /// Reference meshes that could not be read, with the reason.
    pub skipped: Vec<(PathBuf, String)>,
    /// Jensen-Shannon divergence (base 2) x 1e2.
    pub jsd_x1e2: f64,
    /// Under the Chamfer distance (MMD x 1e3).
    pub cd: SetMeasures,
    /// Under the earth mover's distance (MMD x 1e2).
    pub emd: SetMeasures,
    /// Generated shapes that decoded to nothing (they count as clouds at the origin).
    pub empty: usize,
    /// Wall-clock seconds.
    pub seconds: f64,
}

/// MMD, COV and 1-NNA from the three distance matrices (row-major): generated x reference
/// (`ab`, `a` rows), generated x generated (`aa`) and reference x reference (`bb`). Both sets
/// must have shapes; a shape's own entry on the diagonal is never its nearest neighbour.
pub fn set_measures(ab: &[f64], aa: &[f64], bb: &[f64], a: usize, b: usize) -> SetMeasures {
    let mmd = (0..b)
        .map(|j| (0..a).map(|i| ab[i * b + j]).fold(f64::INFINITY, f64::min))
        .sum::<f64>()
        / b as f64;
    let mut covered = vec![false; b];
    for i in 0..a {
        let row = &ab[i * b..(i + 1) * b];
        let best = (0..b).min_by(|&x, &y| row[x].total_cmp(&row[y]));
        if let Some(j) = best {
            covered[j] = true;
        }
    }
    let cov = covered.iter().filter(|&&c| c).count() as f64 / b as f64;
    let nearest_other =
        |own: &[f64], n: usize, k: usize, cross: &dyn Fn(usize) -> f64, m: usize| {
            let same = (0..n)
                .filter(|&x| x != k)
                .map(|x| own[k * n + x])
                .fold(f64::INFINITY, f64::min);
            let other = (0..m).map(cross).fold(f64::INFINITY, f64::min);
            same < other
        };
    let correct_a = (0..a)
        .filter(|&i| nearest_other(aa, a, i, &|j| ab[i * b + j], b))
        .count();
    let correct_b = (0..b)
        .filter(|&j| nearest_other(bb, b, j, &|i| ab[i * b + j], a))
        .count();
    SetMeasures {
        mmd,
        cov,
        nna: (correct_a + correct_b) as f64 / (a + b) as f64,
    }
}

/// Points per voxel of a `resolution^3` grid over `[-1, 1]^3`, summed over clouds (points
/// outside the cube go to the nearest boundary voxel).
pub fn voxel_counts(clouds: &[Vec<[f32; 3]>], resolution: usize) -> Vec<f64> {
    let mut counts = vec![0.0; resolution.pow(3)];
    let cell = |c: f32| {
        (((c + 1.0) * 0.5 * resolution as f32).floor() as i64).clamp(0, resolution as i64 - 1)
            as usize
    };
    for p in clouds.iter().flatten() {
        let [x, y, z] = p.map(cell);
        counts[(x * resolution + y) * resolution + z] += 1.0;
    }
    counts
}

/// Jensen-Shannon divergence in bits between two histograms (each normalised to sum 1).
pub fn jensen_shannon(p: &[f64], q: &[f64]) -> f64 {
    let (sp, sq) = (p.iter().sum::<f64>(), q.iter().sum::<f64>());
    let entropy = |h: &mut dyn Iterator<Item = f64>| {
        -h.filter(|&x| x > 0.0).map(|x| x * x.log2()).sum::<f64>()
    };
    let m = entropy(&mut p.iter().zip(q).map(|(a, b)| 0.5 * (a / sp + b / sq)));
    let ep = entropy(&mut p.iter().map(|a| a / sp));
    let eq = entropy(&mut q.iter().map(|b| b / sq));
    (m - 0.5 * (ep + eq)).max(0.0)
}

/// A distance between two point clouds.
type CloudDistance<'a> = dyn Fn(&[[f32; 3]], &[[f32; 3]]) -> f64 + Sync + 'a;

/// Distance matrix between two lists of clouds (row-major, `a.len()` rows), in parallel.
fn distances(a: &[Vec<[f32; 3]>], b: &[Vec<[f32; 3]>], d: &CloudDistance<'_>) -> Vec<f64> {
    (0..a.len() * b.len())
        .into_par_iter()
        .map(|k| d(&a[k / b.len()], &b[k % b.len()]))
        .collect()
}

/// Surface points of a mesh, or `n` points at the origin for an empty one.
fn cloud(mesh: &TriMesh, n: usize, seed: u64, stream: u64) -> Vec<[f32; 3]> {
    let points = OrientedPoints::sample(mesh, n, &mut SeededRng::derived(seed, stream)).points;
    if points.is_empty() {
        vec![[0.0; 3]; n]
    } else {
        points
    }
}

/// Generates `options.count` shapes and measures them against the meshes in `references`
/// (normalised as `data prepare` normalises). References that cannot be read are skipped
/// and listed; `progress` hears about each stage.
pub fn evaluate_generation(
    model: &ShapeModel,
    references: &[PathBuf],
    options: &GenerationEvalOptions,
    mut progress: impl FnMut(&str),
) -> Result<GenerationReport, EvalError> {
    if options.count < 2 {
        return Err(EvalError::Options(
            "count: at least 2 generated shapes (1-NNA needs a nearest other shape)".into(),
        ));
    }
    if options.points == 0 || options.emd_points == 0 || options.emd_points > options.points {
        return Err(EvalError::Options(format!(
            "points {} and emd points {}: both at least 1, emd points at most points",
            options.points, options.emd_points
        )));
    }
    if !(1..=256).contains(&options.jsd_resolution) {
        return Err(EvalError::Options(format!(
            "jsd resolution {}: between 1 and 256 voxels per axis",
            options.jsd_resolution
        )));
    }
    let refine = RefineOptions {
        resolution: options.resolution,
        ..RefineOptions::default()
    };
    refine.check().map_err(crate::edit::EditError::from)?;
    let start = Instant::now();
    let mut used = Vec::new();
    let mut skipped = Vec::new();
    let mut reference_clouds = Vec::new();
    for (k, path) in references.iter().enumerate() {
        match read_mesh(path) {
            Ok(mut mesh) if mesh.area() > 0.0 => {
                mesh.normalize(0.9);
                reference_clouds.push(cloud(
                    &mesh,
                    options.points,
                    options.seed,
                    (1 << 32) | k as u64,
                ));
                used.push(path.clone());
            }
            Ok(_) => skipped.push((path.clone(), "the mesh has no surface area".into())),
            Err(e) => skipped.push((path.clone(), e.to_string())),
        }
    }
    if reference_clouds.len() < 2 {
        return Err(EvalError::Options(format!(
            "reference: at least 2 readable meshes, found {}",
            reference_clouds.len()
        )));
    }
    progress("generating");
    let mut generated = Vec::with_capacity(options.count);
    let mut empty = 0;
    for (k, set) in model
        .generate(options.count, options.seed)
        .iter()
        .enumerate()
    {
        let (mesh, _) = model.mesh(&model.prepare(set)?, &refine, Coloring::None)?;
        empty += usize::from(mesh.faces.is_empty());
        generated.push(cloud(&mesh, options.points, options.seed, k as u64));
    }
    progress("Chamfer distances");
    let (a, b) = (generated.len(), reference_clouds.len());
    let cd = |x: &[[f32; 3]], y: &[[f32; 3]]| chamfer(x, y);
    let cd = set_measures(
        &distances(&generated, &reference_clouds, &cd),
        &distances(&generated, &generated, &cd),
        &distances(&reference_clouds, &reference_clouds, &cd),
        a,
        b,
    );
    progress("earth mover's distances");
    let n = options.emd_points;
    let emd = |x: &[[f32; 3]], y: &[[f32; 3]]| earth_movers(&x[..n], &y[..n]).expect("equal sizes");
    let emd = set_measures(
        &distances(&generated, &reference_clouds, &emd),
        &distances(&generated, &generated, &emd),
        &distances(&reference_clouds, &reference_clouds, &emd),
        a,
        b,
    );
    let jsd = jensen_shannon(
        &voxel_counts(&generated, options.jsd_resolution),
        &voxel_counts(&reference_clouds, options.jsd_resolution),
    );
    Ok(GenerationReport {
        model: model.id().to_string(),
        options: options.clone(),
        references: used,
        skipped,
        jsd_x1e2: 1e2 * jsd,
        cd: SetMeasures {
            mmd: 1e3 * cd.mmd,
            ..cd
        },
        emd: SetMeasures {
            mmd: 1e2 * emd.mmd,
            ..emd
        },
        empty,
        seconds: start.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Distance matrices of points on a line, |x - y|.
    fn matrices(a: &[f64], b: &[f64]) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let m = |x: &[f64], y: &[f64]| {
            x.iter()
                .flat_map(|p| y.iter().map(move |q| (p - q).abs()))
                .collect::<Vec<_>>()
        };
        (m(a, b), m(a, a), m(b, b))
    }

    #[test]
    fn measures_of_interleaved_and_separated_sets() {
        // Interleaved: each shape's nearest other is in the other set, every reference is
        // someone's nearest, and each reference is 0.1 from a generated shape.
        let a = [0.0, 1.0, 2.0, 3.0];
        let b = [0.1, 1.1, 2.1, 3.1];
        let (ab, aa, bb) = matrices(&a, &b);
        let m = set_measures(&ab, &aa, &bb, 4, 4);
        assert!((m.mmd - 0.1).abs() < 1e-12, "{m:?}");
        assert_eq!(m.cov, 1.0);
        assert_eq!(m.nna, 0.0);
        // Far apart: all generated shapes are nearest the first reference, 1-NNA is perfect
        // separation.
        let b = [10.0, 11.0, 12.0, 13.0];
        let (ab, aa, bb) = matrices(&a, &b);
        let m = set_measures(&ab, &aa, &bb, 4, 4);
        assert_eq!(m.cov, 0.25);
        assert_eq!(m.nna, 1.0);
        assert!((m.mmd - (7.0 + 8.0 + 9.0 + 10.0) / 4.0).abs() < 1e-12);
    }

    #[test]
    fn jsd_is_zero_for_equal_and_one_bit_for_disjoint_histograms() {
        assert_eq!(jensen_shannon(&[1.0, 2.0, 3.0], &[2.0, 4.0, 6.0]), 0.0);
        assert!((jensen_shannon(&[1.0, 0.0], &[0.0, 5.0]) - 1.0).abs() < 1e-12);
        let counts = voxel_counts(
            &[vec![
                [-1.0, -1.0, -1.0],
                [0.99, 0.99, 0.99],
                [5.0, -0.5, -0.5],
            ]],
            2,
        );
        assert_eq!(counts[0], 1.0);
        assert_eq!(counts[7], 1.0);
        assert_eq!(counts[4], 1.0);
        assert_eq!(counts.iter().sum::<f64>(), 3.0);
    }
}
