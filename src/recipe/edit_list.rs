//! A list of part edits as data, the way the studio's editor builds them, and the recipe it
//! becomes. The editor's previews and its "Keep" run the same generated text, so what a user
//! keeps is what they saw, and it replays and has a lineage like any recipe.

use super::Recipe;
use serde::{Deserialize, Serialize};
use std::fmt::Write;

/// Most edits one list may hold.
pub const MAX_EDITS: usize = 1000;

/// Largest magnitude of a vector component or pivot (as the recipe functions accept).
const MAX_COORDINATE: f64 = 1000.0;

/// A shape to start from or to take parts from.
#[derive(Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum ShapeRef {
    /// Training shape `i` of the model (`{"training": 3}`).
    Training(u32),
    /// The newest shape saved under a name by a job that succeeded (`{"saved": "name"}`).
    Saved(String),
}

/// One edit, as the recipe function of the same name does it. `parts` are indices into the
/// part set as it stands after the edits before this one.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case", deny_unknown_fields)]
pub enum EditCommand {
    /// Moves parts by `offset`.
    Translate {
        /// The parts.
        parts: Vec<u16>,
        /// How far, in x, y, z.
        offset: [f64; 3],
        /// Moves each part's mirror twin by the mirrored offset too.
        #[serde(default)]
        mirror: bool,
    },
    /// Turns parts by `degrees` about `axis`, through `about` (default: their centroid).
    Rotate {
        /// The parts.
        parts: Vec<u16>,
        /// The axis (any length but zero).
        axis: [f64; 3],
        /// The angle.
        degrees: f64,
        /// The pivot.
        about: Option<[f64; 3]>,
        /// Turns each part's mirror twin by the mirrored rotation too.
        #[serde(default)]
        mirror: bool,
    },
    /// Scales parts by `factors` along x, y, z about `about` (default: their centroid).
    Scale {
        /// The parts.
        parts: Vec<u16>,
        /// The factors.
        factors: [f64; 3],
        /// The pivot.
        about: Option<[f64; 3]>,
        /// Scales each part's mirror twin by the mirrored scale too.
        #[serde(default)]
        mirror: bool,
    },
    /// Takes out `parts` and brings in `donor_parts` of `donor`.
    Replace {
        /// The parts taken out.
        parts: Vec<u16>,
        /// The shape the new parts come from.
        donor: ShapeRef,
        /// Its parts brought in.
        donor_parts: Vec<u16>,
    },
    /// Brings in `donor_parts` of `donor`.
    Add {
        /// The shape the new parts come from.
        donor: ShapeRef,
        /// Its parts brought in.
        donor_parts: Vec<u16>,
    },
    /// Takes out `parts`.
    Remove {
        /// The parts.
        parts: Vec<u16>,
    },
    /// Attention interpolation toward `target` by `alpha`, of `parts` only when given. It
    /// makes a blend, which can be exported but not edited further: it comes last.
    Interpolate {
        /// The shape interpolated toward.
        target: ShapeRef,
        /// 0: the shape as it is; 1: the target's parts.
        alpha: f64,
        /// Only these parts (matched to the target's by position).
        parts: Option<Vec<u16>>,
    },
}

impl EditCommand {
    /// The recipe function it becomes.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Translate { .. } => "translate",
            Self::Rotate { .. } => "rotate",
            Self::Scale { .. } => "scale",
            Self::Replace { .. } => "replace",
            Self::Add { .. } => "add",
            Self::Remove { .. } => "remove",
            Self::Interpolate { .. } => "interpolate",
        }
    }
}

/// A shape and the edits made to it, in order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EditList {
    /// Where the edits start.
    pub base: ShapeRef,
    /// The edits.
    #[serde(default)]
    pub edits: Vec<EditCommand>,
}

/// What the generated recipe does with the edited shape.
#[derive(Clone, Debug, PartialEq)]
pub struct Export {
    /// The mesh's name (`edited` writes `edited.glb`, `edited.png`, `edited.spgp`).
    pub name: String,
    /// Cells per axis.
    pub resolution: u32,
    /// Whether to write the PNG preview.
    pub preview: bool,
    /// Saves the shape under this name too.
    pub save_as: Option<String>,
}

/// Finest resolution decoded from a 16^3 first grid rather than the default 32^3.
const COARSE_FROM_16: u32 = 64;

