//! `spawn_server()` and friends: the real `coalition` binary on a fresh temp data directory,
//! listening on ports the OS picked (read back from its first stdout line) — what the crash and
//! worker tests need — or `spawn_app()`, the same service built in this test process (no
//! workers, no process to kill); plus a tiny HTTP/1.1 client for the REST API and direct
//! `Workers` calls for the lease-fencing tests.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use coalition_proto::v1 as pb;
use coalition_server::client::Client;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

pub const BIN: &str = env!("CARGO_BIN_EXE_coalition");
pub const WORKER_TOKEN: &str = "wtok_e2e_test_token";

/// A `Workers` client presenting a bearer token.
pub type WorkersClient = pb::workers_client::WorkersClient<
    tonic::service::interceptor::InterceptedService<tonic::transport::Channel, Bearer>,
>;

/// Options of one `coalition serve`.
#[derive(Clone, Debug)]
pub struct ServeOpts {
    pub workers: usize,
    pub lease_ttl_ms: u64,
    pub backoff_ms: u64,
    /// More `serve` flags (limits under test).
    pub extra: Vec<String>,
}

impl Default for ServeOpts {
    fn default() -> Self {
        Self {
            workers: 0,
            lease_ttl_ms: 30_000,
            backoff_ms: 200,
            extra: vec![],
        }
    }
}

/// A child process killed when the test lets go of it.
pub struct KillOnDrop(pub Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Where a test's service runs.
pub enum Host {
    /// A `coalition serve` process.
    Process(Child),
    /// `Application::run` on this test's runtime, stopped through the sender.
    InProcess(tokio::sync::watch::Sender<bool>),
}

/// A running service: `coalition serve`, or the application in this process.
pub struct TestServer {
    pub host: Host,
    pub dir: Arc<tempfile::TempDir>,
    pub grpc: String,
    pub http: String,
    pub opts: ServeOpts,
    pub runs: usize,
}

impl Drop for TestServer {
    fn drop(&mut self) {
        match &mut self.host {
            Host::Process(child) => {
                let _ = child.kill();
                let _ = child.wait();
            }
            Host::InProcess(stop) => {
                let _ = stop.send(true);
            }
        }
    }
}

pub fn data_dir(dir: &Path) -> PathBuf {
    dir.join("data")
}

fn start(dir: &Path, opts: &ServeOpts, run: usize) -> (Child, String, String) {
    let log = std::fs::File::create(dir.join(format!("serve-{run}.log"))).unwrap();
    let mut child = Command::new(BIN)
        .args([
            "serve",
            "--grpc-addr",
            "127.0.0.1:0",
            "--http-addr",
            "127.0.0.1:0",
            "--data",
        ])
        .arg(data_dir(dir))
        .args(["--workers", &opts.workers.to_string()])
        .args(["--lease-ttl-ms", &opts.lease_ttl_ms.to_string()])
        .args(["--backoff-ms", &opts.backoff_ms.to_string()])
        .args(["--rescue-interval-ms", "100"])
        .args(["--worker-token", WORKER_TOKEN])
        .args(&opts.extra)
        .stdout(Stdio::piped())
        .stderr(log)
        .spawn()
        .expect("start coalition serve");
    let mut line = String::new();
    let mut out = BufReader::new(child.stdout.take().unwrap());
    out.read_line(&mut line).expect("read the listening line");
    // Keep draining stdout so that a later line can never hit a closed pipe.
    std::thread::spawn(move || std::io::copy(&mut out, &mut std::io::sink()));
    let v: serde_json::Value = serde_json::from_str(&line).unwrap_or_else(|e| {
        panic!(
            "serve did not print its ports ({e}): {line:?}; see {}",
            dir.display()
        )
    });
    let scheme = if v["tls"] == true { "https" } else { "http" };
    (
        child,
        format!("{scheme}://{}", v["grpc"].as_str().unwrap()),
        v["http"].as_str().unwrap().to_string(),
    )
}

/// Starts `coalition serve` on a fresh data directory.
pub async fn spawn_server(opts: ServeOpts) -> TestServer {
    let dir = Arc::new(tempfile::tempdir().unwrap());
    let (child, grpc, http) = start(dir.path(), &opts, 0);
    TestServer {
        host: Host::Process(child),
        dir,
        grpc,
        http,
        opts,
        runs: 1,
    }
}

/// The service with no workers built in this test process (`Application::build` on port 0
/// over a fresh data directory, the queue timing of `ServeOpts::default()`): for the gRPC and
/// REST tests that need no worker process and no crash.
pub async fn spawn_app() -> TestServer {
    use coalition_server::app::{Application, ServerConfig};
    let dir = Arc::new(tempfile::tempdir().unwrap());
    let opts = ServeOpts::default();
    let cfg = ServerConfig {
        store: coalition_server::store::StoreLocation::local(&data_dir(dir.path())),
        grpc_addr: ([127, 0, 0, 1], 0).into(),
        http_addr: ([127, 0, 0, 1], 0).into(),
        queue: coalition_server::queue::QueueConfig {
            lease_ttl: Duration::from_millis(opts.lease_ttl_ms),
            backoff_base: Duration::from_millis(opts.backoff_ms),
            ..Default::default()
        },
        rescue_interval: Duration::from_millis(100),
        limits: Default::default(),
        worker_token: WORKER_TOKEN.into(),
        tls: None,
    };
    // On its own runtime and thread: a test blocking its own (current-thread) runtime — a
    // `tenant create` child process, a sleep — must not stall the service mid-transaction.
    let (stop, mut stopped) = tokio::sync::watch::channel(false);
    let (bound, addrs) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async move {
            let app = Application::build(cfg).await.expect("build the service");
            let _ = bound.send((app.grpc_addr(), app.http_addr()));
            let _ = app
                .run(async move {
                    let _ = stopped.wait_for(|s| *s).await;
                })
                .await;
        });
    });
    let (grpc, http) = addrs.recv().expect("the service started");
    let (grpc, http) = (format!("http://{grpc}"), http.to_string());
    TestServer {
        host: Host::InProcess(stop),
        dir,
        grpc,
        http,
        opts,
        runs: 1,
    }
}

