//! The README's library example: give one chair another's legs and write the mesh.
//! `cargo run --release --example swap_legs` writes `swapped.glb` and `swapped.png`.

use spaghetti::edit::{self, Coloring, ShapeModel};
use spaghetti::geometry::RefineOptions;
use spaghetti::mesh_io::write_mesh;
use spaghetti::render;
use std::path::Path;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let model = ShapeModel::bundled()?;
    let mut chair = model.training_shape(0)?;
    let donor = model.training_shape(9)?;
    // Parts whose Gaussians are centred low are the legs.
    let legs = |set: &edit::PartSet| edit::select_where(set, |g| g.mu[1] < -0.35);
    let (own, theirs) = (legs(&chair), legs(&donor));
    edit::replace(&mut chair, &own, &donor, &theirs, None)?;
    let (mesh, _) = model.mesh(
        &model.prepare(&chair)?,
        &RefineOptions::default(),
        Coloring::Parts,
    )?;
    write_mesh(Path::new("swapped.glb"), &mesh)?;
    render::render(&mesh, &render::Camera::default(), 512).save_png(Path::new("swapped.png"))?;
    println!(
        "swapped.glb: {} faces, {} parts",
        mesh.faces.len(),
        chair.len()
    );
    Ok(())
}
