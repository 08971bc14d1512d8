//! What the binary carries, so that it runs from any folder after `cargo install`: the bundled
//! model, the training presets, the example recipes and the example inputs, embedded at build
//! time. Nothing here reads the source tree at run time.

use std::path::{Path, PathBuf};

/// One embedded file: its path relative to the repository root, and its bytes.
#[derive(Debug)]
pub struct BundledFile {
    /// Path in the repository, e.g. `scripts/demo.rhai`.
    pub path: &'static str,
    /// The file's bytes as they were at build time.
    pub bytes: &'static [u8],
}

impl BundledFile {
    /// The file name (the last component of [`BundledFile::path`]).
    pub fn name(&self) -> &'static str {
        self.path.rsplit('/').next().unwrap_or(self.path)
    }
}

macro_rules! embed {
    ($($path:literal),* $(,)?) => {
        &[$(BundledFile { path: $path, bytes: include_bytes!(concat!("../", $path)) }),*]
    };
}

/// A checkpoint folder embedded in the binary.
#[derive(Debug)]
pub struct BundledModel {
    /// The name `--model` takes, e.g. `chairs-small`.
    pub name: &'static str,
    /// The category it models, which `--model` also takes (`chair`).
    pub category: &'static str,
    /// The checkpoint's files (no training state: a bundled model is for use, not for resuming).
    pub files: &'static [BundledFile],
}

impl BundledModel {
    /// The bytes of `file` (e.g. `model.bpk`), if the checkpoint has it.
    pub fn file(&self, file: &str) -> Option<&'static [u8]> {
        self.files
            .iter()
            .find(|f| f.name() == file)
            .map(|f| f.bytes)
    }
}

/// The name of the model `--model` loads when none is named.
pub const DEFAULT_MODEL: &str = "chairs-small";

/// The models embedded in the binary.
pub static MODELS: &[BundledModel] = &[
    BundledModel {
        name: "chairs-small",
        category: "chair",
        files: embed!(
            "models/chairs-small/checkpoint.json",
            "models/chairs-small/config.json",
            "models/chairs-small/latent_distribution.json",
            "models/chairs-small/latents.bpk",
            "models/chairs-small/model.bpk",
            "models/chairs-small/part_labels.json",
            "models/chairs-small/shapes.json",
        ),
    },
    BundledModel {
        name: "tables-small",
        category: "table",
        files: embed!(
            "models/tables-small/checkpoint.json",
            "models/tables-small/config.json",
            "models/tables-small/latent_distribution.json",
            "models/tables-small/latents.bpk",
            "models/tables-small/model.bpk",
            "models/tables-small/part_labels.json",
            "models/tables-small/shapes.json",
        ),
    },
    BundledModel {
        name: "lamps-small",
        category: "lamp",
        files: embed!(
            "models/lamps-small/checkpoint.json",
            "models/lamps-small/config.json",
            "models/lamps-small/latent_distribution.json",
            "models/lamps-small/latents.bpk",
            "models/lamps-small/model.bpk",
            "models/lamps-small/part_labels.json",
            "models/lamps-small/shapes.json",
        ),
    },
    BundledModel {
        name: "airplanes-small",
        category: "airplane",
        files: embed!(
            "models/airplanes-small/checkpoint.json",
            "models/airplanes-small/config.json",
            "models/airplanes-small/latent_distribution.json",
            "models/airplanes-small/latents.bpk",
            "models/airplanes-small/model.bpk",
            "models/airplanes-small/part_labels.json",
            "models/airplanes-small/shapes.json",
        ),
    },
];

/// The default model (`--model` when none is named).
pub fn default_model() -> &'static BundledModel {
    model(DEFAULT_MODEL).expect("DEFAULT_MODEL names a bundled model")
}

/// The bundled model called `name`, or the one for the category `name` (`chair`).
pub fn model(name: &str) -> Option<&'static BundledModel> {
    MODELS
        .iter()
        .find(|m| m.name == name)
        .or_else(|| MODELS.iter().find(|m| m.category == name))
}

/// The training presets (`configs/*.yaml`), which `--config` may name without the folder.
pub static PRESETS: &[BundledFile] = embed!(
    "configs/medium.yaml",
    "configs/paper.yaml",
    "configs/small-half-augmentation.yaml",
    "configs/small-mix.yaml",
    "configs/small-no-dis.yaml",
    "configs/small-no-enc.yaml",
    "configs/small-stretch.yaml",
    "configs/small.yaml",
    "configs/tiny.yaml",
);

/// The text of preset `name` (`small` or `small.yaml`).
pub fn preset(name: &str) -> Option<&'static str> {
    let file = format!("{}.yaml", name.trim_end_matches(".yaml"));
    let found = PRESETS.iter().find(|p| p.name() == file)?;
    std::str::from_utf8(found.bytes).ok()
}

