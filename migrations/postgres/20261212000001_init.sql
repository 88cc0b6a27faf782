-- Coalition's schema on PostgreSQL: the same tables, columns and rules as
-- migrations/sqlite/, in PostgreSQL's types. Integers are BIGINT (the store binds i64), reals
-- DOUBLE PRECISION, flags BIGINT 0/1 as on SQLite (the store's SQL is shared by both backends).
-- Keys and names compare bytewise (COLLATE "C"), as SQLite's do, whatever the cluster's locale.

CREATE TABLE tenants (
    id          TEXT COLLATE "C" PRIMARY KEY NOT NULL,
    name        TEXT COLLATE "C" NOT NULL UNIQUE,
    max_running BIGINT NOT NULL DEFAULT 2 CHECK (max_running >= 0),
    max_queued  BIGINT NOT NULL DEFAULT 20 CHECK (max_queued >= 0),
    running     BIGINT NOT NULL DEFAULT 0,
    created_at  BIGINT NOT NULL
);

CREATE TABLE api_keys (
    key_hash    TEXT COLLATE "C" PRIMARY KEY NOT NULL,
    tenant_id   TEXT COLLATE "C" NOT NULL REFERENCES tenants(id) ON DELETE CASCADE,
    prefix      TEXT NOT NULL,
    created_at  BIGINT NOT NULL,
    revoked_at  BIGINT
);
CREATE INDEX api_keys_tenant ON api_keys(tenant_id);

CREATE TABLE datasets (
    id          TEXT COLLATE "C" PRIMARY KEY NOT NULL,
    tenant_id   TEXT COLLATE "C" NOT NULL REFERENCES tenants(id) ON DELETE CASCADE,
    name        TEXT NOT NULL,
    path        TEXT NOT NULL,
    size_bytes  BIGINT NOT NULL,
    sha256      TEXT NOT NULL,
    obs_layout  TEXT NOT NULL,
    created_at  BIGINT NOT NULL
);
CREATE INDEX datasets_tenant ON datasets(tenant_id, created_at);

CREATE TABLE experiments (
    id               TEXT COLLATE "C" PRIMARY KEY NOT NULL,
    -- SQLite's implicit rowid, made explicit: listing breaks ties of created_at by insertion
    -- order on both backends with the same SQL.
    rowid            BIGINT GENERATED ALWAYS AS IDENTITY UNIQUE,
    tenant_id        TEXT COLLATE "C" NOT NULL REFERENCES tenants(id) ON DELETE CASCADE,
    request_id       TEXT NOT NULL,
    name             TEXT NOT NULL,
    spec_toml        TEXT NOT NULL,
    dataset_id       TEXT COLLATE "C" REFERENCES datasets(id),
    priority         BIGINT NOT NULL DEFAULT 0,
    tags_json        TEXT NOT NULL DEFAULT '[]',
    state            TEXT NOT NULL DEFAULT 'queued'
                     CHECK (state IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    attempt          BIGINT NOT NULL DEFAULT 0,
    max_attempts     BIGINT NOT NULL DEFAULT 3 CHECK (max_attempts >= 1),
    lease_token      TEXT,
    lease_expires_at BIGINT,
    worker_id        TEXT,
    cancel_requested BIGINT NOT NULL DEFAULT 0,
    env_steps        BIGINT NOT NULL DEFAULT 0,
    budget_env_steps BIGINT NOT NULL,
    error            TEXT,
    scheduled_at     BIGINT NOT NULL,
    created_at       BIGINT NOT NULL,
    started_at       BIGINT,
    finished_at      BIGINT,
    updated_at       BIGINT NOT NULL,
    UNIQUE (tenant_id, request_id),
    CHECK ((state = 'running') = (lease_token IS NOT NULL))
);
CREATE INDEX experiments_claim ON experiments(tenant_id, state, priority DESC, created_at, id);
CREATE INDEX experiments_lease ON experiments(state, lease_expires_at);
CREATE INDEX experiments_list ON experiments(tenant_id, created_at, rowid);

CREATE TABLE metric_points (
    experiment_id TEXT COLLATE "C" NOT NULL REFERENCES experiments(id) ON DELETE CASCADE,
    key           TEXT COLLATE "C" NOT NULL,
    step          BIGINT NOT NULL,
    value         DOUBLE PRECISION NOT NULL,
    PRIMARY KEY (experiment_id, key, step)
);

CREATE TABLE checkpoints (
    id            TEXT COLLATE "C" PRIMARY KEY NOT NULL,
    experiment_id TEXT COLLATE "C" NOT NULL REFERENCES experiments(id) ON DELETE CASCADE,
    kind          TEXT NOT NULL CHECK (kind IN ('checkpoint', 'policy', 'eval_plot')),
    step          BIGINT NOT NULL,
    path          TEXT NOT NULL,
    size_bytes    BIGINT NOT NULL,
    sha256        TEXT NOT NULL,
    created_at    BIGINT NOT NULL,
    UNIQUE (experiment_id, kind, step)
);
CREATE INDEX checkpoints_experiment ON checkpoints(experiment_id, kind, step);

-- tenants.running follows every change into or out of 'running' (SQLite's two triggers).
CREATE FUNCTION experiments_running() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    IF TG_OP = 'DELETE' THEN
        IF OLD.state = 'running' THEN
            UPDATE tenants SET running = running - 1 WHERE id = OLD.tenant_id;
        END IF;
        RETURN OLD;
    END IF;
    IF (OLD.state = 'running') <> (NEW.state = 'running') THEN
        UPDATE tenants SET running = running + (CASE WHEN NEW.state = 'running' THEN 1 ELSE -1 END)
        WHERE id = NEW.tenant_id;
    END IF;
    RETURN NEW;
END $$;
CREATE TRIGGER experiments_running_update AFTER UPDATE OF state ON experiments
    FOR EACH ROW EXECUTE FUNCTION experiments_running();
CREATE TRIGGER experiments_running_delete AFTER DELETE ON experiments
    FOR EACH ROW EXECUTE FUNCTION experiments_running();
