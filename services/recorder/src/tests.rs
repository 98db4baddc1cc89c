//! The recording read back with the `mcap` crate's reader, not through [`Recording`].

use super::*;
use breadcrumb_interfaces::layout::{defined_bytes, extend_defined};
use breadcrumb_interfaces::registry::registry;
use breadcrumb_interfaces::topics::{FRAMES, POSE};
use breadcrumb_interfaces::{FrameHeader, FusionStatus, Namespace, PoseEstimate};

fn namespace(test: &str) -> Namespace {
    Namespace::new(&format!("test-{}/recorder/{test}", std::process::id())).expect("a namespace")
}

fn pose(k: u64) -> PoseEstimate {
    PoseEstimate {
        frame_seq: k,
        source_stamp_ns: 1_000 + k,
        status: FusionStatus::Ok.into(),
        position_world_m: [k as f64, 2.0, 1.0],
        certainty: 0.5,
        ..PoseEstimate::default()
    }
}

#[test]
fn samples_are_recorded_bit_for_bit_with_their_layouts_and_own_stamps() -> anyhow::Result<()> {
    let node = breadcrumb_interfaces::process::node("recorder-test")?;
    let ns = namespace("bits");
    let registry = registry();
    let infos: Vec<&TopicInfo> = [POSE.name, FRAMES.name]
        .iter()
        .map(|n| registry.iter().find(|t| t.name == *n).expect("registered"))
        .collect();
    let taps = infos
        .iter()
        .map(|i| (i.tap.expect("a stream"))(&node, &ns))
        .collect::<Result<Vec<_>, _>>()?;
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("run.mcap");
    let mut recording = Recording::create(&path, ns.as_str())?;
    for info in &infos {
        recording.add(info)?;
    }
    let poses = POSE.publisher(&node, &ns)?;
    let frames = FRAMES.publisher(&node, &ns, 16)?;
    for k in 0..3 {
        poses.publish(pose(k))?;
    }
    let pixels: Vec<u8> = (0..12).collect();
    let header = FrameHeader::mono8(9, 77, 4, 3);
    frames.publish_slice(header, &pixels)?;
    assert_eq!(recording.poll(&taps)?, 4);
    let counts = recording.finish()?;
    assert_eq!(
        counts.iter().map(|c| c.recorded).collect::<Vec<_>>(),
        [3, 1]
    );

    let bytes = std::fs::read(&path)?;
    let summary = mcap::Summary::read(&bytes)?.expect("a summary");
    for info in &infos {
        let ch = summary
            .channels
            .values()
            .find(|c| c.topic == info.name)
            .expect("a channel per topic");
        assert_eq!(ch.message_encoding, MESSAGE_ENCODING);
        let schema = ch.schema.as_ref().expect("a schema");
        assert_eq!(
            (schema.name.as_str(), schema.encoding.as_str()),
            (info.type_name.as_str(), SCHEMA_ENCODING)
        );
        let doc: serde_json::Value = serde_json::from_slice(&schema.data)?;
        assert_eq!(doc, schema_of(info));
    }
    let mut got = Vec::new();
    for m in mcap::MessageStream::new(&bytes)? {
        let m = m?;
        got.push((
            m.channel.topic.clone(),
            m.sequence,
            m.log_time,
            m.data.into_owned(),
        ));
    }
    let mut want = Vec::new();
    for k in 0..3_u32 {
        let mut b = Vec::new();
        defined_bytes(&pose(u64::from(k)), &mut b);
        want.push((POSE.name.to_owned(), k, 1_000 + u64::from(k), b));
    }
    let mut b = Vec::new();
    defined_bytes(&header, &mut b);
    extend_defined(&pixels, &mut b);
    want.push((FRAMES.name.to_owned(), 0, 77, b));
    assert_eq!(got, want);

    let mut clock = None;
    for index in &summary.metadata_indexes {
        let m = mcap::read::metadata(&bytes, index)?;
        if m.name == "clock" {
            clock = Some(m.metadata);
        }
    }
    let clock = clock.expect("clock metadata");
    for key in ["monotonic_ns", "unix_ns"] {
        assert!(clock[key].parse::<u64>()? > 0, "{clock:?}");
    }
    Ok(())
}

#[test]
fn a_recording_never_overwrites_a_file_nor_follows_a_link() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let existing = dir.path().join("kept.mcap");
    std::fs::write(&existing, b"keep me")?;
    let err = Recording::create(&existing, "ns").err().expect("refused");
    assert!(
        err.to_string().contains("kept.mcap: cannot create"),
        "{err}"
    );
    assert_eq!(std::fs::read(&existing)?, b"keep me");
    let link = dir.path().join("link.mcap");
    std::os::unix::fs::symlink(dir.path().join("victim"), &link)?;
    assert!(Recording::create(&link, "ns").is_err());
    assert!(!dir.path().join("victim").exists());
    Ok(())
}

#[test]
fn a_file_whose_recorder_died_reads_up_to_its_last_closed_chunk() -> anyhow::Result<()> {
    let node = breadcrumb_interfaces::process::node("recorder-test")?;
    let ns = namespace("killed");
    let registry = registry();
    let info = registry
        .iter()
        .find(|t| t.name == POSE.name)
        .expect("registered");
    let taps = vec![(info.tap.expect("a stream"))(&node, &ns)?];
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("killed.mcap");
    let mut recording = Recording::create(&path, ns.as_str())?;
    recording.add(info)?;
    let poses = POSE.publisher(&node, &ns)?;
    // Fewer than the topic's subscriber buffer holds (4), so none is overwritten unread.
    for k in 0..3 {
        poses.publish(pose(k))?;
    }
    recording.poll(&taps)?;
    recording.flush()?;
    // Written but never flushed, then the process dies: no summary, no footer.
    poses.publish(pose(3))?;
    recording.poll(&taps)?;
    std::mem::forget(recording);

    let bytes = std::fs::read(&path)?;
    let mut seqs = Vec::new();
    let options = mcap::read::Options::IgnoreEndMagic.into();
    for m in mcap::MessageStream::new_with_options(&bytes, options)? {
        match m {
            Ok(m) => seqs.push(m.sequence),
            Err(_) => break, // the torn end
        }
    }
    assert_eq!(seqs, [0, 1, 2]);
    Ok(())
}
