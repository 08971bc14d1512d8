//! Prepared procedural chairs for the benchmarks that train or invert (`bench invert`,
//! `bench network`).

use anyhow::Result;

/// Prepared samples of procedural chairs `first..first + count` of data set `seed`, made in a
/// temporary folder that is removed afterwards.
pub fn prepared_chairs(
    seed: u64,
    first: u64,
    count: usize,
    options: &spaghetti::data::prepare::PrepareOptions,
) -> Result<Vec<spaghetti::data::samples::ShapeSamples>> {
    use spaghetti::data::synth::{Category, ProceduralShape};
    let dir = std::env::temp_dir().join(format!("spaghetti-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let samples = (first..first + count as u64)
        .map(|i| {
            // The style the bundled chair model and the benchmark history use.
            let s = ProceduralShape::regenerate(Category::Chair, seed, i, "classic")
                .expect("chairs have the classic style");
            let path = dir.join(format!("chair_{i}.ply"));
            spaghetti::mesh_io::write_mesh(&path, &s.mesh())?;
            let record = spaghetti::data::dataset::record_path(&path);
            std::fs::write(record, serde_json::to_vec(&s.record())?)?;
            spaghetti::data::prepare::prepare_one(&path, options).map_err(anyhow::Error::msg)
        })
        .collect::<Result<Vec<_>>>();
    std::fs::remove_dir_all(&dir).ok();
    samples
}
