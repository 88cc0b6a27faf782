-- Coalition's schema: tenants and their API keys, experiments (the job queue), metric points,
-- checkpoints/policies and datasets. Times are milliseconds since the Unix epoch.

CREATE TABLE tenants (
    id          TEXT PRIMARY KEY NOT NULL,
    name        TEXT NOT NULL UNIQUE,
    -- Quota: experiments of this tenant running at once (the claim skips a tenant at its cap).
    max_running INTEGER NOT NULL DEFAULT 2 CHECK (max_running >= 0),
    -- Quota: experiments of this tenant waiting in the queue (create answers RESOURCE_EXHAUSTED).
    max_queued  INTEGER NOT NULL DEFAULT 20 CHECK (max_queued >= 0),
    -- Experiments of this tenant in state 'running', kept by the triggers below so that the
    -- fair-share claim reads one row per tenant instead of counting.
    running     INTEGER NOT NULL DEFAULT 0,
    created_at  INTEGER NOT NULL
);

-- API keys are stored only as the SHA-256 of the key (hex); the key is shown once at creation.
CREATE TABLE api_keys (
    key_hash    TEXT PRIMARY KEY NOT NULL,
    tenant_id   TEXT NOT NULL REFERENCES tenants(id) ON DELETE CASCADE,
    -- First characters of the key, to tell keys apart in listings.
    prefix      TEXT NOT NULL,
    created_at  INTEGER NOT NULL,
    revoked_at  INTEGER
);
CREATE INDEX api_keys_tenant ON api_keys(tenant_id);

CREATE TABLE datasets (
    id          TEXT PRIMARY KEY NOT NULL,
    tenant_id   TEXT NOT NULL REFERENCES tenants(id) ON DELETE CASCADE,
    name        TEXT NOT NULL,
    -- Path relative to the data directory.
    path        TEXT NOT NULL,
    size_bytes  INTEGER NOT NULL,
    sha256      TEXT NOT NULL,
    -- The observation layout it was recorded for (`ObsLayout::describe()`), checked against
    -- the spec of every experiment that names it.
    obs_layout  TEXT NOT NULL,
    created_at  INTEGER NOT NULL
);
CREATE INDEX datasets_tenant ON datasets(tenant_id, created_at);

-- One row per experiment; it is also the job in the queue (see server/src/queue.rs for the
-- state transition table).
CREATE TABLE experiments (
    id               TEXT PRIMARY KEY NOT NULL,
    tenant_id        TEXT NOT NULL REFERENCES tenants(id) ON DELETE CASCADE,
    -- Idempotency key of CreateExperiment, unique per tenant.
    request_id       TEXT NOT NULL,
    name             TEXT NOT NULL,
    -- The effective ExperimentConfig in its TOML form.
    spec_toml        TEXT NOT NULL,
    dataset_id       TEXT REFERENCES datasets(id),
    priority         INTEGER NOT NULL DEFAULT 0,
    tags_json        TEXT NOT NULL DEFAULT '[]',
    state            TEXT NOT NULL DEFAULT 'queued'
                     CHECK (state IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    attempt          INTEGER NOT NULL DEFAULT 0,
    max_attempts     INTEGER NOT NULL DEFAULT 3 CHECK (max_attempts >= 1),
    -- Set while running; every worker call is fenced by it.
    lease_token      TEXT,
    lease_expires_at INTEGER,
    worker_id        TEXT,
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    env_steps        INTEGER NOT NULL DEFAULT 0,
    budget_env_steps INTEGER NOT NULL,
    error            TEXT,
    -- A queued job is not claimed before this time (retry backoff).
    scheduled_at     INTEGER NOT NULL,
    created_at       INTEGER NOT NULL,
    started_at       INTEGER,
    finished_at      INTEGER,
    updated_at       INTEGER NOT NULL,
    UNIQUE (tenant_id, request_id),
    CHECK ((state = 'running') = (lease_token IS NOT NULL))
);
-- The claim: each tenant's best ready job, by priority then age.
CREATE INDEX experiments_claim ON experiments(tenant_id, state, priority DESC, created_at, id);
-- The rescuer: running jobs by lease expiry.
CREATE INDEX experiments_lease ON experiments(state, lease_expires_at);
-- Listing: a tenant's experiments, newest first (ties broken by rowid, i.e. insertion order).
CREATE INDEX experiments_list ON experiments(tenant_id, created_at);

-- Unique per (experiment, key, step): a resumed run overwrites, never duplicates.
CREATE TABLE metric_points (
    experiment_id TEXT NOT NULL REFERENCES experiments(id) ON DELETE CASCADE,
    key           TEXT NOT NULL,
    step          INTEGER NOT NULL,
    value         REAL NOT NULL,
    PRIMARY KEY (experiment_id, key, step)
) WITHOUT ROWID;

-- Checkpoints (complete training state), the exported policy and evaluation path plots.
CREATE TABLE checkpoints (
    id            TEXT PRIMARY KEY NOT NULL,
    experiment_id TEXT NOT NULL REFERENCES experiments(id) ON DELETE CASCADE,
    kind          TEXT NOT NULL CHECK (kind IN ('checkpoint', 'policy', 'eval_plot')),
    step          INTEGER NOT NULL,
    -- Path relative to the data directory.
    path          TEXT NOT NULL,
    size_bytes    INTEGER NOT NULL,
    sha256        TEXT NOT NULL,
    created_at    INTEGER NOT NULL,
    UNIQUE (experiment_id, kind, step)
);
CREATE INDEX checkpoints_experiment ON checkpoints(experiment_id, kind, step);

-- tenants.running follows every change into or out of 'running'.
CREATE TRIGGER experiments_running_update AFTER UPDATE OF state ON experiments
WHEN (OLD.state = 'running') <> (NEW.state = 'running')
BEGIN
    UPDATE tenants SET running = running + (CASE WHEN NEW.state = 'running' THEN 1 ELSE -1 END)
    WHERE id = NEW.tenant_id;
END;
CREATE TRIGGER experiments_running_delete AFTER DELETE ON experiments
WHEN OLD.state = 'running'
BEGIN
    UPDATE tenants SET running = running - 1 WHERE id = OLD.tenant_id;
END;
