//! Synthetic learning sets: Friedman's regression problem #1 (Friedman 1991), which
//! `extra-trees` jobs generate from `[data.synthetic]` and the trees benchmark uses.

use super::TreesError;
use super::data::{FeatureMatrix, LearningSet};
use crate::seed::{Rng, Seed, standard_normal};
use rand::RngExt;

/// The attributes Friedman #1's target depends on; any further ones are noise.
pub const FRIEDMAN1_INFORMATIVE: usize = 5;

/// One row of Friedman #1: fills `row` with uniform draws in [0, 1), then returns
/// y = 10 sin(π x₀ x₁) + 20 (x₂ − ½)² + 10 x₃ + 5 x₄ + `noise` · N(0, 1).
///
/// The draws and the arithmetic are in a fixed order: changing them changes every model
/// trained on generated data.
pub fn friedman1_row(rng: &mut Rng, row: &mut [f32], noise: f64) -> Result<f64, TreesError> {
    if row.len() < FRIEDMAN1_INFORMATIVE {
        return Err(TreesError::InvalidParams(format!(
            "Friedman #1 needs at least {FRIEDMAN1_INFORMATIVE} attributes, got {}",
            row.len()
        )));
    }
    row.iter_mut().for_each(|v| *v = rng.random::<f32>());
    let x = |i: usize| f64::from(row[i]);
    Ok(10.0 * (std::f64::consts::PI * x(0) * x(1)).sin()
        + 20.0 * (x(2) - 0.5).powi(2)
        + 10.0 * x(3)
        + 5.0 * x(4)
        + noise * standard_normal(rng))
}

/// `rows` rows of Friedman #1 with `features` attributes, drawn from `seed`.
pub fn friedman1(
    rows: usize,
    features: usize,
    noise: f64,
    seed: Seed,
) -> Result<LearningSet, TreesError> {
    let mut rng = seed.rng();
    let mut columns = crate::limits::try_filled_vec(rows * features, 0f32, "the learning set")
        .map_err(TreesError::OutOfMemory)?;
    let mut y = crate::limits::try_vec_with_capacity(rows, "the targets")
        .map_err(TreesError::OutOfMemory)?;
    let mut row = vec![0f32; features];
    for r in 0..rows {
        y.push(friedman1_row(&mut rng, &mut row, noise)?);
        for (f, &v) in row.iter().enumerate() {
            columns[f * rows + r] = v;
        }
    }
    let features = FeatureMatrix::from_columns(rows, features, columns)?;
    LearningSet::regression(features, y)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trees::Targets;

    #[test]
    fn a_generated_set_holds_its_rows_column_by_column_in_draw_order() {
        let set = friedman1(3, 6, 0.5, Seed::job(9)).unwrap();
        let mut rng = Seed::job(9).rng();
        for r in 0..3 {
            let mut row = [0f32; 6];
            let y = friedman1_row(&mut rng, &mut row, 0.5).unwrap();
            let Targets::Regression(targets) = set.targets() else {
                panic!("a regression set")
            };
            assert_eq!(targets[r].to_bits(), y.to_bits());
            for (f, v) in row.iter().enumerate() {
                assert_eq!(set.features().column(f)[r].to_bits(), v.to_bits());
            }
        }
    }

    #[test]
    fn friedman1_has_its_targets_mean_and_refuses_too_few_attributes() {
        let set = friedman1(4000, 7, 0.0, Seed::job(3)).unwrap();
        let Targets::Regression(y) = set.targets() else {
            panic!("a regression set")
        };
        // E[y] = 10 E[sin(π x₀ x₁)] + 20/12 + 5 + 2.5 ≈ 5.24 + 9.17.
        let mean = y.iter().sum::<f64>() / y.len() as f64;
        assert!((mean - 14.41).abs() < 0.3, "mean {mean}");
        assert!(
            set.features()
                .column(6)
                .iter()
                .all(|v| (0.0..1.0).contains(v))
        );
        let err = friedman1_row(&mut Seed::job(1).rng(), &mut [0.0; 4], 1.0).unwrap_err();
        assert!(err.to_string().contains("at least 5"), "{err}");
    }
}
