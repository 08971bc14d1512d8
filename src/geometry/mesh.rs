//! Indexed triangle meshes with optional per-vertex colours and per-face part labels.

use glam::Vec3;
use rustc_hash::FxHashMap;

/// Why a mesh cannot be used.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MeshError {
    /// No triangles at all.
    #[error("mesh has no faces")]
    Empty,
    /// A coordinate is NaN or infinite.
    #[error("vertex {vertex} has a non-finite coordinate {value}")]
    NonFinite {
        /// Index of the offending vertex.
        vertex: usize,
        /// The bad value.
        value: f32,
    },
    /// A face refers to a vertex that does not exist.
    #[error("face {face} refers to vertex {index}, but there are only {vertices} vertices")]
    IndexOutOfRange {
        /// Index of the offending face.
        face: usize,
        /// The bad vertex index.
        index: u32,
        /// Number of vertices.
        vertices: usize,
    },
    /// Every face has zero area, so there is no surface.
    #[error("all {faces} faces have zero area")]
    Degenerate {
        /// Number of faces.
        faces: usize,
    },
    /// Colour or label arrays do not match the vertex or face count.
    #[error("{what} has {got} entries, expected {expected}")]
    AttributeLength {
        /// Which attribute.
        what: &'static str,
        /// Entries present.
        got: usize,
        /// Entries expected.
        expected: usize,
    },
}

/// An indexed triangle mesh. Faces are counter-clockwise seen from outside.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriMesh {
    /// Vertex positions.
    pub positions: Vec<[f32; 3]>,
    /// Triangles as vertex indices.
    pub faces: Vec<[u32; 3]>,
    /// Optional linear RGB colour per vertex, each channel in `[0, 1]`.
    pub colors: Option<Vec<[f32; 3]>>,
    /// Optional part label per face (an index into `part_names` when that is non-empty).
    pub face_parts: Option<Vec<u16>>,
    /// Names of the part labels, if known.
    pub part_names: Vec<String>,
}

/// The similarity that [`TriMesh::normalize`] applied: `x_normalized = (x - center) * scale`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Normalization {
    /// Centre of the original bounding box.
    pub center: [f32; 3],
    /// Uniform scale factor.
    pub scale: f32,
}

impl Normalization {
    /// Maps a point of the original frame into the normalised frame.
    pub fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        ((Vec3::from(p) - Vec3::from(self.center)) * self.scale).to_array()
    }

    /// Maps a point of the normalised frame back into the original frame.
    pub fn invert(&self, p: [f32; 3]) -> [f32; 3] {
        (Vec3::from(p) / self.scale + Vec3::from(self.center)).to_array()
    }
}

impl TriMesh {
    /// A mesh from positions and faces, without attributes.
    pub fn new(positions: Vec<[f32; 3]>, faces: Vec<[u32; 3]>) -> Self {
        Self {
            positions,
            faces,
            ..Self::default()
        }
    }

    /// Checks that the mesh is usable: finite coordinates, indices in range, attributes of the
    /// right length and at least one face of non-zero area.
    pub fn validate(&self) -> Result<(), MeshError> {
        if self.faces.is_empty() {
            return Err(MeshError::Empty);
        }
        for (vertex, p) in self.positions.iter().enumerate() {
            if let Some(&value) = p.iter().find(|c| !c.is_finite()) {
                return Err(MeshError::NonFinite { vertex, value });
            }
        }
        let vertices = self.positions.len();
        for (face, f) in self.faces.iter().enumerate() {
            if let Some(&index) = f.iter().find(|&&i| i as usize >= vertices) {
                return Err(MeshError::IndexOutOfRange {
                    face,
                    index,
                    vertices,
                });
            }
        }
        if let Some(c) = &self.colors
            && c.len() != vertices
        {
            return Err(MeshError::AttributeLength {
                what: "vertex colours",
                got: c.len(),
                expected: vertices,
            });
        }
        if let Some(l) = &self.face_parts
            && l.len() != self.faces.len()
        {
            return Err(MeshError::AttributeLength {
                what: "face part labels",
                got: l.len(),
                expected: self.faces.len(),
            });
        }
        if (0..self.faces.len()).all(|f| self.face_area(f) <= 0.0) {
            return Err(MeshError::Degenerate {
                faces: self.faces.len(),
            });
        }
        Ok(())
    }

