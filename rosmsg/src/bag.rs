//! MCAP files of the ROS 2 profile, written and read through Foxglove's `mcap` crate.
//!
//! Written ([`BagWriter`]): header profile `ros2`; each ROS topic a channel with a `ros2msg`
//! schema (the type's `.msg` text, [`Definition`]) and `cdr` messages, with the channel
//! metadata rosbag2's MCAP reader takes the topic's QoS and type hash from
//! (`offered_qos_profiles`, `topic_type_hash`); octotwin's own messages as `json` channels
//! with their JSON Schema (`jsonschema`). Chunked and zstd-compressed, with message and chunk
//! indexes and a summary. Every chunk is finished and flushed at least every
//! [`FLUSH_EVERY`], so a recorder that is killed leaves a file whose finished chunks a
//! linear reader still reads ([`read_topic`] does); a failed write is an error naming the
//! file.
//!
//! Read ([`read_topic`]): the messages of one topic decoded as their ROS type, in file
//! order; undecodable ones are counted, a file cut short (no footer) is read up to its last
//! whole record and says so.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;

use crate::msgs::{Definition, RosMessage};

/// The longest a finished message waits before its chunk is written out.
pub const FLUSH_EVERY: Duration = Duration::from_secs(1);

/// The uncompressed size at which a chunk is finished (mcap's default, 1 MiB).
const CHUNK_SIZE: u64 = 1 << 20;

/// The QoS a topic is offered with, as rosbag2 records it per channel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TopicQos {
    /// History depth (KEEP_LAST).
    pub depth: u32,
    /// TRANSIENT_LOCAL durability (a late subscriber gets the last messages), else VOLATILE.
    pub transient_local: bool,
}

impl TopicQos {
    /// rosbag2's `offered_qos_profiles` YAML (Jazzy): one RELIABLE KEEP_LAST profile, with
    /// infinite deadline, lifespan and lease (rmw's "unspecified" duration).
    pub fn offered_qos_profiles(&self) -> String {
        let infinite = "\n    sec: 2147483647\n    nsec: 4294967295";
        format!(
            "- history: keep_last\n  depth: {}\n  reliability: reliable\n  durability: {}\n  \
             deadline:{infinite}\n  lifespan:{infinite}\n  liveliness: automatic\n  \
             liveliness_lease_duration:{infinite}\n  avoid_ros_namespace_conventions: false\n",
            self.depth,
            if self.transient_local {
                "transient_local"
            } else {
                "volatile"
            }
        )
    }
}

/// A channel of a [`BagWriter`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Channel(u16);

/// An MCAP file being written (see the module docs).
pub struct BagWriter {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    sequence: u32,
    flushed: Instant,
}

impl BagWriter {
    /// Creates (or truncates) `path` and writes the header and the `rosbag2` metadata
    /// record (`ROS_DISTRO`).
    pub fn create(path: &Path) -> anyhow::Result<BagWriter> {
        let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let options = mcap::WriteOptions::new()
            .profile("ros2")
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(CHUNK_SIZE))
            // Compressed on the writing thread: no helper threads beside the cell's loops.
            .compression_threads(0);
        let writer = options
            .create(BufWriter::new(file))
            .with_context(|| format!("writing {}", path.display()))?;
        let mut bag = BagWriter {
            path: path.to_path_buf(),
            writer,
            sequence: 0,
            flushed: Instant::now(),
        };
        let distro = BTreeMap::from([("ROS_DISTRO".to_string(), "jazzy".to_string())]);
        let metadata = mcap::records::Metadata {
            name: "rosbag2".into(),
            metadata: distro,
        };
        let result = bag.writer.write_metadata(&metadata);
        bag.check(result)?;
        Ok(bag)
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn check<T>(&self, result: mcap::McapResult<T>) -> anyhow::Result<T> {
        result.with_context(|| format!("writing {}", self.path.display()))
    }

    /// A channel of ROS type `T` on `topic` (absolute, e.g. `/joint_states`).
    pub fn ros_channel<T: Definition>(
        &mut self,
        topic: &str,
        qos: TopicQos,
    ) -> anyhow::Result<Channel> {
        let schema = T::schema_text();
        // Named by the full type name, as rosbag2 names them (its reader takes the topic's
        // type from it).
        let result = self
            .writer
            .add_schema(T::TYPE_NAME, "ros2msg", schema.as_bytes());
        let schema = self.check(result)?;
        let metadata = BTreeMap::from([
            ("offered_qos_profiles".into(), qos.offered_qos_profiles()),
            ("topic_type_hash".into(), T::TYPE_HASH.into()),
        ]);
        let result = self.writer.add_channel(schema, topic, "cdr", &metadata);
        self.check(result).map(Channel)
    }