impl Export {
    /// The first grid's cells per axis at `resolution`: the editor's coarse previews (64^3 and
    /// below) start from 16^3, about half the time of 32^3 (`bench studio`); finer meshes from
    /// the default 32^3, which also finds inverted parts thinner than a 16^3 cell.
    pub fn coarse(&self) -> u32 {
        if self.resolution <= COARSE_FROM_16 {
            16
        } else {
            32
        }
    }
}

/// A generated recipe and where each edit is in it.
#[derive(Clone, Debug, PartialEq)]
pub struct GeneratedRecipe {
    /// The recipe.
    pub recipe: Recipe,
    /// Line of the recipe's text (1-based) where each edit is.
    edit_lines: Vec<usize>,
}

impl GeneratedRecipe {
    /// The edit on `line` of the text, if an edit is there.
    pub fn edit_at(&self, line: usize) -> Option<usize> {
        self.edit_lines.iter().position(|&l| l == line)
    }
}

/// Why an edit list cannot become a recipe.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EditListError {
    /// More edits than [`MAX_EDITS`].
    #[error("{0} edits: at most {MAX_EDITS}")]
    TooMany(usize),
    /// One edit is out of range.
    #[error("edit {index} ({op}): {problem}")]
    Edit {
        /// Its position in the list.
        index: usize,
        /// Its name.
        op: &'static str,
        /// What is wrong.
        problem: String,
    },
    /// A shape name or the export is unusable.
    #[error("{0}")]
    Invalid(String),
}

/// A Rhai float literal: Rust's shortest round-trip digits, never in exponent form.
fn float(x: f64) -> String {
    let text = format!("{x}");
    if text.contains('.') {
        text
    } else {
        format!("{text}.0")
    }
}

fn vector(v: &[f64; 3]) -> String {
    format!("[{}, {}, {}]", float(v[0]), float(v[1]), float(v[2]))
}

fn indices(parts: &[u16]) -> String {
    let list: Vec<String> = parts.iter().map(u16::to_string).collect();
    format!("[{}]", list.join(", "))
}

/// A Rhai string literal (JSON's escapes are Rhai's too).
fn string(text: &str) -> String {
    serde_json::to_string(text).expect("a string serialises")
}

fn check_name(what: &str, name: &str) -> Result<(), EditListError> {
    if name.is_empty() || name.len() > 200 || name.chars().any(char::is_control) {
        return Err(EditListError::Invalid(format!(
            "{what} '{name}': names are 1 to 200 printable characters"
        )));
    }
    Ok(())
}

fn shape(r: &ShapeRef) -> Result<String, EditListError> {
    match r {
        ShapeRef::Training(i) => Ok(format!("training_shape({i})")),
        ShapeRef::Saved(name) => {
            check_name("saved shape", name)?;
            Ok(format!("load_shape({})", string(name)))
        }
    }
}

fn options(mirror: bool, about: Option<&[f64; 3]>) -> String {
    let mut fields = Vec::new();
    if mirror {
        fields.push("mirror: true".to_string());
    }
    if let Some(p) = about {
        fields.push(format!("about: {}", vector(p)));
    }
    if fields.is_empty() {
        String::new()
    } else {
        format!(", #{{ {} }}", fields.join(", "))
    }
}

impl EditList {
    /// The base's name in words, for the recipe's heading.
    fn base_words(&self) -> String {
        match &self.base {
            ShapeRef::Training(i) => format!("training shape {i}"),
            ShapeRef::Saved(name) => format!("the saved shape {}", string(name)),
        }
    }

    fn check(&self) -> Result<(), EditListError> {
        if self.edits.len() > MAX_EDITS {
            return Err(EditListError::TooMany(self.edits.len()));
        }
        for (index, edit) in self.edits.iter().enumerate() {
            let bad = |problem: String| EditListError::Edit {
                index,
                op: edit.name(),
                problem,
            };
            let finite = |what: &str, values: &[f64]| {
                if values
                    .iter()
                    .all(|v| v.is_finite() && v.abs() <= MAX_COORDINATE)
                {
                    Ok(())
                } else {
                    Err(bad(format!(
                        "{what} must be finite numbers within ±{MAX_COORDINATE}"
                    )))
                }
            };
            match edit {
                EditCommand::Translate { offset, .. } => finite("offset", offset)?,
                EditCommand::Rotate {
                    axis,
                    degrees,
                    about,
                    ..
                } => {
                    finite("axis", axis)?;
                    finite("degrees", &[*degrees])?;
                    finite("about", about.as_ref().map_or(&[], |a| &a[..]))?;
                }
                EditCommand::Scale { factors, about, .. } => {
                    finite("factors", factors)?;
                    finite("about", about.as_ref().map_or(&[], |a| &a[..]))?;
                }
                EditCommand::Interpolate { alpha, .. } => {
                    if !(0.0..=1.0).contains(alpha) {
                        return Err(bad(format!("alpha {alpha} is outside [0, 1]")));
                    }
                    if index + 1 != self.edits.len() {
                        return Err(bad(
                            "an interpolation makes a blend, which cannot be edited further: \
                             it must be the last edit"
                                .into(),
                        ));
                    }
                }
                EditCommand::Replace { .. }
                | EditCommand::Add { .. }
                | EditCommand::Remove { .. } => {}
            }
        }
        Ok(())
    }

