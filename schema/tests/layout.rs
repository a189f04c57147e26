//! Format 1.1's layout (each topic in chunks of its own) and what a damaged
//! chunk costs, both checked against the `mcap` crate's own reader of the
//! summary and messages, not against our reader alone.

// Test and bench helpers panic on purpose: a failed step is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::Path;

use cannula_schema::{Header, JointState, LogReader, LogWriter, ReadReport, Time};

const TOPICS: [&str; 3] = ["/a", "/b", "/c"];

fn joint_state(t: i64, k: i64) -> JointState {
    JointState {
        header: Header {
            stamp: Time::from_nanos(t),
            frame_id: String::new(),
        },
        name: vec!["arm1/insertion".into(), "arm1/rotation".into()],
        position: vec![k as f64 * 1e-4, -(k as f64) * 1e-3],
        ..Default::default()
    }
}

/// `seconds` of three topics at 100, 50 and 20 Hz, written by our writer.
fn our_log(dir: &Path, seconds: i64) -> std::path::PathBuf {
    let path = dir.join("layout.mcap");
    let mut w = LogWriter::create(&path, true).unwrap();
    for k in 0..seconds * 100 {
        let t = 1_000_000_000 + k * 10_000_000;
        for (i, topic) in TOPICS.iter().enumerate() {
            let every = [1, 2, 5][i];
            if k % every == 0 {
                w.write(topic, t, t, &joint_state(t, k)).unwrap();
            }
        }
    }
    w.finish().unwrap();
    path
}

/// Every message as the mcap crate reads it: (topic, log time, data).
fn mcap_messages(bytes: &[u8]) -> Vec<(String, u64, Vec<u8>)> {
    mcap::MessageStream::new(bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            (m.channel.topic.clone(), m.log_time, m.data.into_owned())
        })
        .collect()
}

fn ours(reader: &LogReader, only: Option<&str>) -> (Vec<(String, u64, Vec<u8>)>, ReadReport) {
    let mut got = Vec::new();
    let wanted = |t: &str, _: &str| only.is_none_or(|o| o == t);
    let report = reader
        .for_each_message_of(&wanted, |m| {
            got.push((m.topic.to_owned(), m.log_time_ns as u64, m.data.to_vec()))
        })
        .unwrap();
    (got, report)
}

fn by_topic(v: &[(String, u64, Vec<u8>)], topic: &str) -> Vec<(String, u64, Vec<u8>)> {
    v.iter().filter(|m| m.0 == topic).cloned().collect()
}

/// Equal message lists, said briefly when they are not (counts, first difference).
#[track_caller]
fn same(got: &[(String, u64, Vec<u8>)], want: &[(String, u64, Vec<u8>)], what: &str) {
    let first = got.iter().zip(want).position(|(a, b)| a != b);
    assert!(
        got.len() == want.len() && first.is_none(),
        "{what}: {} messages against {}; first difference at {first:?}",
        got.len(),
        want.len()
    );
}

#[test]
fn each_topic_has_chunks_of_its_own_and_a_pass_for_one_skips_the_others() {
    let dir = tempfile::tempdir().unwrap();
    let path = our_log(dir.path(), 5);
    let bytes = std::fs::read(&path).unwrap();
    // The mcap crate's reading of the summary: every chunk holds one channel,
    // and every channel has chunks.
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let mut chunks_of: BTreeMap<String, usize> = BTreeMap::new();
    for ci in &summary.chunk_indexes {
        assert_eq!(
            ci.message_index_offsets.len(),
            1,
            "a chunk holds {:?}",
            ci.message_index_offsets
        );
        let id = *ci.message_index_offsets.keys().next().unwrap();
        *chunks_of.entry(summary.channels[&id].topic.clone()).or_default() += 1;
    }
    assert_eq!(chunks_of.len(), 3, "{chunks_of:?}");
    // At least one chunk per second per topic (closed once a second).
    assert!(chunks_of.values().all(|&n| n >= 5), "{chunks_of:?}");
    let theirs = mcap_messages(&bytes);
    assert_eq!(theirs.len(), 500 + 250 + 100);

    for reader in [
        LogReader::open(&path).unwrap(),
        LogReader::from_bytes(&path, bytes.clone()).unwrap(),
    ] {
        let (all, report) = ours(&reader, None);
        assert!(report.complete && report.problem.is_none() && report.damaged.is_empty());
        assert_eq!(report.unread_chunks, 0);
        for topic in TOPICS {
            same(&by_topic(&all, topic), &by_topic(&theirs, topic), topic);
        }
        // Asked for `/b` only: the chunks of `/a` and `/c` are not read.
        let (b, report) = ours(&reader, Some("/b"));
        same(&b, &by_topic(&theirs, "/b"), "/b");
        assert_eq!(report.unread_chunks as usize, chunks_of["/a"] + chunks_of["/c"]);
        assert_eq!(report.chunks as usize, chunks_of["/b"]);
        assert!(report.complete);
        // Every topic is still named, for a message that one is missing.
        assert_eq!(report.topics.keys().map(String::as_str).collect::<Vec<_>>(), TOPICS);
    }
}

