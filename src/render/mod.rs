//! CPU previews: a z-buffer rasterizer for shaded, part-coloured thumbnails and contact sheets
//! of many meshes, written as PNG. No display and no GPU are needed.

use crate::geometry::{TriMesh, part_color};
use glam::Vec3;
use std::path::Path;

pub mod text;

/// An RGB8 image.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row-major RGB bytes.
    pub pixels: Vec<u8>,
}

impl Image {
    /// A `width x height` image filled with `color`.
    pub fn filled(width: u32, height: u32, color: [u8; 3]) -> Self {
        Self {
            width,
            height,
            pixels: color.repeat((width * height) as usize),
        }
    }

    /// Copies `other` into this image with its top-left corner at `(x, y)` (clipped).
    pub fn blit(&mut self, other: &Image, x: u32, y: u32) {
        for row in 0..other.height.min(self.height.saturating_sub(y)) {
            let w = other.width.min(self.width.saturating_sub(x)) as usize;
            let src = (row * other.width) as usize * 3;
            let dst = (((y + row) * self.width) + x) as usize * 3;
            self.pixels[dst..dst + 3 * w].copy_from_slice(&other.pixels[src..src + 3 * w]);
        }
    }

    /// Encodes the image as PNG bytes.
    pub fn to_png(&self) -> Vec<u8> {
        let mut out = Vec::new();
        {
            let mut encoder = png::Encoder::new(&mut out, self.width, self.height);
            encoder.set_color(png::ColorType::Rgb);
            encoder.set_depth(png::BitDepth::Eight);
            let mut writer = encoder.write_header().expect("in-memory PNG header");
            writer
                .write_image_data(&self.pixels)
                .expect("in-memory PNG data");
        }
        out
    }

    /// Writes the image as a PNG file (atomically).
    pub fn save_png(&self, path: &Path) -> std::io::Result<()> {
        crate::mesh_io::write_atomically(path, &self.to_png())
    }
}

/// A fixed orthographic camera looking at the origin.
#[derive(Clone, Copy, Debug)]
pub struct Camera {
    /// Direction from the origin towards the eye.
    pub eye_direction: [f32; 3],
    /// Half the width of the visible square, in world units.
    pub half_extent: f32,
}

impl Default for Camera {
    /// A three-quarter view from the front-right and above, framing the unit sphere.
    fn default() -> Self {
        Self {
            eye_direction: [1.0, 0.7, 1.6],
            half_extent: 1.0,
        }
    }
}

/// Image sizes, in pixels per side, that commands and recipes accept for a preview.
pub const SIZES: std::ops::RangeInclusive<u32> = 16..=4096;

