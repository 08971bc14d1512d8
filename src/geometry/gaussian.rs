//! Part Gaussians in the canonical 16-float layout of the design notes.
//!
//! Layout: `[mu(3), P row-major(9), phi(1), lambda(3)]`, with `Sigma = P^T diag(lambda) P`: the
//! rows of `P` are the principal axes and `lambda` the variances along them.

use glam::{Mat3, Vec3};

/// Smallest variance the projection can produce (`lambda = raw^2 + LAMBDA_FLOOR`).
pub const LAMBDA_FLOOR: f32 = 1e-4;

/// An anisotropic 3D Gaussian with a mixture logit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gaussian {
    /// Centre.
    pub mu: [f32; 3],
    /// Orthonormal principal axes, one per row.
    pub axes: [[f32; 3]; 3],
    /// Mixture logit; mixture weights are `softmax(phi)` over a shape's parts.
    pub phi: f32,
    /// Variance along each axis.
    pub lambda: [f32; 3],
}

impl Gaussian {
    /// Number of floats in the canonical layout.
    pub const FLOATS: usize = 16;

    /// Builds a Gaussian from the raw projection output: `u1 u2 u3` (9), `lambda_raw` (3), `mu`
    /// (3), `phi` (1). The vectors are Gram-Schmidt orthonormalised into the rows of `P` (no
    /// determinant fix, as in the reference) and `lambda = lambda_raw^2 + 1e-4`.
    pub fn from_raw(raw: &[f32; 16]) -> Self {
        let u = |i: usize| Vec3::new(raw[3 * i], raw[3 * i + 1], raw[3 * i + 2]);
        let p1 = u(0).normalize_or(Vec3::X);
        let p2 = (u(1) - p1 * p1.dot(u(1))).normalize_or(p1.any_orthonormal_vector());
        let p3 = (u(2) - p1 * p1.dot(u(2)) - p2 * p2.dot(u(2))).normalize_or(p1.cross(p2));
        let lambda = [9, 10, 11].map(|i| raw[i] * raw[i] + LAMBDA_FLOOR);
        Self {
            mu: [raw[12], raw[13], raw[14]],
            axes: [p1.to_array(), p2.to_array(), p3.to_array()],
            phi: raw[15],
            lambda,
        }
    }

    /// The canonical flattened form `[mu, P row-major, phi, lambda]`.
    pub fn to_canonical(&self) -> [f32; 16] {
        let mut out = [0.0; 16];
        out[..3].copy_from_slice(&self.mu);
        for (r, row) in self.axes.iter().enumerate() {
            out[3 + 3 * r..6 + 3 * r].copy_from_slice(row);
        }
        out[12] = self.phi;
        out[13..].copy_from_slice(&self.lambda);
        out
    }

    /// Reads the canonical flattened form.
    pub fn from_canonical(v: &[f32; 16]) -> Self {
        let row = |r: usize| [v[3 + 3 * r], v[4 + 3 * r], v[5 + 3 * r]];
        Self {
            mu: [v[0], v[1], v[2]],
            axes: [row(0), row(1), row(2)],
            phi: v[12],
            lambda: [v[13], v[14], v[15]],
        }
    }

    fn p(&self) -> Mat3 {
        // glam is column-major: the transpose of P has the axes as columns.
        Mat3::from_cols_array_2d(&self.axes).transpose()
    }

    /// `Sigma = P^T diag(lambda) P`, row-major.
    pub fn covariance(&self) -> [[f32; 3]; 3] {
        let p = self.p();
        let sigma = p.transpose() * Mat3::from_diagonal(Vec3::from(self.lambda)) * p;
        sigma.transpose().to_cols_array_2d()
    }

    /// `Sigma^-1 = P^T diag(1/lambda) P`, row-major.
    pub fn inverse_covariance(&self) -> [[f32; 3]; 3] {
        let p = self.p();
        let inv = p.transpose() * Mat3::from_diagonal(Vec3::from(self.lambda).recip()) * p;
        inv.transpose().to_cols_array_2d()
    }

