//! INVALID_ARGUMENT naming the field and its range: one row per spec rule, plus the request's
//! own fields and malformed uploads (which leave nothing behind).

use coalition_proto::v1 as pb;

use crate::helpers::*;

type Edit = fn(&mut pb::ExperimentSpec);

fn env(s: &mut pb::ExperimentSpec) -> &mut pb::EnvSpec {
    s.env.get_or_insert_with(Default::default)
}
fn ppo(s: &mut pb::ExperimentSpec) -> &mut pb::PpoSpec {
    s.ppo.get_or_insert_with(Default::default)
}
fn disc(s: &mut pb::ExperimentSpec) -> &mut pb::DiscriminatorSpec {
    s.discriminator.get_or_insert_with(Default::default)
}

/// (field named in the error, a fragment of the allowed range, the edit that breaks it).
const RULES: &[(&str, &str, Edit)] = &[
    ("name", "1 to 128", |s| s.name = Some(String::new())),
    ("algorithm", "known value", |s| s.algorithm = 42),
    ("beta", "[0, 1]", |s| s.beta = Some(1.5)),
    ("beta", "[0, 1]", |s| s.beta = Some(f64::NAN)),
    ("env.layout", "known value", |s| env(s).layout = 9),
    ("env.coalitions", "[1, 16]", |s| env(s).coalitions = Some(0)),
    ("env.coalitions", "[1, 16]", |s| {
        env(s).coalitions = Some(17)
    }),
    ("env.max_targets", "[1, 32]", |s| {
        env(s).max_targets = Some(0)
    }),
    ("env.max_steps", "[1,", |s| env(s).max_steps = Some(0)),
    ("env.dt", "[0.001, 0.5]", |s| env(s).dt = Some(2.0)),
    ("env.substeps", "[1, 64]", |s| env(s).substeps = Some(0)),
    ("env.targets.scenario", "SCENARIO_A", |s| {
        env(s).targets = Some(pb::TargetSpec {
            selection: Some(pb::target_spec::Selection::Scenario(0)),
        })
    }),
    ("env.targets.high", "at least 1", |s| {
        env(s).targets = Some(pb::TargetSpec {
            selection: Some(pb::target_spec::Selection::Random(pb::RandomTargets {
                low: 0,
                high: 0,
            })),
        })
    }),
    ("env.reward.ugv_step", "[-10000, 10000]", |s| {
        env(s).reward = Some(pb::RewardTableSpec {
            ugv_step: Some(1e9),
            ..Default::default()
        })
    }),
    ("env.reward.final_reward", "[-10000, 10000]", |s| {
        env(s).reward = Some(pb::RewardTableSpec {
            final_reward: Some(f32::INFINITY),
            ..Default::default()
        })
    }),
    ("env.uav.max_speed", "[0.01, 20]", |s| {
        env(s).uav = Some(pb::UavSpec {
            max_speed: Some(0.0),
            ..Default::default()
        })
    }),
    ("env.ugv.reach_height", "[0.2, 3]", |s| {
        env(s).ugv = Some(pb::UgvSpec {
            reach_height: Some(10.0),
            ..Default::default()
        })
    }),
    ("networks.policy.layers", "[1, 16]", |s| {
        s.networks = Some(pb::NetworkSpec {
            policy: Some(pb::MlpSpec {
                layers: Some(0),
                units: None,
            }),
            ..Default::default()
        })
    }),
    ("networks.critic.units", "[1, 8192]", |s| {
        s.networks = Some(pb::NetworkSpec {
            critic: Some(pb::MlpSpec {
                layers: None,
                units: Some(100_000),
            }),
            ..Default::default()
        })
    }),
    ("ppo.learning_rate", "(0, 1]", |s| {
        ppo(s).learning_rate = Some(0.0)
    }),
    ("ppo.gamma", "[0, 1]", |s| ppo(s).gamma = Some(1.01)),
    ("ppo.clip_coef", "(0, 1]", |s| ppo(s).clip_coef = Some(-0.2)),
    ("ppo.update_epochs", "[1, 100]", |s| {
        ppo(s).update_epochs = Some(0)
    }),
    ("ppo.rollout_steps", "[1, 1000000]", |s| {
        ppo(s).rollout_steps = Some(0)
    }),
    ("ppo.num_minibatches", "[1,", |s| {
        ppo(s).num_minibatches = Some(1_000_000)
    }),
    ("discriminator.learning_rate", "(0, 1]", |s| {
        disc(s).learning_rate = Some(2.0)
    }),
    ("discriminator.reward_form", "known value", |s| {
        disc(s).reward_form = 7
    }),
    ("bc.batch_size", "[1,", |s| {
        s.bc = Some(pb::BcSpec {
            batch_size: Some(0),
            ..Default::default()
        })
    }),
    ("dataset.episodes_per_scenario", "[1, 10000]", |s| {
        s.dataset = Some(pb::DatasetSpec {
            episodes_per_scenario: Some(0),
            ..Default::default()
        })
    }),
    ("dataset.dataset_id", "your datasets", |s| {
        s.dataset = Some(pb::DatasetSpec {
            dataset_id: Some("ds_missing".into()),
            ..Default::default()
        })
    }),
    ("budget_env_steps", "[1,", |s| s.budget_env_steps = Some(0)),
    ("num_worlds", "[1, 1024]", |s| s.num_worlds = Some(0)),
    ("eval_episodes", "[1,", |s| s.eval_episodes = Some(0)),
];

