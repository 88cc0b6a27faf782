//! Issue 13 (2): opening the store (as `coalition tenant create --data DIR` does beside a
//! running server) must not delete another live process's uploads in flight; what dead
//! processes left behind is still swept.

use std::sync::Arc;
use std::time::{Duration, SystemTime};

use coalition_server::store::artifacts::Upload;
use coalition_server::store::tenants::Quotas;
use coalition_server::store::{ManualClock, Store, sha256_hex};

fn files_under(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = vec![];
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        if e.file_type().unwrap().is_dir() {
            out.extend(files_under(&e.path()));
        } else {
            out.push(e.path());
        }
    }
    out
}

#[tokio::test]
async fn a_second_store_on_the_same_directory_leaves_uploads_in_flight_alone() {
    let dir = tempfile::tempdir().unwrap();
    let clock = Arc::new(ManualClock::new(1_000_000));
    let server = Store::open(dir.path(), clock.clone()).await.unwrap();
    let tenant = server
        .create_tenant("t", Quotas::default())
        .await
        .unwrap()
        .tenant;
    let data = vec![7u8; 4096];
    let mut up = Upload::begin(&server, data.len() as u64, &sha256_hex(&data), 1 << 20).unwrap();
    up.write(&data[..2048]).unwrap();
    // The admin CLI opens (and closes) the store while the upload is half-way.
    let admin = Store::open(dir.path(), clock.clone()).await.unwrap();
    admin.create_tenant("u", Quotas::default()).await.unwrap();
    admin.close().await;
    drop(admin);
    up.write(&data[2048..]).unwrap();
    let file = up.finish().expect("the upload survives the second open");
    let d = server
        .store_dataset(&tenant.id, "ds", "layout", file, u64::MAX)
        .await
        .expect("stored");
    assert_eq!(std::fs::read(server.artifact_path(&d.path)).unwrap(), data);
    // The admin's own temp directory went away with it; the server's is still there.
    assert!(server.tmp_dir().is_dir());
    let dirs: Vec<_> = std::fs::read_dir(dir.path().join("tmp"))
        .unwrap()
        .flatten()
        .filter(|e| e.file_type().unwrap().is_dir())
        .collect();
    assert_eq!(dirs.len(), 1, "{dirs:?}");
}

#[tokio::test]
async fn leftovers_of_dead_processes_are_swept_at_open() {
    let dir = tempfile::tempdir().unwrap();
    let tmp = dir.path().join("tmp");
    std::fs::create_dir_all(tmp.join("p-dead")).unwrap();
    let old = SystemTime::now() - Duration::from_secs(2 * 3600);
    let touch_old = |p: &std::path::Path| {
        std::fs::File::options()
            .write(true)
            .open(p)
            .unwrap()
            .set_modified(old)
            .unwrap();
    };
    // A crashed process: its lock file (held by nobody) and a half-written upload.
    std::fs::write(tmp.join("p-dead.lock"), b"").unwrap();
    std::fs::write(tmp.join("p-dead/upload-1"), b"half").unwrap();
    touch_old(&tmp.join("p-dead.lock"));
    // A loose file of the old layout, old, and one just written (kept: an older server
    // beside us might still be writing it).
    std::fs::write(tmp.join("upload-old"), b"x").unwrap();
    touch_old(&tmp.join("upload-old"));
    std::fs::write(tmp.join("upload-fresh"), b"x").unwrap();
    let clock = Arc::new(ManualClock::new(1_000_000));
    let store = Store::open(dir.path(), clock).await.unwrap();
    assert!(!tmp.join("p-dead").exists());
    assert!(!tmp.join("p-dead.lock").exists());
    assert!(!tmp.join("upload-old").exists());
    assert!(tmp.join("upload-fresh").exists());
    // A live store's lock is held: a sweep by another process's open leaves it alone.
    let live = store.tmp_dir().to_path_buf();
    std::fs::write(live.join("upload-2"), b"in flight").unwrap();
    touch_old(&live.with_extension("lock"));
    store.sweep_tmp();
    assert!(live.join("upload-2").exists());
    drop(store);
    assert!(
        !live.exists(),
        "a store removes its own temp directory when dropped"
    );
    assert_eq!(files_under(&tmp), vec![tmp.join("upload-fresh")]);
}
