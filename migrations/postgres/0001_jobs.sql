-- The PostgreSQL job store: the same tables, columns and rules as the SQLite store's
-- migrations (migrations/sqlite), in one step. Times are milliseconds since the Unix epoch,
-- JSON is stored as text, flags as 0 or 1, so both stores decode rows alike.

CREATE TABLE jobs (
    id               BIGSERIAL PRIMARY KEY,
    recipe_name      TEXT    NOT NULL,
    recipe_text      TEXT    NOT NULL,
    params           TEXT    NOT NULL,              -- JSON object
    model_id         TEXT    NOT NULL,              -- SHA-256 of the model weights
    input_roots      TEXT    NOT NULL,              -- JSON array of folders the recipe may read
    output_dir       TEXT    NOT NULL,              -- where artifacts are published
    fingerprint      TEXT    NOT NULL,              -- SHA-256 of recipe, params, inputs, model
    idempotency_key  TEXT    UNIQUE,                -- client-chosen; one job per key
    priority         BIGINT  NOT NULL DEFAULT 0,    -- higher runs first
    state            TEXT    NOT NULL DEFAULT 'queued'
                     CHECK (state IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    attempts         BIGINT  NOT NULL DEFAULT 0,
    max_attempts     BIGINT  NOT NULL DEFAULT 3,
    run_after_ms     BIGINT  NOT NULL,              -- backoff: not claimed before this
    lease_owner      TEXT,
    lease_until_ms   BIGINT,
    fence            BIGINT  NOT NULL DEFAULT 0,    -- bumped by every claim; writes must match
    cancel_requested BIGINT  NOT NULL DEFAULT 0,
    error            TEXT,                          -- JSON: the last failure
    pipeline         TEXT,                          -- pipeline file that enqueued it
    replay_of        BIGINT  REFERENCES jobs (id),
    created_ms       BIGINT  NOT NULL,
    started_ms       BIGINT,
    finished_ms      BIGINT,
    crashes          BIGINT  NOT NULL DEFAULT 0     -- attempts whose worker stopped
);

CREATE INDEX jobs_claim ON jobs (state, priority DESC, id);
CREATE INDEX jobs_fingerprint ON jobs (fingerprint);

CREATE TABLE job_inputs (
    job_id BIGINT NOT NULL REFERENCES jobs (id),
    path   TEXT   NOT NULL,
    sha256 TEXT   NOT NULL,
    PRIMARY KEY (job_id, path)
);

CREATE TABLE events (
    id     BIGSERIAL PRIMARY KEY,
    job_id BIGINT NOT NULL REFERENCES jobs (id),
    fence  BIGINT NOT NULL,                         -- the attempt that wrote it (0: the store)
    at_ms  BIGINT NOT NULL,
    kind   TEXT   NOT NULL,                         -- state, operation, log, progress, artifact
    data   TEXT   NOT NULL                          -- JSON
);

CREATE INDEX events_job ON events (job_id, id);

CREATE TABLE artifacts (
    id         BIGSERIAL PRIMARY KEY,
    job_id     BIGINT NOT NULL REFERENCES jobs (id),
    name       TEXT   NOT NULL,
    path       TEXT   NOT NULL,
    sha256     TEXT   NOT NULL,
    bytes      BIGINT NOT NULL,
    media_type TEXT   NOT NULL,
    created_ms BIGINT NOT NULL,
    UNIQUE (job_id, name)
);

CREATE INDEX artifacts_sha256 ON artifacts (sha256);

CREATE TABLE shapes (
    id         BIGSERIAL PRIMARY KEY,
    name       TEXT   NOT NULL,
    job_id     BIGINT NOT NULL REFERENCES jobs (id),
    fence      BIGINT NOT NULL,
    sha256     TEXT   NOT NULL,
    data       BYTEA  NOT NULL,                     -- .spgp bytes
    created_ms BIGINT NOT NULL
);

CREATE INDEX shapes_name ON shapes (name, id);

CREATE TABLE prunes (
    id      BIGSERIAL PRIMARY KEY,
    at_ms   BIGINT NOT NULL,
    rule    TEXT   NOT NULL,                        -- JSON: before_ms and keep
    jobs    BIGINT NOT NULL,
    events  BIGINT NOT NULL,
    archive TEXT                                    -- JSON-lines file of the removed jobs
);

CREATE TABLE pruned_jobs (
    job_id   BIGINT PRIMARY KEY,
    prune_id BIGINT NOT NULL REFERENCES prunes (id)
);

-- Events are append-only, but for the jobs a prune removes.
CREATE FUNCTION events_append_only() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    IF TG_OP = 'UPDATE'
       OR NOT EXISTS (SELECT 1 FROM pruned_jobs WHERE job_id = OLD.job_id) THEN
        RAISE EXCEPTION 'events are append-only';
    END IF;
    RETURN OLD;
END;
$$;

CREATE TRIGGER events_append_only BEFORE UPDATE OR DELETE ON events
FOR EACH ROW EXECUTE FUNCTION events_append_only();
