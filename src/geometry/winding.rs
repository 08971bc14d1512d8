//! Generalized winding numbers (Jacobson et al. 2013), fast by a BVH with far-field
//! expansions (Barill et al. 2018).
//!
//! `w(q) = 1/(4 pi) * sum over triangles of the solid angle they subtend at q`. It is 1 inside
//! and 0 outside a closed, outward-oriented surface, and degrades gracefully on open,
//! non-manifold or self-intersecting meshes, so `w > 0.5` is a robust inside test for meshes
//! from the wild. The tree clusters triangles; a cluster far from `q` (distance beyond `beta`
//! times its radius) is replaced by a second-order Taylor expansion of its dipole field, so a
//! query touches only `O(log n)` clusters.

use super::mesh::TriMesh;
use glam::Vec3;
use rayon::prelude::*;

const INV_FOUR_PI: f32 = 1.0 / (4.0 * std::f32::consts::PI);
/// Triangles per leaf.
const LEAF_SIZE: usize = 8;

/// One cluster of the tree with its far-field expansion about `center`.
#[derive(Clone, Copy, Debug)]
struct Node {
    /// Area-weighted centroid of the cluster (the expansion point).
    center: Vec3,
    /// `(beta * radius)^2`: at greater squared distance the expansion is used.
    far_sq: f32,
    /// Zeroth order: sum of area-weighted normals.
    normal_sum: Vec3,
    /// First order: `M_ij = sum_t (a n)_i (c_t - p)_j`, row-major.
    first: [f32; 9],
    /// Second order: for each normal component `i`, the symmetric `sum_t n_i * int (x-p)(x-p)^T`
    /// stored as `[xx, yy, zz, xy, xz, yz]`.
    second: [[f32; 6]; 3],
    /// Second order, contracted: `a_j = sum_i Q_iij` and `t_i = sum_j Q_ijj`.
    second_a: Vec3,
    second_t: Vec3,
    /// Leaf: first triangle; inner: index of the left child (the right child follows it).
    start: u32,
    /// Leaf: triangle count; inner: 0.
    count: u32,
}

/// A mesh prepared for fast winding-number queries.
pub struct WindingNumberTree {
    nodes: Vec<Node>,
    triangles: Vec<[Vec3; 3]>,
}

/// Solid angle of triangle `abc` seen from the origin, divided by `4 pi` (Van Oosterom and
/// Strackee 1983).
#[inline]
fn triangle_winding(a: Vec3, b: Vec3, c: Vec3) -> f32 {
    let (la, lb, lc) = (a.length(), b.length(), c.length());
    let num = a.dot(b.cross(c));
    let den = la * lb * lc + a.dot(b) * lc + b.dot(c) * la + c.dot(a) * lb;
    2.0 * num.atan2(den) * INV_FOUR_PI
}

/// Exact winding number by summing every triangle's solid angle: `O(faces)` per query, the
/// reference the fast tree is tested against.
pub fn exact_winding_number(mesh: &TriMesh, q: [f32; 3]) -> f64 {
    let q = Vec3::from(q);
    (0..mesh.faces.len())
        .map(|f| {
            let [a, b, c] = mesh.triangle(f).map(|v| (v - q).as_dvec3());
            let (la, lb, lc) = (a.length(), b.length(), c.length());
            let num = a.dot(b.cross(c));
            let den = la * lb * lc + a.dot(b) * lc + b.dot(c) * la + c.dot(a) * lb;
            2.0 * num.atan2(den) / (4.0 * std::f64::consts::PI)
        })
        .sum()
}

impl WindingNumberTree {
    /// Accuracy parameter: clusters farther than `BETA` radii use their expansion (libigl's
    /// default accuracy scale is also 2).
    pub const BETA: f32 = 2.0;

    /// Builds the tree (median splits along the longest axis of the centroid bounds).
    pub fn new(mesh: &TriMesh) -> Self {
        let mut triangles: Vec<[Vec3; 3]> =
            (0..mesh.faces.len()).map(|f| mesh.triangle(f)).collect();
        let mut nodes = Vec::with_capacity(2 * triangles.len() / LEAF_SIZE + 1);
        nodes.push(placeholder());
        if !triangles.is_empty() {
            build(&mut nodes, 0, &mut triangles, 0);
        } else {
            nodes.clear();
        }
        Self { nodes, triangles }
    }

