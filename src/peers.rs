//! Side-by-side runs with peer implementations (libigl, scikit-image, SciPy, trimesh) for
//! benchmarks and comparison tests. The peers live in a Python venv that `tools/setup-peers`
//! creates; their scripts are under `benches/peers/`. Data crosses as raw little-endian arrays in a temporary
//! folder and results come back as one JSON line.

use crate::geometry::{GridSpec, OrientedPoints, TriMesh, marching_cubes};
use std::path::{Path, PathBuf};
use std::process::Command;

/// A peer run that failed.
#[derive(Debug, thiserror::Error)]
pub enum PeerError {
    /// The venv is missing.
    #[error(
        "peer Python not found at {0}: run `bash tools/setup-peers` (or, for PyTorch, `bash tools/setup-torch-peer`)"
    )]
    Missing(PathBuf),
    /// The script failed or printed something unexpected.
    #[error("peer script {script} failed: {message}")]
    Failed {
        /// Script name.
        script: String,
        /// What went wrong.
        message: String,
    },
    /// Exchanging files failed.
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

/// The project root (where `benches/peers` is): `SPAGHETTI_ROOT`, else the build's manifest
/// folder when it still exists, else the current folder.
pub fn project_root() -> PathBuf {
    if let Some(root) = std::env::var_os("SPAGHETTI_ROOT") {
        return PathBuf::from(root);
    }
    let built = Path::new(env!("CARGO_MANIFEST_DIR"));
    if built.join("benches/peers").exists() {
        built.to_path_buf()
    } else {
        PathBuf::from(".")
    }
}

/// Runs `benches/peers/SCRIPT` with the venv's Python and parses its last stdout line as JSON.
pub fn run_peer(script: &str, args: &[String]) -> Result<serde_json::Value, PeerError> {
    run_peer_in(".venv", script, args)
}

