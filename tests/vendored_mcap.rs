//! The vendored `mcap` writer (vendor/mcap/PATCH.md) stages zstd input 128 KiB at a time and
//! writes each message record's prefix at once. These round trips cross the staging
//! boundaries in every way (messages smaller than, equal to and larger than the stage, and
//! ones that straddle it) and read the file back three ways: the linear reader with every CRC
//! checked, the summary's message counts, and each chunk's message index (whose offsets are
//! positions in the uncompressed stream the patch must keep).

use std::collections::BTreeMap;
use std::io::Cursor;

const STAGE: usize = 128 * 1024;

fn payload(len: usize, seed: u64) -> Vec<u8> {
    // Compressible but not constant, so zstd emits real sequences.
    (0..len)
        .map(|i| ((i as u64).wrapping_mul(seed | 1) >> 3) as u8 % 17)
        .collect()
}

#[test]
fn messages_across_the_zstd_staging_boundary_read_back_exactly() {
    let sizes = [
        0,
        1,
        30,
        STAGE - 32,
        STAGE - 31,
        STAGE - 1,
        STAGE,
        STAGE + 1,
        3 * STAGE + 7,
        5,
        STAGE / 2,
        STAGE / 2 + 3,
    ];
    let messages: Vec<Vec<u8>> = sizes
        .iter()
        .enumerate()
        .map(|(k, &n)| payload(n, k as u64 + 11))
        .collect();
    let mut writer = mm::format::pinned_write_options(-5)
        .create(Cursor::new(Vec::new()))
        .unwrap();
    let schema = writer.add_schema("x", "protobuf", b"").unwrap();
    let channels = [
        writer
            .add_channel(schema, "/a", "protobuf", &BTreeMap::new())
            .unwrap(),
        writer
            .add_channel(schema, "/b", "protobuf", &BTreeMap::new())
            .unwrap(),
    ];
    for (k, data) in messages.iter().enumerate() {
        let t = 1_000 + k as u64;
        writer
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: channels[k % 2],
                    sequence: k as u32,
                    log_time: t,
                    publish_time: t + 1,
                },
                data,
            )
            .unwrap();
        if k == 6 {
            // A chunk closed mid-stream: the stage must be drained into that chunk.
            writer.flush().unwrap();
        }
    }
    writer.finish().unwrap();
    let bytes = writer.into_inner().into_inner();

    let read: Vec<_> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .collect();
    assert_eq!(read.len(), messages.len());
    for (k, m) in read.iter().enumerate() {
        assert_eq!(m.sequence, k as u32);
        assert_eq!(m.log_time, 1_000 + k as u64);
        assert_eq!(m.publish_time, 1_001 + k as u64);
        assert_eq!(m.channel.topic, if k % 2 == 0 { "/a" } else { "/b" });
        assert_eq!(&m.data[..], &messages[k][..], "message {k} ({} bytes)", sizes[k]);
    }

    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let stats = summary.stats.as_ref().unwrap();
    assert_eq!(stats.message_count, messages.len() as u64);
    assert_eq!(summary.chunk_indexes.len(), 2);
    // Each chunk's message index points at the records it names, in the uncompressed data.
    let mut seen = 0;
    for index in &summary.chunk_indexes {
        let offsets = summary.read_message_indexes(&bytes, index).unwrap();
        for (channel, entries) in offsets {
            for entry in entries {
                let m = summary.seek_message(&bytes, index, &entry).unwrap();
                assert_eq!(m.channel.id, channel.id);
                assert_eq!(&m.data[..], &messages[m.sequence as usize][..]);
                seen += 1;
            }
        }
    }
    assert_eq!(seen, messages.len());
}
