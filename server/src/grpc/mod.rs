//! The gRPC boundary (tonic): the public `Experiments` service, the internal `Workers`
//! service, `grpc.health.v1` and server reflection. **API boundary**: protobuf types stop
//! here; handlers convert to and from the store's own types.

pub mod auth;
pub mod convert;
pub mod error;
pub mod experiments;
pub mod spec;
pub mod transfer;
pub mod workers;

use std::sync::Arc;

use coalition_proto::v1::experiments_server::ExperimentsServer;
use coalition_proto::v1::workers_server::WorkersServer;
use tokio::net::TcpListener;
use tonic::codegen::http;
use tonic::transport::Server;
use tonic::transport::server::TcpIncoming;

use crate::state::AppState;

/// Records every `coalition.v1` call for `/metrics` — route (`Experiments/GetExperiment`),
/// status code and latency to the response head — and logs refused `Workers` calls: one layer
/// around both services, so no handler names its route or times itself.
#[derive(Clone)]
struct RpcTiming<S> {
    inner: S,
    state: Arc<AppState>,
}

impl<S> tower::Layer<S> for RpcTimingLayer {
    type Service = RpcTiming<S>;

    fn layer(&self, inner: S) -> RpcTiming<S> {
        RpcTiming {
            inner,
            state: self.0.clone(),
        }
    }
}

/// The layer of [`RpcTiming`].
#[derive(Clone)]
struct RpcTimingLayer(Arc<AppState>);

impl<S, B> tower::Service<http::Request<B>> for RpcTiming<S>
where
    S: tower::Service<http::Request<B>, Response = http::Response<tonic::body::Body>>,
    S::Future: Send + 'static,
{
    type Response = S::Response;
    type Error = S::Error;
    type Future = std::pin::Pin<
        Box<dyn Future<Output = Result<Self::Response, Self::Error>> + Send + 'static>,
    >;

    fn poll_ready(
        &mut self,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: http::Request<B>) -> Self::Future {
        let route = req
            .uri()
            .path()
            .strip_prefix("/coalition.v1.")
            .map(str::to_string);
        let started = std::time::Instant::now();
        let state = self.state.clone();
        let call = self.inner.call(req);
        Box::pin(async move {
            let resp = call.await?;
            if let Some(route) = route {
                // A handler's error is a trailers-only response: its status is in the head. A
                // success (and a stream's later end) carries it in the trailers.
                let status = tonic::Status::from_header_map(resp.headers());
                let code = status.as_ref().map_or(tonic::Code::Ok, tonic::Status::code);
                if let Some(s) = status.filter(|_| route.starts_with("Workers/"))
                    && code != tonic::Code::Ok
                {
                    tracing::warn!(route, error = s.message(), "worker call refused");
                }
                state
                    .telemetry
                    .observe("grpc", &route, &format!("{code:?}"), started.elapsed());
            }
            Ok(resp)
        })
    }
}

/// tonic answers a request message over [`MAX_MESSAGE`] with OUT_OF_RANGE; the limit is a
/// resource bound, which gRPC spells RESOURCE_EXHAUSTED (as the quotas and upload limits do).
fn oversize_is_exhausted(
    mut resp: tonic::codegen::http::Response<tonic::body::Body>,
) -> tonic::codegen::http::Response<tonic::body::Body> {
    let h = resp.headers_mut();
    let out_of_range = h.get("grpc-status").is_some_and(|v| v == "11");
    let too_large = h.get("grpc-message").is_some_and(|m| {
        let m = String::from_utf8_lossy(m.as_bytes()).replace("%20", " ");
        m.contains("message length too large")
    });
    if out_of_range && too_large {
        h.insert(
            "grpc-status",
            tonic::codegen::http::HeaderValue::from_static("8"),
        );
    }
    resp
}

/// Largest gRPC message accepted (metric batches; file chunks are 1 MiB).
const MAX_MESSAGE: usize = 16 << 20;

/// Serves every gRPC service on `listener` (over TLS with `tls`) until `shutdown` resolves.
pub async fn serve(
    state: Arc<AppState>,
    listener: TcpListener,
    tls: Option<tonic::transport::ServerTlsConfig>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), tonic::transport::Error> {
    let (health, health_service) = tonic_health::server::health_reporter();
    health
        .set_serving::<ExperimentsServer<experiments::ExperimentsService>>()
        .await;
    health
        .set_serving::<WorkersServer<workers::WorkersService>>()
        .await;
    // Both reflection versions: grpcurl speaks v1, but stock `grpcio-reflection` and many
    // other tools still speak only v1alpha and get UNIMPLEMENTED from a v1-only server. Each
    // lists both reflection services (registered explicitly, so neither is listed twice).
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .include_reflection_service(false)
            .register_encoded_file_descriptor_set(coalition_proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_reflection::pb::v1::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(
                tonic_reflection::pb::v1alpha::FILE_DESCRIPTOR_SET,
            )
    };
    let log = |e: tonic_reflection::server::Error| {
        tracing::error!(error = %e, "reflection descriptors failed to load");
    };
    let reflection_v1 = reflection().build_v1().map_err(log).ok();
    let reflection_v1alpha = reflection().build_v1alpha().map_err(log).ok();
    let experiments = ExperimentsServer::new(experiments::ExperimentsService::new(state.clone()))
        .max_decoding_message_size(MAX_MESSAGE);
    let workers = WorkersServer::new(workers::WorkersService::new(state.clone()))
        .max_decoding_message_size(MAX_MESSAGE);
    let mut builder = Server::builder();
    if let Some(tls) = tls {
        builder = builder.tls_config(tls)?;
    }
    let mut router = builder
        .tcp_nodelay(true)
        .layer(RpcTimingLayer(state))
        .layer(tower::util::MapResponseLayer::new(oversize_is_exhausted))
        .add_service(health_service)
        .add_service(experiments)
        .add_service(workers);
    if let Some(r) = reflection_v1 {
        router = router.add_service(r);
    }
    if let Some(r) = reflection_v1alpha {
        router = router.add_service(r);
    }
    router
        .serve_with_incoming_shutdown(
            TcpIncoming::from(listener).with_nodelay(Some(true)),
            shutdown,
        )
        .await
}
