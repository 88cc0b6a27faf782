-- Metric points as chunks (PostgreSQL only): the points of one key that one ReportMetrics call
-- carries are one row of two arrays, ascending step, instead of a row each. PostgreSQL spends
-- 2–2.5 µs on a keyed row (heap, B-tree and WAL for both; measured in psql, BENCHMARKS.md), so
-- a 1,000-point call of one key cost ≥ 2 ms as rows; as one chunk it is one row.
--
-- Invariant (kept by the two statements that write chunks, store/metrics.rs): the chunks of a
-- series cover disjoint step ranges, so ordering them by last_step orders them by first_step
-- too and the primary key serves both; a step is stored at most once. A call whose steps reach
-- into stored chunks (a resumed run replaying the steps after its checkpoint) replaces those
-- chunks by one merged chunk, its own values winning.
CREATE TABLE metric_chunks (
    experiment_id TEXT COLLATE "C" NOT NULL,
    key           TEXT COLLATE "C" NOT NULL,
    first_step    BIGINT NOT NULL,
    last_step     BIGINT NOT NULL,
    steps         BIGINT[] NOT NULL,
    vals          DOUBLE PRECISION[] NOT NULL,
    PRIMARY KEY (experiment_id, key, last_step),
    CHECK (first_step <= last_step AND cardinality(steps) = cardinality(vals))
);
-- Out of line but not compressed: 1,000 chunks of 1,000 points took 45–48 ms so and 674–692 ms
-- with the default pglz compression, which saved a quarter of the space (lz4: 47–50 ms, none).
ALTER TABLE metric_chunks ALTER COLUMN steps SET STORAGE EXTERNAL,
                          ALTER COLUMN vals SET STORAGE EXTERNAL;

-- Existing points move in chunks of up to 1,000 consecutive steps.
INSERT INTO metric_chunks (experiment_id, key, first_step, last_step, steps, vals)
SELECT experiment_id, key, min(step), max(step),
       array_agg(step ORDER BY step), array_agg(value ORDER BY step)
FROM (SELECT experiment_id, key, step, value,
             (row_number() OVER (PARTITION BY experiment_id, key ORDER BY step) - 1) / 1000 AS n
      FROM metric_points) p
GROUP BY experiment_id, key, n;

DROP TABLE metric_points;

-- No foreign key, as metric_points had none (20261218000001): the writing statement checks the
-- experiment's lease, and an experiment's delete removes its chunks here.
CREATE OR REPLACE FUNCTION experiments_delete_metrics() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    DELETE FROM metric_chunks WHERE experiment_id = OLD.id;
    RETURN OLD;
END $$;
