//! Point sampling on, near, inside and around meshes.

use super::mesh::TriMesh;
use super::rng::SeededRng;
use glam::Vec3;

/// Area-weighted sampler of points on a mesh surface.
pub struct SurfaceSampler<'a> {
    mesh: &'a TriMesh,
    cumulative: Vec<f64>,
}

impl<'a> SurfaceSampler<'a> {
    /// Prepares the cumulative area table. The mesh must have positive area.
    pub fn new(mesh: &'a TriMesh) -> Self {
        let mut total = 0.0;
        let cumulative = (0..mesh.faces.len())
            .map(|f| {
                total += f64::from(mesh.face_area(f));
                total
            })
            .collect();
        Self { mesh, cumulative }
    }

    /// One uniformly distributed surface point and the face it lies on.
    pub fn sample(&self, rng: &mut SeededRng) -> ([f32; 3], usize) {
        let total = *self.cumulative.last().expect("mesh has faces");
        let target = rng.unit_f64() * total;
        let f = self
            .cumulative
            .partition_point(|&c| c <= target)
            .min(self.cumulative.len() - 1);
        let [a, b, c] = self.mesh.triangle(f);
        let (mut u, mut v) = (rng.unit(), rng.unit());
        if u + v > 1.0 {
            (u, v) = (1.0 - u, 1.0 - v);
        }
        ((a + (b - a) * u + (c - a) * v).to_array(), f)
    }

    /// `n` surface points.
    pub fn points(&self, n: usize, rng: &mut SeededRng) -> Vec<[f32; 3]> {
        (0..n).map(|_| self.sample(rng).0).collect()
    }
}

/// Displaces each point by isotropic Gaussian noise of standard deviation `sigma`.
pub fn perturb(points: &mut [[f32; 3]], sigma: f32, rng: &mut SeededRng) {
    for p in points {
        for c in p.iter_mut() {
            *c += sigma * rng.normal();
        }
    }
}

/// `n` points uniform in the cube `[-half, half]^3`.
pub fn uniform_cube(n: usize, half: f32, rng: &mut SeededRng) -> Vec<[f32; 3]> {
    (0..n)
        .map(|_| [0; 3].map(|_| rng.range(-half, half)))
        .collect()
}

/// `n` points uniform in the box `[lo, hi]`.
pub fn uniform_box(n: usize, lo: [f32; 3], hi: [f32; 3], rng: &mut SeededRng) -> Vec<[f32; 3]> {
    (0..n)
        .map(|_| [0, 1, 2].map(|k| rng.range(lo[k], hi[k])))
        .collect()
}

/// Rejection sampling of `n` points uniform inside a solid contained in the box `[lo, hi]`.
///
/// `inside` labels a batch of candidates; candidates are drawn in batches sized from the
/// running acceptance rate. Returns `None` when `max_candidates` draws produced fewer than `n`
/// accepted points (a solid with no measurable volume).
pub fn rejection_interior(
    n: usize,
    lo: [f32; 3],
    hi: [f32; 3],
    rng: &mut SeededRng,
    max_candidates: usize,
    mut inside: impl FnMut(&[[f32; 3]]) -> Vec<bool>,
) -> Option<Vec<[f32; 3]>> {
    let mut accepted = Vec::with_capacity(n);
    let mut drawn = 0usize;
    while accepted.len() < n {
        if drawn >= max_candidates {
            return None;
        }
        let rate = (accepted.len() as f64 + 1.0) / (drawn as f64 + 10.0);
        let want = ((n - accepted.len()) as f64 / rate * 1.2).ceil() as usize;
        let batch = want.clamp(1024, 1 << 20).min(max_candidates - drawn);
        let candidates = uniform_box(batch, lo, hi, rng);
        drawn += batch;
        let labels = inside(&candidates);
        accepted.extend(
            candidates
                .into_iter()
                .zip(labels)
                .filter(|(_, l)| *l)
                .map(|(p, _)| p),
        );
    }
    accepted.truncate(n);
    Some(accepted)
}

/// Mean of a set of points (the origin for an empty set).
pub fn centroid(points: &[[f32; 3]]) -> [f32; 3] {
    let sum = points.iter().fold(Vec3::ZERO, |s, p| s + Vec3::from(*p));
    (sum / points.len().max(1) as f32).to_array()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_square_pair() -> TriMesh {
        // Two triangles: one of area 0.5 at z = 0 and one of area 4.5 at z = 1.
        TriMesh::new(
            vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0],
                [3.0, 0.0, 1.0],
                [0.0, 3.0, 1.0],
            ],
            vec![[0, 1, 2], [3, 4, 5]],
        )
    }

    #[test]
    fn surface_samples_follow_area() {
        let m = unit_square_pair();
        let s = SurfaceSampler::new(&m);
        let mut rng = SeededRng::new(3);
        let n = 20_000;
        let upper = (0..n).filter(|_| s.sample(&mut rng).1 == 1).count();
        let frac = upper as f64 / n as f64;
        assert!(
            (frac - 0.9).abs() < 0.01,
            "fraction on the large face {frac}"
        );
        for p in s.points(100, &mut rng) {
            assert!(p[2] == 0.0 || p[2] == 1.0);
            assert!(p[0] >= 0.0 && p[1] >= 0.0 && p[0] + p[1] <= 3.0 + 1e-5);
        }
    }

    #[test]
    fn perturbation_has_the_requested_spread() {
        let mut rng = SeededRng::new(4);
        let mut pts = vec![[0.0f32; 3]; 50_000];
        perturb(&mut pts, 0.02, &mut rng);
        let var: f64 = pts.iter().map(|p| f64::from(p[0] * p[0])).sum::<f64>() / pts.len() as f64;
        assert!((var.sqrt() - 0.02).abs() < 0.0005);
    }

    #[test]
    fn rejection_sampling_stays_inside_and_is_uniform() {
        let mut rng = SeededRng::new(5);
        let inside = |pts: &[[f32; 3]]| pts.iter().map(|p| Vec3::from(*p).length() < 0.5).collect();
        let pts = rejection_interior(5000, [-1.0; 3], [1.0; 3], &mut rng, 1 << 22, inside).unwrap();
        assert_eq!(pts.len(), 5000);
        assert!(pts.iter().all(|p| Vec3::from(*p).length() < 0.5));
        // Uniform in a ball of radius r: the mean radius is 3r/4.
        let mean_r: f32 = pts.iter().map(|p| Vec3::from(*p).length()).sum::<f32>() / 5000.0;
        assert!((mean_r - 0.375).abs() < 0.01);
        let c = Vec3::from(centroid(&pts));
        assert!(c.length() < 0.02);
        let never = |pts: &[[f32; 3]]| vec![false; pts.len()];
        assert!(rejection_interior(10, [-1.0; 3], [1.0; 3], &mut rng, 10_000, never).is_none());
        let cube = uniform_cube(1000, 1.0, &mut rng);
        assert!(cube.iter().flatten().all(|c| (-1.0..1.0).contains(c)));
    }
}