    /// Log density `log N(x | mu, Sigma)` (without the mixture weight).
    pub fn log_density(&self, x: [f32; 3]) -> f32 {
        let d = Vec3::from(x) - Vec3::from(self.mu);
        let local = self.p() * d;
        let maha: f32 = (0..3).map(|i| local[i] * local[i] / self.lambda[i]).sum();
        let log_det: f32 = self.lambda.iter().map(|l| l.ln()).sum();
        -0.5 * (maha + log_det + 3.0 * (std::f32::consts::TAU).ln())
    }

    /// The Gaussian of the pushed-forward distribution under `x -> A x + t` (`A` row-major,
    /// invertible). Axes and variances are re-derived from `A Sigma A^T`, so any affine map works,
    /// including non-uniform scales.
    pub fn transformed(&self, a: [[f32; 3]; 3], t: [f32; 3]) -> Self {
        let am = Mat3::from_cols_array_2d(&a).transpose();
        let mu = am * Vec3::from(self.mu) + Vec3::from(t);
        let sigma = am * Mat3::from_cols_array_2d(&self.covariance()).transpose() * am.transpose();
        let (values, vectors) = symmetric_eigen(sigma.transpose().to_cols_array_2d());
        // Give each old axis the unused eigenvector closest to its image, with the same sign, so
        // a small edit keeps the meaning of "axis 0".
        let mut used = [false; 3];
        let mut axes = [[0.0; 3]; 3];
        let mut lambda = [0.0; 3];
        for (slot, row) in self.axes.iter().enumerate() {
            let image = (am * Vec3::from(*row)).normalize_or_zero();
            let dot = |k: usize| Vec3::from(vectors[k]).dot(image);
            let best = (0..3)
                .filter(|&k| !used[k])
                .max_by(|&i, &j| dot(i).abs().total_cmp(&dot(j).abs()))
                .expect("an unused eigenvector remains");
            used[best] = true;
            axes[slot] = (Vec3::from(vectors[best]) * dot(best).signum()).to_array();
            lambda[slot] = values[best].max(LAMBDA_FLOOR);
        }
        Self {
            mu: mu.to_array(),
            axes,
            phi: self.phi,
            lambda,
        }
    }

    /// Reflection under `x -> -x`: `mu.x` negated and the first column of `P` negated.
    pub fn mirrored_x(&self) -> Self {
        let mut g = *self;
        g.mu[0] = -g.mu[0];
        for row in &mut g.axes {
            row[0] = -row[0];
        }
        g
    }
}

/// Which world axes a [`BoxFit`] fits; along the others the parts stay as they are. Named
/// `box` and `height` in recipes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FitAxes {
    /// All three: the box onto the box.
    #[serde(rename = "box")]
    All,
    /// Height (y) only: a donor's legs reach the base's seat and floor at their own footprint.
    Height,
}

impl FitAxes {
    fn fits(self, axis: usize) -> bool {
        self == FitAxes::All || axis == 1
    }
}

/// The per-axis map `x -> scale * x + shift` that takes the box one group of Gaussians fills
/// onto the box another fills (along the chosen [`FitAxes`]): how donated parts are fitted to the region of the parts they
/// replace (a donor's legs to the seat and floor of the chair they go under). A group's box
/// spans its centres +- `sqrt(3)` standard deviations along each world axis, the half-width of
/// a uniform slab of that spread; scales stay within `[1 / MAX_SCALE, MAX_SCALE]`, the boxes'
/// centres meeting.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoxFit {
    /// Factor per world axis.
    pub scale: [f32; 3],
    /// Translation after the scale.
    pub shift: [f32; 3],
}

impl BoxFit {
    /// Largest factor a fit scales by, either way: past it the donated parts are no longer
    /// the donor's.
    pub const MAX_SCALE: f32 = 2.0;

