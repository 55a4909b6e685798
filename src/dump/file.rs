//! MCAP files with the ROS 2 profile: what rosbag2 (storage `mcap`)
//! writes and Foxglove reads. Messages are CDR (`cdr` encoding) with
//! `ros2msg` schemas; JSON channels (`json` + `jsonschema`) are used for our
//! own decision log records.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

/// The QoS rosbag2 records for a reliable, volatile, keep-all publisher
/// (`offered_qos_profiles` channel metadata, YAML, as the ROS 2 profile asks).
pub const OFFERED_QOS_PROFILES: &str = "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  \
deadline:\n    sec: 2147483647\n    nsec: 4294967295\n  lifespan:\n    sec: 2147483647\n    nsec: 4294967295\n  \
liveliness: 1\n  liveliness_lease_duration:\n    sec: 2147483647\n    nsec: 4294967295\n  \
avoid_ros_namespace_conventions: false";

/// A dump or log that cannot be written or read, naming the file and,
/// for a message, the topic, its index in the file and the byte offset.
#[derive(Debug, thiserror::Error)]
pub enum DumpError {
    #[error("{file}: {source}")]
    Io {
        file: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: not a readable MCAP file: {message}")]
    Format { file: PathBuf, message: String },
    #[error("{file}: truncated after message {messages} (a recorder that did not finish?): {message}")]
    Truncated { file: PathBuf, messages: u64, message: String },
    #[error("{file}: topic {topic}: {message}")]
    Channel { file: PathBuf, topic: String, message: String },
    #[error("{file}: topic {topic}, message {index}: {message}")]
    Message { file: PathBuf, topic: String, index: u64, message: String },
    #[error("{file}: no messages on topic {topic}")]
    MissingTopic { file: PathBuf, topic: String },
}

/// How a channel's messages are encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Encoding {
    /// ROS 2: `cdr` messages, `ros2msg` schema.
    Ros2,
    /// JSON messages with a JSON schema (Foxglove's well-known encoding).
    Json,
}

/// Writes an MCAP file: lz4-compressed chunks, flushed once the messages'
/// log time has advanced by `flush_every`, so that a killed writer loses at
/// most that much data. Log time, not the wall clock, decides, so the same
/// messages always give the same bytes however fast they are written (live,
/// log time follows the wall clock anyway).
pub struct DumpWriter {
    path: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    channels: BTreeMap<String, u16>,
    sequence: BTreeMap<u16, u32>,
    flush_every: Duration,
    /// Log time of the first message after the last flush.
    chunk_start_ns: Option<u64>,
}