    /// A channel of JSON messages on `topic`, validated by the JSON Schema `schema` named
    /// `name`.
    pub fn json_channel(
        &mut self,
        topic: &str,
        name: &str,
        schema: &serde_json::Value,
    ) -> anyhow::Result<Channel> {
        let text = schema.to_string();
        let result = self.writer.add_schema(name, "jsonschema", text.as_bytes());
        let schema = self.check(result)?;
        let result = self
            .writer
            .add_channel(schema, topic, "json", &BTreeMap::new());
        self.check(result).map(Channel)
    }

    /// Writes `data` on `channel` at `time_ns` (ns since the UNIX epoch, the recorder's
    /// receive time, as rosbag2 logs); finishes the chunk if the last flush is
    /// [`FLUSH_EVERY`] ago.
    pub fn write(&mut self, channel: Channel, time_ns: u64, data: &[u8]) -> anyhow::Result<()> {
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: channel.0,
            sequence: self.sequence,
            log_time: time_ns,
            publish_time: time_ns,
        };
        let result = self.writer.write_to_known_channel(&header, data);
        self.check(result)?;
        if self.flushed.elapsed() >= FLUSH_EVERY {
            let result = self.writer.flush();
            self.check(result)?;
            self.flushed = Instant::now();
        }
        Ok(())
    }

    /// Writes a ROS message as CDR (see [`BagWriter::write`]).
    pub fn write_ros<T: RosMessage>(
        &mut self,
        channel: Channel,
        time_ns: u64,
        msg: &T,
    ) -> anyhow::Result<()> {
        self.write(channel, time_ns, &msg.to_cdr())
    }

    /// Finishes the last chunk, writes the summary (schemas, channels, statistics, chunk
    /// indexes) and the footer, and syncs the file to disk.
    pub fn finish(mut self) -> anyhow::Result<()> {
        let result = self.writer.finish().map(|_| ());
        self.check(result)?;
        let file = self
            .writer
            .into_inner()
            .into_inner()
            .map_err(|e| e.into_error())
            .and_then(|f| f.sync_all().map(|_| f));
        file.map(|_| ())
            .with_context(|| format!("writing {}", self.path.display()))
    }
}

/// The messages of one topic read from an MCAP file.
#[derive(Clone, Debug, PartialEq)]
pub struct TopicRead<T> {
    /// Each message's log time (ns) and the message, in file order.
    pub messages: Vec<(u64, T)>,
    /// Messages on the topic that did not decode as `T` (or had another encoding), counted.
    pub undecodable: usize,
    /// Why reading stopped before the end of the file (cut short, or a damaged record):
    /// the messages before it are kept.
    pub truncated: Option<String>,
}

/// Reads every message on `topic` from the MCAP file at `path` as ROS type `T` (`cdr`
/// encoding). A file that is not MCAP at all, or that has no channel on `topic`, is an
/// error naming it; damage after the first records is reported in
/// [`TopicRead::truncated`].
pub fn read_topic<T: RosMessage>(path: &Path, topic: &str) -> anyhow::Result<TopicRead<T>> {
    read_topic_with(path, topic, |encoding, data| {
        (encoding == "cdr")
            .then(|| T::from_cdr(data).ok())
            .flatten()
    })
}

/// Reads every message on `topic` as [`read_topic`] does, decoding each with `decode`
/// (given the channel's message encoding and the payload; `None`: undecodable).
pub fn read_topic_with<T>(
    path: &Path,
    topic: &str,
    decode: impl Fn(&str, &[u8]) -> Option<T>,
) -> anyhow::Result<TopicRead<T>> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let stream = mcap::MessageStream::new(&bytes)
        .with_context(|| format!("{}: not an MCAP file", path.display()))?;
    let mut read = TopicRead {
        messages: Vec::new(),
        undecodable: 0,
        truncated: None,
    };
    let mut seen = false;
    for message in stream {
        let message = match message {
            Ok(m) => m,
            Err(e) => {
                read.truncated = Some(e.to_string());
                break;
            }
        };
        if message.channel.topic != topic {
            continue;
        }
        seen = true;
        match decode(&message.channel.message_encoding, &message.data) {
            Some(msg) => read.messages.push((message.log_time, msg)),
            None => read.undecodable += 1,
        }
    }
    if !seen {
        let why = read
            .truncated
            .as_ref()
            .map(|t| format!(" (the file is damaged: {t})"))
            .unwrap_or_default();
        anyhow::bail!("{}: no messages on {topic}{why}", path.display());
    }
    Ok(read)
}