#[tokio::test]
async fn every_spec_rule_is_refused_naming_its_field_and_range() {
    let s = spawn_app().await;
    let c = s.client(&s.tenant("val", 1, 100)).await;
    let mut failures = vec![];
    for (i, (field, range, edit)) in RULES.iter().enumerate() {
        let mut spec = tiny_spec("v", 1, 32, 0);
        edit(&mut spec);
        match c.create(create_req(&format!("v{i}"), spec)).await {
            Err(coalition_server::client::ClientError::Status(st))
                if st.code() == tonic::Code::InvalidArgument
                    && st.message().contains(&format!("`{field}`"))
                    && st.message().contains(range) => {}
            other => failures.push(format!("rule {i} ({field}): {other:?}")),
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
    // Nothing was queued by the refused requests.
    let listed = c
        .raw
        .clone()
        .list_experiments(pb::ListExperimentsRequest::default())
        .await
        .unwrap()
        .into_inner();
    assert!(listed.experiments.is_empty());
}

#[tokio::test]
async fn bad_request_fields_are_refused_naming_the_field() {
    let s = spawn_app().await;
    let c = s.client(&s.tenant("req", 1, 100)).await;
    let cases: Vec<(&str, pb::CreateExperimentRequest)> = vec![
        ("request_id", create_req("", tiny_spec("x", 1, 32, 0))),
        (
            "priority",
            pb::CreateExperimentRequest {
                priority: 500,
                ..create_req("p", tiny_spec("x", 1, 32, 0))
            },
        ),
        (
            "tags",
            pb::CreateExperimentRequest {
                tags: vec!["t".into(); 17],
                ..create_req("t", tiny_spec("x", 1, 32, 0))
            },
        ),
        (
            "tags[0]",
            pb::CreateExperimentRequest {
                tags: vec!["".into()],
                ..create_req("t0", tiny_spec("x", 1, 32, 0))
            },
        ),
    ];
    for (field, req) in cases {
        let st = client_code(c.create(req).await);
        assert_eq!(st.code(), tonic::Code::InvalidArgument, "{field}");
        assert!(
            st.message().contains(&format!("`{field}`")),
            "{field}: {}",
            st.message()
        );
    }
    let st = client_code(
        c.raw
            .clone()
            .list_experiments(pb::ListExperimentsRequest {
                page_size: 1000,
                ..Default::default()
            })
            .await
            .map(|r| r.into_inner())
            .map_err(Into::into),
    );
    assert!(st.message().contains("`page_size`"));
    let st = client_code(
        c.raw
            .clone()
            .list_experiments(pb::ListExperimentsRequest {
                page_token: "garbage".into(),
                ..Default::default()
            })
            .await
            .map(|r| r.into_inner())
            .map_err(Into::into),
    );
    assert!(st.message().contains("`page_token`"));
    let st = client_code(
        c.raw
            .clone()
            .list_experiments(pb::ListExperimentsRequest {
                view: 7,
                ..Default::default()
            })
            .await
            .map(|r| r.into_inner())
            .map_err(Into::into),
    );
    assert_eq!(st.code(), tonic::Code::InvalidArgument);
    assert!(st.message().contains("`view`"), "{}", st.message());
}

#[tokio::test]
async fn the_summary_view_of_a_list_leaves_out_the_spec_and_only_the_spec() {
    let s = spawn_app().await;
    let c = s.client(&s.tenant("view", 1, 10)).await;
    let id = c
        .create(create_req("one", tiny_spec("viewed", 1, 32, 0)))
        .await
        .unwrap()
        .id;
    let list = |view: pb::ExperimentView| {
        let mut raw = c.raw.clone();
        async move {
            let mut page = raw
                .list_experiments(pb::ListExperimentsRequest {
                    view: view as i32,
                    ..Default::default()
                })
                .await
                .unwrap()
                .into_inner();
            assert_eq!(page.experiments.len(), 1);
            page.experiments.remove(0)
        }
    };
    let full = c.get(&id).await.unwrap();
    assert!(full.spec.is_some() && !full.spec_toml.is_empty());
    assert_eq!(list(pb::ExperimentView::Unspecified).await, full);
    assert_eq!(list(pb::ExperimentView::Full).await, full);
    let summary = list(pb::ExperimentView::Summary).await;
    assert_eq!(
        summary,
        pb::Experiment {
            spec: None,
            spec_toml: String::new(),
            ..full
        }
    );
}

#[tokio::test]
async fn malformed_dataset_uploads_are_refused_and_leave_nothing_behind() {
    use pb::upload_dataset_request::Part;
    let s = spawn_app().await;
    let c = s.client(&s.tenant("up", 1, 10)).await;
    let data = vec![7u8; 3000];
    let header = |sha: String, size: u64| pb::UploadDatasetRequest {
        part: Some(Part::Header(pb::DatasetHeader {
            name: "d".into(),
            size_bytes: size,
            sha256: sha,
        })),
    };
    let chunk = |b: &[u8]| pb::UploadDatasetRequest {
        part: Some(Part::Data(b.to_vec())),
    };
    let cases = vec![
        ("header", vec![chunk(&data)]),
        (
            "sha256",
            vec![header(sha256_hex(b"other"), 3000), chunk(&data)],
        ),
        (
            "data",
            vec![header(sha256_hex(&data), 3000), chunk(&data[..1000])],
        ),
        ("data", vec![header(sha256_hex(&data), 1000), chunk(&data)]),
    ];
    for (field, msgs) in cases {
        let r = c.raw.clone().upload_dataset(tokio_stream::iter(msgs)).await;
        match r {
            Err(st) => {
                assert_eq!(st.code(), tonic::Code::InvalidArgument, "{field}: {st:?}");
                assert!(
                    st.message().contains(&format!("`{field}`")),
                    "{field}: {}",
                    st.message()
                );
            }
            Ok(d) => panic!("{field}: accepted {d:?}"),
        }
    }
    let listed = c.datasets().await.unwrap();
    assert!(listed.is_empty());
    assert_eq!(upload_files(&s.data().join("tmp")), Vec::<String>::new());
    assert_eq!(
        std::fs::read_dir(s.data().join("datasets"))
            .unwrap()
            .count(),
        0
    );
}

/// Files under `tmp/` other than the per-process lock files: uploads in progress or left over.
fn upload_files(dir: &std::path::Path) -> Vec<String> {
    let mut out = vec![];
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if e.file_type().unwrap().is_dir() {
            out.extend(upload_files(&e.path()));
        } else if !name.ends_with(".lock") {
            out.push(name);
        }
    }
    out
}

/// Issue 13 (3): specs within every documented range that no worker can run were queued; the
/// worker aborted on a 13.76 TB allocation on all three attempts, or sat for hours in the
/// initialisation of a 16 × 8192 network. The resource model refuses them at submit, naming
/// the field and the estimate; `--max-job-memory` sets the bound.
#[tokio::test]
async fn specs_no_worker_can_run_are_refused_at_submit_with_the_estimate() {
    let s = spawn_server(ServeOpts {
        extra: vec!["--max-job-memory".into(), "256M".into()],
        ..Default::default()
    })
    .await;
    let c = s.client(&s.tenant("res", 1, 100)).await;
    let mut huge_rollout = tiny_spec("r", 1, 32, 0);
    ppo(&mut huge_rollout).rollout_steps = Some(1_000_000);
    huge_rollout.num_worlds = Some(1024);
    env(&mut huge_rollout).coalitions = Some(16);
    let mut huge_net = tiny_spec("n", 1, 32, 0);
    huge_net.networks.as_mut().unwrap().policy = Some(pb::MlpSpec {
        layers: Some(16),
        units: Some(8192),
    });
    // Within the default 4 GiB but not within this server's 256 MiB: 1024 worlds' allowance.
    let mut many_worlds = tiny_spec("w", 1, 32, 0);
    many_worlds.num_worlds = Some(1024);
    for (i, (field, spec)) in [
        ("ppo.rollout_steps", huge_rollout),
        ("networks.policy.units", huge_net),
        ("num_worlds", many_worlds),
    ]
    .into_iter()
    .enumerate()
    {
        let st = client_code(c.create(create_req(&format!("big{i}"), spec)).await);
        assert_eq!(st.code(), tonic::Code::InvalidArgument, "{field}: {st:?}");
        assert!(
            st.message().contains(&format!("`{field}`"))
                && st.message().contains("estimated")
                && st.message().contains("--max-job-memory"),
            "{field}: {}",
            st.message()
        );
    }
    // A small spec still goes through.
    c.create(create_req("small", tiny_spec("s", 1, 32, 0)))
        .await
        .unwrap();
}

/// Issue 13 (7): "1–128 characters" was counted in UTF-8 bytes, so 100 two-byte characters
/// were refused. Each limit now counts characters: at the limit in `é` passes, one more fails.
#[tokio::test]
async fn length_limits_count_characters_not_bytes() {
    use pb::upload_dataset_request::Part;
    let s = spawn_app().await;
    let e = |n: usize| "é".repeat(n);
    // Tenant names: 1–64 characters.
    let c = s.client(&s.tenant(&e(64), 1, 10)).await;
    // request_id 1–128, tags 1–64.
    let req = pb::CreateExperimentRequest {
        tags: vec![e(64)],
        ..create_req(&e(128), tiny_spec("x", 1, 32, 0))
    };
    c.create(req).await.expect("128 two-byte characters fit");
    for (field, req) in [
        ("request_id", create_req(&e(129), tiny_spec("x", 1, 32, 0))),
        (
            "tags[0]",
            pb::CreateExperimentRequest {
                tags: vec![e(65)],
                ..create_req("t", tiny_spec("x", 1, 32, 0))
            },
        ),
    ] {
        let st = client_code(c.create(req).await);
        assert!(
            st.code() == tonic::Code::InvalidArgument
                && st.message().contains(&format!("`{field}`")),
            "{field}: {st:?}"
        );
    }
    // Dataset names 1–128: a 128-character name gets past the name check (and is refused for
    // its bytes), a 129-character one is refused for the name.
    for (n, field) in [(128, "sha256"), (129, "header.name")] {
        let msgs = vec![
            pb::UploadDatasetRequest {
                part: Some(Part::Header(pb::DatasetHeader {
                    name: e(n),
                    size_bytes: 4,
                    sha256: sha256_hex(b"other"),
                })),
            },
            pb::UploadDatasetRequest {
                part: Some(Part::Data(b"abcd".to_vec())),
            },
        ];
        let st = c
            .raw
            .clone()
            .upload_dataset(tokio_stream::iter(msgs))
            .await
            .unwrap_err();
        assert!(st.message().contains(&format!("`{field}`")), "{n}: {st:?}");
    }
    // Worker ids 1–128.
    let mut w = s.workers(WORKER_TOKEN).await;
    w.lease(pb::LeaseRequest { worker_id: e(128) })
        .await
        .expect("128 two-byte characters fit");
    let st = w
        .lease(pb::LeaseRequest { worker_id: e(129) })
        .await
        .unwrap_err();
    assert!(st.message().contains("`worker_id`"), "{st:?}");
}

/// Issue 13 (9): a request message over the 16 MiB limit was answered OUT_OF_RANGE; a size
/// bound is RESOURCE_EXHAUSTED in gRPC (as the quotas and upload limits answer).
#[tokio::test]
async fn an_oversize_message_answers_resource_exhausted() {
    let s = spawn_app().await;
    let c = s.client(&s.tenant("big", 1, 10)).await;
    let req = pb::CreateExperimentRequest {
        tags: vec!["x".repeat(1 << 20); 17],
        ..create_req("big", tiny_spec("big", 1, 32, 0))
    };
    let st = client_code(c.create(req).await);
    assert_eq!(st.code(), tonic::Code::ResourceExhausted, "{st:?}");
    // The connection still serves normal calls.
    c.create(create_req("small", tiny_spec("s", 1, 32, 0)))
        .await
        .unwrap();
}

/// Issue 13 (3): a spec under the server's limits but over one worker's memory (here
/// `--max-memory 1MiB`) fails each attempt before allocating, naming both figures, and the
/// experiment ends failed with that reason — the worker neither aborts nor hangs.
#[tokio::test]
async fn a_spec_over_a_workers_memory_fails_its_attempts_naming_both_figures() {
    let s = spawn_server(ServeOpts::default()).await;
    let c = s.client(&s.tenant("mem", 1, 10)).await;
    let _w = KillOnDrop(s.spawn_worker_with("small", &["--max-memory", "1MiB"]));
    let e = c
        .create(create_req("m", tiny_spec("m", 2, 32, 0)))
        .await
        .unwrap();
    let done = wait_for(&c, &e.id, 60, is_state(pb::ExperimentState::Failed)).await;
    assert!(
        done.error.contains("this worker has 1.0 MiB available"),
        "{}",
        done.error
    );
    assert!(done.error.contains("needs an estimated"), "{}", done.error);
}

/// `spec_toml` (issue 10): the TOML a Python user has is the same experiment as its protobuf
/// spec; its errors name the TOML field.
#[tokio::test]
async fn a_toml_spec_is_the_same_experiment_as_its_protobuf_spec() {
    let s = spawn_app().await;
    let c = s.client(&s.tenant("toml", 1, 100)).await;
    let from_pb = c
        .create(create_req("pb", tiny_spec("same", 1, 32, 0)))
        .await
        .unwrap();
    let from_toml = c
        .create(pb::CreateExperimentRequest {
            request_id: "toml".into(),
            spec_toml: from_pb.spec_toml.clone(),
            ..Default::default()
        })
        .await
        .unwrap();
    assert_ne!(from_toml.id, from_pb.id);
    assert_eq!(from_toml.spec, from_pb.spec);
    assert_eq!(from_toml.spec_toml, from_pb.spec_toml);
    let bad = |request_id: &str, toml: &str, spec: Option<pb::ExperimentSpec>| {
        pb::CreateExperimentRequest {
            request_id: request_id.into(),
            spec_toml: toml.into(),
            spec,
            ..Default::default()
        }
    };
    for (field, req) in [
        (
            "spec_toml",
            bad("both", "seed = 1", Some(tiny_spec("x", 1, 32, 0))),
        ),
        (
            "env.coalitions",
            bad("range", "[env]\ncoalitions = 0", None),
        ),
        (
            "env.colations",
            bad("unknown", "[env]\ncolations = 2", None),
        ),
        (
            "dataset.path",
            bad("path", "[dataset]\npath = \"/home/me/demos\"", None),
        ),
        ("spec_toml", bad("big", &"#".repeat(70_000), None)),
    ] {
        let st = client_code(c.create(req).await);
        assert_eq!(
            st.code(),
            tonic::Code::InvalidArgument,
            "{field}: {}",
            st.message()
        );
        assert!(st.message().contains(field), "{field}: {}", st.message());
    }
}