    /// The recipe `name` that builds the edited shape and exports it; checked first, so a
    /// list that fails here never becomes a job.
    pub fn to_recipe(&self, name: &str, export: &Export) -> Result<GeneratedRecipe, EditListError> {
        self.check()?;
        check_name("mesh", &export.name)?;
        let blend = matches!(self.edits.last(), Some(EditCommand::Interpolate { .. }));
        if let Some(saved) = &export.save_as {
            check_name("save as", saved)?;
            if blend {
                return Err(EditListError::Invalid(
                    "an interpolated shape can be exported but not saved: save the shapes it \
                     blends instead"
                        .into(),
                ));
            }
        }
        let mut text = format!(
            "// Made in the spaghetti studio: {} edit{} of {}.\nlet shape = {};\n",
            self.edits.len(),
            if self.edits.len() == 1 { "" } else { "s" },
            self.base_words(),
            shape(&self.base)?,
        );
        let mut edit_lines = Vec::with_capacity(self.edits.len());
        for (i, edit) in self.edits.iter().enumerate() {
            edit_lines.push(i + 3);
            let line = match edit {
                EditCommand::Translate {
                    parts,
                    offset,
                    mirror,
                } => format!(
                    "shape = shape.translate({}, {}{});",
                    indices(parts),
                    vector(offset),
                    options(*mirror, None)
                ),
                EditCommand::Rotate {
                    parts,
                    axis,
                    degrees,
                    about,
                    mirror,
                } => format!(
                    "shape = shape.rotate({}, {}, {}{});",
                    indices(parts),
                    vector(axis),
                    float(*degrees),
                    options(*mirror, about.as_ref())
                ),
                EditCommand::Scale {
                    parts,
                    factors,
                    about,
                    mirror,
                } => format!(
                    "shape = shape.scale({}, {}{});",
                    indices(parts),
                    vector(factors),
                    options(*mirror, about.as_ref())
                ),
                EditCommand::Replace {
                    parts,
                    donor,
                    donor_parts,
                } => format!(
                    "shape = shape.replace({}, {}, {});",
                    indices(parts),
                    shape(donor)?,
                    indices(donor_parts)
                ),
                EditCommand::Add { donor, donor_parts } => format!(
                    "shape = shape.add({}, {});",
                    shape(donor)?,
                    indices(donor_parts)
                ),
                EditCommand::Remove { parts } => {
                    format!("shape = shape.remove({});", indices(parts))
                }
                EditCommand::Interpolate {
                    target,
                    alpha,
                    parts,
                } => match parts {
                    Some(parts) => format!(
                        "shape = interpolate(shape, {}, {}, {});",
                        shape(target)?,
                        float(*alpha),
                        indices(parts)
                    ),
                    None => format!(
                        "shape = interpolate(shape, {}, {});",
                        shape(target)?,
                        float(*alpha)
                    ),
                },
            };
            let _ = writeln!(text, "{line}");
        }
        let _ = writeln!(
            text,
            "export_mesh(shape, {}, #{{ resolution: {}, coarse: {}, preview: {} }});",
            string(&export.name),
            export.resolution,
            export.coarse(),
            export.preview
        );
        if let Some(saved) = &export.save_as {
            let _ = writeln!(text, "save_shape(shape, {});", string(saved));
        }
        Ok(GeneratedRecipe {
            recipe: Recipe {
                name: name.into(),
                text,
            },
            edit_lines,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn export() -> Export {
        Export {
            name: "edited".into(),
            resolution: 64,
            preview: false,
            save_as: Some("kept \"one\"".into()),
        }
    }

    #[test]
    fn every_edit_becomes_its_recipe_call_on_its_own_line() {
        let list: EditList = serde_json::from_str(
            r#"{"base": {"training": 3}, "edits": [
                {"op": "translate", "parts": [1, 2], "offset": [0.1, 0, -2], "mirror": true},
                {"op": "rotate", "parts": [0], "axis": [0, 1, 0], "degrees": 15, "about": [0, 0.5, 0]},
                {"op": "scale", "parts": [4], "factors": [1, 1.25, 1]},
                {"op": "replace", "parts": [3], "donor": {"saved": "legs"}, "donor_parts": [5, 6]},
                {"op": "add", "donor": {"training": 7}, "donor_parts": [0]},
                {"op": "remove", "parts": [9]},
                {"op": "interpolate", "target": {"training": 5}, "alpha": 0.5, "parts": null}
            ]}"#,
        )
        .unwrap();
        let mut export = export();
        export.save_as = None;
        let generated = list.to_recipe("studio-edit.rhai", &export).unwrap();
        let lines: Vec<&str> = generated.recipe.text.lines().collect();
        assert_eq!(lines[1], "let shape = training_shape(3);");
        assert_eq!(
            lines[2],
            "shape = shape.translate([1, 2], [0.1, 0.0, -2.0], #{ mirror: true });"
        );
        assert_eq!(
            lines[3],
            "shape = shape.rotate([0], [0.0, 1.0, 0.0], 15.0, #{ about: [0.0, 0.5, 0.0] });"
        );
        assert_eq!(lines[4], "shape = shape.scale([4], [1.0, 1.25, 1.0]);");
        assert_eq!(
            lines[5],
            "shape = shape.replace([3], load_shape(\"legs\"), [5, 6]);"
        );
        assert_eq!(lines[6], "shape = shape.add(training_shape(7), [0]);");
        assert_eq!(lines[7], "shape = shape.remove([9]);");
        assert_eq!(
            lines[8],
            "shape = interpolate(shape, training_shape(5), 0.5);"
        );
        assert_eq!(
            lines[9],
            "export_mesh(shape, \"edited\", #{ resolution: 64, coarse: 16, preview: false });"
        );
        assert_eq!(generated.edit_at(3), Some(0));
        assert_eq!(generated.edit_at(9), Some(6));
        assert_eq!(generated.edit_at(10), None);
        crate::recipe::validate(&generated.recipe).unwrap();
    }

    #[test]
    fn names_are_escaped_and_bad_lists_are_refused_with_the_edit() {
        let list = EditList {
            base: ShapeRef::Saved("a \"quoted\"\\name".into()),
            edits: vec![],
        };
        let generated = list.to_recipe("s.rhai", &export()).unwrap();
        assert!(
            generated
                .recipe
                .text
                .contains(r#"load_shape("a \"quoted\"\\name")"#),
            "{}",
            generated.recipe.text
        );
        assert!(
            generated
                .recipe
                .text
                .ends_with("save_shape(shape, \"kept \\\"one\\\"\");\n")
        );
        crate::recipe::validate(&generated.recipe).unwrap();

        let moved = |offset: [f64; 3]| EditList {
            base: ShapeRef::Training(0),
            edits: vec![
                EditCommand::Remove { parts: vec![1] },
                EditCommand::Translate {
                    parts: vec![0],
                    offset,
                    mirror: false,
                },
            ],
        };
        let err = moved([f64::NAN, 0.0, 0.0])
            .to_recipe("s.rhai", &export())
            .unwrap_err();
        assert_eq!(
            err.to_string(),
            "edit 1 (translate): offset must be finite numbers within ±1000"
        );
        let blend_then_edit = EditList {
            base: ShapeRef::Training(0),
            edits: vec![
                EditCommand::Interpolate {
                    target: ShapeRef::Training(1),
                    alpha: 0.5,
                    parts: None,
                },
                EditCommand::Remove { parts: vec![0] },
            ],
        };
        let err = blend_then_edit.to_recipe("s.rhai", &export()).unwrap_err();
        assert!(
            err.to_string().starts_with("edit 0 (interpolate): "),
            "{err}"
        );
        let saved_blend = EditList {
            base: ShapeRef::Training(0),
            edits: vec![EditCommand::Interpolate {
                target: ShapeRef::Training(1),
                alpha: 0.5,
                parts: Some(vec![1]),
            }],
        };
        assert!(matches!(
            saved_blend.to_recipe("s.rhai", &export()),
            Err(EditListError::Invalid(_))
        ));
        let unknown: Result<EditList, _> =
            serde_json::from_str(r#"{"base": {"training": 0}, "edits": [{"op": "explode"}]}"#);
        assert!(unknown.is_err());
    }
}
