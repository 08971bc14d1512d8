//! Batched part Gaussians as tensors: the projection from raw network output, mirror
//! symmetry, similarity transforms and the mixture log-likelihood.

use crate::geometry::gaussian::LAMBDA_FLOOR;
use burn::tensor::activation::log_softmax;
use burn::tensor::{Int, Tensor, TensorData};

/// `m` Gaussians for each of `B` shapes.
#[derive(Clone, Debug)]
pub struct GaussianSet {
    /// Centres `[B, m, 3]`.
    pub mu: Tensor<3>,
    /// Principal axes as rows `[B, m, 3, 3]`.
    pub axes: Tensor<4>,
    /// Variances along the axes `[B, m, 3]`.
    pub lambda: Tensor<3>,
    /// Mixture logits `[B, m]`.
    pub phi: Tensor<2>,
}

fn normalize(v: Tensor<3>) -> Tensor<3> {
    let norm = v.clone().powi_scalar(2).sum_dim(2).sqrt().clamp_min(1e-8);
    v / norm
}

fn dot(a: Tensor<3>, b: Tensor<3>) -> Tensor<3> {
    (a * b).sum_dim(2)
}

impl GaussianSet {
    /// Projects raw outputs `[B, m, 16]` (`u1 u2 u3`, `lambda_raw`, `mu`, `phi`): Gram-Schmidt
    /// rows of `P`, `lambda = lambda_raw^2 + 1e-4`.
    pub fn from_raw(raw: Tensor<3>) -> Self {
        let [b, m, _] = raw.dims();
        let part = |start: usize, len: usize| raw.clone().narrow(2, start, len);
        let (u1, u2, u3) = (part(0, 3), part(3, 3), part(6, 3));
        let p1 = normalize(u1);
        let p2 = normalize(u2.clone() - p1.clone() * dot(p1.clone(), u2));
        let p3 = normalize(
            u3.clone()
                - p1.clone() * dot(p1.clone(), u3.clone())
                - p2.clone() * dot(p2.clone(), u3),
        );
        let axes = Tensor::stack::<4>(vec![p1, p2, p3], 2);
        let lambda = part(9, 3).powi_scalar(2) + LAMBDA_FLOOR;
        let mu = part(12, 3);
        let phi = part(15, 1).reshape([b, m]);
        Self {
            mu,
            axes,
            lambda,
            phi,
        }
    }

    /// Gaussians from the canonical flattened form `[B, m, 16]` (see [`GaussianSet::canonical`]).
    pub fn from_canonical(flat: Tensor<3>) -> Self {
        let [b, m, _] = flat.dims();
        let part = |start: usize, len: usize| flat.clone().narrow(2, start, len);
        Self {
            mu: part(0, 3),
            axes: part(3, 9).reshape([b, m, 3, 3]),
            phi: part(12, 1).reshape([b, m]),
            lambda: part(13, 3),
        }
    }

    /// Number of shapes and parts.
    pub fn dims(&self) -> [usize; 2] {
        let [b, m, _] = self.mu.dims();
        [b, m]
    }

    /// Appends the reflections under `x -> -x` (`mu.x` and the first column of `P` negated).
    pub fn with_mirror(self) -> Self {
        let device = self.mu.device();
        let flip3 = Tensor::<1>::from_floats([-1.0, 1.0, 1.0], &device).reshape([1, 1, 3]);
        let flip_axes = flip3.clone().reshape([1, 1, 1, 3]);
        let mirrored = Self {
            mu: self.mu.clone() * flip3,
            axes: self.axes.clone() * flip_axes,
            lambda: self.lambda.clone(),
            phi: self.phi.clone(),
        };
        self.joined(&mirrored)
    }

    /// Each shape's Gaussians followed by `other`'s for the same shape: `[B, m + m']`.
    pub fn joined(&self, other: &Self) -> Self {
        Self {
            mu: Tensor::cat(vec![self.mu.clone(), other.mu.clone()], 1),
            axes: Tensor::cat(vec![self.axes.clone(), other.axes.clone()], 1),
            lambda: Tensor::cat(vec![self.lambda.clone(), other.lambda.clone()], 1),
            phi: Tensor::cat(vec![self.phi.clone(), other.phi.clone()], 1),
        }
    }

    /// The Gaussians of shapes `indices`, in that order.
    pub fn select_shapes(&self, indices: Tensor<1, Int>) -> Self {
        Self {
            mu: self.mu.clone().select(0, indices.clone()),
            axes: self.axes.clone().select(0, indices.clone()),
            lambda: self.lambda.clone().select(0, indices.clone()),
            phi: self.phi.clone().select(0, indices),
        }
    }

