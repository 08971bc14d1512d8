-- Pruning: finished jobs that nothing kept depends on are removed with their events, artifact
-- records, inputs and saved shapes. Each prune is recorded, with the jobs it removed, and its
-- archive file holds what they were; events stay append-only for every job that remains.
CREATE TABLE prunes (
    id      INTEGER PRIMARY KEY AUTOINCREMENT,
    at_ms   INTEGER NOT NULL,
    rule    TEXT    NOT NULL,                       -- JSON: before_ms and keep
    jobs    INTEGER NOT NULL,
    events  INTEGER NOT NULL,
    archive TEXT                                    -- JSON-lines file of the removed jobs
);

CREATE TABLE pruned_jobs (
    job_id   INTEGER PRIMARY KEY,
    prune_id INTEGER NOT NULL REFERENCES prunes (id)
);

DROP TRIGGER events_no_delete;

CREATE TRIGGER events_no_delete BEFORE DELETE ON events
WHEN NOT EXISTS (SELECT 1 FROM pruned_jobs WHERE job_id = OLD.job_id)
BEGIN
    SELECT RAISE(ABORT, 'events are append-only');
END;