impl DumpWriter {
    /// Creates `path` (truncating it). `profile` is `ros2` for dumps.
    pub fn create(path: &Path, flush_every: Duration) -> Result<Self, DumpError> {
        let file = File::create(path).map_err(|source| DumpError::Io { file: path.to_path_buf(), source })?;
        let writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("handover ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Lz4))
            // Small chunks: each is a unit that survives a crash.
            .chunk_size(Some(1 << 20))
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(|e| mcap_err(path, e))?;
        Ok(DumpWriter {
            path: path.to_path_buf(),
            writer: Some(writer),
            channels: BTreeMap::new(),
            sequence: BTreeMap::new(),
            flush_every,
            chunk_start_ns: None,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Registers (once) the channel of `topic`; later calls return its id.
    pub fn channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: &str,
        encoding: Encoding,
    ) -> Result<u16, DumpError> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let path = self.path.clone();
        let w = self.writer_mut()?;
        let (schema_encoding, message_encoding) = match encoding {
            Encoding::Ros2 => ("ros2msg", "cdr"),
            Encoding::Json => ("jsonschema", "json"),
        };
        let schema_id =
            w.add_schema(schema_name, schema_encoding, schema.as_bytes()).map_err(|e| mcap_err(&path, e))?;
        let mut metadata = BTreeMap::new();
        if encoding == Encoding::Ros2 {
            metadata.insert("offered_qos_profiles".to_string(), OFFERED_QOS_PROFILES.to_string());
        }
        let id =
            w.add_channel(schema_id, topic, message_encoding, &metadata).map_err(|e| mcap_err(&path, e))?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    /// Writes one message on a registered channel.
    pub fn write(&mut self, channel: u16, log_time_ns: u64, data: &[u8]) -> Result<(), DumpError> {
        let seq = self.sequence.entry(channel).or_insert(0);
        *seq = seq.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: *seq,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        let path = self.path.clone();
        let start = *self.chunk_start_ns.get_or_insert(log_time_ns);
        let due = log_time_ns.saturating_sub(start) >= self.flush_every.as_nanos() as u64;
        let w = self.writer_mut()?;
        w.write_to_known_channel(&header, data).map_err(|e| mcap_err(&path, e))?;
        if due {
            self.flush()?;
        }
        Ok(())
    }

    /// Closes the current chunk and pushes it to the file.
    pub fn flush(&mut self) -> Result<(), DumpError> {
        let path = self.path.clone();
        self.writer_mut()?.flush().map_err(|e| mcap_err(&path, e))?;
        self.chunk_start_ns = None;
        Ok(())
    }

    /// Writes the summary and footer. Without it the file still reads back
    /// up to the last flushed chunk.
    pub fn finish(mut self) -> Result<(), DumpError> {
        self.finish_inner()
    }

    fn finish_inner(&mut self) -> Result<(), DumpError> {
        let path = self.path.clone();
        if let Some(mut w) = self.writer.take() {
            w.finish().map_err(|e| mcap_err(&path, e))?;
            let mut inner = w.into_inner();
            std::io::Write::flush(&mut inner).map_err(|source| DumpError::Io { file: path, source })?;
        }
        Ok(())
    }

    fn writer_mut(&mut self) -> Result<&mut mcap::Writer<BufWriter<File>>, DumpError> {
        let path = self.path.clone();
        self.writer
            .as_mut()
            .ok_or_else(|| DumpError::Format { file: path, message: "writer already finished".into() })
    }
}

impl Drop for DumpWriter {
    fn drop(&mut self) {
        if self.writer.is_some() {
            if let Err(e) = self.finish_inner() {
                tracing::error!("{e}");
            }
        }
    }
}

fn mcap_err(path: &Path, e: mcap::McapError) -> DumpError {
    match e {
        mcap::McapError::Io(source) => DumpError::Io { file: path.to_path_buf(), source },
        other => DumpError::Format { file: path.to_path_buf(), message: other.to_string() },
    }
}

/// One message read from a dump, with its channel.
pub struct DumpMessage {
    pub channel: Arc<mcap::Channel<'static>>,
    /// Index of the message in the file (0-based, all topics).
    pub index: u64,
    pub log_time_ns: u64,
    pub data: Cow<'static, [u8]>,
}

impl DumpMessage {
    pub fn topic(&self) -> &str {
        &self.channel.topic
    }
}

/// A dump opened for reading (memory-mapped: large camera dumps are not
/// loaded into memory).
pub struct DumpReader {
    path: PathBuf,
    map: memmap2::Mmap,
}

impl DumpReader {
    pub fn open(path: &Path) -> Result<Self, DumpError> {
        let file = File::open(path).map_err(|source| DumpError::Io { file: path.to_path_buf(), source })?;
        // SAFETY: the map is read-only and private to this process; a file
        // changed underneath by another process could show torn bytes, which
        // the MCAP and CDR parsers reject like any other malformed input.
        let map = unsafe { memmap2::Mmap::map(&file) }
            .map_err(|source| DumpError::Io { file: path.to_path_buf(), source })?;
        Ok(DumpReader { path: path.to_path_buf(), map })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The messages in file order. A truncated tail ends the stream with
    /// [`DumpError::Truncated`] after every complete chunk was delivered,
    /// and so does a file that stops at a record's boundary without the
    /// closing magic (a recorder killed just after a flush): the stream
    /// alone would end there as if the file were whole.
    pub fn messages(&self) -> Result<Messages<'_>, DumpError> {
        let stream =
            mcap::MessageStream::new_with_options(&self.map, mcap::read::Options::IgnoreEndMagic.into())
                .map_err(|e| DumpError::Format { file: self.path.clone(), message: e.to_string() })?;
        let finished = self.map.len() >= 2 * mcap::MAGIC.len() && self.map.ends_with(mcap::MAGIC);
        Ok(Messages { path: &self.path, stream, index: 0, done: false, finished })
    }

    /// The profile in the file's header (`ros2` for ROS 2 dumps).
    pub fn profile(&self) -> Result<String, DumpError> {
        let mut reader = mcap::read::LinearReader::new(&self.map)
            .map_err(|e| DumpError::Format { file: self.path.clone(), message: e.to_string() })?;
        match reader.next() {
            Some(Ok(mcap::records::Record::Header(h))) => Ok(h.profile),
            _ => Err(DumpError::Format { file: self.path.clone(), message: "no header record".into() }),
        }
    }
}

/// Iterator over a dump's messages.
pub struct Messages<'a> {
    path: &'a Path,
    stream: mcap::MessageStream<'a>,
    index: u64,
    done: bool,
    /// The file ends with MCAP's closing magic.
    finished: bool,
}

impl Iterator for Messages<'_> {
    type Item = Result<DumpMessage, DumpError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        let Some(next) = self.stream.next() else {
            self.done = true;
            return (!self.finished).then(|| {
                Err(DumpError::Truncated {
                    file: self.path.to_path_buf(),
                    messages: self.index,
                    message: "the file ends without MCAP's closing magic".into(),
                })
            });
        };
        match next {
            Ok(m) => {
                let index = self.index;
                self.index += 1;
                Some(Ok(DumpMessage { channel: m.channel, index, log_time_ns: m.log_time, data: m.data }))
            }
            Err(e) => {
                self.done = true;
                let message = e.to_string();
                let truncated = matches!(e, mcap::McapError::UnexpectedEof | mcap::McapError::UnexpectedEoc);
                Some(Err(if truncated {
                    DumpError::Truncated { file: self.path.to_path_buf(), messages: self.index, message }
                } else {
                    DumpError::Format {
                        file: self.path.to_path_buf(),
                        message: format!("after message {}: {message}", self.index),
                    }
                }))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const STRING_SCHEMA: &str = "string data";

    #[test]
    fn written_messages_read_back_in_order_with_ros2_profile() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.mcap");
        let mut w = DumpWriter::create(&path, Duration::from_secs(1)).unwrap();
        let a = w.channel("/a", "std_msgs/msg/String", STRING_SCHEMA, Encoding::Ros2).unwrap();
        let b = w.channel("/b", "x", "{}", Encoding::Json).unwrap();
        assert_eq!(w.channel("/a", "std_msgs/msg/String", STRING_SCHEMA, Encoding::Ros2).unwrap(), a);
        for i in 0..100u64 {
            w.write(if i % 2 == 0 { a } else { b }, 1000 + i, &i.to_le_bytes()).unwrap();
        }
        w.finish().unwrap();
        let r = DumpReader::open(&path).unwrap();
        assert_eq!(r.profile().unwrap(), "ros2");
        let msgs: Vec<DumpMessage> = r.messages().unwrap().map(|m| m.unwrap()).collect();
        assert_eq!(msgs.len(), 100);
        for (i, m) in msgs.iter().enumerate() {
            assert_eq!(m.index, i as u64);
            assert_eq!(m.log_time_ns, 1000 + i as u64);
            assert_eq!(&m.data[..], &(i as u64).to_le_bytes());
            let (topic, enc) = if i % 2 == 0 { ("/a", "cdr") } else { ("/b", "json") };
            assert_eq!((m.topic(), m.channel.message_encoding.as_str()), (topic, enc));
        }
        let qos = &msgs[0].channel.metadata["offered_qos_profiles"];
        assert!(qos.starts_with("- history: 3"));
        assert_eq!(msgs[0].channel.schema.as_ref().unwrap().encoding, "ros2msg");
    }

    #[test]
    fn truncated_file_reads_up_to_the_last_flushed_chunk() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.mcap");
        let mut w = DumpWriter::create(&path, Duration::from_secs(3600)).unwrap();
        let a = w.channel("/a", "std_msgs/msg/String", STRING_SCHEMA, Encoding::Ros2).unwrap();
        for i in 0..10u64 {
            w.write(a, i, &[i as u8; 100]).unwrap();
        }
        w.flush().unwrap();
        let flushed = std::fs::metadata(&path).unwrap().len();
        for i in 10..20u64 {
            w.write(a, i, &[i as u8; 100]).unwrap();
        }
        w.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        // Cut inside the second chunk, and right after the first (a kill
        // just after the flush: every record whole, no closing magic).
        for cut in [flushed as usize + 40, flushed as usize] {
            std::fs::write(&path, &bytes[..cut]).unwrap();
            let r = DumpReader::open(&path).unwrap();
            let mut ok = 0;
            let mut end = None;
            for m in r.messages().unwrap() {
                match m {
                    Ok(_) => ok += 1,
                    Err(e) => end = Some(e),
                }
            }
            assert_eq!(ok, 10, "cut at {cut}");
            let e = end.expect("the cut is reported");
            assert!(matches!(e, DumpError::Truncated { messages: 10, .. }), "cut at {cut}: {e}");
            assert!(e.to_string().contains("t.mcap"), "{e}");
        }
        // The whole file ends cleanly.
        std::fs::write(&path, &bytes).unwrap();
        let all: Result<Vec<_>, _> = DumpReader::open(&path).unwrap().messages().unwrap().collect();
        assert_eq!(all.unwrap().len(), 20);
    }

    #[test]
    fn garbage_is_a_format_error_not_a_panic() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("g.mcap");
        std::fs::write(&path, b"this is not an mcap file at all").unwrap();
        let r = DumpReader::open(&path).unwrap();
        let err = match r.messages() {
            Err(e) => e,
            Ok(mut m) => m.next().unwrap().err().unwrap(),
        };
        assert!(err.to_string().contains("g.mcap"), "{err}");
        assert!(DumpReader::open(&dir.path().join("missing.mcap")).is_err());
    }
}
