//! The CLI client commands against a real server: `submit`, `watch`, `list --json`,
//! `download`, `cancel`, with the server and key from the environment.

use std::process::{Command, Output};

use crate::helpers::*;

fn cli(s: &TestServer, key: &str, args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .env("COALITION_SERVER", &s.grpc)
        .env("COALITION_KEY", key)
        .output()
        .unwrap()
}

fn ok(o: &Output) -> String {
    assert!(
        o.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[tokio::test]
async fn the_cli_submits_watches_lists_downloads_and_cancels() {
    let s = spawn_server(ServeOpts {
        workers: 1,
        ..Default::default()
    })
    .await;
    let key = s.tenant("cli", 1, 10);
    let spec = s.dir.path().join("tiny.toml");
    std::fs::write(
        &spec,
        "name = \"cli-tiny\"\nalgorithm = \"ppo\"\nbudget_env_steps = 256\neval_interval = 0\n\
         eval_episodes = 1\ncheckpoint_interval = 2\n[env]\nmax_steps = 50\n\
         [networks]\npolicy = { layers = 1, units = 16 }\ncritic = { layers = 1, units = 16 }\n\
         [ppo]\nrollout_steps = 64\nnum_minibatches = 2\nupdate_epochs = 1\n",
    )
    .unwrap();
    let out = ok(&cli(
        &s,
        &key,
        &["submit", spec.to_str().unwrap(), "--json", "--tag", "cli"],
    ));
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let id = v["id"].as_str().unwrap().to_string();
    assert_eq!(v["state"], "queued");
    let watched = ok(&cli(&s, &key, &["watch", &id]));
    assert!(
        watched.contains("succeeded after 256 env steps"),
        "{watched}"
    );
    let policy = s.dir.path().join("cli.safetensors");
    let got = ok(&cli(
        &s,
        &key,
        &["download", &id, "-o", policy.to_str().unwrap()],
    ));
    let sha = sha256_hex(&std::fs::read(&policy).unwrap());
    assert!(got.contains(&sha), "{got}");
    let listed = ok(&cli(&s, &key, &["list", "--json"]));
    let rows: Vec<serde_json::Value> = listed
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(rows.len(), 1);
    assert_eq!(rows[0]["state"], "succeeded");
    let again = cli(&s, &key, &["cancel", &id]);
    assert!(
        !again.status.success(),
        "cancelling an ended experiment fails"
    );
    assert!(String::from_utf8_lossy(&again.stderr).contains("already ended"));
    // A bad spec file is refused by the CLI naming the field, before anything is sent.
    std::fs::write(&spec, "name = \"x\"\nbeta = 3.0\n").unwrap();
    let bad = cli(&s, &key, &["submit", spec.to_str().unwrap()]);
    assert!(!bad.status.success());
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("`beta`"),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );
    // A wrong key is refused by the server.
    let denied = cli(&s, "coal_wrong", &["list"]);
    assert!(!denied.status.success());
    assert!(
        String::from_utf8_lossy(&denied.stderr)
            .to_lowercase()
            .contains("unauthenticated")
    );
}
