//! Probes of a trained model's decoder, behind `eval transforms` and `eval moves`: how closely
//! decodes follow their Gaussians, moved all together or one part at a time.

use crate::edit::{Affine, EditError, PartSet, ShapeModel, transform};
use crate::geometry::GridSpec;
use crate::model::metrics::iou;
use glam::Vec3;

/// How closely the decoder follows a map of the whole shape (its equivariance): the IoU,
/// over a `resolution^3` grid in `[-1, 1]^3`, between the decode of `set` with every
/// Gaussian mapped by `map` and the decode of `set` itself carried by `map`. 1 for a
/// decoder that follows its Gaussians exactly; training's similarity augmentation is what
/// teaches it.
pub fn transform_agreement(
    model: &ShapeModel,
    set: &PartSet,
    map: &Affine,
    resolution: u32,
) -> Result<f64, EditError> {
    let back = map
        .inverse()
        .ok_or(EditError::Singular(map.matrix.determinant()))?;
    let points = cube_points(resolution);
    let carried: Vec<[f32; 3]> = points
        .iter()
        .map(|&p| back.apply_point(Vec3::from(p)).to_array())
        .collect();
    let mut moved = set.clone();
    let all: Vec<usize> = (0..set.len()).collect();
    transform(&mut moved, &all, map, false)?;
    let inside = |logits: Vec<f32>| logits.into_iter().map(|l| l > 0.0).collect::<Vec<_>>();
    let want = inside(model.occupancy(&model.prepare(set)?, &carried));
    let got = inside(model.occupancy(&model.prepare(&moved)?, &points));
    Ok(iou(&got, &want))
}

/// How many points of a `resolution^3` grid in `[-1, 1]^3` lie inside the decode of `set`
/// with each part dominant there (its region, as [`ShapeModel::occupancy_and_parts`]
/// assigns it), indexed like `set.parts`.
pub fn region_sizes(
    model: &ShapeModel,
    set: &PartSet,
    resolution: u32,
) -> Result<Vec<usize>, EditError> {
    let mut sizes = vec![0; set.len()];
    for j in owners(model, set, &cube_points(resolution))?
        .into_iter()
        .flatten()
    {
        sizes[j as usize] += 1;
    }
    Ok(sizes)
}

/// Where part `part`'s region goes when its Gaussian alone is translated by each of
/// `shifts` (one [`PartMove`] each, the unmoved shape decoded once), on a `resolution^3`
/// grid in `[-1, 1]^3`: the decoder should carry the region with it, keep its size, and
/// leave the other parts' regions where they were.
pub fn part_moves(
    model: &ShapeModel,
    set: &PartSet,
    part: usize,
    shifts: &[Vec3],
    resolution: u32,
) -> Result<Vec<PartMove>, EditError> {
    let points = cube_points(resolution);
    let region = |owners: &[Option<u16>], own: bool| -> Vec<bool> {
        owners
            .iter()
            .map(|o| o.is_some_and(|j| (j as usize == part) == own))
            .collect()
    };
    let size = |mask: &[bool]| mask.iter().filter(|&&x| x).count();
    let before = owners(model, set, &points)?;
    let (old, old_rest) = (region(&before, true), region(&before, false));
    let from = centroid(&points, &old);
    shifts
        .iter()
        .map(|&shift| {
            let mut moved = set.clone();
            transform(&mut moved, &[part], &Affine::translate(shift), false)?;
            let after = owners(model, &moved, &points)?;
            let new = region(&after, true);
            let kept = size(&new) as f64 / size(&old).max(1) as f64;
            let rest = iou(&region(&after, false), &old_rest);
            let (Some(from), Some(to)) = (from, centroid(&points, &new)) else {
                return Ok(PartMove {
                    along: 0.0,
                    across: 0.0,
                    kept,
                    rest,
                });
            };
            let direction = shift.normalize_or_zero();
            let along = (to - from).dot(direction);
            Ok(PartMove {
                along,
                across: (to - from - along * direction).length(),
                kept,
                rest,
            })
        })
        .collect()
}

/// For each point, the dominant part where the decode of `set` puts it inside.
fn owners(
    model: &ShapeModel,
    set: &PartSet,
    points: &[[f32; 3]],
) -> Result<Vec<Option<u16>>, EditError> {
    let (logits, parts) = model.occupancy_and_parts(&model.prepare(set)?, points);
    Ok(logits
        .iter()
        .zip(parts)
        .map(|(&l, j)| (l > 0.0).then_some(j))
        .collect())
}

/// What [`part_moves`] measured: how a part's region followed its moved Gaussian.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PartMove {
    /// How far the region's centroid travelled along the shift (0 when either region is empty).
    pub along: f32,
    /// How far it travelled across the shift.
    pub across: f32,
    /// The region's size after the move over its size before.
    pub kept: f64,
    /// IoU of the other parts' regions (all together) after and before.
    pub rest: f64,
}

impl PartMove {
    /// Whether the part moved by `distance` was followed: its region travelled more than half
    /// the way and less than half that sideways, kept between half and twice its size, and the
    /// rest of the shape kept its regions (IoU above 0.75).
    pub fn followed(&self, distance: f32) -> bool {
        self.along > 0.5 * distance
            && self.across < 0.5 * self.along
            && (0.5..2.0).contains(&self.kept)
            && self.rest > 0.75
    }
}

/// The points of a `resolution^3` grid over `[-1, 1]^3`, x fastest.
fn cube_points(resolution: u32) -> Vec<[f32; 3]> {
    let grid = GridSpec::cube(resolution, 1.0);
    (0..grid.len())
        .map(|i| {
            let (x, rest) = (i as u32 % resolution, i as u32 / resolution);
            grid.position(x, rest % resolution, rest / resolution)
        })
        .collect()
}

/// The mean of the points where `mask` holds (none when it holds nowhere).
fn centroid(points: &[[f32; 3]], mask: &[bool]) -> Option<Vec3> {
    let (sum, n) = points
        .iter()
        .zip(mask)
        .filter(|(_, m)| **m)
        .fold((Vec3::ZERO, 0), |(s, n), (p, _)| {
            (s + Vec3::from(*p), n + 1)
        });
    (n > 0).then(|| sum / n as f32)
}
