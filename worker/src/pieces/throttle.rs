//! A bandwidth limit on the pieces a node serves, for benchmarks only: on loopback every
//! transfer is a memory copy, so without it a benchmark of the piece exchange would measure
//! nothing a network has. It is off unless the environment variable
//! [`UPLOAD_LIMIT_VARIABLE`] gives a rate; no deployment should set it.

use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Bytes per second a node's piece service may upload, when set (benchmarks only).
pub const UPLOAD_LIMIT_VARIABLE: &str = "VCP_BENCH_UPLOAD_BYTES_PER_SEC";

/// A token bucket: `rate` bytes a second, bursts of up to one second's worth. A piece served
/// takes its bytes from the bucket, waiting for them when it runs short; requests in flight
/// together share the rate in the order they arrived.
pub struct Throttle {
    rate: f64,
    state: Mutex<Bucket>,
}

struct Bucket {
    /// Bytes available (negative: owed by the requests waiting now).
    tokens: f64,
    at: Instant,
}

impl Throttle {
    /// A bucket of `bytes_per_sec` (at least 1), full at `now`.
    pub fn new(bytes_per_sec: u64, now: Instant) -> Self {
        let rate = bytes_per_sec.max(1) as f64;
        Throttle {
            rate,
            state: Mutex::new(Bucket {
                tokens: rate,
                at: now,
            }),
        }
    }

    /// The limit [`UPLOAD_LIMIT_VARIABLE`] sets, if any; a value that is not a positive whole
    /// number of bytes per second is an error naming the variable.
    pub fn from_env() -> Result<Option<Self>, String> {
        let Ok(value) = std::env::var(UPLOAD_LIMIT_VARIABLE) else {
            return Ok(None);
        };
        match value.trim().parse::<u64>() {
            Ok(rate) if rate > 0 => {
                tracing::warn!(
                    bytes_per_sec = rate,
                    "{UPLOAD_LIMIT_VARIABLE} limits the pieces served (a benchmark setting)"
                );
                Ok(Some(Throttle::new(rate, Instant::now())))
            }
            _ => Err(format!(
                "{UPLOAD_LIMIT_VARIABLE}={value:?} must be a positive whole number of bytes per \
                 second (it limits the pieces a node serves, for benchmarks)"
            )),
        }
    }

    /// Takes `bytes` at `now`; how long the caller must wait before sending them.
    pub fn reserve(&self, bytes: u64, now: Instant) -> Duration {
        let mut bucket = self.state.lock().unwrap_or_else(|p| p.into_inner());
        let elapsed = now.saturating_duration_since(bucket.at).as_secs_f64();
        bucket.tokens = (bucket.tokens + elapsed * self.rate).min(self.rate);
        bucket.at = bucket.at.max(now);
        bucket.tokens -= bytes as f64;
        if bucket.tokens >= 0.0 {
            Duration::ZERO
        } else {
            Duration::from_secs_f64(-bucket.tokens / self.rate)
        }
    }

    /// Waits until `bytes` may be sent.
    pub async fn take(&self, bytes: u64) {
        let wait = self.reserve(bytes, Instant::now());
        if !wait.is_zero() {
            tokio::time::sleep(wait).await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bucket_lets_a_second_of_bytes_through_then_paces_the_rest() {
        let start = Instant::now();
        let throttle = Throttle::new(1000, start);
        assert_eq!(throttle.reserve(600, start), Duration::ZERO);
        assert_eq!(throttle.reserve(400, start), Duration::ZERO);
        // Empty: 500 more bytes owe half a second, and the next request waits behind them.
        assert_eq!(throttle.reserve(500, start), Duration::from_millis(500));
        assert_eq!(throttle.reserve(500, start), Duration::from_secs(1));
        // Two seconds later the debt is paid and a second's worth has come back, no more.
        let later = start + Duration::from_secs(3);
        assert_eq!(throttle.reserve(1000, later), Duration::ZERO);
        assert_eq!(throttle.reserve(250, later), Duration::from_millis(250));
    }
}
