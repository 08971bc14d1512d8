//! Convex polyhedral solids: the primitives procedural shapes are built from.
//!
//! A solid is both a closed triangle mesh and the exact intersection of half-spaces that mesh
//! bounds, so "inside the mesh" and "inside the primitive" are the same set and sample labels
//! can be checked exactly.

use crate::geometry::TriMesh;
use glam::{Mat3, Vec3};
use serde::{Deserialize, Serialize};

/// A half-space `normal . x <= offset`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Plane {
    /// Outward unit normal.
    pub normal: [f32; 3],
    /// Offset along the normal.
    pub offset: f32,
}

/// A convex polyhedron with outward-wound triangles and its bounding planes.
#[derive(Clone, Debug, PartialEq)]
pub struct ConvexSolid {
    /// Corner positions.
    pub vertices: Vec<Vec3>,
    /// Outward-wound triangles.
    pub triangles: Vec<[u32; 3]>,
    /// One plane per polygonal face.
    pub planes: Vec<Plane>,
}

impl ConvexSolid {
    /// Builds a solid from corners and planar convex polygons (any winding: each is oriented
    /// away from the centroid).
    pub fn from_polygons(vertices: Vec<Vec3>, polygons: &[Vec<u32>]) -> Self {
        let centroid = vertices.iter().copied().sum::<Vec3>() / vertices.len() as f32;
        let mut triangles = Vec::new();
        let mut planes = Vec::new();
        for poly in polygons {
            let p: Vec<Vec3> = poly.iter().map(|&i| vertices[i as usize]).collect();
            // Newell's method: robust normal of a planar polygon.
            let mut n = Vec3::ZERO;
            for k in 0..p.len() {
                let (a, b) = (p[k], p[(k + 1) % p.len()]);
                n += Vec3::new(
                    (a.y - b.y) * (a.z + b.z),
                    (a.z - b.z) * (a.x + b.x),
                    (a.x - b.x) * (a.y + b.y),
                );
            }
            let Some(mut n) = n.try_normalize() else {
                continue;
            };
            let center = p.iter().copied().sum::<Vec3>() / p.len() as f32;
            let mut order = poly.clone();
            if n.dot(center - centroid) < 0.0 {
                n = -n;
                order.reverse();
            }
            planes.push(Plane {
                normal: n.to_array(),
                offset: n.dot(center),
            });
            for k in 1..order.len() - 1 {
                triangles.push([order[0], order[k], order[k + 1]]);
            }
        }
        Self {
            vertices,
            triangles,
            planes,
        }
    }

    /// A box with the given centre, half extents along its local axes, and rotation.
    pub fn cuboid(center: Vec3, half: Vec3, rotation: Mat3) -> Self {
        Self::tapered(
            center,
            rotation,
            [half.x, half.z],
            [half.x, half.z],
            Vec3::new(0.0, -half.y, 0.0),
            Vec3::new(0.0, half.y, 0.0),
        )
    }

    /// A square-section bar from `a` to `b` with half sizes `hx` and `hz` across it; `hx` lies
    /// horizontal where the bar is not vertical, along x where it is.
    pub fn beam(a: Vec3, b: Vec3, hx: f32, hz: f32) -> Self {
        let axis = (b - a).normalize();
        let reference = if axis.y.abs() > 0.99 {
            Vec3::Z
        } else {
            Vec3::Y
        };
        let x = axis.cross(reference).normalize();
        let z = x.cross(axis);
        let half = Vec3::new(hx, (b - a).length() * 0.5, hz);
        Self::cuboid((a + b) * 0.5, half, Mat3::from_cols(x, axis, z))
    }

    /// An axis-aligned box from its min and max corners.
    pub fn aabb(lo: Vec3, hi: Vec3) -> Self {
        Self::cuboid((lo + hi) * 0.5, (hi - lo) * 0.5, Mat3::IDENTITY)
    }

