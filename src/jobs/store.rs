//! [`Store`]: the job store a URL names, SQLite or PostgreSQL, behind one type, so the daemon,
//! the workers and the job commands are written once.

use super::prune::{PruneReport, PruneRule};
use super::{
    ArtifactRow, Event, Finish, Job, JobFilter, JobId, JobState, JobStore, Lease, NewJob, PgStore,
    ShapeRow, SqliteStore, StoreError, Submitted,
};
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Duration;

/// Where the jobs are recorded: `sqlite://FILE` or `postgres://USER@HOST/DB` (also
/// `postgresql://`, with `?host=/socket/dir` for a Unix socket).
#[derive(Clone, PartialEq, Eq)]
pub enum StoreUrl {
    /// An SQLite database file (created when missing).
    Sqlite(PathBuf),
    /// A PostgreSQL connection URL.
    Postgres(String),
}

impl StoreUrl {
    /// The embedded default: `DATA_DIR/spaghetti.db`.
    pub fn in_data_dir(data_dir: &Path) -> Self {
        Self::Sqlite(data_dir.join("spaghetti.db"))
    }
}

impl FromStr for StoreUrl {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        if s.starts_with("postgres://") || s.starts_with("postgresql://") {
            return Ok(Self::Postgres(s.to_string()));
        }
        match s
            .strip_prefix("sqlite://")
            .or_else(|| s.strip_prefix("sqlite:"))
        {
            Some(file) if !file.is_empty() => Ok(Self::Sqlite(PathBuf::from(file))),
            _ => Err(format!(
                "'{s}': expected sqlite://FILE or postgres://USER@HOST/DATABASE"
            )),
        }
    }
}

/// Shows the URL without its password.
impl fmt::Display for StoreUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Sqlite(file) => write!(f, "sqlite://{}", file.display()),
            Self::Postgres(url) => {
                let (scheme, rest) = url.split_once("://").unwrap_or(("", url));
                let end = rest.find(['/', '?']).unwrap_or(rest.len());
                match rest[..end].rsplit_once('@') {
                    Some((userinfo, host)) if userinfo.contains(':') => {
                        let user = userinfo.split(':').next().unwrap_or("");
                        write!(f, "{scheme}://{user}:***@{host}{}", &rest[end..])
                    }
                    _ => f.write_str(url),
                }
            }
        }
    }
}

impl fmt::Debug for StoreUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(self, f)
    }
}

/// A job store of either kind.
#[derive(Clone, Debug)]
pub enum Store {
    /// The embedded store, one host.
    Sqlite(SqliteStore),
    /// The shared store, many hosts.
    Postgres(PgStore),
}

impl Store {
    /// Opens the store `url` names, with `data_dir` as the artifact root (default job folders,
    /// archives, the studio's scratch space), applying its migrations.
    pub async fn open(url: &StoreUrl, data_dir: &Path) -> Result<Self, StoreError> {
        Ok(match url {
            StoreUrl::Sqlite(file) => Self::Sqlite(SqliteStore::open_file(file, data_dir).await?),
            StoreUrl::Postgres(url) => Self::Postgres(PgStore::open(url, data_dir).await?),
        })
    }

    /// The artifact root.
    pub fn data_dir(&self) -> &Path {
        match self {
            Self::Sqlite(s) => s.data_dir(),
            Self::Postgres(s) => s.data_dir(),
        }
    }

    /// Removes the finished jobs `rule` matches that nothing kept depends on
    /// ([`prune`](super::prune)).
    pub async fn prune(&self, rule: PruneRule, dry_run: bool) -> Result<PruneReport, StoreError> {
        match self {
            Self::Sqlite(s) => s.prune(rule, dry_run).await,
            Self::Postgres(s) => s.prune(rule, dry_run).await,
        }
    }
}

/// `self.$method(args)` on whichever store this is.
macro_rules! forward {
    ($self:ident . $method:ident ( $($arg:expr),* )) => {
        match $self {
            Store::Sqlite(s) => s.$method($($arg),*).await,
            Store::Postgres(s) => s.$method($($arg),*).await,
        }
    };
}

impl JobStore for Store {
    async fn submit(&self, job: &NewJob) -> Result<Submitted, StoreError> {
        forward!(self.submit(job))
    }

    async fn claim(
        &self,
        owner: &str,
        model: &str,
        lease: Duration,
        only: Option<JobId>,
    ) -> Result<Option<Lease>, StoreError> {
        forward!(self.claim(owner, model, lease, only))
    }

