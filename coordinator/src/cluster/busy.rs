//! How long a job had at least one task executing on a worker: the union of its tasks'
//! execution intervals.
//!
//! A worker reports how long it spent executing a task (`TaskResult.execution_us`, measured on
//! its own monotonic clock, so no clock needs to agree with the coordinator's); the coordinator
//! places that interval as ending when the result arrives. The intervals overlap (several
//! threads and workers), so the busy time is the length of their union, kept here as a sorted
//! list of disjoint intervals with a running total (results mostly arrive in time order, so an
//! insertion touches the end of the list).

use std::time::{Duration, Instant};

/// The union of execution intervals, in microseconds since an origin.
#[derive(Debug)]
pub struct BusyTime {
    origin: Instant,
    /// Disjoint, sorted, non-empty `[start, end)` intervals.
    intervals: Vec<(u64, u64)>,
    total_us: u64,
}

impl BusyTime {
    /// An empty union whose times count from `origin` (nothing before it counts).
    pub fn new(origin: Instant) -> Self {
        BusyTime {
            origin,
            intervals: Vec::new(),
            total_us: 0,
        }
    }

    /// A task executed for `execution` and its result arrived at `arrived`.
    pub fn add_execution(&mut self, arrived: Instant, execution: Duration) {
        let end = micros(arrived.saturating_duration_since(self.origin));
        let start = end.saturating_sub(micros(execution));
        self.add(start, end);
    }

    /// Adds `[start, end)` (microseconds since the origin) to the union.
    fn add(&mut self, start: u64, end: u64) {
        if end <= start {
            return;
        }
        // The first interval that ends at or after `start` is the first that can touch it.
        let first = self.intervals.partition_point(|&(_, e)| e < start);
        let mut last = first;
        let (mut merged_start, mut merged_end) = (start, end);
        while let Some(&(s, e)) = self.intervals.get(last) {
            if s > end {
                break;
            }
            merged_start = merged_start.min(s);
            merged_end = merged_end.max(e);
            self.total_us -= e - s;
            last += 1;
        }
        self.intervals
            .splice(first..last, [(merged_start, merged_end)]);
        self.total_us += merged_end - merged_start;
    }

    /// The length of the union.
    pub fn total(&self) -> Duration {
        Duration::from_micros(self.total_us)
    }
}

fn micros(duration: Duration) -> u64 {
    u64::try_from(duration.as_micros()).unwrap_or(u64::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overlapping_intervals_count_once_in_any_order() {
        let mut busy = BusyTime::new(Instant::now());
        busy.add(10, 20);
        busy.add(30, 40);
        assert_eq!(busy.total(), Duration::from_micros(20));
        busy.add(15, 35); // joins both
        assert_eq!(busy.total(), Duration::from_micros(30));
        assert_eq!(busy.intervals, vec![(10, 40)]);
        busy.add(0, 5);
        busy.add(50, 60);
        busy.add(12, 18); // inside
        busy.add(40, 45); // touching
        assert_eq!(busy.intervals, vec![(0, 5), (10, 45), (50, 60)]);
        assert_eq!(busy.total(), Duration::from_micros(50));
        busy.add(3, 55);
        assert_eq!(busy.intervals, vec![(0, 60)]);
        assert_eq!(busy.total(), Duration::from_micros(60));
        busy.add(7, 7); // empty
        assert_eq!(busy.total(), Duration::from_micros(60));
    }

    #[test]
    fn an_execution_ends_when_its_result_arrives_and_not_before_the_origin() {
        let origin = Instant::now();
        let mut busy = BusyTime::new(origin);
        busy.add_execution(origin + Duration::from_millis(5), Duration::from_millis(8));
        assert_eq!(busy.total(), Duration::from_millis(5));
        busy.add_execution(origin + Duration::from_millis(9), Duration::from_millis(2));
        assert_eq!(busy.total(), Duration::from_millis(7));
    }
}
