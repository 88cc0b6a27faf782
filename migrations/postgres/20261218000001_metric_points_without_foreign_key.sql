-- metric_points without its foreign key (PostgreSQL only). PostgreSQL checks a foreign key with
-- one trigger query per inserted row, which made a 1,000-point ingest batch cost 16 ms instead
-- of 3 (measured in psql). No point can name a missing experiment without it: the one statement
-- that inserts points (store/metrics.rs) checks the experiment's lease in the same statement,
-- its row share-locked until the statement commits, so a concurrent delete waits for it. Deletes
-- cascade by the trigger below, as ON DELETE CASCADE did.
ALTER TABLE metric_points DROP CONSTRAINT metric_points_experiment_id_fkey;

CREATE FUNCTION experiments_delete_metrics() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    DELETE FROM metric_points WHERE experiment_id = OLD.id;
    RETURN OLD;
END $$;
CREATE TRIGGER experiments_delete_metrics AFTER DELETE ON experiments
    FOR EACH ROW EXECUTE FUNCTION experiments_delete_metrics();
