//! Comparisons with peer implementations run in the project's venv (`tools/setup-peers`):
//! scikit-image's marching cubes and libigl's fast winding number on the same inputs.

use spaghetti::geometry::{GridSpec, SeededRng, WindingNumberTree, marching_cubes, sampling};
use spaghetti::peers;

fn torus(n: u32) -> (GridSpec, Vec<f32>) {
    let grid = GridSpec::cube(n, 1.0);
    let values = grid.sample(|[x, y, z]| {
        let q = ((x * x + z * z).sqrt() - 0.5, y);
        0.22 - (q.0 * q.0 + q.1 * q.1).sqrt()
    });
    (grid, values)
}

#[test]
fn marching_cubes_matches_scikit_image() {
    for (grid, values) in [torus(64), peers::bumpy_sphere(80)] {
        let ours = marching_cubes(&values, &grid, 0.0);
        let peer =
            peers::skimage_marching_cubes(&grid, &values, 0.0, 1).expect("scikit-image runs");
        assert_eq!(
            ours.positions.len(),
            peer.vertices,
            "one vertex per crossed grid edge in both"
        );
        assert_eq!(ours.faces.len(), peer.faces);
        let rel = (ours.area() / peer.area - 1.0).abs();
        assert!(
            rel < 1e-4,
            "area {} vs scikit-image {}",
            ours.area(),
            peer.area
        );
    }
}

#[test]
fn winding_numbers_match_libigl() {
    let mesh = peers::bumpy_sphere_mesh(48);
    let mut rng = SeededRng::new(9);
    let mut points = sampling::uniform_cube(3000, 1.0, &mut rng);
    let mut near = sampling::SurfaceSampler::new(&mesh).points(3000, &mut rng);
    sampling::perturb(&mut near, 0.01, &mut rng);
    points.extend(near);
    let ours = WindingNumberTree::new(&mesh).winding_numbers(&points);
    let (_, igl) = peers::igl_winding_numbers(&mesh, &points, 1).expect("libigl runs");
    assert_eq!(igl.len(), points.len());
    let worst = ours
        .iter()
        .zip(&igl)
        .map(|(a, b)| (f64::from(*a) - b).abs())
        .fold(0.0, f64::max);
    assert!(worst < 1e-2, "largest difference from libigl {worst}");
}

/// Our surface distances, and SciPy's and trimesh's on the same points and mesh.
fn compare_with_scipy(
    result: &spaghetti::geometry::TriMesh,
    reference: &spaghetti::geometry::TriMesh,
) -> (
    spaghetti::geometry::SurfaceDistances,
    f64,
    peers::PeerDistances,
) {
    use spaghetti::geometry::{OrientedPoints, earth_movers, surface_distances};
    let thresholds = [0.01, 0.02, 0.05];
    let ours_points = OrientedPoints::sample(result, 3000, &mut SeededRng::new(1));
    let theirs_points = OrientedPoints::sample(reference, 3000, &mut SeededRng::new(2));
    let (ea, eb) = (&ours_points.points[..256], &theirs_points.points[..256]);
    let ours = surface_distances(&ours_points, &theirs_points, &thresholds);
    let emd = earth_movers(ea, eb).unwrap();
    let peer =
        peers::scipy_surface_distances(&ours_points, &theirs_points, (ea, eb), result, &thresholds)
            .expect("SciPy and trimesh run");
    (ours, emd, peer)
}

#[test]
fn surface_distances_match_scipy_and_trimesh() {
    let reference = peers::bumpy_sphere_mesh(40);
    let mut moved = reference.clone();
    for p in &mut moved.positions {
        *p = [p[0] * 1.05 + 0.01, p[1], p[2] - 0.02];
    }
    // A second piece: a small copy off to the side, so pieces count 2.
    let mut two_pieces = moved.clone();
    let mut small = reference.clone();
    for p in &mut small.positions {
        *p = [p[0] * 0.2 + 0.8, p[1] * 0.2, p[2] * 0.2];
    }
    two_pieces.append(&small);
    // Open: the upper half's faces removed.
    let mut open = moved.clone();
    open.faces
        .retain(|f| f.iter().all(|&v| open_below(&moved, v)));
    for (result, pieces, closed) in [(&moved, 1, true), (&two_pieces, 2, true), (&open, 1, false)] {
        let (ours, emd, peer) = compare_with_scipy(result, &reference);
        let rel = |a: f64, b: f64| (a - b).abs() / b.abs().max(1e-12);
        assert!(
            rel(ours.chamfer, peer.chamfer) < 1e-9,
            "{} {}",
            ours.chamfer,
            peer.chamfer
        );
        assert!(rel(ours.accuracy, peer.accuracy) < 1e-9);
        assert_eq!(ours.f_scores.len(), peer.f_scores.len());
        for (f, p) in ours.f_scores.iter().zip(&peer.f_scores) {
            // Shares of equal counts; NumPy's mean may round the last bit differently.
            let o = [f.threshold, f.precision, f.recall, f.f_score];
            assert!(
                o.iter().zip(p).all(|(a, b)| (a - b).abs() < 1e-12),
                "{o:?} against {p:?}"
            );
        }
        assert!((ours.normal_consistency - peer.normal_consistency).abs() < 1e-6);
        assert!(
            rel(emd, peer.emd) < 1e-9,
            "EMD {emd} against SciPy {}",
            peer.emd
        );
        assert_eq!((result.component_count(), peer.pieces), (pieces, pieces));
        assert_eq!((result.is_watertight(), peer.closed), (closed, closed));
    }
}

fn open_below(mesh: &spaghetti::geometry::TriMesh, v: u32) -> bool {
    mesh.positions[v as usize][1] < 0.2
}
