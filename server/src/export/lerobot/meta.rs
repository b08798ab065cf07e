//! The dataset's `meta/`: `info.json` (format version, rate, features, counts),
//! `tasks.parquet`, `episodes/chunk-000/file-000.parquet` (each episode's length, place and
//! statistics, and our provenance in `seeswitch/…` columns), `stats.json`, and
//! `seeswitch.json`, which names the task exported so a later export may replace it.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use arrow_array::builder::{Float64Builder, Int64Builder, ListBuilder, StringBuilder};
use arrow_array::{ArrayRef, Int64Array, RecordBatch, StringArray};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;

use super::data::{FileIndex, CAMERA, CHUNKS_SIZE, DATA_PATH, SCALARS, STATE_NAMES};
use super::episodes::Episode;
use super::stats::FeatureStats;
use super::LerobotError;

/// The LeRobot dataset format written.
pub const CODEBASE_VERSION: &str = "v3.0";

/// The statistics of one feature.
#[derive(Debug, Clone, PartialEq)]
pub struct NamedStats {
    /// The feature.
    pub feature: &'static str,
    /// Whether it is an image (its values are per channel, shape `(3, 1, 1)`).
    pub image: bool,
    /// Its statistics.
    pub stats: FeatureStats,
}

/// One episode as written.
#[derive(Debug, Clone, PartialEq)]
pub struct Written {
    /// The recording it is.
    pub episode: Episode,
    /// `episode_index`.
    pub index: u64,
    /// The data file holding its rows.
    pub file: FileIndex,
    /// `dataset_from_index`: the `index` of its first row.
    pub from: u64,
    /// `dataset_to_index`: one past the `index` of its last row.
    pub to: u64,
    /// The statistics of each feature over it.
    pub stats: Vec<NamedStats>,
}

/// What `info.json` says besides the fixed layout.
pub struct Info {
    /// Frames per second.
    pub fps: u32,
    /// Episodes written.
    pub episodes: u64,
    /// Frames written.
    pub frames: u64,
    /// Every frame's height and width, pixels.
    pub height: u32,
    /// Width.
    pub width: u32,
}

/// `meta/info.json`.
pub fn info_json(info: &Info) -> serde_json::Value {
    let state = |_| serde_json::json!({"dtype": "float32", "shape": [8], "names": STATE_NAMES});
    let mut features = serde_json::Map::new();
    features.insert("observation.state".into(), state(()));
    features.insert("action".into(), state(()));
    features.insert(
        CAMERA.into(),
        serde_json::json!({
            "dtype": "image",
            "shape": [info.height, info.width, 3],
            "names": ["height", "width", "channels"],
        }),
    );
    for (name, dtype) in SCALARS {
        let feature = serde_json::json!({"dtype": dtype, "shape": [1], "names": null});
        features.insert(name.into(), feature);
    }
    serde_json::json!({
        "codebase_version": CODEBASE_VERSION,
        "robot_type": null,
        "total_episodes": info.episodes,
        "total_frames": info.frames,
        "total_tasks": 1,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": super::data::DATA_FILE_BYTES >> 20,
        "video_files_size_in_mb": 200,
        "fps": info.fps,
        "splits": {"train": format!("0:{}", info.episodes)},
        "data_path": DATA_PATH,
        "video_path": null,
        "features": features,
    })
}

/// `meta/stats.json`: each feature's statistics.
pub fn stats_json(stats: &[NamedStats]) -> serde_json::Value {
    let mut out = serde_json::Map::new();
    for s in stats {
        out.insert(s.feature.into(), s.stats.to_json(s.image));
    }
    serde_json::Value::Object(out)
}

/// Writes `batch` as the Parquet file `path`, snappy, with key-value `metadata` (in the file's
/// and in its embedded Arrow schema's, where pyarrow reads it from).
pub fn write_parquet(
    path: &Path,
    batch: &RecordBatch,
    metadata: Vec<KeyValue>,
) -> Result<(), LerobotError> {
    let schema_metadata: HashMap<String, String> = metadata
        .iter()
        .map(|kv| (kv.key.clone(), kv.value.clone().unwrap_or_default()))
        .collect();
    let schema = Arc::new(
        batch
            .schema()
            .as_ref()
            .clone()
            .with_metadata(schema_metadata),
    );
    let batch = batch.clone().with_schema(schema.clone())?;
    let props = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .set_key_value_metadata(Some(metadata))
        .build();
    let mut writer = ArrowWriter::try_new(super::create_file(path)?, schema, Some(props))?;
    writer.write(&batch)?;
    writer.close()?;
    Ok(())
}