impl TestServer {
    /// The process of a `spawn_server` service (the crash tests kill it).
    fn child(&mut self) -> &mut Child {
        match &mut self.host {
            Host::Process(c) => c,
            Host::InProcess(_) => panic!("an in-process service has no process; use spawn_server"),
        }
    }

    pub fn data(&self) -> PathBuf {
        data_dir(self.dir.path())
    }

    /// SIGKILLs the server (no clean shutdown).
    pub fn kill(&mut self) {
        self.child().kill().unwrap();
        self.child().wait().unwrap();
    }

    /// SIGKILLs the server (no clean shutdown) and starts it again on the same data directory.
    pub fn kill_and_restart(&mut self, opts: ServeOpts) {
        self.kill();
        let (child, grpc, http) = start(self.dir.path(), &opts, self.runs);
        self.runs += 1;
        self.host = Host::Process(child);
        self.grpc = grpc;
        self.http = http;
        self.opts = opts;
    }

    /// Creates a tenant with `coalition tenant create` on this server's store (its data
    /// directory, and its `--database` when it has one) and returns its API key.
    pub fn tenant(&self, name: &str, max_running: i64, max_queued: i64) -> String {
        let database = self.opts.extra.windows(2).find(|w| w[0] == "--database");
        let out = Command::new(BIN)
            .args(["tenant", "create", name, "--json"])
            .args(database.into_iter().flatten())
            .arg("--data")
            .arg(self.data())
            .args([
                "--max-running",
                &max_running.to_string(),
                "--max-queued",
                &max_queued.to_string(),
            ])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        v["key"].as_str().unwrap().to_string()
    }

    pub async fn client(&self, key: &str) -> Client {
        Client::connect(&self.grpc, Some(key)).await.unwrap()
    }