    /// The three corners of face `f`.
    pub fn triangle(&self, f: usize) -> [Vec3; 3] {
        self.faces[f].map(|i| Vec3::from(self.positions[i as usize]))
    }

    /// Area-weighted normal of face `f` (length = 2 x area).
    pub fn face_cross(&self, f: usize) -> Vec3 {
        let [a, b, c] = self.triangle(f);
        (b - a).cross(c - a)
    }

    /// Area of face `f`.
    pub fn face_area(&self, f: usize) -> f32 {
        0.5 * self.face_cross(f).length()
    }

    /// Total surface area.
    pub fn area(&self) -> f64 {
        (0..self.faces.len())
            .map(|f| f64::from(self.face_area(f)))
            .sum()
    }

    /// Signed enclosed volume (positive for a closed mesh with outward faces).
    pub fn signed_volume(&self) -> f64 {
        (0..self.faces.len())
            .map(|f| {
                let [a, b, c] = self.triangle(f).map(|v| v.as_dvec3());
                a.dot(b.cross(c)) / 6.0
            })
            .sum()
    }

    /// Axis-aligned bounding box `(min, max)`; `None` for a mesh without vertices.
    pub fn bounds(&self) -> Option<([f32; 3], [f32; 3])> {
        let first = Vec3::from(*self.positions.first()?);
        let (lo, hi) = self.positions.iter().fold((first, first), |(lo, hi), p| {
            (lo.min(Vec3::from(*p)), hi.max(Vec3::from(*p)))
        });
        Some((lo.to_array(), hi.to_array()))
    }

    /// Centres the bounding box at the origin and scales so that the farthest vertex lies at
    /// `radius` (the design notes use 0.9). Returns the similarity applied.
    pub fn normalize(&mut self, radius: f32) -> Normalization {
        let (lo, hi) = self.bounds().unwrap_or(([0.0; 3], [0.0; 3]));
        let center = (Vec3::from(lo) + Vec3::from(hi)) * 0.5;
        let far = self
            .positions
            .iter()
            .map(|p| (Vec3::from(*p) - center).length())
            .fold(0.0f32, f32::max);
        let scale = if far > 0.0 { radius / far } else { 1.0 };
        let n = Normalization {
            center: center.to_array(),
            scale,
        };
        for p in &mut self.positions {
            *p = n.apply(*p);
        }
        n
    }

    /// Appends another mesh (vertex indices are shifted; labels and colours are kept where both
    /// meshes carry them, otherwise dropped).
    pub fn append(&mut self, other: &TriMesh) {
        let offset = self.positions.len() as u32;
        let had_faces = !self.faces.is_empty();
        self.colors = match (self.colors.take(), &other.colors) {
            (Some(mut a), Some(b)) => {
                a.extend_from_slice(b);
                Some(a)
            }
            (None, Some(b)) if self.positions.is_empty() => Some(b.clone()),
            _ => None,
        };
        self.face_parts = match (self.face_parts.take(), &other.face_parts) {
            (Some(mut a), Some(b)) => {
                a.extend_from_slice(b);
                Some(a)
            }
            (None, Some(b)) if !had_faces => Some(b.clone()),
            _ => None,
        };
        self.positions.extend_from_slice(&other.positions);
        self.faces
            .extend(other.faces.iter().map(|f| f.map(|i| i + offset)));
    }

    /// Counts of each undirected edge's uses, keyed by (low, high) vertex index, with the
    /// number of uses in each direction.
    fn edge_uses(&self) -> FxHashMap<(u32, u32), (u32, u32)> {
        let mut edges: FxHashMap<(u32, u32), (u32, u32)> = FxHashMap::default();
        for f in &self.faces {
            for k in 0..3 {
                let (a, b) = (f[k], f[(k + 1) % 3]);
                let entry = edges.entry((a.min(b), a.max(b))).or_default();
                if a < b {
                    entry.0 += 1;
                } else {
                    entry.1 += 1;
                }
            }
        }
        edges
    }