    /// The hull of two parallel rectangles (local x-z extents `bottom` and `top`, half sizes)
    /// centred at local points `bottom_center` and `top_center` whose y differ: a tapered,
    /// possibly sheared box (wings, fins, tapered legs). `rotation` maps local to world.
    pub fn tapered(
        center: Vec3,
        rotation: Mat3,
        bottom: [f32; 2],
        top: [f32; 2],
        bottom_center: Vec3,
        top_center: Vec3,
    ) -> Self {
        let mut v = Vec::with_capacity(8);
        for (c, h) in [(bottom_center, bottom), (top_center, top)] {
            for (sx, sz) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
                v.push(center + rotation * (c + Vec3::new(sx * h[0], 0.0, sz * h[1])));
            }
        }
        Self::hexahedron(v)
    }

    /// A convex hexahedron from 8 corners: a bottom quad `0..4` and a top quad `4..8` listed
    /// in the same rotational order, with planar side faces.
    pub fn hexahedron(v: Vec<Vec3>) -> Self {
        debug_assert_eq!(v.len(), 8);
        let polys = [
            vec![0, 1, 2, 3],
            vec![4, 5, 6, 7],
            vec![0, 1, 5, 4],
            vec![1, 2, 6, 5],
            vec![2, 3, 7, 6],
            vec![3, 0, 4, 7],
        ];
        Self::from_polygons(v, &polys)
    }

    /// A frustum (cylinder when the radii agree) from `a` to `b` with `segments` sides and
    /// elliptical cross-section scale `squash` (1 = circular) along the second radial axis.
    pub fn frustum(
        a: Vec3,
        b: Vec3,
        radius_a: f32,
        radius_b: f32,
        segments: u32,
        squash: f32,
    ) -> Self {
        let axis = (b - a).normalize();
        let u = axis.any_orthonormal_vector();
        let w = axis.cross(u);
        let mut v = Vec::with_capacity(2 * segments as usize);
        for (c, r) in [(a, radius_a), (b, radius_b)] {
            for s in 0..segments {
                let t = std::f32::consts::TAU * s as f32 / segments as f32;
                v.push(c + (u * t.cos() + w * t.sin() * squash) * r);
            }
        }
        let n = segments;
        let mut polys = vec![(0..n).collect::<Vec<_>>(), (n..2 * n).collect()];
        for s in 0..n {
            polys.push(vec![s, (s + 1) % n, n + (s + 1) % n, n + s]);
        }
        Self::from_polygons(v, &polys)
    }

    /// A UV ellipsoid with the given radii along its local axes (its quads are planar, so the
    /// polyhedron is convex).
    pub fn ellipsoid(center: Vec3, radii: Vec3, rotation: Mat3, rings: u32, segments: u32) -> Self {
        let mut v = vec![center + rotation * Vec3::new(0.0, radii.y, 0.0)];
        for i in 1..rings {
            let theta = std::f32::consts::PI * i as f32 / rings as f32;
            for j in 0..segments {
                let phi = std::f32::consts::TAU * j as f32 / segments as f32;
                let local = Vec3::new(
                    theta.sin() * phi.cos(),
                    theta.cos(),
                    theta.sin() * phi.sin(),
                ) * radii;
                v.push(center + rotation * local);
            }
        }
        v.push(center + rotation * Vec3::new(0.0, -radii.y, 0.0));
        let south = v.len() as u32 - 1;
        let at = |i: u32, j: u32| 1 + (i - 1) * segments + j % segments;
        let mut polys = Vec::new();
        for j in 0..segments {
            polys.push(vec![0, at(1, j), at(1, j + 1)]);
            polys.push(vec![south, at(rings - 1, j + 1), at(rings - 1, j)]);
        }
        for i in 1..rings - 1 {
            for j in 0..segments {
                polys.push(vec![at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)]);
            }
        }
        Self::from_polygons(v, &polys)
    }

    /// A cushion: a rounded rectangle (half sizes `half.x`, `half.z`, corners rounded by
    /// `corner` of the smaller one, at most 0.95: nearly round) swept through `2 half.y` of height and shrunk toward
    /// its top and bottom along a quarter ellipse, to `1 - bulge` of its width there. Each
    /// ring is a scaled copy of the last, so the side quads are planar and, the scale being
    /// concave in height, the solid convex. Seats, backs, arm rests, pillows, rounded tops.
    pub fn cushion(center: Vec3, half: Vec3, rotation: Mat3, corner: f32, bulge: f32) -> Self {
        const ARC: u32 = 6;
        const RINGS: u32 = 6;
        // Below 1, so neighbouring arcs do not share an end point (which would leave a
        // zero-length edge).
        let r = corner.clamp(0.05, 0.95) * half.x.min(half.z);
        let bulge = bulge.clamp(0.0, 0.9);
        let mut outline = Vec::with_capacity(4 * ARC as usize);
        for (q, (sx, sz)) in [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)]
            .into_iter()
            .enumerate()
        {
            let c = Vec3::new(sx * (half.x - r), 0.0, sz * (half.z - r));
            for k in 0..ARC {
                let a = std::f32::consts::FRAC_PI_2 * (q as f32 + k as f32 / (ARC - 1) as f32);
                outline.push(c + Vec3::new(a.cos(), 0.0, a.sin()) * r);
            }
        }
        let n = outline.len() as u32;
        let mut v = Vec::with_capacity(((RINGS + 1) * n) as usize);
        for i in 0..=RINGS {
            let theta = std::f32::consts::PI * (i as f32 / RINGS as f32 - 0.5);
            let scale = 1.0 - bulge + bulge * theta.cos();
            let y = half.y * theta.sin();
            for p in &outline {
                v.push(center + rotation * (*p * scale + Vec3::new(0.0, y, 0.0)));
            }
        }
        let mut polys = vec![
            (0..n).collect::<Vec<_>>(),
            (RINGS * n..(RINGS + 1) * n).collect(),
        ];
        for i in 0..RINGS {
            for s in 0..n {
                let (a, b) = (i * n + s, i * n + (s + 1) % n);
                polys.push(vec![a, b, b + n, a + n]);
            }
        }
        Self::from_polygons(v, &polys)
    }

    /// A round tube through `points` (cylinders between them, a ball at each bend so the
    /// outside of the bend is filled): tubular frames, arcs, rings.
    pub fn tube(points: &[Vec3], radius: f32) -> Vec<Self> {
        let mut solids = Vec::new();
        for w in points.windows(2) {
            solids.push(Self::frustum(w[0], w[1], radius, radius, 12, 1.0));
        }
        for p in &points[1..points.len().saturating_sub(1)] {
            solids.push(Self::ellipsoid(
                *p,
                Vec3::splat(radius),
                Mat3::IDENTITY,
                6,
                12,
            ));
        }
        solids
    }

    /// A plate of `thickness` and half width `half_width` (along x) bent along `profile`
    /// (points in a plane of constant x): one mitred hexahedron per segment, so neighbours
    /// share their end faces and the plate has no gap at a bend (shells, curved backs).
    pub fn bent_plate(profile: &[Vec3], half_width: f32, thickness: f32) -> Vec<Self> {
        let normal = |a: Vec3, b: Vec3| {
            let d = (b - a).normalize();
            Vec3::new(0.0, -d.z, d.y)
        };
        let normals: Vec<Vec3> = profile.windows(2).map(|w| normal(w[0], w[1])).collect();
        let mitre: Vec<Vec3> = (0..profile.len())
            .map(|k| {
                let (a, b) = (
                    normals[k.saturating_sub(1)],
                    normals[k.min(normals.len() - 1)],
                );
                (a + b) / (1.0 + a.dot(b))
            })
            .collect();
        let h = thickness * 0.5;
        let quad = |k: usize| {
            let (p, m) = (profile[k], mitre[k] * h);
            let x = Vec3::X * half_width;
            [p - x - m, p + x - m, p + x + m, p - x + m]
        };
        (0..profile.len() - 1)
            .map(|k| {
                let mut corners = quad(k).to_vec();
                corners.extend(quad(k + 1));
                Self::hexahedron(corners)
            })
            .collect()
    }

    /// The mirror image under `x -> -x` (windings flipped so faces stay outward).
    pub fn mirrored_x(&self) -> Self {
        let flip = |p: Vec3| Vec3::new(-p.x, p.y, p.z);
        Self {
            vertices: self.vertices.iter().map(|&p| flip(p)).collect(),
            triangles: self.triangles.iter().map(|t| [t[0], t[2], t[1]]).collect(),
            planes: self
                .planes
                .iter()
                .map(|p| Plane {
                    normal: [-p.normal[0], p.normal[1], p.normal[2]],
                    offset: p.offset,
                })
                .collect(),
        }
    }

    /// Applies `x -> (x - center) * scale`.
    pub fn normalized(&self, center: Vec3, scale: f32) -> Self {
        Self {
            vertices: self
                .vertices
                .iter()
                .map(|&p| (p - center) * scale)
                .collect(),
            triangles: self.triangles.clone(),
            planes: self
                .planes
                .iter()
                .map(|p| Plane {
                    normal: p.normal,
                    offset: (p.offset - Vec3::from(p.normal).dot(center)) * scale,
                })
                .collect(),
        }
    }

    /// The solid moved by `offset`.
    pub fn translated(&self, offset: Vec3) -> Self {
        self.normalized(-offset, 1.0)
    }

    /// True when `p` is inside or on the solid.
    pub fn contains(&self, p: Vec3) -> bool {
        contains(&self.planes, p)
    }

    /// The solid as a closed mesh.
    pub fn mesh(&self) -> TriMesh {
        TriMesh::new(
            self.vertices.iter().map(|v| v.to_array()).collect(),
            self.triangles.clone(),
        )
    }
}