#[test]
fn a_log_in_one_chunk_stream_reads_as_before() {
    // Format 1.0 and other writers: every topic in every chunk.
    let bytes = one_stream_log(16 * 1024, 3000, |k| k.to_le_bytes().to_vec());
    let theirs = mcap_messages(&bytes);
    let reader = LogReader::from_bytes(Path::new("one-stream.mcap"), bytes).unwrap();
    let (b, report) = ours(&reader, Some("/b"));
    same(&b, &by_topic(&theirs, "/b"), "/b");
    assert_eq!(b.len(), 1000);
    assert_eq!(report.unread_chunks, 0, "every chunk holds /b");
    assert!(report.chunks > 3 && report.complete);
}

#[test]
fn a_damaged_chunk_costs_that_chunk_only() {
    let dir = tempfile::tempdir().unwrap();
    let path = our_log(dir.path(), 10);
    let clean = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&clean).unwrap().unwrap();
    let theirs = mcap_messages(&clean);
    // A chunk of `/a` a third of the way in.
    let mut of_a: Vec<&mcap::records::ChunkIndex> = summary
        .chunk_indexes
        .iter()
        .filter(|ci| summary.channels[ci.message_index_offsets.keys().next().unwrap()].topic == "/a")
        .collect();
    of_a.sort_by_key(|ci| ci.chunk_start_offset);
    let victim = of_a[of_a.len() / 3];
    let in_victim = |m: &(String, u64, Vec<u8>)| {
        m.0 == "/a" && (victim.message_start_time..=victim.message_end_time).contains(&m.1)
    };
    let survivors: Vec<_> = theirs.iter().filter(|m| !in_victim(m)).cloned().collect();
    assert!(
        theirs.len() - survivors.len() >= 50,
        "the chunk holds half a second or more"
    );
    let start = victim.chunk_start_offset as usize;
    let data_at = start + 9 + 40 + victim.compression.len();
    // Where the damage lands: the compressed data, the uncompressed size, the
    // compression string's length. The record's own length field stays intact.
    for (what, at, len) in [
        ("data", data_at + 10, 64),
        ("uncompressed size", start + 9 + 16, 8),
        ("compression length", start + 9 + 28, 4),
    ] {
        let mut bytes = clean.clone();
        for (i, b) in bytes[at..at + len].iter_mut().enumerate() {
            *b ^= 0x5a ^ (i as u8);
        }
        let broken = dir.path().join("broken.mcap");
        std::fs::write(&broken, &bytes).unwrap();
        for reader in [
            LogReader::open(&broken).unwrap(),
            LogReader::from_bytes(&broken, bytes.clone()).unwrap(),
        ] {
            let (got, report) = ours(&reader, None);
            same(&got, &survivors, what);
            assert!(!report.complete && report.problem.is_none(), "{what}: {report:?}");
            assert_eq!(report.damaged.len(), 1, "{what}: {:?}", report.damaged);
            let d = &report.damaged[0];
            assert_eq!(d.offset, victim.chunk_start_offset, "{what}");
            assert_eq!(
                d.log_time_ns,
                Some((victim.message_start_time as i64, victim.message_end_time as i64)),
                "{what}"
            );
            assert_eq!(d.topics, ["/a"], "{what}");
            let said = report.lost(1_000_000_000).unwrap();
            let from = (victim.message_start_time as i64 - 1_000_000_000) as f64 * 1e-9;
            assert!(said.contains("1 damaged chunk skipped"), "{said}");
            assert!(said.contains(&format!("{from:.3}")), "{said}");
            // A pass for `/b` only never reads the damaged chunk.
            let (b, report) = ours(&reader, Some("/b"));
            same(&b, &by_topic(&theirs, "/b"), "/b");
            assert!(report.damaged.is_empty() && report.problem.is_none(), "{what}");
        }
    }
}

