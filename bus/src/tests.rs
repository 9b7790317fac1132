use crate::lock::{names, remove_free_locks_in, try_lock};
use crate::ports::Readers;
use crate::shutdown::Shutdown;
use crate::*;
use eha_msg::{Field, FieldKind, SensorSample, StatusSample};

fn status(seq: u64) -> StatusSample {
    StatusSample {
        seq,
        ..Default::default()
    }
}

/// A bus of its own for one test.
fn test_bus(name: &str) -> Bus {
    Bus::open(&format!("{name}-{}", std::process::id()), "test").unwrap()
}

/// The seqs of every queued sample, oldest first.
fn seqs(reader: &Subscriber<StatusSample>) -> Vec<u64> {
    std::iter::from_fn(|| reader.try_recv().unwrap().map(|m| m.seq)).collect()
}

/// A role of a rig id has one holder at a time, who is named to the others, and it is
/// free again when the holder lets go; the roles of one id are held apart.
#[test]
fn a_role_is_claimed_once_until_its_holder_lets_go() {
    let id = format!("claim-{}", std::process::id());
    let Claim::Ours(first) = claim(&id, Role::Station).unwrap() else {
        panic!("a fresh role is free");
    };
    let Claim::Theirs(holder) = claim(&id, Role::Station).unwrap() else {
        panic!("a held role is refused");
    };
    assert_eq!(holder, Some(std::process::id() as i32));
    let taken = hold(&id, Role::Station).err().unwrap().to_string();
    assert!(
        taken.starts_with(&format!(
            "rig `{id}` already has a station (pid {})",
            std::process::id()
        )),
        "{taken}"
    );
    let launcher = hold(&id, Role::Launcher).unwrap();
    drop(first);
    assert!(matches!(claim(&id, Role::Station).unwrap(), Claim::Ours(_)));
    drop(launcher);
    for role in [Role::Station, Role::Launcher] {
        let _ = std::fs::remove_file(lock_path(&id, role).unwrap());
    }
}

/// The cleaner removes the lock files nobody holds and leaves a holder's; a role whose
/// file was removed under a claimant's open descriptor is claimed on a new file, so that
/// two holders never hold two inodes of one path.
#[test]
fn free_locks_are_removed_and_held_ones_kept() {
    let id = format!("clean-{}", std::process::id());
    let held = hold(&id, Role::Station).unwrap();
    let free = hold(&id, Role::Controller).unwrap();
    drop(free);
    let (station, controller) = (
        lock_path(&id, Role::Station).unwrap(),
        lock_path(&id, Role::Controller).unwrap(),
    );
    // A claimant that opened the free file before the cleaner removed it.
    let stale = std::fs::File::open(&controller).unwrap();
    let dir = station.parent().unwrap();
    let this_id = format!("{}eha-{id}.", iox_config().unwrap().global.prefix);
    assert_eq!(remove_free_locks_in(dir, &this_id).unwrap(), 1);
    assert!(station.exists(), "a held lock's file stays");
    assert!(!controller.exists(), "a free lock's file goes");
    assert!(matches!(
        claim(&id, Role::Station).unwrap(),
        Claim::Theirs(_)
    ));
    // The stale descriptor can lock its orphan inode, but that is not the role.
    assert!(try_lock(&stale).unwrap());
    assert!(!names(&controller, &stale));
    let now = hold(&id, Role::Controller).unwrap();
    assert!(matches!(
        claim(&id, Role::Controller).unwrap(),
        Claim::Theirs(Some(_))
    ));
    drop((held, now, stale));
    for role in [Role::Station, Role::Controller] {
        let _ = std::fs::remove_file(lock_path(&id, role).unwrap());
    }
}

/// A lossless publisher's backpressure handler tells the viewer's queue (dropped when full)
/// from the recorder's (waited for), by the port name each reader subscribed with, and
/// names a reader by its node.
#[test]
fn lossless_readers_are_told_apart_by_their_port_name() {
    let bus = test_bus("readers");
    let viewer = bus
        .subscriber::<StatusSample>()
        .buffer(1)
        .reader(Reader::BestEffort)
        .create()
        .unwrap();
    let recorder = bus.subscriber::<StatusSample>().buffer(1).create().unwrap();
    let readers = Readers::new(Arc::new(bus.service::<StatusSample>().unwrap()));
    let (v, r) = (viewer.port.id().value(), recorder.port.id().value());
    assert!(readers.best_effort(v));
    assert!(!readers.best_effort(r));
    // Asked again, from what it learned.
    assert!(readers.best_effort(v));
    assert!(!readers.best_effort(r));
    // A reader that is gone (or never was) is not dropped for.
    assert!(!readers.best_effort(v ^ r ^ 1));
    // A stalled reader is named by its node.
    let node = format!("eha-{}-test", bus.rig_id());
    assert_eq!(readers.node_of(r), Some(node));
    assert_eq!(readers.node_of(v ^ r ^ 1), None);
}

