//! An MCAP file read through its summary and chunk indexes (the `mcap` crate's indexed
//! reader): its channels, then the messages of chosen topics in log-time order.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;
use std::sync::Arc;

use mcap::records::MessageHeader;
use mcap::sans_io::indexed_reader::{IndexedReadEvent, IndexedReader, IndexedReaderOptions};
use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
use mcap::{Channel, Summary};

use super::BagError;

/// The largest chunk the importer decompresses (a chunk index states its size; an untrusted
/// file could claim any).
pub const MAX_CHUNK_BYTES: u64 = 256 << 20;
/// The largest record of the summary section read.
const MAX_SUMMARY_RECORD: usize = 64 << 20;

/// An open MCAP file and its summary.
pub struct McapFile {
    file: File,
    summary: Summary,
}

impl McapFile {
    /// Opens `path` and reads its summary; a file without one (an unfinished recording) or
    /// with an oversized chunk is refused.
    pub fn open(path: &Path) -> Result<Self, BagError> {
        let io = |source| BagError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut file = File::open(path).map_err(io)?;
        let size = file.metadata().map_err(io)?.len();
        let options = SummaryReaderOptions::default()
            .with_file_size(size)
            .with_record_length_limit(MAX_SUMMARY_RECORD);
        let mut reader = SummaryReader::new_with_options(options);
        while let Some(event) = reader.next_event() {
            match event? {
                SummaryReadEvent::ReadRequest(need) => {
                    let n = file.read(reader.insert(need)).map_err(io)?;
                    reader.notify_read(n);
                }
                SummaryReadEvent::SeekRequest(to) => {
                    let at = file.seek(to).map_err(io)?;
                    reader.notify_seeked(at);
                }
            }
        }
        let summary = reader.finish().ok_or(BagError::NoSummary)?;
        if summary.chunk_indexes.is_empty()
            && summary.stats.as_ref().is_some_and(|s| s.message_count > 0)
        {
            return Err(BagError::NoSummary);
        }
        if let Some(c) = summary
            .chunk_indexes
            .iter()
            .find(|c| c.uncompressed_size > MAX_CHUNK_BYTES || c.compressed_size > MAX_CHUNK_BYTES)
        {
            return Err(BagError::ChunkTooLarge {
                bytes: c.uncompressed_size.max(c.compressed_size),
            });
        }
        Ok(McapFile { file, summary })
    }

    /// Every channel, by id.
    pub fn channels(&self) -> impl Iterator<Item = &Arc<Channel<'static>>> {
        self.summary.channels.values()
    }

    /// How many messages channel `id` has, if the file's statistics say.
    pub fn message_count(&self, id: u16) -> Option<u64> {
        let stats = self.summary.stats.as_ref()?;
        Some(stats.channel_message_counts.get(&id).copied().unwrap_or(0))
    }

    /// Calls `on_message` with each message of `topics`, in log-time order.
    pub fn for_each(
        &mut self,
        topics: &[&str],
        mut on_message: impl FnMut(&Channel<'static>, &MessageHeader, &[u8]) -> Result<(), BagError>,
    ) -> Result<(), BagError> {
        let options = IndexedReaderOptions::new()
            .include_topics(topics.iter().map(|t| t.to_string()))
            .with_record_length_limit(MAX_CHUNK_BYTES as usize);
        let mut reader = IndexedReader::new_with_options(&self.summary, options)?;
        let mut buffer = Vec::new();
        while let Some(event) = reader.next_event() {
            match event? {
                IndexedReadEvent::ReadChunkRequest { offset, length } => {
                    let io = |source| BagError::Read { offset, source };
                    self.file.seek(SeekFrom::Start(offset)).map_err(io)?;
                    buffer.resize(length, 0);
                    self.file.read_exact(&mut buffer).map_err(io)?;
                    reader.insert_chunk_record_data(offset, &buffer)?;
                }
                IndexedReadEvent::Message { header, data } => {
                    let channel = self
                        .summary
                        .channels
                        .get(&header.channel_id)
                        .ok_or(BagError::UnknownChannel(header.channel_id))?;
                    on_message(channel, &header, data)?;
                }
            }
        }
        Ok(())
    }
}
