//! A recording read record by record from its file, through the mcap crate's
//! sans-IO [`LinearReader`]: memory is bounded by the largest record (one camera
//! image, or one chunk), not by the file, so an hour of PNG frames replays in
//! the memory of a few frames. Chunks are opened as they come, schemas and
//! channels are remembered as they are declared, and each message comes out with
//! its channel.
//!
//! A torn tail (a run killed mid-write) or a damaged record ends the stream; what
//! came before it is still delivered, and [`McapStream::truncated`] says why it
//! ended early. It only reads; it must not interpret a message's payload.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::records::{Metadata, Record};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader};

use super::ReplayError;

/// A channel as its file declared it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    pub topic: String,
    pub message_encoding: String,
    /// `(name, encoding, data)` of its schema, when it has one.
    pub schema: Option<(String, String, Vec<u8>)>,
}

/// One message with its channel.
#[derive(Debug, Clone)]
pub struct StreamMessage {
    pub channel: Arc<ChannelInfo>,
    pub log_time: u64,
    pub data: Vec<u8>,
}

/// What the stream yields: metadata records and messages, in file order.
#[derive(Debug, Clone)]
pub enum Item {
    Metadata(Metadata),
    Message(StreamMessage),
}

/// The records of one MCAP file, in file order, one at a time.
pub struct McapStream<R> {
    path: PathBuf,
    src: R,
    reader: LinearReader,
    schemas: HashMap<u16, (String, String, Vec<u8>)>,
    channels: HashMap<u16, Arc<ChannelInfo>>,
    truncated: Option<String>,
    done: bool,
}

impl McapStream<BufReader<File>> {
    /// Opens `path`: refused when it cannot be read or is not MCAP.
    pub fn open(path: &Path) -> Result<Self, ReplayError> {
        let io = |source| ReplayError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut f = File::open(path).map_err(io)?;
        let mut magic = [0u8; 8];
        let n = read_full(&mut f, &mut magic).map_err(io)?;
        if magic[..n] != mcap::MAGIC[..] {
            return Err(ReplayError::Recording {
                path: path.to_path_buf(),
                message: "not an MCAP file".into(),
            });
        }
        f.seek(SeekFrom::Start(0)).map_err(io)?;
        Ok(Self::new(path, BufReader::with_capacity(1 << 16, f)))
    }
}

