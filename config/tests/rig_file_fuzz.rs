//! Generated rig files: a valid one (keys across every table set to values inside their
//! ranges) round-trips through its resolved TOML; one mutated at a single key (a value out of
//! range, of the wrong type, or a misspelt key) is refused with one line that names the key.
//! `PROPTEST_CASES` sets the cases of each property (default 256).

use eha_config::RigFile;
use proptest::prelude::*;

/// Keys with a range that holds for any rig, and values inside it.
fn valid_settings() -> impl Strategy<Value = Vec<String>> {
    (
        (
            0.5f64..50.0,
            1e-4f64..1.5e-3,
            3e8f64..1.5e9,
            0.0f64..3.0,
            5.0f64..5000.0,
        ),
        (
            1e-3f64..0.03,
            0.5f64..5.0,
            1e-3f64..0.02,
            64u32..8192,
            1u32..1000,
        ),
        (1e-4f64..5e-4, any::<bool>(), 1e-3f64..0.04),
    )
        .prop_map(
            |((m, a, beta, scale, gamma), (amp, freq, err, rows, misses), (ts, warn, x))| {
                vec![
                    format!("actuator.m_p={m}"),
                    format!("actuator.a_p={a}"),
                    format!("actuator.beta_e={beta}"),
                    format!("plant.friction.scale={scale}"),
                    format!("controller.estimate.gamma={gamma}"),
                    "reference.kind=sine".to_string(),
                    format!("reference.amplitude={amp}"),
                    format!("reference.frequency={freq}"),
                    format!("station.detectors.tracking_error={err}"),
                    format!(
                        "station.detectors.velocity_action={}",
                        if warn { "warn" } else { "trip" }
                    ),
                    format!("station.detectors.x_max={}", 0.048 + x),
                    format!("recorder.batch_rows={rows}"),
                    format!("station.watchdog_misses={misses}"),
                    format!("rig.ts={ts}"),
                    // Enough for RK4 at any of these: a 0.5 kg piston on the end stop at a
                    // 0.5 ms tick needs 20.
                    "plant.substeps=200".to_string(),
                ]
            },
        )
}

/// A key and a value its check refuses.
fn refused_setting() -> impl Strategy<Value = (String, String)> {
    prop_oneof![
        (-1e3f64..=0.0).prop_map(|v| ("actuator.m_p".into(), format!("{v}"))),
        (-1e3f64..=0.0).prop_map(|v| ("controller.estimate.gamma".into(), format!("{v}"))),
        (-10.0f64..-1e-9).prop_map(|v| ("plant.friction.scale".into(), format!("{v}"))),
        (0u32..64).prop_map(|v| ("recorder.batch_rows".into(), format!("{v}"))),
        (1001u32..100_000).prop_map(|v| ("station.watchdog_misses".into(), format!("{v}"))),
        (1.0f64..10.0).prop_map(|v| ("station.detectors.miss_rate".into(), format!("{v}"))),
        (-1.0f64..=0.0).prop_map(|v| ("station.detectors.tracking_error".into(), format!("{v}"))),
        (0.2f64..10.0).prop_map(|v| ("rig.ts".into(), format!("{v}"))),
        Just(("station.detectors.velocity_action".into(), "maybe".into())),
        Just(("actuator.m_p".into(), "\"heavy\"".into())),
    ]
}

proptest! {
    #[test]
    fn a_valid_rig_file_round_trips(settings in valid_settings()) {
        let rig = RigFile::parse("", "generated", &settings).unwrap();
        let again = RigFile::parse(&rig.to_toml(), "resolved", &[]).unwrap();
        prop_assert_eq!(again, rig);
    }

    #[test]
    fn a_refused_value_is_named_in_one_line(
        settings in valid_settings(), (key, value) in refused_setting(),
    ) {
        let mut all = settings;
        all.push(format!("{key}={value}"));
        let e = RigFile::parse("", "generated", &all).unwrap_err().to_string();
        prop_assert!(e.contains(&key), "{} not named: {}", key, e);
        prop_assert_eq!(e.lines().count(), 1, "{}", e);
    }

    /// A key spelt wrong in the file (not through --set): the table refuses it by name.
    #[test]
    fn a_misspelt_key_is_named_in_one_line(
        settings in valid_settings(), at in any::<prop::sample::Index>(), typo in "[a-z]{1,3}",
    ) {
        let rig = RigFile::parse("", "generated", &settings).unwrap();
        let text = rig.to_toml();
        let lines: Vec<&str> = text.lines().collect();
        let keys: Vec<usize> = (0..lines.len())
            .filter(|&k| lines[k].contains(" = ") && !lines[k].starts_with('['))
            .collect();
        let k = keys[at.index(keys.len())];
        let (name, rest) = lines[k].split_once(" = ").unwrap();
        let bad = format!("{name}{typo}");
        let mut edited: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
        edited[k] = format!("{bad} = {rest}");
        let e = RigFile::parse(&edited.join("\n"), "edited", &[]).unwrap_err().to_string();
        // A misspelt tag of a tagged table (`reference.kind`) is reported as the tag missing.
        let named = e.contains(&format!("`{bad}`")) || e.contains(&format!("`{}`", name.trim()));
        prop_assert!(named, "neither {} nor {} named: {}", bad, name, e);
        prop_assert_eq!(e.lines().count(), 1, "{}", e);
    }
}
