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
    let again_err = String::from_utf8_lossy(&again.stderr);
    // One line: the gRPC code's name and the message, not repeated as a "Caused by" block.
    assert_eq!(again_err.trim().lines().count(), 1, "{again_err}");
    assert!(
        again_err.starts_with("error: FailedPrecondition: ") && again_err.contains("already ended"),
        "{again_err}"
    );
    // An address without a scheme is taken as http://host:port.
    let bare = s.grpc.trim_start_matches("http://");
    let listed_bare = Command::new(BIN)
        .args(["list", "--server", bare])
        .env("COALITION_KEY", &key)
        .output()
        .unwrap();
    assert!(ok(&listed_bare).contains(&id));
    // Pointed at the HTTP port, the CLI says which port it wants.
    let wrong_port = Command::new(BIN)
        .args(["list", "--server", &s.http])
        .env("COALITION_KEY", &key)
        .output()
        .unwrap();
    assert!(!wrong_port.status.success());
    let wrong = String::from_utf8_lossy(&wrong_port.stderr);
    assert!(wrong.contains("HTTP dashboard port"), "{wrong}");
    // An unknown state is refused with the valid ones listed.
    let bad_state = cli(&s, &key, &["list", "--state", "bad"]);
    assert!(!bad_state.status.success());
    let bad_state = String::from_utf8_lossy(&bad_state.stderr);
    assert!(
        bad_state.contains("queued") && bad_state.contains("cancelled"),
        "{bad_state}"
    );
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

/// `coalition train` and a service run are one run loop (`rl::drive::run`) with two sets of
/// hooks: the same spec and seed must give the same metric series (all but the wall-clock
/// `charts/SPS` and `timers/`), checkpoints and resumes included.
#[tokio::test]
async fn a_local_train_and_a_service_run_of_one_spec_record_the_same_metrics() {
    let s = spawn_server(ServeOpts {
        workers: 1,
        extra: vec!["--threads".into(), "1".into()],
        ..Default::default()
    })
    .await;
    let key = s.tenant("same", 1, 10);
    let spec = s.dir.path().join("same.toml");
    std::fs::write(
        &spec,
        "name = \"same\"\nalgorithm = \"ppo\"\nseed = 7\nbudget_env_steps = 384\neval_interval = 2\n\
         eval_episodes = 2\ncheckpoint_interval = 2\n[env]\nmax_steps = 40\n\
         [networks]\npolicy = { layers = 1, units = 16 }\ncritic = { layers = 1, units = 16 }\n\
         [ppo]\nrollout_steps = 64\nnum_minibatches = 2\nupdate_epochs = 2\n",
    )
    .unwrap();
    let local = s.dir.path().join("local");
    let trained = Command::new(BIN)
        .args(["train", "--quiet", "--threads", "1", "--config"])
        .arg(&spec)
        .arg("--out")
        .arg(&local)
        .output()
        .unwrap();
    ok(&trained);
    let out = ok(&cli(
        &s,
        &key,
        &["submit", spec.to_str().unwrap(), "--json"],
    ));
    let id = serde_json::from_str::<serde_json::Value>(out.trim()).unwrap()["id"]
        .as_str()
        .unwrap()
        .to_string();
    ok(&cli(&s, &key, &["watch", &id]));

    let mut from_file: std::collections::BTreeMap<String, Vec<(u64, f64)>> = Default::default();
    for line in std::fs::read_to_string(local.join("metrics.jsonl"))
        .unwrap()
        .lines()
    {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        from_file
            .entry(v["key"].as_str().unwrap().to_string())
            .or_default()
            .push((v["step"].as_u64().unwrap(), v["value"].as_f64().unwrap()));
    }
    let from_service: std::collections::BTreeMap<String, Vec<(u64, f64)>> = s
        .client(&key)
        .await
        .metrics(&id, &[])
        .await
        .unwrap()
        .into_iter()
        .map(|m| (m.key, m.steps.into_iter().zip(m.values).collect()))
        .collect();
    let deterministic = |k: &String| !coalition_worker::rl::keys::is_wall_clock(k);
    let file_keys: Vec<_> = from_file.keys().filter(|k| deterministic(k)).collect();
    let service_keys: Vec<_> = from_service.keys().filter(|k| deterministic(k)).collect();
    assert_eq!(file_keys, service_keys);
    assert!(
        file_keys.iter().any(|k| k.starts_with("eval/")),
        "{file_keys:?}"
    );
    for k in file_keys {
        assert_eq!(from_file[k], from_service[k], "{k}");
    }
}

/// `coalition export --checkpoint` (issue 11) gives the policy file the run itself exported at
/// that step, byte for byte — IADRL, so τ_E's statistics in the normaliser are rebuilt too —
/// and `--onnx` writes the model beside it.
#[test]
fn a_checkpoint_exports_the_policy_the_run_exported() {
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("ck.toml");
    std::fs::write(
        &spec,
        "name = \"ck\"\nalgorithm = \"iadrl\"\nseed = 3\nbudget_env_steps = 256\neval_interval = 0\n\
         eval_episodes = 1\ncheckpoint_interval = 2\n[env]\nmax_steps = 40\n\
         [networks]\npolicy = { layers = 1, units = 16 }\ncritic = { layers = 1, units = 16 }\n\
         discriminator = { layers = 1, units = 16 }\n[dataset]\nepisodes_per_scenario = 1\n\
         [ppo]\nrollout_steps = 64\nnum_minibatches = 2\nupdate_epochs = 1\n",
    )
    .unwrap();
    let run = dir.path().join("run");
    ok(&Command::new(BIN)
        .args(["train", "--quiet", "--threads", "1", "--config"])
        .arg(&spec)
        .arg("--out")
        .arg(&run)
        .output()
        .unwrap());
    let exported = dir.path().join("from-checkpoint.safetensors");
    ok(&Command::new(BIN)
        .arg("export")
        .arg("--checkpoint")
        .arg(run.join("checkpoint.safetensors"))
        .arg("-o")
        .arg(&exported)
        .output()
        .unwrap());
    assert_eq!(
        std::fs::read(&exported).unwrap(),
        std::fs::read(run.join("policy.safetensors")).unwrap()
    );
    let onnx = dir.path().join("model.onnx");
    ok(&Command::new(BIN)
        .arg("export")
        .arg("--onnx")
        .arg("--checkpoint")
        .arg(run.join("checkpoint.safetensors"))
        .arg("-o")
        .arg(&onnx)
        .output()
        .unwrap());
    assert!(std::fs::metadata(&onnx).unwrap().len() > 0);
    assert!(dir.path().join("model.safetensors").exists());
    // A policy file needs --onnx; nothing at all is refused by the argument parser.
    let refused = Command::new(BIN)
        .arg("export")
        .arg("--policy")
        .arg(&exported)
        .arg("-o")
        .arg(dir.path().join("x"))
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--onnx"));
}
