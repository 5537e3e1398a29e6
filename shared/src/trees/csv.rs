//! Learning sets from CSV text: a header row naming the columns, then one row per sample.
//!
//! The text is read by the `csv` crate (RFC 4180: a field in double quotes may hold commas,
//! line breaks and doubled quotes); cells are trimmed and blank lines skipped. Every error names
//! the line (1 = the header; a row's first line when a quoted cell spans several) so a user can
//! fix the file.

use super::data::{FeatureMatrix, LearningSet};
use csv::StringRecord;

/// A CSV file that cannot be turned into a learning set.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("line {line}: {message}")]
pub struct CsvError {
    /// The 1-based line number (the header is line 1).
    pub line: usize,
    /// What is wrong there.
    pub message: String,
}

/// A learning set read from CSV, with the names that map it back to the file.
#[derive(Debug, Clone, PartialEq)]
pub struct CsvLearningSet {
    /// The attribute columns, in file order (the target column removed).
    pub feature_names: Vec<String>,
    /// For classification, the class names in label order (sorted); empty for regression.
    pub class_names: Vec<String>,
    /// The samples.
    pub learning_set: LearningSet,
}

struct Table {
    header: Vec<String>,
    /// (line number, cells) of each data row.
    rows: Vec<(usize, StringRecord)>,
}

/// The records of `text` with the line each starts on, blank lines left out.
fn records(text: &str) -> impl Iterator<Item = Result<(usize, StringRecord), CsvError>> + '_ {
    let reader = csv::ReaderBuilder::new()
        .has_headers(false)
        // Rows of the wrong length get our own message, naming both lengths.
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    reader.into_records().filter_map(|record| {
        let line = |position: Option<&csv::Position>| position.map_or(1, |p| p.line() as usize);
        match record {
            // A line of white space only is one empty cell once trimmed: blank, like an empty one.
            Ok(record) if record.len() == 1 && record[0].is_empty() => None,
            Ok(record) => Some(Ok((line(record.position()), record))),
            Err(e) => Some(Err(CsvError {
                line: line(e.position()),
                message: format!("not readable as CSV: {e}"),
            })),
        }
    })
}

fn parse_table(text: &str) -> Result<Table, CsvError> {
    use crate::limits::{MAX_CSV_BYTES, MAX_CSV_COLUMNS, MAX_LEARNING_SET_CELLS, human_bytes};
    if text.len() as u64 > MAX_CSV_BYTES {
        return Err(CsvError {
            line: 1,
            message: format!(
                "the CSV text has {} bytes, more than the {} vcp reads",
                text.len(),
                human_bytes(MAX_CSV_BYTES)
            ),
        });
    }
    let mut lines = records(text);
    let (header_line, header) = lines.next().transpose()?.ok_or_else(|| CsvError {
        line: 1,
        message: "the file is empty (a header row is needed)".into(),
    })?;
    if header.len() > MAX_CSV_COLUMNS {
        return Err(CsvError {
            line: header_line,
            message: format!(
                "{} columns, more than the {MAX_CSV_COLUMNS} vcp reads",
                header.len()
            ),
        });
    }
    let header: Vec<String> = header.iter().map(str::to_owned).collect();
    let mut names = std::collections::HashSet::with_capacity(header.len());
    for (i, name) in header.iter().enumerate() {
        if name.is_empty() {
            return Err(CsvError {
                line: header_line,
                message: format!("column {} of the header has no name", i + 1),
            });
        }
        if !names.insert(name.as_str()) {
            return Err(CsvError {
                line: header_line,
                message: format!("column name '{name}' appears twice"),
            });
        }
    }
    // Rows × columns is the learning set's size: refuse it before it is all in memory.
    let max_rows = MAX_LEARNING_SET_CELLS / header.len();
    let mut rows = Vec::new();
    for record in lines {
        let (line, cells) = record?;
        if rows.len() == max_rows {
            return Err(CsvError {
                line,
                message: format!(
                    "more than {max_rows} data rows: rows × columns ({}) may be at most \
                     {MAX_LEARNING_SET_CELLS} cells, the learning set every tree task reads",
                    header.len()
                ),
            });
        }
        if cells.len() != header.len() {
            return Err(CsvError {
                line,
                message: format!(
                    "{} cells, but the header has {} columns",
                    cells.len(),
                    header.len()
                ),
            });
        }
        rows.push((line, cells));
    }
    if rows.is_empty() {
        return Err(CsvError {
            line: header_line,
            message: "the file has a header but no data rows".into(),
        });
    }
    Ok(Table { header, rows })
}

fn number(line: usize, column: &str, cell: &str) -> Result<f64, CsvError> {
    match cell.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(CsvError {
            line,
            message: format!("column '{column}': '{cell}' is not a finite number"),
        }),
    }
}

/// Column-major `f32` features of the named columns of every row.
fn feature_columns(table: &Table, columns: &[usize]) -> Result<FeatureMatrix, CsvError> {
    let n = table.rows.len();
    let mut values = crate::limits::try_filled_vec(n * columns.len(), 0.0f32, "the learning set")
        .map_err(|error| CsvError {
        line: 1,
        message: error.to_string(),
    })?;
    for (f, &c) in columns.iter().enumerate() {
        for (r, (line, cells)) in table.rows.iter().enumerate() {
            values[f * n + r] = number(*line, &table.header[c], &cells[c])? as f32;
        }
    }
    FeatureMatrix::from_columns(n, columns.len(), values).map_err(|e| CsvError {
        line: 1,
        message: e.to_string(),
    })
}