/// True when `p` satisfies every half-space.
pub fn contains(planes: &[Plane], p: Vec3) -> bool {
    planes
        .iter()
        .all(|pl| Vec3::from(pl.normal).dot(p) <= pl.offset)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn primitives_are_closed_outward_and_match_their_planes() {
        let solids = vec![
            ConvexSolid::cuboid(
                Vec3::new(0.1, 0.2, 0.0),
                Vec3::new(0.3, 0.1, 0.2),
                Mat3::from_rotation_y(0.4),
            ),
            ConvexSolid::frustum(Vec3::ZERO, Vec3::new(0.1, 0.5, 0.0), 0.2, 0.05, 12, 0.7),
            ConvexSolid::ellipsoid(Vec3::ZERO, Vec3::new(0.3, 0.2, 0.1), Mat3::IDENTITY, 8, 16),
            ConvexSolid::tapered(
                Vec3::ZERO,
                Mat3::IDENTITY,
                [0.3, 0.05],
                [0.1, 0.02],
                Vec3::ZERO,
                Vec3::new(0.2, 0.6, 0.0),
            ),
            ConvexSolid::cushion(
                Vec3::new(0.0, 0.4, 0.1),
                Vec3::new(0.3, 0.06, 0.25),
                Mat3::from_rotation_x(0.3),
                0.4,
                0.5,
            ),
        ]
        .into_iter()
        .chain(ConvexSolid::tube(
            &[
                Vec3::ZERO,
                Vec3::new(0.0, 0.3, 0.1),
                Vec3::new(0.2, 0.4, 0.1),
            ],
            0.02,
        ))
        .chain(ConvexSolid::bent_plate(
            &[
                Vec3::new(0.0, 0.4, 0.3),
                Vec3::new(0.0, 0.35, 0.0),
                Vec3::new(0.0, 0.4, -0.2),
                Vec3::new(0.0, 0.8, -0.3),
            ],
            0.25,
            0.03,
        ))
        .collect::<Vec<_>>();
        for s in &solids {
            let m = s.mesh();
            assert!(m.is_watertight());
            assert!(m.signed_volume() > 0.0);
            for v in &s.vertices {
                for pl in &s.planes {
                    assert!(
                        Vec3::from(pl.normal).dot(*v) <= pl.offset + 1e-5,
                        "vertex outside a face plane: not convex"
                    );
                }
            }
            let c = s.vertices.iter().copied().sum::<Vec3>() / s.vertices.len() as f32;
            assert!(s.contains(c));
            assert!(!s.contains(c + Vec3::splat(2.0)));
            let m2 = s.mirrored_x();
            assert!(m2.mesh().signed_volume() > 0.0);
            assert!(m2.contains(Vec3::new(-c.x, c.y, c.z)));
        }
    }
}
