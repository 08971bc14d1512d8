//! Part operations on [`PartSet`]s: selections, affine transforms of Gaussians (surface codes
//! unchanged), mixing parts of several sets, and the target of an attention interpolation.

use super::error::EditError;
use super::part_set::{Part, PartSet};
use crate::geometry::{BoxFit, FitAxes, Gaussian};
use glam::{Mat3, Vec3};

/// An affine map `x -> A x + t` applied to part Gaussians.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Affine {
    /// The linear part.
    pub matrix: Mat3,
    /// The translation.
    pub translation: Vec3,
}

impl Affine {
    /// A translation.
    pub fn translate(t: Vec3) -> Self {
        Self {
            matrix: Mat3::IDENTITY,
            translation: t,
        }
    }

    /// A rotation of `angle` radians about `axis` through `pivot`.
    pub fn rotate(axis: Vec3, angle: f32, pivot: Vec3) -> Self {
        Self::about(Mat3::from_axis_angle(axis.normalize(), angle), pivot)
    }

    /// A scale per axis about `pivot` (use equal factors for a uniform scale).
    pub fn scale(factors: Vec3, pivot: Vec3) -> Self {
        Self::about(Mat3::from_diagonal(factors), pivot)
    }

    /// The linear map `matrix` applied about `pivot`: `x -> M (x - p) + p`.
    pub fn about(matrix: Mat3, pivot: Vec3) -> Self {
        Self {
            matrix,
            translation: pivot - matrix * pivot,
        }
    }

    /// The same map seen in the mirror `x -> -x`: `F A F`, `F t`.
    pub fn mirrored(&self) -> Self {
        let f = Mat3::from_diagonal(Vec3::new(-1.0, 1.0, 1.0));
        Self {
            matrix: f * self.matrix * f,
            translation: f * self.translation,
        }
    }

    /// The map of a point.
    pub fn apply_point(&self, p: Vec3) -> Vec3 {
        self.matrix * p + self.translation
    }

    /// The inverse map, `None` when the linear part is singular.
    pub fn inverse(&self) -> Option<Self> {
        let d = self.matrix.determinant();
        if !d.is_finite() || d.abs() < 1e-12 {
            return None;
        }
        let matrix = self.matrix.inverse();
        Some(Self {
            matrix,
            translation: -(matrix * self.translation),
        })
    }

    fn apply(&self, g: &Gaussian) -> Gaussian {
        g.transformed(rows(self.matrix), self.translation.to_array())
    }
}

fn rows(m: Mat3) -> [[f32; 3]; 3] {
    let t = m.transpose();
    [
        t.x_axis.to_array(),
        t.y_axis.to_array(),
        t.z_axis.to_array(),
    ]
}

fn check_indices(set: &PartSet, indices: &[usize]) -> Result<(), EditError> {
    match indices.iter().find(|&&i| i >= set.len()) {
        Some(&index) => Err(EditError::OutOfRange {
            index,
            len: set.len(),
        }),
        None => Ok(()),
    }
}

/// Indices of the parts whose Gaussian satisfies `predicate`.
pub fn select_where(set: &PartSet, predicate: impl Fn(&Gaussian) -> bool) -> Vec<usize> {
    (0..set.len())
        .filter(|&i| predicate(&set.parts[i].gaussian))
        .collect()
}

/// Indices of the parts whose ground-truth label is `label`.
pub fn select_labelled(set: &PartSet, label: &str) -> Vec<usize> {
    (0..set.len())
        .filter(|&i| set.parts[i].origin.label.as_deref() == Some(label))
        .collect()
}

/// The mirror twin of part `index` under `x -> -x`. In a set whose parts come in exact mirror
/// pairs ([`PartSet::mirror_twins`], the pairing a symmetric decode relies on) it is the part
/// paired with it; otherwise the other part whose centre is nearest to the mirrored centre, if
/// it lies within `tolerance`. A part on the mirror plane has none.
pub fn twin(set: &PartSet, index: usize, tolerance: f32) -> Option<usize> {
    let mu = Vec3::from(set.parts.get(index)?.gaussian.mu);
    if let Some(twins) = set.mirror_twins() {
        let j = twins[index] as usize;
        return (j != index).then_some(j);
    }
    if mu.x.abs() < tolerance / 2.0 {
        return None;
    }
    let target = Vec3::new(-mu.x, mu.y, mu.z);
    (0..set.len())
        .filter(|&j| j != index)
        .map(|j| (j, Vec3::from(set.parts[j].gaussian.mu).distance(target)))
        .filter(|&(_, d)| d <= tolerance)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(j, _)| j)
}

