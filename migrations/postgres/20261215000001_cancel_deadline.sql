-- When a cancel of a running experiment was first asked (see migrations/sqlite/ of the same
-- version): the rescuer revokes an unacknowledged cancel's lease one lease period after it.
ALTER TABLE experiments ADD COLUMN cancel_requested_at BIGINT;
