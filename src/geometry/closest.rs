//! Distance from points to a triangle set: a bounding-volume hierarchy of axis-aligned boxes
//! and the exact closest point on a triangle (Ericson, Real-Time Collision Detection 5.1.5).
//! Thin sheets are thickened by it ([`super::solidify`]).

use glam::Vec3;
use rayon::prelude::*;

/// Triangles per leaf.
const LEAF_SIZE: usize = 4;

#[derive(Clone, Copy, Debug)]
struct Node {
    lo: Vec3,
    hi: Vec3,
    /// Leaf: first triangle; inner: left child (the right child follows the left subtree).
    start: u32,
    /// Leaf: triangle count; inner: 0.
    count: u32,
    /// Inner: index of the right child.
    right: u32,
}

/// Triangles prepared for distance queries.
pub struct TriangleTree {
    nodes: Vec<Node>,
    triangles: Vec<[Vec3; 3]>,
}

/// The point of triangle `abc` closest to `p`.
pub fn closest_on_triangle(p: Vec3, [a, b, c]: [Vec3; 3]) -> Vec3 {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(ap), ac.dot(ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(bp), ac.dot(bp));
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(cp), ac.dot(cp));
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = va + vb + vc;
    if denom.abs() < f32::MIN_POSITIVE {
        // A degenerate triangle: the nearest of its corners.
        return [a, b, c]
            .into_iter()
            .min_by(|x, y| x.distance_squared(p).total_cmp(&y.distance_squared(p)))
            .expect("three corners");
    }
    a + ab * (vb / denom) + ac * (vc / denom)
}

fn box_distance_squared(p: Vec3, lo: Vec3, hi: Vec3) -> f32 {
    (lo - p).max(p - hi).max(Vec3::ZERO).length_squared()
}

impl TriangleTree {
    /// Builds the tree (median splits along the longest axis of the centroids' box).
    pub fn new(triangles: Vec<[Vec3; 3]>) -> Self {
        let mut tree = Self {
            nodes: Vec::with_capacity(2 * triangles.len() / LEAF_SIZE + 1),
            triangles,
        };
        let n = tree.triangles.len();
        if n > 0 {
            tree.build(0, n);
        }
        tree
    }

    fn build(&mut self, start: usize, end: usize) -> u32 {
        let (lo, hi) = self.triangles[start..end]
            .iter()
            .flatten()
            .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(*v), hi.max(*v))
            });
        let at = self.nodes.len() as u32;
        self.nodes.push(Node {
            lo,
            hi,
            start: start as u32,
            count: (end - start) as u32,
            right: 0,
        });
        if end - start > LEAF_SIZE {
            let centroid = |t: &[Vec3; 3]| (t[0] + t[1] + t[2]) / 3.0;
            let (clo, chi) = self.triangles[start..end]
                .iter()
                .map(centroid)
                .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), c| {
                    (lo.min(c), hi.max(c))
                });
            let extent = chi - clo;
            let axis = if extent.x >= extent.y && extent.x >= extent.z {
                0
            } else if extent.y >= extent.z {
                1
            } else {
                2
            };
            let mid = (start + end) / 2;
            self.triangles[start..end].select_nth_unstable_by(mid - start, |a, b| {
                centroid(a)[axis].total_cmp(&centroid(b)[axis])
            });
            self.nodes[at as usize].count = 0;
            self.nodes[at as usize].start = at + 1;
            self.build(start, mid);
            let right = self.build(mid, end);
            self.nodes[at as usize].right = right;
        }
        at
    }

    /// True without triangles.
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    /// Distance from `p` to the nearest triangle (infinite without triangles).
    pub fn distance(&self, p: [f32; 3]) -> f32 {
        if self.nodes.is_empty() {
            return f32::INFINITY;
        }
        let p = Vec3::from(p);
        let mut best = f32::INFINITY;
        let mut stack = vec![0u32];
        while let Some(i) = stack.pop() {
            let node = self.nodes[i as usize];
            if box_distance_squared(p, node.lo, node.hi) >= best {
                continue;
            }
            if node.count > 0 {
                for t in &self.triangles[node.start as usize..(node.start + node.count) as usize] {
                    best = best.min(closest_on_triangle(p, *t).distance_squared(p));
                }
            } else {
                let (l, r) = (node.start, node.right);
                let dl =
                    box_distance_squared(p, self.nodes[l as usize].lo, self.nodes[l as usize].hi);
                let dr =
                    box_distance_squared(p, self.nodes[r as usize].lo, self.nodes[r as usize].hi);
                // Visit the nearer child first: push it last.
                if dl < dr {
                    stack.extend([r, l]);
                } else {
                    stack.extend([l, r]);
                }
            }
        }
        best.sqrt()
    }

    /// [`Self::distance`] for many points, in parallel.
    pub fn distances(&self, points: &[[f32; 3]]) -> Vec<f32> {
        points.par_iter().map(|&p| self.distance(p)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::SeededRng;

    fn brute(p: Vec3, triangles: &[[Vec3; 3]]) -> f32 {
        triangles
            .iter()
            .map(|t| closest_on_triangle(p, *t).distance(p))
            .fold(f32::INFINITY, f32::min)
    }

    #[test]
    fn closest_points_of_the_regions_of_a_triangle() {
        let t = [Vec3::ZERO, Vec3::X, Vec3::Y];
        let inside = closest_on_triangle(Vec3::new(0.2, 0.2, 1.0), t);
        assert!(
            (inside - Vec3::new(0.2, 0.2, 0.0)).length() < 1e-6,
            "{inside}"
        );
        assert_eq!(
            closest_on_triangle(Vec3::new(-1.0, -1.0, 0.0), t),
            Vec3::ZERO
        );
        assert_eq!(
            closest_on_triangle(Vec3::new(0.5, -1.0, 0.5), t),
            Vec3::new(0.5, 0.0, 0.0)
        );
        let on_hypotenuse = closest_on_triangle(Vec3::new(1.0, 1.0, 0.0), t);
        assert!((on_hypotenuse - Vec3::new(0.5, 0.5, 0.0)).length() < 1e-6);
    }

    #[test]
    fn tree_distances_equal_a_linear_scan() {
        let mut rng = SeededRng::new(4);
        let mut v = || {
            Vec3::new(
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
            )
        };
        let triangles: Vec<[Vec3; 3]> = (0..300)
            .map(|_| {
                let c = v();
                [c, c + v() * 0.1, c + v() * 0.1]
            })
            .collect();
        let queries: Vec<[f32; 3]> = (0..200).map(|_| (v() * 1.2).to_array()).collect();
        let tree = TriangleTree::new(triangles.clone());
        for (q, d) in queries.iter().zip(tree.distances(&queries)) {
            assert_eq!(d, brute(Vec3::from(*q), &triangles));
        }
        assert_eq!(
            TriangleTree::new(Vec::new()).distance([0.0; 3]),
            f32::INFINITY
        );
    }
}
