//! The `/metrics` endpoint on axum, which the learner and (handed in) the worker serve.

use std::sync::Arc;

use super::Metrics;

/// Serve `GET /metrics` (any path) in Prometheus text format on `listener`.
pub async fn serve(listener: tokio::net::TcpListener, metrics: Arc<Metrics>) {
    serve_registry(listener, Arc::new(move || metrics.render())).await
}

/// Serve whatever `render` returns (the learner's or a worker's registry) as `GET /metrics` (any
/// path answers the same), on axum: its accept loop backs off on errors such as running out of
/// file descriptors. Each answer closes its connection, so a plain `GET` read to the end works.
pub async fn serve_registry(
    listener: tokio::net::TcpListener,
    render: Arc<dyn Fn() -> Vec<u8> + Send + Sync>,
) {
    let app = axum::Router::new().fallback(move || {
        let body = render();
        async move {
            (
                [
                    (http::header::CONTENT_TYPE, "text/plain; version=0.0.4"),
                    (http::header::CONNECTION, "close"),
                ],
                body,
            )
        }
    });
    if let Err(e) = axum::serve(listener, app).await {
        tracing::error!("the metrics endpoint stopped: {e}");
    }
}
