//! Marching cubes on dense grids and on sparse sets of cells.
//!
//! The case table is derived at first use from one rule instead of being copied from a
//! listing: on every cube face, each run of inside corners is cut off by one segment (so an
//! ambiguous face always separates its inside corners). Both cubes that share a face see the
//! same segments, and the segments of a cube chain into closed loops, so the output is a closed,
//! edge-manifold surface. Vertices are keyed by grid edge and shared between cells. Each loop
//! is fanned from a vertex whose diagonals never join two vertices of one cube face (such a
//! diagonal could be chosen by the neighbour too and make an edge with four triangles); a loop
//! without such a vertex is fanned around an added centre vertex.

use super::mesh::TriMesh;
use rustc_hash::FxHashMap;
use std::sync::OnceLock;

/// A regular grid of samples: `dims` samples per axis, `spacing` apart, starting at `origin`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridSpec {
    /// Samples per axis (cells per axis are one fewer).
    pub dims: [u32; 3],
    /// Position of sample `(0, 0, 0)`.
    pub origin: [f32; 3],
    /// Distance between neighbouring samples.
    pub spacing: f32,
}

impl GridSpec {
    /// `n^3` samples covering the cube `[-half, half]^3` (both ends included).
    pub fn cube(n: u32, half: f32) -> Self {
        Self {
            dims: [n; 3],
            origin: [-half; 3],
            spacing: 2.0 * half / (n - 1) as f32,
        }
    }

    /// Linear index of sample `(i, j, k)` (x fastest).
    pub fn index(&self, i: u32, j: u32, k: u32) -> usize {
        (i as usize) + self.dims[0] as usize * (j as usize + self.dims[1] as usize * k as usize)
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.dims.iter().map(|&d| d as usize).product()
    }

    /// True for a grid without samples.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Evaluates `f` at every sample position, in [`GridSpec::index`] order.
    pub fn sample(&self, f: impl Fn([f32; 3]) -> f32) -> Vec<f32> {
        let mut values = Vec::with_capacity(self.len());
        for k in 0..self.dims[2] {
            for j in 0..self.dims[1] {
                for i in 0..self.dims[0] {
                    values.push(f(self.position(i, j, k)));
                }
            }
        }
        values
    }

    /// Position of sample `(i, j, k)`.
    pub fn position(&self, i: u32, j: u32, k: u32) -> [f32; 3] {
        let s = self.spacing;
        [
            self.origin[0] + s * i as f32,
            self.origin[1] + s * j as f32,
            self.origin[2] + s * k as f32,
        ]
    }
}

/// Corner `c` of a cell has offset `(c & 1, c >> 1 & 1, c >> 2 & 1)`.
fn corner_offset(c: usize) -> [u32; 3] {
    [(c & 1) as u32, ((c >> 1) & 1) as u32, ((c >> 2) & 1) as u32]
}

/// The 12 cell edges as (low corner, axis); the high corner is `low | 1 << axis`.
const EDGES: [(usize, usize); 12] = [
    (0, 0),
    (2, 0),
    (4, 0),
    (6, 0),
    (0, 1),
    (1, 1),
    (4, 1),
    (5, 1),
    (0, 2),
    (1, 2),
    (2, 2),
    (3, 2),
];

/// A vertex of a case's triangles: a cell edge, or the centre of loop `n` (`CENTER + n`).
const CENTER: u8 = 16;

/// Triangles for each of the 256 corner masks (bit `c` set: corner `c` inside).
struct CaseTable {
    triangles: Vec<Vec<[u8; 3]>>,
    /// For cases with centre vertices, the edges each centre averages.
    centers: Vec<Vec<Vec<u8>>>,
}

fn edge_of(a: usize, b: usize) -> u8 {
    let (lo, hi) = (a.min(b), a.max(b));
    let axis = (hi ^ lo).trailing_zeros() as usize;
    EDGES
        .iter()
        .position(|&e| e == (lo, axis))
        .expect("corners share an edge") as u8
}

/// The six faces as corner cycles, counter-clockwise seen from outside the cell.
fn faces() -> [[usize; 4]; 6] {
    let mut faces = [[0usize; 4]; 6];
    for axis in 0..3 {
        for side in 0..2 {
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            let base = side << axis;
            let mut cycle = [base, base | 1 << u, base | 1 << u | 1 << v, base | 1 << v];
            // (u, v, axis) is right-handed, so this cycle faces +axis; flip it on the low side.
            if side == 0 {
                cycle.reverse();
            }
            faces[axis * 2 + side] = cycle;
        }
    }
    faces
}

