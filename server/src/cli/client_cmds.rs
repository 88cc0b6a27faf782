//! The client commands, over gRPC with an API key: `submit`, `list`, `watch`, `cancel`,
//! `download`, `datasets`, and `quickstart` (which starts its own service).

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Subcommand};
use coalition_proto::v1 as pb;

use super::serve_cmds::{DEFAULT_LOG, init_tracing, runtime};
use crate::app::ServiceOpts;
use crate::client::{Client, ClientError};
use crate::console::{finish_line, list_json, list_line, load_spec, state_name, watch_progress};
use crate::quickstart::{QUIET_LOG, quickstart};
use crate::store::random_hex;
use coalition_worker::job::TlsClient;

/// Client subcommands.
#[derive(Subcommand, Debug)]
pub enum ClientCommand {
    /// Queue an experiment from a TOML spec.
    Submit(SubmitArgs),
    /// List your experiments.
    List(ListArgs),
    /// Follow an experiment's progress until it ends.
    Watch(IdArgs),
    /// Cancel an experiment.
    Cancel(IdArgs),
    /// Delete an ended experiment with its metrics, checkpoints and policy (frees the tenant's
    /// artifact quota).
    Delete(IdArgs),
    /// Download an experiment's trained policy (safetensors, or `--format onnx`).
    Download(DownloadArgs),
    /// Upload or list demonstration datasets.
    #[command(subcommand)]
    Datasets(DatasetsCommand),
    /// Embedded server + workers, a tenant, the quick IADRL experiment, live progress, the
    /// policy downloaded and the dashboard URL printed.
    Quickstart(QuickstartArgs),
}

/// Server address and API key of the client commands.
#[derive(Args, Debug, Clone)]
pub struct ClientOpts {
    /// The server's gRPC address (`http://host:port` or `host:port`; or set COALITION_SERVER).
    #[arg(
        long,
        env = "COALITION_SERVER",
        default_value = "http://127.0.0.1:50051"
    )]
    pub server: String,
    /// Your API key (or set COALITION_KEY).
    #[arg(
        long,
        env = "COALITION_KEY",
        hide_env_values = true,
        value_name = "KEY or $COALITION_KEY"
    )]
    pub key: String,
    /// CA certificate (PEM) that signed the server's TLS certificate, for an `https://`
    /// server whose certificate the system does not trust (or set COALITION_TLS_CA).
    #[arg(long, env = "COALITION_TLS_CA")]
    pub tls_ca: Option<PathBuf>,
}

impl ClientOpts {
    async fn connect(&self) -> anyhow::Result<Client> {
        let tls = TlsClient {
            ca: self.tls_ca.clone(),
            domain: None,
        };
        Ok(Client::connect_tls(&self.server, Some(&self.key), &tls).await?)
    }
}

