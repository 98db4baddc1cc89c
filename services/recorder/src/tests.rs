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

/// A recording of one topic in its own namespace: the process's node, the namespace, the tap,
/// the directory and the recording (created in it as `file`, its channel added).
struct OneTopic {
    node: iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
    ns: Namespace,
    taps: Vec<Box<dyn Tap>>,
    dir: tempfile::TempDir,
    path: PathBuf,
    recording: Recording,
}

fn one_topic(test: &str, topic: &str, file: &str) -> anyhow::Result<OneTopic> {
    topics(test, &[topic], file)
}

/// As [`one_topic`], the `names` topics in that order.
fn topics(test: &str, names: &[&str], file: &str) -> anyhow::Result<OneTopic> {
    let node = breadcrumb_interfaces::process::node("recorder-test")?;
    let ns = namespace(test);
    let registry = registry();
    let infos: Vec<&TopicInfo> = names
        .iter()
        .map(|n| registry.iter().find(|t| t.name == *n).expect("registered"))
        .collect();
    let taps = infos
        .iter()
        .map(|i| (i.tap.expect("a stream"))(&node, &ns))
        .collect::<Result<Vec<_>, _>>()?;
    let dir = tempfile::tempdir()?;
    let path = dir.path().join(file);
    let mut recording = Recording::create(&path, ns.as_str())?;
    for info in &infos {
        recording.add(info)?;
    }
    Ok(OneTopic {
        node,
        ns,
        taps,
        dir,
        path,
        recording,
    })
}

#[test]
fn samples_are_recorded_bit_for_bit_with_their_layouts_and_own_stamps() -> anyhow::Result<()> {
    let t = topics("bits", &[POSE.name, FRAMES.name], "run.mcap")?;
    let (node, ns, taps, path, mut recording) = (t.node, t.ns, t.taps, t.path, t.recording);
    let _dir = t.dir;
    let registry = registry();
    let infos: Vec<&TopicInfo> = [POSE.name, FRAMES.name]
        .iter()
        .map(|n| registry.iter().find(|t| t.name == *n).expect("registered"))
        .collect();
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
    let OneTopic {
        node,
        ns,
        taps,
        dir: _dir,
        path,
        mut recording,
    } = one_topic("killed", POSE.name, "killed.mcap")?;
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

/// `n` poses (0..n) recorded on `fusion/pose` of `ns` with one in `every` kept: the file.
fn recorded_poses(
    dir: &Path,
    ns: &Namespace,
    n: u64,
    every: u64,
) -> anyhow::Result<(PathBuf, Vec<TopicCount>)> {
    let node = breadcrumb_interfaces::process::node("recorder-test")?;
    let registry = registry();
    let info = registry
        .iter()
        .find(|t| t.name == POSE.name)
        .expect("registered");
    let taps = vec![(info.tap.expect("a stream"))(&node, ns)?];
    let path = dir.join("poses.mcap");
    let mut recording = Recording::create(&path, ns.as_str())?;
    recording.add_every(info, every)?;
    let poses = POSE.publisher(&node, ns)?;
    for k in 0..n {
        poses.publish(pose(k))?;
        recording.poll(&taps)?; // one at a time: the subscriber's buffer never overflows
    }
    let counts = recording.finish()?;
    Ok((path, counts))
}

#[test]
fn decimation_keeps_the_first_sample_then_one_in_n_and_counts_the_others() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let (path, counts) = recorded_poses(dir.path(), &namespace("every"), 7, 3)?;
    assert_eq!((counts[0].recorded, counts[0].decimated), (3, 4));
    let bytes = std::fs::read(&path)?;
    let mut seqs = Vec::new();
    for m in mcap::MessageStream::new(&bytes)? {
        let m = m?;
        assert_eq!(m.channel.metadata["every"], "3");
        let pose: PoseEstimate = breadcrumb_interfaces::wire::checked_from_bytes(&m.data)?;
        seqs.push(pose.frame_seq);
    }
    assert_eq!(seqs, [0, 3, 6]);
    assert!(place::decimations(&["camera/frames=0".to_owned()]).is_err());
    assert!(place::decimations(&["no/such=2".to_owned()]).is_err());
    let twice = ["camera/frames=2".to_owned(), "camera/frames=3".to_owned()];
    assert!(place::decimations(&twice).is_err());
    assert_eq!(
        place::decimations(&["camera/frames=15".to_owned()]),
        Ok(vec![("camera/frames".to_owned(), 15)])
    );
    Ok(())
}