    /// Number of triangles in the tree.
    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// The winding number at `q`.
    pub fn winding_number(&self, q: [f32; 3]) -> f32 {
        if self.nodes.is_empty() {
            return 0.0;
        }
        let q = Vec3::from(q);
        let mut stack = [0u32; 64];
        let mut top = 1usize;
        let mut w = 0.0f32;
        while top > 0 {
            top -= 1;
            let node = &self.nodes[stack[top] as usize];
            let r = node.center - q;
            let d2 = r.length_squared();
            if d2 > node.far_sq {
                w += far_field(node, r, d2);
            } else if node.count > 0 {
                let tris = &self.triangles[node.start as usize..(node.start + node.count) as usize];
                for t in tris {
                    w += triangle_winding(t[0] - q, t[1] - q, t[2] - q);
                }
            } else {
                stack[top] = node.start;
                stack[top + 1] = node.start + 1;
                top += 2;
            }
        }
        w
    }

    /// Winding numbers for many queries, in parallel.
    pub fn winding_numbers(&self, queries: &[[f32; 3]]) -> Vec<f32> {
        queries
            .par_iter()
            .with_min_len(256)
            .map(|&q| self.winding_number(q))
            .collect()
    }

    /// Inside labels (`w > 0.5`) for many queries, in parallel.
    pub fn inside(&self, queries: &[[f32; 3]]) -> Vec<bool> {
        queries
            .par_iter()
            .with_min_len(256)
            .map(|&q| self.winding_number(q) > 0.5)
            .collect()
    }
}

fn placeholder() -> Node {
    Node {
        center: Vec3::ZERO,
        far_sq: 0.0,
        normal_sum: Vec3::ZERO,
        first: [0.0; 9],
        second: [[0.0; 6]; 3],
        second_a: Vec3::ZERO,
        second_t: Vec3::ZERO,
        start: 0,
        count: 0,
    }
}

/// Fills node `index` for `tris` (which start at triangle `offset`), recursing into children.
fn build(nodes: &mut Vec<Node>, index: usize, tris: &mut [[Vec3; 3]], offset: usize) {
    let mut node = expansion(tris);
    if tris.len() <= LEAF_SIZE {
        node.start = offset as u32;
        node.count = tris.len() as u32;
        nodes[index] = node;
        return;
    }
    let centroid = |t: &[Vec3; 3]| (t[0] + t[1] + t[2]) / 3.0;
    let (lo, hi) = tris
        .iter()
        .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), t| {
            let c = centroid(t);
            (lo.min(c), hi.max(c))
        });
    let extent = hi - lo;
    let axis = if extent.x >= extent.y && extent.x >= extent.z {
        0
    } else if extent.y >= extent.z {
        1
    } else {
        2
    };
    let mid = tris.len() / 2;
    tris.select_nth_unstable_by(mid, |a, b| centroid(a)[axis].total_cmp(&centroid(b)[axis]));
    let left = nodes.len();
    nodes.push(placeholder());
    nodes.push(placeholder());
    node.start = left as u32;
    node.count = 0;
    nodes[index] = node;
    let (l, r) = tris.split_at_mut(mid);
    build(nodes, left, l, offset);
    build(nodes, left + 1, r, offset + mid);
}

