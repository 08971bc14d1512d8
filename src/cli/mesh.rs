//! `spaghetti mesh ...`: inspect, convert and preview mesh files.

use anyhow::{Context, Result, bail};
use clap::Subcommand;
use spaghetti::data::prepare::list_meshes;
use spaghetti::mesh_io::{read_mesh, write_mesh};
use spaghetti::render;
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum MeshCommand {
    /// Validate a mesh and print its statistics.
    Info {
        /// Mesh file.
        file: PathBuf,
        /// Print the statistics as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Convert between formats (the output extension picks .obj, .ply or .glb).
    Convert {
        /// Input mesh.
        input: PathBuf,
        /// Output mesh.
        output: PathBuf,
        /// Colour vertices by part label.
        #[arg(long)]
        part_colors: bool,
    },
    /// Render a PNG preview of one mesh, or a contact sheet of several.
    Preview {
        /// Mesh files, or folders whose meshes all go on the sheet.
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
        /// Pixels per image (per tile on a contact sheet), 16 to 4096.
        #[arg(long, default_value_t = 512, value_parser = crate::cli::limits::preview_size)]
        size: u32,
    },
}

pub fn run(command: MeshCommand) -> Result<()> {
    match command {
        MeshCommand::Info { file, json } => {
            let m = read_mesh(&file)?;
            let (lo, hi) = m.bounds().unwrap_or_default();
            if json {
                let info = serde_json::json!({
                    "file": file,
                    "vertices": m.positions.len(),
                    "faces": m.faces.len(),
                    "watertight": m.is_watertight(),
                    "components": m.component_count(),
                    "area": m.area(),
                    "volume": m.signed_volume(),
                    "bounds": [lo, hi],
                    "colours": m.colors.is_some(),
                    "parts": m.face_parts.as_ref().map(|_| &m.part_names),
                });
                println!("{}", serde_json::to_string_pretty(&info)?);
                return Ok(());
            }
            println!("{}", file.display());
            println!("  vertices    {}", m.positions.len());
            println!("  faces       {}", m.faces.len());
            println!("  watertight  {}", m.is_watertight());
            println!("  components  {}", m.component_count());
            println!("  area        {:.6}", m.area());
            println!("  volume      {:.6}", m.signed_volume());
            println!("  bounds      {lo:?} .. {hi:?}");
            println!("  colours     {}", m.colors.is_some());
            if m.face_parts.is_some() {
                println!(
                    "  parts       {}",
                    if m.part_names.is_empty() {
                        "unnamed".into()
                    } else {
                        m.part_names.join(", ")
                    }
                );
            }
            Ok(())
        }
        MeshCommand::Convert {
            input,
            output,
            part_colors,
        } => {
            let mut m = read_mesh(&input)?;
            if part_colors {
                if m.face_parts.is_none() {
                    bail!("{}: has no part labels to colour by", input.display());
                }
                m.color_by_part();
            }
            write_mesh(&output, &m)?;
            println!("wrote {}", output.display());
            Ok(())
        }
        MeshCommand::Preview { files, out, size } => {
            let mut paths = Vec::new();
            for f in files {
                if f.is_dir() {
                    let found = list_meshes(&f)
                        .with_context(|| format!("reading folder {}", f.display()))?;
                    if found.is_empty() {
                        bail!("{}: no mesh files in this folder", f.display());
                    }
                    paths.extend(found);
                } else {
                    paths.push(f);
                }
            }
            let columns = (paths.len() as f64).sqrt().ceil() as u64;
            let pixels = (columns * u64::from(size)).pow(2);
            // RGB and a depth value per pixel.
            spaghetti::limits::Budget::default().check_buffer("the contact sheet", pixels, 7)?;
            // Each mesh is framed: centred and scaled to the camera's view, whatever its units.
            let meshes = paths
                .iter()
                .map(|f| {
                    read_mesh(f).map(|mut m| {
                        m.normalize(0.9);
                        m
                    })
                })
                .collect::<Result<Vec<_>, _>>()?;
            let image = if meshes.len() == 1 {
                render::render(&meshes[0], &render::Camera::default(), size)
            } else {
                render::contact_sheet(&meshes, (meshes.len() as f64).sqrt().ceil() as u32, size)
            };
            image.save_png(&out)?;
            println!("wrote {}", out.display());
            Ok(())
        }
    }
}