/// Runs `benches/peers/SCRIPT` with the Python of the venv `benches/peers/VENV` (the PyTorch
/// peer has its own, `.venv-torch`, made by `tools/setup-torch-peer`).
pub fn run_peer_in(
    venv: &str,
    script: &str,
    args: &[String],
) -> Result<serde_json::Value, PeerError> {
    let root = project_root();
    let python = root.join("benches/peers").join(venv).join("bin/python");
    if !python.exists() {
        return Err(PeerError::Missing(python));
    }
    let out = Command::new(&python)
        .arg(root.join("benches/peers").join(script))
        .args(args)
        .output()?;
    let fail = |message: String| PeerError::Failed {
        script: script.to_string(),
        message,
    };
    if !out.status.success() {
        return Err(fail(
            String::from_utf8_lossy(&out.stderr).trim().to_string(),
        ));
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let last = stdout.lines().last().unwrap_or_default();
    serde_json::from_str(last).map_err(|e| fail(format!("bad output '{last}': {e}")))
}

/// A sphere of radius 0.55 with sine bumps, sampled on an `n^3` grid over `[-1, 1]^3`: a
/// smooth closed surface with some detail, inside where the value is positive.
pub fn bumpy_sphere(n: u32) -> (GridSpec, Vec<f32>) {
    let grid = GridSpec::cube(n, 1.0);
    let values = grid.sample(|[x, y, z]| {
        0.55 + 0.08 * (7.0 * x).sin() * (7.0 * y).sin() * (7.0 * z).sin()
            - (x * x + y * y + z * z).sqrt()
    });
    (grid, values)
}

/// The mesh of [`bumpy_sphere`] (about 31k faces at `n = 104`).
pub fn bumpy_sphere_mesh(n: u32) -> TriMesh {
    let (grid, values) = bumpy_sphere(n);
    marching_cubes(&values, &grid, 0.0)
}

/// Writes a slice of plain numbers as raw little-endian bytes.
pub fn write_raw<T: bytemuck::Pod>(path: &Path, data: &[T]) -> std::io::Result<()> {
    std::fs::write(path, bytemuck::cast_slice(data))
}

/// scikit-image's marching cubes on our grid: (seconds, vertices, faces, area).
pub fn skimage_marching_cubes(
    grid: &GridSpec,
    values: &[f32],
    level: f32,
    repeats: u32,
) -> Result<PeerMesh, PeerError> {
    let dir = tempfile_dir()?;
    let path = dir.join("grid.f32");
    write_raw(&path, values)?;
    let [nx, ny, nz] = grid.dims;
    let args = [
        path.display().to_string(),
        nx.to_string(),
        ny.to_string(),
        nz.to_string(),
        grid.spacing.to_string(),
        level.to_string(),
        repeats.to_string(),
    ];
    let v = run_peer("mcubes.py", &args);
    let _ = std::fs::remove_dir_all(&dir);
    let v = v?;
    let num = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    Ok(PeerMesh {
        seconds: num("seconds"),
        vertices: num("vertices") as usize,
        faces: num("faces") as usize,
        area: num("area"),
    })
}

/// What a peer's mesh extraction reported.
#[derive(Clone, Copy, Debug)]
pub struct PeerMesh {
    /// Best wall time.
    pub seconds: f64,
    /// Vertex count.
    pub vertices: usize,
    /// Face count.
    pub faces: usize,
    /// Surface area.
    pub area: f64,
}

/// libigl's fast winding number: (best seconds, values).
pub fn igl_winding_numbers(
    mesh: &TriMesh,
    queries: &[[f32; 3]],
    repeats: u32,
) -> Result<(f64, Vec<f64>), PeerError> {
    let dir = tempfile_dir()?;
    write_raw(&dir.join("vertices.f32"), &mesh.positions)?;
    write_raw(&dir.join("faces.u32"), &mesh.faces)?;
    write_raw(&dir.join("queries.f32"), queries)?;
    let v = run_peer(
        "winding.py",
        &[dir.display().to_string(), repeats.to_string()],
    );
    let values = std::fs::read(dir.join("igl_values.f64"));
    let _ = std::fs::remove_dir_all(&dir);
    let v = v?;
    let values = values?
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect();
    Ok((v["seconds"].as_f64().unwrap_or(f64::NAN), values))
}

/// What SciPy and trimesh computed for one comparison (`surface_distance.py`).
#[derive(Clone, Debug, PartialEq)]
pub struct PeerDistances {
    /// Chamfer distance (both ways' mean squared nearest distance, summed).
    pub chamfer: f64,
    /// Distance within which 90% of the result's points lie of the reference.
    pub accuracy: f64,
    /// Per threshold: threshold, precision, recall, F-score.
    pub f_scores: Vec<[f64; 4]>,
    /// Mean absolute cosine with the nearest neighbour's normal, both ways.
    pub normal_consistency: f64,
    /// Mean matched distance under `linear_sum_assignment`.
    pub emd: f64,
    /// Pieces of the mesh (connected by shared vertices), by trimesh.
    pub pieces: usize,
    /// Whether trimesh finds the mesh watertight with consistent windings.
    pub closed: bool,
    /// Seconds of SciPy's distance computations (trees, queries, assignment).
    pub seconds: f64,
}

/// SciPy's k-d tree and assignment and trimesh's mesh checks on our point sets and mesh.
pub fn scipy_surface_distances(
    result: &OrientedPoints,
    reference: &OrientedPoints,
    emd: (&[[f32; 3]], &[[f32; 3]]),
    mesh: &TriMesh,
    thresholds: &[f64],
) -> Result<PeerDistances, PeerError> {
    let dir = tempfile_dir()?;
    write_raw(&dir.join("result.f32"), &result.points)?;
    write_raw(&dir.join("reference.f32"), &reference.points)?;
    write_raw(&dir.join("result_normals.f32"), &result.normals)?;
    write_raw(&dir.join("reference_normals.f32"), &reference.normals)?;
    write_raw(&dir.join("emd_a.f32"), emd.0)?;
    write_raw(&dir.join("emd_b.f32"), emd.1)?;
    write_raw(&dir.join("mesh_vertices.f32"), &mesh.positions)?;
    write_raw(&dir.join("mesh_faces.u32"), &mesh.faces)?;
    let mut args = vec![dir.display().to_string()];
    args.extend(thresholds.iter().map(|t| t.to_string()));
    let v = run_peer("surface_distance.py", &args);
    let _ = std::fs::remove_dir_all(&dir);
    let v = v?;
    let num = |x: &serde_json::Value| x.as_f64().unwrap_or(f64::NAN);
    let f_scores = v["f_scores"]
        .as_array()
        .map(|rows| {
            rows.iter()
                .map(|r| [0, 1, 2, 3].map(|k| num(&r[k])))
                .collect()
        })
        .unwrap_or_default();
    Ok(PeerDistances {
        chamfer: num(&v["chamfer"]),
        accuracy: num(&v["accuracy"]),
        f_scores,
        normal_consistency: num(&v["normal_consistency"]),
        emd: num(&v["emd"]),
        pieces: v["pieces"].as_u64().unwrap_or(0) as usize,
        closed: v["closed"].as_bool().unwrap_or(false),
        seconds: num(&v["seconds"]),
    })
}

/// A fresh, uniquely named folder under the system temp dir.
fn tempfile_dir() -> std::io::Result<PathBuf> {
    use std::sync::atomic::{AtomicU64, Ordering};
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let dir = std::env::temp_dir().join(format!(
        "spaghetti-peer-{}-{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&dir)?;
    Ok(dir)
}