#[test]
fn a_replay_publishes_the_recorded_samples_again_bit_for_bit() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let (path, _) = recorded_poses(dir.path(), &namespace("replay-rec"), 3, 1)?;
    // Into another namespace, to a subscriber there.
    let node = breadcrumb_interfaces::process::node("replay-test")?;
    let ns = namespace("replay-out");
    let sub = POSE.subscriber(&node, &ns)?;
    let mut replay = replay::Replay::open(&path, &[], replay::Rate::Max)?;
    let mut got = Vec::new();
    loop {
        match replay.step(&node, &ns)? {
            replay::Step::End => break,
            replay::Step::Wait(_) => panic!("--rate max never waits"),
            replay::Step::Sent => {}
        }
        while let Some(d) = sub.receive()? {
            match d {
                breadcrumb_interfaces::topics::Delivery::Valid(p) => got.push(p),
                breadcrumb_interfaces::topics::Delivery::Refused(r) => panic!("{r:?}"),
            }
        }
    }
    assert_eq!(got, (0..3).map(pose).collect::<Vec<_>>());
    let summary = replay.finish();
    assert_eq!(summary.replayed.len(), 1);
    assert_eq!(
        (summary.replayed[0].sent, summary.replayed[0].refused),
        (3, 0)
    );
    assert!(summary.skipped.is_empty() && summary.cut_short.is_none());
    Ok(())
}

#[test]
fn the_contents_of_a_finished_and_of_a_cut_recording_are_told_apart() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let (path, _) = recorded_poses(dir.path(), &namespace("contents"), 5, 1)?;
    let whole = contents::inspect(&path)?;
    assert!(whole.complete && whole.cut_short.is_none(), "{whole:?}");
    assert_eq!(whole.messages, 5);
    assert_eq!(whole.channels[0].topic, POSE.name);
    assert_eq!(
        (
            whole.channels[0].first_log_time_ns,
            whole.channels[0].last_log_time_ns
        ),
        (1_000, 1_004)
    );
    // Cut inside the summary: every message is still there, the file is not finished.
    let bytes = std::fs::read(&path)?;
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() - 40])?;
    let c = contents::inspect(&cut)?;
    assert!(!c.complete, "{c:?}");
    assert_eq!(c.messages, 5);
    // Not MCAP at all: refused, naming the problem.
    let foreign = dir.path().join("foreign.mcap");
    std::fs::write(&foreign, b"a text file, not a recording")?;
    let e = contents::inspect(&foreign)
        .expect_err("refused")
        .to_string();
    assert!(e.contains("not an MCAP file"), "{e}");
    Ok(())
}

#[test]
fn a_pace_too_slow_or_a_frame_its_header_does_not_describe_is_refused() -> anyhow::Result<()> {
    use std::str::FromStr as _;
    assert!(replay::Rate::from_str("1e-300").is_err());
    assert!(replay::Rate::from_str("NaN").is_err());
    assert_eq!(replay::Rate::from_str("max"), Ok(replay::Rate::Max));
    assert_eq!(replay::Rate::from_str("2"), Ok(replay::Rate::Times(2.0)));
    // A frame whose bytes hold more than its header describes: refused before any loan.
    let node = breadcrumb_interfaces::process::node("replay-test")?;
    let ns = namespace("inject-frame");
    let registry = registry();
    let info = registry
        .iter()
        .find(|t| t.name == FRAMES.name)
        .expect("registered");
    let inject = (info.inject.expect("a stream"))(&node, &ns)?;
    let mut bytes = Vec::new();
    defined_bytes(&FrameHeader::mono8(1, 2, 4, 3), &mut bytes);
    let good = bytes.len() + 12;
    bytes.resize(bytes.len() + 1_000_000, 0);
    let e = inject.send(&bytes).expect_err("refused").to_string();
    assert!(e.contains("describes 12 elements"), "{e}");
    bytes.truncate(good);
    inject.send(&bytes)?;
    Ok(())
}