/// Renders `mesh` shaded with its vertex colours, or with part colours where faces carry
/// labels, or grey, on a white background. Callers check users' sizes against [`SIZES`]; a
/// size outside is brought into it here, so no size makes an image that cannot be encoded.
pub fn render(mesh: &TriMesh, camera: &Camera, size: u32) -> Image {
    let size = size.clamp(*SIZES.start(), *SIZES.end());
    let mut image = Image::filled(size, size, [255, 255, 255]);
    let mut depth = vec![f32::NEG_INFINITY; (size * size) as usize];
    let forward = Vec3::from(camera.eye_direction).normalize();
    let right = Vec3::Y.cross(forward).normalize();
    let up = forward.cross(right);
    let light = (forward + right * -0.4 + up * 0.8).normalize();
    let scale = size as f32 / (2.0 * camera.half_extent);
    let half = size as f32 / 2.0;
    let project = |p: Vec3| {
        Vec3::new(
            half + p.dot(right) * scale,
            half - p.dot(up) * scale,
            p.dot(forward),
        )
    };
    let screen: Vec<Vec3> = mesh
        .positions
        .iter()
        .map(|p| project(Vec3::from(*p)))
        .collect();
    for (f, face) in mesh.faces.iter().enumerate() {
        let base = match (&mesh.face_parts, &mesh.colors) {
            (_, Some(c)) => {
                face.iter()
                    .map(|&v| Vec3::from(c[v as usize]))
                    .sum::<Vec3>()
                    / 3.0
            }
            (Some(labels), None) => Vec3::from(part_color(labels[f])),
            (None, None) => Vec3::splat(0.72),
        };
        let Some(normal) = mesh.face_cross(f).try_normalize() else {
            continue;
        };
        let shade = 0.28 + 0.72 * normal.dot(light).abs();
        let rgb = (base * shade)
            .to_array()
            .map(|c| (c.clamp(0.0, 1.0) * 255.0) as u8);
        let [a, b, c] = face.map(|v| screen[v as usize]);
        let area = (b.x - a.x) * (c.y - a.y) - (b.y - a.y) * (c.x - a.x);
        if area.abs() < 1e-12 {
            continue;
        }
        let x0 = a.x.min(b.x).min(c.x).floor().max(0.0) as u32;
        let x1 = (a.x.max(b.x).max(c.x).ceil() as i64).clamp(0, i64::from(size) - 1) as u32;
        let y0 = a.y.min(b.y).min(c.y).floor().max(0.0) as u32;
        let y1 = (a.y.max(b.y).max(c.y).ceil() as i64).clamp(0, i64::from(size) - 1) as u32;
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (px, py) = (x as f32 + 0.5, y as f32 + 0.5);
                let w0 = ((b.x - px) * (c.y - py) - (b.y - py) * (c.x - px)) / area;
                let w1 = ((c.x - px) * (a.y - py) - (c.y - py) * (a.x - px)) / area;
                let w2 = 1.0 - w0 - w1;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                let z = w0 * a.z + w1 * b.z + w2 * c.z;
                let i = (y * size + x) as usize;
                if z > depth[i] {
                    depth[i] = z;
                    image.pixels[3 * i..3 * i + 3].copy_from_slice(&rgb);
                }
            }
        }
    }
    image
}

/// A grid of thumbnails, `columns` wide, each `tile` pixels square, with a thin grey gap.
pub fn contact_sheet(meshes: &[TriMesh], columns: u32, tile: u32) -> Image {
    captioned_contact_sheet(meshes, &[], columns, tile)
}

/// A contact sheet with lines of text under each thumbnail (`captions[i]` under mesh `i`;
/// missing captions leave no room), in the [`text`] font at scale 2 when the tile is at least
/// 256 pixels, else 1.
pub fn captioned_contact_sheet(
    meshes: &[TriMesh],
    captions: &[Vec<String>],
    columns: u32,
    tile: u32,
) -> Image {
    let columns = columns.max(1);
    let rows = (meshes.len() as u32).div_ceil(columns).max(1);
    let gap = 4;
    let scale = if tile >= 256 { 2 } else { 1 };
    let lines = captions.iter().map(Vec::len).max().unwrap_or(0) as u32;
    let caption_height = if lines > 0 {
        lines * text::LINE_HEIGHT * scale + gap
    } else {
        0
    };
    let cell_height = tile + caption_height;
    let mut sheet = Image::filled(
        columns * (tile + gap) + gap,
        rows * (cell_height + gap) + gap,
        [200, 200, 200],
    );
    let camera = Camera::default();
    let tiles: Vec<Image> = {
        use rayon::prelude::*;
        meshes
            .par_iter()
            .map(|m| render(m, &camera, tile))
            .collect()
    };
    for (i, t) in tiles.iter().enumerate() {
        let (col, row) = (i as u32 % columns, i as u32 / columns);
        let (x, y) = (gap + col * (tile + gap), gap + row * (cell_height + gap));
        sheet.blit(t, x, y);
        if caption_height > 0 {
            sheet.blit(
                &Image::filled(tile, caption_height, [255, 255, 255]),
                x,
                y + tile,
            );
        }
        for (l, line) in captions.get(i).into_iter().flatten().enumerate() {
            let top = y + tile + gap / 2 + l as u32 * text::LINE_HEIGHT * scale;
            text::draw_text(&mut sheet, x + gap, top, scale, [0, 0, 0], line);
        }
    }
    sheet
}

