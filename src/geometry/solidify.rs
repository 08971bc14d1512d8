//! Occupancy for meshes from the wild. A closed, outward mesh is inside where its winding
//! number exceeds 1/2. Anything else is repaired first: identical vertices welded, degenerate
//! and repeated faces dropped, each face-connected piece oriented consistently and outward,
//! holes closed with a fan from their centre where the cap is small beside the piece. Pieces
//! closed by that keep the winding-number test; pieces still open (single-sided sheets, open
//! shells) become thin solids: inside within half a sheet thickness of their faces, unless
//! they lie inside the closed pieces (internal faces, fins on an edge), where they add nothing.

use super::closest::TriangleTree;
use super::mesh::TriMesh;
use super::winding::WindingNumberTree;
use glam::Vec3;
use rustc_hash::FxHashMap;

/// How open meshes are made solid.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SolidifyOptions {
    /// Thickness given to open sheets, in the normalised frame (unit sphere x 0.9).
    pub sheet_thickness: f32,
    /// A hole is capped when the cap's area is at most this share of its piece's area: an
    /// open cushion bottom is 0.6 to 0.9 of the rest of a cushion, a flat sheet's rim cap its
    /// whole area (a capped flat sheet encloses nothing and stays a sheet anyway), a gently
    /// curved shell's just under it.
    pub max_cap_share: f32,
}

impl Default for SolidifyOptions {
    fn default() -> Self {
        Self {
            sheet_thickness: 0.02,
            max_cap_share: 0.9,
        }
    }
}

/// What repairing a mesh changed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Repairs {
    /// Vertices merged into others at the same position.
    pub welded: usize,
    /// Degenerate or repeated faces dropped.
    pub dropped: usize,
    /// Faces turned to agree with their neighbours or to face outward.
    pub reoriented: usize,
    /// Holes capped.
    pub capped: usize,
    /// Face-connected pieces in all.
    pub pieces: usize,
    /// Pieces left open and thickened as sheets.
    pub sheets: usize,
    /// Open pieces inside the closed ones, which add nothing.
    pub internal: usize,
}

impl std::fmt::Display for Repairs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "welded {} vertices, dropped {} faces, reoriented {} faces, capped {} holes, {} of {} pieces thickened as sheets, {} inside others",
            self.welded,
            self.dropped,
            self.reoriented,
            self.capped,
            self.sheets,
            self.pieces,
            self.internal
        )
    }
}

/// An occupancy test for a mesh: [`Solid::inside`].
pub struct Solid {
    closed: Option<WindingNumberTree>,
    sheets: TriangleTree,
    half_thickness: f32,
    /// `None` when the mesh was closed and outward as given (winding numbers alone).
    pub repairs: Option<Repairs>,
}

impl Solid {
    /// Prepares the occupancy of `mesh` (in the frame the points will be in).
    pub fn new(mesh: &TriMesh, options: &SolidifyOptions) -> Self {
        let half_thickness = 0.5 * options.sheet_thickness;
        if mesh.is_watertight() && pieces(mesh).iter().all(|p| volume(mesh, p) > 0.0) {
            return Self {
                closed: Some(WindingNumberTree::new(mesh)),
                sheets: TriangleTree::new(Vec::new()),
                half_thickness,
                repairs: None,
            };
        }
        let (repaired, sheet_pieces, mut repairs) = repair(mesh, options);
        let triangle =
            |f: usize| repaired.faces[f].map(|v| Vec3::from(repaired.positions[v as usize]));
        let sheet_faces: rustc_hash::FxHashSet<usize> =
            sheet_pieces.iter().flatten().copied().collect();
        let closed = TriMesh::new(
            repaired.positions.clone(),
            (0..repaired.faces.len())
                .filter(|f| !sheet_faces.contains(f))
                .map(|f| repaired.faces[f])
                .collect(),
        );
        let closed = (!closed.faces.is_empty()).then(|| WindingNumberTree::new(&closed));
        // Sheets whose faces' centres all lie inside the closed pieces are internal.
        let outside = |piece: &Vec<usize>| match &closed {
            None => true,
            Some(tree) => {
                let centres: Vec<[f32; 3]> = piece
                    .iter()
                    .map(|&f| (triangle(f).iter().sum::<Vec3>() / 3.0).to_array())
                    .collect();
                tree.inside(&centres).iter().any(|i| !i)
            }
        };
        let sheets: Vec<&Vec<usize>> = sheet_pieces.iter().filter(|p| outside(p)).collect();
        repairs.internal = sheet_pieces.len() - sheets.len();
        repairs.sheets = sheets.len();
        Self {
            closed,
            sheets: TriangleTree::new(sheets.into_iter().flatten().map(|&f| triangle(f)).collect()),
            half_thickness,
            repairs: Some(repairs),
        }
    }