/// The expansion of a cluster about its area-weighted centroid.
fn expansion(tris: &[[Vec3; 3]]) -> Node {
    let mut area_sum = 0.0f64;
    let mut weighted = glam::DVec3::ZERO;
    for t in tris {
        let a = 0.5 * f64::from((t[1] - t[0]).cross(t[2] - t[0]).length());
        area_sum += a;
        weighted += ((t[0] + t[1] + t[2]) / 3.0).as_dvec3() * a;
    }
    let center = if area_sum > 0.0 {
        (weighted / area_sum).as_vec3()
    } else {
        tris.iter()
            .map(|t| (t[0] + t[1] + t[2]) / 3.0)
            .sum::<Vec3>()
            / tris.len() as f32
    };
    let mut node = placeholder();
    node.center = center;
    let mut radius_sq = 0.0f32;
    let mut first = [0.0f64; 9];
    let mut second = [[0.0f64; 6]; 3];
    let mut normal_sum = glam::DVec3::ZERO;
    for t in tris {
        let v = t.map(|p| (p - center).as_dvec3());
        for p in t {
            radius_sq = radius_sq.max((*p - center).length_squared());
        }
        let area_normal = 0.5 * (v[1] - v[0]).cross(v[2] - v[0]);
        normal_sum += area_normal;
        let c = (v[0] + v[1] + v[2]) / 3.0;
        for i in 0..3 {
            for j in 0..3 {
                first[3 * i + j] += area_normal[i] * c[j];
            }
        }
        // int (x-p)(x-p)^T dA = A/12 (S S^T + sum v v^T) with S the vertex sum; times the unit
        // normal gives (a n)/12 (...).
        let s = v[0] + v[1] + v[2];
        let moment =
            |j: usize, k: usize| (s[j] * s[k] + v.iter().map(|w| w[j] * w[k]).sum::<f64>()) / 12.0;
        let m = [
            moment(0, 0),
            moment(1, 1),
            moment(2, 2),
            moment(0, 1),
            moment(0, 2),
            moment(1, 2),
        ];
        for i in 0..3 {
            for (slot, value) in second[i].iter_mut().zip(m) {
                *slot += area_normal[i] * value;
            }
        }
    }
    node.normal_sum = normal_sum.as_vec3();
    node.first = first.map(|x| x as f32);
    node.second = second.map(|row| row.map(|x| x as f32));
    // Q_i as full symmetric entries: Q_i[j][k].
    let q = |i: usize, j: usize, k: usize| -> f64 {
        let r = &second[i];
        match (j.min(k), j.max(k)) {
            (0, 0) => r[0],
            (1, 1) => r[1],
            (2, 2) => r[2],
            (0, 1) => r[3],
            (0, 2) => r[4],
            _ => r[5],
        }
    };
    node.second_a = Vec3::from([0, 1, 2].map(|j| (0..3).map(|i| q(i, i, j)).sum::<f64>() as f32));
    node.second_t = Vec3::from([0, 1, 2].map(|i| (0..3).map(|j| q(i, j, j)).sum::<f64>() as f32));
    node.far_sq = WindingNumberTree::BETA * WindingNumberTree::BETA * radius_sq;
    node
}