/// The example recipes (`scripts/*.rhai`): the daemon's recipe folder unless `--recipes` names
/// another.
pub static SCRIPTS: &[BundledFile] = embed!(
    "scripts/demo.rhai",
    "scripts/generate_batch.rhai",
    "scripts/interpolate_backs.rhai",
    "scripts/invert.rhai",
    "scripts/mix_parts.rhai",
    "scripts/stretch_legs.rhai",
);

/// The text of example recipe `name` (e.g. `demo.rhai`).
pub fn script(name: &str) -> Option<&'static str> {
    let found = SCRIPTS.iter().find(|s| s.name() == name)?;
    std::str::from_utf8(found.bytes).ok()
}

/// The example inputs the recipes read (`examples/`): three unseen chairs with part records and
/// a saved part set.
pub static EXAMPLES: &[BundledFile] = embed!(
    "examples/chairs/chair_00000.parts.json",
    "examples/chairs/chair_00000.ply",
    "examples/chairs/chair_00001.parts.json",
    "examples/chairs/chair_00001.ply",
    "examples/chairs/chair_00002.parts.json",
    "examples/chairs/chair_00002.ply",
    "examples/parts/mixed.spgp",
);

/// What [`write_files`] did with each file.
#[derive(Debug, Default)]
pub struct Written {
    /// Files written.
    pub written: Vec<PathBuf>,
    /// Files already there with the same bytes.
    pub unchanged: Vec<PathBuf>,
    /// Files already there with other bytes, left as they are (they are the user's).
    pub kept: Vec<PathBuf>,
}

/// Writes `files` under `dir`, each at its path less the first component (`examples/chairs/x`
/// becomes `DIR/chairs/x`) or under `subdir` when given; files already there are never
/// overwritten.
pub fn write_files(
    files: &[BundledFile],
    dir: &Path,
    subdir: Option<&str>,
) -> std::io::Result<Written> {
    let mut report = Written::default();
    for f in files {
        let relative = match subdir {
            Some(s) => Path::new(s).join(f.name()),
            None => PathBuf::from(f.path.split_once('/').map_or(f.path, |(_, rest)| rest)),
        };
        let target = dir.join(relative);
        match std::fs::read(&target) {
            Ok(existing) if existing == f.bytes => report.unchanged.push(target),
            Ok(_) => report.kept.push(target),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                if let Some(parent) = target.parent() {
                    std::fs::create_dir_all(parent)?;
                }
                let tmp = target.with_extension("tmp-bundled");
                std::fs::write(&tmp, f.bytes)?;
                std::fs::rename(&tmp, &target)?;
                report.written.push(target);
            }
            Err(e) => return Err(e),
        }
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every file of the embedded folders is embedded: a new script, preset or example cannot
    /// be forgotten here and then be missing from an installed binary.
    #[test]
    fn every_file_of_the_bundled_folders_is_embedded() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let paths = |files: &[BundledFile]| files.iter().map(|f| f.path).collect::<Vec<_>>();
        let mut folders = vec![
            ("configs".to_string(), paths(PRESETS)),
            ("scripts".to_string(), paths(SCRIPTS)),
            ("examples/chairs".to_string(), paths(EXAMPLES)),
            ("examples/parts".to_string(), paths(EXAMPLES)),
        ];
        for m in MODELS {
            folders.push((format!("models/{}", m.name), paths(m.files)));
        }
        for (folder, embedded) in folders {
            for entry in std::fs::read_dir(root.join(&folder)).unwrap() {
                let path = format!("{folder}/{}", entry.unwrap().file_name().to_string_lossy());
                assert!(embedded.contains(&path.as_str()), "{path} is not embedded");
            }
        }
        assert!(preset("small").is_some() && preset("tiny.yaml").is_some());
        // A model is found by its name and by its category's.
        for m in MODELS {
            assert_eq!(model(m.name).unwrap().name, m.name);
            assert_eq!(model(m.category).unwrap().category, m.category);
        }
        assert_eq!(model("chair").unwrap().name, DEFAULT_MODEL);
        assert!(script("demo.rhai").unwrap().contains("invert_all"));
    }

    #[test]
    fn writing_keeps_what_is_there() {
        let dir = tempfile::tempdir().unwrap();
        let first = write_files(EXAMPLES, dir.path(), None).unwrap();
        assert_eq!(first.written.len(), EXAMPLES.len());
        assert!(dir.path().join("chairs/chair_00000.ply").is_file());
        let mine = dir.path().join("parts/mixed.spgp");
        std::fs::write(&mine, "mine").unwrap();
        let second = write_files(EXAMPLES, dir.path(), None).unwrap();
        assert_eq!(second.kept, vec![mine.clone()]);
        assert_eq!(second.unchanged.len(), EXAMPLES.len() - 1);
        assert_eq!(std::fs::read_to_string(&mine).unwrap(), "mine");
        let scripts = write_files(SCRIPTS, dir.path(), Some("recipes")).unwrap();
        assert!(
            scripts
                .written
                .iter()
                .all(|p| p.starts_with(dir.path().join("recipes")))
        );
    }
}