    /// The fit of `from` onto `onto` along `axes`; `None` when either group is empty.
    pub fn between(from: &[Gaussian], onto: &[Gaussian], axes: FitAxes) -> Option<Self> {
        let (from, onto) = (Self::extent(from)?, Self::extent(onto)?);
        let mut fit = Self {
            scale: [1.0; 3],
            shift: [0.0; 3],
        };
        for d in (0..3).filter(|&d| axes.fits(d)) {
            let width = |(lo, hi): ([f32; 3], [f32; 3])| (hi[d] - lo[d]).max(1e-6);
            let centre = |(lo, hi): ([f32; 3], [f32; 3])| 0.5 * (lo[d] + hi[d]);
            fit.scale[d] =
                (width(onto) / width(from)).clamp(1.0 / Self::MAX_SCALE, Self::MAX_SCALE);
            fit.shift[d] = centre(onto) - fit.scale[d] * centre(from);
        }
        Some(fit)
    }

    /// The box (lowest and highest corner) `gaussians` fill; `None` for none.
    fn extent(gaussians: &[Gaussian]) -> Option<([f32; 3], [f32; 3])> {
        let half = 3f32.sqrt();
        gaussians.iter().fold(None, |bounds, g| {
            let sigma = g.covariance();
            let (mut lo, mut hi) = bounds.unwrap_or(([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]));
            for d in 0..3 {
                let reach = half * sigma[d][d].max(0.0).sqrt();
                lo[d] = lo[d].min(g.mu[d] - reach);
                hi[d] = hi[d].max(g.mu[d] + reach);
            }
            Some((lo, hi))
        })
    }

    /// `g` under the fit.
    pub fn apply(&self, g: &Gaussian) -> Gaussian {
        let [x, y, z] = self.scale;
        g.transformed([[x, 0.0, 0.0], [0.0, y, 0.0], [0.0, 0.0, z]], self.shift)
    }
}

/// Mean log-likelihood of `points` under the mixture of `gaussians` with weights
/// `softmax(phi)`; negative infinity for an empty mixture.
pub fn mixture_log_likelihood(gaussians: &[Gaussian], points: &[[f32; 3]]) -> f64 {
    if gaussians.is_empty() {
        return f64::NEG_INFINITY;
    }
    let max_phi = gaussians
        .iter()
        .map(|g| g.phi)
        .fold(f32::NEG_INFINITY, f32::max);
    let log_total = max_phi
        + gaussians
            .iter()
            .map(|g| (g.phi - max_phi).exp())
            .sum::<f32>()
            .ln();
    // Per component: centre, axes, inverse variances and every constant of its log term.
    let terms: Vec<(Vec3, [Vec3; 3], Vec3, f32)> = gaussians
        .iter()
        .map(|g| {
            let log_det: f32 = g.lambda.iter().map(|l| l.ln()).sum();
            let constant = g.phi - log_total - 0.5 * (log_det + 3.0 * std::f32::consts::TAU.ln());
            (
                Vec3::from(g.mu),
                g.axes.map(Vec3::from),
                Vec3::from(g.lambda).recip(),
                constant,
            )
        })
        .collect();
    let mut logs = vec![0.0f32; terms.len()];
    let sum: f64 = points
        .iter()
        .map(|&x| {
            for (log, (mu, axes, inverse, constant)) in logs.iter_mut().zip(&terms) {
                let d = Vec3::from(x) - *mu;
                let local = Vec3::new(axes[0].dot(d), axes[1].dot(d), axes[2].dot(d));
                *log = constant - 0.5 * (local * local).dot(*inverse);
            }
            let max = logs.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            f64::from(max + logs.iter().map(|l| (l - max).exp()).sum::<f32>().ln())
        })
        .sum();
    sum / points.len().max(1) as f64
}