/// `coalition submit`
#[derive(Args, Debug)]
pub struct SubmitArgs {
    #[command(flatten)]
    pub client: ClientOpts,
    /// The experiment spec (TOML, the form of `specs/*.toml`).
    pub spec: PathBuf,
    /// Idempotency key (default: random); repeating it returns the first experiment.
    #[arg(long)]
    pub request_id: Option<String>,
    /// Priority within your experiments, −100..100.
    #[arg(long, default_value_t = 0)]
    pub priority: i32,
    /// A label (repeatable).
    #[arg(long = "tag")]
    pub tags: Vec<String>,
    /// An uploaded dataset's id (see `coalition datasets upload`).
    #[arg(long)]
    pub dataset: Option<String>,
    /// Print the experiment as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// `coalition list`
#[derive(Args, Debug)]
pub struct ListArgs {
    #[command(flatten)]
    pub client: ClientOpts,
    /// Only this state.
    #[arg(long, value_parser = ["queued", "running", "succeeded", "failed", "cancelled"])]
    pub state: Option<String>,
    /// One JSON object per experiment.
    #[arg(long)]
    pub json: bool,
}

/// Commands that take an experiment id.
#[derive(Args, Debug)]
pub struct IdArgs {
    #[command(flatten)]
    pub client: ClientOpts,
    /// The experiment's id.
    pub id: String,
}

/// `coalition download`
#[derive(Args, Debug)]
pub struct DownloadArgs {
    #[command(flatten)]
    pub client: ClientOpts,
    /// The experiment's id.
    pub id: String,
    /// Output file (default `policy.safetensors`, or `policy.onnx` with `--format onnx`).
    #[arg(short, long)]
    pub out: Option<PathBuf>,
    /// `safetensors` or `onnx` (the deterministic policy, normaliser included).
    #[arg(long, default_value = "safetensors")]
    pub format: String,
    /// `policy`: the one the run exported; `checkpoint`: the policy of an ended run's latest
    /// checkpoint (a cancelled or failed run exports none).
    #[arg(long, default_value = "policy")]
    pub from: String,
}

/// `coalition datasets ...`
#[derive(Subcommand, Debug)]
pub enum DatasetsCommand {
    /// Upload a demonstration dataset.
    Upload(DatasetUploadArgs),
    /// List your datasets.
    List(DatasetListArgs),
}

/// `coalition datasets upload`
#[derive(Args, Debug)]
pub struct DatasetUploadArgs {
    #[command(flatten)]
    pub client: ClientOpts,
    /// The dataset file.
    pub file: PathBuf,
    /// Display name (default: the file name).
    #[arg(long)]
    pub name: Option<String>,
}

/// `coalition datasets list`
#[derive(Args, Debug)]
pub struct DatasetListArgs {
    #[command(flatten)]
    pub client: ClientOpts,
}

/// `coalition quickstart`
#[derive(Args, Debug)]
pub struct QuickstartArgs {
    #[command(flatten)]
    pub opts: ServiceOpts,
    /// Where to write the trained policy (default: DATA/quickstart-policy.safetensors).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Exit once the policy is downloaded instead of keeping the dashboard up.
    #[arg(long)]
    pub exit: bool,
}

/// Runs a client command.
pub fn run(cmd: ClientCommand) -> anyhow::Result<()> {
    // quickstart draws a progress bar on the terminal: only warnings in between.
    let quiet = matches!(cmd, ClientCommand::Quickstart(_));
    init_tracing(if quiet { QUIET_LOG } else { DEFAULT_LOG });
    runtime()?.block_on(async move {
        match cmd {
            ClientCommand::Submit(a) => submit(a).await,
            ClientCommand::List(a) => list(a).await,
            ClientCommand::Watch(a) => {
                let c = a.client.connect().await?;
                finish_line(&watch_progress(&c, &a.id).await?)
            }
            ClientCommand::Cancel(a) => {
                let e = a.client.connect().await?.cancel(&a.id).await?;
                if e.state == pb::ExperimentState::Running as i32 {
                    println!(
                        "{} running: cancel requested; its worker stops at its next heartbeat",
                        e.id
                    );
                } else {
                    println!("{} {}", e.id, state_name(e.state));
                }
                Ok(())
            }
            ClientCommand::Delete(a) => {
                let freed = a.client.connect().await?.delete(&a.id).await?;
                println!("{} deleted ({freed} bytes of artifacts freed)", a.id);
                Ok(())
            }
            ClientCommand::Download(a) => {
                let c = a.client.connect().await?;
                let out = a
                    .out
                    .unwrap_or_else(|| PathBuf::from(format!("policy.{}", a.format)));
                let sha = c
                    .download_policy_as(&a.id, &out, &a.format, &a.from)
                    .await?;
                println!("{} sha256={sha}", out.display());
                Ok(())
            }
            ClientCommand::Datasets(DatasetsCommand::Upload(a)) => {
                let c = a.client.connect().await?;
                let name = a.name.clone().unwrap_or_else(|| {
                    a.file
                        .file_name()
                        .map(|n| n.to_string_lossy().into_owned())
                        .unwrap_or_default()
                });
                let d = c.upload_dataset(&name, &a.file).await?;
                println!("{} {} bytes sha256={}", d.id, d.size_bytes, d.sha256);
                Ok(())
            }
            ClientCommand::Datasets(DatasetsCommand::List(a)) => {
                for d in a.client.connect().await?.datasets().await? {
                    println!("{}\t{}\t{} bytes\t{}", d.id, d.name, d.size_bytes, d.sha256);
                }
                Ok(())
            }
            ClientCommand::Quickstart(a) => quickstart(&a.opts, a.out, a.exit).await,
        }
    })
}

async fn submit(a: SubmitArgs) -> anyhow::Result<()> {
    let spec = load_spec(&a.spec, a.dataset.as_deref())?;
    let c = a.client.connect().await?;
    let e = c
        .create(pb::CreateExperimentRequest {
            request_id: a
                .request_id
                .unwrap_or_else(|| format!("cli-{}", random_hex(8))),
            spec: Some(spec),
            priority: a.priority,
            tags: a.tags,
            spec_toml: String::new(),
        })
        .await?;
    if a.json {
        println!(
            "{}",
            serde_json::json!({"id": e.id, "name": e.name, "state": state_name(e.state)})
        );
    } else {
        println!("{} {} {}", e.id, e.name, state_name(e.state));
    }
    Ok(())
}

async fn list(a: ListArgs) -> anyhow::Result<()> {
    let state = match a.state.as_deref() {
        None => pb::ExperimentState::Unspecified,
        Some(s) => {
            pb::ExperimentState::from_str_name(&format!("EXPERIMENT_STATE_{}", s.to_uppercase()))
                .with_context(|| format!("unknown state `{s}`"))?
        }
    };
    let c = a.client.connect().await?;
    let mut token = String::new();
    loop {
        let page = c
            .raw
            .clone()
            .list_experiments(pb::ListExperimentsRequest {
                page_size: 100,
                page_token: token.clone(),
                state: state as i32,
                // A line per experiment shows no spec.
                view: pb::ExperimentView::Summary as i32,
            })
            .await
            .map_err(ClientError::from)?
            .into_inner();
        for e in &page.experiments {
            if a.json {
                println!("{}", list_json(e));
            } else {
                println!("{}", list_line(e));
            }
        }
        if page.next_page_token.is_empty() {
            return Ok(());
        }
        token = page.next_page_token;
    }
}
