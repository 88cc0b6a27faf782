-- When a cancel of a running experiment was first asked. A worker that keeps heartbeating but
-- does not stop (e.g. stuck in a long initialisation) must not hold the job, and its tenant's
-- running slot, for ever: the rescuer revokes the lease one lease period after this time.
ALTER TABLE experiments ADD COLUMN cancel_requested_at INTEGER;