    /// True when every edge is used by exactly two faces, once in each direction: a closed,
    /// edge-manifold, consistently oriented surface (possibly several components).
    pub fn is_watertight(&self) -> bool {
        !self.faces.is_empty()
            && self
                .edge_uses()
                .values()
                .all(|&(fwd, back)| fwd == 1 && back == 1)
    }

    /// Euler characteristic `V - E + F`, counting only vertices that faces use.
    pub fn euler_characteristic(&self) -> i64 {
        let mut used = vec![false; self.positions.len()];
        for f in &self.faces {
            for &i in f {
                used[i as usize] = true;
            }
        }
        let v = used.iter().filter(|&&u| u).count() as i64;
        v - self.edge_uses().len() as i64 + self.faces.len() as i64
    }

    /// Number of connected components (by shared vertices).
    pub fn component_count(&self) -> usize {
        self.face_pieces().1
    }

    /// The connected piece of every face (numbered from 0 in the order of their first faces)
    /// and the number of pieces.
    pub fn face_pieces(&self) -> (Vec<u32>, usize) {
        let mut parent: Vec<u32> = (0..self.positions.len() as u32).collect();
        fn find(parent: &mut [u32], mut x: u32) -> u32 {
            while parent[x as usize] != x {
                parent[x as usize] = parent[parent[x as usize] as usize];
                x = parent[x as usize];
            }
            x
        }
        for f in &self.faces {
            for k in 0..3 {
                let (a, b) = (find(&mut parent, f[k]), find(&mut parent, f[(k + 1) % 3]));
                parent[a as usize] = b;
            }
        }
        let mut number = vec![u32::MAX; self.positions.len()];
        let mut pieces = 0u32;
        let of_face = self
            .faces
            .iter()
            .map(|f| {
                let root = find(&mut parent, f[0]) as usize;
                if number[root] == u32::MAX {
                    number[root] = pieces;
                    pieces += 1;
                }
                number[root]
            })
            .collect();
        (of_face, pieces as usize)
    }

    /// Drops the pieces whose enclosed volume (signed: a cavity's counts negative) is under
    /// `fraction` of the whole mesh's in magnitude, with the vertices only they used;
    /// `vertex_labels` (empty, or one per vertex) is compacted alongside. Returns the number
    /// of pieces dropped. Slivers the decoder leaves beside thin parts go; a detached leg,
    /// a few percent of a chair, stays.
    pub fn drop_small_pieces(&mut self, fraction: f64, vertex_labels: &mut Vec<u16>) -> usize {
        if fraction <= 0.0 || self.faces.is_empty() {
            return 0;
        }
        let (piece_of_face, pieces) = self.face_pieces();
        let mut volume = vec![0f64; pieces];
        for (f, &piece) in piece_of_face.iter().enumerate() {
            let [a, b, c] = self.triangle(f).map(|v| v.as_dvec3());
            volume[piece as usize] += a.dot(b.cross(c)) / 6.0;
        }
        let total: f64 = volume.iter().sum::<f64>().abs();
        let keep: Vec<bool> = volume.iter().map(|v| v.abs() >= fraction * total).collect();
        let dropped = keep.iter().filter(|k| !**k).count();
        if dropped == 0 {
            return 0;
        }
        let kept_faces: Vec<usize> = (0..self.faces.len())
            .filter(|&f| keep[piece_of_face[f] as usize])
            .collect();
        let mut new_index = vec![u32::MAX; self.positions.len()];
        let mut order = Vec::new();
        let faces: Vec<[u32; 3]> = kept_faces
            .iter()
            .map(|&f| {
                self.faces[f].map(|v| {
                    if new_index[v as usize] == u32::MAX {
                        new_index[v as usize] = order.len() as u32;
                        order.push(v as usize);
                    }
                    new_index[v as usize]
                })
            })
            .collect();
        self.positions = order.iter().map(|&v| self.positions[v]).collect();
        if let Some(colors) = &mut self.colors {
            *colors = order.iter().map(|&v| colors[v]).collect();
        }
        if !vertex_labels.is_empty() {
            *vertex_labels = order.iter().map(|&v| vertex_labels[v]).collect();
        }
        if let Some(parts) = &mut self.face_parts {
            *parts = kept_faces.iter().map(|&f| parts[f]).collect();
        }
        self.faces = faces;
        dropped
    }