/// Reads until `buf` is full or the source ends; the bytes read.
fn read_full(src: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match src.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

impl<R: Read> McapStream<R> {
    /// A stream over any byte source (named `path` in errors).
    pub fn new(path: &Path, src: R) -> Self {
        Self {
            path: path.to_path_buf(),
            src,
            reader: LinearReader::new(),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            truncated: None,
            done: false,
        }
    }

    /// Why the stream ended before the file's end magic, if it did: a torn tail
    /// or a damaged record.
    pub fn truncated(&self) -> Option<&str> {
        self.truncated.as_deref()
    }

    fn end(&mut self, why: String) -> Option<Result<Item, ReplayError>> {
        self.truncated = Some(why);
        self.done = true;
        None
    }
}

impl<R: Read> Iterator for McapStream<R> {
    type Item = Result<Item, ReplayError>;

    fn next(&mut self) -> Option<Self::Item> {
        while !self.done {
            let event = match self.reader.next_event() {
                None => {
                    self.done = true;
                    return None;
                }
                Some(Err(e)) => return self.end(e.to_string()),
                Some(Ok(e)) => e,
            };
            let (opcode, data) = match event {
                LinearReadEvent::ReadRequest(n) => {
                    let buf = self.reader.insert(n);
                    match read_full(&mut self.src, buf) {
                        Ok(got) => self.reader.notify_read(got),
                        Err(source) => {
                            self.done = true;
                            return Some(Err(ReplayError::Io {
                                path: self.path.clone(),
                                source,
                            }));
                        }
                    }
                    continue;
                }
                LinearReadEvent::Record { opcode, data } => (opcode, data),
            };
            match mcap::parse_record(opcode, data) {
                Ok(Record::Schema { header, data }) => {
                    self.schemas
                        .insert(header.id, (header.name, header.encoding, data.into_owned()));
                }
                Ok(Record::Channel(c)) => {
                    let schema = self.schemas.get(&c.schema_id).cloned();
                    self.channels.insert(
                        c.id,
                        Arc::new(ChannelInfo {
                            topic: c.topic,
                            message_encoding: c.message_encoding,
                            schema,
                        }),
                    );
                }
                Ok(Record::Message { header, data }) => {
                    let Some(channel) = self.channels.get(&header.channel_id).cloned() else {
                        let why = format!(
                            "a message at log time {} on channel {}, which the file never declared",
                            header.log_time, header.channel_id
                        );
                        return self.end(why);
                    };
                    return Some(Ok(Item::Message(StreamMessage {
                        channel,
                        log_time: header.log_time,
                        data: data.into_owned(),
                    })));
                }
                Ok(Record::Metadata(m)) => return Some(Ok(Item::Metadata(m))),
                Ok(_) => {}
                Err(e) => return self.end(e.to_string()),
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    /// A recording of `n` messages on two channels, with a metadata record.
    fn recording(n: u64) -> Vec<u8> {
        let mut out = std::io::Cursor::new(Vec::new());
        {
            let mut w = mcap::WriteOptions::new()
                .compression(None)
                .profile("")
                .create(&mut out)
                .unwrap();
            let s = w.add_schema("s", "jsonschema", b"{}").unwrap();
            let a = w.add_channel(s, "/a", "json", &BTreeMap::new()).unwrap();
            let b = w.add_channel(0, "/b", "raw", &BTreeMap::new()).unwrap();
            let mut m = BTreeMap::new();
            m.insert("vision".to_string(), "{}".to_string());
            w.write_metadata(&Metadata {
                name: "brittlestar".into(),
                metadata: m,
            })
            .unwrap();
            for i in 0..n {
                let (ch, data) = if i % 3 == 0 {
                    (b, vec![i as u8; 1000 + i as usize])
                } else {
                    (a, format!("{{\"i\":{i}}}").into_bytes())
                };
                w.write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: ch,
                        sequence: i as u32,
                        log_time: i * 10,
                        publish_time: i * 10,
                    },
                    &data,
                )
                .unwrap();
            }
            w.finish().unwrap();
        }
        out.into_inner()
    }

    /// A source that hands out at most 7 bytes a read, as a slow pipe would.
    struct Trickle<'a>(&'a [u8]);
    impl Read for Trickle<'_> {
        fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
            let n = buf.len().min(7).min(self.0.len());
            buf[..n].copy_from_slice(&self.0[..n]);
            self.0 = &self.0[n..];
            Ok(n)
        }
    }

    /// `(topic, log time, data)` of one message.
    type Seen = (String, u64, Vec<u8>);

    /// The messages, why the stream ended early, and the metadata count.
    fn messages(bytes: &[u8]) -> (Vec<Seen>, Option<String>, usize) {
        let mut s = McapStream::new(Path::new("t.mcap"), Trickle(bytes));
        let mut out = Vec::new();
        let mut metadata = 0;
        for item in s.by_ref() {
            match item.unwrap() {
                Item::Message(m) => out.push((m.channel.topic.clone(), m.log_time, m.data)),
                Item::Metadata(_) => metadata += 1,
            }
        }
        (out, s.truncated().map(str::to_string), metadata)
    }

    #[test]
    fn a_trickled_file_gives_every_message_as_the_whole_file_reader_does() {
        let bytes = recording(200);
        let (got, truncated, metadata) = messages(&bytes);
        let want: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| {
                let m = m.unwrap();
                (m.channel.topic.clone(), m.log_time, m.data.into_owned())
            })
            .collect();
        assert_eq!(got.len(), 200);
        assert_eq!(got, want);
        assert_eq!(truncated, None);
        assert_eq!(metadata, 1);
    }

    #[test]
    fn a_torn_tail_ends_the_stream_after_what_came_before_and_says_so() {
        let bytes = recording(200);
        let whole = messages(&bytes).0;
        let (got, truncated, _) = messages(&bytes[..bytes.len() * 2 / 3]);
        assert!(!got.is_empty() && got.len() < 200, "{}", got.len());
        assert_eq!(got[..], whole[..got.len()]);
        assert!(truncated.is_some());
    }

    #[test]
    fn a_file_that_is_not_mcap_is_refused_by_name() {
        let dir = std::env::temp_dir().join(format!("bs-stream-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("run.mcap");
        std::fs::write(&f, b"PK\x03\x04 a zip").unwrap();
        let e = McapStream::open(&f).err().unwrap().to_string();
        assert!(
            e.contains("run.mcap") && e.contains("not an MCAP file"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
