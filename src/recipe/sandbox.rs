//! [`Sandbox`]: the only paths a recipe can reach: files under its input roots (read) and names
//! inside its job's output folder (write).

use std::path::{Component, Path, PathBuf};

/// A path a recipe asked for and may not have.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum SandboxError {
    /// A read outside every input root.
    #[error("reading '{0}' is refused: it is not inside an input root")]
    OutsideInputs(String),
    /// A read of a path inside a root that a symbolic link leads out of it.
    #[error(
        "reading '{path}' is refused: it is a symbolic link to '{}', which is outside every \
         input root",
        target.display()
    )]
    LinkLeadsOut {
        /// The path asked for.
        path: String,
        /// Where the link leads.
        target: PathBuf,
    },
    /// A read of something that does not exist under any root.
    #[error(
        "'{path}' was not found under the input roots ({}); add its folder with --input-root",
        roots_list(roots)
    )]
    NotFound {
        /// The path asked for.
        path: String,
        /// The roots searched.
        roots: Vec<PathBuf>,
    },
    /// An output name that is absolute, climbs with `..`, is hidden, or has odd characters.
    #[error(
        "output name '{0}' is refused: use relative names of letters, digits, '-', '_' and '.', \
         with no '..' and no leading '.'"
    )]
    BadOutputName(String),
    /// An output path that already exists as a link.
    #[error("output '{0}' is refused: a link is in the way")]
    LinkInTheWay(String),
    /// The file system failed.
    #[error("{0}")]
    Io(String),
}

