//! `coalition quickstart`: the embedded service, a tenant, the quick IADRL experiment with live
//! progress, the policy downloaded and the dashboard URL printed — the README's first command.

use std::path::PathBuf;

use coalition_proto::v1 as pb;
use coalition_worker::rl::ExperimentConfig;

use crate::app::{ServiceOpts, shutdown_signal, start};
use crate::client::Client;
use crate::console::{finish_line, watch_progress};
use crate::grpc::spec::spec_from_config;
use crate::store::random_hex;
use crate::store::tenants::Quotas;

/// Log filter of `quickstart` (and of its workers): its progress bar owns the terminal.
pub const QUIET_LOG: &str = "warn";

/// The quick IADRL spec, `specs/quick.toml`, built into the binary.
const QUICK_SPEC: &str = include_str!("../../specs/quick.toml");

/// The quick IADRL spec as a protobuf spec.
fn quick_spec() -> anyhow::Result<pb::ExperimentSpec> {
    let cfg = ExperimentConfig::from_toml_str(QUICK_SPEC)
        .map_err(|e| anyhow::anyhow!("specs/quick.toml: {e}"))?;
    Ok(spec_from_config(&cfg, None))
}

/// Runs the quickstart on the service of `opts` (at least one local worker; free ports if the
/// given ones are busy): a `quickstart` tenant, the quick IADRL experiment followed to its end,
/// its policy downloaded to `out` (default `DATA/quickstart-policy.safetensors`), the dashboard
/// URL and API key printed; then the dashboard stays up until Ctrl-C unless `exit`.
pub async fn quickstart(
    opts: &ServiceOpts,
    out: Option<PathBuf>,
    exit: bool,
) -> anyhow::Result<()> {
    let mut o = opts.clone();
    o.workers = o.workers.max(1);
    let (running, _token) = start(&o, true, Some(QUIET_LOG)).await?;
    let tenant = match running.store.tenant_by_name("quickstart").await {
        Ok(t) => running.store.create_api_key(&t).await?,
        Err(_) => {
            running
                .store
                .create_tenant("quickstart", Quotas::default())
                .await?
        }
    };
    let grpc = format!("http://{}", running.grpc);
    let dashboard = format!("http://{}/", running.http);
    eprintln!("coalition quickstart: server on {grpc}, dashboard on {dashboard}");
    let result = async {
        let c = Client::connect(&grpc, Some(&tenant.key)).await?;
        let e = c
            .create(pb::CreateExperimentRequest {
                request_id: format!("quickstart-{}", random_hex(6)),
                spec: Some(quick_spec()?),
                priority: 0,
                tags: vec!["quickstart".into()],
                spec_toml: String::new(),
            })
            .await?;
        eprintln!("submitted {} ({}); training…", e.id, e.name);
        let done = watch_progress(&c, &e.id).await?;
        finish_line(&done)?;
        let out = out
            .clone()
            .unwrap_or_else(|| o.store.data.join("quickstart-policy.safetensors"));
        let sha = c.download_policy(&e.id, &out).await?;
        println!("policy: {} (sha256 {sha})", out.display());
        anyhow::Ok(e.id)
    }
    .await;
    match result {
        Ok(id) => {
            println!("dashboard: {dashboard}experiments/{id}");
            println!(
                "API key (log in with it on the dashboard; shown once): {}",
                tenant.key
            );
            if !exit {
                eprintln!("the dashboard stays up; press Ctrl-C to stop");
                shutdown_signal().await;
            }
            running.shutdown().await
        }
        Err(e) => {
            let _ = running.shutdown().await;
            Err(e)
        }
    }
}