    /// Genus of a closed connected surface, from the Euler characteristic.
    pub fn genus(&self) -> i64 {
        (2 * self.component_count() as i64 - self.euler_characteristic()) / 2
    }

    /// Sets each vertex colour from the part of the first face that uses it ([`part_color`]).
    /// Vertices of faces without labels are grey.
    pub fn color_by_part(&mut self) {
        let mut colors = vec![[0.7, 0.7, 0.7]; self.positions.len()];
        let mut set = vec![false; self.positions.len()];
        if let Some(labels) = &self.face_parts {
            for (f, &label) in self.faces.iter().zip(labels) {
                for &v in f {
                    if !set[v as usize] {
                        set[v as usize] = true;
                        colors[v as usize] = part_color(label);
                    }
                }
            }
        }
        self.colors = Some(colors);
    }

    /// Merges vertices with bit-identical positions (files that split a mesh into groups often
    /// repeat the shared vertices). Colours of merged vertices come from the first occurrence.
    pub fn weld_identical(&mut self) {
        let mut first: FxHashMap<[u32; 3], u32> = FxHashMap::default();
        let mut remap = Vec::with_capacity(self.positions.len());
        let mut positions = Vec::new();
        let mut colors = self.colors.as_ref().map(|_| Vec::new());
        for (i, p) in self.positions.iter().enumerate() {
            let key = p.map(f32::to_bits);
            let id = *first.entry(key).or_insert_with(|| {
                positions.push(*p);
                if let (Some(out), Some(src)) = (colors.as_mut(), self.colors.as_ref()) {
                    out.push(src[i]);
                }
                positions.len() as u32 - 1
            });
            remap.push(id);
        }
        for f in &mut self.faces {
            *f = f.map(|i| remap.get(i as usize).copied().unwrap_or(u32::MAX));
        }
        self.positions = positions;
        self.colors = colors;
    }

    /// Splits the faces by part label: for each label, the sub-mesh of its faces.
    pub fn split_by_part(&self) -> Vec<(u16, TriMesh)> {
        let Some(labels) = &self.face_parts else {
            return Vec::new();
        };
        let mut by_label: std::collections::BTreeMap<u16, Vec<[u32; 3]>> = Default::default();
        for (f, &l) in self.faces.iter().zip(labels) {
            by_label.entry(l).or_default().push(*f);
        }
        by_label
            .into_iter()
            .map(|(l, faces)| (l, TriMesh::new(self.positions.clone(), faces)))
            .collect()
    }
}

/// An axis-aligned box `lo..hi` as 12 outward triangles, for tests.
#[cfg(test)]
pub(crate) fn cuboid(lo: [f32; 3], hi: [f32; 3]) -> TriMesh {
    let positions = (0..8u32)
        .map(|i| [0, 1, 2].map(|k| if (i >> k) & 1 == 1 { hi[k] } else { lo[k] }))
        .collect();
    let faces = vec![
        [0, 2, 1],
        [1, 2, 3],
        [4, 5, 6],
        [5, 7, 6],
        [0, 1, 4],
        [1, 5, 4],
        [2, 6, 3],
        [3, 6, 7],
        [0, 4, 2],
        [2, 4, 6],
        [1, 3, 5],
        [3, 7, 5],
    ];
    TriMesh::new(positions, faces)
}