    /// The canonical flattened form `[mu(3), P row-major(9), phi(1), lambda(3)]`: `[B, m, 16]`.
    pub fn canonical(&self) -> Tensor<3> {
        let [b, m] = self.dims();
        Tensor::cat(
            vec![
                self.mu.clone(),
                self.axes.clone().reshape([b, m, 9]),
                self.phi.clone().reshape([b, m, 1]),
                self.lambda.clone(),
            ],
            2,
        )
    }

    /// The same Gaussians with gradients cut.
    pub fn detach(&self) -> Self {
        Self {
            mu: self.mu.clone().detach(),
            axes: self.axes.clone().detach(),
            lambda: self.lambda.clone().detach(),
            phi: self.phi.clone().detach(),
        }
    }

    /// Applies per-shape similarities `x -> s R x + t` (`rotation` `[B, 3, 3]`, `scale` `[B]`,
    /// `translation` `[B, 3]`): `mu' = s R mu + t`, `P' = P R^T`, `lambda' = s^2 lambda`.
    pub fn transformed(&self, t: &Similarity) -> Self {
        let b = self.dims()[0];
        let rt = t.rotation.clone().swap_dims(1, 2).reshape([b, 1, 3, 3]);
        let s = t.scale.clone().reshape([b, 1, 1]);
        let mu = self.mu.clone().matmul(t.rotation.clone().swap_dims(1, 2)) * s.clone()
            + t.translation.clone().reshape([b, 1, 3]);
        let axes = self.axes.clone().matmul(rt);
        let lambda = self.lambda.clone() * s.powi_scalar(2);
        Self {
            mu,
            axes,
            lambda,
            phi: self.phi.clone(),
        }
    }

    /// `log (pi_j N(x | mu_j, Sigma_j))` for points `[B, N, 3]`: `[B, m, N]`.
    pub fn log_weighted_density(&self, points: Tensor<3>) -> Tensor<3> {
        let [b, m] = self.dims();
        let n = points.dims()[1];
        // d[b, j, n] = x_n - mu_j; local = d P^T gives coordinates along the axes.
        let d = points.reshape([b, 1, n, 3]) - self.mu.clone().reshape([b, m, 1, 3]);
        let local = d.matmul(self.axes.clone().swap_dims(2, 3));
        let maha = (local.powi_scalar(2) / self.lambda.clone().reshape([b, m, 1, 3]))
            .sum_dim(3)
            .reshape([b, m, n]);
        let log_det = self.lambda.clone().log().sum_dim(2);
        let log_norm = (log_det + 3.0 * std::f64::consts::TAU.ln()) * -0.5;
        let log_pi = log_softmax(self.phi.clone(), 1).reshape([b, m, 1]);
        maha * -0.5 + log_norm + log_pi
    }

    /// Mean negative log-likelihood of points `[B, N, 3]` under each shape's mixture,
    /// computed with a stable log-sum-exp over parts.
    pub fn negative_log_likelihood(&self, points: Tensor<3>) -> Tensor<1> {
        let log_p = self.log_weighted_density(points);
        logsumexp_dim1(log_p).mean().neg()
    }

