//! The data files: one Parquet row per frame, with LeRobot's columns — `observation.state`,
//! `action`, the eye-in-hand frame as an image struct `{bytes, path}` (the Hugging Face
//! `datasets` `Image` feature: the PNG or JPEG as stored), `timestamp`, `frame_index`,
//! `episode_index`, `index`, `task_index` — and the `huggingface` key that tells `datasets`
//! the image column is an `Image`. Rows are written in row groups of at most
//! [`ROW_GROUP_ROWS`] rows or [`ROW_GROUP_BYTES`] of frames, and a row group ends with its
//! episode; a file takes whole episodes until it holds [`DATA_FILE_BYTES`].

use std::collections::HashMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::builder::{BinaryBuilder, Float32Builder, Int64Builder, StringBuilder};
use arrow_array::{ArrayRef, FixedSizeListArray, RecordBatch, StructArray};
use arrow_schema::{DataType, Field, Fields, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::schema::types::ColumnPath;

use super::LerobotError;

/// The eye-in-hand camera's feature.
pub const CAMERA: &str = "observation.images.eye_in_hand";
/// The names of `observation.state` (and `action`): the end effector's position in metres,
/// its orientation quaternion `w x y z` (as stored), and the gripper.
pub const STATE_NAMES: [&str; 8] = ["x", "y", "z", "qw", "qx", "qy", "qz", "gripper"];
/// The scalar columns every LeRobot dataset has, with their types.
pub const SCALARS: [(&str, &str); 5] = [
    ("timestamp", "float32"),
    ("frame_index", "int64"),
    ("episode_index", "int64"),
    ("index", "int64"),
    ("task_index", "int64"),
];
/// Most rows in one row group.
pub const ROW_GROUP_ROWS: usize = 256;
/// Most frame bytes in one row group.
pub const ROW_GROUP_BYTES: usize = 32 << 20;
/// A data file takes no new episode once it holds this much (LeRobot's
/// `data_files_size_in_mb`, 100).
pub const DATA_FILE_BYTES: u64 = 100 << 20;
/// Files per chunk directory (LeRobot's `chunks_size`).
pub const CHUNKS_SIZE: u64 = 1000;
/// LeRobot's data file names.
pub const DATA_PATH: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";

/// One frame of an episode, as its row holds it.
pub struct Row<'a> {
    /// The sample's state.
    pub state: [f32; 8],
    /// The action taken from it (the next sample's state).
    pub action: [f32; 8],
    /// The encoded frame, as stored.
    pub frame: &'a [u8],
    /// The frame's name: its digest and extension.
    pub path: String,
    /// Seconds since the episode's first frame.
    pub timestamp: f32,
    /// Index in the episode.
    pub frame_index: i64,
    /// The episode.
    pub episode_index: i64,
    /// Index in the dataset.
    pub index: i64,
}

/// Which data file: its chunk and its index in the chunk.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FileIndex {
    /// `chunk_index`.
    pub chunk: u64,
    /// `file_index`.
    pub file: u64,
}

impl FileIndex {
    /// The file's path under the dataset's root.
    pub fn path(self, root: &Path, dir: &str) -> PathBuf {
        root.join(format!(
            "{dir}/chunk-{:03}/file-{:03}.parquet",
            self.chunk, self.file
        ))
    }

    fn next(self) -> FileIndex {
        if self.file + 1 == CHUNKS_SIZE {
            FileIndex {
                chunk: self.chunk + 1,
                file: 0,
            }
        } else {
            FileIndex {
                chunk: self.chunk,
                file: self.file + 1,
            }
        }
    }
}

/// The image struct of `datasets`' `Image` feature.
fn image_fields() -> Fields {
    Fields::from(vec![
        Field::new("bytes", DataType::Binary, true),
        Field::new("path", DataType::Utf8, true),
    ])
}

fn vector_type() -> DataType {
    DataType::FixedSizeList(Arc::new(Field::new("item", DataType::Float32, true)), 8)
}

/// The data files' Arrow schema, carrying the `huggingface` metadata.
fn schema() -> SchemaRef {
    let mut fields = vec![
        Field::new("observation.state", vector_type(), true),
        Field::new("action", vector_type(), true),
        Field::new(CAMERA, DataType::Struct(image_fields()), true),
    ];
    for (name, dtype) in SCALARS {
        let dtype = match dtype {
            "float32" => DataType::Float32,
            _ => DataType::Int64,
        };
        fields.push(Field::new(name, dtype, true));
    }
    let metadata = HashMap::from([("huggingface".to_string(), huggingface_metadata())]);
    Arc::new(Schema::new_with_metadata(fields, metadata))
}

/// The `huggingface` metadata `datasets` reads a file's features from.
pub fn huggingface_metadata() -> String {
    let vector = serde_json::json!({
        "feature": {"dtype": "float32", "_type": "Value"},
        "length": 8,
        "_type": "Sequence",
    });
    let mut features = serde_json::Map::new();
    features.insert("observation.state".into(), vector.clone());
    features.insert("action".into(), vector);
    features.insert(CAMERA.into(), serde_json::json!({"_type": "Image"}));
    for (name, dtype) in SCALARS {
        features.insert(
            name.into(),
            serde_json::json!({"dtype": dtype, "_type": "Value"}),
        );
    }
    serde_json::json!({"info": {"features": features}}).to_string()
}