/// Colour of part `label` in exported meshes and previews: a fixed, well-separated palette.
pub fn part_color(label: u16) -> [f32; 3] {
    const PALETTE: [[f32; 3]; 16] = [
        [0.90, 0.33, 0.24],
        [0.22, 0.56, 0.85],
        [0.38, 0.75, 0.33],
        [0.96, 0.73, 0.20],
        [0.61, 0.40, 0.80],
        [0.20, 0.75, 0.75],
        [0.93, 0.50, 0.70],
        [0.55, 0.55, 0.55],
        [0.70, 0.45, 0.25],
        [0.60, 0.80, 0.95],
        [0.75, 0.90, 0.45],
        [0.98, 0.60, 0.40],
        [0.40, 0.35, 0.65],
        [0.95, 0.85, 0.55],
        [0.30, 0.55, 0.40],
        [0.80, 0.25, 0.45],
    ];
    PALETTE[label as usize % PALETTE.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit cube `[0, 1]^3` with outward faces.
    pub(crate) fn cube() -> TriMesh {
        let p = (0..8)
            .map(|c| [(c & 1) as f32, ((c >> 1) & 1) as f32, ((c >> 2) & 1) as f32])
            .collect();
        let quads = [
            [0, 2, 3, 1],
            [4, 5, 7, 6],
            [0, 1, 5, 4],
            [2, 6, 7, 3],
            [0, 4, 6, 2],
            [1, 3, 7, 5],
        ];
        let faces = quads
            .iter()
            .flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
            .collect();
        TriMesh::new(p, faces)
    }

    #[test]
    fn cube_measures() {
        let m = cube();
        m.validate().unwrap();
        assert!((m.area() - 6.0).abs() < 1e-6);
        assert!((m.signed_volume() - 1.0).abs() < 1e-6);
        assert!(m.is_watertight());
        assert_eq!(m.euler_characteristic(), 2);
        assert_eq!(m.genus(), 0);
    }

    #[test]
    fn small_pieces_are_dropped_with_their_vertices_and_labels() {
        let mut m = cube();
        let mut sliver = cube();
        for p in &mut sliver.positions {
            *p = p.map(|x| 3.0 + 0.1 * x);
        }
        m.append(&sliver);
        m.face_parts = Some((0..m.faces.len() as u16).collect());
        let mut labels: Vec<u16> = (0..m.positions.len() as u16).collect();
        assert_eq!(m.face_pieces().1, 2);
        // The sliver holds 0.1% of the volume: kept at 0.05%, dropped at 0.5%.
        assert_eq!(m.clone().drop_small_pieces(0.0005, &mut labels.clone()), 0);
        let before = m.clone();
        assert_eq!(m.drop_small_pieces(0.005, &mut labels), 1);
        // The cube's 8 vertices and 12 faces are left, each vertex still with its label.
        assert_eq!((m.positions.len(), m.faces.len()), (8, 12));
        assert!(m.is_watertight() && (m.signed_volume() - 1.0).abs() < 1e-6);
        assert_eq!(m.face_parts, Some((0..12).collect()));
        for (p, &l) in m.positions.iter().zip(&labels) {
            assert_eq!(*p, before.positions[l as usize]);
        }
    }

    #[test]
    fn validation_names_the_problem() {
        let mut m = cube();
        m.positions[3][1] = f32::NAN;
        assert!(matches!(
            m.validate(),
            Err(MeshError::NonFinite { vertex: 3, .. })
        ));
        let mut m = cube();
        m.faces[2][0] = 99;
        assert_eq!(
            m.validate(),
            Err(MeshError::IndexOutOfRange {
                face: 2,
                index: 99,
                vertices: 8
            })
        );
        assert_eq!(TriMesh::default().validate(), Err(MeshError::Empty));
        let flat = TriMesh::new(
            vec![[0.0; 3], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]],
            vec![[0, 1, 2]],
        );
        assert_eq!(flat.validate(), Err(MeshError::Degenerate { faces: 1 }));
    }

    #[test]
    fn normalize_fits_the_sphere_and_is_invertible() {
        let mut m = cube();
        let n = m.normalize(0.9);
        let far = m
            .positions
            .iter()
            .map(|p| Vec3::from(*p).length())
            .fold(0.0f32, f32::max);
        assert!((far - 0.9).abs() < 1e-6);
        let back = n.invert(m.positions[7]);
        assert!(Vec3::from(back).abs_diff_eq(Vec3::ONE, 1e-6));
    }

    #[test]
    fn open_mesh_is_not_watertight() {
        let mut m = cube();
        m.faces.pop();
        assert!(!m.is_watertight());
        let mut flipped = cube();
        flipped.faces[0].swap(1, 2);
        assert!(!flipped.is_watertight());
    }
}