/// Eigen-decomposition of a symmetric 3x3 matrix by cyclic Jacobi rotations: eigenvalues and
/// unit eigenvectors (`vectors[k]` belongs to `values[k]`).
pub fn symmetric_eigen(m: [[f32; 3]; 3]) -> ([f32; 3], [[f32; 3]; 3]) {
    let mut a = m.map(|r| r.map(f64::from));
    let mut v = [[1.0f64, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _sweep in 0..32 {
        let off = a[0][1].powi(2) + a[0][2].powi(2) + a[1][2].powi(2);
        if off < 1e-30 {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if a[p][q].abs() < 1e-300 {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            for row in &mut a {
                let (akp, akq) = (row[p], row[q]);
                row[p] = c * akp - s * akq;
                row[q] = s * akp + c * akq;
            }
            let (rp, rq) = (a[p], a[q]);
            a[p] = std::array::from_fn(|k| c * rp[k] - s * rq[k]);
            a[q] = std::array::from_fn(|k| s * rp[k] + c * rq[k]);
            for row in &mut v {
                let (vp, vq) = (row[p], row[q]);
                row[p] = c * vp - s * vq;
                row[q] = s * vp + c * vq;
            }
        }
    }
    let values = [a[0][0] as f32, a[1][1] as f32, a[2][2] as f32];
    let vectors = [0, 1, 2].map(|k| [v[0][k] as f32, v[1][k] as f32, v[2][k] as f32]);
    (values, vectors)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Gaussian {
        let raw = [
            0.9, 0.3, 0.1, -0.2, 1.0, 0.4, 0.3, 0.2, 1.1, 0.3, 0.2, 0.1, 0.1, -0.2, 0.3, 0.5,
        ];
        Gaussian::from_raw(&raw)
    }

    fn mat(m: [[f32; 3]; 3]) -> Mat3 {
        Mat3::from_cols_array_2d(&m).transpose()
    }

    #[test]
    fn raw_projection_gives_orthonormal_axes_and_floored_variances() {
        let g = sample();
        let p = mat(g.axes);
        assert!((p * p.transpose()).abs_diff_eq(Mat3::IDENTITY, 1e-5));
        assert!((g.lambda[0] - (0.09 + 1e-4)).abs() < 1e-7);
        assert_eq!(Gaussian::from_canonical(&g.to_canonical()), g);
        assert_eq!(g.to_canonical()[..3], [0.1, -0.2, 0.3]);
    }

    #[test]
    fn a_box_fit_takes_one_group_onto_the_other_and_keeps_its_scales_bounded() {
        let slab = |mu: [f32; 3], lambda: [f32; 3]| Gaussian {
            mu,
            axes: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            phi: 0.0,
            lambda,
        };
        // Two legs of a short, narrow chair onto two legs of a tall, wide one.
        let from = [
            slab([-0.1, 0.15, 0.0], [1e-4, 0.0075, 1e-4]),
            slab([0.1, 0.15, 0.0], [1e-4, 0.0075, 1e-4]),
        ];
        let onto = [
            slab([-0.2, 0.2, 0.1], [1e-4, 0.0133, 1e-4]),
            slab([0.2, 0.2, 0.1], [1e-4, 0.0133, 1e-4]),
        ];
        let fit = BoxFit::between(&from, &onto, FitAxes::All).unwrap();
        let fitted: Vec<Gaussian> = from.iter().map(|g| fit.apply(g)).collect();
        let (lo, hi) = BoxFit::extent(&fitted).unwrap();
        let (want_lo, want_hi) = BoxFit::extent(&onto).unwrap();
        for d in 0..3 {
            assert!((lo[d] - want_lo[d]).abs() < 1e-3, "{lo:?} {want_lo:?}");
            assert!((hi[d] - want_hi[d]).abs() < 1e-3, "{hi:?} {want_hi:?}");
        }
        // A group four times as deep is only halved, about the box's centre.
        let deep = [slab([0.0, 0.3, 0.1], [1e-4, 1e-4, 16e-4])];
        let fit = BoxFit::between(&deep, &onto[..1], FitAxes::All).unwrap();
        assert_eq!(fit.scale[2], 1.0 / BoxFit::MAX_SCALE);
        assert!((fit.apply(&deep[0]).mu[2] - 0.1).abs() < 1e-6);
        assert_eq!(BoxFit::between(&[], &onto, FitAxes::All), None);
        // In height only, the footprint stays.
        let fit = BoxFit::between(&from, &onto, FitAxes::Height).unwrap();
        assert_eq!(
            (fit.scale[0], fit.shift[0], fit.scale[2], fit.shift[2]),
            (1.0, 0.0, 1.0, 0.0)
        );
        assert!((fit.apply(&from[0]).mu[1] - 0.2).abs() < 1e-4);
    }

    #[test]
    fn covariance_and_inverse_are_inverse() {
        let g = sample();
        let prod = mat(g.covariance()) * mat(g.inverse_covariance());
        assert!(prod.abs_diff_eq(Mat3::IDENTITY, 1e-3));
    }

    #[test]
    fn log_density_integrates_to_one() {
        let g = Gaussian {
            mu: [0.1, 0.0, -0.1],
            axes: sample().axes,
            phi: 0.0,
            lambda: [0.02, 0.01, 0.005],
        };
        // Riemann sum over a box that holds all the mass.
        let n = 80;
        let h = 1.2 / n as f32;
        let mut total = 0.0f64;
        for i in 0..n {
            for j in 0..n {
                for k in 0..n {
                    let x = [
                        -0.6 + (i as f32 + 0.5) * h,
                        -0.6 + (j as f32 + 0.5) * h,
                        -0.6 + (k as f32 + 0.5) * h,
                    ];
                    total += f64::from(g.log_density(x).exp()) * f64::from(h * h * h);
                }
            }
        }
        assert!((total - 1.0).abs() < 0.01, "integral {total}");
    }

    #[test]
    fn mixture_log_likelihood_weighs_components_by_softmax_phi() {
        let a = sample();
        let b = Gaussian {
            mu: [0.5, 0.5, 0.5],
            ..sample()
        };
        let points = [[0.1, -0.2, 0.3], [0.4, 0.6, 0.5], [0.0, 0.0, 0.0]];
        let alone: f64 = points
            .iter()
            .map(|&x| f64::from(a.log_density(x)))
            .sum::<f64>()
            / 3.0;
        // Two copies of one Gaussian are that Gaussian; a far-down-weighted twin changes nothing.
        assert!((mixture_log_likelihood(&[a, a], &points) - alone).abs() < 1e-5);
        let faint = Gaussian { phi: -40.0, ..b };
        assert!((mixture_log_likelihood(&[a, faint], &points) - alone).abs() < 1e-5);
        // Equal weights: log(0.5 p_a + 0.5 p_b), point by point.
        let mixed: f64 = points
            .iter()
            .map(|&x| {
                let p = 0.5 * f64::from(a.log_density(x)).exp()
                    + 0.5 * f64::from(b.log_density(x)).exp();
                p.ln()
            })
            .sum::<f64>()
            / 3.0;
        assert!((mixture_log_likelihood(&[a, b], &points) - mixed).abs() < 1e-4);
        assert_eq!(mixture_log_likelihood(&[], &points), f64::NEG_INFINITY);
    }

    #[test]
    fn affine_transform_matches_pushforward_covariance() {
        let g = sample();
        let a = [[1.5, 0.2, 0.0], [0.0, 0.7, 0.1], [0.3, 0.0, 1.2]];
        let t = [0.5, -0.1, 0.2];
        let h = g.transformed(a, t);
        let am = mat(a);
        let expected = am * mat(g.covariance()) * am.transpose();
        assert!(mat(h.covariance()).abs_diff_eq(expected, 1e-4));
        let mu = am * Vec3::from(g.mu) + Vec3::from(t);
        assert!(Vec3::from(h.mu).abs_diff_eq(mu, 1e-6));
        let p = mat(h.axes);
        assert!((p * p.transpose()).abs_diff_eq(Mat3::IDENTITY, 1e-4));
        // A pure rotation keeps the variances in their slots.
        let r = glam::Mat3::from_rotation_z(0.3);
        let rot = g.transformed(r.transpose().to_cols_array_2d(), [0.0; 3]);
        for k in 0..3 {
            assert!((rot.lambda[k] - g.lambda[k]).abs() < 1e-5);
        }
    }

    #[test]
    fn mirror_reflects_density() {
        let g = sample();
        let m = g.mirrored_x();
        let x = [0.2, 0.1, 0.25];
        assert!((g.log_density(x) - m.log_density([-x[0], x[1], x[2]])).abs() < 1e-4);
        assert_eq!(m.mirrored_x(), g);
    }
}