    /// Inside labels: winding number above 1/2 for the closed pieces, or within half the
    /// sheet thickness of an open one.
    pub fn inside(&self, points: &[[f32; 3]]) -> Vec<bool> {
        let mut inside = match &self.closed {
            Some(tree) => tree.inside(points),
            None => vec![false; points.len()],
        };
        if !self.sheets.is_empty() {
            for (i, d) in inside.iter_mut().zip(self.sheets.distances(points)) {
                *i |= d <= self.half_thickness;
            }
        }
        inside
    }
}

/// Face-connected pieces: faces joined across edges that exactly two faces share.
fn pieces(mesh: &TriMesh) -> Vec<Vec<usize>> {
    let mut by_edge: FxHashMap<(u32, u32), Vec<usize>> = FxHashMap::default();
    for (i, f) in mesh.faces.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            by_edge.entry((a.min(b), a.max(b))).or_default().push(i);
        }
    }
    let mut parent: Vec<usize> = (0..mesh.faces.len()).collect();
    fn find(parent: &mut [usize], mut x: usize) -> usize {
        while parent[x] != x {
            parent[x] = parent[parent[x]];
            x = parent[x];
        }
        x
    }
    for faces in by_edge.values() {
        if let [f, g] = faces[..] {
            let (a, b) = (find(&mut parent, f), find(&mut parent, g));
            parent[a] = b;
        }
    }
    let mut groups: FxHashMap<usize, Vec<usize>> = FxHashMap::default();
    for f in 0..mesh.faces.len() {
        let root = find(&mut parent, f);
        groups.entry(root).or_default().push(f);
    }
    let mut out: Vec<Vec<usize>> = groups.into_values().collect();
    out.sort_by_key(|p| p[0]);
    out
}

fn volume(mesh: &TriMesh, faces: &[usize]) -> f64 {
    faces
        .iter()
        .map(|&f| {
            let [a, b, c] = mesh.triangle(f).map(|v| v.as_dvec3());
            a.dot(b.cross(c)) / 6.0
        })
        .sum()
}

fn area(mesh: &TriMesh, faces: &[usize]) -> f64 {
    faces.iter().map(|&f| f64::from(mesh.face_area(f))).sum()
}

/// Directed edges of `faces` whose undirected edge only one of them uses (the rims of the
/// piece's holes), as `from -> to` in face order.
fn rim(mesh: &TriMesh, faces: &[usize]) -> FxHashMap<u32, u32> {
    let mut uses: FxHashMap<(u32, u32), u32> = FxHashMap::default();
    for &f in faces {
        let t = mesh.faces[f];
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            *uses.entry((a.min(b), a.max(b))).or_default() += 1;
        }
    }
    let mut next = FxHashMap::default();
    for &f in faces {
        let t = mesh.faces[f];
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            if uses[&(a.min(b), a.max(b))] == 1 {
                next.insert(a, b);
            }
        }
    }
    next
}

/// Whether `faces` use every edge exactly twice, once in each direction.
fn is_closed(mesh: &TriMesh, faces: &[usize]) -> bool {
    let mut uses: FxHashMap<(u32, u32), i32> = FxHashMap::default();
    for &f in faces {
        let t = mesh.faces[f];
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            let e = uses.entry((a.min(b), a.max(b))).or_default();
            *e += if a < b { 1 } else { 100 };
        }
    }
    uses.values().all(|&u| u == 101)
}