/// What each topic of the MCAP file at `path` holds: its messages and their payload bytes
/// (before compression), largest first.
pub fn topic_sizes(path: &Path) -> anyhow::Result<Vec<(String, u64, u64)>> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let stream = mcap::MessageStream::new(&bytes)
        .with_context(|| format!("{}: not an MCAP file", path.display()))?;
    let mut sizes: BTreeMap<String, (u64, u64)> = BTreeMap::new();
    for message in stream {
        let message = message.with_context(|| format!("reading {}", path.display()))?;
        let entry = sizes.entry(message.channel.topic.clone()).or_default();
        entry.0 += 1;
        entry.1 += message.data.len() as u64;
    }
    let mut sizes: Vec<_> = sizes.into_iter().map(|(t, (n, b))| (t, n, b)).collect();
    sizes.sort_by_key(|(_, _, b)| std::cmp::Reverse(*b));
    Ok(sizes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::{Header, JointState, StringMsg, Time};

    fn state(k: u32) -> JointState {
        JointState {
            header: Header {
                stamp: Time {
                    sec: 0,
                    nanosec: k * 1_000_000,
                },
                frame_id: String::new(),
            },
            name: vec!["a".into(), "b".into()],
            position: vec![f64::from(k), -f64::from(k)],
            velocity: vec![0.5; 2],
            effort: vec![1.0; 2],
        }
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("octotwin-rosmsg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    #[test]
    fn a_written_bag_reads_back_and_a_cut_one_up_to_its_last_whole_record() {
        let path = scratch("round.mcap");
        let mut bag = BagWriter::create(&path).unwrap();
        let qos = TopicQos {
            depth: 10,
            transient_local: false,
        };
        let js = bag.ros_channel::<JointState>("/joint_states", qos).unwrap();
        let text = bag.ros_channel::<StringMsg>("/other", qos).unwrap();
        for k in 0..500 {
            bag.write_ros(js, u64::from(k), &state(k)).unwrap();
            bag.write(text, u64::from(k), b"\x00\x01\x00\x00\xff")
                .unwrap();
        }
        bag.finish().unwrap();
        let read = read_topic::<JointState>(&path, "/joint_states").unwrap();
        assert_eq!(read.messages.len(), 500);
        let sizes = topic_sizes(&path).unwrap();
        let cdr = state(321).to_cdr().len() as u64;
        assert_eq!(sizes[0], ("/joint_states".into(), 500, 500 * cdr));
        assert_eq!(sizes[1], ("/other".into(), 500, 2500));
        assert_eq!(read.messages[321], (321, state(321)));
        assert_eq!((read.undecodable, read.truncated.as_ref()), (0, None));
        // The other topic's payloads are not strings: counted, not fatal.
        let other = read_topic::<StringMsg>(&path, "/other").unwrap();
        assert_eq!((other.messages.len(), other.undecodable), (0, 500));
        assert!(read_topic::<JointState>(&path, "/nothing").is_err());

        // Cut in the summary, then inside the only chunk.
        let bytes = std::fs::read(&path).unwrap();
        let cut = scratch("cut.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() - 40]).unwrap();
        let read = read_topic::<JointState>(&cut, "/joint_states").unwrap();
        assert_eq!(read.messages.len(), 500);
        assert!(read.truncated.is_some());
        std::fs::write(&cut, &bytes[..bytes.len() / 3]).unwrap();
        let err = read_topic::<JointState>(&cut, "/joint_states").unwrap_err();
        assert!(format!("{err:#}").contains("damaged"), "{err:#}");
        std::fs::write(&cut, b"not mcap").unwrap();
        assert!(read_topic::<JointState>(&cut, "/joint_states").is_err());
    }

    #[test]
    fn a_full_disk_is_an_error_naming_the_file() {
        let full = Path::new("/dev/full");
        if !full.exists() {
            println!("SKIPPED: no /dev/full on this host");
            return;
        }
        let err = BagWriter::create(full)
            .and_then(|mut bag| {
                let qos = TopicQos {
                    depth: 10,
                    transient_local: false,
                };
                let js = bag.ros_channel::<JointState>("/joint_states", qos)?;
                for k in 0..20_000 {
                    bag.write_ros(js, u64::from(k), &state(k))?;
                }
                bag.finish()
            })
            .unwrap_err();
        let text = format!("{err:#}");
        assert!(text.contains("/dev/full"), "{text}");
    }

    #[test]
    fn qos_profiles_are_rosbag2_yaml() {
        let yaml = TopicQos {
            depth: 1,
            transient_local: true,
        }
        .offered_qos_profiles();
        assert!(
            yaml.starts_with("- history: keep_last\n  depth: 1\n"),
            "{yaml}"
        );
        assert!(yaml.contains("  durability: transient_local\n"), "{yaml}");
        assert!(yaml.contains("  deadline:\n    sec: 2147483647\n    nsec: 4294967295\n"));
    }
}