fn roots_list(roots: &[PathBuf]) -> String {
    if roots.is_empty() {
        return "none".into();
    }
    roots
        .iter()
        .map(|r| r.display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// Input roots (canonical folders a recipe may read below) and the output folder.
#[derive(Clone, Debug)]
pub struct Sandbox {
    inputs: Vec<PathBuf>,
    output: PathBuf,
}

impl Sandbox {
    /// A sandbox reading below `inputs` and writing into `output`, which is created by the
    /// first write (a recipe that writes nothing leaves no folder). Roots that do not exist
    /// are dropped.
    pub fn new(inputs: &[PathBuf], output: &Path) -> Result<Self, SandboxError> {
        let output = std::path::absolute(output)
            .map_err(|e| SandboxError::Io(format!("{}: {e}", output.display())))?;
        let inputs = inputs
            .iter()
            .filter_map(|r| r.canonicalize().ok())
            .collect();
        Ok(Self { inputs, output })
    }

    /// The output folder (absolute; it exists once something was written).
    pub fn output_dir(&self) -> &Path {
        &self.output
    }

    /// The input roots.
    pub fn input_roots(&self) -> &[PathBuf] {
        &self.inputs
    }

    /// Resolves a path a recipe wants to read (see [`resolve_input`]).
    pub fn input(&self, path: &str) -> Result<PathBuf, SandboxError> {
        resolve_input(&self.inputs, path)
    }

    /// The path for output `name` (such as `chairs/mixed.glb`), after checking the name;
    /// nothing is created (the writer makes the parent folders).
    pub fn output(&self, name: &str) -> Result<PathBuf, SandboxError> {
        let bad = || SandboxError::BadOutputName(name.into());
        let rel = Path::new(name);
        if name.is_empty() || name.len() > 200 {
            return Err(bad());
        }
        for c in rel.components() {
            let Component::Normal(part) = c else {
                return Err(bad());
            };
            let part = part.to_str().ok_or_else(bad)?;
            let ok_chars = part
                .chars()
                .all(|ch| ch.is_ascii_alphanumeric() || matches!(ch, '-' | '_' | '.'));
            if part.starts_with('.') || !ok_chars {
                return Err(bad());
            }
        }
        let path = self.output.join(rel);
        // No component below the output folder may be a link (it could point anywhere).
        let mut at = self.output.clone();
        for c in rel.components() {
            at.push(c);
            if at
                .symlink_metadata()
                .is_ok_and(|m| m.file_type().is_symlink())
            {
                return Err(SandboxError::LinkInTheWay(name.into()));
            }
        }
        Ok(path)
    }
}

/// Resolves a path below canonical `roots`: relative paths are tried under each root in order;
/// absolute ones must lie inside a root. Links are followed, and must stay inside.
pub fn resolve_input(roots: &[PathBuf], path: &str) -> Result<PathBuf, SandboxError> {
    let asked = Path::new(path);
    let candidates: Vec<PathBuf> = if asked.is_absolute() {
        vec![asked.to_path_buf()]
    } else {
        roots.iter().map(|r| r.join(asked)).collect()
    };
    let mut outside = false;
    for c in candidates {
        let Ok(real) = c.canonicalize() else { continue };
        if roots.iter().any(|r| real.starts_with(r)) {
            return Ok(real);
        }
        let climbs = asked.components().any(|x| x == Component::ParentDir);
        if !climbs && roots.iter().any(|r| c.starts_with(r)) {
            return Err(SandboxError::LinkLeadsOut {
                path: path.into(),
                target: real,
            });
        }
        outside = true;
    }
    if outside || (asked.is_absolute() && !roots.iter().any(|r| asked.starts_with(r))) {
        Err(SandboxError::OutsideInputs(path.into()))
    } else {
        Err(SandboxError::NotFound {
            path: path.into(),
            roots: roots.to_vec(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sandbox() -> (tempfile::TempDir, Sandbox) {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("in/sub")).unwrap();
        std::fs::write(dir.path().join("in/sub/a.obj"), "v 0 0 0").unwrap();
        std::fs::write(dir.path().join("secret"), "x").unwrap();
        let s = Sandbox::new(&[dir.path().join("in")], &dir.path().join("out")).unwrap();
        (dir, s)
    }

    #[test]
    fn reads_only_below_the_roots() {
        let (dir, s) = sandbox();
        assert!(s.input("sub/a.obj").unwrap().ends_with("in/sub/a.obj"));
        let abs = dir.path().join("in/sub/a.obj");
        assert!(s.input(abs.to_str().unwrap()).is_ok());
        assert_eq!(
            s.input("/etc/passwd"),
            Err(SandboxError::OutsideInputs("/etc/passwd".into()))
        );
        assert_eq!(
            s.input("../secret"),
            Err(SandboxError::OutsideInputs("../secret".into()))
        );
        let missing = s.input("sub/missing.obj").unwrap_err();
        assert_eq!(
            missing,
            SandboxError::NotFound {
                path: "sub/missing.obj".into(),
                roots: s.input_roots().to_vec()
            }
        );
        assert!(missing.to_string().contains("--input-root"), "{missing}");
        std::os::unix::fs::symlink(dir.path().join("secret"), dir.path().join("in/link")).unwrap();
        let e = s.input("link").unwrap_err();
        assert_eq!(
            e,
            SandboxError::LinkLeadsOut {
                path: "link".into(),
                target: dir.path().join("secret").canonicalize().unwrap()
            }
        );
        assert!(e.to_string().contains("symbolic link to"), "{e}");
    }

    #[test]
    fn writes_only_checked_names_inside_the_output() {
        let (dir, s) = sandbox();
        assert!(
            s.output("chairs/mixed.glb")
                .unwrap()
                .starts_with(s.output_dir())
        );
        for bad in ["../x", "/tmp/x", "a/../../x", ".hidden", "a b", ""] {
            assert!(
                matches!(s.output(bad), Err(SandboxError::BadOutputName(_))),
                "{bad}"
            );
        }
        assert!(!s.output_dir().exists(), "checking a name creates nothing");
        std::fs::create_dir_all(s.output_dir()).unwrap();
        std::os::unix::fs::symlink(dir.path(), s.output_dir().join("escape")).unwrap();
        assert_eq!(
            s.output("escape/x.glb"),
            Err(SandboxError::LinkInTheWay("escape/x.glb".into()))
        );
    }
}
