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
use tonic::transport::Server;
use tonic::transport::server::TcpIncoming;

use crate::state::AppState;

/// Maps a handler's result to its gRPC status once, and records the call (route, code,
/// latency) for `/metrics`; both services end every rpc here.
fn observe<T>(
    state: &AppState,
    route: &str,
    started: std::time::Instant,
    r: crate::error::Result<T>,
) -> Result<T, tonic::Status> {
    let r = r.map_err(tonic::Status::from);
    let code = match &r {
        Ok(_) => "OK".to_string(),
        Err(s) => format!("{:?}", s.code()),
    };
    state
        .telemetry
        .observe("grpc", route, &code, started.elapsed());
    r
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

/// Serves every gRPC service on `listener` until `shutdown` resolves.
pub async fn serve(
    state: Arc<AppState>,
    listener: TcpListener,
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
    let workers = WorkersServer::new(workers::WorkersService::new(state))
        .max_decoding_message_size(MAX_MESSAGE);
    let mut router = Server::builder()
        .tcp_nodelay(true)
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
