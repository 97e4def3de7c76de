use super::*;
use proptest::prelude::*;

fn header() -> Header {
    Header {
        modality: "camera".into(),
        source_kind: "sim_camera".into(),
        replay_kind: "camera_replay".into(),
        period: Duration::from_nanos(33_333_333),
        ticks_per_episode: 300,
        signals: vec!["lux".into(), "acc".into()],
        knobs: vec!["exposure".into(), "iso".into()],
        atid_version: "test".into(),
    }
}

fn ticks() -> Vec<RawTick> {
    vec![
        RawTick { tick: 0, at: Timestamp(0), status: RawStatus::Nothing, readings: vec![], input: None },
        RawTick {
            tick: 1,
            at: Timestamp(33_333_333),
            status: RawStatus::Sampled,
            readings: vec![120.0, f64::NAN],
            input: Some(RawInput::Image {
                width: 2,
                height: 1,
                rgb: vec![1, 2, 3, 4, 5, 6],
                applied: vec![0.01, 400.0],
            }),
        },
        RawTick {
            tick: 2,
            at: Timestamp(66_666_666),
            status: RawStatus::Error("lens cap".into()),
            readings: vec![],
            input: None,
        },
        RawTick {
            tick: 5,
            at: Timestamp(5),
            status: RawStatus::Sampled,
            readings: vec![1.0, 2.0],
            input: Some(RawInput::Audio {
                sample_rate: 16_000,
                frame: vec![0.5, -0.25],
                truth: Some(AudioTruth {
                    speech: vec![0.1, 0.2],
                    noise: vec![0.0, -0.1],
                    target: Some(2),
                    span: (320, 16_320),
                }),
            }),
        },
        RawTick {
            tick: 6,
            at: Timestamp(6),
            status: RawStatus::Sampled,
            readings: vec![1.0, 2.0],
            input: Some(RawInput::Samples(vec![0.1; 7])),
        },
    ]
}

fn write(path: &Path, ticks: &[RawTick]) -> u64 {
    let mut w = Writer::create(path, &header()).unwrap();
    for t in ticks {
        w.write(t).unwrap();
    }
    w.finish().unwrap()
}

fn same(a: &RawTick, b: &RawTick) -> bool {
    // NaN readings compare by bits.
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    a.tick == b.tick
        && a.at == b.at
        && a.status == b.status
        && bits(&a.readings) == bits(&b.readings)
        && a.input == b.input
}

#[test]
fn ticks_come_back_as_written() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("camera.atirec");
    let bytes = write(&p, &ticks());
    assert_eq!(bytes, std::fs::metadata(&p).unwrap().len());
    let mut r = Reader::open(&p).unwrap();
    assert_eq!(r.header(), &header());
    for t in ticks() {
        assert!(same(&r.next_tick().unwrap().unwrap(), &t));
    }
    assert!(r.next_tick().unwrap().is_none());
    let c = check(&p).unwrap();
    assert_eq!((c.ticks, c.last_tick, c.bytes), (5, Some(6), bytes));
}

fn corrupt_at(p: &Path) -> (u64, String) {
    match check(p) {
        Err(RecordError::Corrupt { offset, reason, file }) => {
            assert_eq!(file, p.display().to_string());
            (offset, reason)
        }
        other => panic!("expected a corrupt recording, got {other:?}"),
    }
}

#[test]
fn a_truncated_file_is_refused_at_its_last_record() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("r.atirec");
    write(&p, &ticks()[..2]);
    let full = std::fs::read(&p).unwrap();
    let last_start = {
        // The second tick starts after the magic, the header and the first tick.
        let mut at = 8usize;
        for _ in 0..2 {
            let len = u32::from_le_bytes(full[at..at + 4].try_into().unwrap()) as usize;
            at += 8 + len;
        }
        at as u64
    };
    std::fs::write(&p, &full[..full.len() - 3]).unwrap();
    let (offset, reason) = corrupt_at(&p);
    assert_eq!(offset, last_start);
    assert!(reason.starts_with("truncated"), "{reason}");
    std::fs::write(&p, &full[..last_start as usize + 5]).unwrap();
    let (offset, reason) = corrupt_at(&p);
    assert_eq!(offset, last_start);
    assert!(reason.contains("8-byte prefix has 5 bytes"), "{reason}");
}

#[test]
fn a_flipped_byte_is_a_checksum_mismatch() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("r.atirec");
    write(&p, &ticks());
    let mut b = std::fs::read(&p).unwrap();
    let n = b.len();
    b[n - 2] ^= 0x40;
    std::fs::write(&p, &b).unwrap();
    let (_, reason) = corrupt_at(&p);
    assert!(reason.contains("checksum mismatch"), "{reason}");
}

#[test]
fn a_file_that_is_not_a_recording_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("x.atirec");
    std::fs::write(&p, b"RIFF....WAVEfmt ").unwrap();
    let (offset, reason) = corrupt_at(&p);
    assert_eq!(offset, 0);
    assert!(reason.contains("not an ATI recording"), "{reason}");
}

#[test]
fn a_huge_length_is_refused_before_it_is_read() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("r.atirec");
    write(&p, &[]);
    let mut b = std::fs::read(&p).unwrap();
    let at = b.len() as u64;
    b.extend_from_slice(&u32::MAX.to_le_bytes());
    b.extend_from_slice(&[0; 4]);
    std::fs::write(&p, &b).unwrap();
    let (offset, reason) = corrupt_at(&p);
    assert_eq!(offset, at);
    assert!(reason.contains("over the"), "{reason}");
}

#[test]
fn ticks_out_of_order_and_bad_shapes_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("r.atirec");
    let t = ticks();
    write(&p, &[t[1].clone(), t[0].clone()]);
    assert!(corrupt_at(&p).1.contains("does not follow"));
    let mut bad = t[1].clone();
    bad.input = Some(RawInput::Image { width: 3, height: 1, rgb: vec![0; 6], applied: vec![0.0, 0.0] });
    write(&p, &[bad]);
    assert!(corrupt_at(&p).1.contains("needs 9 bytes"));
    let mut bad = t[1].clone();
    bad.readings = vec![1.0];
    write(&p, &[bad]);
    assert!(corrupt_at(&p).1.contains("1 readings for 2 signals"));
}

proptest! {
    /// Any bytes after a valid header are either ticks or an error naming an offset: no panic.
    #[test]
    fn arbitrary_tails_never_panic(tail in proptest::collection::vec(any::<u8>(), 0..256)) {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.atirec");
        write(&p, &[]);
        let mut b = std::fs::read(&p).unwrap();
        b.extend_from_slice(&tail);
        std::fs::write(&p, &b).unwrap();
        match check(&p) {
            Ok(c) => prop_assert!(c.bytes as usize <= b.len()),
            Err(RecordError::Corrupt { offset, .. }) => prop_assert!(offset as usize <= b.len()),
            Err(e) => prop_assert!(false, "unexpected {e}"),
        }
    }
}
