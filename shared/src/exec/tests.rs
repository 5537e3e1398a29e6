//! The executor contract: results in task order, identical on any thread count and order.

use super::*;
use crate::seed::Seed;
use rand::RngExt;
use serde::Deserialize;

/// A task whose output depends only on its seed; it does a variable amount of work so that
/// threads finish out of order.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct SumOfDraws {
    index: u64,
    draws: u32,
    seed: Seed,
}

impl Task for SumOfDraws {
    const KIND: &'static str = "test-sum-of-draws";
    type Output = (u64, u64);
    fn id(&self) -> TaskId {
        TaskId(format!("test/{}", self.index))
    }
    fn run(&self) -> Result<(u64, u64), TaskError> {
        if self.draws == 0 {
            return Err(TaskError::InvalidInput("no draws".into()));
        }
        let mut rng = self.seed.rng();
        let sum = (0..self.draws).fold(0u64, |acc, _| acc.wrapping_add(rng.random::<u64>() >> 8));
        Ok((self.index, sum))
    }
}

fn batch(n: u64) -> Vec<SumOfDraws> {
    let root = Seed::job(99);
    (0..n)
        .map(|index| SumOfDraws {
            index,
            draws: 1 + ((index * 7919) % 5000) as u32,
            seed: root.child("sum").child(index),
        })
        .collect()
}

#[test]
fn results_are_identical_on_any_thread_count_and_in_task_order() {
    let one = LocalExecutor::new(1).unwrap().run(batch(64)).unwrap();
    let four = LocalExecutor::new(4).unwrap().run(batch(64)).unwrap();
    assert_eq!(one, four);
    for (i, (index, _)) in one.iter().enumerate() {
        assert_eq!(*index, i as u64, "output {i} belongs to another task");
    }
}

#[test]
fn outputs_are_handed_over_in_task_order() {
    let executor = LocalExecutor::new(3).unwrap();
    let all = executor.run(batch(30)).unwrap();
    let mut handed = Vec::new();
    executor
        .run_in_order(batch(30), |i, output| handed.push((i, output)))
        .unwrap();
    let expected: Vec<_> = all.into_iter().enumerate().collect();
    assert_eq!(handed, expected);
}

#[test]
fn outputs_arriving_out_of_order_are_handed_over_in_order() {
    let mut outputs = InOrder::new(4);
    let mut handed = Vec::new();
    let mut each = |i: usize, o: &'static str| handed.push((i, o));
    outputs.put(2, "c", &mut each);
    outputs.put(0, "a", &mut each);
    assert!(!outputs.is_complete());
    outputs.put(3, "d", &mut each);
    outputs.put(1, "b", &mut each);
    assert!(outputs.is_complete());
    assert_eq!(handed, [(0, "a"), (1, "b"), (2, "c"), (3, "d")]);
}

#[test]
fn results_do_not_depend_on_submission_order() {
    let in_order = LocalExecutor::new(2).unwrap().run(batch(40)).unwrap();
    let mut shuffled = batch(40);
    let mut rng = Seed(1).rng();
    for i in (1..shuffled.len()).rev() {
        shuffled.swap(i, rng.random_range(0..=i));
    }
    let order: Vec<u64> = shuffled.iter().map(|t| t.index).collect();
    let out = LocalExecutor::new(4).unwrap().run(shuffled).unwrap();
    for (position, index) in order.iter().enumerate() {
        assert_eq!(out[position], in_order[*index as usize]);
    }
}

#[test]
fn the_first_failing_task_is_reported() {
    let mut tasks = batch(10);
    tasks[3].draws = 0;
    tasks[7].draws = 0;
    let err = LocalExecutor::new(4).unwrap().run(tasks).unwrap_err();
    match err {
        ExecError::Task { id, kind, .. } => {
            assert_eq!(id, TaskId("test/3".into()));
            assert_eq!(kind, "test-sum-of-draws");
        }
        other => panic!("unexpected {other}"),
    }
}

#[test]
fn encoded_tasks_round_trip_and_refuse_foreign_bytes() {
    let task = &batch(3)[2];
    let encoded = EncodedTask::encode(task).unwrap();
    let decoded: SumOfDraws = decode_task(&encoded).unwrap();
    assert_eq!(decoded.run().unwrap(), task.run().unwrap());
    let output = encode_output::<SumOfDraws>(&task.run().unwrap()).unwrap();
    assert_eq!(
        decode_output::<SumOfDraws>(&output).unwrap(),
        task.run().unwrap()
    );

    let mut newer = encoded.clone();
    newer.format_version += 1;
    assert!(
        decode_task::<SumOfDraws>(&newer)
            .unwrap_err()
            .to_string()
            .contains("version")
    );
    let mut truncated = encoded.clone();
    truncated.payload.truncate(1);
    assert!(decode_task::<SumOfDraws>(&truncated).is_err());
    let mut other = encoded;
    other.kind = "something-else".into();
    assert!(decode_task::<SumOfDraws>(&other).is_err());
}
