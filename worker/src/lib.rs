//! vcp's task execution: decodes tasks that arrive as bytes, runs them with `vcp-core`, and
//! encodes their results.
//!
//! - [`TaskRegistry`]: task kind → decoder and runner, holding every kind `vcp-core` defines.
//! - [`run_assignment`]: one [`TaskAssignment`] in, one [`TaskResult`] out; never panics on bad
//!   bytes, and says whether a failure is worth retrying.
//! - [`InProcessExecutor`]: an [`Executor`] that sends every task through the wire format and
//!   the registry on local threads: the code path of a remote worker, without the network.
//! - [`run_worker`]: the remote worker of `vcp worker`: registers with a coordinator, pulls
//!   leased tasks, fetches the blobs they name, runs them and reports their results.
//! - [`wire`]: the one place a task becomes wire messages and back: its assignment, its result,
//!   its failure (permanent exactly when its input is invalid).
//! - [`pieces`]: the piece service every node serves, and the worker's piece cache.
//! - [`memory`]: the worker's memory budget, which every task's estimate is checked against.

mod fetch;
mod in_process;
pub mod memory;
pub mod pieces;
mod registry;
mod remote;
pub mod wire;

pub use in_process::InProcessExecutor;
pub use registry::{TaskRegistry, run_assignment};
pub use remote::{WorkerError, WorkerOptions, run_worker};
pub use vcp_proto::v1::{TaskAssignment, TaskFailure, TaskResult};

use vcp_core::exec::Executor;
