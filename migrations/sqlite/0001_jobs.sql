-- Jobs, their append-only event log, published artifacts, saved shapes and hashed inputs.
-- Times are milliseconds since the Unix epoch.

CREATE TABLE jobs (
    id               INTEGER PRIMARY KEY AUTOINCREMENT,
    recipe_name      TEXT    NOT NULL,
    recipe_text      TEXT    NOT NULL,
    params           TEXT    NOT NULL,              -- JSON object
    model_id         TEXT    NOT NULL,              -- SHA-256 of the model weights
    input_roots      TEXT    NOT NULL,              -- JSON array of folders the recipe may read
    output_dir       TEXT    NOT NULL,              -- where artifacts are published
    fingerprint      TEXT    NOT NULL,              -- SHA-256 of recipe, params, inputs, model
    idempotency_key  TEXT    UNIQUE,                -- client-chosen; one job per key
    priority         INTEGER NOT NULL DEFAULT 0,    -- higher runs first
    state            TEXT    NOT NULL DEFAULT 'queued'
                     CHECK (state IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    attempts         INTEGER NOT NULL DEFAULT 0,
    max_attempts     INTEGER NOT NULL DEFAULT 3,
    run_after_ms     INTEGER NOT NULL,              -- backoff: not claimed before this
    lease_owner      TEXT,
    lease_until_ms   INTEGER,
    fence            INTEGER NOT NULL DEFAULT 0,    -- bumped by every claim; writes must match
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    error            TEXT,                          -- JSON: the last failure
    pipeline         TEXT,                          -- pipeline file that enqueued it
    replay_of        INTEGER REFERENCES jobs (id),
    created_ms       INTEGER NOT NULL,
    started_ms       INTEGER,
    finished_ms      INTEGER
);

CREATE INDEX jobs_claim ON jobs (state, priority DESC, id);
CREATE INDEX jobs_fingerprint ON jobs (fingerprint);

CREATE TABLE job_inputs (
    job_id INTEGER NOT NULL REFERENCES jobs (id),
    path   TEXT    NOT NULL,
    sha256 TEXT    NOT NULL,
    PRIMARY KEY (job_id, path)
);

CREATE TABLE events (
    id     INTEGER PRIMARY KEY AUTOINCREMENT,
    job_id INTEGER NOT NULL REFERENCES jobs (id),
    fence  INTEGER NOT NULL,                        -- the attempt that wrote it (0: the store)
    at_ms  INTEGER NOT NULL,
    kind   TEXT    NOT NULL,                        -- state, operation, log, progress, artifact
    data   TEXT    NOT NULL                         -- JSON
);

CREATE INDEX events_job ON events (job_id, id);

CREATE TRIGGER events_no_update BEFORE UPDATE ON events
BEGIN
    SELECT RAISE(ABORT, 'events are append-only');
END;

CREATE TRIGGER events_no_delete BEFORE DELETE ON events
BEGIN
    SELECT RAISE(ABORT, 'events are append-only');
END;

CREATE TABLE artifacts (
    id         INTEGER PRIMARY KEY AUTOINCREMENT,
    job_id     INTEGER NOT NULL REFERENCES jobs (id),
    name       TEXT    NOT NULL,
    path       TEXT    NOT NULL,
    sha256     TEXT    NOT NULL,
    bytes      INTEGER NOT NULL,
    media_type TEXT    NOT NULL,
    created_ms INTEGER NOT NULL,
    UNIQUE (job_id, name)
);

CREATE INDEX artifacts_sha256 ON artifacts (sha256);

CREATE TABLE shapes (
    id         INTEGER PRIMARY KEY AUTOINCREMENT,
    name       TEXT    NOT NULL,
    job_id     INTEGER NOT NULL REFERENCES jobs (id),
    fence      INTEGER NOT NULL,
    sha256     TEXT    NOT NULL,
    data       BLOB    NOT NULL,                    -- .spgp bytes
    created_ms INTEGER NOT NULL
);

CREATE INDEX shapes_name ON shapes (name, id);
