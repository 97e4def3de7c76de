//! The control plane's adapters: gRPC (tonic) and REST (axum) over the operations in
//! [`crate::control`], with bearer-token auth and Prometheus metrics.

pub mod auth;
pub mod grpc;
pub mod metrics;
pub mod rest;