    /// A `coalition worker` process of this test (so it can be SIGKILLed).
    pub fn spawn_worker(&self, name: &str) -> Child {
        self.spawn_worker_with(name, &[])
    }

    /// [`Self::spawn_worker`] with more `worker` flags.
    pub fn spawn_worker_with(&self, name: &str, extra: &[&str]) -> Child {
        let log = std::fs::File::create(self.dir.path().join(format!("{name}.log"))).unwrap();
        Command::new(BIN)
            .args([
                "worker",
                "--server",
                &self.grpc,
                "--token",
                WORKER_TOKEN,
                "--id",
                name,
                "--work-dir",
            ])
            .arg(self.dir.path().join(name))
            .args(extra)
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap()
    }

    pub fn log(&self, name: &str) -> String {
        std::fs::read_to_string(self.dir.path().join(format!("{name}.log"))).unwrap_or_default()
    }

    /// Pids of this server's child processes (its supervised workers).
    pub fn worker_pids(&self) -> Vec<u32> {
        let Host::Process(child) = &self.host else {
            return vec![];
        };
        let pid = child.id();
        let mut out = vec![];
        if let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) {
            for t in tasks.flatten() {
                if let Ok(s) = std::fs::read_to_string(t.path().join("children")) {
                    out.extend(s.split_whitespace().filter_map(|p| p.parse::<u32>().ok()));
                }
            }
        }
        out.sort();
        out
    }

    /// `Workers` client presenting `token`.
    pub async fn workers(&self, token: &str) -> WorkersClient {
        let ch = tonic::transport::Endpoint::from_shared(self.grpc.clone())
            .unwrap()
            .connect()
            .await
            .unwrap();
        pb::workers_client::WorkersClient::with_interceptor(ch, Bearer(format!("Bearer {token}")))
    }

    /// Leases the next job as worker `worker_id` (with the worker token); the client it leased
    /// with, and the job.
    pub async fn lease(&self, worker_id: &str) -> (WorkersClient, pb::Job) {
        let mut w = self.workers(WORKER_TOKEN).await;
        let job = w
            .lease(pb::LeaseRequest {
                worker_id: worker_id.into(),
            })
            .await
            .unwrap()
            .into_inner()
            .job
            .expect("a job");
        (w, job)
    }

    /// GET on the REST port.
    pub async fn get(&self, path: &str, headers: &[(&str, &str)]) -> HttpResponse {
        http(&self.http, "GET", path, headers, b"").await
    }
}

/// Adds an authorization header.
#[derive(Clone)]
pub struct Bearer(pub String);

impl tonic::service::Interceptor for Bearer {
    fn call(&mut self, mut req: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        req.metadata_mut()
            .insert("authorization", self.0.parse().unwrap());
        Ok(req)
    }
}

/// A parsed HTTP response.
#[derive(Debug)]
pub struct HttpResponse {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl HttpResponse {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&self.body)))
    }
    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }
}

/// One HTTP/1.1 request with `Connection: close` (chunked bodies decoded).
pub async fn http(
    addr: &str,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &[u8],
) -> HttpResponse {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    let mut req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Length: {}\r\n",
        body.len()
    );
    for (k, v) in headers {
        req.push_str(&format!("{k}: {v}\r\n"));
    }
    req.push_str("\r\n");
    s.write_all(req.as_bytes()).await.unwrap();
    s.write_all(body).await.unwrap();
    let mut raw = vec![];
    s.read_to_end(&mut raw).await.unwrap();
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("header end");
    let head = String::from_utf8_lossy(&raw[..split]).into_owned();
    let mut lines = head.split("\r\n");
    let status: u16 = lines
        .next()
        .unwrap()
        .split(' ')
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
        .collect();
    let mut body = raw[split + 4..].to_vec();
    let chunked = headers
        .iter()
        .any(|(k, v)| k.eq_ignore_ascii_case("transfer-encoding") && v.contains("chunked"));
    if chunked {
        let mut out = vec![];
        let mut rest = &body[..];
        loop {
            let nl = rest.windows(2).position(|w| w == b"\r\n").unwrap();
            let n = usize::from_str_radix(String::from_utf8_lossy(&rest[..nl]).trim(), 16).unwrap();
            if n == 0 {
                break;
            }
            out.extend_from_slice(&rest[nl + 2..nl + 2 + n]);
            rest = &rest[nl + 2 + n + 2..];
        }
        body = out;
    }
    HttpResponse {
        status,
        headers,
        body,
    }
}

