//! Coarse-to-fine surface extraction from an implicit function evaluated in batches.
//!
//! A dense coarse grid is evaluated first. At every level the cells the surface crosses
//! (corner values straddle the level) are found and the surface is *followed*: a crossing
//! cell face leads to the neighbour behind it, which is evaluated and added, until every piece
//! of surface seen is closed. Cells with a corner value within a band of the level (where
//! surface may appear only at finer levels; every doubling but the last) are split in eight
//! for the next level; every other crossing cell only seeds the next level's following with
//! the halves its straddling edges pass through, so the finer level evaluates the corners of
//! crossing cells alone. At the target resolution the crossing cells go to the sparse
//! marching cubes, so the mesh is identical to dense marching cubes at the same resolution
//! whenever every piece of surface is seen by a split cell or reached from a seed; a piece far
//! from any sample within the band can be missed. The grid's outer samples count as outside,
//! so the mesh is closed even where the shape is not.

use super::marching_cubes::{GridSpec, VertexSources, extract_anchored_cells};
use super::mesh::TriMesh;
use crate::limits::{Budget, Limit, LimitError};

/// Grid sizes of a coarse-to-fine extraction.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RefineOptions {
    /// Cells per axis of the dense first grid.
    pub coarse: u32,
    /// Cells per axis of the final grid: `coarse` times a power of two.
    pub resolution: u32,
    /// The grid covers `[-half, half]^3`.
    pub half: f32,
    /// Iso-level; inside is `value > level`.
    pub level: f32,
    /// Cells of the coarse grid with a corner value within this distance of the level are
    /// split even when the surface does not cross them, so surface that appears only at finer
    /// levels (a small piece between coarse samples) is still found; 0 only follows the
    /// surface of crossing cells. The band halves with every doubling, as the cells do: near
    /// the surface the value changes about in proportion to the distance, so what can hide
    /// between samples shrinks with their spacing. It is not applied at the last doubling (final cells are only
    /// reached by following the surface).
    pub band: f32,
    /// Secant steps that move each vertex along its grid edge toward the level crossing of the
    /// function itself (one query per vertex and step). Marching cubes places a vertex by
    /// linear interpolation of the edge's two values, which is exact only where the function is
    /// linear at the grid's scale: across a thin part whose logits rise steeply and then
    /// flatten just above the level, the vertices of the two faces follow the grid's phase
    /// and the surface shows terraces one or two cells apart. 0: interpolation alone, the
    /// mesh of dense marching cubes.
    pub vertex_steps: u32,
    /// Pieces of the mesh enclosing less than this fraction of its volume are dropped (the
    /// slivers a decoder leaves beside thin parts); 0 keeps every piece.
    pub min_piece: f32,
    /// The grid's limits: its resolution, and its memory at worst (every brick allocated),
    /// checked before anything is allocated.
    pub budget: Budget,
}

impl Default for RefineOptions {
    /// 256^3 cells over `[-1, 1]^3`, refined from 32^3, splitting coarse cells
    /// within 2 of level 0 (occupancy logits), finer ones within half of the coarser band; one
    /// secant step per vertex.
    /// From 16^3 the bundled model's training shapes give the same meshes, but an inverted
    /// chair whose parts are all thinner than the 16^3 spacing, with steep logits, was missed
    /// whole (no sample inside, none within the band). Pieces under 0.5% of the volume are
    /// dropped.
    fn default() -> Self {
        Self {
            coarse: 32,
            resolution: 256,
            half: 1.0,
            level: 0.0,
            band: 2.0,
            vertex_steps: 1,
            min_piece: 0.005,
            budget: Budget::default(),
        }
    }
}

/// Most vertex steps a caller may ask for (more only cost queries: three already put the
/// vertices of a saturating test surface within 1e-7 of it).
pub const MAX_VERTEX_STEPS: u32 = 8;

/// What an extraction evaluated.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ExtractionStats {
    /// Grid points evaluated.
    pub queries: usize,
    /// Points evaluated by the vertex steps ([`RefineOptions::vertex_steps`]).
    pub vertex_queries: usize,
    /// Points a dense grid at the final resolution would evaluate.
    pub dense_queries: usize,
    /// Crossing cells at the final resolution.
    pub surface_cells: usize,
    /// Whether the half `x <= 0` was extracted and mirrored.
    pub mirrored: bool,
    /// Pieces dropped as smaller than [`RefineOptions::min_piece`].
    pub dropped_pieces: usize,
}