/// A sample loaned ahead is the one the next send fills and delivers; preparing twice
/// holds one loan; a publisher that goes away with a loan held leaves what it sent
/// readable (a station's last ticks, for the recorder).
#[test]
fn a_prepared_sample_is_sent_by_the_next_send() {
    let bus = test_bus("prepare");
    let reader = bus.subscriber::<StatusSample>().buffer(8).create().unwrap();
    let publisher = bus.publisher::<StatusSample>().create().unwrap();
    publisher.prepare().unwrap();
    publisher.send(&status(1)).unwrap();
    assert_eq!(seqs(&reader), [1]);
    publisher.prepare().unwrap();
    publisher.prepare().unwrap();
    publisher.send(&status(2)).unwrap();
    publisher.send(&status(3)).unwrap();
    publisher.prepare().unwrap();
    drop(publisher);
    assert_eq!(seqs(&reader), [2, 3]);
}

/// A newest-sample reader gets each sample written after it connected once, and of two
/// written before it looked only the second; a sample of tick 0 counts like any other. A
/// writer that comes back (a restarted station) reaches the readers that stayed.
#[test]
fn a_newest_reader_gets_the_newest_sample_once() {
    use eha_msg::SensorSample;
    let sample = |seq| SensorSample {
        seq,
        ..Default::default()
    };
    let bus = test_bus("newest");
    let mut early = bus.newest_reader::<SensorSample>().create().unwrap();
    assert_eq!(early.try_recv().map(|s| s.seq), None);
    let writer = bus.newest_writer::<SensorSample>().create().unwrap();
    writer.send(&sample(0)).unwrap();
    assert_eq!(early.try_recv().map(|s| s.seq), Some(0));
    assert_eq!(early.try_recv().map(|s| s.seq), None);
    writer.send(&sample(1)).unwrap();
    writer.send(&sample(2)).unwrap();
    let mut late = bus.newest_reader::<SensorSample>().create().unwrap();
    assert_eq!(early.try_recv().map(|s| s.seq), Some(2));
    assert_eq!(early.try_recv().map(|s| s.seq), None);
    assert_eq!(late.try_recv().map(|s| s.seq), None);
    drop(writer);
    let writer = bus.newest_writer::<SensorSample>().create().unwrap();
    writer.send(&sample(3)).unwrap();
    assert_eq!(early.try_recv().map(|s| s.seq), Some(3));
    assert_eq!(late.try_recv().map(|s| s.seq), Some(3));
}

/// A block writer sends a full block with the next row or when flushed, and what it still
/// holds when it goes away; a reader gets every row once, in order.
#[test]
fn a_block_writer_sends_full_blocks_and_what_is_left() {
    use eha_msg::BLOCK;
    let bus = test_bus("blocks");
    let reader = bus.block_reader::<StatusSample>().create().unwrap();
    let mut writer = bus.block_writer::<StatusSample>().create().unwrap();
    let rows = |reader: &Subscriber<Block<StatusSample>>| {
        let mut blocks = Vec::new();
        while let Some(b) = reader.try_recv().unwrap() {
            blocks.push(b.rows().iter().map(|r| r.seq).collect::<Vec<_>>());
        }
        blocks
    };
    let drained = |reader: &Subscriber<Block<StatusSample>>| {
        let mut seqs = Vec::new();
        let n = reader.drain_rows(|r| seqs.push(r.seq)).unwrap();
        assert_eq!(n, seqs.len());
        seqs
    };
    let full: Vec<bool> = (0..BLOCK as u64)
        .map(|seq| writer.push(&status(seq)).unwrap())
        .collect();
    assert_eq!(full.iter().filter(|s| **s).count(), 1);
    assert!(full[BLOCK - 1] && writer.is_full());
    // A full block waits for its writer's flush or for the row that does not fit.
    assert_eq!(rows(&reader), Vec::<Vec<u64>>::new());
    for seq in BLOCK as u64..BLOCK as u64 + 3 {
        assert!(!writer.push(&status(seq)).unwrap());
    }
    assert_eq!(rows(&reader), [(0..BLOCK as u64).collect::<Vec<_>>()]);
    assert_eq!(writer.len(), 3);
    writer.flush().unwrap();
    writer.flush().unwrap();
    let end = BLOCK as u64;
    assert_eq!(rows(&reader), [vec![end, end + 1, end + 2]]);
    writer.push(&status(end + 3)).unwrap();
    drop(writer);
    assert_eq!(rows(&reader), [vec![end + 3]]);
    // Two blocks drained at once, in order, as rows.
    let mut writer = bus.block_writer::<StatusSample>().create().unwrap();
    let next = end + 4;
    for seq in next..next + BLOCK as u64 + 2 {
        writer.push(&status(seq)).unwrap();
    }
    writer.flush().unwrap();
    assert_eq!(
        drained(&reader),
        (next..next + BLOCK as u64 + 2).collect::<Vec<_>>()
    );
    assert_eq!(drained(&reader), Vec::<u64>::new());
}