/// Snappy, the file's key-value `metadata` (also in the Arrow schema the file embeds, where
/// pyarrow reads a schema's metadata from), and neither a dictionary nor statistics for
/// the frames' bytes (each frame is distinct, and its min/max would copy it).
pub fn properties(metadata: Vec<KeyValue>) -> WriterProperties {
    let frames = ColumnPath::new(vec![CAMERA.to_string(), "bytes".to_string()]);
    WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .set_max_row_group_row_count(Some(ROW_GROUP_ROWS))
        .set_key_value_metadata(Some(metadata))
        .set_column_dictionary_enabled(frames.clone(), false)
        .set_column_statistics_enabled(frames, EnabledStatistics::None)
        .build()
}

/// The rows of the row group being built.
#[derive(Default)]
struct Batch {
    state: Float32Builder,
    action: Float32Builder,
    bytes: BinaryBuilder,
    paths: StringBuilder,
    timestamp: Float32Builder,
    frame_index: Int64Builder,
    episode_index: Int64Builder,
    index: Int64Builder,
    task_index: Int64Builder,
    rows: usize,
    frame_bytes: usize,
}

impl Batch {
    fn push(&mut self, row: &Row<'_>) {
        self.state.append_slice(&row.state);
        self.action.append_slice(&row.action);
        self.bytes.append_value(row.frame);
        self.paths.append_value(&row.path);
        self.timestamp.append_value(row.timestamp);
        self.frame_index.append_value(row.frame_index);
        self.episode_index.append_value(row.episode_index);
        self.index.append_value(row.index);
        self.task_index.append_value(0);
        self.rows += 1;
        self.frame_bytes += row.frame.len();
    }

    /// The rows as a record batch of `schema`; the builders are emptied.
    fn finish(&mut self, schema: &SchemaRef) -> Result<RecordBatch, LerobotError> {
        let vector = |values: &mut Float32Builder| -> Result<ArrayRef, LerobotError> {
            let item = Arc::new(Field::new("item", DataType::Float32, true));
            let values = Arc::new(values.finish());
            Ok(Arc::new(FixedSizeListArray::try_new(
                item, 8, values, None,
            )?))
        };
        let image = StructArray::try_new(
            image_fields(),
            vec![Arc::new(self.bytes.finish()), Arc::new(self.paths.finish())],
            None,
        )?;
        let columns: Vec<ArrayRef> = vec![
            vector(&mut self.state)?,
            vector(&mut self.action)?,
            Arc::new(image),
            Arc::new(self.timestamp.finish()),
            Arc::new(self.frame_index.finish()),
            Arc::new(self.episode_index.finish()),
            Arc::new(self.index.finish()),
            Arc::new(self.task_index.finish()),
        ];
        self.rows = 0;
        self.frame_bytes = 0;
        Ok(RecordBatch::try_new(schema.clone(), columns)?)
    }
}

/// The data files being written under a dataset's root.
pub struct DataFiles {
    root: PathBuf,
    schema: SchemaRef,
    writer: Option<ArrowWriter<File>>,
    at: FileIndex,
    /// Frame bytes (and a little per row) in the open file.
    file_bytes: u64,
    batch: Batch,
    files: u64,
}

impl DataFiles {
    /// Data files under `root`, none written yet.
    pub fn new(root: &Path) -> DataFiles {
        DataFiles {
            root: root.to_path_buf(),
            schema: schema(),
            writer: None,
            at: FileIndex { chunk: 0, file: 0 },
            file_bytes: 0,
            batch: Batch::default(),
            files: 0,
        }
    }

    /// Starts an episode: in the open file, or in a new one when there is none or the open
    /// one is full. Where the episode's rows go.
    pub fn start_episode(&mut self) -> Result<FileIndex, LerobotError> {
        if self.writer.is_some() && self.file_bytes >= DATA_FILE_BYTES {
            self.close_file()?;
            self.at = self.at.next();
        }
        if self.writer.is_none() {
            let path = self.at.path(&self.root, "data");
            let file = super::create_file(&path)?;
            let metadata = vec![KeyValue::new("huggingface".into(), huggingface_metadata())];
            let props = properties(metadata);
            self.writer = Some(ArrowWriter::try_new(
                file,
                self.schema.clone(),
                Some(props),
            )?);
            self.file_bytes = 0;
            self.files += 1;
        }
        Ok(self.at)
    }

    /// Adds a row to the episode; a full row group is written.
    pub fn push(&mut self, row: &Row<'_>) -> Result<(), LerobotError> {
        self.batch.push(row);
        self.file_bytes += row.frame.len() as u64 + 80;
        if self.batch.rows >= ROW_GROUP_ROWS || self.batch.frame_bytes >= ROW_GROUP_BYTES {
            self.write_row_group()?;
        }
        Ok(())
    }

    /// Ends the episode, and with it its last row group.
    pub fn end_episode(&mut self) -> Result<(), LerobotError> {
        self.write_row_group()
    }

    /// Closes the last file: how many files were written.
    pub fn finish(mut self) -> Result<u64, LerobotError> {
        self.write_row_group()?;
        self.close_file()?;
        Ok(self.files)
    }

    fn write_row_group(&mut self) -> Result<(), LerobotError> {
        if self.batch.rows == 0 {
            return Ok(());
        }
        let batch = self.batch.finish(&self.schema)?;
        let writer = self.writer.as_mut().expect("an episode was started");
        writer.write(&batch)?;
        writer.flush()?;
        Ok(())
    }

    fn close_file(&mut self) -> Result<(), LerobotError> {
        if let Some(writer) = self.writer.take() {
            writer.close()?;
        }
        Ok(())
    }
}