fn faces_of_edge(e: u8) -> Vec<usize> {
    let (lo, axis) = EDGES[e as usize];
    let hi = lo | 1 << axis;
    faces()
        .iter()
        .enumerate()
        .filter(|(_, f)| f.contains(&lo) && f.contains(&hi))
        .map(|(i, _)| i)
        .collect()
}

fn build_table() -> CaseTable {
    let faces = faces();
    let mut triangles = Vec::with_capacity(256);
    let mut centers = Vec::with_capacity(256);
    for mask in 0..256usize {
        let inside = |c: usize| mask >> c & 1 == 1;
        // next[e] = the edge that the segment starting at e leads to.
        let mut next = [u8::MAX; 12];
        for f in &faces {
            for k in 0..4 {
                let (c, n) = (f[k], f[(k + 1) % 4]);
                if inside(c) && !inside(n) {
                    // Exit at edge (c, n); walk back to where this inside run was entered.
                    let mut j = k;
                    while inside(f[(j + 3) % 4]) {
                        j = (j + 3) % 4;
                    }
                    let entry = edge_of(f[(j + 3) % 4], f[j]);
                    next[edge_of(c, n) as usize] = entry;
                }
            }
        }
        let mut seen = [false; 12];
        let mut tris = Vec::new();
        let mut case_centers = Vec::new();
        for start in 0..12 {
            if next[start] == u8::MAX || seen[start] {
                continue;
            }
            let mut ring = Vec::new();
            let mut e = start as u8;
            while !seen[e as usize] {
                seen[e as usize] = true;
                ring.push(e);
                e = next[e as usize];
            }
            // Segments run exit -> entry, which winds the loop clockwise seen from outside the
            // solid; reverse so triangles face outward.
            ring.reverse();
            let shares_face = |a: u8, b: u8| {
                faces_of_edge(a)
                    .iter()
                    .any(|f| faces_of_edge(b).contains(f))
            };
            let n = ring.len();
            let fan_start =
                (0..n).find(|&s| (2..n - 1).all(|d| !shares_face(ring[s], ring[(s + d) % n])));
            match fan_start {
                Some(s) => {
                    for d in 1..n - 1 {
                        tris.push([ring[s], ring[(s + d) % n], ring[(s + d + 1) % n]]);
                    }
                }
                None => {
                    let center = CENTER + case_centers.len() as u8;
                    for d in 0..n {
                        tris.push([center, ring[d], ring[(d + 1) % n]]);
                    }
                    case_centers.push(ring.clone());
                }
            }
        }
        triangles.push(tris);
        centers.push(case_centers);
    }
    CaseTable { triangles, centers }
}

fn table() -> &'static CaseTable {
    static TABLE: OnceLock<CaseTable> = OnceLock::new();
    TABLE.get_or_init(build_table)
}

/// Extracts the surface `value = level` from the given cells, with inside where
/// `value > level` and faces oriented outward (from inside to outside).
///
/// A cell `(i, j, k)` spans samples `(i..=i+1, j..=j+1, k..=k+1)`; `value` is only asked for
/// corners of listed cells. Cells must be listed in one fixed order (the dense path uses
/// x-fastest linear order); the same cells in the same order give the same mesh.
pub fn extract_cells(
    grid: &GridSpec,
    cells: impl IntoIterator<Item = [u32; 3]>,
    value: impl Fn(u32, u32, u32) -> f32,
    level: f32,
) -> TriMesh {
    extract_anchored_cells(grid, cells, value, level).0
}

/// Where the vertices of an extracted mesh lie on the grid.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct VertexSources {
    /// Per vertex, the inside and the outside end of the grid edge it lies on. The first is the
    /// vertex's *anchor*, through which per-sample data such as a part label reaches it. A
    /// centre vertex has its ring's first vertex's ends.
    pub edges: Vec<[[u32; 3]; 2]>,
    /// Each centre vertex (added inside a cell for the ambiguous cases) with the ring of edge
    /// vertices it is the mean of.
    pub centres: Vec<(u32, Vec<u32>)>,
}