#[test]
fn a_capped_recording_goes_on_in_whole_parts_each_holding_the_state_it_starts_in()
-> anyhow::Result<()> {
    let OneTopic {
        node,
        ns,
        taps,
        dir,
        path,
        mut recording,
    } = one_topic("parts", POSE.name, "dive.mcap")?;
    recording.attach("graph.toml", "text/plain", b"[[service]]")?;
    // Any chunk passes one byte: a new part at every flush after a message; two kept.
    recording.set_max_bytes(Some(1), Some(2));
    std::fs::write(
        dir.path().join("dive.part-2.mcap"),
        b"an earlier recording's",
    )?;
    let poses = POSE.publisher(&node, &ns)?;
    for part in 0..3_u64 {
        // The third pass brings no pose: the last part holds the latest one all the same,
        // and no part follows it.
        if part < 2 {
            poses.publish(pose(part))?;
        }
        recording.poll(&taps)?;
        recording.flush()?;
    }
    let parts = recording.parts().to_vec();
    recording.finish()?;
    // A part-2 left by an earlier recording of the name is stepped over.
    assert_eq!(
        parts,
        [
            dir.path().join("dive.part-1.mcap"),
            dir.path().join("dive.part-3.mcap")
        ],
        "the oldest removed, no part made without a message after its head"
    );
    assert!(!path.exists());
    for (part, expect) in parts.iter().zip([&[0_u64, 1][..], &[1]]) {
        let bytes = std::fs::read(part)?;
        let summary = mcap::Summary::read(&bytes)?.expect("a whole file");
        assert_eq!(summary.channels.len(), 1);
        assert_eq!(summary.attachment_indexes.len(), 1, "{}", part.display());
        let seqs: Vec<u64> = mcap::MessageStream::new(&bytes)?
            .map(|m| {
                let m = m.expect("a message");
                u64::from_le_bytes(m.data[..8].try_into().expect("frame_seq"))
            })
            .collect();
        assert_eq!(seqs, expect, "{}", part.display());
    }
    Ok(())
}

#[test]
fn numbers_missing_from_a_publishers_sequence_are_counted_and_the_counts_kept_in_the_file()
-> anyhow::Result<()> {
    let OneTopic {
        node,
        ns,
        taps,
        dir: _dir,
        path,
        mut recording,
    } = one_topic("missing", FRAMES.name, "frames.mcap")?;
    let frames = FRAMES.publisher(&node, &ns, 16)?;
    // Frame 11 never reaches the recorder; 13 and 14 are gone too.
    for seq in [9, 10, 12, 15] {
        frames.publish_slice(FrameHeader::mono8(seq, seq, 4, 1), &[0; 4])?;
        recording.poll(&taps)?;
    }
    let counts = recording.finish()?;
    assert_eq!((counts[0].recorded, counts[0].missing), (4, 3));
    let bytes = std::fs::read(&path)?;
    let summary = mcap::Summary::read(&bytes)?.expect("a summary");
    let index = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == "recorder")
        .expect("the recorder's counts");
    let record = mcap::read::metadata(&bytes, index)?;
    let frames: serde_json::Value = serde_json::from_str(&record.metadata[FRAMES.name])?;
    assert_eq!(frames["missing"], 3);
    assert_eq!(frames["recorded"], 4);
    Ok(())
}

#[test]
fn a_thread_asked_to_run_when_idle_is_scheduled_so() {
    // In a thread of its own: the policy is the thread's, and the test's other threads keep
    // theirs.
    std::thread::spawn(|| {
        run_when_idle().expect("any user may choose SCHED_IDLE");
        // SAFETY: a system call about the calling thread.
        let policy = unsafe { libc::sched_getscheduler(0) };
        assert_eq!(policy, libc::SCHED_IDLE);
    })
    .join()
    .expect("the thread ran");
}

