//! `spaghetti bench ...`: our kernels side by side with their peers, in one run, printing
//! ratios (greater than 1 means we are faster).

use anyhow::Result;
use clap::Subcommand;
use spaghetti::geometry::{SeededRng, WindingNumberTree, marching_cubes, sampling};
use spaghetti::peers;
use std::time::Instant;

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Fast winding number against libigl's `fast_winding_number` on a ~31k-face mesh.
    Winding {
        /// Query points (uniform in the cube and near the surface, half each).
        #[arg(long, default_value_t = 200_000)]
        queries: usize,
        /// Repeats; the best time of each side counts.
        #[arg(long, default_value_t = 3)]
        repeats: u32,
    },
    /// Edit-to-mesh at 256^3: coarse-to-fine extraction against dense evaluation, for a trained
    /// model and the paper preset's sizes.
    Extract(super::bench_extract::ExtractArgs),
    /// Inversion of procedural chairs: seconds per shape and IoU against exact occupancy.
    Invert(super::bench_invert::InvertArgs),
    /// The network against its PyTorch peer: decoder inference and a training step.
    Network(super::bench_network::NetworkArgs),
    /// The job system's cost: mesh exports direct, as jobs one at a time, and concurrently.
    Jobs(super::bench_jobs::JobsArgs),
    /// Worker processes on one store: the claim rate of trivial jobs (SQLite, PostgreSQL with
    /// `--postgres`), and inversion jobs/s and CPU use with one worker process and with two.
    Workers(super::bench_workers::WorkersArgs),
    /// The studio editor's round trip through HTTP (coarse while dragging, 256^3 on release):
    /// p50 and p95, against the same edits on the model directly.
    Studio(super::bench_studio::StudioArgs),
    /// The daemon under load and kill -9: thousands of submissions, the process killed and
    /// restarted during them; lost, doubled and leftover work, and the store around a prune.
    Soak(super::bench_soak::SoakArgs),
    /// Shape distances (Chamfer, accuracy, F-score, normal consistency, EMD) against SciPy's
    /// k-d tree and `linear_sum_assignment` on the same points: agreement and speed.
    Metrics {
        /// Surface points per shape (the paper's 30,000).
        #[arg(long, default_value_t = 30_000)]
        points: usize,
        /// Points per shape for the earth mover's distance (the paper's 1,024).
        #[arg(long, default_value_t = 1024)]
        emd_points: usize,
        /// Repeats of ours; the best time counts.
        #[arg(long, default_value_t = 3)]
        repeats: u32,
    },
    /// Marching cubes against scikit-image's `marching_cubes`.
    Mcubes {
        /// Grid resolutions to run.
        #[arg(long, value_delimiter = ',', default_values_t = [128u32, 256])]
        sizes: Vec<u32>,
        /// Repeats; the best time of each side counts.
        #[arg(long, default_value_t = 3)]
        repeats: u32,
    },
}

fn best_of<T>(repeats: u32, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut best = f64::INFINITY;
    let mut out = None;
    for _ in 0..repeats.max(1) {
        let t = Instant::now();
        let r = f();
        best = best.min(t.elapsed().as_secs_f64());
        out = Some(r);
    }
    (best, out.expect("at least one run"))
}

