//! The authors' recording index (`shared/fixtures/authors-recording-index.csv`): one row per
//! recording of the user study, `filename,use,criterion,discard_reason`.
//!
//! Shared by the unit tests here and the end-to-end import test of the binary, which both
//! generate recordings named after its rows.
use thiserror::Error;

/// One row of the index.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IndexRow {
    /// The recording's file name, e.g. `jan_kin_probe_branch_from_0_at_15_trial_3.npz`.
    pub filename: String,
    /// The `use` column: `false` where the authors left the recording out of their
    /// classification experiments (a data-quality label, not graph structure).
    pub used: bool,
}

/// Why the index text could not be read.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum IndexError {
    /// The first record is not the expected header.
    #[error(
        "the index must start with the header filename,use,criterion,discard_reason; found {0:?}"
    )]
    Header(Vec<String>),
    /// A record with the wrong number of fields or a `use` other than `0` or `1`.
    #[error("index record {record}: {detail}")]
    Row {
        /// 1-based record number, the header being record 0.
        record: usize,
        /// What is wrong.
        detail: String,
    },
}

const HEADER: [&str; 4] = ["filename", "use", "criterion", "discard_reason"];

/// Parses the index's CSV text into its rows.
pub fn parse_index(text: &str) -> Result<Vec<IndexRow>, IndexError> {
    let mut records = csv_records(text).into_iter();
    let header = records.next().unwrap_or_default();
    if header != HEADER {
        return Err(IndexError::Header(header));
    }
    records
        .enumerate()
        .map(|(i, r)| {
            let bad = |detail: String| IndexError::Row {
                record: i + 1,
                detail,
            };
            if r.len() != HEADER.len() {
                return Err(bad(format!("{} fields, expected 4: {r:?}", r.len())));
            }
            let used = match r[1].as_str() {
                "1" => true,
                "0" => false,
                other => return Err(bad(format!("use is '{other}', expected 0 or 1"))),
            };
            Ok(IndexRow {
                filename: r[0].clone(),
                used,
            })
        })
        .collect()
}

/// Splits CSV text into records of fields (RFC 4180 quoting: `"…"` with `""` for a quote).
fn csv_records(text: &str) -> Vec<Vec<String>> {
    let mut records = Vec::new();
    let (mut record, mut field) = (Vec::new(), String::new());
    let (mut quoted, mut chars) = (false, text.chars().peekable());
    while let Some(c) = chars.next() {
        match (quoted, c) {
            (true, '"') if chars.peek() == Some(&'"') => {
                chars.next();
                field.push('"');
            }
            (true, '"') => quoted = false,
            (true, c) => field.push(c),
            (false, '"') => quoted = true,
            (false, ',') => record.push(std::mem::take(&mut field)),
            (false, '\r') => {}
            (false, '\n') => {
                record.push(std::mem::take(&mut field));
                records.push(std::mem::take(&mut record));
            }
            (false, c) => field.push(c),
        }
    }
    if !field.is_empty() || !record.is_empty() {
        record.push(field);
        records.push(record);
    }
    records
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_reader_handles_quotes() {
        assert_eq!(
            csv_records("a,\"b, \"\"c\"\"\",d\r\ne,f\n"),
            vec![vec!["a", "b, \"c\"", "d"], vec!["e", "f"]]
        );
    }

    #[test]
    fn index_errors_name_the_record() {
        let head = "filename,use,criterion,discard_reason\n";
        assert_eq!(
            parse_index(&format!("{head}a.npz,1,,\n")).unwrap(),
            [IndexRow {
                filename: "a.npz".into(),
                used: true
            }]
        );
        assert!(matches!(parse_index("x,y\n"), Err(IndexError::Header(_))));
        assert!(matches!(
            parse_index(&format!("{head}a.npz,2,,\n")),
            Err(IndexError::Row { record: 1, .. })
        ));
    }
}