/// The viewer's full queue does not hold up a lossless send; the recorder still gets every
/// sample and the viewer keeps what it had.
#[test]
fn a_full_best_effort_queue_drops_only_for_that_reader() {
    let bus = test_bus("best-effort");
    let publisher = bus
        .publisher::<StatusSample>()
        .delivery(&Delivery::Lossless(Shutdown::never()))
        .create()
        .unwrap();
    let viewer = bus
        .subscriber::<StatusSample>()
        .buffer(1)
        .reader(Reader::BestEffort)
        .create()
        .unwrap();
    let recorder = bus.subscriber::<StatusSample>().buffer(8).create().unwrap();
    for seq in 0..4 {
        publisher.send(&status(seq)).unwrap();
    }
    assert_eq!(seqs(&recorder), [0, 1, 2, 3]);
    assert_eq!(seqs(&viewer), [0]);
}

/// A sensor message of another build: same topic and type name, other fields.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("eha::SensorSample/1")]
struct OtherSensor {
    seq: u64,
    x: f64,
}

impl Payload for OtherSensor {
    const TOPIC: &'static str = "sensor";
    const TYPE_NAME: &'static str = "eha::SensorSample/1";
    const QUEUE: usize = eha_msg::QUEUE_TICKS;
    fn fingerprint() -> u64 {
        0x0bad_1a70_u64
    }
}

impl Message for OtherSensor {
    const FIELDS: &'static [Field] = &[
        Field {
            name: "seq",
            kind: FieldKind::U64,
            offset: 0,
            unit: "",
            doc: "",
        },
        Field {
            name: "x",
            kind: FieldKind::F64,
            offset: 8,
            unit: "m",
            doc: "",
        },
    ];
    const BLOCK_TOPIC: &'static str = "sensor/block";
    const BLOCK_TYPE_NAME: &'static str = "eha::Block<eha::SensorSample/1>/1";
    fn seq(&self) -> u64 {
        self.seq
    }
}

/// Two builds with different layouts refuse to talk, and say which layouts they have: on
/// the newest-sample topic (`sensor`) and on a queued one (its blocks).
#[test]
fn a_layout_mismatch_is_refused_with_both_layouts() {
    let id = format!("layout-{}", std::process::id());
    let bus = Bus::open(&id, "a").unwrap();
    let _ours = bus.newest_writer::<SensorSample>().create().unwrap();
    let _our_blocks = bus.block_writer::<SensorSample>().create().unwrap();
    let other = Bus::open(&id, "b").unwrap();
    let refusals = [
        (
            other.newest_reader::<OtherSensor>().create().err(),
            SensorSample::fingerprint(),
            OtherSensor::fingerprint(),
        ),
        (
            other.block_reader::<OtherSensor>().create().err(),
            Block::<SensorSample>::fingerprint(),
            Block::<OtherSensor>::fingerprint(),
        ),
    ];
    for (err, ours, theirs) in refusals {
        let err = err
            .expect("a reader with another layout connected")
            .to_string();
        assert!(err.contains("layout mismatch"), "{err}");
        assert!(err.contains(&format!("{ours:016x}")), "{err}");
        assert!(err.contains(&format!("{theirs:016x}")), "{err}");
        assert!(!err.contains('\n'));
    }
    // The same layout connects.
    assert!(other.newest_reader::<SensorSample>().create().is_ok());
    assert!(other.block_reader::<SensorSample>().create().is_ok());
    // A build that sends `sensor` as a queue (one from before it was a blackboard) is
    // refused too, not left to miss every tick.
    let id = format!("layout-kind-{}", std::process::id());
    let queued = Bus::open(&id, "a").unwrap();
    let _theirs = queued.publisher::<SensorSample>().create().unwrap();
    let err = match Bus::open(&id, "b")
        .unwrap()
        .newest_reader::<SensorSample>()
        .create()
    {
        Err(e) => e.to_string(),
        Ok(_) => panic!("a blackboard reader opened beside a queue of the same name"),
    };
    assert!(err.contains("layout mismatch"), "{err}");
    assert!(err.contains("as a publish-subscribe queue"), "{err}");
    assert!(err.contains("as a blackboard"), "{err}");
    assert!(!err.contains('\n'));
}