/// Reads a learning set whose target is the column named `target`: real numbers for
/// regression, or any labels (class names) for classification.
pub fn learning_set_from_csv(
    text: &str,
    target: &str,
    classification: bool,
) -> Result<CsvLearningSet, CsvError> {
    let table = parse_table(text)?;
    let target_column = table
        .header
        .iter()
        .position(|name| name == target)
        .ok_or_else(|| CsvError {
            line: 1,
            message: format!("no column named '{target}' (the target) in the header"),
        })?;
    let columns: Vec<usize> = (0..table.header.len())
        .filter(|&c| c != target_column)
        .collect();
    let features = feature_columns(&table, &columns)?;
    let feature_names = columns.iter().map(|&c| table.header[c].clone()).collect();
    let invalid = |e: super::TreesError| CsvError {
        line: 1,
        message: e.to_string(),
    };
    if classification {
        let mut class_names: Vec<String> = table
            .rows
            .iter()
            .map(|(_, cells)| cells[target_column].to_owned())
            .collect();
        class_names.sort();
        class_names.dedup();
        let labels = table
            .rows
            .iter()
            .map(|(_, cells)| {
                class_names
                    .binary_search_by(|name| name.as_str().cmp(&cells[target_column]))
                    .unwrap_or_default() as u32
            })
            .collect();
        let learning_set = LearningSet::classification(features, labels, class_names.len() as u32)
            .map_err(invalid)?;
        Ok(CsvLearningSet {
            feature_names,
            class_names,
            learning_set,
        })
    } else {
        let y = table
            .rows
            .iter()
            .map(|(line, cells)| number(*line, target, &cells[target_column]))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(CsvLearningSet {
            feature_names,
            class_names: Vec::new(),
            learning_set: LearningSet::regression(features, y).map_err(invalid)?,
        })
    }
}

/// Reads the columns named `feature_names` (in that order) of every row, e.g. to predict
/// with a model trained on [`learning_set_from_csv`]; other columns are ignored.
pub fn features_from_csv(text: &str, feature_names: &[String]) -> Result<FeatureMatrix, CsvError> {
    let table = parse_table(text)?;
    let columns = feature_names
        .iter()
        .map(|name| {
            table
                .header
                .iter()
                .position(|h| h == name)
                .ok_or_else(|| CsvError {
                    line: 1,
                    message: format!("no column named '{name}' (an attribute of the model)"),
                })
        })
        .collect::<Result<Vec<_>, _>>()?;
    feature_columns(&table, &columns)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trees::Targets;

    #[test]
    fn reads_regression_and_classification_targets() {
        let text = "a, y, b\n1, 0.5, 2\n3, 1.5, 4\n\n";
        let read = learning_set_from_csv(text, "y", false).unwrap();
        assert_eq!(read.feature_names, ["a", "b"]);
        assert_eq!(read.learning_set.features().column(1), [2.0, 4.0]);
        assert_eq!(
            read.learning_set.targets(),
            &Targets::Regression(vec![0.5, 1.5])
        );
        let read = learning_set_from_csv("x,c\n1,dog\n2,cat\n3,dog\n", "c", true).unwrap();
        assert_eq!(read.class_names, ["cat", "dog"]);
        assert_eq!(
            read.learning_set.targets(),
            &Targets::Classification {
                labels: vec![1, 0, 1],
                n_classes: 2
            }
        );
    }

    #[test]
    fn malformed_files_name_the_line() {
        let ragged = learning_set_from_csv("a,y\n1,2\n3\n", "y", false).unwrap_err();
        assert_eq!(ragged.line, 3);
        let text = learning_set_from_csv("a,y\n1,2\n3,4\nx,5\n", "y", false).unwrap_err();
        assert_eq!((text.line, text.message.contains("'x'")), (4, true));
        let missing = learning_set_from_csv("a,b\n1,2\n", "y", false).unwrap_err();
        assert_eq!(missing.line, 1);
        assert!(missing.to_string().contains("'y'"), "{missing}");
        let features = features_from_csv("b,a\n1,2\n", &["a".into(), "b".into()]).unwrap();
        assert_eq!(features.column(0), [2.0]);
    }

    #[test]
    fn quoted_cells_hold_commas_quotes_and_line_breaks() {
        let text = "\"petal, width\",species\n0.2,\"setosa, \"\"wild\"\"\"\n\
                    \" 1.3 \",\"versi\ncolor\"\n1.8,virginica\n";
        let read = learning_set_from_csv(text, "species", true).unwrap();
        assert_eq!(read.feature_names, ["petal, width"]);
        assert_eq!(read.learning_set.features().column(0), [0.2, 1.3, 1.8]);
        assert_eq!(
            read.class_names,
            ["setosa, \"wild\"", "versi\ncolor", "virginica"]
        );
        // A quoted cell spanning two lines: the next row's errors name its own line.
        let bad = learning_set_from_csv("a,y\n\"1\n\",2\nx,3\n", "y", false).unwrap_err();
        assert_eq!((bad.line, bad.message.contains("'x'")), (4, true), "{bad}");
        // A quoted header name is the name, not the quotes.
        let features = features_from_csv("\"a\",b\n5,6\n", &["a".into()]).unwrap();
        assert_eq!(features.column(0), [5.0]);
    }
}