    async fn heartbeat(&self, lease: &Lease, extend: Duration) -> Result<bool, StoreError> {
        forward!(self.heartbeat(lease, extend))
    }

    async fn append(
        &self,
        lease: &Lease,
        kind: &str,
        data: &serde_json::Value,
    ) -> Result<(), StoreError> {
        forward!(self.append(lease, kind, data))
    }

    async fn save_shape(
        &self,
        lease: &Lease,
        name: &str,
        sha256: &str,
        bytes: &[u8],
    ) -> Result<(), StoreError> {
        forward!(self.save_shape(lease, name, sha256, bytes))
    }

    async fn load_shape(
        &self,
        name: &str,
        by: JobId,
    ) -> Result<Option<(ShapeRow, Vec<u8>)>, StoreError> {
        forward!(self.load_shape(name, by))
    }

    async fn finish(
        &self,
        lease: &Lease,
        finish: Finish,
        publish: Box<dyn FnOnce() -> std::io::Result<()> + Send>,
    ) -> Result<(), StoreError> {
        forward!(self.finish(lease, finish, publish))
    }

    async fn cancel(&self, id: JobId) -> Result<Job, StoreError> {
        forward!(self.cancel(id))
    }

    async fn retry(&self, id: JobId) -> Result<Job, StoreError> {
        forward!(self.retry(id))
    }

    async fn get(&self, id: JobId) -> Result<Option<Job>, StoreError> {
        forward!(self.get(id))
    }

    async fn list(&self, filter: &JobFilter) -> Result<Vec<Job>, StoreError> {
        forward!(self.list(filter))
    }

    async fn by_fingerprint(&self, fingerprint: &str) -> Result<Vec<Job>, StoreError> {
        forward!(self.by_fingerprint(fingerprint))
    }

    async fn events(&self, id: JobId, after: i64) -> Result<Vec<Event>, StoreError> {
        forward!(self.events(id, after))
    }

    async fn events_after(&self, after: i64, limit: i64) -> Result<Vec<Event>, StoreError> {
        forward!(self.events_after(after, limit))
    }

    async fn last_event_id(&self) -> Result<i64, StoreError> {
        forward!(self.last_event_id())
    }

    async fn artifacts(&self, id: JobId) -> Result<Vec<ArtifactRow>, StoreError> {
        forward!(self.artifacts(id))
    }

    async fn find_artifacts(&self, key: &str) -> Result<Vec<ArtifactRow>, StoreError> {
        forward!(self.find_artifacts(key))
    }

    async fn find_shape(&self, sha256: &str) -> Result<Option<ShapeRow>, StoreError> {
        forward!(self.find_shape(sha256))
    }

    async fn shape_named(&self, name: &str) -> Result<Option<ShapeRow>, StoreError> {
        forward!(self.shape_named(name))
    }

    async fn saved_shapes(&self, limit: i64) -> Result<Vec<ShapeRow>, StoreError> {
        forward!(self.saved_shapes(limit))
    }

    async fn inputs(&self, id: JobId) -> Result<Vec<(String, String)>, StoreError> {
        forward!(self.inputs(id))
    }

    async fn state_counts(&self) -> Result<(Vec<(JobState, i64)>, i64), StoreError> {
        forward!(self.state_counts())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn store_urls_parse_and_print_without_passwords() {
        assert_eq!(
            "sqlite:///tmp/a.db".parse::<StoreUrl>(),
            Ok(StoreUrl::Sqlite("/tmp/a.db".into()))
        );
        assert_eq!(
            "sqlite:rel/a.db".parse::<StoreUrl>(),
            Ok(StoreUrl::Sqlite("rel/a.db".into()))
        );
        let pg: StoreUrl = "postgres://jobs:s3cret@db.lan:5432/spaghetti"
            .parse()
            .unwrap();
        assert_eq!(pg.to_string(), "postgres://jobs:***@db.lan:5432/spaghetti");
        let socket: StoreUrl = "postgresql://postgres@/jobs?host=/run/pg".parse().unwrap();
        assert_eq!(
            socket.to_string(),
            "postgresql://postgres@/jobs?host=/run/pg"
        );
        for bad in ["mysql://x", "sqlite://", "spaghetti.db"] {
            let e = bad.parse::<StoreUrl>().unwrap_err();
            assert!(e.contains(bad) && e.contains("postgres://"), "{e}");
        }
    }
}