    /// [`log_weighted_density`](Self::log_weighted_density) through the expanded quadratic
    /// form: a Gaussian's log-density is linear in a point's ten monomials
    /// `(x², y², z², xy, xz, yz, x, y, z, 1)`, so the `[B, m, N]` table is one batched matmul
    /// of inner size 10 and its backward another, instead of `[B, m, N, 3]` intermediates
    /// (inversion steps on 1000 interior points per shape: 1.3x faster overall, docs/experiments.md,
    /// "Editing"). It rounds differently (absolute errors near
    /// 1e-3 for points at distance 1 from a Gaussian at the variance floor), so training keeps
    /// the direct form, and with it the bundled model's bit-for-bit reproduction; inversion
    /// uses this one.
    pub fn log_weighted_density_expanded(&self, points: Tensor<3>) -> Tensor<3> {
        let [b, m] = self.dims();
        let n = points.dims()[1];
        let device = self.mu.device();
        // Precision A = P^T diag(1 / lambda) P (rows of P are the axes).
        let scaled_rows = self.axes.clone() * self.lambda.clone().recip().reshape([b, m, 3, 1]);
        let precision = self.axes.clone().swap_dims(2, 3).matmul(scaled_rows);
        let a_mu = precision
            .clone()
            .matmul(self.mu.clone().reshape([b, m, 3, 1]))
            .reshape([b, m, 3]);
        // -1/2 x^T A x: A_ii x_i^2 and 2 A_il x_i x_l (i < l), in the monomials' order.
        let entries =
            Tensor::<1, Int>::from_data(TensorData::new(vec![0i64, 4, 8, 1, 2, 5], [6]), &device);
        let halves = Tensor::<1>::from_floats([-0.5, -0.5, -0.5, -1.0, -1.0, -1.0], &device);
        let quadratic = precision.reshape([b, m, 9]).select(2, entries) * halves.reshape([1, 1, 6]);
        let mu_a_mu = (self.mu.clone() * a_mu.clone()).sum_dim(2);
        let log_det = self.lambda.clone().log().sum_dim(2);
        let log_pi = log_softmax(self.phi.clone(), 1).reshape([b, m, 1]);
        let constant = (mu_a_mu + log_det + 3.0 * std::f64::consts::TAU.ln()) * -0.5 + log_pi;
        let coefficients = Tensor::cat(vec![quadratic, a_mu, constant], 2);
        let coordinate = |k: usize| points.clone().narrow(2, k, 1);
        let (x, y, z) = (coordinate(0), coordinate(1), coordinate(2));
        let monomials = Tensor::cat(
            vec![
                points.clone().powi_scalar(2),
                x.clone() * y.clone(),
                x * z.clone(),
                y * z,
                points,
                Tensor::ones([b, n, 1], &device),
            ],
            2,
        );
        coefficients.matmul(monomials.swap_dims(1, 2))
    }

    /// [`negative_log_likelihood`](Self::negative_log_likelihood) through
    /// [`log_weighted_density_expanded`](Self::log_weighted_density_expanded).
    pub fn negative_log_likelihood_expanded(&self, points: Tensor<3>) -> Tensor<1> {
        logsumexp_dim1(self.log_weighted_density_expanded(points))
            .mean()
            .neg()
    }
}

/// `log sum_j exp(x_j)` over dimension 1 of `[B, m, N]`, shifted by the (detached) maximum.
pub fn logsumexp_dim1(x: Tensor<3>) -> Tensor<3> {
    let max = x.clone().max_dim(1).detach();
    (x - max.clone()).exp().sum_dim(1).log() + max
}

/// A batch of similarity transforms `x -> s R x + t`.
#[derive(Clone, Debug)]
pub struct Similarity {
    /// Rotations `[B, 3, 3]`.
    pub rotation: Tensor<3>,
    /// Uniform scales `[B]`.
    pub scale: Tensor<1>,
    /// Translations `[B, 3]`.
    pub translation: Tensor<2>,
}

impl Similarity {
    /// Builds the batch from per-shape `(rotation about y in radians, scale, translation)`.
    pub fn from_parts(parts: &[(f32, f32, [f32; 3])], device: &burn::tensor::Device) -> Self {
        let b = parts.len();
        let mut rot = Vec::with_capacity(9 * b);
        for &(angle, _, _) in parts {
            let (s, c) = angle.sin_cos();
            rot.extend_from_slice(&[c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c]);
        }
        let scale: Vec<f32> = parts.iter().map(|p| p.1).collect();
        let translation: Vec<f32> = parts.iter().flat_map(|p| p.2).collect();
        Self {
            rotation: Tensor::from_data(TensorData::new(rot, [b, 3, 3]), device),
            scale: Tensor::from_data(TensorData::new(scale, [b]), device),
            translation: Tensor::from_data(TensorData::new(translation, [b, 3]), device),
        }
    }