/// `messages` messages round the three topics, every topic in every chunk
/// (as format 1.0 and other writers have it), chunks closed at `chunk_size`,
/// message `k`'s data `data(k)`; written by the mcap crate.
fn one_stream_log(chunk_size: u64, messages: u64, data: impl Fn(u64) -> Vec<u8>) -> Vec<u8> {
    let mut buf = std::io::Cursor::new(Vec::new());
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .chunk_size(Some(chunk_size))
        .create(&mut buf)
        .unwrap();
    let schema = w.add_schema("sensor_msgs/msg/JointState", "ros2msg", b"").unwrap();
    let ids: Vec<u16> = TOPICS
        .iter()
        .map(|t| w.add_channel(schema, t, "cdr", &BTreeMap::new()).unwrap())
        .collect();
    for k in 0..messages {
        let header = mcap::records::MessageHeader {
            channel_id: ids[(k % 3) as usize],
            sequence: k as u32,
            log_time: 1_000_000_000 + k * 1_000_000,
            publish_time: 0,
        };
        w.write_to_known_channel(&header, &data(k)).unwrap();
    }
    w.finish().unwrap();
    drop(w);
    buf.into_inner()
}

/// A log of large chunks (about 300 kB each, so a batch holds one), its
/// messages of varying length and content: a reused buffer that kept a
/// longer chunk's bytes would show.
fn large_chunk_log() -> Vec<u8> {
    one_stream_log(300 * 1024, 6000, |k| {
        (0..(200 + (k * 37) % 900)).map(|i| (k * 31 + i * 7) as u8).collect()
    })
}

#[test]
fn large_chunks_read_the_same_on_the_decoder_thread_and_inside_a_pool() {
    // Outside a pool the pass decompresses on a thread of its own, batches
    // ahead, into reused buffers; inside one (an archive's worker) it
    // decompresses each batch as it comes. Both against the mcap crate.
    let clean = large_chunk_log();
    let summary = mcap::Summary::read(&clean).unwrap().unwrap();
    assert!(
        summary.chunk_indexes.len() >= 12,
        "{} chunks",
        summary.chunk_indexes.len()
    );
    let theirs = mcap_messages(&clean);
    assert_eq!(theirs.len(), 6000);
    // Damage the data of a chunk in the middle: it alone is lost.
    let mut chunks: Vec<&mcap::records::ChunkIndex> = summary.chunk_indexes.iter().collect();
    chunks.sort_by_key(|ci| ci.chunk_start_offset);
    let victim = chunks[chunks.len() / 2];
    let mut broken = clean.clone();
    let data_at = victim.chunk_start_offset as usize + 9 + 40 + victim.compression.len();
    for b in &mut broken[data_at + 100..data_at + 164] {
        *b ^= 0xa5;
    }
    let survivors: Vec<_> = theirs
        .iter()
        .filter(|m| !(victim.message_start_time..=victim.message_end_time).contains(&m.1))
        .cloned()
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    for (bytes, want, damaged) in [(&clean, &theirs, 0), (&broken, &survivors, 1)] {
        let path = dir.path().join("large.mcap");
        std::fs::write(&path, bytes).unwrap();
        let read = |reader: &LogReader, label: &str| {
            let (got, report) = ours(reader, None);
            same(&got, want, label);
            assert_eq!(report.damaged.len(), damaged, "{label}: {:?}", report.damaged);
            assert_eq!(report.complete, damaged == 0, "{label}");
            assert_eq!(report.chunks as usize, chunks.len() - damaged, "{label}");
        };
        for reader in [
            LogReader::open(&path).unwrap(),
            LogReader::from_bytes(&path, bytes.clone()).unwrap(),
        ] {
            read(&reader, "on the decoder thread");
            pool.install(|| read(&reader, "inside a pool"));
        }
    }
}

#[cfg(target_os = "linux")]
#[test]
fn a_pass_pins_its_thread_only_while_it_runs() {
    // The pass runs on one CPU while its decoder runs on the others (where
    // there are others), and the caller's affinity is as it was afterwards.
    use nix::sched::{CpuSet, sched_getaffinity};
    use nix::unistd::Pid;
    let allowed = |set: &CpuSet| (0..CpuSet::count()).filter(|&c| set.is_set(c).unwrap_or(false)).count();
    let before = sched_getaffinity(Pid::from_raw(0)).unwrap();
    let bytes = large_chunk_log();
    let reader = LogReader::from_bytes(Path::new("large.mcap"), bytes).unwrap();
    let mut during = None;
    let report = reader
        .for_each_message(|_| {
            during.get_or_insert_with(|| sched_getaffinity(Pid::from_raw(0)).unwrap());
        })
        .unwrap();
    assert!(report.complete);
    let during = during.unwrap();
    let after = sched_getaffinity(Pid::from_raw(0)).unwrap();
    assert_eq!(allowed(&after), allowed(&before));
    assert!((0..CpuSet::count()).all(|c| after.is_set(c).unwrap() == before.is_set(c).unwrap()));
    if allowed(&before) > 1 {
        assert_eq!(allowed(&during), 1, "pinned while handing records on");
    } else {
        assert_eq!(allowed(&during), allowed(&before), "nothing to pin to");
    }
}