/// `meta/tasks.parquet`: the one task, `task_index` 0, with the pandas metadata that makes
/// `task` the frame's index, as LeRobot writes it from pandas and reads it back.
pub fn write_tasks(root: &Path, task: &str) -> Result<(), LerobotError> {
    let batch = RecordBatch::try_from_iter([
        (
            "task_index",
            Arc::new(Int64Array::from(vec![0i64])) as ArrayRef,
        ),
        ("task", Arc::new(StringArray::from(vec![task])) as ArrayRef),
    ])?;
    let column = |name: &str, pandas: &str, numpy: &str| {
        serde_json::json!({"name": name, "field_name": name, "pandas_type": pandas,
            "numpy_type": numpy, "metadata": null})
    };
    let pandas = serde_json::json!({
        "index_columns": ["task"],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode",
            "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [column("task_index", "int64", "int64"), column("task", "unicode", "object")],
        "creator": {"library": "seeswitch", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.0",
    });
    let metadata = vec![KeyValue::new("pandas".into(), pandas.to_string())];
    write_parquet(&root.join("meta/tasks.parquet"), &batch, metadata)
}

/// `meta/episodes/chunk-000/file-000.parquet`: one row per episode.
pub fn write_episodes(root: &Path, task: &str, written: &[Written]) -> Result<(), LerobotError> {
    let int = |f: &dyn Fn(&Written) -> u64| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(
            written.iter().map(|w| f(w) as i64),
        ))
    };
    let text = |f: &dyn Fn(&Written) -> &str| -> ArrayRef {
        Arc::new(StringArray::from_iter_values(written.iter().map(f)))
    };
    let mut tasks = ListBuilder::new(StringBuilder::new());
    for _ in written {
        tasks.values().append_value(task);
        tasks.append(true);
    }
    let mut columns: Vec<(String, ArrayRef)> = vec![
        ("episode_index".into(), int(&|w| w.index)),
        ("tasks".into(), Arc::new(tasks.finish())),
        ("length".into(), int(&|w| w.to - w.from)),
        ("data/chunk_index".into(), int(&|w| w.file.chunk)),
        ("data/file_index".into(), int(&|w| w.file.file)),
        ("dataset_from_index".into(), int(&|w| w.from)),
        ("dataset_to_index".into(), int(&|w| w.to)),
    ];
    columns.extend(stats_columns(written));
    columns.extend([
        ("meta/episodes/chunk_index".into(), int(&|_| 0)),
        ("meta/episodes/file_index".into(), int(&|_| 0)),
        (
            "seeswitch/recording".into(),
            text(&|w| w.episode.recording.id.as_str()),
        ),
        ("seeswitch/part".into(), text(&|w| w.episode.part.as_str())),
        ("seeswitch/kind".into(), text(&|w| w.episode.kind.name())),
        (
            "seeswitch/modality".into(),
            text(&|w| w.episode.recording.modality.name()),
        ),
        ("seeswitch/actor".into(), text(&|w| &w.episode.actor)),
        (
            "seeswitch/recorded_at_us".into(),
            Arc::new(Int64Array::from_iter_values(
                written.iter().map(|w| w.episode.recorded_at_us),
            )),
        ),
    ]);
    let batch = RecordBatch::try_from_iter(columns)?;
    let path = FileIndex { chunk: 0, file: 0 }.path(root, "meta/episodes");
    write_parquet(&path, &batch, Vec::new())
}

/// `stats/<feature>/<stat>` of every episode: lists of floats (an image's nested per
/// channel, `(3, 1, 1)`), `count` a list of one integer.
fn stats_columns(written: &[Written]) -> Vec<(String, ArrayRef)> {
    let Some(first) = written.first() else {
        return Vec::new();
    };
    let mut columns = Vec::new();
    for (f, feature) in first.stats.iter().enumerate() {
        for (s, (name, _)) in feature.stats.named().into_iter().enumerate() {
            let values = |w: &Written| w.stats[f].stats.named()[s].1.to_vec();
            let column: ArrayRef = if feature.image {
                Arc::new(per_channel(written.iter().map(values)))
            } else {
                let mut b = ListBuilder::new(Float64Builder::new());
                for w in written {
                    b.values().append_slice(&values(w));
                    b.append(true);
                }
                Arc::new(b.finish())
            };
            columns.push((format!("stats/{}/{name}", feature.feature), column));
        }
        let mut count = ListBuilder::new(Int64Builder::new());
        for w in written {
            count.values().append_value(w.stats[f].stats.count as i64);
            count.append(true);
        }
        columns.push((
            format!("stats/{}/count", feature.feature),
            Arc::new(count.finish()),
        ));
    }
    columns
}

/// Per-channel values, one list per row, each value as `[[v]]`.
fn per_channel(rows: impl Iterator<Item = Vec<f64>>) -> arrow_array::ListArray {
    let mut b = ListBuilder::new(ListBuilder::new(ListBuilder::new(Float64Builder::new())));
    for row in rows {
        for v in row {
            b.values().values().values().append_value(v);
            b.values().values().append(true);
            b.values().append(true);
        }
        b.append(true);
    }
    b.finish()
}

/// `meta/seeswitch.json`: the task exported and its version, so that an export of the same
/// task may replace this one.
pub fn provenance_json(task: &str, version: u64) -> serde_json::Value {
    serde_json::json!({
        "exporter": "seeswitch export lerobot",
        "task": task,
        "task_version": version,
    })
}