/// Mean of the selected Gaussians' centres (the default pivot for rotations and scales).
pub fn centroid(set: &PartSet, indices: &[usize]) -> Result<Vec3, EditError> {
    check_indices(set, indices)?;
    if indices.is_empty() {
        return Err(EditError::Empty);
    }
    Ok(indices
        .iter()
        .map(|&i| Vec3::from(set.parts[i].gaussian.mu))
        .sum::<Vec3>()
        / indices.len() as f32)
}

/// How near a part's mirrored centre must be to another part for [`transform`] to move that
/// one as its twin (when the set has no recorded pairing).
pub const MIRROR_TWIN_TOLERANCE: f32 = 0.05;

/// Applies `map` to the selected parts' Gaussians. With `mirror`, each selected part's twin
/// that is not itself selected gets the mirrored map, so a symmetric pair stays symmetric.
pub fn transform(
    set: &mut PartSet,
    indices: &[usize],
    map: &Affine,
    mirror: bool,
) -> Result<(), EditError> {
    check_indices(set, indices)?;
    let mut twins = Vec::new();
    if mirror {
        for &i in indices {
            if let Some(j) = twin(set, i, MIRROR_TWIN_TOLERANCE)
                && !indices.contains(&j)
                && !twins.contains(&j)
            {
                twins.push(j);
            }
        }
    }
    for &i in indices {
        let p = &mut set.parts[i];
        p.gaussian = map.apply(&p.gaussian);
        p.edited = true;
    }
    let mirrored = map.mirrored();
    for j in twins {
        let p = &mut set.parts[j];
        p.gaussian = mirrored.apply(&p.gaussian);
        p.edited = true;
    }
    Ok(())
}

/// Removes the selected parts.
pub fn remove(set: &mut PartSet, indices: &[usize]) -> Result<(), EditError> {
    check_indices(set, indices)?;
    let mut i = 0;
    set.parts.retain(|_| {
        let keep = !indices.contains(&i);
        i += 1;
        keep
    });
    if set.is_empty() {
        return Err(EditError::Empty);
    }
    Ok(())
}

/// Appends copies of the selected parts of `donor` (same model), marked as edited.
pub fn add(set: &mut PartSet, donor: &PartSet, indices: &[usize]) -> Result<(), EditError> {
    if donor.model != set.model {
        return Err(EditError::ModelMismatch {
            expected: set.model.clone(),
            found: donor.model.clone(),
        });
    }
    check_indices(donor, indices)?;
    set.parts.extend(indices.iter().map(|&i| Part {
        edited: true,
        ..donor.parts[i].clone()
    }));
    Ok(())
}

/// Replaces the parts `own` of `set` by the parts `taken` of `donor`: the result has `set`'s
/// other parts followed by the donor's. With `fit`, the donor's parts are first mapped by the
/// [`BoxFit`] of their Gaussians onto those of the parts they replace along those axes, so
/// they fill the region those filled (a donor's legs reach the base's seat and floor).
pub fn replace(
    set: &mut PartSet,
    own: &[usize],
    donor: &PartSet,
    taken: &[usize],
    fit: Option<FitAxes>,
) -> Result<(), EditError> {
    check_indices(set, own)?;
    let mut result = set.clone();
    add(&mut result, donor, taken)?;
    let n = set.len();
    let gaussians = |s: &PartSet, indices: &[usize]| -> Vec<Gaussian> {
        indices.iter().map(|&i| s.parts[i].gaussian).collect()
    };
    if let Some(fit) =
        fit.and_then(|axes| BoxFit::between(&gaussians(donor, taken), &gaussians(set, own), axes))
    {
        for part in &mut result.parts[n..] {
            part.gaussian = fit.apply(&part.gaussian);
        }
    }
    let mut i = 0;
    result.parts.retain(|_| {
        let keep = i >= n || !own.contains(&i);
        i += 1;
        keep
    });
    if result.is_empty() {
        return Err(EditError::Empty);
    }
    *set = result;
    Ok(())
}