/// The tiny PPO spec e2e tests train: small nets, short episodes, `iterations` iterations of
/// `rollout` steps, a checkpoint every `ckpt` iterations.
pub fn tiny_spec(name: &str, iterations: u64, rollout: u32, ckpt: u64) -> pb::ExperimentSpec {
    pb::ExperimentSpec {
        env: Some(pb::EnvSpec {
            max_steps: Some(50),
            ..Default::default()
        }),
        ppo: Some(pb::PpoSpec {
            rollout_steps: Some(rollout),
            num_minibatches: Some(2),
            update_epochs: Some(1),
            ..Default::default()
        }),
        budget_env_steps: Some(iterations * rollout as u64),
        eval_interval: Some(0),
        eval_episodes: Some(1),
        checkpoint_interval: Some(ckpt),
        ..coalition_server::load::tiny_spec(name)
    }
}

pub fn create_req(request_id: &str, spec: pb::ExperimentSpec) -> pb::CreateExperimentRequest {
    pb::CreateExperimentRequest {
        request_id: request_id.into(),
        spec: Some(spec),
        ..Default::default()
    }
}

/// Polls `GetExperiment` until `done(e)` or the timeout.
pub async fn wait_for(
    c: &Client,
    id: &str,
    secs: u64,
    done: impl Fn(&pb::Experiment) -> bool,
) -> pb::Experiment {
    let end = Instant::now() + Duration::from_secs(secs);
    loop {
        let e = c.get(id).await.unwrap();
        if done(&e) {
            return e;
        }
        assert!(
            Instant::now() < end,
            "timed out waiting; last state {:?} error {:?}",
            e.state(),
            e.error
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Calls `f` every 50 ms until it gives `Some`; fails the test naming `what` after `secs`.
pub async fn poll<T, F: std::future::Future<Output = Option<T>>>(
    secs: u64,
    what: &str,
    mut f: impl FnMut() -> F,
) -> T {
    let end = Instant::now() + Duration::from_secs(secs);
    loop {
        if let Some(v) = f().await {
            return v;
        }
        assert!(Instant::now() < end, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Polls until the experiment ends and asserts it succeeded (its error otherwise).
pub async fn wait_succeeded(c: &Client, id: &str, secs: u64) -> pb::Experiment {
    let done = wait_for(c, id, secs, |e| {
        e.state >= pb::ExperimentState::Succeeded as i32
    })
    .await;
    assert_eq!(
        done.state,
        pb::ExperimentState::Succeeded as i32,
        "{}",
        done.error
    );
    done
}

pub fn is_state(s: pb::ExperimentState) -> impl Fn(&pb::Experiment) -> bool {
    move |e| e.state == s as i32
}

pub fn sha256_hex(b: &[u8]) -> String {
    use sha2::Digest;
    hex::encode(sha2::Sha256::digest(b))
}

pub fn code<T: std::fmt::Debug>(r: Result<T, tonic::Status>) -> tonic::Code {
    match r {
        Ok(v) => panic!("expected an error, got {v:?}"),
        Err(s) => s.code(),
    }
}

pub fn client_code<T: std::fmt::Debug>(
    r: Result<T, coalition_server::client::ClientError>,
) -> tonic::Status {
    match r {
        Err(coalition_server::client::ClientError::Status(s)) => s,
        other => panic!("expected a status, got {other:?}"),
    }
}