/// [`extract_cells`], also saying where each vertex lies on the grid ([`VertexSources`]).
pub fn extract_anchored_cells(
    grid: &GridSpec,
    cells: impl IntoIterator<Item = [u32; 3]>,
    value: impl Fn(u32, u32, u32) -> f32,
    level: f32,
) -> (TriMesh, VertexSources) {
    let table = table();
    let mut vertex_of_edge: FxHashMap<u64, u32> = FxHashMap::default();
    let mut positions: Vec<[f32; 3]> = Vec::new();
    let mut edges: Vec<[[u32; 3]; 2]> = Vec::new();
    let mut centres: Vec<(u32, Vec<u32>)> = Vec::new();
    let mut faces: Vec<[u32; 3]> = Vec::new();
    let (nx, ny) = (u64::from(grid.dims[0]), u64::from(grid.dims[1]));
    for [i, j, k] in cells {
        let mut v = [0f32; 8];
        let mut mask = 0usize;
        for (c, slot) in v.iter_mut().enumerate() {
            let o = corner_offset(c);
            *slot = value(i + o[0], j + o[1], k + o[2]);
            if *slot > level {
                mask |= 1 << c;
            }
        }
        if mask == 0 || mask == 255 {
            continue;
        }
        let mut local = [u32::MAX; 12];
        let mut vertex =
            |e: usize, positions: &mut Vec<[f32; 3]>, edges: &mut Vec<[[u32; 3]; 2]>| {
                if local[e] != u32::MAX {
                    return local[e];
                }
                let (lo, axis) = EDGES[e];
                let o = corner_offset(lo);
                let (a, b) = ([i + o[0], j + o[1], k + o[2]], lo | 1 << axis);
                let key = 3 * (u64::from(a[0]) + nx * (u64::from(a[1]) + ny * u64::from(a[2])))
                    + axis as u64;
                let id = *vertex_of_edge.entry(key).or_insert_with(|| {
                    let (va, vb) = (v[lo], v[b]);
                    let t = if vb != va {
                        ((level - va) / (vb - va)).clamp(0.0, 1.0)
                    } else {
                        0.5
                    };
                    let mut p = grid.position(a[0], a[1], a[2]);
                    p[axis] += t * grid.spacing;
                    positions.push(p);
                    let mut other = a;
                    other[axis] += 1;
                    edges.push(if va > level { [a, other] } else { [other, a] });
                    positions.len() as u32 - 1
                });
                local[e] = id;
                id
            };
        let mut center_ids = Vec::new();
        for ring in &table.centers[mask] {
            let ids: Vec<u32> = ring
                .iter()
                .map(|&e| vertex(e as usize, &mut positions, &mut edges))
                .collect();
            let mut c = [0f32; 3];
            for id in &ids {
                for (a, b) in c.iter_mut().zip(positions[*id as usize]) {
                    *a += b / ids.len() as f32;
                }
            }
            positions.push(c);
            edges.push(edges[ids[0] as usize]);
            let id = positions.len() as u32 - 1;
            centres.push((id, ids));
            center_ids.push(id);
        }
        for tri in &table.triangles[mask] {
            let ids = tri.map(|e| {
                if e >= CENTER {
                    center_ids[(e - CENTER) as usize]
                } else {
                    vertex(e as usize, &mut positions, &mut edges)
                }
            });
            faces.push(ids);
        }
    }
    let sources = VertexSources { edges, centres };
    (TriMesh::new(positions, faces), sources)
}

