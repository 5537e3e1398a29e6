//! The coordinator: jobs, leased tasks and artefacts, persisted so that a restart resumes.
//!
//! - [`store`]: redb database + content-addressed blobs under `--data-dir`;
//! - [`scheduler`]: the task queue, leases, retries and who waits for which result;
//! - [`tracker`]: the blobs the coordinator serves and which worker holds which piece;
//! - [`executor`]: `ClusterExecutor`, the `Executor` the drivers run with on a coordinator;
//! - [`jobs`]: submission, the driver threads, progress, cancellation, resumption;
//! - [`busy`]: how long a job had a task executing on a worker;
//! - [`requests`]: the checks each request passes first; [`service`]: the gRPC handlers; [`server`]: start-up, token check, TLS, health.

pub mod busy;
pub mod executor;
pub mod jobs;
pub mod requests;
pub mod scheduler;
pub mod server;
pub mod service;
pub mod store;
pub mod tracker;