/// The repaired mesh, its open (or flat) pieces as face lists, and what was done.
fn repair(mesh: &TriMesh, options: &SolidifyOptions) -> (TriMesh, Vec<Vec<usize>>, Repairs) {
    let mut repairs = Repairs::default();
    let mut m = TriMesh::new(mesh.positions.clone(), mesh.faces.clone());
    let before = m.positions.len();
    m.weld_identical();
    repairs.welded = before - m.positions.len();
    let mut seen = rustc_hash::FxHashSet::default();
    let count = m.faces.len();
    let positions = m.positions.clone();
    m.faces.retain(|f| {
        let mut key = *f;
        key.sort_unstable();
        let [a, b, c] = f.map(|v| Vec3::from(positions[v as usize]));
        key[0] != key[1]
            && key[1] != key[2]
            && (b - a).cross(c - a).length_squared() > 0.0
            && seen.insert(key)
    });
    repairs.dropped = count - m.faces.len();

    let groups = pieces(&m);
    repairs.pieces = groups.len();
    let mut sheets = Vec::new();
    for faces in &groups {
        repairs.reoriented += orient(&mut m, faces);
        let piece_area = area(&m, faces);
        let mut faces = faces.clone();
        let next = rim(&m, &faces);
        let mut visited = rustc_hash::FxHashSet::default();
        let mut starts: Vec<u32> = next.keys().copied().collect();
        starts.sort_unstable();
        for start in starts {
            if visited.contains(&start) {
                continue;
            }
            let mut rim_loop = vec![start];
            visited.insert(start);
            let mut at = next[&start];
            while at != start && !visited.contains(&at) {
                visited.insert(at);
                rim_loop.push(at);
                match next.get(&at) {
                    Some(&n) => at = n,
                    None => break,
                }
            }
            if at != start || rim_loop.len() < 3 {
                continue;
            }
            let centre = rim_loop
                .iter()
                .map(|&v| Vec3::from(m.positions[v as usize]))
                .sum::<Vec3>()
                / rim_loop.len() as f32;
            let fan: Vec<[Vec3; 3]> = (0..rim_loop.len())
                .map(|k| {
                    let (u, v) = (rim_loop[k], rim_loop[(k + 1) % rim_loop.len()]);
                    [m.positions[v as usize], m.positions[u as usize]]
                        .map(Vec3::from)
                        .into_iter()
                        .chain([centre])
                        .collect::<Vec<_>>()
                        .try_into()
                        .expect("three corners")
                })
                .collect();
            let cap_area: f64 = fan
                .iter()
                .map(|[a, b, c]| f64::from(0.5 * (*b - *a).cross(*c - *a).length()))
                .sum();
            if cap_area > f64::from(options.max_cap_share) * piece_area {
                continue;
            }
            let c = m.positions.len() as u32;
            m.positions.push(centre.to_array());
            for k in 0..rim_loop.len() {
                let (u, v) = (rim_loop[k], rim_loop[(k + 1) % rim_loop.len()]);
                faces.push(m.faces.len());
                m.faces.push([v, u, c]);
            }
            repairs.capped += 1;
        }
        let closed = is_closed(&m, &faces);
        let v = volume(&m, &faces);
        if v < 0.0 {
            for &f in &faces {
                m.faces[f].swap(1, 2);
            }
            repairs.reoriented += faces.len();
        }
        let flat = v.abs() < 0.1 * area(&m, &faces) * f64::from(0.5 * options.sheet_thickness);
        if !closed || flat {
            sheets.push(faces);
        }
    }
    (m, sheets, repairs)
}