/// The second end of an attention interpolation restricted to `indices`: `a` with those parts
/// taken from `b` (parts correspond by index, so both sets need the same count). Interpolating
/// between `a` and this target moves only the chosen parts.
pub fn interpolation_target(
    a: &PartSet,
    b: &PartSet,
    indices: &[usize],
) -> Result<PartSet, EditError> {
    if a.len() != b.len() {
        return Err(EditError::BlendMismatch(vec![a.len(), b.len()]));
    }
    if a.model != b.model {
        return Err(EditError::ModelMismatch {
            expected: a.model.clone(),
            found: b.model.clone(),
        });
    }
    check_indices(a, indices)?;
    let mut target = a.clone();
    for &i in indices {
        target.parts[i] = Part {
            edited: true,
            ..b.parts[i].clone()
        };
    }
    Ok(target)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::edit::part_set::PartOrigin;

    #[test]
    fn an_inverse_undoes_its_map_and_a_flat_map_has_none() {
        let map = Affine::rotate(Vec3::new(1.0, 2.0, 0.5), 0.7, Vec3::new(0.1, -0.2, 0.3));
        let map = Affine {
            matrix: Mat3::from_diagonal(Vec3::new(1.2, 0.8, 1.0)) * map.matrix,
            translation: map.translation + Vec3::new(0.05, 0.0, -0.1),
        };
        let p = Vec3::new(0.3, -0.4, 0.25);
        let back = map.inverse().unwrap();
        assert!((back.apply_point(map.apply_point(p)) - p).length() < 1e-5);
        assert!((map.apply_point(back.apply_point(p)) - p).length() < 1e-5);
        let flat = Affine::scale(Vec3::new(1.0, 0.0, 1.0), Vec3::ZERO);
        assert!(flat.inverse().is_none());
    }

    fn set(centres: &[[f32; 3]]) -> PartSet {
        PartSet {
            model: "m".into(),
            dim_h: 2,
            parts: centres
                .iter()
                .enumerate()
                .map(|(i, &mu)| Part {
                    code: vec![i as f32, 1.0],
                    gaussian: Gaussian {
                        mu,
                        axes: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                        phi: 0.0,
                        lambda: [0.01, 0.04, 0.02],
                    },
                    origin: PartOrigin {
                        shape: "s".into(),
                        index: i,
                        label: None,
                    },
                    edited: false,
                })
                .collect(),
        }
    }

    fn close(a: [f32; 3], b: [f32; 3]) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-5)
    }

    #[test]
    fn mirror_aware_translation_keeps_a_pair_symmetric() {
        let mut s = set(&[[0.3, -0.5, 0.2], [-0.3, -0.5, 0.2], [0.0, 0.4, 0.0]]);
        let codes = s.codes();
        transform(
            &mut s,
            &[0],
            &Affine::translate(Vec3::new(0.1, -0.2, 0.0)),
            true,
        )
        .unwrap();
        assert!(close(s.parts[0].gaussian.mu, [0.4, -0.7, 0.2]));
        assert!(close(s.parts[1].gaussian.mu, [-0.4, -0.7, 0.2]));
        assert!(close(s.parts[2].gaussian.mu, [0.0, 0.4, 0.0]));
        assert_eq!(s.codes(), codes, "surface codes never change");
        assert_eq!(
            s.parts.iter().map(|p| p.edited).collect::<Vec<_>>(),
            [true, true, false]
        );
    }

    #[test]
    fn scaling_about_the_centroid_stretches_variances_along_the_axis() {
        let mut s = set(&[[0.2, -0.4, 0.0], [-0.2, -0.6, 0.0]]);
        let pivot = centroid(&s, &[0, 1]).unwrap();
        transform(
            &mut s,
            &[0, 1],
            &Affine::scale(Vec3::new(1.0, 2.0, 1.0), pivot),
            false,
        )
        .unwrap();
        assert!(close(s.parts[0].gaussian.mu, [0.2, -0.3, 0.0]));
        assert!(close(s.parts[1].gaussian.mu, [-0.2, -0.7, 0.0]));
        let cov = s.parts[0].gaussian.covariance();
        assert!((cov[1][1] - 0.16).abs() < 1e-5, "{cov:?}");
        assert!((cov[0][0] - 0.01).abs() < 1e-5, "{cov:?}");
    }

    #[test]
    fn replace_takes_the_donor_parts_and_keeps_the_rest() {
        let mut a = set(&[[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.0, 0.0]]);
        let mut b = set(&[[1.0, 0.0, 0.0], [1.1, 0.0, 0.0]]);
        b.parts[1].origin.shape = "donor".into();
        replace(&mut a, &[0, 2], &b, &[1], None).unwrap();
        assert_eq!(a.len(), 2);
        assert!(close(a.parts[0].gaussian.mu, [0.1, 0.0, 0.0]));
        assert_eq!(a.parts[1].origin.shape, "donor");
        assert!(a.parts[1].edited && !a.parts[0].edited);
        assert!(replace(&mut a, &[5], &b, &[0], None).is_err());
        b.model = "other".into();
        assert!(matches!(
            add(&mut a, &b, &[0]),
            Err(EditError::ModelMismatch { .. })
        ));
    }

    #[test]
    fn a_fitted_replace_moves_the_donor_parts_onto_the_region_they_replace() {
        let mut a = set(&[[0.0, 0.0, 0.0], [0.1, 0.5, 0.0], [0.2, 0.0, 0.0]]);
        let b = set(&[[1.0, 0.0, 0.0], [1.1, 0.0, 0.0]]);
        replace(&mut a, &[0, 2], &b, &[1], Some(FitAxes::All)).unwrap();
        // Centred where parts 0 and 2 were, and wider in x to span both.
        assert!(close(a.parts[1].gaussian.mu, [0.1, 0.0, 0.0]));
        let widened = a.parts[1].gaussian.covariance()[0][0];
        assert!(widened > 1.5 * b.parts[1].gaussian.covariance()[0][0]);
        assert!(close(a.parts[0].gaussian.mu, [0.1, 0.5, 0.0]));
    }

    #[test]
    fn twins_and_predicates_select_parts() {
        let s = set(&[[0.3, -0.5, 0.2], [0.0, 0.4, 0.0], [-0.31, -0.5, 0.2]]);
        assert_eq!(twin(&s, 0, 0.05), Some(2));
        assert_eq!(twin(&s, 1, 0.05), None);
        assert_eq!(select_where(&s, |g| g.mu[1] < -0.3), vec![0, 2]);
        let mut labelled = s.clone();
        labelled.parts[2].origin.label = Some("legs".into());
        labelled.parts[1].origin.label = Some("seat".into());
        assert_eq!(select_labelled(&labelled, "legs"), vec![2]);
        assert!(select_labelled(&s, "legs").is_empty());
    }

    #[test]
    fn twin_follows_an_exact_mirror_pairing_over_the_nearest_centre() {
        // Parts 1 and 2 both sit at part 0's mirrored centre; only part 2 is its mirror image
        // (part 1 is part 3's), so a symmetric decode pairs 0 with 2, and so must edits.
        let mut s = set(&[
            [0.3, 0.0, 0.0],
            [-0.3, 0.0, 0.0],
            [-0.3, 0.0, 0.0],
            [0.3, 0.0, 0.0],
        ]);
        for i in [1, 3] {
            s.parts[i].gaussian.lambda = [0.05, 0.01, 0.03];
        }
        assert!(s.mirror_twins().is_some());
        assert_eq!(twin(&s, 0, 0.05), Some(2));
        assert_eq!(twin(&s, 3, 0.05), Some(1));
        s.parts[3].gaussian.mu = [0.31, 0.0, 0.0];
        assert!(s.mirror_twins().is_none());
        assert_eq!(
            twin(&s, 0, 0.05),
            Some(1),
            "nearest centre once the pairing is broken"
        );
    }

    #[test]
    fn interpolation_target_swaps_only_the_chosen_parts() {
        let a = set(&[[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]);
        let b = set(&[[1.0, 0.0, 0.0], [1.1, 0.0, 0.0]]);
        let t = interpolation_target(&a, &b, &[1]).unwrap();
        assert_eq!(t.parts[0], a.parts[0]);
        assert!(close(t.parts[1].gaussian.mu, [1.1, 0.0, 0.0]));
        assert!(interpolation_target(&a, &set(&[[0.0; 3]]), &[0]).is_err());
    }
}