#[test]
fn deferred_frames_wait_for_the_loops_pose_or_the_hold() -> anyhow::Result<()> {
    let t = topics("defer", &[POSE.name, FRAMES.name], "run.mcap")?;
    let (node, ns, taps, mut recording) = (t.node, t.ns, t.taps, t.recording);
    let registry = registry();
    let frames_info = registry
        .iter()
        .find(|i| i.name == FRAMES.name)
        .expect("registered");
    assert!(recording.defer(frames_info, Some(POSE.name)));
    let poses = POSE.publisher(&node, &ns)?;
    let frames = FRAMES.publisher(&node, &ns, 12)?;
    let pixels: Vec<u8> = (0..12).collect();
    // A pose carries its frame's stamp (`pose(k)` is stamped 1000 + k).
    let frame = |k: u64| FrameHeader::mono8(k, 1000 + k, 4, 3);
    let recorded = |r: &Recording| r.counts().iter().map(|c| c.recorded).collect::<Vec<_>>();

    // A frame waits while the loop works on it; its pose releases it.
    frames.publish_slice(frame(0), &pixels)?;
    assert_eq!(recording.poll(&taps)?, 0);
    assert_eq!(recording.poll(&taps)?, 0);
    poses.publish(pose(0))?;
    assert_eq!(recording.poll(&taps)?, 2);
    assert_eq!(recorded(&recording), [1, 1]);
    // A frame no pose follows is read once the hold is up; a late pose of the frame before
    // does not answer it.
    frames.publish_slice(frame(1), &pixels)?;
    assert_eq!(recording.poll(&taps)?, 0);
    poses.publish(pose(0))?;
    assert_eq!(recording.poll(&taps)?, 1);
    assert_eq!(recorded(&recording), [2, 1]);
    std::thread::sleep(DEFER_HOLD);
    assert_eq!(recording.poll(&taps)?, 1);
    // Two frames before their pose: both are read once it comes.
    frames.publish_slice(frame(2), &pixels)?;
    assert_eq!(recording.poll(&taps)?, 0);
    frames.publish_slice(frame(3), &pixels)?;
    assert_eq!(recording.poll(&taps)?, 0);
    poses.publish(pose(3))?;
    assert_eq!(recording.poll(&taps)?, 3);
    // The last poll takes what still waits.
    frames.publish_slice(frame(4), &pixels)?;
    assert_eq!(recording.poll_all(&taps)?, 1);
    let counts = recording.finish()?;
    assert_eq!(
        counts
            .iter()
            .map(|c| (c.recorded, c.missing))
            .collect::<Vec<_>>(),
        [(3, 0), (5, 0)]
    );
    Ok(())
}

#[test]
fn a_gap_in_a_publishers_count_is_counted_missing_and_the_sequence_is_its_count()
-> anyhow::Result<()> {
    let mut t = one_topic("counts", POSE.name, "run.mcap")?;
    let poses = POSE.publisher(&t.node, &t.ns)?;
    poses.publish(pose(0))?;
    assert_eq!(t.recording.poll(&t.taps)?, 1);
    // More than the subscriber's buffer holds before the recorder reads: the oldest are
    // pushed out, and the publisher's count says how many.
    let depth = POSE.qos.subscriber_max_buffer_size as u64;
    for k in 1..=depth + 6 {
        poses.publish(pose(k))?;
    }
    assert_eq!(t.recording.poll(&t.taps)?, usize::try_from(depth)?);
    let counts = t.recording.finish()?;
    assert_eq!((counts[0].recorded, counts[0].missing), (1 + depth, 6));
    let bytes = std::fs::read(&t.path)?;
    let mut sequences = Vec::new();
    for m in mcap::MessageStream::new(&bytes)? {
        sequences.push(m?.sequence);
    }
    let want: Vec<u32> = std::iter::once(0)
        .chain((7..=6 + depth).map(|k| u32::try_from(k).unwrap()))
        .collect();
    assert_eq!(sequences, want);
    drop(t.dir);
    Ok(())
}