/// Turns faces of one piece to agree with a breadth-first walk from its first face across
/// edges two faces share; returns how many were turned.
fn orient(mesh: &mut TriMesh, faces: &[usize]) -> usize {
    let mut by_edge: FxHashMap<(u32, u32), Vec<usize>> = FxHashMap::default();
    for &f in faces {
        let t = mesh.faces[f];
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            by_edge.entry((a.min(b), a.max(b))).or_default().push(f);
        }
    }
    let directed = |t: [u32; 3], a: u32, b: u32| (0..3).any(|k| t[k] == a && t[(k + 1) % 3] == b);
    let mut done = rustc_hash::FxHashSet::default();
    let mut turned = 0;
    let mut queue = std::collections::VecDeque::from([faces[0]]);
    done.insert(faces[0]);
    while let Some(f) = queue.pop_front() {
        let t = mesh.faces[f];
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            let Some([x, y]) = by_edge
                .get(&(a.min(b), a.max(b)))
                .and_then(|v| <[usize; 2]>::try_from(v.as_slice()).ok())
            else {
                continue;
            };
            let g = if x == f { y } else { x };
            if !done.insert(g) {
                continue;
            }
            // A consistent neighbour runs the shared edge the other way.
            if directed(mesh.faces[g], a, b) {
                mesh.faces[g].swap(1, 2);
                turned += 1;
            }
            queue.push_back(g);
        }
    }
    turned
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::SeededRng;
    use crate::geometry::mesh::cuboid;
    use crate::geometry::sampling::uniform_cube;

    fn in_box(p: [f32; 3], lo: [f32; 3], hi: [f32; 3]) -> bool {
        (0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k])
    }

    fn agreement(solid: &Solid, truth: impl Fn([f32; 3]) -> bool) -> f64 {
        let points = uniform_cube(20_000, 1.0, &mut SeededRng::new(2));
        let inside = solid.inside(&points);
        points
            .iter()
            .zip(&inside)
            .filter(|(p, i)| truth(**p) == **i)
            .count() as f64
            / points.len() as f64
    }

    const LO: [f32; 3] = [-0.5, -0.3, -0.4];
    const HI: [f32; 3] = [0.6, 0.2, 0.5];

    #[test]
    fn a_closed_box_needs_no_repair() {
        let solid = Solid::new(&cuboid(LO, HI), &SolidifyOptions::default());
        assert_eq!(solid.repairs, None);
        assert_eq!(agreement(&solid, |p| in_box(p, LO, HI)), 1.0);
    }

    #[test]
    fn flipped_inconsistent_open_and_unwelded_boxes_are_repaired() {
        let mut flipped = cuboid(LO, HI);
        for f in &mut flipped.faces {
            f.swap(1, 2);
        }
        let mut inconsistent = cuboid(LO, HI);
        for f in inconsistent.faces.iter_mut().step_by(3) {
            f.swap(1, 2);
        }
        let mut open_bottom = cuboid(LO, HI);
        open_bottom.faces.retain(|f| !f.iter().all(|&v| v & 2 == 0));
        let mut soup = cuboid(LO, HI);
        soup.positions = soup
            .faces
            .iter()
            .flatten()
            .map(|&v| soup.positions[v as usize])
            .collect();
        soup.faces = (0..12u32).map(|f| [3 * f, 3 * f + 1, 3 * f + 2]).collect();
        for (name, mesh) in [
            ("flipped", flipped),
            ("inconsistent", inconsistent),
            ("open bottom", open_bottom),
            ("soup", soup),
        ] {
            let solid = Solid::new(&mesh, &SolidifyOptions::default());
            let repairs = solid.repairs.expect("repaired");
            assert_eq!(repairs.sheets, 0, "{name}: {repairs}");
            assert!(
                agreement(&solid, |p| in_box(p, LO, HI)) > 0.9999,
                "{name}: {repairs}"
            );
        }
    }

    #[test]
    fn a_single_sheet_becomes_a_thin_solid() {
        // A seat modelled as one quad at y = 0.
        let sheet = TriMesh::new(
            vec![
                [-0.5, 0.0, -0.5],
                [0.5, 0.0, -0.5],
                [0.5, 0.0, 0.5],
                [-0.5, 0.0, 0.5],
            ],
            vec![[0, 2, 1], [0, 3, 2]],
        );
        let options = SolidifyOptions::default();
        let solid = Solid::new(&sheet, &options);
        let repairs = solid.repairs.unwrap();
        assert_eq!((repairs.sheets, repairs.capped), (1, 0), "{repairs}");
        let t = 0.5 * options.sheet_thickness;
        let inside = solid.inside(&[
            [0.1, 0.0, 0.2],
            [0.1, 0.9 * t, 0.2],
            [0.1, 1.1 * t, 0.2],
            [0.0, -0.5, 0.0],
        ]);
        assert_eq!(inside, vec![true, true, false, false]);
    }
}