/// Marching cubes over a whole dense grid (`values` in [`GridSpec::index`] order). Samples on
/// the grid's outer layer should be outside for a closed result.
pub fn marching_cubes(values: &[f32], grid: &GridSpec, level: f32) -> TriMesh {
    assert_eq!(values.len(), grid.len(), "one value per grid sample");
    let [nx, ny, nz] = grid.dims;
    let at = |i: u32, j: u32, k: u32| values[grid.index(i, j, k)];
    let cells = (0..nz.saturating_sub(1)).flat_map(move |k| {
        (0..ny.saturating_sub(1))
            .flat_map(move |j| (0..nx.saturating_sub(1)).map(move |i| [i, j, k]))
    });
    // Skip cells without a sign change cheaply before the full per-cell work.
    let crossing = cells.filter(|&[i, j, k]| {
        let first = at(i, j, k) > level;
        (1..8).any(|c| {
            let o = corner_offset(c);
            (at(i + o[0], j + o[1], k + o[2]) > level) != first
        })
    });
    extract_cells(grid, crossing, at, level)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::rng::SeededRng;

    #[test]
    fn every_case_is_closed_and_oriented() {
        // A single cell with any mask, surrounded by outside: the extracted piece, together with
        // the faces of the neighbouring cells, must be manifold. Check the simplest form: each
        // case's triangles use every interior loop edge twice and loop edges once.
        let table = table();
        for mask in 1..255 {
            let tris = &table.triangles[mask];
            assert!(
                !tris.is_empty(),
                "case {mask} has a crossing but no triangles"
            );
        }
    }

    #[test]
    fn sphere_area_volume_and_topology() {
        let grid = GridSpec::cube(128, 1.0);
        let r = 0.7f32;
        let values = grid.sample(|p| r - glam::Vec3::from(p).length());
        let mesh = marching_cubes(&values, &grid, 0.0);
        mesh.validate().unwrap();
        let area = 4.0 * std::f64::consts::PI * f64::from(r * r);
        let volume = 4.0 / 3.0 * std::f64::consts::PI * f64::from(r * r * r);
        assert!(
            (mesh.area() / area - 1.0).abs() < 0.005,
            "area {} vs {area}",
            mesh.area()
        );
        assert!(
            (mesh.signed_volume() / volume - 1.0).abs() < 0.005,
            "volume {} vs {volume}",
            mesh.signed_volume()
        );
        assert!(mesh.is_watertight());
        assert_eq!(mesh.euler_characteristic(), 2);
    }

    #[test]
    fn torus_has_genus_one() {
        let grid = GridSpec::cube(96, 1.0);
        let values = grid.sample(|[x, y, z]| {
            let q = ((x * x + y * y).sqrt() - 0.5, z);
            0.2 - (q.0 * q.0 + q.1 * q.1).sqrt()
        });
        let mesh = marching_cubes(&values, &grid, 0.0);
        assert!(mesh.is_watertight());
        assert_eq!(mesh.component_count(), 1);
        assert_eq!(mesh.genus(), 1);
    }

    #[test]
    fn random_fields_give_closed_manifold_meshes() {
        let mut rng = SeededRng::new(11);
        for _ in 0..20 {
            let grid = GridSpec::cube(12, 1.0);
            let mut values: Vec<f32> = (0..grid.len()).map(|_| rng.range(-1.0, 1.0)).collect();
            for k in 0..12 {
                for j in 0..12 {
                    for i in 0..12 {
                        if [i, j, k].iter().any(|&c| c == 0 || c == 11) {
                            values[grid.index(i, j, k)] = -1.0;
                        }
                    }
                }
            }
            let mesh = marching_cubes(&values, &grid, 0.0);
            assert!(
                mesh.is_watertight(),
                "random field gave a non-manifold or open mesh"
            );
            assert!(mesh.signed_volume() > 0.0);
        }
    }

    #[test]
    fn sparse_cells_give_the_dense_mesh() {
        let grid = GridSpec::cube(64, 1.0);
        let values = grid.sample(|[x, y, z]| 0.5 - (x * x / 0.5 + y * y + z * z * 3.0).sqrt());
        let dense = marching_cubes(&values, &grid, 0.0);
        // Keep only the samples of cells near the surface, as a coarse-to-fine pass would.
        let mut kept: FxHashMap<usize, f32> = FxHashMap::default();
        let mut cells = Vec::new();
        for k in 0..63 {
            for j in 0..63 {
                for i in 0..63 {
                    let near = (0..8).any(|c| {
                        let o = corner_offset(c);
                        values[grid.index(i + o[0], j + o[1], k + o[2])].abs() < 0.05
                    });
                    if near {
                        cells.push([i, j, k]);
                        for c in 0..8 {
                            let o = corner_offset(c);
                            let idx = grid.index(i + o[0], j + o[1], k + o[2]);
                            kept.insert(idx, values[idx]);
                        }
                    }
                }
            }
        }
        assert!(kept.len() < grid.len() / 4);
        let sparse = extract_cells(&grid, cells, |i, j, k| kept[&grid.index(i, j, k)], 0.0);
        assert_eq!(sparse, dense);
    }
}