    /// Applies the transforms to points `[B, N, 3]`.
    pub fn apply(&self, points: Tensor<3>) -> Tensor<3> {
        let b = points.dims()[0];
        points.matmul(self.rotation.clone().swap_dims(1, 2)) * self.scale.clone().reshape([b, 1, 1])
            + self.translation.clone().reshape([b, 1, 3])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Gaussian;
    use burn::tensor::Device;

    fn raw() -> [f32; 16] {
        [
            0.9, 0.3, 0.1, -0.2, 1.0, 0.4, 0.3, 0.2, 1.1, 0.3, 0.2, 0.1, 0.1, -0.2, 0.3, 0.5,
        ]
    }

    #[test]
    fn projection_matches_the_geometry_kernel() {
        let device = Device::flex();
        let t = Tensor::<1>::from_floats(raw(), &device).reshape([1, 1, 16]);
        let set = GaussianSet::from_raw(t);
        let canon: Vec<f32> = set.canonical().into_data().try_into_vec::<f32>().unwrap();
        let expected = Gaussian::from_raw(&raw()).to_canonical();
        for (a, b) in canon.iter().zip(expected) {
            assert!((a - b).abs() < 1e-5, "{canon:?} vs {expected:?}");
        }
        let x = [0.2f32, 0.1, 0.25];
        let lp: Vec<f32> = set
            .log_weighted_density(Tensor::<1>::from_floats(x, &device).reshape([1, 1, 3]))
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        // A single part has mixture weight 1.
        assert!((lp[0] - Gaussian::from_raw(&raw()).log_density(x)).abs() < 1e-4);
        let mirrored = set.with_mirror();
        let lp: Vec<f32> = mirrored
            .log_weighted_density(
                Tensor::<1>::from_floats([-x[0], x[1], x[2]], &device).reshape([1, 1, 3]),
            )
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        let reflected = Gaussian::from_raw(&raw()).log_density(x) + 0.5f32.ln();
        assert!(
            (lp[1] - reflected).abs() < 1e-4,
            "mirror density {} vs {reflected}",
            lp[1]
        );
    }

    #[test]
    fn expanded_density_and_its_gradients_match_the_direct_form() {
        use burn::module::{Module, Param};
        #[derive(Module, Debug)]
        struct Raw {
            value: Param<Tensor<3>>,
        }
        let device = Device::flex().autodiff();
        let mut rng = crate::geometry::SeededRng::new(3);
        let (b, m, n) = (2, 5, 64);
        let raw: Vec<f32> = (0..b * m * 16).map(|_| rng.range(-1.0, 1.0)).collect();
        let points: Vec<f32> = (0..b * n * 3).map(|_| rng.range(-1.0, 1.0)).collect();
        let points = Tensor::<3>::from_data(TensorData::new(points, [b, n, 3]), &device);
        let raw = Raw {
            value: Param::from_tensor(Tensor::from_data(TensorData::new(raw, [b, m, 16]), &device)),
        };
        let values_and_gradients = |expanded: bool| {
            let set = GaussianSet::from_raw(raw.value.val());
            let (density, nll) = if expanded {
                (
                    set.log_weighted_density_expanded(points.clone()),
                    set.negative_log_likelihood_expanded(points.clone()),
                )
            } else {
                (
                    set.log_weighted_density(points.clone()),
                    set.negative_log_likelihood(points.clone()),
                )
            };
            let grads = nll.backward();
            let grad = raw.value.grad(&grads).expect("gradient of the raw outputs");
            let flat = |t: Tensor<3>| {
                t.into_data()
                    .convert::<f32>()
                    .try_into_vec::<f32>()
                    .unwrap()
            };
            (flat(density.detach()), flat(grad))
        };
        let (direct, direct_grad) = values_and_gradients(false);
        let (expanded, expanded_grad) = values_and_gradients(true);
        assert_eq!(direct.len(), b * m * n);
        for (d, e) in direct.iter().zip(&expanded) {
            assert!((d - e).abs() <= 1e-3 * d.abs().max(1.0), "{d} vs {e}");
        }
        let scale = direct_grad.iter().fold(0f32, |a, g| a.max(g.abs()));
        assert!(scale > 0.0);
        for (d, e) in direct_grad.iter().zip(&expanded_grad) {
            assert!((d - e).abs() <= 1e-3 * scale, "{d} vs {e}");
        }
    }

    #[test]
    fn similarity_moves_density_with_points() {
        let device = Device::flex();
        let set =
            GaussianSet::from_raw(Tensor::<1>::from_floats(raw(), &device).reshape([1, 1, 16]));
        let sim = Similarity::from_parts(&[(0.4, 1.2, [0.1, -0.2, 0.05])], &device);
        let x = Tensor::<1>::from_floats([0.2f32, 0.1, 0.25, -0.1, 0.0, 0.3], &device)
            .reshape([1, 2, 3]);
        let before: Vec<f32> = set
            .log_weighted_density(x.clone())
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        let after: Vec<f32> = set
            .transformed(&sim)
            .log_weighted_density(sim.apply(x))
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        // Densities transform by 1/|det| = 1/s^3.
        for (a, b) in before.iter().zip(&after) {
            assert!(
                (a - 3.0 * 1.2f32.ln() - b).abs() < 1e-4,
                "{before:?} {after:?}"
            );
        }
    }
}
