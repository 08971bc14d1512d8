-- Attempts that ended because their worker stopped (the lease expired while running): after a
-- few, the job is quarantined (a poison pill), whatever its max_attempts.
ALTER TABLE jobs ADD COLUMN crashes INTEGER NOT NULL DEFAULT 0;