pub fn run(command: BenchCommand) -> Result<()> {
    eprintln!("threads: {} (rayon)", rayon::current_num_threads());
    match command {
        BenchCommand::Winding { queries, repeats } => {
            let mesh = peers::bumpy_sphere_mesh(104);
            let mut rng = SeededRng::new(1);
            let mut points = sampling::uniform_cube(queries / 2, 1.0, &mut rng);
            let mut near =
                sampling::SurfaceSampler::new(&mesh).points(queries - queries / 2, &mut rng);
            sampling::perturb(&mut near, 0.02, &mut rng);
            points.extend(near);
            let (ours_s, ours) = best_of(repeats, || {
                WindingNumberTree::new(&mesh).winding_numbers(&points)
            });
            let tree = WindingNumberTree::new(&mesh);
            let (query_s, _) = best_of(repeats, || tree.winding_numbers(&points));
            let (igl_s, igl) = peers::igl_winding_numbers(&mesh, &points, repeats)?;
            let max_diff = ours
                .iter()
                .zip(&igl)
                .map(|(a, b)| (f64::from(*a) - b).abs())
                .fold(0.0, f64::max);
            let label_agree = ours
                .iter()
                .zip(&igl)
                .filter(|(a, b)| (**a > 0.5) == (**b > 0.5))
                .count() as f64
                / points.len() as f64;
            println!(
                "fast winding number: {} faces, {} queries",
                mesh.faces.len(),
                points.len()
            );
            println!(
                "  ours (build + query) {:>9.4} s  {:>12.0} queries/s",
                ours_s,
                points.len() as f64 / ours_s
            );
            println!(
                "  ours (query only)    {:>9.4} s  {:>12.0} queries/s",
                query_s,
                points.len() as f64 / query_s
            );
            println!(
                "  libigl               {:>9.4} s  {:>12.0} queries/s",
                igl_s,
                points.len() as f64 / igl_s
            );
            println!("  ratio ours/libigl (speed): {:.2}x", igl_s / ours_s);
            println!(
                "  max |w_ours - w_igl| = {max_diff:.2e}; inside labels agree on {:.4}%",
                100.0 * label_agree
            );
        }
        BenchCommand::Metrics {
            points,
            emd_points,
            repeats,
        } => metrics(points, emd_points, repeats)?,
        BenchCommand::Extract(a) => super::bench_extract::run(a)?,
        BenchCommand::Invert(a) => super::bench_invert::run(a)?,
        BenchCommand::Network(a) => super::bench_network::run(a)?,
        BenchCommand::Jobs(a) => super::bench_jobs::run(a)?,
        BenchCommand::Soak(a) => super::bench_soak::run(a)?,
        BenchCommand::Workers(a) => super::bench_workers::run(a)?,
        BenchCommand::Studio(a) => super::bench_studio::run(a)?,
        BenchCommand::Mcubes { sizes, repeats } => {
            for n in sizes {
                let (grid, values) = peers::bumpy_sphere(n);
                let (ours_s, mesh) = best_of(repeats, || marching_cubes(&values, &grid, 0.0));
                let peer = peers::skimage_marching_cubes(&grid, &values, 0.0, repeats)?;
                println!("marching cubes {n}^3:");
                println!(
                    "  ours          {:>8.4} s  {:>8} vertices {:>8} faces  area {:.5}",
                    ours_s,
                    mesh.positions.len(),
                    mesh.faces.len(),
                    mesh.area()
                );
                println!(
                    "  scikit-image  {:>8.4} s  {:>8} vertices {:>8} faces  area {:.5}",
                    peer.seconds, peer.vertices, peer.faces, peer.area
                );
                println!(
                    "  ratio ours/scikit-image (speed): {:.2}x; watertight: {}",
                    peer.seconds / ours_s,
                    mesh.is_watertight()
                );
            }
        }
    }
    Ok(())
}

fn metrics(points: usize, emd_points: usize, repeats: u32) -> Result<()> {
    use spaghetti::geometry::{OrientedPoints, earth_movers, surface_distances};
    anyhow::ensure!(
        emd_points <= points && emd_points > 0,
        "--emd-points: between 1 and --points"
    );
    let reference = peers::bumpy_sphere_mesh(104);
    let mut result = reference.clone();
    for p in &mut result.positions {
        *p = [p[0] * 1.03 + 0.005, p[1], p[2] - 0.01];
    }
    let a = OrientedPoints::sample(&result, points, &mut SeededRng::new(1));
    let b = OrientedPoints::sample(&reference, points, &mut SeededRng::new(2));
    let (ea, eb) = (&a.points[..emd_points], &b.points[..emd_points]);
    let thresholds = [0.01, 0.02];
    let (ours_s, (ours, emd)) = best_of(repeats, || {
        (
            surface_distances(&a, &b, &thresholds),
            earth_movers(ea, eb).expect("equal sizes"),
        )
    });
    let peer = peers::scipy_surface_distances(&a, &b, (ea, eb), &result, &thresholds)?;
    println!(
        "shape distances: {points} surface points per side, EMD on {emd_points}, bumpy sphere moved"
    );
    let rel = |x: f64, y: f64| (x - y).abs() / y.abs().max(1e-300);
    println!(
        "  Chamfer x1e3   ours {:.6}  SciPy {:.6}  relative difference {:.1e}",
        1e3 * ours.chamfer,
        1e3 * peer.chamfer,
        rel(ours.chamfer, peer.chamfer)
    );
    println!(
        "  accuracy x1e3  ours {:.6}  SciPy {:.6}  relative difference {:.1e}",
        1e3 * ours.accuracy,
        1e3 * peer.accuracy,
        rel(ours.accuracy, peer.accuracy)
    );
    for (f, p) in ours.f_scores.iter().zip(&peer.f_scores) {
        println!(
            "  F@{}        ours {:.6}  SciPy {:.6}",
            f.threshold, f.f_score, p[3]
        );
    }
    println!(
        "  normals        ours {:.6}  SciPy {:.6}",
        ours.normal_consistency, peer.normal_consistency
    );
    println!(
        "  EMD x1e3       ours {:.6}  SciPy {:.6}  relative difference {:.1e}",
        1e3 * emd,
        1e3 * peer.emd,
        rel(emd, peer.emd)
    );
    println!(
        "  seconds        ours {ours_s:.4}  SciPy {:.4}  ratio ours/SciPy (speed): {:.2}x",
        peer.seconds,
        peer.seconds / ours_s
    );
    Ok(())
}