/// Why options cannot be used.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RefineOptionsError {
    /// The grids do not nest.
    #[error("resolution {resolution} must be coarse ({coarse}) times a power of two, both >= 2")]
    Grid {
        /// Cells per axis of the first grid.
        coarse: u32,
        /// Cells per axis of the final grid.
        resolution: u32,
    },
    /// A number that must be finite (and the box size positive) is not.
    #[error(
        "{0} must be a finite number (the box size above 0, the band at least 0, the smallest piece a fraction in [0, 1))"
    )]
    NotFinite(&'static str),
    /// The grid is over its budget.
    #[error(transparent)]
    Limit(#[from] LimitError),
}

impl RefineOptions {
    /// Number of doublings from the coarse grid to the final one.
    pub fn doublings(&self) -> Result<u32, RefineOptionsError> {
        let err = RefineOptionsError::Grid {
            coarse: self.coarse,
            resolution: self.resolution,
        };
        if self.coarse < 2
            || self.resolution < self.coarse
            || !self.resolution.is_multiple_of(self.coarse)
        {
            return Err(err);
        }
        let ratio = self.resolution / self.coarse;
        if ratio.is_power_of_two() {
            Ok(ratio.trailing_zeros())
        } else {
            Err(err)
        }
    }

    /// Bytes the extraction's stores can reach: the brick directory, every brick's values,
    /// labels and known bits, and the finest cell set (in practice a few percent of the bricks
    /// are allocated; the bound is what is checked).
    pub fn memory_bound(&self) -> u64 {
        let side = u64::from(self.resolution) + 1;
        let bricks = side.div_ceil(u64::from(BRICK)).pow(3);
        let per_sample = 4 + 2; // value and label; the known bit is added below
        bricks * 4
            + bricks * BRICK_LEN as u64 * per_sample
            + bricks * BRICK_LEN as u64 / 8
            + u64::from(self.resolution).pow(3) / 8
    }

    /// Checks the grids nest, the numbers are finite and the budget holds, before anything is
    /// allocated or evaluated.
    pub fn check(&self) -> Result<u32, RefineOptionsError> {
        for (name, value, ok) in [
            ("half", self.half, self.half > 0.0),
            ("level", self.level, true),
            ("band", self.band, self.band >= 0.0),
            (
                "min_piece",
                self.min_piece,
                (0.0..1.0).contains(&self.min_piece),
            ),
        ] {
            if !value.is_finite() || !ok {
                return Err(RefineOptionsError::NotFinite(name));
            }
        }
        let doublings = self.doublings()?;
        self.budget.check(
            Limit::Resolution,
            "the extraction grid",
            u64::from(self.resolution),
        )?;
        self.budget.check(
            Limit::Memory,
            &format!("a {}^3 extraction grid", self.resolution),
            self.memory_bound(),
        )?;
        Ok(doublings)
    }

    /// The final grid.
    pub fn grid(&self) -> GridSpec {
        GridSpec::cube(self.resolution + 1, self.half)
    }

    /// The coarse grid's samples, the first the extraction evaluates, at their positions in
    /// the final grid; `mirrored`: only those with `x <= 0`, all that a mirrored extraction
    /// reads. A sample inside among them means the extraction finds surface, since a coarse
    /// cell with an inside and an outside corner is followed down to the final grid.
    pub fn coarse_samples(&self, mirrored: bool) -> Vec<[f32; 3]> {
        let grid = self.grid();
        let (coarse, step) = (self.coarse, self.resolution / self.coarse.max(1));
        let columns = if mirrored { coarse / 2 } else { coarse };
        (0..=columns)
            .flat_map(|i| {
                (0..=coarse).flat_map(move |j| {
                    (0..=coarse).map(move |k| grid.position(i * step, j * step, k * step))
                })
            })
            .collect()
    }
}

/// Samples per brick edge of [`SampleStore`].
const BRICK: u32 = 8;
/// Samples per brick.
const BRICK_LEN: usize = (BRICK * BRICK * BRICK) as usize;

/// Sample values of one extraction, keyed by final-grid sample coordinates: bricks of 8^3
/// samples, allocated only where the extraction goes (a 256^3 refinement touches a few
/// percent of them), found through a dense directory, so a look-up is two array reads.
struct SampleStore {
    /// Bricks per axis.
    bricks: u32,
    /// Brick number plus one per directory slot (x fastest); 0: not allocated.
    directory: Vec<u32>,
    /// `BRICK_LEN` values per allocated brick.
    values: Vec<f32>,
    /// A label per value; empty for a function without labels.
    labels: Vec<u16>,
    /// Whether the function gives labels (so bricks carry a label per value).
    labelled: bool,
    /// One bit per value: evaluated (or queued for evaluation).
    known: Vec<u64>,
    /// For a mirror-symmetric function, the sample index of the plane `x = 0`: a sample
    /// beyond it is stored as (and read from) its mirror image.
    plane: Option<u32>,
}

impl SampleStore {
    /// An empty store for `side` samples per axis, with a label per value when `labelled`.
    fn new(side: u32, labelled: bool, plane: Option<u32>) -> Self {
        let bricks = side.div_ceil(BRICK);
        Self {
            bricks,
            directory: vec![0; (bricks as usize).pow(3)],
            values: Vec::new(),
            labels: Vec::new(),
            labelled,
            known: Vec::new(),
            plane,
        }
    }

    /// The sample whose value `p` has: `p` itself, or its mirror image across the plane.
    fn canonical(&self, [i, j, k]: [u32; 3]) -> [u32; 3] {
        match self.plane {
            Some(plane) if i > plane => [2 * plane - i, j, k],
            _ => [i, j, k],
        }
    }

    fn slot_of(&self, p: [u32; 3]) -> (usize, usize) {
        let [i, j, k] = self.canonical(p);
        let b = BRICK;
        let brick = (i / b) + self.bricks * ((j / b) + self.bricks * (k / b));
        let within = (i % b) + b * ((j % b) + b * (k % b));
        (brick as usize, within as usize)
    }

    /// Where the value of `p` is stored; panics when `p` was never evaluated.
    fn at(&self, p: [u32; 3]) -> usize {
        let (brick, within) = self.slot_of(p);
        let n = self.directory[brick];
        assert!(n > 0, "sample {p:?} read before it was evaluated");
        (n as usize - 1) * BRICK_LEN + within
    }

    /// The value at `p`.
    fn value(&self, p: [u32; 3]) -> f32 {
        self.values[self.at(p)]
    }

    /// The label at `p`.
    fn label(&self, p: [u32; 3]) -> u16 {
        self.labels[self.at(p)]
    }

    /// Marks `p` as known; true when it was not before (so the caller evaluates it).
    fn claim(&mut self, p: [u32; 3]) -> bool {
        let (brick, within) = self.slot_of(p);
        if self.directory[brick] == 0 {
            self.values.resize(self.values.len() + BRICK_LEN, 0.0);
            if self.labelled {
                self.labels.resize(self.labels.len() + BRICK_LEN, 0);
            }
            self.known.resize(self.known.len() + BRICK_LEN / 64, 0);
            self.directory[brick] = (self.values.len() / BRICK_LEN) as u32;
        }
        let at = (self.directory[brick] as usize - 1) * BRICK_LEN + within;
        let (word, bit) = (at / 64, 1u64 << (at % 64));
        let new = self.known[word] & bit == 0;
        self.known[word] |= bit;
        new
    }

    /// Stores the value (and label, in a labelled store) of a claimed sample.
    fn set(&mut self, p: [u32; 3], value: f32, label: Option<u16>) {
        let at = self.at(p);
        self.values[at] = value;
        if let Some(label) = label {
            self.labels[at] = label;
        }
    }
}

/// A set of cells of one level (lowest corners `step` apart), one bit per cell.
struct CellSet {
    /// Cells per axis at this level.
    side: usize,
    step: u32,
    bits: Vec<u64>,
}

impl CellSet {
    fn new(n: u32, step: u32) -> Self {
        let side = (n / step) as usize;
        Self {
            side,
            step,
            bits: vec![0; side.pow(3).div_ceil(64)],
        }
    }

    /// Adds `cell`; true when it was not in the set.
    fn insert(&mut self, [i, j, k]: [u32; 3]) -> bool {
        let s = self.step;
        let at = (i / s) as usize + self.side * ((j / s) as usize + self.side * (k / s) as usize);
        let (word, bit) = (at / 64, 1u64 << (at % 64));
        let new = self.bits[word] & bit == 0;
        self.bits[word] |= bit;
        new
    }
}

/// The samples of one extraction and the function that evaluates them: one value per point
/// and one label per point, or no labels at all.
struct Samples<F> {
    store: SampleStore,
    grid: GridSpec,
    eval: F,
    queries: usize,
    level: f32,
}

impl<F: FnMut(&[[f32; 3]]) -> (Vec<f32>, Vec<u16>)> Samples<F> {
    fn inside(&self, p: [u32; 3]) -> bool {
        self.store.value(p) > self.level
    }

    /// Evaluates every corner of `cells` (size `step`) not evaluated yet, in one batch, in the
    /// order the cells first reach them.
    fn fill(&mut self, cells: &[[u32; 3]], step: u32) {
        self.fill_points(cells.iter().flat_map(|&cell| corners(cell, step)));
    }

    /// Evaluates every point of `points` not evaluated yet, in one batch, in order.
    fn fill_points(&mut self, points: impl Iterator<Item = [u32; 3]>) {
        let mut missing: Vec<[u32; 3]> = Vec::new();
        for p in points {
            let p = self.store.canonical(p);
            if self.store.claim(p) {
                missing.push(p);
            }
        }
        let positions: Vec<[f32; 3]> = missing
            .iter()
            .map(|&[i, j, k]| self.grid.position(i, j, k))
            .collect();
        let (values, labels) = (self.eval)(&positions);
        assert_eq!(values.len(), missing.len(), "one value per point");
        let expected = if self.store.labelled {
            missing.len()
        } else {
            0
        };
        assert_eq!(
            labels.len(),
            expected,
            "one label per point, or none when unlabelled"
        );
        self.queries += missing.len();
        let last = self.grid.dims.map(|d| d - 1);
        for (i, (p, v)) in missing.into_iter().zip(values).enumerate() {
            // The grid's outer samples count as outside (the level itself is outside), so a
            // surface that reaches the bounds is closed there, cut flat by the box.
            let on_bounds = (0..3).any(|a| p[a] == 0 || p[a] == last[a]);
            let v = if on_bounds { v.min(self.level) } else { v };
            self.store.set(p, v, labels.get(i).copied());
        }
    }

    fn crossing(&self, cell: [u32; 3], step: u32) -> bool {
        let first = self.inside(cell);
        corners(cell, step).skip(1).any(|p| self.inside(p) != first)
    }

    /// The halves of `cells` (size `step`) to follow the surface from at the next level: every
    /// edge of a cell whose ends straddle the level has its midpoint evaluated, and the half
    /// edge that still straddles names the half cell it bounds, which the surface crosses.
    /// Following the surface from these evaluates the corners of crossing cells only, where
    /// splitting every cell in eight also evaluates the halves the surface misses (for the
    /// bundled chair at 256^3, a fifth of the grid's queries).
    fn seeds(&mut self, cells: &[[u32; 3]], step: u32, n: u32) -> Vec<[u32; 3]> {
        let half = step / 2;
        let straddling: Vec<([u32; 3], usize, [u32; 3])> = cells
            .iter()
            .flat_map(|&cell| cell_edges(cell, step).map(move |(a, axis)| (cell, axis, a)))
            .filter(|&(_, axis, a)| {
                let mut b = a;
                b[axis] += step;
                self.inside(a) != self.inside(b)
            })
            .collect();
        self.fill_points(straddling.iter().map(|&(_, axis, mut a)| {
            a[axis] += half;
            a
        }));
        let mut seen = CellSet::new(n, half);
        let mut seeds = Vec::new();
        for (cell, axis, a) in straddling {
            let mut mid = a;
            mid[axis] += half;
            let mut seed = std::array::from_fn(|x| {
                if a[x] == cell[x] {
                    cell[x]
                } else {
                    cell[x] + half
                }
            });
            if self.inside(a) == self.inside(mid) {
                seed[axis] = mid[axis];
            } else {
                seed[axis] = a[axis];
            }
            if seen.insert(seed) {
                seeds.push(seed);
            }
        }
        seeds
    }

    /// Whether a corner of `cell` lies within `band` of the level.
    fn near(&self, cell: [u32; 3], step: u32, band: f32) -> bool {
        corners(cell, step).any(|p| (self.store.value(p) - self.level).abs() < band)
    }

    /// The crossing cells among `cells`, completed by following the surface: a face whose
    /// corners straddle the level is shared with a neighbour that the surface must cross too,
    /// so neighbours are added (and evaluated) until no crossing face leads outside the set.
    fn follow_surface(&mut self, cells: Vec<[u32; 3]>, step: u32, n: u32) -> Vec<[u32; 3]> {
        self.fill(&cells, step);
        let mut seen = CellSet::new(n, step);
        for &c in &cells {
            seen.insert(c);
        }
        let mut wave: Vec<[u32; 3]> = cells;
        let mut crossing = Vec::new();
        while !wave.is_empty() {
            let found: Vec<[u32; 3]> = wave
                .into_iter()
                .filter(|&c| self.crossing(c, step))
                .collect();
            let mut next = Vec::new();
            for &cell in &found {
                for (axis, high) in (0..3).flat_map(|a| [(a, false), (a, true)]) {
                    if !self.face_straddles(cell, step, axis, high) {
                        continue;
                    }
                    let c = cell[axis];
                    let moved = if high {
                        c.checked_add(step).filter(|&x| x < n)
                    } else {
                        c.checked_sub(step)
                    };
                    if let Some(x) = moved {
                        let mut neighbour = cell;
                        neighbour[axis] = x;
                        if seen.insert(neighbour) {
                            next.push(neighbour);
                        }
                    }
                }
            }
            crossing.extend(found);
            self.fill(&next, step);
            wave = next;
        }
        crossing.sort_unstable_by_key(|&[i, j, k]| (k, j, i));
        crossing
    }

    /// Whether the face of `cell` normal to `axis` (low or high side) has corners on both sides.
    fn face_straddles(&self, cell: [u32; 3], step: u32, axis: usize, high: bool) -> bool {
        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
        let corner = |a: u32, b: u32| {
            let mut p = cell;
            if high {
                p[axis] += step;
            }
            p[u] += a * step;
            p[v] += b * step;
            self.inside(p)
        };
        let first = corner(0, 0);
        [(1, 0), (0, 1), (1, 1)]
            .iter()
            .any(|&(a, b)| corner(a, b) != first)
    }
}

/// Extracts the surface `value = level` of a function evaluated in batches by `eval` (one value
/// per point, in order). Faces are oriented outward, as [`extract_cells`]. The mesh is always
/// closed: samples on the grid's outer faces count as outside, so a shape reaching past
/// `[-half, half]^3` is cut flat at the box (its vertices there lie on the box faces).
pub fn extract_coarse_to_fine(
    options: &RefineOptions,
    mut eval: impl FnMut(&[[f32; 3]]) -> Vec<f32>,
) -> Result<(TriMesh, ExtractionStats), RefineOptionsError> {
    let mut eval = |p: &[[f32; 3]]| (eval(p), Vec::new());
    let (mesh, _, stats) = extract(options, false, None, &mut eval)?;
    Ok((mesh, stats))
}

/// [`extract_coarse_to_fine`] for a function that also gives a label per point (`eval` returns
/// one value and one label per point); each vertex takes the label of the inside end of the
/// grid edge it lies on, at most one final cell away. Returns the mesh, a label per vertex and
/// the statistics.
///
/// With `mirror` (the mirror image of each label under `x -> -x`; the resolution even), the
/// function is taken to be mirror-symmetric: only samples with `x <= 0` are evaluated, the
/// surface of that half is extracted and mirrored onto the other (its vertices on the plane
/// `x = 0` shared, its labels mapped through `mirror`), so the mesh is exactly symmetric and
/// costs about half the queries. An odd resolution extracts the whole grid.
pub fn extract_labelled_coarse_to_fine(
    options: &RefineOptions,
    mirror: Option<&[u16]>,
    mut eval: impl FnMut(&[[f32; 3]]) -> (Vec<f32>, Vec<u16>),
) -> Result<(TriMesh, Vec<u16>, ExtractionStats), RefineOptionsError> {
    extract(options, true, mirror, &mut eval)
}

/// Refinement, marching cubes over the final crossing cells, the vertex steps, the mirror
/// image, then the small pieces dropped.
fn extract(
    options: &RefineOptions,
    labelled: bool,
    mirror: Option<&[u16]>,
    eval: &mut impl FnMut(&[[f32; 3]]) -> (Vec<f32>, Vec<u16>),
) -> Result<(TriMesh, Vec<u16>, ExtractionStats), RefineOptionsError> {
    let n = options.resolution;
    let plane = mirror.filter(|_| n.is_multiple_of(2)).map(|_| n / 2);
    let refined = refine(options, labelled, plane, &mut *eval)?;
    let cells = refined.surface.iter().copied();
    let (mut mesh, sources) = match plane {
        Some(plane) => extract_anchored_cells(
            &refined.grid,
            cells.filter(|c| c[0] < plane),
            |i, j, k| refined.store.value([i, j, k]),
            options.level,
        ),
        None => extract_anchored_cells(
            &refined.grid,
            cells,
            |i, j, k| refined.store.value([i, j, k]),
            options.level,
        ),
    };
    let mut stats = refined.stats;
    stats.vertex_queries = settle_vertices(&mut mesh, &sources, &refined, options, |p| eval(p).0);
    let mut labels = if labelled {
        sources
            .edges
            .iter()
            .map(|&[inside, _]| refined.store.label(inside))
            .collect()
    } else {
        Vec::new()
    };
    if let (Some(plane), Some(twins)) = (plane, mirror) {
        mirror_half(&mut mesh, &mut labels, &sources, plane, twins);
        stats.mirrored = true;
    }
    stats.dropped_pieces = mesh.drop_small_pieces(f64::from(options.min_piece), &mut labels);
    Ok((mesh, labels, stats))
}

/// Completes the surface of the half `x <= 0` with its mirror image: vertices on the plane
/// (both ends of their grid edge there) are put exactly at `x = 0` and shared, every other
/// vertex gets a mirrored copy with its label's twin, and every face a mirrored copy with its
/// winding reversed, so the result is closed where the half's boundary lies on the plane.
fn mirror_half(
    mesh: &mut TriMesh,
    labels: &mut Vec<u16>,
    sources: &VertexSources,
    plane: u32,
    twins: &[u16],
) {
    let count = mesh.positions.len();
    let mut is_centre = vec![false; count];
    for (c, _) in &sources.centres {
        is_centre[*c as usize] = true;
    }
    let mut image = vec![0u32; count];
    for v in 0..count {
        let [a, b] = sources.edges[v];
        if !is_centre[v] && a[0] == plane && b[0] == plane {
            mesh.positions[v][0] = 0.0;
            image[v] = v as u32;
        } else {
            let [x, y, z] = mesh.positions[v];
            image[v] = mesh.positions.len() as u32;
            mesh.positions.push([-x, y, z]);
            if !labels.is_empty() {
                let label = labels[v];
                labels.push(twins.get(label as usize).copied().unwrap_or(label));
            }
        }
    }
    let mirrored: Vec<[u32; 3]> = mesh
        .faces
        .iter()
        .map(|&[a, b, c]| [image[a as usize], image[c as usize], image[b as usize]])
        .collect();
    mesh.faces.extend(mirrored);
}

/// Moves every edge vertex toward the level crossing on its edge by `options.vertex_steps`
/// steps of regula falsi (the bracket shrinks to the side of the new sample that still
/// straddles the level), then puts every centre vertex back at the mean of its ring. Returns
/// the points evaluated.
fn settle_vertices(
    mesh: &mut TriMesh,
    sources: &VertexSources,
    refined: &Refined,
    options: &RefineOptions,
    mut eval: impl FnMut(&[[f32; 3]]) -> Vec<f32>,
) -> usize {
    if options.vertex_steps == 0 || mesh.positions.is_empty() {
        return 0;
    }
    let level = options.level;
    let mut is_edge = vec![true; mesh.positions.len()];
    for (c, _) in &sources.centres {
        is_edge[*c as usize] = false;
    }
    let moving: Vec<usize> = (0..mesh.positions.len()).filter(|&v| is_edge[v]).collect();
    let sample = |p: [u32; 3]| {
        (
            refined.grid.position(p[0], p[1], p[2]),
            refined.store.value(p),
        )
    };
    // (inside point, its value, outside point, its value) per moving vertex.
    let mut brackets: Vec<([f32; 3], f32, [f32; 3], f32)> = moving
        .iter()
        .map(|&v| {
            let [inside, outside] = sources.edges[v];
            let ((pi, vi), (po, vo)) = (sample(inside), sample(outside));
            (pi, vi, po, vo)
        })
        .collect();
    let mut queries = 0;
    for _ in 0..options.vertex_steps {
        let points: Vec<[f32; 3]> = moving.iter().map(|&v| mesh.positions[v]).collect();
        let values = eval(&points);
        queries += points.len();
        for ((&v, bracket), (&p, &f)) in moving
            .iter()
            .zip(&mut brackets)
            .zip(points.iter().zip(&values))
        {
            let (pi, vi, po, vo) = bracket;
            if f > level {
                (*pi, *vi) = (p, f);
            } else {
                (*po, *vo) = (p, f);
            }
            let t = if *vo != *vi {
                ((level - *vi) / (*vo - *vi)).clamp(0.0, 1.0)
            } else {
                0.5
            };
            mesh.positions[v] = std::array::from_fn(|a| pi[a] + t * (po[a] - pi[a]));
        }
    }
    for (c, ring) in &sources.centres {
        let mut mean = [0f32; 3];
        for &v in ring {
            for (m, x) in mean.iter_mut().zip(mesh.positions[v as usize]) {
                *m += x / ring.len() as f32;
            }
        }
        mesh.positions[*c as usize] = mean;
    }
    queries
}

/// The samples and final crossing cells of one refinement.
struct Refined {
    store: SampleStore,
    grid: GridSpec,
    surface: Vec<[u32; 3]>,
    stats: ExtractionStats,
}

/// Refines from the coarse grid to the final crossing cells; `labelled`: `eval` gives a label
/// per point, kept with its value.
fn refine(
    options: &RefineOptions,
    labelled: bool,
    plane: Option<u32>,
    eval: impl FnMut(&[[f32; 3]]) -> (Vec<f32>, Vec<u16>),
) -> Result<Refined, RefineOptionsError> {
    let doublings = options.check()?;
    let grid = options.grid();
    let n = options.resolution;
    let mut samples = Samples {
        store: SampleStore::new(n + 1, labelled, plane),
        grid,
        eval,
        queries: 0,
        level: options.level,
    };
    // Cells are named by their lowest corner in final-grid sample coordinates.
    let mut step = n / options.coarse;
    let mut cells: Vec<[u32; 3]> = (0..options.coarse)
        .flat_map(|k| {
            (0..options.coarse)
                .flat_map(move |j| (0..options.coarse).map(move |i| [i * step, j * step, k * step]))
        })
        .collect();
    let mut surface = samples.follow_surface(cells.clone(), step, n);
    let mut band = options.band;
    for doubling in 1..=doublings {
        // Cells within the band are split in eight: surface may hide between their samples.
        // The band stops before the last doubling: what it would still find there is surface
        // that no sample of the level before saw, under two final cells across.
        let mut split = CellSet::new(n, step);
        let near: Vec<[u32; 3]> = if band > 0.0 && doubling < doublings {
            cells
                .iter()
                .copied()
                .filter(|&c| samples.near(c, step, band) && split.insert(c))
                .collect()
        } else {
            Vec::new()
        };
        band /= 2.0;
        // Every other crossing cell's surface is followed from its seeds.
        let followed: Vec<[u32; 3]> = surface.into_iter().filter(|&c| split.insert(c)).collect();
        let seeds = samples.seeds(&followed, step, n);
        step /= 2;
        // The eight halves of a cell are the cells at its corners one step down.
        cells = near
            .iter()
            .flat_map(|&cell| corners(cell, step))
            .chain(seeds)
            .collect();
        surface = samples.follow_surface(cells.clone(), step, n);
    }
    let stats = ExtractionStats {
        queries: samples.queries,
        vertex_queries: 0,
        dense_queries: grid.len(),
        surface_cells: surface.len(),
        ..ExtractionStats::default()
    };
    Ok(Refined {
        store: samples.store,
        grid,
        surface,
        stats,
    })
}

/// The eight corners of the cell with lowest corner `[i, j, k]` and edge `step`, x fastest.
fn corners([i, j, k]: [u32; 3], step: u32) -> impl Iterator<Item = [u32; 3]> {
    (0..8u32).map(move |c| {
        [
            i + (c & 1) * step,
            j + ((c >> 1) & 1) * step,
            k + (c >> 2) * step,
        ]
    })
}

/// The twelve edges of the cell with lowest corner `cell` and edge `step`: each edge's lower
/// end and its axis.
fn cell_edges(cell: [u32; 3], step: u32) -> impl Iterator<Item = ([u32; 3], usize)> {
    (0..3).flat_map(move |axis| {
        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
        (0..4u32).map(move |c| {
            let mut a = cell;
            a[u] += (c & 1) * step;
            a[v] += (c >> 1) * step;
            (a, axis)
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::marching_cubes::marching_cubes;

    /// A sphere and a thin bar (1.3 coarse cells thick) as a signed function.
    fn shape(p: [f32; 3]) -> f32 {
        let sphere = 0.5 - (p[0] * p[0] + (p[1] - 0.2).powi(2) + p[2] * p[2]).sqrt();
        let bar = 0.04
            - p[0]
                .abs()
                .max((p[1] + 0.5).abs() - 0.3)
                .max((p[2] - 0.1).abs());
        sphere.max(bar)
    }

    /// Coarse-to-fine and dense marching cubes of [`shape`] with `options`.
    fn both(options: &RefineOptions) -> ((TriMesh, ExtractionStats), TriMesh) {
        let refined =
            extract_coarse_to_fine(options, |pts| pts.iter().map(|&p| shape(p)).collect()).unwrap();
        let grid = options.grid();
        (refined, marching_cubes(&grid.sample(shape), &grid, 0.0))
    }

    #[test]
    fn the_coarse_samples_are_evaluated_by_the_extraction() {
        let options = RefineOptions::default();
        let mut evaluated = std::collections::HashSet::new();
        extract_coarse_to_fine(&options, |pts| {
            evaluated.extend(pts.iter().map(|p| p.map(f32::to_bits)));
            pts.iter().map(|&p| shape(p)).collect()
        })
        .unwrap();
        let all = options.coarse_samples(false);
        assert_eq!(all.len(), 33 * 33 * 33);
        assert!(all.iter().all(|p| evaluated.contains(&p.map(f32::to_bits))));
        let half = options.coarse_samples(true);
        assert_eq!(half.len(), 17 * 33 * 33);
        assert!(half.iter().all(|p| p[0] <= 0.0));
    }

    #[test]
    fn equals_dense_marching_cubes_with_far_fewer_queries() {
        let options = RefineOptions {
            coarse: 32,
            resolution: 128,
            band: 0.0,
            vertex_steps: 0,
            ..RefineOptions::default()
        };
        let ((mesh, stats), dense) = both(&options);
        assert_eq!(mesh, dense);
        assert!(mesh.is_watertight());
        assert!(
            stats.queries * 10 < stats.dense_queries,
            "{} of {}",
            stats.queries,
            stats.dense_queries
        );
    }

    #[test]
    fn finer_levels_evaluate_only_the_corners_of_crossing_cells() {
        let options = RefineOptions {
            coarse: 16,
            resolution: 32,
            band: 0.0,
            ..RefineOptions::default()
        };
        let eval = |pts: &[[f32; 3]]| (pts.iter().map(|&p| shape(p)).collect(), Vec::new());
        let refined = refine(&options, false, None, eval).unwrap();
        let mut evaluated = std::collections::HashSet::new();
        for k in (0..=32).step_by(2) {
            for j in (0..=32).step_by(2) {
                evaluated.extend((0..=32).step_by(2).map(|i| [i, j, k]));
            }
        }
        evaluated.extend(refined.surface.iter().flat_map(|&c| corners(c, 1)));
        assert!(refined.surface.len() > 100);
        assert_eq!(refined.stats.queries, evaluated.len());
    }

    #[test]
    fn at_256_it_equals_dense_with_under_three_percent_of_the_queries() {
        let options = RefineOptions {
            band: 0.0,
            vertex_steps: 0,
            ..RefineOptions::default()
        };
        let ((mesh, stats), dense) = both(&options);
        assert_eq!(mesh, dense);
        assert!(
            stats.queries * 100 < 3 * stats.dense_queries,
            "{} of {}",
            stats.queries,
            stats.dense_queries
        );
    }

    #[test]
    fn vertex_steps_put_the_vertices_on_a_steep_surface() {
        // A sphere whose values saturate within a fraction of a cell, as logits do across a
        // thin part: linear interpolation of two corner values misplaces the vertices.
        let radius = 0.5;
        let norm = |p: [f32; 3]| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        let steep = |p: [f32; 3]| ((radius - norm(p)) / 0.003).tanh();
        let extract = |vertex_steps: u32| {
            let options = RefineOptions {
                resolution: 128,
                band: 0.0,
                vertex_steps,
                ..RefineOptions::default()
            };
            let (mesh, stats) =
                extract_coarse_to_fine(&options, |p| p.iter().map(|&q| steep(q)).collect())
                    .unwrap();
            let errors: Vec<f32> = mesh
                .positions
                .iter()
                .map(|&p| (norm(p) - radius).abs())
                .collect();
            let mean = errors.iter().sum::<f32>() / errors.len() as f32;
            (mesh, stats, mean)
        };
        let cell = RefineOptions::default().grid().spacing * 2.0;
        let (plain, plain_stats, before) = extract(0);
        assert_eq!(plain_stats.vertex_queries, 0);
        assert!(
            before > 0.05 * cell,
            "interpolation error {before} of a cell {cell}"
        );
        let mut last = before;
        for steps in [1, 3] {
            let (settled, stats, after) = extract(steps);
            eprintln!("{steps} steps: mean error {after} (interpolation {before})");
            assert_eq!(
                settled.faces, plain.faces,
                "the steps move vertices, not faces"
            );
            assert_eq!(stats.queries, plain_stats.queries);
            assert!(
                stats.vertex_queries > 0
                    && stats.vertex_queries <= steps as usize * plain.positions.len()
            );
            assert!(after < 0.5 * last, "{steps} steps: {after} against {last}");
            last = after;
        }
    }

    #[test]
    fn the_band_finds_a_small_piece_between_coarse_samples() {
        // A ball of radius 0.02 centred between coarse samples (spacing 1/16).
        let c = [0.5 + 1.0 / 32.0, -0.5 + 1.0 / 32.0, 0.5 + 1.0 / 32.0];
        let ball = |p: [f32; 3]| {
            let d = ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt();
            shape(p).max(0.02 - d)
        };
        let with = |band: f32| {
            let options = RefineOptions {
                coarse: 32,
                resolution: 128,
                band,
                min_piece: 0.0,
                ..RefineOptions::default()
            };
            extract_coarse_to_fine(&options, |p| p.iter().map(|&q| ball(q)).collect())
                .unwrap()
                .0
                .component_count()
        };
        let grid = GridSpec::cube(129, 1.0);
        let dense = marching_cubes(&grid.sample(ball), &grid, 0.0).component_count();
        assert_eq!(with(0.05), dense);
        assert_eq!(with(0.0), dense - 1, "without a band the ball is missed");
    }

    #[test]
    fn labels_travel_from_the_samples_to_the_vertices() {
        // Label 1 for x > 0.1, else 0: each vertex carries the label of a sample at most one
        // cell away, so only vertices within a cell of the plane may differ from their own.
        let options = RefineOptions {
            resolution: 128,
            ..RefineOptions::default()
        };
        let label = |p: [f32; 3]| u16::from(p[0] > 0.1);
        let (mesh, labels, stats) = extract_labelled_coarse_to_fine(&options, None, |pts| {
            (
                pts.iter().map(|&p| shape(p)).collect(),
                pts.iter().map(|&p| label(p)).collect(),
            )
        })
        .unwrap();
        let (plain, plain_stats) =
            extract_coarse_to_fine(&options, |pts| pts.iter().map(|&p| shape(p)).collect())
                .unwrap();
        assert_eq!((&mesh, stats), (&plain, plain_stats));
        assert_eq!(labels.len(), mesh.positions.len());
        let cell = options.grid().spacing;
        let mut far = 0;
        for (p, &l) in mesh.positions.iter().zip(&labels) {
            if (p[0] - 0.1).abs() > cell {
                assert_eq!(l, label(*p), "vertex {p:?}");
                far += 1;
            }
        }
        assert!(far * 10 > 9 * labels.len(), "{far} of {}", labels.len());
        assert!(labels.contains(&0) && labels.contains(&1));
    }

    #[test]
    fn a_symmetric_function_is_extracted_from_half_its_queries_and_mirrored_exactly() {
        // `shape` is symmetric in x; label 1 for x > 0, label 0 else, twins of each other.
        let options = RefineOptions {
            resolution: 128,
            ..RefineOptions::default()
        };
        let eval = |pts: &[[f32; 3]]| {
            (
                pts.iter().map(|&p| shape(p)).collect::<Vec<f32>>(),
                pts.iter().map(|&p| u16::from(p[0] > 0.0)).collect(),
            )
        };
        let (full, _, full_stats) = extract_labelled_coarse_to_fine(&options, None, eval).unwrap();
        let (mesh, labels, stats) =
            extract_labelled_coarse_to_fine(&options, Some(&[1, 0]), eval).unwrap();
        assert!(stats.mirrored && !full_stats.mirrored);
        let all = |s: &ExtractionStats| s.queries + s.vertex_queries;
        assert!(
            all(&stats) * 10 < all(&full_stats) * 6,
            "{} against {}",
            all(&stats),
            all(&full_stats)
        );
        assert!(mesh.is_watertight());
        assert_eq!(mesh.component_count(), 1);
        assert!((mesh.signed_volume() / full.signed_volume() - 1.0).abs() < 1e-3);
        // Exactly symmetric: every vertex's mirror image is a vertex, with the twin label.
        let at: std::collections::HashMap<[u32; 3], u16> = mesh
            .positions
            .iter()
            .zip(&labels)
            .map(|(p, &l)| (p.map(f32::to_bits), l))
            .collect();
        for (p, &l) in mesh.positions.iter().zip(&labels) {
            if p[0] != 0.0 {
                let image = [-p[0], p[1], p[2]].map(f32::to_bits);
                assert_eq!(at.get(&image), Some(&(1 - l)), "vertex {p:?}");
            }
        }
        // An odd resolution has no sample plane at x = 0: the whole grid is extracted.
        let odd = RefineOptions {
            coarse: 3,
            resolution: 3,
            ..options
        };
        assert!(
            !extract_labelled_coarse_to_fine(&odd, Some(&[1, 0]), eval)
                .unwrap()
                .2
                .mirrored
        );
    }

    #[test]
    fn rejects_resolutions_that_are_not_doublings() {
        for (coarse, resolution) in [(32, 96), (0, 64), (64, 32)] {
            let options = RefineOptions {
                coarse,
                resolution,
                ..RefineOptions::default()
            };
            assert!(extract_coarse_to_fine(&options, |p| vec![0.0; p.len()]).is_err());
        }
    }

    #[test]
    fn grids_over_budget_are_refused_before_any_evaluation() {
        // 32768^3 asked 275 GB of the daemon, which aborted; 4096^3 more than 12 GB.
        for resolution in [32768, 4096, 1024] {
            let options = RefineOptions {
                resolution,
                ..RefineOptions::default()
            };
            let mut evaluated = 0;
            let e = extract_coarse_to_fine(&options, |p| {
                evaluated += p.len();
                vec![0.0; p.len()]
            })
            .unwrap_err();
            assert_eq!(evaluated, 0);
            assert!(e.to_string().contains("--max-resolution"), "{e}");
        }
        let raised = RefineOptions {
            resolution: 1024,
            budget: Budget {
                max_resolution: 1024,
                max_memory: 1 << 30,
                ..Budget::default()
            },
            ..RefineOptions::default()
        };
        let e = extract_coarse_to_fine(&raised, |p| vec![0.0; p.len()]).unwrap_err();
        assert!(e.to_string().contains("--max-memory-mb"), "{e}");
        for band in [f32::NAN, f32::INFINITY, -1.0] {
            let options = RefineOptions {
                band,
                ..RefineOptions::default()
            };
            assert!(extract_coarse_to_fine(&options, |p| vec![0.0; p.len()]).is_err());
        }
    }

    #[test]
    fn a_thin_steep_plate_between_16_cubed_samples_is_found_from_the_default_grid() {
        // Half-thickness 0.02 midway between two 16^3 sample planes (y = 0 and 0.125), with a
        // logit slope of 50: every 16^3 sample is below -2, outside the default band. It ends
        // at |x|, |z| = 0.8, inside the grid, as dense marching cubes needs to be closed.
        let plate = |p: [f32; 3]| {
            50.0 * (0.02 - (p[1] - 0.0625).abs())
                .min(0.8 - p[0].abs())
                .min(0.8 - p[2].abs())
        };
        let run = |coarse: u32| {
            let options = RefineOptions {
                coarse,
                resolution: 64,
                vertex_steps: 0,
                ..RefineOptions::default()
            };
            let (mesh, _) =
                extract_coarse_to_fine(&options, |pts| pts.iter().map(|&p| plate(p)).collect())
                    .unwrap();
            let grid = options.grid();
            (mesh, marching_cubes(&grid.sample(plate), &grid, 0.0))
        };
        let (from_16, dense) = run(16);
        assert!(from_16.faces.is_empty() && !dense.faces.is_empty());
        let (from_default, dense) = run(RefineOptions::default().coarse);
        assert_eq!(from_default, dense);
    }

    #[test]
    fn a_coarse_only_extraction_is_dense() {
        let options = RefineOptions {
            coarse: 24,
            resolution: 24,
            vertex_steps: 0,
            ..RefineOptions::default()
        };
        let ((mesh, stats), dense) = both(&options);
        assert_eq!(stats.queries, stats.dense_queries);
        assert_eq!(mesh, dense);
    }

    #[test]
    fn a_shape_reaching_past_the_grid_is_closed_flat_at_its_bounds() {
        // A bar along x through the whole box, and the sphere of `shape` beside it.
        let bar = |p: [f32; 3]| 0.3 - p[1].abs().max(p[2].abs());
        let options = RefineOptions {
            coarse: 16,
            resolution: 64,
            ..RefineOptions::default()
        };
        let (mesh, _) = extract_coarse_to_fine(&options, |pts| {
            pts.iter().map(|&p| bar(p).max(shape(p))).collect()
        })
        .unwrap();
        assert!(mesh.is_watertight());
        let (low, high) = mesh.bounds().unwrap();
        let on_box = |c: f32| (c.abs() - 1.0).abs() < 1e-6;
        assert!(
            on_box(low[0]) && on_box(high[0]),
            "cut at the x faces: {low:?} {high:?}"
        );
        assert!(low.iter().chain(&high).all(|c| c.abs() < 1.0 + 1e-6));
        // The bar's 2 x 0.6 x 0.6 = 0.72 (less a little where the cells cut its edges), plus
        // at most the sphere's.
        let volume = mesh.signed_volume();
        let sphere = 4.0 / 3.0 * std::f64::consts::PI * 0.125;
        assert!(volume > 0.70 && volume < 0.72 + sphere, "volume {volume}");
    }
}