/// Far-field winding number of a cluster: `1/(4 pi) [F(p).N + M:J + 1/2 Q:H]` for the kernel
/// `F(x) = (x - q) / |x - q|^3`, with `r = p - q`.
#[inline]
fn far_field(node: &Node, r: Vec3, d2: f32) -> f32 {
    let inv_d = d2.sqrt().recip();
    let inv_d2 = inv_d * inv_d;
    let inv_d3 = inv_d2 * inv_d;
    let inv_d5 = inv_d3 * inv_d2;
    let inv_d7 = inv_d5 * inv_d2;
    let zeroth = r.dot(node.normal_sum) * inv_d3;
    let m = &node.first;
    let trace = m[0] + m[4] + m[8];
    let mr = Vec3::new(
        m[0] * r.x + m[1] * r.y + m[2] * r.z,
        m[3] * r.x + m[4] * r.y + m[5] * r.z,
        m[6] * r.x + m[7] * r.y + m[8] * r.z,
    );
    let first = trace * inv_d3 - 3.0 * r.dot(mr) * inv_d5;
    let quad = |s: &[f32; 6]| {
        s[0] * r.x * r.x
            + s[1] * r.y * r.y
            + s[2] * r.z * r.z
            + 2.0 * (s[3] * r.x * r.y + s[4] * r.x * r.z + s[5] * r.y * r.z)
    };
    let cubic =
        r.x * quad(&node.second[0]) + r.y * quad(&node.second[1]) + r.z * quad(&node.second[2]);
    let second =
        -3.0 * (2.0 * r.dot(node.second_a) + r.dot(node.second_t)) * inv_d5 + 15.0 * cubic * inv_d7;
    (zeroth + first + 0.5 * second) * INV_FOUR_PI
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::rng::SeededRng;

    /// A UV sphere of radius 0.5 with outward faces.
    fn sphere(rings: u32, segments: u32) -> TriMesh {
        let mut p = vec![[0.0, 0.0, 0.5]];
        for i in 1..rings {
            let theta = std::f32::consts::PI * i as f32 / rings as f32;
            for j in 0..segments {
                let phi = std::f32::consts::TAU * j as f32 / segments as f32;
                p.push([
                    0.5 * theta.sin() * phi.cos(),
                    0.5 * theta.sin() * phi.sin(),
                    0.5 * theta.cos(),
                ]);
            }
        }
        p.push([0.0, 0.0, -0.5]);
        let south = p.len() as u32 - 1;
        let at = |i: u32, j: u32| 1 + (i - 1) * segments + j % segments;
        let mut f = Vec::new();
        for j in 0..segments {
            f.push([0, at(1, j), at(1, j + 1)]);
            f.push([south, at(rings - 1, j + 1), at(rings - 1, j)]);
        }
        for i in 1..rings - 1 {
            for j in 0..segments {
                f.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
                f.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
            }
        }
        TriMesh::new(p, f)
    }

    fn check_against_exact(mesh: &TriMesh, seed: u64) -> f32 {
        let tree = WindingNumberTree::new(mesh);
        let mut rng = SeededRng::new(seed);
        let mut worst = 0.0f32;
        for _ in 0..400 {
            let q = [
                rng.range(-0.9, 0.9),
                rng.range(-0.9, 0.9),
                rng.range(-0.9, 0.9),
            ];
            let fast = tree.winding_number(q);
            let exact = exact_winding_number(mesh, q) as f32;
            worst = worst.max((fast - exact).abs());
        }
        worst
    }

    #[test]
    fn closed_mesh_is_one_inside_zero_outside() {
        let mesh = sphere(40, 80);
        assert!(mesh.signed_volume() > 0.0);
        let tree = WindingNumberTree::new(&mesh);
        let w = tree.winding_number([0.1, 0.05, -0.2]);
        assert!(
            (w - 1.0).abs() < 5e-3,
            "inside {w} exact {}",
            exact_winding_number(&mesh, [0.1, 0.05, -0.2])
        );
        assert!(tree.winding_number([0.7, 0.2, 0.1]).abs() < 1e-3);
        assert!(tree.winding_number([5.0, -3.0, 1.0]).abs() < 1e-4);
        assert!(check_against_exact(&mesh, 1) < 1e-2);
    }

    #[test]
    fn open_mesh_agrees_with_exact() {
        // Remove a cap of the sphere: the winding number is fractional near the hole.
        let mut mesh = sphere(30, 60);
        let positions = mesh.positions.clone();
        mesh.faces
            .retain(|f| f.iter().any(|&i| positions[i as usize][2] < 0.3));
        assert!(!mesh.is_watertight());
        let worst = check_against_exact(&mesh, 2);
        assert!(worst < 1e-2, "worst error {worst}");
        let tree = WindingNumberTree::new(&mesh);
        let w = tree.winding_number([0.0, 0.0, 0.45]);
        assert!(w > 0.05 && w < 0.95, "fractional near the hole: {w}");
    }

    #[test]
    fn parallel_queries_match_single() {
        let mesh = sphere(20, 40);
        let tree = WindingNumberTree::new(&mesh);
        let qs: Vec<[f32; 3]> = (0..1000)
            .map(|i| [i as f32 / 1000.0 - 0.5, 0.1, 0.0])
            .collect();
        let many = tree.winding_numbers(&qs);
        for (q, w) in qs.iter().zip(&many) {
            assert_eq!(*w, tree.winding_number(*q));
        }
        let inside = tree.inside(&qs);
        for (q, inside) in qs.iter().zip(inside) {
            let r = Vec3::from(*q).length();
            if !(0.48..0.5).contains(&r) {
                assert_eq!(inside, r < 0.48, "at radius {r}");
            }
        }
    }
}