/// A line chart of several series over a shared x axis (index), each scaled to the common
/// y range, on a white background with a light frame. For loss curves; no text.
pub fn line_chart(series: &[(&[f32], [u8; 3])], width: u32, height: u32) -> Image {
    let mut image = Image::filled(width, height, [255, 255, 255]);
    let margin = 8u32;
    let finite = series
        .iter()
        .flat_map(|(v, _)| v.iter().copied())
        .filter(|v| v.is_finite());
    let (lo, hi) = finite.fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    let len = series.iter().map(|(v, _)| v.len()).max().unwrap_or(0);
    if len < 2 || lo >= hi {
        return image;
    }
    let (w, h) = ((width - 2 * margin) as f32, (height - 2 * margin) as f32);
    let mut put = |x: f32, y: f32, c: [u8; 3]| {
        let (px, py) = (x.round() as i64, y.round() as i64);
        if px >= 0 && py >= 0 && (px as u32) < width && (py as u32) < height {
            let i = 3 * (py as usize * width as usize + px as usize);
            image.pixels[i..i + 3].copy_from_slice(&c);
        }
    };
    for k in 0..=w as u32 {
        put(
            margin as f32 + k as f32,
            (height - margin) as f32,
            [180, 180, 180],
        );
    }
    for k in 0..=h as u32 {
        put(margin as f32, margin as f32 + k as f32, [180, 180, 180]);
    }
    for (values, color) in series {
        let at = |i: usize| {
            let x = margin as f32 + w * i as f32 / (len - 1) as f32;
            let y = margin as f32 + h * (1.0 - (values[i] - lo) / (hi - lo));
            (x, y)
        };
        for i in 1..values.len() {
            if !(values[i - 1].is_finite() && values[i].is_finite()) {
                continue;
            }
            let ((x0, y0), (x1, y1)) = (at(i - 1), at(i));
            let steps = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
            for s in 0..=steps {
                let t = s as f32 / steps as f32;
                put(x0 + (x1 - x0) * t, y0 + (y1 - y0) * t, *color);
            }
        }
    }
    image
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_triangle_covers_pixels_and_the_nearer_face_wins() {
        // Two overlapping squares facing the camera-ish; the nearer (coloured) one must show.
        let far = TriMesh {
            colors: Some(vec![[0.0, 0.0, 1.0]; 3]),
            ..TriMesh::new(
                vec![[-0.5, -0.5, -0.3], [0.5, -0.5, -0.3], [0.0, 0.5, -0.3]],
                vec![[0, 1, 2]],
            )
        };
        let mut near = TriMesh {
            colors: Some(vec![[1.0, 0.0, 0.0]; 3]),
            ..TriMesh::new(
                vec![[-0.5, -0.5, 0.3], [0.5, -0.5, 0.3], [0.0, 0.5, 0.3]],
                vec![[0, 1, 2]],
            )
        };
        near.append(&far);
        let camera = Camera {
            eye_direction: [0.0, 0.0, 1.0],
            half_extent: 1.0,
        };
        let img = render(&near, &camera, 64);
        let center = ((32 * 64 + 32) * 3) as usize;
        let px = &img.pixels[center..center + 3];
        assert!(
            px[0] > 100 && px[2] < 50,
            "centre pixel {px:?} should be the red, nearer face"
        );
        let corner = &img.pixels[0..3];
        assert_eq!(corner, &[255, 255, 255]);
        let png = img.to_png();
        let decoder = png::Decoder::new(std::io::Cursor::new(png));
        let reader = decoder.read_info().unwrap();
        assert_eq!(reader.info().width, 64);
        let sheet = contact_sheet(&[near.clone(), near], 2, 32);
        assert_eq!(sheet.width, 2 * 36 + 4);
    }
}
