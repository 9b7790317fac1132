use crate::*;

#[test]
fn gather_reads_every_field_as_visit_does() {
    let samples: Vec<TelemetrySample> = (0..5u64)
        .map(|k| TelemetrySample {
            seq: k,
            e: k as f64 * 0.5,
            saturated: (k % 2) as u32,
            ..Default::default()
        })
        .collect();
    for (i, f) in TelemetrySample::FIELDS.iter().enumerate() {
        let want: Vec<Value> = samples.iter().map(|s| s.value(i)).collect();
        fn all<T: Scalar>(samples: &[TelemetrySample], f: &Field) -> Vec<T> {
            let mut out = Vec::new();
            gather(samples, f, &mut out);
            out
        }
        let got: Vec<Value> = match f.kind {
            FieldKind::U64 => all(&samples, f).into_iter().map(Value::U64).collect(),
            FieldKind::U32 => all(&samples, f).into_iter().map(Value::U32).collect(),
            FieldKind::F64 => all(&samples, f).into_iter().map(Value::F64).collect(),
        };
        assert_eq!(got, want, "{}", f.name);
    }
}

#[test]
#[should_panic(expected = "not a")]
fn gather_refuses_a_field_of_another_kind() {
    gather::<u64, _>(
        &[SensorSample::default()],
        &SensorSample::FIELDS[2],
        &mut Vec::new(),
    );
}

#[test]
fn field_lists_match_the_structs() {
    assert_eq!(SensorSample::FIELDS.len(), 10);
    assert_eq!(SensorSample::FIELDS[2].name, "x");
    let s = SensorSample {
        seq: 3,
        x: 0.5,
        flags: 7,
        ..Default::default()
    };
    assert_eq!(s.value(0), Value::U64(3));
    assert_eq!(s.value(2), Value::F64(0.5));
    assert_eq!(s.value(9), Value::U32(7));
    for f in TelemetrySample::FIELDS {
        assert!(f.offset < std::mem::size_of::<TelemetrySample>());
    }
}

#[test]
fn fingerprints_differ_between_types_and_are_stable() {
    let all = [
        SensorSample::fingerprint(),
        CommandSample::fingerprint(),
        TelemetrySample::fingerprint(),
        TruthSample::fingerprint(),
        StatusSample::fingerprint(),
    ];
    for i in 0..all.len() {
        for j in 0..i {
            assert_ne!(all[i], all[j]);
        }
    }
    assert!(SensorSample::layout().contains("eha::SensorSample/1"));
}

/// The layouts are what they were: a field added, moved or retyped changes one of these,
/// and whoever does it sees this fail and bumps the type's version (older builds then
/// refuse to connect, as they should). The values are FNV-1a of the layout.
#[test]
fn fingerprints_are_the_documented_layouts() {
    let got = [
        ("sensor", SensorSample::fingerprint()),
        ("command", CommandSample::fingerprint()),
        ("telemetry", TelemetrySample::fingerprint()),
        ("truth", TruthSample::fingerprint()),
        ("status", StatusSample::fingerprint()),
        ("control", ControlSample::fingerprint()),
        ("tuning", TuningSample::fingerprint()),
        ("stages", StageSample::fingerprint()),
    ];
    let want: [(&str, u64); 8] = [
        ("sensor", 0x51461d7d0964362a),
        ("command", 0xce5707b3bca1a2e9),
        ("telemetry", 0xfd31a6491c08a3b4),
        ("truth", 0xb320ec2a4598e938),
        ("status", 0xe5c5ebf2c2cd175d),
        ("control", 0xc43372399e92f768),
        ("tuning", 0xd9be27d45d9b4e7b),
        ("stages", 0x40b4433905166b4b),
    ];
    let text = |v: &[(&str, u64)]| {
        v.iter()
            .map(|(n, f)| format!("(\"{n}\", 0x{f:016x}),"))
            .collect::<Vec<_>>()
            .join("\n")
    };
    assert_eq!(text(&got), text(&want));
}

#[test]
fn faults_are_described() {
    assert_eq!(fault::describe(0), "none");
    assert_eq!(
        fault::describe(fault::WATCHDOG | fault::DAQ_SILENCE),
        "watchdog|daq-silence"
    );
}
