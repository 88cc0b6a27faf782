//! The bundled SQLite carries the build options `.cargo/config.toml` gives it: without them the
//! server still works, only several times slower under load (BENCHMARKS.md, "Load"), so a
//! build that lost them fails here rather than in a benchmark nobody runs.

use sqlx::{Connection, Row, sqlite::SqliteConnection};

#[tokio::test]
async fn sqlite_is_built_with_a_stable_query_plan_and_no_allocation_mutex() {
    let mut db = SqliteConnection::connect("sqlite::memory:").await.unwrap();
    let options: Vec<String> = sqlx::query("PRAGMA compile_options")
        .fetch_all(&mut db)
        .await
        .unwrap()
        .iter()
        .map(|r| r.get(0))
        .collect();
    for wanted in ["ENABLE_QPSG", "DEFAULT_MEMSTATUS=0"] {
        assert!(
            options.iter().any(|o| o == wanted),
            "SQLite built without {wanted}: {options:?}"
        );
    }
}
