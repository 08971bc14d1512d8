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
